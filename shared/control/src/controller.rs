//! Two-input linear controllers `den * u = num_r * r + num_y * y`, their discretization, and
//! the allocation-free real-time realization with actuator saturation and anti-windup.
//!
//! Both the 2-DOF controller (`den = p`, `num_r = t0 d_lk`, `num_y = -q`) and the PID
//! (`num_r = -num_y = num_C`) have this form. Sharing the denominator in **one** realization
//! of order `deg den` matters: realizing `C1` and `C2` separately would carry two copies of
//! the integrator, one of them uncontrollable from the loop and free to drift.
//!
//! Anti-windup is the observer form (Åström and Wittenmark, *Computer-Controlled Systems*,
//! ch. 9): with a stable anti-windup polynomial `A_aw` of the same degree as `den`,
//!
//! `A_aw v = num_r r + num_y y + (A_aw - den) u`,  `u = sat(v)`.
//!
//! While `u = v` this is exactly `den u = num_r r + num_y y`; while saturated, the controller
//! state follows the applied command through the stable dynamics `A_aw` instead of
//! integrating the error without bound. In the discrete realization below (observer canonical
//! form) this is one gain vector `L = A_aw - den` on the saturation error `sat(v) - v`.

use crate::error::{positive, ControlError, Result};
use crate::poly::Poly;
use crate::tf::{delta_matrices, delta_of_s, delta_to_z, ss_to_tf, TransferFunction};
use nalgebra::DMatrix;

/// Largest controller order the fixed-size real-time realization holds (plants up to order 7).
pub const MAX_CONTROLLER_ORDER: usize = 8;

/// How a continuous controller becomes a discrete one.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Discretization {
    /// Bilinear (Tustin) transform `s = K (z-1)/(z+1)`, with `K = 2/T`, or
    /// `K = w/tan(wT/2)` when prewarped at `w` rad/s (matching the response exactly at `w`).
    Tustin {
        /// Prewarp frequency in rad/s, if any.
        prewarp_rad_s: Option<f64>,
    },
    /// Zero-order-hold equivalent (step invariant), through the matrix exponential.
    Zoh,
}

impl Discretization {
    /// Plain Tustin without prewarping.
    pub const TUSTIN: Discretization = Discretization::Tustin {
        prewarp_rad_s: None,
    };
}

/// A continuous-time two-input controller with a common denominator.
#[derive(Clone, Debug, PartialEq)]
pub struct LinearController {
    /// Common denominator (`p(s)` for 2-DOF, `s (s + N)` for PID).
    pub den: Poly,
    /// Numerator acting on the reference r.
    pub num_r: Poly,
    /// Numerator acting on the measurement y (negative for negative feedback).
    pub num_y: Poly,
    /// Stable anti-windup (observer) polynomial of degree `deg den`; `None` disables it.
    pub anti_windup: Option<Poly>,
}

impl LinearController {
    /// Checks properness, finiteness and the anti-windup polynomial.
    pub fn new(den: Poly, num_r: Poly, num_y: Poly, anti_windup: Option<Poly>) -> Result<Self> {
        let c = LinearController {
            den,
            num_r,
            num_y,
            anti_windup,
        };
        if !c.den.is_finite() || !c.num_r.is_finite() || !c.num_y.is_finite() || c.den.is_zero() {
            return Err(ControlError::InvalidModel {
                what: "controller",
                reason: "coefficients must be finite and the denominator non-zero".into(),
            });
        }
        let m = c.den.degree();
        if c.num_r.degree() > m || c.num_y.degree() > m {
            return Err(ControlError::InvalidModel {
                what: "controller",
                reason: format!("improper: numerator degree exceeds deg den = {m}"),
            });
        }
        if m > MAX_CONTROLLER_ORDER {
            return Err(ControlError::OrderTooHigh {
                order: m,
                max: MAX_CONTROLLER_ORDER,
            });
        }
        if let Some(aw) = &c.anti_windup {
            if aw.degree() != m || !aw.is_finite() {
                return Err(ControlError::InvalidModel {
                    what: "anti-windup polynomial",
                    reason: format!(
                        "must be finite with degree {m} (it has degree {})",
                        aw.degree()
                    ),
                });
            }
            if let Some(r) = aw.roots()?.into_iter().find(|r| r.re >= 0.0) {
                return Err(ControlError::InvalidModel {
                    what: "anti-windup polynomial",
                    reason: format!("must be Hurwitz, has root {r}"),
                });
            }
        }
        Ok(c)
    }

    /// Order of the realization.
    pub fn order(&self) -> usize {
        self.den.degree()
    }

    /// Reference path `C1 = num_r / den`.
    pub fn c1(&self) -> TransferFunction {
        TransferFunction {
            num: self.num_r.clone(),
            den: self.den.clone(),
            dt_s: None,
        }
    }

    /// Feedback path `C2 = -num_y / den` (so that `u = C1 r - C2 y`).
    pub fn c2(&self) -> TransferFunction {
        TransferFunction {
            num: -&self.num_y,
            den: self.den.clone(),
            dt_s: None,
        }
    }

    /// The continuous realization (observer canonical form) with inputs `[r, y]` and output `u`.
    pub fn state_space(&self) -> crate::tf::StateSpace {
        let (a, b, c, d) = observer_form(&self.den, &[&self.num_r, &self.num_y]);
        crate::tf::StateSpace {
            a,
            b,
            c,
            d,
            dt_s: None,
        }
    }

    /// Discretizes with sample time `dt_s`. Errors when a controller or anti-windup mode lies
    /// at or beyond the Nyquist frequency `pi/dt`.
    pub fn discretize(&self, dt_s: f64, method: Discretization) -> Result<DiscreteTf> {
        positive("dt_s", dt_s)?;
        let nyquist = std::f64::consts::PI / dt_s;
        let den_roots = self.den.roots()?;
        let aw_roots = match &self.anti_windup {
            Some(aw) => aw.roots()?,
            None => Vec::new(),
        };
        if let Some(fast) = den_roots
            .iter()
            .chain(aw_roots.iter())
            .map(|r| r.norm())
            .reduce(f64::max)
        {
            if fast >= nyquist {
                return Err(ControlError::SampleTimeTooLarge {
                    dt_s,
                    reason: format!(
                        "a controller mode at |s| = {fast:.4e} rad/s is beyond the Nyquist \
                         frequency pi/dt = {nyquist:.4e} rad/s"
                    ),
                });
            }
        }
        let m = self.order();
        let (den, num_r, num_y, aw) = match method {
            Discretization::Tustin { prewarp_rad_s } => {
                // s = K (z-1)/(z+1) = K T δ / (2 + T δ)
                let kt = match prewarp_rad_s {
                    None => 2.0,
                    Some(w) => {
                        positive("prewarp_rad_s", w)?;
                        if w >= nyquist {
                            return Err(ControlError::InvalidParameter {
                                name: "prewarp_rad_s",
                                value: w,
                                reason: "must be below the Nyquist frequency pi/dt",
                            });
                        }
                        w * dt_s / (w * dt_s / 2.0).tan()
                    }
                };
                let map = |p: &Poly| tustin_map(p, m, kt, dt_s);
                (
                    map(&self.den),
                    map(&self.num_r),
                    map(&self.num_y),
                    self.anti_windup.as_ref().map(map),
                )
            }
            Discretization::Zoh => {
                let ss = self.state_space();
                let (ad, bd) = delta_matrices(&ss.a, &ss.b, dt_s);
                let (nr, den) = ss_to_tf(&ad, &bd, &ss.c, &ss.d, 0, 0)?;
                let (ny, _) = ss_to_tf(&ad, &bd, &ss.c, &ss.d, 0, 1)?;
                let aw = self.anti_windup.as_ref().map(|_| {
                    Poly::from_roots(
                        &aw_roots
                            .iter()
                            .map(|&r| delta_of_s(r, dt_s))
                            .collect::<Vec<_>>(),
                        1.0,
                    )
                });
                (den, nr, ny, aw)
            }
        };
        let lead = den.leading();
        Ok(DiscreteTf {
            den: den.scale(1.0 / lead),
            num_r: num_r.scale(1.0 / lead),
            num_y: num_y.scale(1.0 / lead),
            anti_windup: aw.map(|p| p.monic()),
            dt_s,
        })
    }
}

/// `sum c_i (kt δ)^i (2 + T δ)^(m-i)`: the Tustin substitution in δ, cleared of denominators.
fn tustin_map(p: &Poly, m: usize, kt: f64, dt_s: f64) -> Poly {
    let num = Poly::new(vec![0.0, kt]);
    let den = Poly::new(vec![2.0, dt_s]);
    let mut out = Poly::zero();
    for i in 0..=m {
        let ci = p.coeff(i);
        if ci == 0.0 {
            continue;
        }
        let mut term = Poly::constant(ci);
        for _ in 0..i {
            term = &term * &num;
        }
        for _ in i..m {
            term = &term * &den;
        }
        out = &out + &term;
    }
    out
}

/// Observer-canonical matrices of `den u = sum_j num_j w_j` (den monic after scaling), one
/// column of B and D per input.
fn observer_form(
    den: &Poly,
    nums: &[&Poly],
) -> (DMatrix<f64>, DMatrix<f64>, DMatrix<f64>, DMatrix<f64>) {
    let m = den.degree();
    let lead = den.leading();
    // descending coefficients: den = x^m + p_1 x^{m-1} + ... + p_m
    let p: Vec<f64> = (1..=m).map(|i| den.coeff(m - i) / lead).collect();
    let mut a = DMatrix::zeros(m, m);
    for i in 0..m {
        a[(i, 0)] = -p[i];
        if i + 1 < m {
            a[(i, i + 1)] = 1.0;
        }
    }
    let mut b = DMatrix::zeros(m, nums.len());
    let mut d = DMatrix::zeros(1, nums.len());
    for (j, num) in nums.iter().enumerate() {
        let n0 = num.coeff(m) / lead;
        d[(0, j)] = n0;
        for i in 0..m {
            b[(i, j)] = num.coeff(m - 1 - i) / lead - p[i] * n0;
        }
    }
    let mut c = DMatrix::zeros(1, m);
    if m > 0 {
        c[(0, 0)] = 1.0;
    }
    (a, b, c, d)
}

/// A discrete-time controller `den(δ) u = num_r(δ) r + num_y(δ) y` in the delta operator
/// `δ = (z-1)/T` (see [`crate::tf`] for why), `den` monic.
#[derive(Clone, Debug, PartialEq)]
pub struct DiscreteTf {
    /// Monic denominator in δ.
    pub den: Poly,
    /// Numerator on r.
    pub num_r: Poly,
    /// Numerator on y.
    pub num_y: Poly,
    /// Monic anti-windup polynomial in δ, if any.
    pub anti_windup: Option<Poly>,
    /// Sample time, s.
    pub dt_s: f64,
}

impl DiscreteTf {
    /// `(den, num_r, num_y)` in `z`, normalized to a monic denominator (for display).
    pub fn in_z(&self) -> (Poly, Poly, Poly) {
        let t = self.dt_s;
        let den = delta_to_z(&self.den, t);
        let k = 1.0 / den.leading();
        (
            den.scale(k),
            delta_to_z(&self.num_r, t).scale(k),
            delta_to_z(&self.num_y, t).scale(k),
        )
    }

    /// Feedback path `C2(z) = -num_y/den`.
    pub fn c2(&self) -> TransferFunction {
        TransferFunction {
            num: -&self.num_y,
            den: self.den.clone(),
            dt_s: Some(self.dt_s),
        }
    }

    /// Reference path `C1(z) = num_r/den`.
    pub fn c1(&self) -> TransferFunction {
        TransferFunction {
            num: self.num_r.clone(),
            den: self.den.clone(),
            dt_s: Some(self.dt_s),
        }
    }

    /// The real-time realization with command limits `[u_min, u_max]` (V); infinite limits
    /// mean no saturation.
    pub fn realize(&self, u_min: f64, u_max: f64) -> Result<DiscreteController> {
        if u_min.is_nan() || u_max.is_nan() || !(u_min < u_max) {
            return Err(ControlError::InvalidParameter {
                name: "u_max",
                value: u_max,
                reason: "command limits need u_min < u_max (and not NaN)",
            });
        }
        let m = self.den.degree();
        if m > MAX_CONTROLLER_ORDER {
            return Err(ControlError::OrderTooHigh {
                order: m,
                max: MAX_CONTROLLER_ORDER,
            });
        }
        let (a, b, _, d) = observer_form(&self.den, &[&self.num_r, &self.num_y]);
        let mut rt = DiscreteController {
            order: m,
            p: [0.0; MAX_CONTROLLER_ORDER],
            br: [0.0; MAX_CONTROLLER_ORDER],
            by: [0.0; MAX_CONTROLLER_ORDER],
            l: [0.0; MAX_CONTROLLER_ORDER],
            dr: d[(0, 0)],
            dy: d[(0, 1)],
            u_min,
            u_max,
            dt_s: self.dt_s,
        };
        for i in 0..m {
            rt.p[i] = -a[(i, 0)];
            rt.br[i] = b[(i, 0)];
            rt.by[i] = b[(i, 1)];
            if let Some(aw) = &self.anti_windup {
                // A - L C must have first column -aw_i: L_i = aw_i - p_i
                rt.l[i] = aw.coeff(m - 1 - i) - rt.p[i];
            }
        }
        Ok(rt)
    }
}

/// The real-time controller: coefficients only, `Copy`, no heap.
///
/// Observer canonical form in δ: `x[k+1] = x[k] + T (A x[k] + B_r r + B_y y + L (u - v))`,
/// `v = x_1 + D_r r + D_y y`, `u = sat(v)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DiscreteController {
    order: usize,
    /// Denominator coefficients p_1..p_m in δ (monic, descending).
    p: [f64; MAX_CONTROLLER_ORDER],
    br: [f64; MAX_CONTROLLER_ORDER],
    by: [f64; MAX_CONTROLLER_ORDER],
    /// Anti-windup gains on `sat(v) - v`.
    l: [f64; MAX_CONTROLLER_ORDER],
    dr: f64,
    dy: f64,
    u_min: f64,
    u_max: f64,
    dt_s: f64,
}

/// The controller's mutable state.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ControllerState {
    /// Observer-canonical state.
    pub x: [f64; MAX_CONTROLLER_ORDER],
}

/// One step's result.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ControllerOutput {
    /// The command after saturation, V.
    pub u: f64,
    /// The command before saturation, V.
    pub unsaturated: f64,
    /// True when the limits clipped the command.
    pub saturated: bool,
}

impl DiscreteController {
    /// Sample time, s.
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// Order of the realization.
    pub fn order(&self) -> usize {
        self.order
    }

    /// Command limits `(u_min, u_max)`.
    pub fn limits(&self) -> (f64, f64) {
        (self.u_min, self.u_max)
    }

    /// The state in which the controller commands `u = 0` for reference `r` and measurement
    /// `y` and stays there (`x[k+1] = x[k]`) while both hold: the bumpless start of a loop
    /// that takes over a cable already carrying `y` (reset after a fault, controller swap,
    /// first setpoint). From the observer form: `v = x_1 + D_r r + D_y y = 0` and each row's
    /// increment zero, `x_{i+1} = p_i x_1 - B_{r,i} r - B_{y,i} y`. The last row is
    /// `p_m x_1 = B_{r,m} r + B_{y,m} y`, which holds exactly when the loop's steady state
    /// is `u = 0` at `y = r` (a plant with an integrator, unit tracking gain); otherwise the
    /// state leaves it slowly and the loop closes on it as from any other state.
    pub fn equilibrium(&self, r: f64, y: f64) -> ControllerState {
        let mut st = ControllerState::default();
        let m = self.order;
        if m == 0 {
            return st;
        }
        let x0 = -(self.dr * r + self.dy * y);
        st.x[0] = x0;
        for i in 0..m - 1 {
            st.x[i + 1] = self.p[i] * x0 - self.br[i] * r - self.by[i] * y;
        }
        st
    }

    /// Computes the command for reference `r` and measurement `y`, then advances the state.
    /// No allocation, no locks, no panics (NaN inputs give a NaN command, which callers check).
    // Always inlined: in a simulation's loop a call puts the state through memory on the
    // critical path from one sample to the next.
    #[inline(always)]
    pub fn step(&self, st: &mut ControllerState, r: f64, y: f64) -> ControllerOutput {
        let m = self.order;
        let x0 = if m > 0 { st.x[0] } else { 0.0 };
        let v = x0 + self.dr * r + self.dy * y;
        let u = if v > self.u_max {
            self.u_max
        } else if v < self.u_min {
            self.u_min
        } else {
            v
        };
        let e = u - v;
        for i in 0..m {
            let next = if i + 1 < m { st.x[i + 1] } else { 0.0 };
            st.x[i] += self.dt_s
                * (-self.p[i] * x0 + next + self.br[i] * r + self.by[i] * y + self.l[i] * e);
        }
        ControllerOutput {
            u,
            unsaturated: v,
            saturated: e != 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lead_lag() -> LinearController {
        // C(s) = (s + 1)/(s + 10) on both inputs with opposite signs, plus an integrator: den s(s+10)
        let den = Poly::from_descending(&[1.0, 10.0, 0.0]);
        let num = Poly::from_descending(&[2.0, 3.0, 4.0]);
        LinearController::new(
            den,
            num.clone(),
            -&num,
            Some(Poly::from_descending(&[1.0, 12.0, 20.0])),
        )
        .expect("ctl")
    }

    #[test]
    fn tustin_of_integrator_by_hand() {
        // 1/s -> T/2 (z+1)/(z-1)
        let c =
            LinearController::new(Poly::s(), Poly::constant(1.0), Poly::zero(), None).expect("ctl");
        let (den, num, _) = c
            .discretize(0.01, Discretization::TUSTIN)
            .expect("disc")
            .in_z();
        assert!(den.rel_diff(&Poly::new(vec![-1.0, 1.0])) < 1e-15);
        assert!(num.rel_diff(&Poly::new(vec![0.005, 0.005])) < 1e-15);
        // ZOH of 1/s: T/(z-1)
        let (den, num, _) = c
            .discretize(0.01, Discretization::Zoh)
            .expect("disc")
            .in_z();
        assert!(den.rel_diff(&Poly::new(vec![-1.0, 1.0])) < 1e-12);
        assert!(num.rel_diff(&Poly::new(vec![0.01])) < 1e-10, "{num}");
    }

    #[test]
    fn zoh_of_first_order_lag_by_hand() {
        // a/(s+a) -> (1 - e^{-aT})/(z - e^{-aT})
        let (a, t) = (5.0_f64, 0.02_f64);
        let c = LinearController::new(
            Poly::new(vec![a, 1.0]),
            Poly::constant(a),
            Poly::zero(),
            None,
        )
        .expect("ctl");
        let (den, num, _) = c.discretize(t, Discretization::Zoh).expect("disc").in_z();
        let e = (-a * t).exp();
        assert!(den.rel_diff(&Poly::new(vec![-e, 1.0])) < 1e-14);
        assert!((num.coeff(0) - (1.0 - e)).abs() < 1e-13);
        assert!(num.coeff(1).abs() < 1e-13);
    }

    #[test]
    fn prewarped_tustin_matches_at_the_prewarp_frequency() {
        let c = lead_lag();
        let w = 30.0;
        let d = c
            .discretize(
                0.01,
                Discretization::Tustin {
                    prewarp_rad_s: Some(w),
                },
            )
            .expect("disc");
        let cont = c.c1().freq(w);
        let disc = d.c1().freq(w);
        assert!(
            (cont - disc).norm() < 1e-10 * cont.norm(),
            "{cont} vs {disc}"
        );
        // plain Tustin does not match there exactly
        let plain = c
            .discretize(0.01, Discretization::TUSTIN)
            .expect("disc")
            .c1()
            .freq(w);
        assert!((cont - plain).norm() > 1e-4 * cont.norm());
    }

    #[test]
    fn realization_reproduces_the_transfer_function() {
        // Impulse response of the realization equals the power series of num/den.
        for method in [Discretization::TUSTIN, Discretization::Zoh] {
            let d = lead_lag().discretize(0.005, method).expect("disc");
            let rt = d.realize(f64::NEG_INFINITY, f64::INFINITY).expect("rt");
            let mut st = ControllerState::default();
            let mut h = Vec::new();
            for k in 0..40 {
                let r = if k == 0 { 1.0 } else { 0.0 };
                h.push(rt.step(&mut st, r, 0.0).u);
            }
            // long division of num_r(z)/den(z) in powers of z^-1
            let (dz, nz, _) = d.in_z();
            let m = dz.degree();
            let num: Vec<f64> = (0..=m).map(|i| nz.coeff(m - i)).collect();
            let den: Vec<f64> = (0..=m).map(|i| dz.coeff(m - i)).collect();
            let mut want = vec![0.0; 40];
            for k in 0..40 {
                let mut v = if k <= m { num[k] } else { 0.0 };
                for i in 1..=m.min(k) {
                    v -= den[i] * want[k - i];
                }
                want[k] = v;
            }
            for k in 0..40 {
                assert!(
                    (h[k] - want[k]).abs() < 1e-9 * (1.0 + want[k].abs()),
                    "{method:?} k={k}: {} vs {}",
                    h[k],
                    want[k]
                );
            }
        }
    }

    #[test]
    fn delta_realization_survives_fast_sampling() {
        // At 100 kHz a z-domain realization of these poles loses them to rounding; in δ the
        // discrete denominator stays within O(T) of the continuous one.
        let c = lead_lag();
        for t in [1e-3, 1e-4, 1e-5, 1e-6] {
            let d = c.discretize(t, Discretization::TUSTIN).expect("disc");
            assert!(
                d.den.rel_diff(&c.den.monic()) < 20.0 * t,
                "T={t}: {}",
                d.den
            );
            let d = c.discretize(t, Discretization::Zoh).expect("disc");
            assert!(
                d.den.rel_diff(&c.den.monic()) < 20.0 * t,
                "T={t}: {}",
                d.den
            );
        }
    }

    #[test]
    fn anti_windup_is_transparent_when_unsaturated() {
        let d = lead_lag()
            .discretize(0.005, Discretization::TUSTIN)
            .expect("disc");
        let with = d.realize(-1e9, 1e9).expect("rt");
        let without = DiscreteTf {
            anti_windup: None,
            ..d.clone()
        }
        .realize(-1e9, 1e9)
        .expect("rt");
        let (mut s1, mut s2) = (ControllerState::default(), ControllerState::default());
        for k in 0..200 {
            let (r, y) = ((k as f64 * 0.1).sin(), (k as f64 * 0.07).cos());
            let a = with.step(&mut s1, r, y);
            let b = without.step(&mut s2, r, y);
            assert_eq!(a.u, b.u);
            assert!(!a.saturated);
        }
    }

    #[test]
    fn saturation_is_reported_and_bounded() {
        let d = lead_lag()
            .discretize(0.005, Discretization::TUSTIN)
            .expect("disc");
        let rt = d.realize(-1.0, 1.0).expect("rt");
        let mut st = ControllerState::default();
        for _ in 0..1000 {
            let o = rt.step(&mut st, 10.0, 0.0);
            assert!(o.u <= 1.0 && o.u >= -1.0);
            assert!(o.saturated);
            // with anti-windup the internal state stays bounded although the error persists
            assert!(st.x.iter().all(|x| x.abs() < 1e3), "{:?}", st.x);
        }
    }

    #[test]
    fn bad_inputs() {
        let c = lead_lag();
        assert!(c.discretize(0.0, Discretization::TUSTIN).is_err());
        assert!(c.discretize(f64::NAN, Discretization::Zoh).is_err());
        // pole at -10 rad/s and aw roots up to 10: dt = 0.5 puts pi/dt = 6.3 below 10
        assert!(matches!(
            c.discretize(0.5, Discretization::TUSTIN),
            Err(ControlError::SampleTimeTooLarge { .. })
        ));
        let d = c.discretize(0.01, Discretization::TUSTIN).expect("disc");
        assert!(d.realize(1.0, -1.0).is_err());
        assert!(d.realize(f64::NAN, 1.0).is_err());
        assert!(LinearController::new(Poly::s(), Poly::s().shift(1), Poly::zero(), None).is_err());
        assert!(LinearController::new(
            Poly::s(),
            Poly::s(),
            Poly::zero(),
            Some(Poly::new(vec![-1.0, 1.0]))
        )
        .is_err());
    }

    #[test]
    fn equilibrium_commands_zero_and_stays_for_the_sea_designs() {
        // The SEA plant has an integrator: at y = r the steady command is 0 V, so the
        // equilibrium state must give u = 0 now and later, for the 2-DOF design and the PID.
        let plant = crate::SeaParams::default().plant().expect("plant");
        let twodof = crate::design(&plant, crate::Weights::new(10.0, 1000.0, 0.1).expect("w"))
            .expect("design")
            .controller()
            .expect("ctl");
        let pid = crate::PidParams::parallel(0.08, 5e-6, 9.1e-3, 1000.0)
            .expect("pid")
            .controller()
            .expect("ctl");
        for c in [twodof, pid] {
            let rt = c
                .discretize(1e-3, Discretization::TUSTIN)
                .expect("disc")
                .realize(-10.0, 10.0)
                .expect("rt");
            for f in [0.0, 20.0, 200.0] {
                let mut st = rt.equilibrium(f, f);
                for k in 0..2000 {
                    let o = rt.step(&mut st, f, f);
                    assert!(o.u.abs() < 1e-6 * f.max(1.0), "k={k} f={f}: u = {}", o.u);
                }
            }
        }
    }
}
