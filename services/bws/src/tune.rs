//! `bws tune`: the largest rho meeting step-response targets, verified in a sampled run.

use crate::args::TuneArgs;
use crate::report::{metrics_json, metrics_text, num};
use anyhow::{bail, Context, Result};
use bws_config::Config;
use bws_control::tune::{tune_rho, TuneTargets};
use bws_control::{design, Reference, SimSpec, Weights};
use serde_json::json;

/// Runs the subcommand.
pub fn run(cfg: &Config, a: &TuneArgs) -> Result<()> {
    if a.controller != bws_messages::ControllerKind::TwoDof {
        bail!(
            "tune supports --controller twodof only: its tracking response depends on rho \
         alone, while the PID's three gains trade tracking against robustness"
        );
    }
    let plant = cfg.plant.plant()?;
    let step = a.step.unwrap_or(cfg.simulation.step_n);
    let targets = TuneTargets {
        time_to_90_s: a.target_time_to_90,
        max_overshoot_pct: a.target_overshoot_pct,
        max_abs_u_v: a.max_u,
        step_n: step,
    };
    let r = tune_rho(&plant, &targets).context("tuning rho")?;
    let w0 = cfg.controller.twodof.weights;
    let w = Weights::new(
        r.rho,
        a.lambda.unwrap_or(w0.lambda),
        a.kappa.unwrap_or(w0.kappa),
    )?;
    let ctl = design(&plant, w)?.controller()?;
    let dt = a.dt.unwrap_or(cfg.controller.dt_s);
    let spec = SimSpec {
        dt_s: dt,
        duration_s: cfg.simulation.duration_s,
        u_max_v: a.max_u,
        ..SimSpec::default()
    };
    let sampled = crate::simulate::run_scenario(
        &plant,
        &ctl,
        &Reference::Step {
            initial: 0.0,
            final_value: step,
            at_s: 0.0,
        },
        &spec,
    )
    .context("verifying the tuned design in a sampled simulation")?;
    if a.json {
        let out = json!({
            "rho": w.rho, "lambda": w.lambda, "kappa": w.kappa,
            "evaluations": r.evaluations,
            "continuous": {
                "rise_time_10_90_s": r.metrics.rise_time_10_90_s, "time_to_90_s": r.metrics.time_to_90_s,
                "settling_time_2pct_s": r.metrics.settling_time_2pct_s, "overshoot_pct": r.metrics.overshoot_pct,
                "overshoot_n": r.metrics.overshoot_n, "max_abs_u_v": r.max_abs_u_v,
            },
            "sampled": metrics_json(sampled.step.as_ref(), &sampled.signal),
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        println!(
            "rho = {:.6} (largest meeting the targets; {} evaluations), lambda = {}, kappa = {}",
            w.rho, r.evaluations, w.lambda, w.kappa
        );
        println!(
            "exact continuous response to a {step} N step: time to 90 % {} s, overshoot {:.2} \
             %, max |u| {:.3} V",
            num(r.metrics.time_to_90_s),
            r.metrics.overshoot_pct,
            r.max_abs_u_v
        );
        println!(
            "sampled check at dt = {dt} s (Tustin{}):",
            a.max_u
                .map(|u| format!(", |u| <= {u} V"))
                .unwrap_or_default()
        );
        println!("{}", metrics_text(sampled.step.as_ref(), &sampled.signal));
    }
    Ok(())
}
