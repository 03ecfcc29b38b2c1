//! Response metrics: step-response figures (rise, settling, overshoot, steady state) and
//! effort/accuracy figures (RMS error, RMS and energy of the command, peak command); and the
//! [`quantile`] every report of timing or latency uses.
//!
//! Crossing times are interpolated linearly between samples, so they do not snap to the grid.

/// Figures of the response to a reference step `r0 -> r1` at `t0`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepMetrics {
    /// 10 % to 90 % rise time, s (`None` if 90 % is never reached).
    pub rise_time_10_90_s: Option<f64>,
    /// Time from the step instant to 90 % of the change, s.
    pub time_to_90_s: Option<f64>,
    /// 2 % settling time from the step instant: the last exit from the ±2 % band, s
    /// (`None` if the response is outside the band at the end of the record).
    pub settling_time_2pct_s: Option<f64>,
    /// Largest excursion beyond the final reference, in the direction of the step, N (>= 0).
    pub overshoot_n: f64,
    /// Overshoot relative to the step size, %.
    pub overshoot_pct: f64,
    /// Mean output over the last 10 % of the record, N.
    pub steady_state_n: f64,
    /// `r1 - steady_state_n`, N.
    pub steady_state_error_n: f64,
}

/// Accuracy and effort over a whole record.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SignalMetrics {
    /// RMS of `r - y`, N.
    pub rms_error_n: f64,
    /// Largest `|r - y|`, N.
    pub max_abs_error_n: f64,
    /// RMS of the command, V.
    pub rms_u_v: f64,
    /// Energy of the command `int u^2 dt`, V^2 s.
    pub energy_u_v2s: f64,
    /// Largest `|u|`, V.
    pub max_abs_u_v: f64,
}

/// Time at which the segment from `(t0, y0)` to `(t1, y1)` crosses `level`.
fn interpolate(t0: f64, y0: f64, t1: f64, y1: f64, level: f64) -> f64 {
    if y1 == y0 {
        t1
    } else {
        t0 + (level - y0) * (t1 - t0) / (y1 - y0)
    }
}

/// Step metrics of samples `(t, y)` for a step `r0 -> r1` at `t0`. `None` when `r0 == r1` or no
/// sample lies at or after `t0`.
pub fn step_metrics(t: &[f64], y: &[f64], t0: f64, r0: f64, r1: f64) -> Option<StepMetrics> {
    let delta = r1 - r0;
    if delta == 0.0 || !delta.is_finite() {
        return None;
    }
    let start = t.iter().position(|&ti| ti >= t0)?;
    let (t, y) = (&t[start..], &y[start..]);
    let sgn = delta.signum();
    // Progress in units of the step: 0 at r0, 1 at r1.
    let frac = |v: f64| (v - r0) / delta;
    let first_crossing = |level: f64| -> Option<f64> {
        if frac(y[0]) >= level {
            return Some(t[0]);
        }
        (1..y.len())
            .find(|&i| frac(y[i]) >= level)
            .map(|i| interpolate(t[i - 1], frac(y[i - 1]), t[i], frac(y[i]), level))
    };
    let t10 = first_crossing(0.1);
    let t90 = first_crossing(0.9);
    let band = 0.02 * delta.abs();
    let outside = |v: f64| (v - r1).abs() > band;
    let settling = match (0..y.len()).rev().find(|&i| outside(y[i])) {
        None => Some(0.0),
        Some(i) if i + 1 == y.len() => None,
        Some(i) => {
            let (a, b) = (y[i], y[i + 1]);
            let level = if a > r1 { r1 + band } else { r1 - band };
            Some(interpolate(t[i], a, t[i + 1], b, level) - t0)
        }
    };
    let peak = y
        .iter()
        .map(|&v| (v - r1) * sgn)
        .fold(f64::NEG_INFINITY, f64::max);
    let overshoot = peak.max(0.0);
    let tail = (y.len() / 10).max(1);
    let steady = y[y.len() - tail..].iter().sum::<f64>() / tail as f64;
    Some(StepMetrics {
        rise_time_10_90_s: match (t10, t90) {
            (Some(a), Some(b)) => Some(b - a),
            _ => None,
        },
        time_to_90_s: t90.map(|x| x - t0),
        settling_time_2pct_s: settling,
        overshoot_n: overshoot,
        overshoot_pct: 100.0 * overshoot / delta.abs(),
        steady_state_n: steady,
        steady_state_error_n: r1 - steady,
    })
}

/// The RMS and the peak of a signal, accumulated sample by sample (nothing stored, so it
/// serves long simulations as well as recorded slices). Empty: both 0.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ErrorStats {
    n: usize,
    sum_sq: f64,
    peak: f64,
}

impl ErrorStats {
    /// The statistics of `values`.
    pub fn of(values: impl IntoIterator<Item = f64>) -> Self {
        let mut s = Self::default();
        for v in values {
            s.add(v);
        }
        s
    }

    /// Adds one sample.
    pub fn add(&mut self, v: f64) {
        self.n += 1;
        self.sum_sq += v * v;
        self.peak = self.peak.max(v.abs());
    }

    /// Samples added.
    pub fn count(&self) -> usize {
        self.n
    }

    /// Root mean square.
    pub fn rms(&self) -> f64 {
        if self.n == 0 {
            0.0
        } else {
            (self.sum_sq / self.n as f64).sqrt()
        }
    }

    /// Largest magnitude.
    pub fn peak(&self) -> f64 {
        self.peak
    }

    /// Sum of squares (times the sample time: the energy of a command).
    pub fn sum_sq(&self) -> f64 {
        self.sum_sq
    }
}

/// RMS error, command RMS, energy and peak over a record sampled every `dt_s`.
pub fn signal_metrics(r: &[f64], y: &[f64], u: &[f64], dt_s: f64) -> SignalMetrics {
    let e = ErrorStats::of(r.iter().zip(y).map(|(a, b)| a - b));
    let u = ErrorStats::of(u.iter().copied());
    SignalMetrics {
        rms_error_n: e.rms(),
        max_abs_error_n: e.peak(),
        rms_u_v: u.rms(),
        energy_u_v2s: u.sum_sq() * dt_s,
        max_abs_u_v: u.peak(),
    }
}

/// The `q` quantile (0..=1) of `xs` by nearest rank: the smallest value with at least a
/// share `q` of the values at or below it (so the 0.99 quantile of 1..=100 is 99, the 0.5
/// quantile 50; any `q` at or below `1/n` gives the smallest). Sorts `xs` in place (no
/// allocation); `None` when `xs` is empty or `q` is not within 0..=1.
pub fn quantile(xs: &mut [f64], q: f64) -> Option<f64> {
    if xs.is_empty() || !(0.0..=1.0).contains(&q) {
        return None;
    }
    xs.sort_by(f64::total_cmp);
    let rank = ((q * xs.len() as f64).ceil() as usize).clamp(1, xs.len());
    Some(xs[rank - 1])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_by_nearest_rank() {
        // 1..=100 shuffled: the k % quantile is k.
        let mut xs: Vec<f64> = (1..=100).map(|i| f64::from((i * 37) % 100 + 1)).collect();
        assert_eq!(quantile(&mut xs, 0.99), Some(99.0));
        assert_eq!(quantile(&mut xs, 0.5), Some(50.0));
        assert_eq!(quantile(&mut xs, 1.0), Some(100.0));
        assert_eq!(quantile(&mut xs, 0.0), Some(1.0));
        assert_eq!(quantile(&mut xs, 0.001), Some(1.0));
        // Three values: the median is the middle one, p99 the largest.
        assert_eq!(quantile(&mut [3.0, 1.0, 2.0], 0.5), Some(2.0));
        assert_eq!(quantile(&mut [3.0, 1.0, 2.0], 0.99), Some(3.0));
        assert_eq!(quantile(&mut [], 0.5), None);
        assert_eq!(quantile(&mut [1.0], 1.5), None);
        assert_eq!(quantile(&mut [1.0], f64::NAN), None);
    }

    #[test]
    fn error_stats_by_hand() {
        let s = ErrorStats::of([3.0, -4.0]);
        assert_eq!(s.count(), 2);
        assert!((s.rms() - 12.5f64.sqrt()).abs() < 1e-15);
        assert_eq!(s.peak(), 4.0);
        assert_eq!(s.sum_sq(), 25.0);
        // A constant magnitude: RMS = peak; otherwise RMS < peak.
        let c = ErrorStats::of([2.0, -2.0, 2.0]);
        assert!((c.rms() - c.peak()).abs() < 1e-15);
        assert!(s.rms() < s.peak());
        // A sine's RMS is its amplitude over sqrt(2) (whole periods).
        let n = 10_000;
        let sine = ErrorStats::of((0..n).map(|k| 3.0 * (2.0 * PI_ * k as f64 / n as f64).sin()));
        assert!((sine.rms() - 3.0 / 2f64.sqrt()).abs() < 1e-9);
        assert_eq!(ErrorStats::default().rms(), 0.0);
    }

    const PI_: f64 = std::f64::consts::PI;

    #[test]
    fn first_order_step_by_hand() {
        // y = 1 - e^{-t/tau}: t10 = tau ln(10/9), t90 = tau ln 10, rise = tau ln 9,
        // 2 % settling = tau ln 50, no overshoot.
        let tau = 0.1;
        let dt = 1e-5;
        let t: Vec<f64> = (0..200_000).map(|k| k as f64 * dt).collect();
        let y: Vec<f64> = t.iter().map(|&x| 10.0 * (1.0 - (-x / tau).exp())).collect();
        let m = step_metrics(&t, &y, 0.0, 0.0, 10.0).expect("metrics");
        assert!((m.rise_time_10_90_s.expect("rise") - tau * 9.0_f64.ln()).abs() < 1e-8);
        assert!((m.time_to_90_s.expect("t90") - tau * 10.0_f64.ln()).abs() < 1e-8);
        assert!((m.settling_time_2pct_s.expect("ts") - tau * 50.0_f64.ln()).abs() < 1e-8);
        assert_eq!(m.overshoot_n, 0.0);
        assert!(m.steady_state_error_n.abs() < 1e-6);
    }

    #[test]
    fn overshoot_and_downward_steps() {
        // Second-order underdamped: overshoot exp(-zeta pi / sqrt(1 - zeta^2))
        let (zeta, wn) = (0.3_f64, 20.0_f64);
        let wd = wn * (1.0 - zeta * zeta).sqrt();
        let dt = 1e-5;
        let t: Vec<f64> = (0..300_000).map(|k| k as f64 * dt).collect();
        let step = |x: f64| {
            1.0 - (-zeta * wn * x).exp()
                * ((wd * x).cos() + zeta / (1.0 - zeta * zeta).sqrt() * (wd * x).sin())
        };
        let want = 100.0 * (-zeta * std::f64::consts::PI / (1.0 - zeta * zeta).sqrt()).exp();
        // downward step 50 -> 40
        let y: Vec<f64> = t.iter().map(|&x| 50.0 - 10.0 * step(x)).collect();
        let m = step_metrics(&t, &y, 0.0, 50.0, 40.0).expect("metrics");
        assert!(
            (m.overshoot_pct - want).abs() < 1e-4,
            "{} vs {want}",
            m.overshoot_pct
        );
        assert!(m.settling_time_2pct_s.is_some());
        // never settles: still outside the band at the end
        let m = step_metrics(&t[..2000], &y[..2000], 0.0, 50.0, 40.0).expect("metrics");
        assert_eq!(m.settling_time_2pct_s, None);
        assert!(step_metrics(&t, &y, 0.0, 1.0, 1.0).is_none());
    }

    #[test]
    fn signal_metrics_by_hand() {
        let m = signal_metrics(&[1.0, 1.0], &[0.0, 2.0], &[3.0, -4.0], 0.5);
        assert_eq!(m.rms_error_n, 1.0);
        assert_eq!(m.max_abs_u_v, 4.0);
        assert_eq!(m.energy_u_v2s, 12.5);
        assert!((m.rms_u_v - 12.5_f64.sqrt()).abs() < 1e-15);
    }
}
