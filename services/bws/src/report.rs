//! Formatting of results as text and JSON (shared by every subcommand).

use bws_control::analysis::{pole_pairs, LoopAnalysis, Margins};
use bws_control::metrics::{SignalMetrics, StepMetrics};
use bws_control::{Poly, C64};
use serde_json::{json, Value};

/// Coefficients in descending powers.
pub fn coeffs(p: &Poly) -> Value {
    json!(p.descending())
}

/// A finite number, or null for "infinite / not applicable".
pub fn opt(v: Option<f64>) -> Value {
    match v {
        Some(x) if x.is_finite() => json!(x),
        _ => Value::Null,
    }
}

/// Margins as JSON (null = infinite or absent).
pub fn margins_json(m: &Margins) -> Value {
    json!({
        "gain_margin_db": opt(m.gain_margin_db),
        "phase_crossover_rad_s": opt(m.phase_crossover_rad_s),
        "gain_reduction_margin_db": opt(m.gain_reduction_margin_db),
        "phase_margin_deg": opt(m.phase_margin_deg),
        "crossover_rad_s": opt(m.crossover_rad_s),
        "peak_sensitivity": m.peak_sensitivity,
        "peak_sensitivity_rad_s": m.peak_sensitivity_rad_s,
    })
}

/// Poles as `[[re, im], ...]`.
pub fn poles_json(p: &[C64]) -> Value {
    json!(pole_pairs(p))
}

/// Step and signal metrics with the documented keys.
pub fn metrics_json(step: Option<&StepMetrics>, sig: &SignalMetrics) -> Value {
    json!({
        "rise_time_10_90_s": opt(step.and_then(|m| m.rise_time_10_90_s)),
        "time_to_90_s": opt(step.and_then(|m| m.time_to_90_s)),
        "settling_time_2pct_s": opt(step.and_then(|m| m.settling_time_2pct_s)),
        "overshoot_n": opt(step.map(|m| m.overshoot_n)),
        "overshoot_pct": opt(step.map(|m| m.overshoot_pct)),
        "steady_state_n": opt(step.map(|m| m.steady_state_n)),
        "steady_state_error_n": opt(step.map(|m| m.steady_state_error_n)),
        "rms_error_n": sig.rms_error_n,
        "max_abs_error_n": sig.max_abs_error_n,
        "rms_u_v": sig.rms_u_v,
        "energy_u_v2s": sig.energy_u_v2s,
        "max_abs_u_v": sig.max_abs_u_v,
    })
}

/// `x` with `digits` significant figures, or `-` when absent.
pub fn num(v: Option<f64>) -> String {
    match v {
        Some(x) if x.is_finite() => format!("{x:.4}"),
        Some(_) => "inf".into(),
        None => "-".into(),
    }
}

/// Descending coefficients, space separated, in scientific notation.
pub fn coeffs_text(p: &Poly) -> String {
    p.descending()
        .iter()
        .map(|c| format!("{c:.8e}"))
        .collect::<Vec<_>>()
        .join(" ")
}

/// Poles as text lines.
pub fn poles_text(p: &[C64]) -> String {
    pole_pairs(p)
        .iter()
        .map(|[re, im]| {
            if *im == 0.0 {
                format!("{re:.6}")
            } else {
                format!("{re:.6} {im:+.6}j")
            }
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// Margins as one text line.
pub fn margins_text(m: &Margins) -> String {
    format!(
        "GM {} dB (at {} rad/s), gain-reduction margin {} dB, PM {} deg at crossover {} rad/s, \
         Ms {:.4} at {:.3} rad/s",
        num(m.gain_margin_db),
        num(m.phase_crossover_rad_s),
        num(m.gain_reduction_margin_db),
        num(m.phase_margin_deg),
        num(m.crossover_rad_s),
        m.peak_sensitivity,
        m.peak_sensitivity_rad_s
    )
}

/// Step and signal metrics as text lines.
pub fn metrics_text(step: Option<&StepMetrics>, sig: &SignalMetrics) -> String {
    let mut s = String::new();
    if let Some(m) = step {
        s += &format!("rise time 10-90 %     {} s\n", num(m.rise_time_10_90_s));
        s += &format!("time to 90 %          {} s\n", num(m.time_to_90_s));
        s += &format!("settling time 2 %     {} s\n", num(m.settling_time_2pct_s));
        s += &format!(
            "overshoot             {:.4} N ({:.2} %)\n",
            m.overshoot_n, m.overshoot_pct
        );
        s += &format!(
            "steady state          {:.4} N (error {:.2e} N)\n",
            m.steady_state_n, m.steady_state_error_n
        );
    }
    s += &format!(
        "RMS tracking error    {:.4} N (max {:.4} N)\n",
        sig.rms_error_n, sig.max_abs_error_n
    );
    s += &format!("RMS command           {:.4} V\n", sig.rms_u_v);
    s += &format!("command energy        {:.4} V^2 s\n", sig.energy_u_v2s);
    s += &format!("max |command|         {:.4} V", sig.max_abs_u_v);
    s
}

/// Loop analysis as JSON.
pub fn analysis_json(a: &LoopAnalysis) -> Value {
    let max_radius = a
        .closed_loop_poles
        .iter()
        .map(|p| p.norm())
        .fold(0.0, f64::max);
    let max_re = a
        .closed_loop_poles
        .iter()
        .map(|p| p.re)
        .fold(f64::NEG_INFINITY, f64::max);
    json!({
        "closed_loop_poles": poles_json(&a.closed_loop_poles),
        "stable": a.stable,
        "max_pole_radius": max_radius,
        "max_pole_real_part": max_re,
        "margins": margins_json(&a.margins),
    })
}
