//! `bws reproduce`: the paper's simulations with its printed parameters, side by side with
//! its printed figures, and a plain statement of where they differ.

use crate::args::ReproduceArgs;
use crate::simulate::{run_scenario, Run};
use anyhow::{Context, Result};
use bws_config::paper::{Paper, Reported};
use bws_config::Config;
use bws_control::{
    design, LinearController, PidParams, Reference, SimSpec, TransferFunction, Weights,
};
use serde_json::{json, Value};

/// Relative tolerance within which our figure counts as matching the paper's.
const REL_TOL: f64 = 0.10;

fn twodof(plant: &TransferFunction, w: Weights) -> Result<LinearController> {
    Ok(design(plant, w).context("2-DOF design")?.controller()?)
}

fn pid(p: &PidParams) -> Result<LinearController> {
    Ok(p.controller()?)
}

/// `(matches, text)` for one figure.
fn verdict(paper: f64, ours: Option<f64>, abs_tol: f64) -> (bool, String) {
    match ours {
        None => (false, "DIFFERS (never reached)".into()),
        Some(o) => {
            let ok = (o - paper).abs() <= (REL_TOL * paper.abs()).max(abs_tol);
            if ok {
                (true, "matches".into())
            } else if paper != 0.0 {
                (false, format!("DIFFERS (x{:.2})", o / paper))
            } else {
                (false, "DIFFERS".into())
            }
        }
    }
}

struct Row {
    name: &'static str,
    unit: &'static str,
    paper: f64,
    ours: Option<f64>,
    tol: f64,
}

fn rows(rep: &Reported, run: &Run) -> Vec<Row> {
    let m = run.step;
    vec![
        Row {
            name: "rise time 10-90 %",
            unit: "s",
            paper: rep.rise_time_s,
            ours: m.and_then(|m| m.rise_time_10_90_s),
            tol: 0.002,
        },
        Row {
            name: "settling time 2 %",
            unit: "s",
            paper: rep.settling_time_s,
            ours: m.and_then(|m| m.settling_time_2pct_s),
            tol: 0.005,
        },
        Row {
            name: "overshoot",
            unit: "N",
            paper: rep.overshoot_n,
            ours: m.map(|m| m.overshoot_n),
            tol: 0.05,
        },
        Row {
            name: "overshoot ratio",
            unit: "%",
            paper: rep.overshoot_pct,
            ours: m.map(|m| m.overshoot_pct),
            tol: 0.5,
        },
        Row {
            name: "steady-state force",
            unit: "N",
            paper: rep.steady_state_n,
            ours: m.map(|m| m.steady_state_n),
            tol: 0.05,
        },
        Row {
            name: "steady-state error",
            unit: "N",
            paper: rep.steady_state_error_n,
            ours: m.map(|m| m.steady_state_error_n),
            tol: 0.05,
        },
    ]
}

fn claim(text: &str, holds: bool) -> Value {
    json!({ "claim": text, "holds_here": holds })
}

fn fmt(v: Option<f64>) -> String {
    v.map(|x| format!("{x:.4}")).unwrap_or_else(|| "-".into())
}

/// Runs the subcommand.
pub fn run(cfg: &Config, a: &ReproduceArgs) -> Result<()> {
    let n = cfg.controller.pid.n_rad_s;
    let paper: Paper = match &a.paper {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            bws_config::paper::parse_paper(&text, &p.display().to_string(), n)?
        }
        None => bws_config::paper::paper(n)?,
    };
    let plant = cfg.plant.plant()?;
    let dt = cfg.controller.dt_s;
    let base = SimSpec {
        dt_s: dt,
        duration_s: cfg.simulation.duration_s,
        ..SimSpec::default()
    };
    let step = Reference::Step {
        initial: 0.0,
        final_value: 10.0,
        at_s: 0.0,
    };
    let mut text = String::new();
    let mut out = json!({ "dt_s": dt, "discretization": "tustin", "plant_gain": plant.num.coeff(0), "pid_n_rad_s": n });
    let mut differs = 0usize;
    let mut compared = 0usize;
    text += &format!(
        "Reproducing Sun et al. in simulation: P(s) = {:.2}/(s^3 + 39.2 s^2 + 840 s), dt = {dt} \
         s, Tustin, no command limit\n",
        plant.num.coeff(0)
    );
    text += &format!(
        "(the paper prints 183440; PID derivative filter N = {n} rad/s, which the \
     paper does not give)\n\n"
    );
    text += "Note: Table I's 2-DOF parameters repeat Table II's 2-DOF figures digit for digit\n";
    text += "(rho = rise time, kappa = settling time, lambda = overshoot in N): they are run as \
     printed.\n\n";
    let mut sim1 = Vec::new();
    for g in &paper.groups {
        let r2 = run_scenario(&plant, &twodof(&plant, g.twodof)?, &step, &base)?;
        let rp = run_scenario(&plant, &pid(&g.pid)?, &step, &base)?;
        text += &format!(
            "Simulation 1, group {} (10 N step): 2-DOF rho={} kappa={} lambda={}; PID Kp={} \
             Ki={} Kd={}\n",
            g.name, g.twodof.rho, g.twodof.kappa, g.twodof.lambda, g.pid.kp, g.pid.ki, g.pid.kd
        );
        text += &format!(
            "{:<22}{:>10}{:>10}  {:<18}{:>10}{:>10}  {:<18}\n",
            "metric", "paper", "ours", "2-DOF", "paper", "ours", "PID"
        );
        let mut jrows = Vec::new();
        for (a2, ap) in rows(&g.reported_twodof, &r2)
            .into_iter()
            .zip(rows(&g.reported_pid, &rp))
        {
            let (m2, v2) = verdict(a2.paper, a2.ours, a2.tol);
            let (mp, vp) = verdict(ap.paper, ap.ours, ap.tol);
            compared += 2;
            differs += usize::from(!m2) + usize::from(!mp);
            text += &format!(
                "{:<22}{:>10}{:>10}  {:<18}{:>10}{:>10}  {:<18}\n",
                format!("{} ({})", a2.name, a2.unit),
                fmt(Some(a2.paper)),
                fmt(a2.ours),
                v2,
                fmt(Some(ap.paper)),
                fmt(ap.ours),
                vp
            );
            jrows.push(json!({
                "metric": a2.name, "unit": a2.unit,
                "twodof": { "paper": a2.paper, "ours": a2.ours, "matches": m2 },
                "pid": { "paper": ap.paper, "ours": ap.ours, "matches": mp },
            }));
        }
        text += &format!(
            "{:<22}{:>10}{:>10}  {:<18}{:>10}{:>10}\n",
            "time to 90 % (s)",
            "-",
            fmt(r2.step.and_then(|m| m.time_to_90_s)),
            "",
            "-",
            fmt(rp.step.and_then(|m| m.time_to_90_s))
        );
        text += &format!(
            "{:<22}{:>10}{:>10}  {:<18}{:>10}{:>10}\n\n",
            "max |u| (V)",
            "-",
            fmt(Some(r2.signal.max_abs_u_v)),
            "(servo: +-10 V)",
            "-",
            fmt(Some(rp.signal.max_abs_u_v))
        );
        if let Some(dir) = &a.plots {
            std::fs::create_dir_all(dir)?;
            crate::plot::trace_png(
                &dir.join(format!("sim1_group_{}.png", g.name)),
                &cfg.font_path,
                &format!("Simulation 1, group {}: 10 N step", g.name),
                &[("2-DOF", &r2.trace), ("PID", &rp.trace)],
            )?;
        }
        sim1.push(json!({
            "group": g.name, "rows": jrows,
            "twodof": crate::report::metrics_json(r2.step.as_ref(), &r2.signal),
            "pid": crate::report::metrics_json(rp.step.as_ref(), &rp.signal),
        }));
    }
    out["simulation1"] = json!(sim1);

    // Simulation 2: disturbance and noise.
    let g = &paper.groups[paper.sim2_group];
    let spec2 = SimSpec {
        sigma_d_v: paper.sim2_sigma_d_v,
        sigma_n_n: paper.sim2_sigma_n_n,
        seed: paper.sim2_seed,
        duration_s: paper.sim2_duration_s,
        ..base
    };
    let n2 = run_scenario(&plant, &twodof(&plant, g.twodof)?, &step, &spec2)?;
    let np = run_scenario(&plant, &pid(&g.pid)?, &step, &spec2)?;
    let os = |r: &Run| r.step.map(|m| m.overshoot_n).unwrap_or(f64::NAN);
    // Disturbance rejection: tracking error after the step has settled (last 80 % of the run).
    let late_rms = |r: &Run| {
        let k = r.trace.t_s.len() / 5;
        let e = r.trace.r_n[k..].iter().zip(&r.trace.y_n[k..]);
        bws_control::metrics::ErrorStats::of(e.map(|(a, b)| a - b)).rms()
    };
    let claims2 = vec![
        claim(
            "the PID overshoots much more than the 2-DOF",
            os(&np) > 1.5 * os(&n2),
        ),
        claim(
            "the 2-DOF rejects the disturbance better (smaller error once settled)",
            late_rms(&n2) < late_rms(&np),
        ),
    ];
    text += &format!(
        "Simulation 2, group {} (10 N step, input disturbance sigma {} V, noise sigma {} N, \
         seed {}):\n",
        g.name, paper.sim2_sigma_d_v, paper.sim2_sigma_n_n, paper.sim2_seed
    );
    text += &format!("{:<34}{:>12}{:>12}\n", "", "2-DOF", "PID");
    text += &format!(
        "{:<34}{:>12.4}{:>12.4}\n",
        "overshoot (N)",
        os(&n2),
        os(&np)
    );
    text += &format!(
        "{:<34}{:>12.4}{:>12.4}\n",
        "RMS error after 20 % of run (N)",
        late_rms(&n2),
        late_rms(&np)
    );
    text += &format!(
        "{:<34}{:>12.4}{:>12.4}\n",
        "RMS command (V)", n2.signal.rms_u_v, np.signal.rms_u_v
    );
    text += &format!(
        "{:<34}{:>12.4}{:>12.4}\n",
        "command energy (V^2 s)", n2.signal.energy_u_v2s, np.signal.energy_u_v2s
    );
    text += &claims_text(&claims2);
    text += "\n";
    out["simulation2"] = json!({
        "twodof": crate::report::metrics_json(n2.step.as_ref(), &n2.signal),
        "pid": crate::report::metrics_json(np.step.as_ref(), &np.signal),
        "late_rms_error_n": { "twodof": late_rms(&n2), "pid": late_rms(&np) },
        "claims": claims2,
    });

    // Simulation 3: chirp.
    let g = &paper.groups[paper.sim3_group];
    let chirp = Reference::Chirp {
        offset: paper.chirp_offset_n,
        amplitude: paper.chirp_amplitude_n,
        f0_hz: paper.chirp_f0_hz,
        f1_hz: paper.chirp_f1_hz,
        sweep_s: paper.chirp_sweep_s,
    };
    let spec3 = SimSpec {
        duration_s: paper.chirp_sweep_s,
        ..base
    };
    let c2 = run_scenario(&plant, &twodof(&plant, g.twodof)?, &chirp, &spec3)?;
    let cp = run_scenario(&plant, &pid(&g.pid)?, &chirp, &spec3)?;
    let claims3 = vec![
        claim(
            "the 2-DOF tracks the chirp better",
            c2.signal.rms_error_n < cp.signal.rms_error_n,
        ),
        claim(
            "the 2-DOF uses less energy",
            c2.signal.energy_u_v2s < cp.signal.energy_u_v2s,
        ),
    ];
    text += &format!(
        "Simulation 3, group {} (chirp {}-{} Hz in {} s, amplitude {} N):\n",
        g.name, paper.chirp_f0_hz, paper.chirp_f1_hz, paper.chirp_sweep_s, paper.chirp_amplitude_n
    );
    text += &table(&c2, &cp);
    text += &claims_text(&claims3);
    text += "\n";
    out["simulation3"] = json!({
        "twodof": crate::report::metrics_json(None, &c2.signal),
        "pid": crate::report::metrics_json(None, &cp.signal),
        "claims": claims3,
    });

    // Experiments, in simulation with the servo's command limit.
    let lim = cfg.controller.u_max_v;
    let spec_e = SimSpec {
        duration_s: paper.sine_duration_s,
        u_max_v: Some(lim),
        ..base
    };
    let sine = Reference::Sine {
        offset: paper.sine_offset_n,
        amplitude: paper.sine_amplitude_n,
        freq_hz: paper.sine_hz,
    };
    let ctl2 = twodof(&plant, paper.experiment_twodof)?;
    let ctlp = pid(&paper.experiment_pid)?;
    let s2 = run_scenario(&plant, &ctl2, &sine, &spec_e)?;
    let sp = run_scenario(&plant, &ctlp, &sine, &spec_e)?;
    let e2 = run_scenario(
        &plant,
        &ctl2,
        &chirp,
        &SimSpec {
            duration_s: paper.chirp_sweep_s,
            ..spec_e
        },
    )?;
    let ep = run_scenario(
        &plant,
        &ctlp,
        &chirp,
        &SimSpec {
            duration_s: paper.chirp_sweep_s,
            ..spec_e
        },
    )?;
    let w = paper.experiment_twodof;
    let claims_e = vec![
        claim(
            "sine: the 2-DOF tracks much better than the PID",
            s2.signal.rms_error_n < 0.5 * sp.signal.rms_error_n,
        ),
        claim(
            "sine: the 2-DOF uses less energy",
            s2.signal.energy_u_v2s < sp.signal.energy_u_v2s,
        ),
        claim(
            "chirp: tracking of the two is close (RMS error within a factor 1.5)",
            (e2.signal.rms_error_n / ep.signal.rms_error_n)
                .max(ep.signal.rms_error_n / e2.signal.rms_error_n)
                < 1.5,
        ),
        claim(
            "chirp: the 2-DOF uses less energy",
            e2.signal.energy_u_v2s < ep.signal.energy_u_v2s,
        ),
    ];
    text += &format!(
        "Experiments (Table III), simulated with the +-{lim} V servo limit: 2-DOF rho={} \
         kappa={} lambda={}; PID Kp={} Ki={} Kd={}\n",
        w.rho,
        w.kappa,
        w.lambda,
        paper.experiment_pid.kp,
        paper.experiment_pid.ki,
        paper.experiment_pid.kd
    );
    text += &format!(
        "{} Hz sine, amplitude {} N:\n",
        paper.sine_hz, paper.sine_amplitude_n
    );
    text += &table(&s2, &sp);
    text += "chirp:\n";
    text += &table(&e2, &ep);
    text += &claims_text(&claims_e);
    out["experiments"] = json!({
        "u_max_v": lim,
        "sine": { "twodof": crate::report::metrics_json(None, &s2.signal), "pid": crate::report::metrics_json(None, &sp.signal) },
        "chirp": { "twodof": crate::report::metrics_json(None, &e2.signal), "pid": crate::report::metrics_json(None, &ep.signal) },
        "claims": claims_e,
    });
    if let Some(dir) = &a.plots {
        let p = |name: &str| dir.join(name);
        crate::plot::trace_png(
            &p("sim2_noise.png"),
            &cfg.font_path,
            "Simulation 2: step with disturbance and noise",
            &[("2-DOF", &n2.trace), ("PID", &np.trace)],
        )?;
        crate::plot::trace_png(
            &p("sim3_chirp.png"),
            &cfg.font_path,
            "Simulation 3: chirp 0-2 Hz",
            &[("2-DOF", &c2.trace), ("PID", &cp.trace)],
        )?;
        crate::plot::trace_png(
            &p("exp_sine.png"),
            &cfg.font_path,
            "Experiment 1 (simulated): 0.5 Hz sine",
            &[("2-DOF", &s2.trace), ("PID", &sp.trace)],
        )?;
        crate::plot::trace_png(
            &p("exp_chirp.png"),
            &cfg.font_path,
            "Experiment 2 (simulated): chirp",
            &[("2-DOF", &e2.trace), ("PID", &ep.trace)],
        )?;
    }
    text += &format!(
        "\nTable II: {differs} of {compared} printed figures differ from ours by \
     more than {:.0} %.\n",
        REL_TOL * 100.0
    );
    out["table2_compared"] = json!(compared);
    out["table2_differ"] = json!(differs);
    if a.json {
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        print!("{text}");
    }
    Ok(())
}

/// One line per claim of the paper: whether it holds in our simulation.
fn claims_text(claims: &[Value]) -> String {
    claims
        .iter()
        .map(|c| {
            let holds = if c["holds_here"] == json!(true) {
                "holds here"
            } else {
                "does NOT hold here"
            };
            format!("paper: {} -> {holds}\n", c["claim"].as_str().unwrap_or(""))
        })
        .collect()
}

fn table(a: &Run, b: &Run) -> String {
    let mut s = format!("{:<34}{:>12}{:>12}\n", "", "2-DOF", "PID");
    s += &format!(
        "{:<34}{:>12.4}{:>12.4}\n",
        "RMS tracking error (N)", a.signal.rms_error_n, b.signal.rms_error_n
    );
    s += &format!(
        "{:<34}{:>12.4}{:>12.4}\n",
        "max |error| (N)", a.signal.max_abs_error_n, b.signal.max_abs_error_n
    );
    s += &format!(
        "{:<34}{:>12.4}{:>12.4}\n",
        "RMS command (V)", a.signal.rms_u_v, b.signal.rms_u_v
    );
    s += &format!(
        "{:<34}{:>12.4}{:>12.4}\n",
        "command energy (V^2 s)", a.signal.energy_u_v2s, b.signal.energy_u_v2s
    );
    s += &format!(
        "{:<34}{:>12.4}{:>12.4}\n",
        "max |command| (V)", a.signal.max_abs_u_v, b.signal.max_abs_u_v
    );
    s
}
