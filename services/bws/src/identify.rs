//! `bws identify`: the motor model `G(s)` of a unit from a recorded closed-loop excitation run
//! (`t_s,r_n,y_n,u_v` CSV, as `bws simulate --csv` writes), with the estimator of
//! [`bws_control::ident`], and optionally a `[plant]` section for the configuration.

use crate::args::IdentMethod;
use crate::args::IdentifyArgs;
use crate::record::{read_csv, regularize};
use anyhow::{anyhow, bail, Context, Result};
use bws_config::Config;
use bws_control::ident::{
    identify_oe, identify_record, IdentOptions, Identification, OeOptions, OeStart,
};
use bws_control::{Poly, TransferFunction};
use serde_json::json;
use std::path::Path;

/// The discrete controller that ran on the unit: built from the configuration exactly as the
/// control loop builds it.
fn controller_that_ran(cfg: &Config) -> Result<bws_control::DiscreteController> {
    let plant = cfg.plant.plant()?;
    let c = &cfg.controller;
    let ctl = bws_config::build_controller(c.kind, &c.twodof, &c.pid, &plant)?;
    let lim = c.u_max_v.min(cfg.limits.max_command_v);
    Ok(ctl
        .discretize(cfg.loop_.dt_s(), c.discretization)?
        .realize(-lim, lim)?)
}

/// The `[plant]` section for the identified motor and the configured winch, gear and spring.
pub fn plant_section(cfg: &Config, id: &Identification, source: &str) -> String {
    let list = |v: &[f64]| {
        v.iter()
            .map(|x| format!("{x:?}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    format!(
        "[plant]\n# Identified by `bws identify` from {source} (order {}, fit {:.1} % on the \
         held-out part).\nmotor_num = [{}]\nmotor_den = [{}]\nwinch_radius_m = {:?}\n\
         gear_ratio = {:?}\nspring_n_per_m = {:?}\n\n",
        id.motor_den.len() - 1,
        id.fit_percent,
        list(&id.motor_num),
        list(&id.motor_den),
        cfg.plant.winch_radius_m,
        cfg.plant.gear_ratio,
        cfg.plant.spring_n_per_m
    )
}

/// `config` (a whole configuration's text) with its `[plant]` table replaced by `section`;
/// every other table and comment kept.
pub fn replace_plant(config: &str, section: &str) -> Result<String> {
    let lines: Vec<&str> = config.lines().collect();
    let start = lines
        .iter()
        .position(|l| l.trim() == "[plant]")
        .ok_or_else(|| anyhow!("the configuration has no [plant] table to replace"))?;
    let end = lines[start + 1..]
        .iter()
        .position(|l| l.trim_start().starts_with('['))
        .map_or(lines.len(), |i| start + 1 + i);
    let mut out = lines[..start].join("\n");
    if start > 0 {
        out.push('\n');
    }
    out.push_str(section);
    out.push_str(&lines[end..].join("\n"));
    out.push('\n');
    Ok(out)
}

/// Runs the subcommand; `file` is the configuration file given (else the built-in one), the
/// base of `--write-config`.
pub fn run(cfg: &Config, file: Option<&Path>, a: &IdentifyArgs) -> Result<()> {
    let (raw, source) = match (&a.csv, &a.rrd) {
        (Some(csv), _) => (read_csv(csv)?, csv.display().to_string()),
        (None, Some(rrd)) => (
            crate::rrd::read_rrd(rrd, a.from_s, a.to_s)?,
            rrd.display().to_string(),
        ),
        (None, None) => bail!("give the run's samples: --csv FILE or --rrd FILE.rrd"),
    };
    let (dt, rec, mask) = regularize(&raw, cfg.io.command_hold_ms / 1000.0)?;
    let filled = mask.iter().filter(|f| **f).count();
    let k = cfg.plant.force_per_motor_rad();
    let same_rate = (dt - cfg.loop_.dt_s()).abs() <= 0.01 * cfg.loop_.dt_s();
    // The refined IV of bws's own experiment: the controller that ran, at the loop's rate.
    let riv = |order: usize| -> Result<Identification> {
        if !same_rate {
            bail!(
                "the record is sampled every {dt} s, the configured loop every {} s: the refined \
                 IV needs the configuration the run was recorded with (--method oe takes any)",
                cfg.loop_.dt_s()
            );
        }
        let ctl =
            controller_that_ran(cfg).context("the controller that ran (from the configuration)")?;
        let opts = IdentOptions {
            order,
            ..IdentOptions::default()
        };
        Ok(identify_record(
            dt, &rec.r, &rec.y, &rec.u, &mask, k, &ctl, &opts,
        )?)
    };
    let (id, method) = match a.method {
        IdentMethod::Riv => (
            riv(a.order)?,
            json!({"name": "refined instrumental variables, closed-loop instruments"}),
        ),
        IdentMethod::Oe => {
            // Starts: the unit's [plant] motor, and the refined IV's estimate where it works.
            let mut starts = vec![OeStart {
                label: "[plant] motor".into(),
                b0: cfg.plant.motor_num.last().copied().unwrap_or(1.0),
                den: cfg.plant.motor_den.clone(),
            }];
            match riv(a.order) {
                Ok(r) => starts.push(OeStart {
                    label: "refined IV".into(),
                    b0: r.motor_num[0],
                    den: r.motor_den.clone(),
                }),
                Err(e) => tracing::debug!("no refined-IV start: {e:#}"),
            }
            let opts = OeOptions {
                order: a.order,
                ..OeOptions::default()
            };
            let fit = identify_oe(dt, &rec.y, &rec.u, &mask, k, &starts, &opts)?;
            let m = json!({
                "name": "output error (Levenberg-Marquardt)",
                "start": fit.start, "iterations": fit.iterations,
                "delay_samples": fit.delay_samples, "rms_error_n": fit.rms_error_n,
                "initial_force_n": fit.initial_force_n,
            });
            (fit.id, m)
        }
    };
    let motor = id.motor_tf()?;
    let plant =
        TransferFunction::continuous(&motor.num * &Poly::constant(k), &motor.den * &Poly::s())?;
    if let Some(path) = &a.write_config {
        let env = std::env::var_os("BWS_CONFIG").map(std::path::PathBuf::from);
        let base = match file.or(env.as_deref()) {
            Some(f) => std::fs::read_to_string(f).with_context(|| format!("reading {f:?}"))?,
            None => bws_config::DEFAULT_TOML.to_string(),
        };
        let text = replace_plant(&base, &plant_section(cfg, &id, &source))?;
        // What is written must load: checked before it replaces anything.
        bws_config::parse(&text, &path.display().to_string())
            .map_err(|e| anyhow!("the configuration to write does not load: {e}"))?;
        std::fs::write(path, text).with_context(|| format!("writing {path:?}"))?;
    }
    if let Some(path) = &a.plot {
        let from = rec.t.len() - id.held_out_model_n.len();
        crate::plot::identification_png(
            path,
            &cfg.font_path,
            &format!(
                "identified G(s), order {}: fit {:.1} % held out",
                a.order, id.fit_percent
            ),
            &rec.t[from..],
            &rec.y[from..],
            &id.held_out_model_n,
            &motor,
        )?;
    }
    let poles: Vec<serde_json::Value> = id
        .poles
        .iter()
        .zip(&id.pole_magnitude_std)
        .map(|(p, s)| json!({"re": p.re, "im": p.im, "magnitude": p.norm(), "magnitude_std": s}))
        .collect();
    if a.json {
        let j = json!({
            "samples": {"estimate": id.samples.0, "held_out": id.samples.1, "dt_s": dt,
                "filled": filled},
            "order": a.order,
            "motor_num": id.motor_num, "motor_num_std": id.motor_num_std,
            "motor_den": id.motor_den, "motor_den_std": id.motor_den_std,
            "plant_num": plant.num.descending(), "plant_den": plant.den.descending(),
            "poles": poles,
            "dc_gain": id.dc_gain, "dc_gain_std": id.dc_gain_std,
            "fit_percent": id.fit_percent,
            "method": method,
        });
        println!("{}", serde_json::to_string_pretty(&j)?);
        return Ok(());
    }
    let pm = |v: &[f64], s: &[f64]| {
        v.iter()
            .zip(s)
            .map(|(x, e)| format!("{x:.6} ± {e:.2e}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    println!(
        "identified G(s) (order {}) from {} samples ({} held out), every {dt} s{}:",
        a.order,
        id.samples.0,
        id.samples.1,
        if filled > 0 {
            format!(
                " ({filled} skipped loop periods filled: command held for io.command_hold_ms, \
                 force interpolated)"
            )
        } else {
            String::new()
        }
    );
    match a.method {
        IdentMethod::Oe => println!(
            "  by output error from the {} start: {} iterations, the command {} sample(s) late, \
             {:.4} N RMS output error",
            method["start"].as_str().unwrap_or("?"),
            method["iterations"],
            method["delay_samples"],
            method["rms_error_n"].as_f64().unwrap_or(f64::NAN)
        ),
        IdentMethod::Riv => println!("  by refined instrumental variables"),
    }
    println!("  motor_num = [{}]", pm(&id.motor_num, &id.motor_num_std));
    println!("  motor_den = [{}]", pm(&id.motor_den, &id.motor_den_std));
    println!(
        "  DC gain {:.4} ± {:.2e} rad/s per V",
        id.dc_gain, id.dc_gain_std
    );
    for (p, s) in id.poles.iter().zip(&id.pole_magnitude_std) {
        println!(
            "  pole {:.4} {:+.4}i rad/s (|p| = {:.4} ± {:.2e})",
            p.re,
            p.im,
            p.norm(),
            s
        );
    }
    println!(
        "  P(s) = ({:?}) / ({:?})",
        plant.num.descending(),
        plant.den.descending()
    );
    println!(
        "  fit on the held-out part: {:.1} % (NRMSE)",
        id.fit_percent
    );
    if let Some(path) = &a.write_config {
        println!(
            "wrote {path:?}: the configuration with this [plant] (next: bws design --config \
             {path:?})"
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::Record;

    fn regularize_inf(r: &Record) -> Result<(f64, Record, Vec<bool>)> {
        regularize(r, f64::INFINITY)
    }

    fn record(t: &[f64]) -> Record {
        Record {
            t: t.to_vec(),
            r: t.iter().map(|x| 100.0 + x).collect(),
            y: t.iter().map(|x| 100.0 + 10.0 * x).collect(),
            u: t.iter().map(|x| 1000.0 * x).collect(),
        }
    }

    #[test]
    fn a_skipped_loop_period_is_filled_with_the_held_command() {
        // 1 ms period; the loop skipped the deadlines at 3 ms and at 7 and 8 ms.
        let t: Vec<f64> = [0, 1, 2, 4, 5, 6, 9, 10]
            .iter()
            .map(|&k| k as f64 * 1e-3)
            .chain((11..300).map(|k| k as f64 * 1e-3))
            .collect();
        let (dt, out, mask) = regularize(&record(&t), f64::INFINITY).expect("regular");
        assert!((dt - 1e-3).abs() < 1e-15);
        assert_eq!(
            mask.iter()
                .enumerate()
                .filter(|(_, f)| **f)
                .map(|(i, _)| i)
                .collect::<Vec<_>>(),
            vec![3, 7, 8]
        );
        assert_eq!(out.t.len(), 300);
        for (i, x) in out.t.iter().enumerate() {
            assert!((x - i as f64 * 1e-3).abs() < 1e-12, "t[{i}] = {x}");
        }
        // At 3 ms: the command and reference of 2 ms held, the force half-way.
        assert_eq!(out.u[3], 2.0);
        assert_eq!(out.r[3], 100.002);
        assert!((out.y[3] - 100.03).abs() < 1e-12);
        // At 7 and 8 ms: 6 ms held twice; the force at thirds.
        assert_eq!((out.u[7], out.u[8]), (6.0, 6.0));
        assert!((out.y[8] - 100.08).abs() < 1e-12);
        assert!((out.u[9] - 9.0).abs() < 1e-12);
        // A drive that holds a command one period: the second filled sample is 0 V.
        let (_, held, _) = regularize(&record(&t), 1e-3).expect("regular");
        assert_eq!((held.u[3], held.u[7], held.u[8]), (2.0, 6.0, 0.0));
    }

    #[test]
    fn records_that_cannot_be_made_regular_are_named() {
        let ms = |ks: &[f64]| ks.iter().map(|k| k * 1e-3).collect::<Vec<_>>();
        let mut base: Vec<f64> = (0..200).map(|k| k as f64).collect();
        base[100] = 100.5;
        let e = regularize_inf(&record(&ms(&base))).expect_err("half step");
        assert!(e.to_string().contains("not uniformly sampled"), "{e}");
        let gap: Vec<f64> = (0..100).chain(400..9000).map(|k| k as f64).collect();
        let e = regularize_inf(&record(&ms(&gap))).expect_err("gap");
        assert!(e.to_string().contains("300 samples missing"), "{e}");
        // Every 5th period skipped: 20 % filled.
        let sparse: Vec<f64> = (0..2000).filter(|k| k % 5 != 0).map(|k| k as f64).collect();
        let e = regularize_inf(&record(&ms(&sparse))).expect_err("too many");
        assert!(e.to_string().contains("skipped"), "{e}");
        let e = regularize_inf(&record(&ms(&[0.0, 1.0, 1.0, 2.0]))).expect_err("repeat");
        assert!(e.to_string().contains("does not increase"), "{e}");
        assert!(regularize_inf(&record(&[0.0])).is_err());
    }
}
