//! `bws identify`: the motor model `G(s)` of a unit from a recorded closed-loop excitation run
//! (`t_s,r_n,y_n,u_v` CSV, as `bws simulate --csv` writes), with the estimator of
//! [`bws_control::ident`], and optionally a `[plant]` section for the configuration.

use crate::args::IdentifyArgs;
use anyhow::{anyhow, bail, Context, Result};
use bws_config::Config;
use bws_control::ident::{identify, IdentOptions, Identification};
use bws_control::{Poly, TransferFunction};
use serde_json::json;
use std::path::Path;

/// The record's columns.
pub struct Record {
    /// Time, s.
    pub t: Vec<f64>,
    /// Reference the loop tracked, N.
    pub r: Vec<f64>,
    /// Measured force, N.
    pub y: Vec<f64>,
    /// Command, V.
    pub u: Vec<f64>,
}

/// Reads a `t_s,r_n,y_n,u_v` CSV (columns found by name, any order, others ignored).
pub fn read_csv(path: &Path) -> Result<Record> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {path:?}"))?;
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let (_, header) = lines
        .next()
        .ok_or_else(|| anyhow!("{path:?} is empty: expected the header t_s,r_n,y_n,u_v"))?;
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    let col = |name: &str| {
        names.iter().position(|n| *n == name).ok_or_else(|| {
            anyhow!(
                "{path:?} has no column {name:?} (header: {header:?}; expected t_s,r_n,y_n,u_v)"
            )
        })
    };
    let idx = [col("t_s")?, col("r_n")?, col("y_n")?, col("u_v")?];
    let mut cols: [Vec<f64>; 4] = Default::default();
    for (line_no, line) in lines {
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        for (c, &i) in idx.iter().enumerate() {
            let f = fields.get(i).ok_or_else(|| {
                anyhow!(
                    "{path:?} line {}: {} fields, column {:?} missing",
                    line_no + 1,
                    fields.len(),
                    names[i]
                )
            })?;
            let v: f64 = f.parse().map_err(|_| {
                anyhow!(
                    "{path:?} line {}: {:?} is not a number ({:?})",
                    line_no + 1,
                    f,
                    names[i]
                )
            })?;
            cols[c].push(v);
        }
    }
    let [t, r, y, u] = cols;
    Ok(Record { t, r, y, u })
}

/// The record's sample time from `t_s`, which must be uniform (within 1 %).
pub fn sample_time(t: &[f64]) -> Result<f64> {
    if t.len() < 2 {
        bail!("too short: {} samples", t.len());
    }
    let dt = (t[t.len() - 1] - t[0]) / (t.len() - 1) as f64;
    if !(dt > 0.0 && dt.is_finite()) {
        bail!(
            "t_s does not increase (from {} to {})",
            t[0],
            t[t.len() - 1]
        );
    }
    if let Some(i) = (1..t.len()).find(|&i| ((t[i] - t[i - 1]) - dt).abs() > 0.01 * dt) {
        bail!(
            "t_s is not uniformly sampled: step {} s at sample {i}, {dt} s on average (samples \
             lost? record again)",
            t[i] - t[i - 1]
        );
    }
    Ok(dt)
}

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
    let rec = read_csv(&a.csv)?;
    let dt = sample_time(&rec.t)?;
    if (dt - cfg.loop_.dt_s()).abs() > 0.01 * cfg.loop_.dt_s() {
        bail!(
            "the record is sampled every {dt} s, the configured loop every {} s: identify with \
             the configuration the run was recorded with",
            cfg.loop_.dt_s()
        );
    }
    let ctl =
        controller_that_ran(cfg).context("the controller that ran (from the configuration)")?;
    let k = cfg.plant.force_per_motor_rad();
    let opts = IdentOptions {
        order: a.order,
        ..IdentOptions::default()
    };
    let id = identify(dt, &rec.r, &rec.y, &rec.u, k, &ctl, &opts)?;
    let motor = id.motor_tf()?;
    let plant =
        TransferFunction::continuous(&motor.num * &Poly::constant(k), &motor.den * &Poly::s())?;
    if let Some(path) = &a.write_config {
        let env = std::env::var_os("BWS_CONFIG").map(std::path::PathBuf::from);
        let base = match file.or(env.as_deref()) {
            Some(f) => std::fs::read_to_string(f).with_context(|| format!("reading {f:?}"))?,
            None => bws_config::DEFAULT_TOML.to_string(),
        };
        let text = replace_plant(
            &base,
            &plant_section(cfg, &id, &a.csv.display().to_string()),
        )?;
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
            "samples": {"estimate": id.samples.0, "held_out": id.samples.1, "dt_s": dt},
            "order": a.order,
            "motor_num": id.motor_num, "motor_num_std": id.motor_num_std,
            "motor_den": id.motor_den, "motor_den_std": id.motor_den_std,
            "plant_num": plant.num.descending(), "plant_den": plant.den.descending(),
            "poles": poles,
            "dc_gain": id.dc_gain, "dc_gain_std": id.dc_gain_std,
            "fit_percent": id.fit_percent,
            "method": "refined instrumental variables, closed-loop instruments",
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
        "identified G(s) (order {}) from {} samples ({} held out), every {dt} s:",
        a.order, id.samples.0, id.samples.1
    );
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
