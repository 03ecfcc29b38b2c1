//! Loop analysis: closed-loop poles, gain and phase margins, crossover, peak sensitivity.
//!
//! The loop is broken at the plant input, where the actuator is: `L = P C2` for the 2-DOF
//! controller (the reference path `C1` is outside the loop and does not affect robustness)
//! and `L = P C` for the PID. Margins are read off a dense logarithmic frequency grid and
//! refined by bisection; for a discrete loop the grid ends just below the Nyquist frequency.
//! A loop with a double integrator (plant integrator times the controller's) starts at -180°,
//! so a *gain reduction* margin (the loop goes unstable if its gain drops by that much) is
//! reported apart from the usual gain margin (gain increase).

use crate::controller::{DiscreteTf, LinearController};
use crate::error::Result;
use crate::poly::{Poly, C64};
use crate::tf::{delta_is_stable, z_of_delta, TransferFunction};

/// Stability margins of a loop transfer function.
#[derive(Clone, Debug, PartialEq)]
pub struct Margins {
    /// Gain margin in dB: how much the loop gain may *rise* before instability; `None` when
    /// the phase never crosses -180° with |L| < 1 (infinite margin).
    pub gain_margin_db: Option<f64>,
    /// Frequency of that phase crossover, rad/s.
    pub phase_crossover_rad_s: Option<f64>,
    /// How much the loop gain may *fall* (dB, positive) before instability, for loops that
    /// cross -180° with |L| > 1 (conditionally stable loops); `None` if there is no such crossing.
    pub gain_reduction_margin_db: Option<f64>,
    /// Phase margin in degrees at the worst gain crossover; `None` when |L| never crosses 1.
    pub phase_margin_deg: Option<f64>,
    /// Gain crossover frequency (|L| = 1) of the worst phase margin, rad/s.
    pub crossover_rad_s: Option<f64>,
    /// Peak sensitivity `Ms = max |1/(1 + L)|`.
    pub peak_sensitivity: f64,
    /// Frequency of the sensitivity peak, rad/s.
    pub peak_sensitivity_rad_s: f64,
}

/// Closed-loop poles and margins of one loop.
#[derive(Clone, Debug, PartialEq)]
pub struct LoopAnalysis {
    /// Roots of the closed-loop characteristic polynomial (s plane, or z plane when discrete).
    pub closed_loop_poles: Vec<C64>,
    /// All poles in Re s < 0 (continuous) or |z| < 1 (discrete).
    pub stable: bool,
    /// Margins of the loop broken at the plant input.
    pub margins: Margins,
    /// The loop transfer function used.
    pub loop_tf: TransferFunction,
}

/// Analysis of plant and continuous controller.
pub fn analyze_continuous(plant: &TransferFunction, c: &LinearController) -> Result<LoopAnalysis> {
    // (a den - b num_y) y = b num_r r
    let chi = &(&plant.den * &c.den) - &(&plant.num * &c.num_y);
    let poles = chi.roots()?;
    let stable = poles.iter().all(|p| p.re < 0.0);
    let loop_tf = TransferFunction {
        num: &plant.num * &-&c.num_y,
        den: &plant.den * &c.den,
        dt_s: None,
    };
    let margins = margins(&loop_tf)?;
    Ok(LoopAnalysis {
        closed_loop_poles: poles,
        stable,
        margins,
        loop_tf,
    })
}

/// Analysis of the sampled loop: the plant's exact ZOH equivalent and the discrete controller,
/// with an optional one-sample computation delay (`u[k]` applied at `k+1`).
pub fn analyze_discrete(
    plant: &TransferFunction,
    c: &DiscreteTf,
    delay: bool,
) -> Result<LoopAnalysis> {
    let pd = plant.zoh(c.dt_s)?;
    let den = &pd.den * &c.den;
    let den = if delay {
        &den * &delay_factor(c.dt_s)
    } else {
        den
    };
    let chi = &den - &(&pd.num * &c.num_y);
    let deltas = chi.roots()?;
    let stable = deltas.iter().all(|&d| delta_is_stable(d, c.dt_s));
    let poles = deltas.iter().map(|&d| z_of_delta(d, c.dt_s)).collect();
    let loop_tf = TransferFunction {
        num: &pd.num * &-&c.num_y,
        den,
        dt_s: Some(c.dt_s),
    };
    let margins = margins(&loop_tf)?;
    Ok(LoopAnalysis {
        closed_loop_poles: poles,
        stable,
        margins,
        loop_tf,
    })
}

/// `z = 1 + T δ` as a polynomial in δ (the one-sample delay).
fn delay_factor(dt_s: f64) -> Poly {
    Poly::new(vec![1.0, dt_s])
}

/// Closed-loop poles of the sampled loop in δ (no margins): roots of
/// `z^delay A_d den - B_d num_y`. Stable when [`delta_is_stable`] holds for each.
pub fn analyze_discrete_poles(
    plant: &TransferFunction,
    c: &DiscreteTf,
    delay: bool,
) -> Result<Vec<C64>> {
    discrete_characteristic(plant, c, delay)?.roots()
}

/// The sampled loop's stability from its characteristic polynomial without its roots
/// ([`crate::tf::delta_poly_is_stable`]): `None` when that test cannot decide.
pub fn discrete_loop_is_stable(
    plant: &TransferFunction,
    c: &DiscreteTf,
    delay: bool,
) -> Result<Option<bool>> {
    Ok(crate::tf::delta_poly_is_stable(
        &discrete_characteristic(plant, c, delay)?,
        c.dt_s,
    ))
}

/// `z^delay A_d den - B_d num_y` in δ.
fn discrete_characteristic(plant: &TransferFunction, c: &DiscreteTf, delay: bool) -> Result<Poly> {
    let pd = plant.zoh(c.dt_s)?;
    let den = &pd.den * &c.den;
    let den = if delay {
        &den * &delay_factor(c.dt_s)
    } else {
        den
    };
    Ok(&den - &(&pd.num * &c.num_y))
}

/// Frequency range that brackets every interesting feature of `l`.
fn frequency_range(l: &TransferFunction) -> Result<(f64, f64)> {
    let mut mags: Vec<f64> = Vec::new();
    for p in [&l.num, &l.den] {
        if p.degree() > 0 {
            for r in p.roots()? {
                let m = r.norm();
                if m > 0.0 && m.is_finite() {
                    mags.push(m);
                }
            }
        }
    }
    let lo = mags.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = mags.iter().copied().fold(0.0, f64::max);
    let (lo, hi) = if mags.is_empty() {
        (1e-2, 1e2)
    } else {
        (lo * 1e-3, hi * 1e3)
    };
    Ok(match l.dt_s {
        None => (lo, hi),
        Some(t) => {
            let nyq = std::f64::consts::PI / t;
            (lo.min(nyq * 1e-6), nyq * (1.0 - 1e-9))
        }
    })
}

/// Margins of the loop `l` (continuous or discrete).
pub fn margins(l: &TransferFunction) -> Result<Margins> {
    let (lo, hi) = frequency_range(l)?;
    const N: usize = 6000;
    let ws: Vec<f64> = (0..N)
        .map(|i| lo * (hi / lo).powf(i as f64 / (N - 1) as f64))
        .collect();
    let vals: Vec<C64> = ws.iter().map(|&w| l.freq(w)).collect();
    let bisect = |mut a: f64, mut b: f64, f: &dyn Fn(f64) -> f64| {
        let fa0 = f(a);
        for _ in 0..80 {
            let m = (a * b).sqrt();
            if (f(m) > 0.0) == (fa0 > 0.0) {
                a = m;
            } else {
                b = m;
            }
        }
        (a * b).sqrt()
    };
    let mut pm: Option<(f64, f64)> = None;
    let mut gm: Option<(f64, f64)> = None;
    let mut grm: Option<f64> = None;
    let mag = |w: f64| l.freq(w).norm().ln();
    let im = |w: f64| l.freq(w).im;
    for i in 1..N {
        let (a, b) = (vals[i - 1], vals[i]);
        if (a.norm() - 1.0) * (b.norm() - 1.0) < 0.0 || b.norm() == 1.0 {
            let wc = bisect(ws[i - 1], ws[i], &mag);
            let lv = l.freq(wc);
            let mut phase = 180.0 + lv.arg().to_degrees();
            if phase > 180.0 {
                phase -= 360.0;
            }
            if pm.is_none_or(|(p, _)| phase < p) {
                pm = Some((phase, wc));
            }
        }
        if a.im * b.im < 0.0 && (a.re < 0.0 || b.re < 0.0) {
            let wp = bisect(ws[i - 1], ws[i], &im);
            let lv = l.freq(wp);
            if lv.re < 0.0 {
                let db = -20.0 * lv.norm().log10();
                if db >= 0.0 {
                    if gm.is_none_or(|(g, _)| db < g) {
                        gm = Some((db, wp));
                    }
                } else if grm.is_none_or(|g| -db < g) {
                    grm = Some(-db);
                }
            }
        }
    }
    // Peak sensitivity with golden-section refinement around the grid maximum.
    let sens = |w: f64| 1.0 / (C64::new(1.0, 0.0) + l.freq(w)).norm();
    let (imax, _) = vals
        .iter()
        .map(|v| 1.0 / (C64::new(1.0, 0.0) + v).norm())
        .enumerate()
        .fold((0, f64::NEG_INFINITY), |best, (i, s)| {
            if s > best.1 {
                (i, s)
            } else {
                best
            }
        });
    let (mut a, mut b) = (
        ws[imax.saturating_sub(1)].ln(),
        ws[(imax + 1).min(N - 1)].ln(),
    );
    let g = 0.618_033_988_749_895;
    for _ in 0..100 {
        let c = b - g * (b - a);
        let d = a + g * (b - a);
        if sens(c.exp()) > sens(d.exp()) {
            b = d;
        } else {
            a = c;
        }
    }
    let wpk = ((a + b) / 2.0).exp();
    let mut ms = sens(wpk);
    let mut ms_w = wpk;
    if sens(ws[imax]) > ms {
        ms = sens(ws[imax]);
        ms_w = ws[imax];
    }
    Ok(Margins {
        gain_margin_db: gm.map(|g| g.0),
        phase_crossover_rad_s: gm.map(|g| g.1),
        gain_reduction_margin_db: grm,
        phase_margin_deg: pm.map(|p| p.0),
        crossover_rad_s: pm.map(|p| p.1),
        peak_sensitivity: ms,
        peak_sensitivity_rad_s: ms_w,
    })
}

/// Poles of a polynomial, as `[re, im]` pairs sorted by real part then imaginary part.
pub fn pole_pairs(poles: &[C64]) -> Vec<[f64; 2]> {
    let mut v: Vec<[f64; 2]> = poles.iter().map(|p| [p.re, p.im]).collect();
    v.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    v
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::Discretization;

    #[test]
    fn margins_of_k_over_s_cubed_plus_by_hand() {
        // L = K / (s+1)^3 with K = 2: phase crossover where 3 atan(w) = 180° => w = sqrt(3),
        // |L| there = K / 8 => GM = 20 log10(8/2) = 12.04 dB. Gain crossover |L| = 1:
        // (1 + w^2)^{3/2} = 2 => w = sqrt(2^{2/3} - 1) = 0.7664; PM = 180 - 3 atan(0.7664) = 68.2°.
        let l = TransferFunction::continuous(
            Poly::constant(2.0),
            Poly::from_descending(&[1.0, 3.0, 3.0, 1.0]),
        )
        .expect("tf");
        let m = margins(&l).expect("margins");
        let gm = m.gain_margin_db.expect("gm");
        assert!((gm - 20.0 * 4.0_f64.log10()).abs() < 1e-6, "{gm}");
        assert!((m.phase_crossover_rad_s.expect("wpc") - 3.0_f64.sqrt()).abs() < 1e-6);
        let wc = (2.0_f64.powf(2.0 / 3.0) - 1.0).sqrt();
        assert!((m.crossover_rad_s.expect("wc") - wc).abs() < 1e-6);
        let pm = 180.0 - 3.0 * wc.atan().to_degrees();
        assert!((m.phase_margin_deg.expect("pm") - pm).abs() < 1e-6);
        assert!(m.gain_reduction_margin_db.is_none());
        assert!(m.peak_sensitivity > 1.0);
    }

    #[test]
    fn first_order_loop_has_infinite_gain_margin() {
        // L = 1/s: |L| = 1 at w = 1, phase -90 => PM = 90, no phase crossover; S = s/(s+1), Ms -> 1.
        let l = TransferFunction::continuous(Poly::constant(1.0), Poly::s()).expect("tf");
        let m = margins(&l).expect("margins");
        assert!(m.gain_margin_db.is_none());
        assert!((m.phase_margin_deg.expect("pm") - 90.0).abs() < 1e-9);
        assert!((m.crossover_rad_s.expect("wc") - 1.0).abs() < 1e-9);
        assert!((m.peak_sensitivity - 1.0).abs() < 1e-3);
    }

    #[test]
    fn discrete_and_continuous_agree_at_fast_sampling() {
        let plant = crate::plant::SeaParams::default().plant().expect("plant");
        let pid = crate::pid::PidParams::parallel(0.08, 5e-6, 9.1e-3, 1000.0).expect("pid");
        let c = pid.controller().expect("ctl");
        let ca = analyze_continuous(&plant, &c).expect("cont");
        assert!(ca.stable);
        let d = c.discretize(1e-4, Discretization::TUSTIN).expect("disc");
        let da = analyze_discrete(&plant, &d, false).expect("disc");
        assert!(da.stable);
        let (pc, pd) = (
            ca.margins.phase_margin_deg.expect("pm"),
            da.margins.phase_margin_deg.expect("pm"),
        );
        assert!((pc - pd).abs() < 1.0, "{pc} vs {pd}");
        assert!((ca.margins.peak_sensitivity - da.margins.peak_sensitivity).abs() < 0.02);
    }
}
