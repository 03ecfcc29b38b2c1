//! The offline reports' command-line front: `walking-report` and `fall-report` run their
//! scenarios ([`super::walking`], [`super::fall`]) and print a table or JSON.

use super::{fall, walking};
use anyhow::{bail, Result};
use bws_config::Config;

/// `fall-report`'s flags.
#[derive(Debug, Clone, clap::Args)]
pub struct FallArgs {
    /// Length of each of the two long walks (false-arrest check), minutes.
    #[arg(long, default_value_t = 10.0)]
    pub walk_minutes: f64,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// `walking-report`'s flags.
#[derive(Debug, Clone, clap::Args)]
pub struct WalkingArgs {
    /// Support as a fraction of body weight.
    #[arg(long, default_value_t = 0.3)]
    pub support: f64,
    /// Walking time, s.
    #[arg(long, default_value_t = 20.0)]
    pub seconds: f64,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// Prints the walking-disturbance figures of both controllers.
pub fn walking_report(cfg: &Config, w: &WalkingArgs) -> Result<()> {
    let two = walking::run(
        cfg,
        bws_config::ControllerKind::TwoDof,
        w.support,
        w.seconds,
    )?;
    let pid = walking::run(cfg, bws_config::ControllerKind::Pid, w.support, w.seconds)?;
    if w.json {
        let f = |x: &walking::WalkingFigures| {
            serde_json::json!({
                "setpoint_n": x.setpoint_n,
                "rms_error_pct": x.rms_error_pct,
                "peak_error_pct": x.peak_error_pct,
                "standing_rms_error_pct": x.standing_rms_error_pct,
                "max_command_v": x.max_command_v,
                "saturated_samples": x.saturated_samples,
            })
        };
        println!(
            "{}",
            serde_json::to_string_pretty(
                &serde_json::json!({ "twodof": f(&two), "pid": f(&pid) })
            )?
        );
    } else {
        println!(
            "walking at {:.0} % of {} kg ({:.1} N), cadence {} steps/s, amplitude {} m, {} s at \
             {} Hz",
            w.support * 100.0,
            cfg.patient.mass_kg,
            two.setpoint_n,
            cfg.patient.cadence_steps_per_s,
            cfg.patient.amplitude_m,
            w.seconds,
            cfg.loop_.rate_hz
        );
        println!(
            "{:<10}{:>14}{:>14}{:>16}{:>14}",
            "", "RMS error %", "peak error %", "standing RMS %", "max |u| V"
        );
        for (n, x) in [("2-DOF", &two), ("PID", &pid)] {
            println!(
                "{n:<10}{:>14.3}{:>14.3}{:>16.3}{:>14.3}",
                x.rms_error_pct, x.peak_error_pct, x.standing_rms_error_pct, x.max_command_v
            );
        }
        println!(
            "reference commercial system: 2.2 % RMS, 7.2 % peak; aim: below 1 % RMS and 3 % peak"
        );
    }
    Ok(())
}

fn fall_json(f: &fall::FallFigures) -> serde_json::Value {
    serde_json::json!({
        "support_n": f.support_n, "weight_n": f.weight_n, "detected_s": f.detected_s,
        "drop_at_detection_m": f.drop_at_detection_m, "max_drop_m": f.max_drop_m,
        "peak_force_n": f.peak_force_n, "peak_over_bw": f.peak_over_bw(),
        "final_drop_m": f.final_drop_m, "final_force_n": f.final_force_n,
        "other_faults": bws_messages::flags::names(f.other_faults),
        "final_state": f.final_state, "lowered_after_s": f.lowered_after_s,
        "lowering_peak_force_n": f.lowering_peak_force_n,
    })
}

/// Prints the fall-arrest figures of the dynamic patient.
pub fn fall_report(cfg: &Config, a: &FallArgs) -> Result<()> {
    if !(a.walk_minutes > 0.0 && a.walk_minutes.is_finite()) {
        bail!("--walk-minutes = {} must be > 0", a.walk_minutes);
    }
    let r = fall::report(cfg, a.walk_minutes * 60.0)?;
    let p = fall::physics(cfg, 0.3);
    if a.json {
        let falls: Vec<_> = r
            .falls
            .iter()
            .map(|(sf, off, on)| {
                serde_json::json!({
                    "support_fraction": sf,
                    "without_arrest": fall_json(off),
                    "with_arrest": fall_json(on),
                })
            })
            .collect();
        let tradeoff: Vec<_> = r
            .tradeoff
            .iter()
            .map(|(share, f)| {
                serde_json::json!({"catch_payout_share": share, "figures": fall_json(f)})
            })
            .collect();
        let walks: Vec<_> = r
            .walks
            .iter()
            .map(|(c, amp, f)| {
                serde_json::json!({
                    "cadence_steps_per_s": c,
                    "amplitude_m": amp,
                    "minutes": a.walk_minutes,
                    "false_arrest": f.detected_s.is_some(),
                    "figures": fall_json(f),
                })
            })
            .collect();
        let j = serde_json::json!({
            "falls": falls,
            "tradeoff": tradeoff,
            "stumble": fall_json(&r.stumble),
            "sit_and_stand": fall_json(&r.sit),
            "walks": walks,
            "lowered": fall_json(&r.lowered),
            "physics_at_30_pct": {"stretch_m": p.stretch_m, "travel_m": p.travel_m,
                "spring_max_n": p.spring_max_n, "end_stop_sag_m": p.end_stop_sag_m,
                "step_peak_n": p.step_peak_n},
        });
        println!("{}", serde_json::to_string_pretty(&j)?);
        return Ok(());
    }
    let w = cfg.patient.weight_n();
    println!(
        "falls of a {} kg patient ({w:.0} N), legs giving way over {} s, at {} Hz; true force \
         and height",
        cfg.patient.mass_kg, cfg.patient.fall_time_s, cfg.loop_.rate_hz
    );
    let det = |f: &fall::FallFigures| match (f.detected_s, f.drop_at_detection_m) {
        (Some(t), Some(d)) => format!("{:.0} ms, {:.1} cm", (t - 0.5) * 1000.0, d * 100.0),
        _ => "not detected".into(),
    };
    println!(
        "{:<8}{:<16}{:>22}{:>12}{:>18}{:>14}",
        "support", "", "detected after", "max drop", "peak force", "final drop"
    );
    for (sf, off, on) in &r.falls {
        for (name, f) in [("as before", off), ("arrest", on)] {
            println!(
                "{:<8}{:<16}{:>22}{:>9.1} cm{:>11.0} N {:.2} W{:>11.1} cm",
                format!("{:.0} %", sf * 100.0),
                name,
                det(f),
                f.max_drop_m * 100.0,
                f.peak_force_n,
                f.peak_over_bw(),
                f.final_drop_m * 100.0
            );
        }
    }
    println!(
        "catch trade-off at 30 % (fall.catch_payout_share: how much of the body's speed \
     the winch pays out while catching):"
    );
    for (share, f) in &r.tradeoff {
        println!(
            "  share {share:.1}: max drop {:.1} cm, peak {:.0} N = {:.2} × body weight",
            f.max_drop_m * 100.0,
            f.peak_force_n,
            f.peak_over_bw()
        );
    }
    println!(
        "why not 10 cm and 1.3 × body weight here: at 30 % the spring is stretched {:.3} m of \
         its {:.3} m travel ({:.0} N at the end), so {:.0} N of the weight lands on the end \
         stop ({:.0} N/m, {:.1} cm of sag); a held cable loaded that way peaks at {:.0} N = \
         {:.2} × body weight (undamped step load) even with no speed at contact, and the winch \
         (about 35 ms to change speed) cannot pay out fast enough on a stop that stiff to \
         soften it",
        p.stretch_m,
        p.travel_m,
        p.spring_max_n,
        w - p.spring_max_n,
        cfg.sea.end_stop_n_per_m,
        p.end_stop_sag_m * 100.0,
        p.step_peak_n,
        p.step_peak_n / w
    );
    println!(
        "stumble ({} s without leg force): {}; max drop {:.1} cm, peak {:.0} N",
        cfg.patient.stumble_time_s,
        det(&r.stumble),
        r.stumble.max_drop_m * 100.0,
        r.stumble.peak_force_n
    );
    println!(
        "sit down {} m over {} s and stand up: {}; other faults {:?}",
        cfg.patient.sit_depth_m,
        cfg.patient.sit_time_s,
        if r.sit.detected_s.is_some() {
            "FALSE ARREST"
        } else {
            "no arrest"
        },
        bws_messages::flags::names(r.sit.other_faults)
    );
    for (c, amp, f) in &r.walks {
        println!(
            "walking {} min at {c} steps/s, {amp} m: {}; other faults {:?}",
            a.walk_minutes,
            if f.detected_s.is_some() {
                "FALSE ARREST"
            } else {
                "no arrest"
            },
            bws_messages::flags::names(f.other_faults)
        );
    }
    let l = &r.lowered;
    println!(
        "lowering at 5 cm/s after the arrest: on the floor after {}, peak force while lowering \
         {:.0} N, final force {:.0} N",
        l.lowered_after_s
            .map(|t| format!("{t:.1} s"))
            .unwrap_or_else(|| "never".into()),
        l.lowering_peak_force_n,
        l.final_force_n
    );
    Ok(())
}
