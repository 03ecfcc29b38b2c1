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
        "held_drop_m": f.held_drop_m, "speed_at_detection_m_per_s": f.speed_at_detection_m_per_s,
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
        let rows: Vec<_> = r
            .support_rows
            .iter()
            .map(|x| {
                serde_json::json!({
                    "support_fraction": x.support_fraction, "mass_kg": x.mass_kg,
                    "configured": x.configured.as_ref().map(fall_json),
                    "take_up": x.take_up.as_ref().map(fall_json),
                    "take_up_per_s": fall::TABLE_TAKE_UP_PER_S,
                    "bound_m": x.bound_m,
                })
            })
            .collect();
        let sits: Vec<_> = r
            .sits
            .iter()
            .map(|(sf, m, walking, f)| {
                serde_json::json!({"support_fraction": sf, "mass_kg": m, "from_walking": walking,
                    "figures": fall_json(f)})
            })
            .collect();
        let entries: Vec<_> = r
            .entries
            .iter()
            .map(|(w, e, f)| {
                serde_json::json!({"world_kg": w, "entered_kg": e, "figures": fall_json(f)})
            })
            .collect();
        let j = serde_json::json!({
            "low_support": rows,
            "unannounced_sits": sits,
            "entered_weight": entries,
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
        "announced sit (support at the pretension, {} N): sit down {} m over {} s and stand up: \
         {}; other faults {:?}",
        cfg.supervisor.pretension_n,
        cfg.patient.sit_depth_m,
        cfg.patient.sit_time_s,
        if r.sit.detected_s.is_some() {
            "FALSE ARREST"
        } else {
            "no arrest"
        },
        bws_messages::flags::names(r.sit.other_faults)
    );
    println!(
        "unannounced sits (fall limit {:.0} cm), held, then lowered at 5 cm/s onto the seat:",
        cfg.fall.default_limit_m * 100.0
    );
    println!(
        "  {:<8}{:>7}{:<10}{:>14}{:>14}{:>12}{:>16}",
        "support", "mass", " from", "held at", "held drop", "peak", "after lowering"
    );
    for (sf, m, walking, f) in &r.sits {
        println!(
            "  {:<8}{:>4} kg {:<9}{:>11.1} cm{:>11.1} cm{:>8.2} W{:>13.1} cm",
            format!("{:.0} %", sf * 100.0),
            m,
            if *walking { "walking" } else { "standing" },
            f.drop_at_detection_m.unwrap_or(f64::NAN) * 100.0,
            f.held_drop_m * 100.0,
            f.peak_over_bw(),
            f.final_drop_m * 100.0
        );
    }
    println!("a fall at 220 N of a 95 kg patient, by the weight the therapist entered:");
    for (w, e, f) in &r.entries {
        println!(
            "  entered {e:>5.0} kg ({:+4.0} %): max drop {:.1} cm, peak {:.2} × body weight, \
             final drop {:.1} cm",
            (e / w - 1.0) * 100.0,
            f.max_drop_m * 100.0,
            f.peak_over_bw(),
            f.final_drop_m * 100.0
        );
    }
    println!(
        "falls at low support (legs giving way over {} s): the configured arrest \
         (fall.catch_take_up_per_s = {}), with the take-up at {} /s, and the least drop the \
         physics allow (winch at {:.2} m/s from detection, force at most {} % of body weight, \
         no impact)",
        cfg.patient.fall_time_s,
        cfg.fall.catch_take_up_per_s,
        fall::TABLE_TAKE_UP_PER_S,
        crate::engine::cable_speed_per_volt(&cfg.plant)? * cfg.limits.max_command_v,
        cfg.fall.peak_force_pct_bw
    );
    println!(
        "  {:<8}{:>7}{:>20}{:>20}{:>11}",
        "support", "mass", "configured", "take-up", "bound"
    );
    for x in &r.support_rows {
        let cell = |f: &Option<fall::FallFigures>| match f {
            Some(f) => format!("{:.1} cm {:.2} W", f.max_drop_m * 100.0, f.peak_over_bw()),
            None => "above max_support_n".into(),
        };
        println!(
            "  {:<8}{:>4} kg{:>20}{:>20}{:>11}",
            format!("{:.0} %", x.support_fraction * 100.0),
            x.mass_kg,
            cell(&x.configured),
            cell(&x.take_up),
            x.bound_m
                .map(|b| format!("{:.1} cm", b * 100.0))
                .unwrap_or_else(|| "-".into())
        );
    }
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
