//! Choosing `rho` to meet step-response targets.
//!
//! With the 2-DOF design the reference-to-force map is `b d_rho(0) / (b(0) d_rho)`
//! ([`crate::twodof`]): `lambda` and `kappa` cancel out of it, so the tracking response, and
//! with it every step-response figure, is a function of `rho` alone (for a fixed plant).
//! The command's response to a reference step is `a d_rho(0) / (b(0) d_rho)`, whose initial
//! jump is the largest command for plants with relative degree one or more: `|u(0+)| = |Δr| /
//! rho` for the SEA plant. A larger `rho` means a gentler command and a slower response.
//!
//! The search therefore looks for the **largest** `rho` (least control effort) such that the
//! time to 90 % is at most the target and, when given, the overshoot and the peak command are
//! within their limits: a log-spaced scan over `rho` in `[1e-6, 1e6]`, then bisection on the
//! boundary. The figures are computed from the exact continuous step response (matrix
//! exponential), so they do not depend on a sample time.

use crate::error::{positive, ControlError, Result};
use crate::metrics::{signal_metrics, step_metrics, StepMetrics};
use crate::poly::Poly;
use crate::sim::step_response;
use crate::spectral::spectral_factor;
use crate::tf::TransferFunction;

/// What the tracking response must achieve.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TuneTargets {
    /// Longest acceptable time from the step to 90 % of it, s.
    pub time_to_90_s: f64,
    /// Largest acceptable overshoot, %, if any.
    pub max_overshoot_pct: Option<f64>,
    /// Largest acceptable |u| for a step of `step_n`, V, if any.
    pub max_abs_u_v: Option<f64>,
    /// Step size the command limit refers to, N.
    pub step_n: f64,
}

/// The chosen `rho` and what it achieves.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TuneResult {
    /// The largest `rho` that meets every target.
    pub rho: f64,
    /// Step-response figures of the exact continuous tracking response.
    pub metrics: StepMetrics,
    /// Largest |u| for the step, V.
    pub max_abs_u_v: f64,
    /// How many values of `rho` were evaluated.
    pub evaluations: usize,
}

/// Search range for `rho`.
pub const RHO_RANGE: (f64, f64) = (1e-6, 1e6);

/// Step figures for one `rho`: `(metrics, max |u|)`.
pub fn evaluate(plant: &TransferFunction, rho: f64, step_n: f64) -> Result<(StepMetrics, f64)> {
    positive("rho", rho)?;
    let (a, b) = (&plant.den, &plant.num);
    if b.coeff(0) == 0.0 || b.degree() >= a.degree() {
        return Err(ControlError::InvalidModel {
            what: "plant",
            reason: "needs a strictly proper plant with b(0) != 0".into(),
        });
    }
    let f = &(&a.compose_neg() * a).scale(rho * rho) + &(&b.compose_neg() * b);
    let d_rho = spectral_factor(&f)?;
    let t0 = d_rho.coeff(0) / b.coeff(0);
    let y_tf = TransferFunction::continuous(b.scale(t0), d_rho.clone())?;
    let u_tf = TransferFunction::continuous(a.scale(t0), d_rho.clone())?;
    // Horizon: 40 time constants of the slowest closed-loop pole, sampled finely enough for
    // the fastest one.
    let roots = d_rho.roots()?;
    let slow = roots
        .iter()
        .map(|r| r.re.abs())
        .fold(f64::INFINITY, f64::min);
    let fast = roots.iter().map(|r| r.norm()).fold(0.0, f64::max);
    let horizon = 40.0 / slow;
    // at most 100 000 samples even when the time scales are far apart (extreme rho)
    let dt = (horizon / 8_000.0).min(0.1 / fast).max(horizon / 100_000.0);
    let (t, y) = step_response(&y_tf, step_n, dt, horizon)?;
    let (_, u) = step_response(&u_tf, step_n, dt, horizon)?;
    let m = step_metrics(&t, &y, 0.0, 0.0, step_n)
        .ok_or_else(|| ControlError::InvalidSimulation("zero step".into()))?;
    let umax = signal_metrics(&y, &y, &u, dt).max_abs_u_v;
    Ok((m, umax))
}

/// Finds the largest `rho` meeting `targets` for `plant`.
pub fn tune_rho(plant: &TransferFunction, targets: &TuneTargets) -> Result<TuneResult> {
    positive("target_time_to_90_s", targets.time_to_90_s)?;
    positive("step_n", targets.step_n)?;
    if let Some(o) = targets.max_overshoot_pct {
        crate::error::non_negative("target_overshoot_pct", o)?;
    }
    if let Some(u) = targets.max_abs_u_v {
        positive("max_u_v", u)?;
    }
    let mut evaluations = 0;
    let mut ok = |rho: f64| -> Result<(bool, StepMetrics, f64)> {
        evaluations += 1;
        let (m, umax) = evaluate(plant, rho, targets.step_n)?;
        let fast = m.time_to_90_s.is_some_and(|t| t <= targets.time_to_90_s);
        let os = targets
            .max_overshoot_pct
            .is_none_or(|o| m.overshoot_pct <= o);
        let u = targets.max_abs_u_v.is_none_or(|u| umax <= u);
        Ok((fast && os && u, m, umax))
    };
    let (lo, hi) = RHO_RANGE;
    const GRID: usize = 49;
    let grid: Vec<f64> = (0..GRID)
        .map(|i| lo * (hi / lo).powf(i as f64 / (GRID - 1) as f64))
        .collect();
    let mut results = Vec::with_capacity(GRID);
    for &rho in &grid {
        results.push(ok(rho)?);
    }
    // Largest feasible grid point, then bisect between it and its infeasible right neighbour.
    let Some(best) = (0..GRID).rev().find(|&i| results[i].0) else {
        let fastest = results
            .iter()
            .filter_map(|r| r.1.time_to_90_s)
            .fold(f64::INFINITY, f64::min);
        let least_os = results
            .iter()
            .filter(|r| r.1.time_to_90_s.is_some_and(|t| t <= targets.time_to_90_s))
            .map(|r| r.1.overshoot_pct)
            .fold(f64::INFINITY, f64::min);
        let why = if fastest > targets.time_to_90_s {
            format!(
                "time to 90 % of {} s is faster than any rho in [{lo:e}, {hi:e}] reaches \
                 (fastest {fastest:.4} s)",
                targets.time_to_90_s
            )
        } else if targets.max_overshoot_pct.is_some_and(|o| least_os > o) {
            format!(
                "every rho fast enough for {} s overshoots more than {} % (least {least_os:.2} %)",
                targets.time_to_90_s,
                targets.max_overshoot_pct.unwrap_or(0.0)
            )
        } else {
            format!(
                "no rho fast enough for {} s keeps |u| <= {} V on a {} N step (u(0+) = step/rho)",
                targets.time_to_90_s,
                targets.max_abs_u_v.unwrap_or(0.0),
                targets.step_n
            )
        };
        return Err(ControlError::TargetsUnreachable(why));
    };
    let (mut a, mut b) = (
        grid[best],
        if best + 1 < GRID {
            grid[best + 1]
        } else {
            grid[best]
        },
    );
    let mut keep = results[best];
    let mut keep_rho = a;
    if best + 1 < GRID {
        for _ in 0..60 {
            let mid = (a * b).sqrt();
            let r = ok(mid)?;
            if r.0 {
                a = mid;
                keep = r;
                keep_rho = mid;
            } else {
                b = mid;
            }
            if b / a < 1.0 + 1e-9 {
                break;
            }
        }
    }
    Ok(TuneResult {
        rho: keep_rho,
        metrics: keep.1,
        max_abs_u_v: keep.2,
        evaluations,
    })
}

/// Helper for tests and callers: the plant `k/(s (s + a))`.
pub fn double_integrator_like(k: f64, a: f64) -> Result<TransferFunction> {
    TransferFunction::continuous(Poly::constant(k), Poly::new(vec![0.0, a, 1.0]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::SeaParams;

    #[test]
    fn meets_a_time_target_at_the_boundary() {
        let p = SeaParams::default().plant().expect("plant");
        let t = TuneTargets {
            time_to_90_s: 0.1,
            max_overshoot_pct: None,
            max_abs_u_v: None,
            step_n: 10.0,
        };
        let r = tune_rho(&p, &t).expect("tune");
        let t90 = r.metrics.time_to_90_s.expect("t90");
        assert!(t90 <= 0.1 && t90 > 0.1 * (1.0 - 1e-6), "{t90}");
        // slightly larger rho misses the target: it really is the largest
        let (m, _) = evaluate(&p, r.rho * 1.01, 10.0).expect("eval");
        assert!(m.time_to_90_s.expect("t90") > 0.1);
        // u(0+) = step / rho for this plant
        assert!((r.max_abs_u_v - 10.0 / r.rho).abs() < 1e-3 * r.max_abs_u_v);
    }

    #[test]
    fn command_limit_forces_a_slower_design_or_fails() {
        let p = SeaParams::default().plant().expect("plant");
        // |u| <= 10 V on a 10 N step needs rho >= 1
        let t = TuneTargets {
            time_to_90_s: 1.0,
            max_overshoot_pct: None,
            max_abs_u_v: Some(10.0),
            step_n: 10.0,
        };
        let r = tune_rho(&p, &t).expect("tune");
        assert!(r.rho >= 1.0 - 1e-6 && r.max_abs_u_v <= 10.0);
        let t = TuneTargets {
            time_to_90_s: 0.001,
            ..t
        };
        let e = tune_rho(&p, &t).expect_err("too fast with 10 V");
        assert!(e.to_string().contains("|u|"), "{e}");
    }

    #[test]
    fn impossible_targets_say_why() {
        let p = SeaParams::default().plant().expect("plant");
        let t = TuneTargets {
            time_to_90_s: 1e-7,
            max_overshoot_pct: None,
            max_abs_u_v: None,
            step_n: 10.0,
        };
        assert!(tune_rho(&p, &t)
            .expect_err("fast")
            .to_string()
            .contains("faster than any rho"));
        let t = TuneTargets {
            time_to_90_s: 0.05,
            max_overshoot_pct: Some(0.0),
            max_abs_u_v: None,
            step_n: 10.0,
        };
        assert!(tune_rho(&p, &t)
            .expect_err("overshoot")
            .to_string()
            .contains("overshoots"));
        assert!(tune_rho(
            &p,
            &TuneTargets {
                time_to_90_s: -1.0,
                ..t
            }
        )
        .is_err());
    }

    #[test]
    fn second_order_plant_analytic_limit() {
        // For small rho, d_rho of k/(s(s+a)) tends to the 2nd-order Butterworth with
        // wn = sqrt(k/rho): overshoot 4.32 %.
        let p = double_integrator_like(100.0, 1.0).expect("plant");
        let (m, _) = evaluate(&p, 1e-6, 1.0).expect("eval");
        assert!(
            (m.overshoot_pct - 100.0 * (-std::f64::consts::PI).exp()).abs() < 0.05,
            "{}",
            m.overshoot_pct
        );
    }
}
