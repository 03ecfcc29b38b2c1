//! Transfer functions and state-space models, continuous or discrete.
//!
//! Like python-control, a model carries its timebase: `dt_s = None` is continuous time,
//! `Some(T)` is discrete with sample time `T`. State-space models are the working form for
//! simulation and discretization (exact zero-order hold through the matrix exponential);
//! transfer functions are the form the design procedure and the printed reports use.
//!
//! **Discrete polynomials are in the delta operator** `δ = (z - 1)/T`, not in `z`. At 1-10 kHz
//! the poles of a force loop sit within 1e-2..1e-4 of `z = 1`; polynomials in `z` then carry
//! their dynamics in the last digits of their coefficients and lose them to rounding (a
//! 4th-order controller at 100 kHz turns unstable from rounding alone). In `δ` the
//! coefficients tend to the continuous ones as `T -> 0` and stay well conditioned
//! (Middleton and Goodwin, *Digital Control and Estimation: A Unified Approach*).
//! [`delta_to_z`] gives the conventional `z` coefficients for display.

use crate::error::{ControlError, Result};
use crate::poly::{Poly, C64};
use nalgebra::{DMatrix, DVector};

/// A SISO transfer function `num/den`.
#[derive(Clone, Debug, PartialEq)]
pub struct TransferFunction {
    /// Numerator polynomial.
    pub num: Poly,
    /// Denominator polynomial (not zero).
    pub den: Poly,
    /// `None` for continuous time, `Some(T)` for discrete time with sample time `T` seconds.
    pub dt_s: Option<f64>,
}

impl TransferFunction {
    /// A continuous-time transfer function; errors for a zero or non-finite denominator.
    pub fn continuous(num: Poly, den: Poly) -> Result<Self> {
        let tf = TransferFunction {
            num,
            den,
            dt_s: None,
        };
        tf.validate()?;
        Ok(tf)
    }

    /// A discrete-time transfer function in the delta operator `δ = (z-1)/T`.
    pub fn discrete(num: Poly, den: Poly, dt_s: f64) -> Result<Self> {
        crate::error::positive("dt_s", dt_s)?;
        let tf = TransferFunction {
            num,
            den,
            dt_s: Some(dt_s),
        };
        tf.validate()?;
        Ok(tf)
    }

    fn validate(&self) -> Result<()> {
        if !self.num.is_finite() || !self.den.is_finite() {
            return Err(ControlError::InvalidModel {
                what: "transfer function",
                reason: "coefficients must be finite".into(),
            });
        }
        if self.den.is_zero() {
            return Err(ControlError::InvalidModel {
                what: "transfer function",
                reason: "denominator is zero".into(),
            });
        }
        Ok(())
    }

    /// Relative degree `deg den - deg num` (negative when improper).
    pub fn relative_degree(&self) -> isize {
        self.den.degree() as isize - self.num.degree() as isize
    }

    /// Value at a complex point.
    pub fn eval(&self, x: C64) -> C64 {
        self.num.eval_c(x) / self.den.eval_c(x)
    }

    /// Frequency response at angular frequency `w` rad/s (`s = jw`, or `z = e^{jwT}`).
    pub fn freq(&self, w: f64) -> C64 {
        match self.dt_s {
            None => self.eval(C64::new(0.0, w)),
            Some(t) => self.eval(delta_at_freq(w, t)),
        }
    }

    /// Steady-state gain: value at `s = 0` or `z = 1` (`δ = 0`).
    pub fn dc_gain(&self) -> f64 {
        self.num.eval(0.0) / self.den.eval(0.0)
    }

    /// Poles (roots of the denominator).
    pub fn poles(&self) -> Result<Vec<C64>> {
        self.den.roots()
    }

    /// Exact zero-order-hold equivalent `(1 - z^-1) Z{P(s)/s}` of a proper continuous
    /// transfer function, in `δ`.
    pub fn zoh(&self, dt_s: f64) -> Result<TransferFunction> {
        crate::error::positive("dt_s", dt_s)?;
        if self.dt_s.is_some() {
            return Err(ControlError::InvalidModel {
                what: "transfer function",
                reason: "already discrete".into(),
            });
        }
        let ss = self.to_state_space()?;
        let (ad, bd) = delta_matrices(&ss.a, &ss.b, dt_s);
        let (num, den) = ss_to_tf(&ad, &bd, &ss.c, &ss.d, 0, 0)?;
        TransferFunction::discrete(num, den, dt_s)
    }

    /// Controllable canonical realization of a proper transfer function.
    pub fn to_state_space(&self) -> Result<StateSpace> {
        if self.relative_degree() < 0 {
            return Err(ControlError::InvalidModel {
                what: "transfer function",
                reason: format!(
                    "improper (deg num = {} > deg den = {}) has no state-space realization",
                    self.num.degree(),
                    self.den.degree()
                ),
            });
        }
        let n = self.den.degree();
        let lead = self.den.leading();
        let a: Vec<f64> = (0..=n).map(|i| self.den.coeff(i) / lead).collect();
        let b: Vec<f64> = (0..=n).map(|i| self.num.coeff(i) / lead).collect();
        let d = b[n];
        let mut am = DMatrix::zeros(n, n);
        for i in 0..n.saturating_sub(1) {
            am[(i, i + 1)] = 1.0;
        }
        let mut cm = DMatrix::zeros(1, n);
        for i in 0..n {
            am[(n - 1, i)] = -a[i];
            cm[(0, i)] = b[i] - d * a[i];
        }
        let mut bm = DMatrix::zeros(n, 1);
        if n > 0 {
            bm[(n - 1, 0)] = 1.0;
        }
        Ok(StateSpace {
            a: am,
            b: bm,
            c: cm,
            d: DMatrix::from_element(1, 1, d),
            dt_s: self.dt_s,
        })
    }
}

/// A state-space model `x' = A x + B u, y = C x + D u` (or `x[k+1] = ...` when discrete).
#[derive(Clone, Debug, PartialEq)]
pub struct StateSpace {
    /// State matrix (n x n).
    pub a: DMatrix<f64>,
    /// Input matrix (n x m).
    pub b: DMatrix<f64>,
    /// Output matrix (p x n).
    pub c: DMatrix<f64>,
    /// Feedthrough (p x m).
    pub d: DMatrix<f64>,
    /// Timebase: `None` continuous, `Some(T)` discrete.
    pub dt_s: Option<f64>,
}

impl StateSpace {
    /// Number of states.
    pub fn order(&self) -> usize {
        self.a.nrows()
    }

    /// Exact zero-order-hold discretization of a continuous model (inputs held over each
    /// sample), via the matrix exponential of `[[A, B], [0, 0]] T`.
    pub fn zoh(&self, dt_s: f64) -> Result<StateSpace> {
        crate::error::positive("dt_s", dt_s)?;
        if self.dt_s.is_some() {
            return Err(ControlError::InvalidModel {
                what: "state-space model",
                reason: "already discrete".into(),
            });
        }
        let (phi, gamma) = zoh_matrices(&self.a, &self.b, dt_s);
        Ok(StateSpace {
            a: phi,
            b: gamma,
            c: self.c.clone(),
            d: self.d.clone(),
            dt_s: Some(dt_s),
        })
    }

    /// Eigenvalues of `A` (the poles).
    pub fn poles(&self) -> Vec<C64> {
        if self.order() == 0 {
            return Vec::new();
        }
        self.a.complex_eigenvalues().iter().copied().collect()
    }

    /// Transfer function from input `input` to output `output`, evaluated at a complex point:
    /// `C (xI - A)^-1 B + D`.
    pub fn eval(&self, x: C64, output: usize, input: usize) -> Option<C64> {
        let n = self.order();
        let d = C64::new(self.d[(output, input)], 0.0);
        if n == 0 {
            return Some(d);
        }
        let m = DMatrix::<C64>::from_fn(n, n, |i, j| {
            let v = C64::new(-self.a[(i, j)], 0.0);
            if i == j {
                v + x
            } else {
                v
            }
        });
        let rhs = DVector::<C64>::from_fn(n, |i, _| C64::new(self.b[(i, input)], 0.0));
        let sol = m.lu().solve(&rhs)?;
        let mut acc = d;
        for i in 0..n {
            acc += sol[i] * self.c[(output, i)];
        }
        Some(acc)
    }
}

/// `(Phi, Gamma)` of the exact zero-order hold: `Phi = e^{AT}`, `Gamma = int_0^T e^{As} ds B`.
pub fn zoh_matrices(a: &DMatrix<f64>, b: &DMatrix<f64>, dt_s: f64) -> (DMatrix<f64>, DMatrix<f64>) {
    let n = a.nrows();
    let m = b.ncols();
    let mut aug = DMatrix::<f64>::zeros(n + m, n + m);
    aug.view_mut((0, 0), (n, n)).copy_from(&(a * dt_s));
    aug.view_mut((0, n), (n, m)).copy_from(&(b * dt_s));
    let e = aug.exp();
    (
        e.view((0, 0), (n, n)).into_owned(),
        e.view((0, n), (n, m)).into_owned(),
    )
}

/// `(A_δ, B_δ)` of the exact ZOH in delta form: `x[k+1] = x[k] + T (A_δ x[k] + B_δ u[k])`,
/// with `A_δ = (e^{AT} - I)/T` and `B_δ = (1/T) int_0^T e^{As} ds B`, computed without the
/// cancellation of `e^{AT} - I` from one exponential of `[[A, I, B], [0, 0, 0]] T`.
pub fn delta_matrices(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    dt_s: f64,
) -> (DMatrix<f64>, DMatrix<f64>) {
    let n = a.nrows();
    let m = b.ncols();
    let mut aug = DMatrix::<f64>::zeros(2 * n + m, 2 * n + m);
    aug.view_mut((0, 0), (n, n)).copy_from(&(a * dt_s));
    for i in 0..n {
        aug[(i, n + i)] = dt_s;
    }
    aug.view_mut((0, 2 * n), (n, m)).copy_from(&(b * dt_s));
    let e = aug.exp();
    let psi_t = e.view((0, n), (n, n)).into_owned(); // int_0^T e^{As} ds
    let ad = a * &psi_t / dt_s;
    let bd = e.view((0, 2 * n), (n, m)).into_owned() / dt_s;
    (ad, bd)
}

/// Characteristic polynomial `det(xI - A)` from the eigenvalues of `A`.
pub fn charpoly(a: &DMatrix<f64>) -> Poly {
    if a.nrows() == 0 {
        return Poly::constant(1.0);
    }
    let eig: Vec<C64> = a.complex_eigenvalues().iter().copied().collect();
    Poly::from_roots(&eig, 1.0)
}

/// Transfer function `C (xI - A)^-1 B + D` from `input` to `output`, using
/// `C adj(xI - A) B = det(xI - A + B C) - det(xI - A)` with `B` scaled so that `B C` is of the
/// size of `A` (the numerator is linear in `B`, so the scale is divided out exactly).
pub fn ss_to_tf(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    c: &DMatrix<f64>,
    d: &DMatrix<f64>,
    output: usize,
    input: usize,
) -> Result<(Poly, Poly)> {
    let den = charpoly(a);
    let dd = d[(output, input)];
    let bcol = b.column(input).into_owned();
    let crow = c.row(output).into_owned();
    let (nb, nc, na) = (bcol.norm(), crow.norm(), a.norm());
    let strictly = if nb == 0.0 || nc == 0.0 {
        Poly::zero()
    } else {
        let k = if na > 0.0 {
            na / (nb * nc)
        } else {
            1.0 / (nb * nc)
        };
        let bc = &bcol * &crow * k;
        (&charpoly(&(a - bc)) - &den).scale(1.0 / k)
    };
    let num = &strictly + &den.scale(dd);
    if !num.is_finite() || !den.is_finite() {
        return Err(ControlError::InvalidModel {
            what: "state-space model",
            reason: "non-finite transfer function".into(),
        });
    }
    Ok((num, den))
}

/// `(e^{λT} - 1)/T` without cancellation for small `λT`.
pub fn delta_of_s(lambda: C64, dt_s: f64) -> C64 {
    let x = lambda * dt_s;
    let (a, b) = (x.re, x.im);
    let half = (b / 2.0).sin();
    C64::new(a.exp_m1() * b.cos() - 2.0 * half * half, a.exp() * b.sin()) / dt_s
}

/// `δ` on the unit circle at angular frequency `w`: `(e^{jwT} - 1)/T`.
pub fn delta_at_freq(w: f64, dt_s: f64) -> C64 {
    delta_of_s(C64::new(0.0, w), dt_s)
}

/// `z = 1 + T δ`.
pub fn z_of_delta(delta: C64, dt_s: f64) -> C64 {
    C64::new(1.0, 0.0) + delta * dt_s
}

/// `|1 + T δ| < 1`, evaluated as `2 Re δ + T |δ|^2 < 0` to keep precision near `z = 1`.
pub fn delta_is_stable(delta: C64, dt_s: f64) -> bool {
    2.0 * delta.re + dt_s * delta.norm_sqr() < 0.0
}

/// Whether every root of the δ-polynomial `p` satisfies [`delta_is_stable`], decided without
/// computing roots where the answer is clear: `Some(true)` or `Some(false)` from the Routh
/// array of `p` taken to the `w` plane (`z = (1 + w)/(1 - w)`, so `δ = (2/T) w/(1 - w)` and
/// the unit disc is the left half-plane), `None` when an entry of the array's first column is
/// too close to zero to trust (a root near `|z| = 1`, at `z = -1`, or rounding): the caller
/// then decides from the roots. O(n²) flops where the roots cost an eigenvalue problem.
pub fn delta_poly_is_stable(p: &Poly, dt_s: f64) -> Option<bool> {
    let n = p.degree();
    if p.is_zero() || !p.is_finite() || !(dt_s > 0.0) {
        return None;
    }
    // Q(w) = sum_k a_k (2/T)^k w^k (1 - w)^(n - k), ascending coefficients.
    let mut q = vec![0.0; n + 1];
    let one_minus_w = Poly::new(vec![1.0, -1.0]);
    let mut tail = Poly::constant(1.0); // (1 - w)^(n - k), built from k = n down
    for k in (0..=n).rev() {
        let a = p.coeff(k) * (2.0 / dt_s).powi(k as i32);
        for (i, c) in tail.coeffs().iter().enumerate() {
            q[k + i] += a * c;
        }
        tail = &tail * &one_minus_w;
    }
    let scale = q.iter().fold(0.0_f64, |m, c| m.max(c.abs()));
    if !(scale > 0.0) || !scale.is_finite() {
        return None;
    }
    let tiny = 1e-9;
    if q[n].abs() <= tiny * scale {
        return None; // degree drops: a root at or near z = -1
    }
    let sign = q[n].signum();
    let desc: Vec<f64> = q.iter().rev().map(|c| c * sign / scale).collect();
    let mut prev: Vec<f64> = desc.iter().step_by(2).copied().collect();
    let mut cur: Vec<f64> = desc.iter().skip(1).step_by(2).copied().collect();
    for _ in 0..n {
        let row_max = cur.iter().fold(0.0_f64, |m, c| m.max(c.abs()));
        let lead = cur.first().copied().unwrap_or(0.0);
        if lead.abs() <= tiny * row_max.max(prev[0].abs()) {
            return None;
        }
        if lead < 0.0 {
            return Some(false);
        }
        let next: Vec<f64> = (0..prev
            .len()
            .saturating_sub(1)
            .max(cur.len().saturating_sub(1)))
            .map(|i| {
                let a = prev.get(i + 1).copied().unwrap_or(0.0);
                let b = cur.get(i + 1).copied().unwrap_or(0.0);
                a - prev[0] * b / lead
            })
            .collect();
        prev = cur;
        cur = next;
        if cur.is_empty() {
            break;
        }
    }
    Some(true)
}

/// The same polynomial in `z`: substitutes `δ = (z - 1)/T`.
pub fn delta_to_z(p: &Poly, dt_s: f64) -> Poly {
    p.compose(&Poly::new(vec![-1.0 / dt_s, 1.0 / dt_s]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_routh_verdict_on_delta_polynomials_agrees_with_their_roots() {
        use crate::noise::Rng;
        let dt = 1e-3;
        let mut rng = Rng::new(7);
        let (mut decided, mut stable) = (0, 0);
        for trial in 0..4000 {
            let n = 1 + trial % 9;
            // roots in δ from z = rho e^{i theta} near and across the unit circle, in pairs
            let mut roots = Vec::new();
            while roots.len() < n {
                let rho = 0.2 + 1.0 * rng.uniform();
                let th = std::f64::consts::PI * rng.uniform();
                let z = C64::from_polar(rho, th);
                let d = (z - C64::new(1.0, 0.0)) / dt;
                if roots.len() + 2 <= n && th > 1e-3 {
                    roots.push(d);
                    roots.push(d.conj());
                } else {
                    roots.push(C64::new(d.re, 0.0) + C64::new(z.norm() - z.re, 0.0) / dt);
                }
            }
            let p = Poly::from_roots(&roots, 1.0 + 3.0 * rng.uniform());
            let truth = roots.iter().all(|&d| delta_is_stable(d, dt));
            if let Some(v) = delta_poly_is_stable(&p, dt) {
                decided += 1;
                stable += usize::from(v);
                assert_eq!(v, truth, "trial {trial}: roots {roots:?}");
            }
        }
        // the fast path decides nearly everything and sees both verdicts
        assert!(decided > 3800, "decided {decided}");
        assert!(
            stable > 200 && stable < decided - 200,
            "stable {stable} of {decided}"
        );
        // a root on the circle (z = -1 and z = 1) is left to the roots
        let p = Poly::from_roots(&[C64::new(-2.0 / dt, 0.0), C64::new(-5.0, 0.0)], 1.0);
        assert_eq!(delta_poly_is_stable(&p, dt), None);
    }

    #[test]
    fn realization_matches_transfer_function() {
        let tf = TransferFunction::continuous(
            Poly::from_descending(&[2.0, 3.0, 1.0]),
            Poly::from_descending(&[1.0, 39.2, 840.0, 0.0]),
        )
        .expect("tf");
        let ss = tf.to_state_space().expect("ss");
        for w in [0.1, 1.0, 10.0, 100.0, 1000.0] {
            let x = C64::new(0.3, w);
            let a = tf.eval(x);
            let b = ss.eval(x, 0, 0).expect("eval");
            assert!((a - b).norm() <= 1e-12 * a.norm(), "{a} vs {b}");
        }
    }

    #[test]
    fn zoh_of_first_order_lag_by_hand() {
        // x' = -a x + b u: Phi = e^{-aT}, Gamma = b (1 - e^{-aT}) / a
        let (a, b, t) = (3.0_f64, 2.0_f64, 0.01_f64);
        let ss = StateSpace {
            a: DMatrix::from_element(1, 1, -a),
            b: DMatrix::from_element(1, 1, b),
            c: DMatrix::from_element(1, 1, 1.0),
            d: DMatrix::zeros(1, 1),
            dt_s: None,
        };
        let z = ss.zoh(t).expect("zoh");
        assert!((z.a[(0, 0)] - (-a * t).exp()).abs() < 1e-15);
        assert!((z.b[(0, 0)] - b * (1.0 - (-a * t).exp()) / a).abs() < 1e-15);
        // integrator: Phi = 1, Gamma = T
        let int = StateSpace {
            a: DMatrix::zeros(1, 1),
            ..ss
        };
        let z = int.zoh(t).expect("zoh");
        assert_eq!(z.a[(0, 0)], 1.0);
        assert!((z.b[(0, 0)] - 2.0 * t).abs() < 1e-16);
    }

    #[test]
    fn zoh_transfer_function_by_hand() {
        // b/(s(s+a)) -> ZOH: with E = e^{-aT}, num = (b/a^2)[(aT - 1 + E) z + (1 - E - aT E)],
        // den = (z - 1)(z - E).
        let (a, b, t) = (4.0_f64, 3.0_f64, 0.05_f64);
        let tf = TransferFunction::continuous(Poly::constant(b), Poly::new(vec![0.0, a, 1.0]))
            .expect("tf");
        let d = tf.zoh(t).expect("zoh");
        let e = (-a * t).exp();
        let k = b / (a * a);
        let num = Poly::new(vec![k * (1.0 - e - a * t * e), k * (a * t - 1.0 + e)]);
        let den = &Poly::new(vec![-1.0, 1.0]) * &Poly::new(vec![-e, 1.0]);
        let (nz, dz) = (delta_to_z(&d.num, t), delta_to_z(&d.den, t));
        let lead = dz.leading();
        assert!(
            nz.scale(1.0 / lead).rel_diff(&num) < 1e-10,
            "{} vs {}",
            nz.scale(1.0 / lead),
            num
        );
        assert!(dz.scale(1.0 / lead).rel_diff(&den) < 1e-12);
        // the delta form tends to the continuous one as T -> 0
        let fine = tf.zoh(1e-7).expect("zoh");
        assert!(fine.den.monic().rel_diff(&tf.den) < 1e-6);
        assert!((fine.num.coeff(0) / fine.den.leading() - b).abs() < 1e-5);
    }

    #[test]
    fn delta_maps_are_precise() {
        let t = 1e-5;
        let d = delta_of_s(C64::new(-100.0, 30.0), t);
        // first-order: (e^{x} - 1)/T ~ lambda (1 + x/2)
        let lam = C64::new(-100.0, 30.0);
        let want = lam + lam * lam * t / 2.0 + lam * lam * lam * t * t / 6.0;
        assert!((d - want).norm() < 1e-9 * want.norm());
        assert!(delta_is_stable(d, t));
        assert!(!delta_is_stable(delta_of_s(C64::new(1e-3, 0.0), t), t));
        assert!((delta_at_freq(0.0, t)).norm() == 0.0);
    }

    #[test]
    fn state_space_to_tf_round_trip() {
        let tf = TransferFunction::continuous(
            Poly::from_descending(&[2.0, 3.0, 183440.0]),
            Poly::from_descending(&[1.0, 39.2, 840.0, 0.0]),
        )
        .expect("tf");
        let ss = tf.to_state_space().expect("ss");
        let (n, d) = ss_to_tf(&ss.a, &ss.b, &ss.c, &ss.d, 0, 0).expect("tf");
        assert!(n.rel_diff(&tf.num) < 1e-12, "{n}");
        assert!(d.rel_diff(&tf.den) < 1e-12, "{d}");
    }

    #[test]
    fn bad_models_are_errors() {
        assert!(TransferFunction::continuous(Poly::constant(1.0), Poly::zero()).is_err());
        assert!(TransferFunction::continuous(Poly::constant(f64::NAN), Poly::s()).is_err());
        let improper = TransferFunction::continuous(Poly::s().shift(1), Poly::s()).expect("tf");
        assert!(improper.to_state_space().is_err());
        assert!(TransferFunction::discrete(Poly::constant(1.0), Poly::s(), 0.0).is_err());
    }
}
