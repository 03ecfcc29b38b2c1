//! Spectral factorization of even polynomials: `f(s) = g(-s) g(s)` with `g` Hurwitz.
//!
//! An even polynomial is a polynomial in `w = s^2`: `f(s) = h(s^2)`. Its roots come in pairs
//! `±sqrt(w_i)`, so finding the `n` roots of `h` (half the degree, and no need to sort roots
//! into pairs) and keeping `-sqrt(w_i)` (the root in the open left half plane) gives the
//! stable factor exactly, up to the leading coefficient, which follows from
//! `(-1)^n g_n^2 = f_{2n}`. A root `w_i` on the non-positive real axis means a root of `f` on
//! the imaginary axis, where no stable factor exists: that is an error, not a silent choice.

use crate::error::{ControlError, Result};
use crate::poly::{Poly, C64};

/// Relative size of odd coefficients tolerated as rounding noise in an "even" polynomial.
pub const EVEN_TOLERANCE: f64 = 1e-12;

/// Relative distance from the imaginary axis below which a root counts as lying on it.
pub const AXIS_TOLERANCE: f64 = 1e-9;

/// The Hurwitz spectral factor `g` (all roots in Re s < 0, positive leading coefficient)
/// of an even polynomial `f = g(-s) g(s)`.
pub fn spectral_factor(f: &Poly) -> Result<Poly> {
    if !f.is_finite() {
        return Err(ControlError::InvalidModel {
            what: "polynomial to factor",
            reason: "coefficients must be finite".into(),
        });
    }
    if f.is_zero() {
        return Err(ControlError::NotFactorable("the zero polynomial"));
    }
    let (index, ratio) = f.oddness();
    if ratio > EVEN_TOLERANCE {
        return Err(ControlError::NotEven { index, ratio });
    }
    let n = f.degree() / 2;
    // f_{2n} = (-1)^n g_n^2 must be positive after the sign flip.
    let lead = f.leading() * if n % 2 == 1 { -1.0 } else { 1.0 };
    if lead <= 0.0 {
        return Err(ControlError::NotFactorable(
            "leading coefficient has the wrong sign: f(jw) < 0 for large w",
        ));
    }
    let h = Poly::new((0..=n).map(|i| f.coeff(2 * i)).collect());
    let w_roots = h.roots()?;
    let mut s_roots = Vec::with_capacity(n);
    for w in w_roots {
        let s = w.sqrt(); // principal branch: Re >= 0
        if s.re <= AXIS_TOLERANCE * s.norm() || s.norm() == 0.0 {
            return Err(ControlError::RootOnImaginaryAxis {
                re: 0.0,
                im: s.im.abs(),
            });
        }
        s_roots.push(-s);
    }
    let g = Poly::from_roots(&s_roots, lead.sqrt());
    Ok(polish(f, g))
}

/// One Newton step on the coefficients of `g` for `g(-s)g(s) = f`, kept only if it lowers the
/// residual. The roots above already give ~1e-13; this removes rounding from the product.
fn polish(f: &Poly, g: Poly) -> Poly {
    let residual = |g: &Poly| (&(&g.compose_neg() * g) - f).norm_inf() / f.norm_inf();
    let r0 = residual(&g);
    let n = g.degree();
    // Jacobian of the even coefficients of g(-s)g(s) with respect to g's coefficients.
    let m = n + 1;
    let mut jac = nalgebra::DMatrix::<f64>::zeros(m, m);
    let mut rhs = nalgebra::DVector::<f64>::zeros(m);
    let prod = &g.compose_neg() * &g;
    for k in 0..m {
        // coefficient of s^{2k}: sum_{i+j=2k} (-1)^i g_i g_j
        rhs[k] = f.coeff(2 * k) - prod.coeff(2 * k);
        for j in 0..m {
            let mut d = 0.0;
            // derivative w.r.t. g_j: terms with i = 2k - j (both positions)
            if 2 * k >= j && 2 * k - j <= n {
                let i = 2 * k - j;
                let sign_i = if i % 2 == 1 { -1.0 } else { 1.0 };
                let sign_j = if j % 2 == 1 { -1.0 } else { 1.0 };
                d += (sign_i + sign_j) * g.coeff(i);
            }
            jac[(k, j)] = d;
        }
    }
    match jac.lu().solve(&rhs) {
        Some(delta) => {
            let cand = Poly::new((0..m).map(|i| g.coeff(i) + delta[i]).collect());
            if cand.is_finite() && residual(&cand) < r0 {
                cand
            } else {
                g
            }
        }
        None => g,
    }
}

/// Roots of `p`, checking that every one lies in the open left half plane.
pub fn is_hurwitz(p: &Poly) -> Result<bool> {
    Ok(p.roots()?.iter().all(|r: &C64| r.re < 0.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check_factor(f: &Poly, g: &Poly) {
        let back = &g.compose_neg() * g;
        assert!(back.rel_diff(f) < 1e-12, "residual {}", back.rel_diff(f));
        assert!(g.leading() > 0.0);
        assert!(is_hurwitz(g).expect("roots"));
    }

    #[test]
    fn first_order_closed_form() {
        // f = rho^2 (a^2 - s^2) + b^2 for a(s) = s + a0, b = b0:
        // rho^2 a(-s)a(s) + b^2 = -rho^2 s^2 + rho^2 a0^2 + b0^2 = g(-s) g(s)
        // with g = rho s + sqrt(rho^2 a0^2 + b0^2).
        let (rho, a0, b0) = (0.3_f64, 2.0_f64, 5.0_f64);
        let f = Poly::new(vec![rho * rho * a0 * a0 + b0 * b0, 0.0, -rho * rho]);
        let g = spectral_factor(&f).expect("factor");
        assert!((g.coeff(1) - rho).abs() < 1e-14);
        assert!((g.coeff(0) - (rho * rho * a0 * a0 + b0 * b0).sqrt()).abs() < 1e-13);
        check_factor(&f, &g);
    }

    #[test]
    fn butterworth_of_order_three() {
        // 1 - s^6 = g(-s) g(s) with g the 3rd order Butterworth s^3 + 2 s^2 + 2 s + 1.
        let f = Poly::new(vec![1.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]);
        let g = spectral_factor(&f).expect("factor");
        let want = Poly::from_descending(&[1.0, 2.0, 2.0, 1.0]);
        assert!(g.rel_diff(&want) < 1e-13, "{g}");
    }

    #[test]
    fn recovers_random_hurwitz_factors() {
        // Build g from known stable roots, form g(-s) g(s), factor it back.
        let cases: Vec<Vec<C64>> = vec![
            vec![C64::new(-1.0, 0.0)],
            vec![C64::new(-0.5, 3.0), C64::new(-0.5, -3.0)],
            vec![
                C64::new(-19.6, 20.0),
                C64::new(-19.6, -20.0),
                C64::new(-126.0, 0.0),
            ],
            vec![
                C64::new(-0.01, 0.0),
                C64::new(-2.0, 0.0),
                C64::new(-300.0, 50.0),
                C64::new(-300.0, -50.0),
                C64::new(-7000.0, 0.0),
            ],
        ];
        for roots in cases {
            let g = Poly::from_roots(&roots, 2.5);
            let f = &g.compose_neg() * &g;
            let got = spectral_factor(&f).expect("factor");
            assert!(
                got.rel_diff(&g) < 1e-9,
                "{got} vs {g}: {}",
                got.rel_diff(&g)
            );
            check_factor(&f, &got);
        }
    }

    #[test]
    fn rejects_odd_and_axis_and_negative() {
        assert!(matches!(
            spectral_factor(&Poly::new(vec![1.0, 0.5, 1.0])),
            Err(ControlError::NotEven { index: 1, .. })
        ));
        // s^2 + 4 has roots +-2j on the axis (and the wrong sign for n = 1 anyway: use s^4 + 5 s^2 + 4)
        let f = Poly::new(vec![4.0, 0.0, 5.0, 0.0, 1.0]);
        assert!(matches!(
            spectral_factor(&f),
            Err(ControlError::RootOnImaginaryAxis { .. })
        ));
        // s^2 (root at 0, on the axis)
        let f = Poly::new(vec![0.0, 0.0, -1.0]);
        assert!(matches!(
            spectral_factor(&f),
            Err(ControlError::RootOnImaginaryAxis { .. })
        ));
        // 1 + s^2 is negative at s = j*2: wrong leading sign for degree 2
        assert!(matches!(
            spectral_factor(&Poly::new(vec![1.0, 0.0, 1.0])),
            Err(ControlError::NotFactorable(_))
        ));
        assert!(spectral_factor(&Poly::new(vec![1.0, 0.0, f64::INFINITY])).is_err());
    }
}
