//! `bws design`: the five steps for the configured plant, and the analysis of the result.

use crate::args::{DesignArgs, DiscArg};
use crate::report::*;
use anyhow::{bail, Context, Result};
use bws_config::{parse_discretization, Config};
use bws_control::analysis::{analyze_continuous, analyze_discrete};
use bws_control::{design, Discretization, Weights};
use serde_json::json;

/// Merges `--rho/--lambda/--kappa` over the configuration and validates them.
pub fn weights(
    cfg: &Config,
    rho: Option<f64>,
    lambda: Option<f64>,
    kappa: Option<f64>,
) -> Result<Weights> {
    let w = cfg.controller.twodof.weights;
    Ok(Weights::new(
        rho.unwrap_or(w.rho),
        lambda.unwrap_or(w.lambda),
        kappa.unwrap_or(w.kappa),
    )?)
}

/// The discretization chosen by flags or configuration.
pub fn discretization(
    cfg: &Config,
    arg: Option<DiscArg>,
    prewarp_hz: Option<f64>,
) -> Result<Discretization> {
    Ok(match (arg, prewarp_hz) {
        (None, None) => cfg.controller.discretization,
        (a, p) => {
            let name = match a.unwrap_or(DiscArg::Tustin) {
                DiscArg::Tustin => "tustin",
                DiscArg::Zoh => "zoh",
            };
            parse_discretization("--discretization", name, p)?
        }
    })
}

/// Runs the subcommand.
pub fn run(cfg: &Config, a: &DesignArgs) -> Result<()> {
    let plant = cfg.plant.plant()?;
    let w = weights(cfg, a.weights.rho, a.weights.lambda, a.weights.kappa)?;
    let d = design(&plant, w).context("2-DOF design")?;
    let mut ctl = d.controller()?;
    if cfg.controller.twodof.anti_windup == bws_config::AntiWindup::None {
        ctl.anti_windup = None;
    }
    let dt = a.dt.unwrap_or(cfg.controller.dt_s);
    let method = discretization(cfg, a.discretization, a.prewarp_hz)?;
    let dtf = ctl
        .discretize(dt, method)
        .context("discretizing the controller")?;
    let ca = analyze_continuous(&plant, &ctl)?;
    let da = analyze_discrete(&plant, &dtf, a.delay)?;
    if ca.stable && !da.stable {
        let r = da
            .closed_loop_poles
            .iter()
            .map(|p| p.norm())
            .fold(0.0, f64::max);
        bail!(bws_control::ControlError::SampleTimeTooLarge {
            dt_s: dt,
            reason: format!(
                "the continuous loop is stable but the sampled loop has a pole at |z| = {r:.6}"
            ),
        });
    }
    let (dz, nrz, nyz) = dtf.in_z();
    let method_name = match method {
        Discretization::Tustin {
            prewarp_rad_s: None,
        } => "tustin".to_string(),
        Discretization::Tustin {
            prewarp_rad_s: Some(w),
        } => format!("tustin (prewarp {:.4} Hz)", w / std::f64::consts::TAU),
        Discretization::Zoh => "zoh".to_string(),
    };
    if a.json {
        let out = json!({
            "plant": { "num": coeffs(&plant.num), "den": coeffs(&plant.den) },
            "weights": { "rho": w.rho, "lambda": w.lambda, "kappa": w.kappa },
            "d_rho": coeffs(&d.d_rho),
            "d_lambda_kappa": coeffs(&d.d_lambda_kappa),
            "p": coeffs(&d.p),
            "q": coeffs(&d.q),
            "diophantine_residual": d.diophantine_residual,
            "c1": { "num": coeffs(&d.c1_num), "den": coeffs(&d.p) },
            "c2": { "num": coeffs(&d.q), "den": coeffs(&d.p) },
            "tracking": { "num": coeffs(&d.tracking_tf().num), "den": coeffs(&d.d_rho) },
            "closed_loop_poles": poles_json(&ca.closed_loop_poles),
            "stable": ca.stable,
            "margins": margins_json(&ca.margins),
            "discrete": {
                "dt_s": dt,
                "method": method_name,
                "delay": a.delay,
                "c1": { "num": coeffs(&nrz), "den": coeffs(&dz) },
                "c2": { "num": coeffs(&-&nyz), "den": coeffs(&dz) },
                "delta": { "den": coeffs(&dtf.den), "num_r": coeffs(&dtf.num_r), "num_y": coeffs(&dtf.num_y) },
                "analysis": analysis_json(&da),
                "closed_loop_poles": poles_json(&da.closed_loop_poles),
                "margins": margins_json(&da.margins),
            }
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    println!("2-DOF design for P(s) = ({}) / ({})", plant.num, plant.den);
    println!(
        "weights: rho = {}, lambda = {}, kappa = {}",
        w.rho, w.lambda, w.kappa
    );
    println!("(coefficients in descending powers of s)");
    println!("d_rho          {}", coeffs_text(&d.d_rho));
    println!("d_lambda_kappa {}", coeffs_text(&d.d_lambda_kappa));
    println!("p              {}", coeffs_text(&d.p));
    println!("q              {}", coeffs_text(&d.q));
    println!(
        "a p + b q = d_rho d_lambda_kappa, relative residual {:.2e}",
        d.diophantine_residual
    );
    println!("C1(s) = ({}) / p(s)", coeffs_text(&d.c1_num));
    println!("C2(s) = q(s) / p(s)");
    println!(
        "tracking r -> F: {} / d_rho(s)",
        coeffs_text(&d.tracking_tf().num)
    );
    println!("closed-loop poles: {}", poles_text(&ca.closed_loop_poles));
    println!("margins (loop P C2): {}", margins_text(&ca.margins));
    println!();
    println!(
        "discrete, dt = {dt} s, {method_name}{} (coefficients in descending powers of z):",
        if a.delay { ", one-sample delay" } else { "" }
    );
    println!("C1(z) num      {}", coeffs_text(&nrz));
    println!("C2(z) num      {}", coeffs_text(&-&nyz));
    println!("common den     {}", coeffs_text(&dz));
    println!(
        "closed-loop poles (z): {}",
        poles_text(&da.closed_loop_poles)
    );
    println!(
        "largest pole radius {:.6} ({})",
        da.closed_loop_poles
            .iter()
            .map(|p| p.norm())
            .fold(0.0, f64::max),
        if da.stable { "stable" } else { "UNSTABLE" }
    );
    println!("margins (sampled loop): {}", margins_text(&da.margins));
    Ok(())
}
