//! The 2-DOF controller design of Sun et al. (after Qiu, Zhou and Huang), for any strictly
//! proper SISO plant `P = b/a` of degree `n`.
//!
//! 1. `P(s) = b(s)/a(s)`, `deg b < deg a = n`.
//! 2. `rho^2 a(-s) a(s) + b(-s) b(s) = d_rho(-s) d_rho(s)`, `d_rho` Hurwitz, degree `n`.
//! 3. `-k^2 s^2 a(-s) a(s) + lambda^2 b(-s) b(s) = d_lk(-s) d_lk(s)`, `d_lk` Hurwitz, degree `n+1`.
//! 4. `a p + b q = d_rho d_lk` with `p(0) = 0` (type 1), `deg p = n+1`, `deg q <= n`:
//!    a square linear system of `2n+2` equations, solved with LU after frequency scaling.
//! 5. `C1 = d_rho(0)/b(0) * d_lk / p`, `C2 = q / p`; the control law is `u = C1 r - C2 y`.
//!
//! The reference-to-output map is then `y/r = P C1 / (1 + P C2) = b d_rho(0) / (b(0) d_rho)`:
//! `d_lk` cancels, so the tracking response depends on `rho` alone, while `lambda` and `k`
//! shape disturbance and noise rejection (the loop `P C2`). This is what lets `bws tune`
//! search over `rho` only. `d_lk` plays the role of the observer polynomial of an RST design
//! (`C1`'s numerator is `t0 * d_lk`), which is why it is also the default anti-windup
//! polynomial (Åström and Wittenmark's recommendation `A_aw = A_o`).

use crate::controller::LinearController;
use crate::error::{positive, ControlError, Result};
use crate::poly::Poly;
use crate::spectral::spectral_factor;
use crate::tf::TransferFunction;
use nalgebra::{DMatrix, DVector};

/// The three design weights.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Weights {
    /// Weight of the control effort `u` relative to the tracking error `e` (> 0).
    pub rho: f64,
    /// Weight of the disturbance `d` relative to the reference `r` (> 0).
    pub lambda: f64,
    /// Weight of the noise `n` relative to the reference `r` (the paper's k or kappa, > 0).
    pub kappa: f64,
}

impl Weights {
    /// Validated weights: each finite and strictly positive.
    pub fn new(rho: f64, lambda: f64, kappa: f64) -> Result<Self> {
        Ok(Weights {
            rho: positive("rho", rho)?,
            lambda: positive("lambda", lambda)?,
            kappa: positive("kappa", kappa)?,
        })
    }
}

/// Everything the five steps produce.
#[derive(Clone, Debug, PartialEq)]
pub struct TwoDofDesign {
    /// The plant designed for.
    pub plant: TransferFunction,
    /// The weights used.
    pub weights: Weights,
    /// Step 2 factor, degree n.
    pub d_rho: Poly,
    /// Step 3 factor, degree n+1.
    pub d_lambda_kappa: Poly,
    /// Step 4 denominator, degree n+1, `p(0) = 0`.
    pub p: Poly,
    /// Step 4 numerator of `C2`, degree <= n.
    pub q: Poly,
    /// Numerator of `C1`: `d_rho(0)/b(0) * d_lk`.
    pub c1_num: Poly,
    /// Relative residual of `a p + b q - d_rho d_lk` (coefficient max norm).
    pub diophantine_residual: f64,
}

impl TwoDofDesign {
    /// `C1(s) = c1_num / p`.
    pub fn c1(&self) -> TransferFunction {
        TransferFunction {
            num: self.c1_num.clone(),
            den: self.p.clone(),
            dt_s: None,
        }
    }

    /// `C2(s) = q / p`.
    pub fn c2(&self) -> TransferFunction {
        TransferFunction {
            num: self.q.clone(),
            den: self.p.clone(),
            dt_s: None,
        }
    }

    /// The target closed-loop map `b d_rho(0) / (b(0) d_rho)`.
    pub fn tracking_tf(&self) -> TransferFunction {
        let b = &self.plant.num;
        let k = self.d_rho.coeff(0) / b.coeff(0);
        TransferFunction {
            num: b.scale(k),
            den: self.d_rho.clone(),
            dt_s: None,
        }
    }

    /// The controller in the common-denominator form `p u = c1_num r - q y`, with `d_lk`
    /// as its anti-windup (observer) polynomial.
    pub fn controller(&self) -> Result<LinearController> {
        LinearController::new(
            self.p.clone(),
            self.c1_num.clone(),
            -&self.q,
            Some(self.d_lambda_kappa.clone()),
        )
    }
}

/// Runs the five-step procedure for the strictly proper plant `b/a`.
pub fn design(plant: &TransferFunction, weights: Weights) -> Result<TwoDofDesign> {
    let weights = Weights::new(weights.rho, weights.lambda, weights.kappa)?;
    if plant.dt_s.is_some() {
        return Err(ControlError::InvalidModel {
            what: "plant",
            reason: "the design procedure takes a continuous-time plant".into(),
        });
    }
    let (a, b) = (&plant.den, &plant.num);
    if b.is_zero() {
        return Err(ControlError::InvalidModel {
            what: "plant",
            reason: "numerator b(s) is zero".into(),
        });
    }
    let n = a.degree();
    if b.degree() >= n {
        return Err(ControlError::ImproperPlant {
            num_degree: b.degree(),
            den_degree: n,
        });
    }
    if b.coeff(0) == 0.0 {
        return Err(ControlError::InvalidModel {
            what: "plant",
            reason: "b(0) = 0: a zero at s = 0 would cancel the controller's integrator (C1 \
             needs b(0) != 0)"
                .into(),
        });
    }
    let aa = &a.compose_neg() * a;
    let bb = &b.compose_neg() * b;
    // Step 2
    let f_rho = &aa.scale(weights.rho * weights.rho) + &bb;
    let d_rho = spectral_factor(&f_rho)?;
    // Step 3
    let f_lk = &aa.shift(2).scale(-weights.kappa * weights.kappa)
        + &bb.scale(weights.lambda * weights.lambda);
    let d_lk = spectral_factor(&f_lk)?;
    // Step 4
    let target = &d_rho * &d_lk;
    let (p, q) = solve_type1_diophantine(a, b, &target)?;
    let residual = (&(&(a * &p) + &(b * &q)) - &target).norm_inf() / target.norm_inf();
    // Step 5
    let c1_num = d_lk.scale(d_rho.coeff(0) / b.coeff(0));
    Ok(TwoDofDesign {
        plant: plant.clone(),
        weights,
        d_rho,
        d_lambda_kappa: d_lk,
        p,
        q,
        c1_num,
        diophantine_residual: residual,
    })
}

/// Solves `a p + b q = d` for `p = s p~` (`deg p~ = n`) and `deg q <= n`, where
/// `n = deg a` and `deg d = 2n+1`. Unknowns `[p~_0..p~_n, q_0..q_n]`.
///
/// The system is built for the frequency-scaled polynomials `x(sigma t)` with `sigma` the
/// geometric mean root size of `d`, then row-equilibrated, so that coefficients of very
/// different magnitudes (183440 beside 1) do not spoil the LU solution.
pub fn solve_type1_diophantine(a: &Poly, b: &Poly, d: &Poly) -> Result<(Poly, Poly)> {
    let n = a.degree();
    let m = 2 * n + 2;
    if d.degree() > 2 * n + 1 {
        return Err(ControlError::InvalidModel {
            what: "Diophantine right-hand side",
            reason: format!("degree {} exceeds 2n+1 = {}", d.degree(), 2 * n + 1),
        });
    }
    let sigma = if d.coeff(0) != 0.0 {
        (d.coeff(0).abs() / d.leading().abs()).powf(1.0 / d.degree().max(1) as f64)
    } else {
        1.0
    };
    let sigma = if sigma.is_finite() && sigma > 0.0 {
        sigma
    } else {
        1.0
    };
    let (as_, bs, ds) = (
        a.scale_variable(sigma),
        b.scale_variable(sigma),
        d.scale_variable(sigma),
    );
    let mut mat = DMatrix::<f64>::zeros(m, m);
    let mut rhs = DVector::<f64>::zeros(m);
    for k in 0..m {
        rhs[k] = ds.coeff(k);
        // p = s p~: coefficient of s^k in a s p~ is sum_i a_{k-1-i} p~_i
        for i in 0..=n {
            if k > i {
                mat[(k, i)] = as_.coeff(k - 1 - i);
            }
        }
        for j in 0..=n {
            if k >= j {
                mat[(k, n + 1 + j)] = bs.coeff(k - j);
            }
        }
    }
    for k in 0..m {
        let norm = mat.row(k).iter().fold(0.0_f64, |acc, x| acc.max(x.abs()));
        if norm > 0.0 {
            mat.row_mut(k).scale_mut(1.0 / norm);
            rhs[k] /= norm;
        }
    }
    let lu = mat.clone().lu();
    let mut x = lu.solve(&rhs).ok_or(ControlError::SingularDiophantine)?;
    // One step of iterative refinement.
    let r = &rhs - &mat * &x;
    if let Some(dx) = lu.solve(&r) {
        x += dx;
    }
    if x.iter().any(|v| !v.is_finite()) {
        return Err(ControlError::SingularDiophantine);
    }
    let ptilde = Poly::new((0..=n).map(|i| x[i]).collect()).scale_variable(1.0 / sigma);
    let q = Poly::new((0..=n).map(|j| x[n + 1 + j]).collect()).scale_variable(1.0 / sigma);
    // p(s) = s p~(s); undo the scaling of the extra s factor as well.
    let p = ptilde.shift(1).scale(1.0 / sigma);
    // Singular systems can still "solve" to garbage: check the identity.
    let res = (&(&(a * &p) + &(b * &q)) - d).norm_inf() / d.norm_inf();
    if !(res < 1e-6) {
        return Err(ControlError::SingularDiophantine);
    }
    Ok((p, q))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::SeaParams;
    use crate::poly::C64;

    fn paper_plant() -> TransferFunction {
        SeaParams::default().plant().expect("plant")
    }

    /// Plants of order 1 to 5, with and without integrators and zeros.
    pub(crate) fn made_up_plants() -> Vec<TransferFunction> {
        let tf = |num: &[f64], den: &[f64]| {
            TransferFunction::continuous(Poly::from_descending(num), Poly::from_descending(den))
                .expect("tf")
        };
        vec![
            tf(&[2.0], &[1.0, 3.0]),
            tf(&[5.0], &[1.0, 0.0]),
            tf(&[1.0, 4.0], &[1.0, 2.0, 10.0]),
            tf(&[3.0], &[1.0, -1.0, 2.0]), // unstable plant
            tf(&[10.0, 20.0], &[1.0, 6.0, 11.0, 6.0]),
            tf(&[-1.0, 2.0], &[1.0, 4.0, 6.0, 4.0, 1.0]), // non-minimum phase zero
            tf(&[100.0], &[1.0, 10.0, 45.0, 120.0, 210.0, 0.0]),
        ]
    }

    fn check_identities(d: &TwoDofDesign) {
        let (a, b) = (&d.plant.den, &d.plant.num);
        let n = a.degree();
        // a p + b q = d_rho d_lk
        assert!(
            d.diophantine_residual <= 1e-9,
            "residual {}",
            d.diophantine_residual
        );
        let lhs = &(a * &d.p) + &(b * &d.q);
        assert!(lhs.rel_diff(&(&d.d_rho * &d.d_lambda_kappa)) <= 1e-9);
        // degrees and type 1
        assert_eq!(d.d_rho.degree(), n);
        assert_eq!(d.d_lambda_kappa.degree(), n + 1);
        assert_eq!(d.p.degree(), n + 1);
        assert!(d.q.degree() <= n);
        assert!(d.p.coeff(0).abs() <= 1e-12 * d.p.norm_inf());
        // spectral identities
        let aa = &a.compose_neg() * a;
        let bb = &b.compose_neg() * b;
        let w = d.weights;
        let f_rho = &aa.scale(w.rho * w.rho) + &bb;
        assert!((&d.d_rho.compose_neg() * &d.d_rho).rel_diff(&f_rho) < 1e-10);
        // stable factors, stable closed loop
        for r in d
            .d_rho
            .roots()
            .expect("roots")
            .iter()
            .chain(d.d_lambda_kappa.roots().expect("roots").iter())
        {
            assert!(r.re < 0.0, "unstable root {r}");
        }
        // r -> y map equals b d_rho(0)/(b(0) d_rho), checked pointwise against P C1/(1 + P C2)
        let (c1, c2, tr) = (d.c1(), d.c2(), d.tracking_tf());
        for w in [0.0, 0.3, 3.0, 30.0, 300.0] {
            let s = C64::new(0.0, w) + C64::new(1e-3, 0.0);
            let p = d.plant.eval(s);
            let y_r = p * c1.eval(s) / (C64::new(1.0, 0.0) + p * c2.eval(s));
            let want = tr.eval(s);
            assert!(
                (y_r - want).norm() <= 1e-8 * want.norm().max(1e-12),
                "w={w}: {y_r} vs {want}"
            );
        }
        // unit DC gain of the tracking map
        assert!((tr.dc_gain() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn paper_plant_identities() {
        for (rho, lambda, kappa) in [
            (0.091, 0.53, 0.1715),
            (0.067, 0.726, 0.1322),
            (3.0, 10.0, 2.0),
        ] {
            let d = design(&paper_plant(), Weights::new(rho, lambda, kappa).expect("w"))
                .expect("design");
            check_identities(&d);
        }
    }

    #[test]
    fn made_up_plant_identities() {
        for plant in made_up_plants() {
            for (rho, lambda, kappa) in [(0.1, 1.0, 0.1), (1.0, 0.5, 2.0), (10.0, 3.0, 0.01)] {
                let d = design(&plant, Weights::new(rho, lambda, kappa).expect("w"))
                    .unwrap_or_else(|e| panic!("{plant:?}: {e}"));
                check_identities(&d);
            }
        }
    }

    #[test]
    fn first_order_plant_by_hand() {
        // P = b0/(s + a0). Step 2: rho^2 (a0^2 - s^2) + b0^2 => d_rho = rho s + sqrt(rho^2 a0^2 + b0^2).
        // Step 3: -k^2 s^2 (a0^2 - s^2) + l^2 b0^2 = k^2 s^4 - k^2 a0^2 s^2 + l^2 b0^2
        //   => d_lk = k s^2 + sqrt(k^2 a0^2 + 2 k l b0) s + l b0
        //   (match g(-s)g(s) = g2^2 s^4 + (2 g0 g2 - g1^2) s^2 + g0^2).
        let (a0, b0) = (3.0_f64, 2.0_f64);
        let (rho, l, k) = (0.5_f64, 1.5_f64, 0.2_f64);
        let plant =
            TransferFunction::continuous(Poly::constant(b0), Poly::new(vec![a0, 1.0])).expect("tf");
        let d = design(&plant, Weights::new(rho, l, k).expect("w")).expect("design");
        let d_rho = Poly::new(vec![(rho * rho * a0 * a0 + b0 * b0).sqrt(), rho]);
        let g0 = l * b0;
        let g2 = k;
        let g1 = (2.0 * g0 * g2 + k * k * a0 * a0).sqrt();
        let d_lk = Poly::new(vec![g0, g1, g2]);
        assert!(d.d_rho.rel_diff(&d_rho) < 1e-13, "{}", d.d_rho);
        assert!(
            d.d_lambda_kappa.rel_diff(&d_lk) < 1e-12,
            "{}",
            d.d_lambda_kappa
        );
        // Step 4 by hand: (s + a0)(p2 s^2 + p1 s) + b0 (q1 s + q0) = D3 s^3 + D2 s^2 + D1 s + D0
        // => p2 = D3, p1 = D2 - a0 p2, q1 = (D1 - a0 p1)/b0, q0 = D0/b0.
        let big = &d_rho * &d_lk;
        let p2 = big.coeff(3);
        let p1 = big.coeff(2) - a0 * p2;
        let q1 = (big.coeff(1) - a0 * p1) / b0;
        let q0 = big.coeff(0) / b0;
        assert!(d.p.rel_diff(&Poly::new(vec![0.0, p1, p2])) < 1e-12);
        assert!(d.q.rel_diff(&Poly::new(vec![q0, q1])) < 1e-12);
    }

    #[test]
    fn bad_inputs_are_clear_errors() {
        let p = paper_plant();
        for (r, l, k, name) in [
            (0.0, 1.0, 1.0, "rho"),
            (-1.0, 1.0, 1.0, "rho"),
            (1.0, f64::NAN, 1.0, "lambda"),
            (1.0, 1.0, f64::INFINITY, "kappa"),
        ] {
            let e = Weights::new(r, l, k).expect_err("bad weight");
            assert!(e.to_string().contains(name), "{e}");
            let e = design(
                &p,
                Weights {
                    rho: r,
                    lambda: l,
                    kappa: k,
                },
            )
            .expect_err("bad weight");
            assert!(e.to_string().contains(name), "{e}");
        }
        let improper =
            TransferFunction::continuous(Poly::new(vec![1.0, 1.0]), Poly::new(vec![1.0, 1.0]))
                .expect("tf");
        assert!(matches!(
            design(&improper, Weights::new(1.0, 1.0, 1.0).expect("w")),
            Err(ControlError::ImproperPlant {
                num_degree: 1,
                den_degree: 1
            })
        ));
        let zero_at_origin =
            TransferFunction::continuous(Poly::s(), Poly::new(vec![1.0, 1.0, 1.0])).expect("tf");
        assert!(design(&zero_at_origin, Weights::new(1.0, 1.0, 1.0).expect("w")).is_err());
        // Pole-zero cancellation on the imaginary axis: b and a share the root +-j.
        let shared = TransferFunction::continuous(
            Poly::from_descending(&[1.0, 0.0, 1.0]),
            Poly::from_descending(&[1.0, 1.0, 1.0, 1.0]),
        )
        .expect("tf");
        assert!(design(&shared, Weights::new(1.0, 1.0, 1.0).expect("w")).is_err());
    }
}
