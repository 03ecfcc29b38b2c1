//! `bws simulate`: one closed-loop run, its figures, and optionally CSV and a plot.

use crate::args::{ScenarioArg, SimDiscArg, SimulateArgs};
use crate::report::{metrics_json, metrics_text};
use anyhow::{Context, Result};
use bws_config::{validate_pid, Config, ControllerKind};
use bws_control::metrics::{signal_metrics, step_metrics, SignalMetrics, StepMetrics};
use bws_control::{
    simulate, Discretization, LinearController, Reference, SimMode, SimSpec, SimTrace,
    TransferFunction,
};
use serde_json::json;

/// One finished run.
pub struct Run {
    /// The recorded signals.
    pub trace: SimTrace,
    /// Step figures (for step-like scenarios).
    pub step: Option<StepMetrics>,
    /// Accuracy and effort figures.
    pub signal: SignalMetrics,
}

/// Simulates and computes figures.
pub fn run_scenario(
    plant: &TransferFunction,
    ctl: &LinearController,
    r: &Reference,
    spec: &SimSpec,
) -> Result<Run> {
    let trace = simulate(plant, ctl, r, spec)?;
    let step = r
        .step_change()
        .and_then(|(t0, r0, r1)| step_metrics(&trace.t_s, &trace.y_n, t0, r0, r1));
    let signal = signal_metrics(&trace.r_n, &trace.y_n, &trace.u_v, spec.dt_s);
    Ok(Run {
        trace,
        step,
        signal,
    })
}

/// The controller selected by flags over the configuration.
fn controller(
    cfg: &Config,
    a: &SimulateArgs,
    plant: &TransferFunction,
) -> Result<(ControllerKind, LinearController)> {
    let kind = a.controller.unwrap_or(cfg.controller.kind);
    let w = crate::design::weights(cfg, a.weights.rho, a.weights.lambda, a.weights.kappa)?;
    let p = cfg.controller.pid;
    let pid = validate_pid(
        "--kp/--ki/--kd/--n",
        a.pid.kp.unwrap_or(p.kp),
        a.pid.ki.unwrap_or(p.ki),
        a.pid.kd.unwrap_or(p.kd),
        a.pid.n.unwrap_or(p.n_rad_s),
        p.tracking_time_s,
    )?;
    let twodof = bws_config::TwoDofConfig {
        weights: w,
        anti_windup: cfg.controller.twodof.anti_windup,
    };
    let c = bws_config::build_controller(kind, &twodof, &pid, plant)
        .context("designing the controller")?;
    Ok((kind, c))
}

/// Runs the subcommand.
pub fn run(cfg: &Config, a: &SimulateArgs) -> Result<()> {
    let plant = cfg.plant.plant()?;
    let (kind, ctl) = controller(cfg, a, &plant)?;
    let s = &cfg.simulation;
    let amplitude = a.amplitude.unwrap_or(s.step_n);
    let sweep = a.sweep.unwrap_or(s.chirp_sweep_s);
    let reference = match a.scenario {
        ScenarioArg::Step | ScenarioArg::Noise => Reference::Step {
            initial: a.offset,
            final_value: a.offset + amplitude,
            at_s: 0.0,
        },
        ScenarioArg::Sine => Reference::Sine {
            offset: a.offset,
            amplitude,
            freq_hz: a.frequency.unwrap_or(s.sine_hz),
        },
        ScenarioArg::Chirp => Reference::Chirp {
            offset: a.offset,
            amplitude,
            f0_hz: a.f0.unwrap_or(s.chirp_f0_hz),
            f1_hz: a.f1.unwrap_or(s.chirp_f1_hz),
            sweep_s: sweep,
        },
        ScenarioArg::Constant => Reference::Constant { value: a.offset },
    };
    let noisy = a.scenario == ScenarioArg::Noise;
    let spec = SimSpec {
        dt_s: a.dt.unwrap_or(cfg.controller.dt_s),
        duration_s: a.duration.unwrap_or(if a.scenario == ScenarioArg::Chirp {
            sweep
        } else {
            s.duration_s
        }),
        mode: match a.discretization {
            SimDiscArg::Continuous => SimMode::Continuous,
            SimDiscArg::Tustin => SimMode::Discrete {
                method: Discretization::TUSTIN,
                delay: a.delay,
            },
            SimDiscArg::Zoh => SimMode::Discrete {
                method: Discretization::Zoh,
                delay: a.delay,
            },
        },
        u_max_v: a.u_max,
        sigma_d_v: a.sigma_d.unwrap_or(if noisy { s.sigma_d_v } else { 0.0 }),
        sigma_n_n: a.sigma_n.unwrap_or(if noisy { s.sigma_n_n } else { 0.0 }),
        seed: a.seed.unwrap_or(s.seed),
    };
    if a.delay && a.discretization == SimDiscArg::Continuous {
        anyhow::bail!("--delay needs a sampled simulation (--discretization tustin or zoh)");
    }
    let r = run_scenario(&plant, &ctl, &reference, &spec).context("simulating")?;
    if let Some(path) = &a.csv {
        write_csv(path, &r.trace).with_context(|| format!("writing {}", path.display()))?;
    }
    let kind_name = kind.name();
    if let Some(path) = &a.plot {
        let title = format!("{kind_name}, {:?} scenario", a.scenario).to_lowercase();
        crate::plot::trace_png(path, &cfg.font_path, &title, &[(kind_name, &r.trace)])
            .with_context(|| format!("drawing {}", path.display()))?;
    }
    if a.json {
        let mut out = metrics_json(r.step.as_ref(), &r.signal);
        out["controller"] = json!(kind_name);
        out["scenario"] = json!(format!("{:?}", a.scenario).to_lowercase());
        out["samples"] = json!(r.trace.t_s.len());
        out["saturated_samples"] = json!(r.trace.saturated_samples);
        out["dt_s"] = json!(spec.dt_s);
        out["duration_s"] = json!(spec.duration_s);
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        println!(
            "{kind_name}, {:?} scenario, {} samples at dt = {} s",
            a.scenario,
            r.trace.t_s.len(),
            spec.dt_s
        );
        println!("{}", metrics_text(r.step.as_ref(), &r.signal));
        if r.trace.saturated_samples > 0 {
            println!(
                "saturated at +-{} V for {} samples",
                a.u_max.unwrap_or(0.0),
                r.trace.saturated_samples
            );
        } else if a.u_max.is_none() && r.signal.max_abs_u_v > cfg.controller.u_max_v {
            println!(
                "note: max |u| {:.1} V exceeds the servo's +-{} V input; add --u-max {} to \
                 simulate the limit",
                r.signal.max_abs_u_v, cfg.controller.u_max_v, cfg.controller.u_max_v
            );
        }
    }
    Ok(())
}

/// Writes `t_s,r_n,y_n,u_v` rows.
pub fn write_csv(path: &std::path::Path, t: &SimTrace) -> Result<()> {
    crate::record::write_csv(path, &t.t_s, &t.r_n, &t.y_n, &t.u_v)
}
