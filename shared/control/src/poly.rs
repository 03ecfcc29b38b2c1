//! Polynomials with real coefficients in one variable (`s` or `z`).
//!
//! Coefficients are stored in **ascending** powers (`c[i]` multiplies `s^i`), which keeps
//! arithmetic simple; [`Poly::descending`] gives the conventional printed order. Roots are
//! found by the Aberth–Ehrlich simultaneous iteration on a frequency-scaled copy of the
//! polynomial, then polished by Newton steps on the original; exact zero roots are split off
//! first. Even polynomials (those spectral factorization produces) are better handled by
//! [`crate::spectral`], which halves the degree with `w = s^2` before finding roots.

use crate::error::{ControlError, Result};
use nalgebra::Complex;

/// A complex number (re-exported from nalgebra / num-complex).
pub type C64 = Complex<f64>;

/// A real polynomial, coefficients in ascending powers, trailing zeros trimmed.
#[derive(Clone, Debug, PartialEq)]
pub struct Poly {
    c: Vec<f64>,
}

impl Poly {
    /// From coefficients in ascending powers (`[c0, c1, ...]` = `c0 + c1 s + ...`).
    pub fn new(ascending: Vec<f64>) -> Self {
        let mut p = Poly { c: ascending };
        p.trim();
        p
    }

    /// From coefficients in descending powers (`[1, 39.2, 840, 0]` = `s^3 + 39.2 s^2 + 840 s`).
    pub fn from_descending(descending: &[f64]) -> Self {
        Poly::new(descending.iter().rev().copied().collect())
    }

    /// The constant polynomial `k`.
    pub fn constant(k: f64) -> Self {
        Poly::new(vec![k])
    }

    /// The monomial `k s^n`.
    pub fn monomial(k: f64, n: usize) -> Self {
        let mut c = vec![0.0; n + 1];
        c[n] = k;
        Poly::new(c)
    }

    /// `s` itself.
    pub fn s() -> Self {
        Poly::new(vec![0.0, 1.0])
    }

    /// The zero polynomial.
    pub fn zero() -> Self {
        Poly { c: vec![0.0] }
    }

    /// `lead * prod (s - r_i)`; complex roots must come in conjugate pairs (the imaginary
    /// parts of the product are discarded).
    pub fn from_roots(roots: &[C64], lead: f64) -> Self {
        let mut c = vec![C64::new(lead, 0.0)];
        for &r in roots {
            let mut next = vec![C64::new(0.0, 0.0); c.len() + 1];
            for (i, &ci) in c.iter().enumerate() {
                next[i + 1] += ci;
                next[i] -= ci * r;
            }
            c = next;
        }
        Poly::new(c.into_iter().map(|x| x.re).collect())
    }

    fn trim(&mut self) {
        while self.c.len() > 1 && self.c[self.c.len() - 1] == 0.0 {
            self.c.pop();
        }
        if self.c.is_empty() {
            self.c.push(0.0);
        }
    }

    /// Coefficients in ascending powers.
    pub fn coeffs(&self) -> &[f64] {
        &self.c
    }

    /// Coefficient of `s^i` (zero beyond the degree).
    pub fn coeff(&self, i: usize) -> f64 {
        self.c.get(i).copied().unwrap_or(0.0)
    }

    /// Coefficients in descending powers, as printed in papers and by MATLAB.
    pub fn descending(&self) -> Vec<f64> {
        self.c.iter().rev().copied().collect()
    }

    /// Degree (0 for constants, including the zero polynomial).
    pub fn degree(&self) -> usize {
        self.c.len() - 1
    }

    /// True when every coefficient is zero.
    pub fn is_zero(&self) -> bool {
        self.c.iter().all(|&x| x == 0.0)
    }

    /// True when every coefficient is finite.
    pub fn is_finite(&self) -> bool {
        self.c.iter().all(|x| x.is_finite())
    }

    /// Leading coefficient.
    pub fn leading(&self) -> f64 {
        self.c[self.c.len() - 1]
    }

    /// Largest coefficient magnitude.
    pub fn norm_inf(&self) -> f64 {
        self.c.iter().fold(0.0, |m, x| m.max(x.abs()))
    }

    /// Value at a real point (Horner).
    pub fn eval(&self, x: f64) -> f64 {
        self.c.iter().rev().fold(0.0, |acc, &ci| acc * x + ci)
    }

    /// Value at a complex point (Horner).
    pub fn eval_c(&self, x: C64) -> C64 {
        self.c
            .iter()
            .rev()
            .fold(C64::new(0.0, 0.0), |acc, &ci| acc * x + ci)
    }

    /// Value and first derivative at a complex point, in one Horner pass.
    pub fn eval_with_derivative(&self, x: C64) -> (C64, C64) {
        let mut p = C64::new(0.0, 0.0);
        let mut dp = C64::new(0.0, 0.0);
        for &ci in self.c.iter().rev() {
            dp = dp * x + p;
            p = p * x + ci;
        }
        (p, dp)
    }

    /// `k * self`.
    pub fn scale(&self, k: f64) -> Self {
        Poly::new(self.c.iter().map(|x| x * k).collect())
    }

    /// `self` with the variable scaled: `q(t) = self(sigma t)`.
    pub fn scale_variable(&self, sigma: f64) -> Self {
        let mut f = 1.0;
        Poly::new(
            self.c
                .iter()
                .map(|&ci| {
                    let v = ci * f;
                    f *= sigma;
                    v
                })
                .collect(),
        )
    }

    /// Composition with `-s`: `self(-s)`.
    pub fn compose_neg(&self) -> Self {
        Poly::new(
            self.c
                .iter()
                .enumerate()
                .map(|(i, &ci)| if i % 2 == 1 { -ci } else { ci })
                .collect(),
        )
    }

    /// Composition `self(q(s))`.
    pub fn compose(&self, q: &Poly) -> Self {
        self.c
            .iter()
            .rev()
            .fold(Poly::zero(), |acc, &ci| &(&acc * q) + &Poly::constant(ci))
    }

    /// First derivative.
    pub fn derivative(&self) -> Self {
        if self.c.len() == 1 {
            return Poly::zero();
        }
        Poly::new(
            self.c
                .iter()
                .enumerate()
                .skip(1)
                .map(|(i, &ci)| ci * i as f64)
                .collect(),
        )
    }

    /// Multiplies by `s^n`.
    pub fn shift(&self, n: usize) -> Self {
        let mut c = vec![0.0; n];
        c.extend_from_slice(&self.c);
        Poly::new(c)
    }

    /// `self` divided by its leading coefficient.
    pub fn monic(&self) -> Self {
        self.scale(1.0 / self.leading())
    }

    /// Largest odd-power coefficient relative to the largest coefficient, with its index;
    /// `(0, 0.0)` for an exactly even polynomial.
    pub fn oddness(&self) -> (usize, f64) {
        let norm = self.norm_inf();
        if norm == 0.0 {
            return (0, 0.0);
        }
        self.c
            .iter()
            .enumerate()
            .filter(|(i, _)| i % 2 == 1)
            .map(|(i, x)| (i, x.abs() / norm))
            .fold(
                (0, 0.0),
                |best, cur| if cur.1 > best.1 { cur } else { best },
            )
    }

    /// Relative distance `max|self - other| / max(|self|, |other|)` between coefficient vectors.
    pub fn rel_diff(&self, other: &Poly) -> f64 {
        let d = (self - other).norm_inf();
        let n = self.norm_inf().max(other.norm_inf());
        if n == 0.0 {
            d
        } else {
            d / n
        }
    }

    /// All complex roots (with multiplicity), in no particular order.
    ///
    /// Errors for the zero polynomial, non-finite coefficients, or if the iteration fails.
    pub fn roots(&self) -> Result<Vec<C64>> {
        if self.is_zero() {
            return Err(ControlError::InvalidModel {
                what: "polynomial",
                reason: "the zero polynomial has no finite set of roots".into(),
            });
        }
        if !self.is_finite() {
            return Err(ControlError::InvalidModel {
                what: "polynomial",
                reason: "coefficients must be finite".into(),
            });
        }
        let zeros_at_origin = self.c.iter().take_while(|&&x| x == 0.0).count();
        let mut roots = vec![C64::new(0.0, 0.0); zeros_at_origin];
        let rest = Poly::new(self.c[zeros_at_origin..].to_vec());
        let n = rest.degree();
        if n == 0 {
            return Ok(roots);
        }
        if n == 1 {
            roots.push(C64::new(-rest.c[0] / rest.c[1], 0.0));
            return Ok(roots);
        }
        // Scale the variable so that the constant and leading coefficients balance.
        let sigma = (rest.c[0].abs() / rest.c[n].abs()).powf(1.0 / n as f64);
        let scaled = rest.scale_variable(sigma).monic();
        let found = aberth(&scaled)?;
        for z in found {
            let mut z = z * sigma;
            // Newton polish on the unscaled polynomial.
            for _ in 0..3 {
                let (p, dp) = rest.eval_with_derivative(z);
                if dp.norm() == 0.0 {
                    break;
                }
                let step = p / dp;
                let cand = z - step;
                if rest.eval_c(cand).norm() < p.norm() {
                    z = cand;
                } else {
                    break;
                }
            }
            roots.push(z);
        }
        Ok(real_symmetrize(roots))
    }
}

/// Aberth–Ehrlich iteration for a monic polynomial whose roots are of order one in size.
fn aberth(p: &Poly) -> Result<Vec<C64>> {
    let n = p.degree();
    // Initial points: a circle of radius given by the geometric mean of root magnitudes
    // (1 after scaling), rotated off the real axis to break symmetry.
    let mut z: Vec<C64> = (0..n)
        .map(|k| C64::from_polar(1.0, 2.0 * std::f64::consts::PI * k as f64 / n as f64 + 0.4))
        .collect();
    let mut converged = vec![false; n];
    for _iter in 0..1000 {
        let mut all = true;
        for i in 0..n {
            if converged[i] {
                continue;
            }
            let (pv, dpv) = p.eval_with_derivative(z[i]);
            if pv.norm() == 0.0 {
                converged[i] = true;
                continue;
            }
            let ratio = pv / dpv;
            let mut sum = C64::new(0.0, 0.0);
            for j in 0..n {
                if j != i {
                    let d = z[i] - z[j];
                    if d.norm() > 0.0 {
                        sum += C64::new(1.0, 0.0) / d;
                    }
                }
            }
            let w = ratio / (C64::new(1.0, 0.0) - ratio * sum);
            if !w.re.is_finite() || !w.im.is_finite() {
                z[i] += C64::new(1e-3, 1e-3);
                all = false;
                continue;
            }
            z[i] -= w;
            if w.norm() <= 1e-15 * (1.0 + z[i].norm()) {
                converged[i] = true;
            } else {
                all = false;
            }
        }
        if all {
            return Ok(z);
        }
    }
    // Accept if residuals are tiny even though steps did not shrink below the threshold
    // (happens for multiple roots, where convergence is linear).
    let scale: f64 = p.coeffs().iter().map(|c| c.abs()).sum();
    if z.iter()
        .all(|&zi| p.eval_c(zi).norm() <= 1e-9 * scale * (1.0 + zi.norm()).powi(n as i32))
    {
        Ok(z)
    } else {
        Err(ControlError::RootsDidNotConverge { degree: n })
    }
}

/// Makes nearly-real roots exactly real and pairs the others into exact conjugates.
fn real_symmetrize(mut roots: Vec<C64>) -> Vec<C64> {
    for r in roots.iter_mut() {
        if r.im.abs() <= 1e-10 * r.norm() {
            r.im = 0.0;
        }
    }
    let mut out = Vec::with_capacity(roots.len());
    let mut used = vec![false; roots.len()];
    for i in 0..roots.len() {
        if used[i] {
            continue;
        }
        used[i] = true;
        let r = roots[i];
        if r.im == 0.0 {
            out.push(r);
            continue;
        }
        // Find the closest unused partner to the conjugate.
        let target = r.conj();
        let partner = (0..roots.len()).filter(|&j| !used[j]).min_by(|&a, &b| {
            (roots[a] - target)
                .norm()
                .total_cmp(&(roots[b] - target).norm())
        });
        match partner {
            Some(j) => {
                used[j] = true;
                let m = (r + roots[j].conj()) * 0.5;
                let m = if m.im < 0.0 { m.conj() } else { m };
                out.push(m);
                out.push(m.conj());
            }
            None => out.push(r),
        }
    }
    out
}

impl std::ops::Add for &Poly {
    type Output = Poly;
    fn add(self, o: &Poly) -> Poly {
        let n = self.c.len().max(o.c.len());
        Poly::new((0..n).map(|i| self.coeff(i) + o.coeff(i)).collect())
    }
}

impl std::ops::Sub for &Poly {
    type Output = Poly;
    fn sub(self, o: &Poly) -> Poly {
        let n = self.c.len().max(o.c.len());
        Poly::new((0..n).map(|i| self.coeff(i) - o.coeff(i)).collect())
    }
}

impl std::ops::Mul for &Poly {
    type Output = Poly;
    fn mul(self, o: &Poly) -> Poly {
        let mut c = vec![0.0; self.c.len() + o.c.len() - 1];
        for (i, &a) in self.c.iter().enumerate() {
            for (j, &b) in o.c.iter().enumerate() {
                c[i + j] += a * b;
            }
        }
        Poly::new(c)
    }
}

impl std::ops::Neg for &Poly {
    type Output = Poly;
    fn neg(self) -> Poly {
        self.scale(-1.0)
    }
}

impl std::fmt::Display for Poly {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let n = self.degree();
        let mut first = true;
        for (k, &ci) in self.c.iter().enumerate().rev() {
            if ci == 0.0 && n > 0 {
                continue;
            }
            let sign = if ci < 0.0 { "-" } else { "+" };
            if first {
                if ci < 0.0 {
                    write!(f, "-")?;
                }
            } else {
                write!(f, " {sign} ")?;
            }
            first = false;
            let a = ci.abs();
            match k {
                0 => write!(f, "{a:.6}")?,
                1 => write!(f, "{a:.6} s")?,
                _ => write!(f, "{a:.6} s^{k}")?,
            }
        }
        if first {
            write!(f, "0")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sorted(mut r: Vec<C64>) -> Vec<C64> {
        r.sort_by(|a, b| a.re.total_cmp(&b.re).then(a.im.total_cmp(&b.im)));
        r
    }

    #[test]
    fn arithmetic_and_evaluation_by_hand() {
        let a = Poly::from_descending(&[1.0, 39.2, 840.0, 0.0]);
        assert_eq!(a.degree(), 3);
        assert_eq!(a.coeffs(), &[0.0, 840.0, 39.2, 1.0]);
        assert_eq!(a.descending(), vec![1.0, 39.2, 840.0, 0.0]);
        // a(2) = 8 + 156.8 + 1680
        assert!((a.eval(2.0) - 1844.8).abs() < 1e-12);
        // a(-s) = -s^3 + 39.2 s^2 - 840 s
        assert_eq!(a.compose_neg().descending(), vec![-1.0, 39.2, -840.0, 0.0]);
        // (s+1)(s-1) = s^2 - 1
        let p = &Poly::new(vec![1.0, 1.0]) * &Poly::new(vec![-1.0, 1.0]);
        assert_eq!(p.coeffs(), &[-1.0, 0.0, 1.0]);
        assert_eq!((&p - &p).degree(), 0);
        assert!((&p - &p).is_zero());
        assert_eq!(p.derivative().coeffs(), &[0.0, 2.0]);
        // (s^2 - 1) composed with (s + 1) = s^2 + 2 s
        assert_eq!(
            p.compose(&Poly::new(vec![1.0, 1.0])).coeffs(),
            &[0.0, 2.0, 1.0]
        );
        assert_eq!(Poly::s().shift(2).coeffs(), &[0.0, 0.0, 0.0, 1.0]);
        assert_eq!(
            format!("{}", Poly::from_descending(&[1.0, -2.0, 0.0])),
            "1.000000 s^2 - 2.000000 s"
        );
    }

    #[test]
    fn roots_of_known_polynomials() {
        // s^3 + 39.2 s^2 + 840 s: 0 and -19.6 +- j sqrt(840 - 19.6^2)
        let a = Poly::from_descending(&[1.0, 39.2, 840.0, 0.0]);
        let r = sorted(a.roots().expect("roots"));
        let im = (840.0f64 - 19.6 * 19.6).sqrt();
        assert!((r[0] - C64::new(-19.6, -im)).norm() < 1e-10);
        assert!((r[1] - C64::new(-19.6, im)).norm() < 1e-10);
        assert_eq!(r[2], C64::new(0.0, 0.0));
        // Widely spread real roots: 1e-3, 1, 1e3, 1e5
        let want = [1e-3, 1.0, 1e3, 1e5];
        let p = Poly::from_roots(&want.map(|x| C64::new(x, 0.0)), 2.0);
        let r = sorted(p.roots().expect("roots"));
        for (got, w) in r.iter().zip(want) {
            assert!((got.re - w).abs() <= 1e-9 * w, "{got} vs {w}");
            assert_eq!(got.im, 0.0);
        }
    }

    #[test]
    fn roots_rebuild_the_polynomial() {
        for deg in 1..=10 {
            let roots: Vec<C64> = (0..deg)
                .map(|k| C64::new(-(k as f64 + 1.0) * 1.7, 0.0))
                .collect();
            let p = Poly::from_roots(&roots, 3.0);
            let q = Poly::from_roots(&p.roots().expect("roots"), p.leading());
            assert!(p.rel_diff(&q) < 1e-10, "degree {deg}: {}", p.rel_diff(&q));
        }
    }

    #[test]
    fn double_root_is_found() {
        let p = Poly::from_descending(&[1.0, 4.0, 4.0]); // (s+2)^2
        let r = p.roots().expect("roots");
        for z in r {
            assert!((z - C64::new(-2.0, 0.0)).norm() < 1e-6);
        }
    }

    #[test]
    fn bad_polynomials_are_errors() {
        assert!(Poly::zero().roots().is_err());
        assert!(Poly::new(vec![1.0, f64::NAN]).roots().is_err());
        assert!(Poly::constant(3.0).roots().expect("no roots").is_empty());
    }
}
