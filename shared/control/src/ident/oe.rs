//! Output-error identification of the motor model `G(s)` from any informative record of the
//! command `u` (V) and the measured force `y` (N), whoever made it and whatever controller ran.
//!
//! **Model.** `y(t) = y0 + k θ(t)`, `θ' = ω`, `ω = G(s) u` with
//! `G(s) = b0/(s^n + a_1 s^(n-1) + ... + a_n)` and `k` the force per motor radian, known from `[plant]` (winch, gear,
//! spring). The command is held over each sample period (a zero-order hold, as a drive holds
//! it), so the model is simulated **exactly** on the record's own grid: the state `[ω, ω', ...,
//! ω^(n-1), θ]` advances by `Φ = e^(A T)`, `Γ = ∫ e^(A s) ds B` from one matrix exponential.
//! The command may reach the motor `d` samples late (a loop that applies its command one period
//! after it computed it): `d` in `0..=max_delay_samples` is chosen by the least residual.
//!
//! **Estimator** (the prediction-error method with the output-error noise model, MATLAB's
//! `oe`, python-control's and SIPPY's habits): minimise `Σ (y - ŷ(θ))²` over the parameters
//! `θ = [b0, a_1..a_n, y0, ω(0), ..., ω^(n-1)(0)]` by Levenberg-Marquardt, the Jacobian by
//! central differences in `b0` and the `a_i` (relative steps) and exactly in the initial
//! conditions (the output is linear in them: their columns are the free responses). A step
//! that would make `G` unstable or `b0 <= 0` is refused (the damping raised instead), so the
//! result is never a divergent model. In closed loop the command answers the sensor noise,
//! but only through past samples: with white noise on the measured force the output error
//! is the noise itself and the estimate is consistent (the OE model is then the true noise
//! model). Several starts (the unit's `[plant]`, the refined-IV estimate when it exists, the
//! nominal model with its poles slower and faster) are screened by a few iterations and the
//! best is iterated to convergence.
//!
//! **Uncertainty.** `cov θ = σ² (JᵀJ)⁻¹` at the optimum with `σ²` the residual variance; the
//! standard deviations of the DC gain and of the poles' magnitudes by the delta method.
//!
//! **Refusal.** A record that does not determine `G` (any of the DC gain and the pole
//! magnitudes with a standard deviation above [`MAX_RELATIVE_STD`]) is refused with what it
//! lacks: **amplitude** (the force the command moves is not above the noise), **bandwidth**
//! (little of the command's variation near the motor's poles) or **length**.

use super::continuous::held_out_fit;
use super::{bad, Identification};
use crate::error::Result;
use crate::poly::{Poly, C64};
use nalgebra::{DMatrix, DVector};

/// Settings of [`identify_oe`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OeOptions {
    /// Order `n` of `G(s)`.
    pub order: usize,
    /// Share of the record held out at its end for the fit (0 < f < 0.9).
    pub validation_fraction: f64,
    /// Levenberg-Marquardt iterations at most.
    pub max_iterations: usize,
    /// Largest command delay tried, samples.
    pub max_delay_samples: usize,
}

impl Default for OeOptions {
    fn default() -> Self {
        OeOptions {
            order: 2,
            validation_fraction: 0.25,
            max_iterations: 60,
            max_delay_samples: 2,
        }
    }
}

/// A record is refused when a DC gain or pole magnitude is this uncertain (relative standard
/// deviation).
pub const MAX_RELATIVE_STD: f64 = 0.1;

/// Shortest record taken, samples (and 1 s).
const MIN_SAMPLES: usize = 1000;

/// Iterations each start gets before the best is iterated on.
const SCREEN_ITERATIONS: usize = 6;

/// A starting model `G(s) = b0 / den(s)` (`den` descending, monic) and where it came from.
#[derive(Clone, Debug, PartialEq)]
pub struct OeStart {
    /// Where it came from (for the report).
    pub label: String,
    /// Numerator.
    pub b0: f64,
    /// Denominator, descending, monic.
    pub den: Vec<f64>,
}

/// What [`identify_oe`] found, beyond the [`Identification`].
#[derive(Clone, Debug, PartialEq)]
pub struct OeFit {
    /// The model, its standard deviations and its fit on the held-out part.
    pub id: Identification,
    /// Samples by which the command reached the motor late.
    pub delay_samples: usize,
    /// The start the result was iterated from.
    pub start: String,
    /// Levenberg-Marquardt iterations from the chosen start (its screening and the final run).
    pub iterations: usize,
    /// RMS of the output error over the estimation part, N.
    pub rms_error_n: f64,
    /// The force at the record's start, N (`y0`).
    pub initial_force_n: f64,
}

/// The exact zero-order-hold model of `y0 + k ∫ G u` with `G = b0/(s^n + a_1 .. a_n)`.
struct Model {
    n: usize,
    phi: DMatrix<f64>,
    gamma: DVector<f64>,
}

impl Model {
    fn new(b0: f64, a: &[f64], dt_s: f64) -> Model {
        let n = a.len();
        let m = n + 1;
        let mut ca = DMatrix::<f64>::zeros(m, m);
        for i in 0..n - 1 {
            ca[(i, i + 1)] = 1.0;
        }
        for (j, aj) in a.iter().enumerate() {
            // ω^(n) = -a_1 ω^(n-1) - ... - a_n ω + b0 u
            ca[(n - 1, n - 1 - j)] = -aj;
        }
        ca[(n, 0)] = 1.0; // θ' = ω
        let mut cb = DMatrix::<f64>::zeros(m, 1);
        cb[(n - 1, 0)] = b0;
        let (phi, gamma) = crate::tf::zoh_matrices(&ca, &cb, dt_s);
        Model {
            n,
            phi,
            gamma: gamma.column(0).into_owned(),
        }
    }

    /// `ŷ` from `u` (delayed `d` samples, the first command before the record), the initial
    /// state `x0` (`ω` and its derivatives), `θ(0) = 0`, and the offset `y0`.
    fn simulate(&self, u: &[f64], d: usize, x0: &[f64], y0: f64, k: f64, out: &mut [f64]) {
        let m = self.n + 1;
        let mut x = [0.0f64; super::MAX_IDENT_ORDER + 1];
        let mut nx = [0.0f64; super::MAX_IDENT_ORDER + 1];
        x[..self.n].copy_from_slice(x0);
        for (i, o) in out.iter_mut().enumerate() {
            *o = y0 + k * x[self.n];
            let ui = if i >= d { u[i - d] } else { u[0] };
            for (r, next) in nx[..m].iter_mut().enumerate() {
                *next = self.gamma[r] * ui
                    + x[..m]
                        .iter()
                        .enumerate()
                        .map(|(c, xc)| self.phi[(r, c)] * xc)
                        .sum::<f64>();
            }
            x[..m].copy_from_slice(&nx[..m]);
        }
    }
}

/// The sampled model of the force's increments, `A(q^-1) Δy = B(q^-1) u`, as the refined IV
/// reports it: `A = Π (1 - e^(p_i T) q^-1)` (descending: 1, a_1..a_n) and `B = b_1..b_(n+1)`
/// from the model's own impulse response `h` (`B = A (1 - q^-1) H`, exact to degree n + 1).
fn increments_model(model: &Model, poles: &[C64], k: f64, dt_s: f64) -> (Vec<f64>, Vec<f64>) {
    let n = model.n;
    let zs: Vec<C64> = poles.iter().map(|p| (p * dt_s).exp()).collect();
    let a = Poly::from_roots(&zs, 1.0).descending();
    let mut impulse = vec![0.0; n + 3];
    impulse[0] = 1.0;
    let mut h = vec![0.0; n + 3];
    model.simulate(&impulse, 0, &vec![0.0; n], 0.0, k, &mut h);
    let dh = |j: usize| if j == 0 { h[0] } else { h[j] - h[j - 1] };
    let b = (1..=n + 1)
        .map(|j| (0..=n.min(j)).map(|i| a[i] * dh(j - i)).sum())
        .collect();
    (a, b)
}

/// The roots of the descending `den`, by magnitude (conjugates by imaginary part).
fn sorted_poles(den: &[f64]) -> Result<Vec<C64>> {
    let mut poles = Poly::from_descending(den).roots()?;
    poles.sort_by(|a, b| a.norm().total_cmp(&b.norm()).then(a.im.total_cmp(&b.im)));
    Ok(poles)
}

/// `b0` and the `a_i` of a parameter vector are a stable model with a positive gain.
fn admissible(p: &[f64], n: usize) -> bool {
    if !(p[0] > 0.0 && p.iter().all(|v| v.is_finite())) {
        return false;
    }
    let den = std::iter::once(1.0)
        .chain(p[1..=n].iter().copied())
        .collect::<Vec<_>>();
    Poly::from_descending(&den)
        .roots()
        .is_ok_and(|r| r.iter().all(|z| z.re < 0.0))
}

/// The least-squares problem of one record and delay.
struct Problem<'a> {
    dt_s: f64,
    u: &'a [f64],
    y: &'a [f64],
    k: f64,
    n: usize,
    d: usize,
    /// Rows of the estimate.
    rows: Vec<usize>,
    /// Samples simulated (up to the last row).
    len: usize,
}

impl Problem<'_> {
    fn np(&self) -> usize {
        2 * self.n + 2
    }

    fn output(&self, p: &[f64], out: &mut [f64]) {
        let n = self.n;
        let model = Model::new(p[0], &p[1..=n], self.dt_s);
        model.simulate(self.u, self.d, &p[n + 2..], p[n + 1], self.k, out);
    }

    fn cost(&self, p: &[f64], buf: &mut [f64]) -> f64 {
        self.output(p, buf);
        self.rows
            .iter()
            .map(|&i| (self.y[i] - buf[i]).powi(2))
            .sum()
    }

    /// `JᵀJ`, `Jᵀe` and the cost at `p` (`J = ∂ŷ/∂p` over the rows).
    fn normal(&self, p: &[f64]) -> (DMatrix<f64>, DVector<f64>, f64) {
        let (n, np, len) = (self.n, self.np(), self.len);
        let mut base = vec![0.0; len];
        self.output(p, &mut base);
        let mut cols: Vec<Vec<f64>> = Vec::with_capacity(np);
        let (mut up, mut dn) = (vec![0.0; len], vec![0.0; len]);
        for j in 0..=n {
            let h = 1e-6 * p[j].abs().max(1e-9);
            let (mut pu, mut pd) = (p.to_vec(), p.to_vec());
            pu[j] += h;
            pd[j] -= h;
            self.output(&pu, &mut up);
            self.output(&pd, &mut dn);
            cols.push(
                self.rows
                    .iter()
                    .map(|&i| (up[i] - dn[i]) / (2.0 * h))
                    .collect(),
            );
        }
        // The output is linear in y0 and the initial state: exact columns.
        cols.push(vec![1.0; self.rows.len()]);
        let model = Model::new(p[0], &p[1..=n], self.dt_s);
        let zero = vec![0.0; len];
        for i in 0..n {
            let mut e = vec![0.0; n];
            e[i] = 1.0;
            model.simulate(&zero, 0, &e, 0.0, self.k, &mut up);
            cols.push(self.rows.iter().map(|&r| up[r]).collect());
        }
        let err: Vec<f64> = self.rows.iter().map(|&i| self.y[i] - base[i]).collect();
        let mut h = DMatrix::<f64>::zeros(np, np);
        let mut g = DVector::<f64>::zeros(np);
        for a in 0..np {
            g[a] = cols[a].iter().zip(&err).map(|(x, e)| x * e).sum();
            for b in a..np {
                let v: f64 = cols[a].iter().zip(&cols[b]).map(|(x, y)| x * y).sum();
                h[(a, b)] = v;
                h[(b, a)] = v;
            }
        }
        (h, g, err.iter().map(|e| e * e).sum())
    }

    /// Levenberg-Marquardt from `p` for at most `iters` iterations; the parameters, the cost
    /// and the iterations done.
    fn fit(&self, mut p: Vec<f64>, iters: usize) -> (Vec<f64>, f64, usize) {
        let mut buf = vec![0.0; self.len];
        let mut cost = self.cost(&p, &mut buf);
        let mut mu = 1e-3;
        let mut done = 0;
        for _ in 0..iters {
            done += 1;
            let (h, g, _) = self.normal(&p);
            let mut improved = false;
            while mu < 1e10 {
                let mut a = h.clone();
                for i in 0..a.nrows() {
                    a[(i, i)] += mu * h[(i, i)].max(1e-300);
                }
                let Some(step) = a.cholesky().map(|c| c.solve(&g)) else {
                    mu *= 10.0;
                    continue;
                };
                let cand: Vec<f64> = p.iter().zip(step.iter()).map(|(a, b)| a + b).collect();
                if admissible(&cand, self.n) {
                    let c = self.cost(&cand, &mut buf);
                    if c < cost {
                        let rel = (cost - c) / cost.max(1e-300);
                        p = cand;
                        cost = c;
                        mu = (mu / 3.0).max(1e-12);
                        improved = true;
                        if rel < 1e-10 {
                            return (p, cost, done);
                        }
                        break;
                    }
                }
                mu *= 10.0;
            }
            if !improved {
                break;
            }
        }
        (p, cost, done)
    }
}

/// A start of order `n` from `s`: its DC gain, its poles (the slowest `n`, or more real poles
/// beyond the fastest).
fn start_of_order(s: &OeStart, n: usize) -> Option<Vec<f64>> {
    let den = Poly::from_descending(&s.den);
    let dc = s.b0 / den.eval(0.0);
    let mut poles = den.roots().ok()?;
    poles.sort_by(|a, b| a.norm().total_cmp(&b.norm()));
    // Keep conjugate pairs together when truncating.
    while poles.len() > n {
        let last = poles.pop()?;
        if last.im != 0.0 && poles.len() > n {
            if let Some(i) = poles.iter().rposition(|p| (p.conj() - last).norm() < 1e-9) {
                poles.remove(i);
            }
        }
    }
    while poles.len() < n {
        let fastest = poles.last().map_or(10.0, |p| p.norm());
        poles.push(C64::new(-5.0 * fastest.max(1.0), 0.0));
    }
    // A pair cut in half by the truncation becomes one real pole at its magnitude.
    let poles: Vec<C64> = poles
        .iter()
        .map(|p| {
            if p.im != 0.0 && !poles.iter().any(|q| (q.conj() - *p).norm() < 1e-9) {
                C64::new(-p.norm(), 0.0)
            } else {
                *p
            }
        })
        .collect();
    let d = Poly::from_roots(&poles, 1.0);
    let a: Vec<f64> = d.descending()[1..].to_vec();
    let b0 = dc * d.eval(0.0);
    let mut p = vec![b0];
    p.extend(a);
    (admissible(&p, n) && dc.is_finite() && dc > 0.0).then_some(p)
}

/// Estimates `G(s)` by output error from `u` and `y` sampled every `dt_s` (`filled[i]`: the
/// sample was not measured but filled in; empty: all measured), `k` the force per motor radian,
/// iterating from the best of `starts`.
pub fn identify_oe(
    dt_s: f64,
    y: &[f64],
    u: &[f64],
    filled: &[bool],
    k: f64,
    starts: &[OeStart],
    opts: &OeOptions,
) -> Result<OeFit> {
    crate::error::positive("dt_s", dt_s)?;
    crate::error::positive("force per motor radian", k)?;
    let n = opts.order;
    if n == 0 || n > super::MAX_IDENT_ORDER {
        return Err(bad(format!(
            "order {n}: identify takes orders 1 to {}",
            super::MAX_IDENT_ORDER
        )));
    }
    if !(opts.validation_fraction > 0.0 && opts.validation_fraction < 0.9) {
        return Err(bad(format!(
            "validation fraction {}: it must be in (0, 0.9)",
            opts.validation_fraction
        )));
    }
    if y.len() != u.len() || (!filled.is_empty() && filled.len() != y.len()) {
        return Err(bad(format!(
            "columns of different lengths: y_n {}, u_v {}, fill marks {}",
            y.len(),
            u.len(),
            filled.len()
        )));
    }
    for (name, col) in [("y_n", y), ("u_v", u)] {
        if let Some(i) = col.iter().position(|v| !v.is_finite()) {
            return Err(bad(format!(
                "{name} is not finite at sample {i} ({})",
                col[i]
            )));
        }
    }
    let total = y.len();
    let secs = total as f64 * dt_s;
    if total < MIN_SAMPLES || secs < 1.0 {
        return Err(bad(format!(
            "length: {total} samples ({secs:.2} s) are too few to identify from; record at \
             least {MIN_SAMPLES} samples and 1 s (10 s or more of excitation is better)"
        )));
    }
    let n_val = (total as f64 * opts.validation_fraction).round() as usize;
    let n_est = total - n_val;
    let spread = |c: &[f64]| {
        let m = c.iter().sum::<f64>() / c.len() as f64;
        (c.iter().map(|v| (v - m).powi(2)).sum::<f64>() / c.len() as f64).sqrt()
    };
    if !(spread(&u[..n_est]) > 1e-9) {
        return Err(bad(
            "amplitude: the command u_v does not vary over the estimation part; record a run \
             with the command or the reference excited (steps, a PRBS, a chirp)"
                .into(),
        ));
    }
    // Filled samples are simulated through (the command held) but not compared.
    let rows: Vec<usize> = (1..n_est)
        .filter(|&i| filled.is_empty() || !filled[i])
        .collect();
    let mut candidates: Vec<(String, Vec<f64>)> = Vec::new();
    for s in starts {
        if let Some(g) = start_of_order(s, n) {
            for (tag, c) in [("", 1.0f64), (", poles x0.6", 0.6), (", poles x1.6", 1.6)] {
                // Poles scaled by c: a_i c^i; the DC gain kept.
                let mut p = g.clone();
                for (i, a) in p[1..=n].iter_mut().enumerate() {
                    *a *= c.powi(i as i32 + 1);
                }
                p[0] = g[0] * c.powi(n as i32);
                candidates.push((format!("{}{tag}", s.label), p));
            }
        }
    }
    if candidates.is_empty() {
        return Err(bad(
            "no usable start: give a stable starting model (the unit's [plant])".into(),
        ));
    }
    // Each start, with the initial force at the record's first sample and the motor at rest.
    let mut best: Option<(f64, usize, String, Vec<f64>, usize)> = None;
    for d in 0..=opts.max_delay_samples {
        let prob = Problem {
            dt_s,
            u,
            y,
            k,
            n,
            d,
            rows: rows.clone(),
            len: n_est,
        };
        for (label, g) in &candidates {
            let mut p = g.clone();
            p.push(y[0]);
            p.extend(std::iter::repeat_n(0.0, n));
            let (p, c, it) = prob.fit(p, SCREEN_ITERATIONS);
            if best.as_ref().is_none_or(|b| c < b.0) {
                best = Some((c, d, label.clone(), p, it));
            }
        }
    }
    let (_, d, label, p0, screened) = best.ok_or_else(|| bad("no start converged".into()))?;
    let prob = Problem {
        dt_s,
        u,
        y,
        k,
        n,
        d,
        rows,
        len: n_est,
    };
    let (p, cost, more) = prob.fit(p0, opts.max_iterations);
    let iterations = screened + more;
    let (h, _, _) = prob.normal(&p);
    let dof = prob.rows.len().saturating_sub(prob.np()).max(1) as f64;
    let sigma2 = cost / dof;
    let cov = h.clone().try_inverse().ok_or_else(|| {
        bad("the final Jacobian is singular: the record does not determine the model".into())
    })? * sigma2;
    // Derived figures and their standard deviations (delta method, central differences).
    let derived = |q: &[f64]| -> Option<Vec<f64>> {
        let den: Vec<f64> = std::iter::once(1.0)
            .chain(q[1..=n].iter().copied())
            .collect();
        let poles = sorted_poles(&den).ok()?;
        let mut v = vec![q[0] / q[n]];
        v.extend(poles.iter().map(|z| z.norm()));
        Some(v)
    };
    let f0 = derived(&p).ok_or_else(|| bad("the model's poles could not be computed".into()))?;
    let mut jac = DMatrix::<f64>::zeros(f0.len(), prob.np());
    for j in 0..=n {
        let hstep = 1e-6 * p[j].abs().max(1e-9);
        let (mut pu, mut pd) = (p.clone(), p.clone());
        pu[j] += hstep;
        pd[j] -= hstep;
        if let (Some(a), Some(b)) = (derived(&pu), derived(&pd)) {
            for i in 0..f0.len() {
                jac[(i, j)] = (a[i] - b[i]) / (2.0 * hstep);
            }
        }
    }
    let cov_d = &jac * &cov * jac.transpose();
    let sd = |i: usize| cov_d[(i, i)].max(0.0).sqrt();
    let dc_gain = f0[0];
    let dc_gain_std = sd(0);
    let pole_mags: Vec<f64> = f0[1..].to_vec();
    let pole_magnitude_std: Vec<f64> = (1..f0.len()).map(sd).collect();
    // The whole record simulated: the fit on the held-out part.
    let mut yhat = vec![0.0; total];
    let model = Model::new(p[0], &p[1..=n], dt_s);
    model.simulate(u, d, &p[n + 2..], p[n + 1], k, &mut yhat);
    let rms_error_n = (cost / prob.rows.len().max(1) as f64).sqrt();
    // Informative? The relative uncertainty of what a controller design needs.
    let worst = std::iter::once(dc_gain_std / dc_gain)
        .chain(
            pole_magnitude_std
                .iter()
                .zip(&pole_mags)
                .map(|(s, m)| s / m),
        )
        .fold(0.0f64, f64::max);
    if !(worst <= MAX_RELATIVE_STD) {
        return Err(bad(not_informative(
            dt_s,
            u,
            &yhat,
            n_est,
            rms_error_n,
            worst,
            &pole_mags,
        )));
    }
    let (fit_percent, held_out_model_n) = held_out_fit(&y[n_est..], &yhat[n_est..]);
    let sd_p = |i: usize| cov[(i, i)].max(0.0).sqrt();
    let den: Vec<f64> = std::iter::once(1.0)
        .chain(p[1..=n].iter().copied())
        .collect();
    let poles = sorted_poles(&den)?;
    let discrete = increments_model(&model, &poles, k, dt_s);
    Ok(OeFit {
        id: Identification {
            dt_s,
            motor_num: vec![p[0]],
            motor_den: den,
            motor_num_std: vec![sd_p(0)],
            motor_den_std: std::iter::once(0.0).chain((1..=n).map(sd_p)).collect(),
            poles,
            pole_magnitude_std,
            dc_gain,
            dc_gain_std,
            fit_percent,
            held_out_model_n,
            samples: (prob.rows.len(), n_val),
            discrete,
        },
        delay_samples: d,
        start: label,
        iterations,
        rms_error_n,
        initial_force_n: p[n + 1],
    })
}

/// Why a record does not determine `G`: its length, how far the command moves the force
/// against the noise, and how much of the command's variation is near the motor's poles.
fn not_informative(
    dt_s: f64,
    u: &[f64],
    yhat: &[f64],
    n_est: usize,
    noise_n: f64,
    worst: f64,
    pole_mags: &[f64],
) -> String {
    let secs = n_est as f64 * dt_s;
    let mean = |c: &[f64]| c.iter().sum::<f64>() / c.len() as f64;
    let std = |c: &[f64]| {
        let m = mean(c);
        (c.iter().map(|v| (v - m).powi(2)).sum::<f64>() / c.len() as f64).sqrt()
    };
    let moved = std(&yhat[..n_est]);
    let u_rms = std(&u[..n_est]);
    // The command's variation above half the slowest pole: a first-order high-pass.
    let wc = 0.5 * pole_mags.first().copied().unwrap_or(10.0);
    let alpha = 1.0 / (1.0 + wc * dt_s);
    let (mut hp, mut prev_u, mut e_hp) = (0.0f64, u[0], 0.0f64);
    for &x in &u[..n_est] {
        hp = alpha * (hp + x - prev_u);
        prev_u = x;
        e_hp += hp * hp;
    }
    let m = mean(&u[..n_est]);
    let e_all: f64 = u[..n_est].iter().map(|x| (x - m).powi(2)).sum();
    let share = if e_all > 0.0 { e_hp / e_all } else { 0.0 };
    let f_hz = wc / (2.0 * std::f64::consts::PI);
    let missing = if moved < 5.0 * noise_n {
        "amplitude: the command moves the force too little against the noise; excite more \
         (a larger dither, larger reference steps)"
            .to_string()
    } else if share < 0.02 {
        format!(
            "bandwidth: almost none of the command's variation is above {f_hz:.1} Hz, where the \
             motor's poles shape the response; excite faster (a PRBS, a chirp to 10 Hz or more)"
        )
    } else {
        format!("length: record longer than {secs:.0} s")
    };
    format!(
        "the record does not determine G(s) (a DC gain or pole magnitude is uncertain by \
         {:.0} %, more than {:.0} %): {secs:.1} s estimated, the command varying by {u_rms:.3} V \
         RMS and moving the force by {moved:.2} N RMS against {noise_n:.3} N of residual, \
         {:.1} % of the command's variation above {f_hz:.1} Hz. What is missing: {missing}",
        100.0 * worst,
        100.0 * MAX_RELATIVE_STD,
        100.0 * share
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::noise::Rng;

    /// Winch 0.02 m, gear 3.5, spring 460 N/m: force per motor radian.
    const K: f64 = 0.02 / 3.5 * 460.0;

    fn paper_start() -> OeStart {
        OeStart {
            label: "the paper's motor".into(),
            b0: 69788.0,
            den: vec![1.0, 39.2, 840.0],
        }
    }

    /// A record made without this module: the motor `b0/(s² + a1 s + a0)` integrated by
    /// fourth-order Runge-Kutta, 10 steps per 1 ms period, the command held over the period
    /// (applied `delay` periods late); a P controller `kp` on a 20 N reference with a 0.3 Hz,
    /// `sine_n` N sine, plus a ±`dither_v` V random binary dither held `hold` periods; sensor
    /// noise `sigma` N on what the controller sees and the record holds.
    #[allow(clippy::too_many_arguments)]
    fn record(
        b0: f64,
        a1: f64,
        a0: f64,
        secs: f64,
        sine_n: f64,
        dither_v: f64,
        hold: usize,
        sigma: f64,
        delay: usize,
        seed: u64,
    ) -> (Vec<f64>, Vec<f64>) {
        let dt = 1e-3;
        let kp = 0.05;
        let n = (secs / dt) as usize;
        let mut rng = Rng::new(seed);
        // state: ω, ω', θ; the cable at 20 N at rest
        let mut x = [0.0f64, 0.0, 20.0 / K];
        let (mut y, mut u) = (Vec::with_capacity(n), Vec::with_capacity(n));
        let mut pending = std::collections::VecDeque::from(vec![0.0; delay]);
        let mut dither = dither_v;
        for i in 0..n {
            let t = i as f64 * dt;
            let meas = K * x[2] + sigma * rng.gaussian();
            let r = 20.0 + sine_n * (2.0 * std::f64::consts::PI * 0.3 * t).sin();
            if hold > 0 && i % hold == 0 {
                dither = if rng.uniform() < 0.5 {
                    -dither_v
                } else {
                    dither_v
                };
            }
            let cmd = kp * (r - meas) + dither;
            y.push(meas);
            u.push(cmd);
            pending.push_back(cmd);
            let applied = pending.pop_front().unwrap_or(0.0);
            motor_period(&mut x, applied, (b0, a1, a0));
        }
        (y, u)
    }

    /// The motor of [`record`] driven by `u` without feedback.
    fn open_loop(b0: f64, a1: f64, a0: f64, u: &[f64], sigma: f64, seed: u64) -> Vec<f64> {
        let mut rng = Rng::new(seed);
        let mut x = [0.0f64, 0.0, 20.0 / K];
        u.iter()
            .map(|&v| {
                let meas = K * x[2] + sigma * rng.gaussian();
                motor_period(&mut x, v, (b0, a1, a0));
                meas
            })
            .collect()
    }

    /// One 1 ms period of the motor `b0/(s² + a1 s + a0)` and the winch (state ω, ω', θ)
    /// with the command `u` held: fourth-order Runge-Kutta, 10 steps.
    fn motor_period(x: &mut [f64; 3], u: f64, (b0, a1, a0): (f64, f64, f64)) {
        let f = |x: &[f64; 3]| [x[1], b0 * u - a1 * x[1] - a0 * x[0], x[0]];
        let h = 1e-4;
        for _ in 0..10 {
            let k1 = f(x);
            let k2 = f(&std::array::from_fn(|j| x[j] + 0.5 * h * k1[j]));
            let k3 = f(&std::array::from_fn(|j| x[j] + 0.5 * h * k2[j]));
            let k4 = f(&std::array::from_fn(|j| x[j] + h * k3[j]));
            for j in 0..3 {
                x[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]);
            }
        }
    }

    fn rel(a: f64, b: f64) -> f64 {
        (a - b).abs() / b.abs()
    }

    #[test]
    fn the_sampled_model_is_the_exact_step_response_of_a_first_order_motor() {
        // G = b/(s + a) from rest, u = 1: ω = (b/a)(1 - e^-at), θ = (b/a)(t - (1 - e^-at)/a).
        let (b, a, dt) = (50.0, 20.0, 1e-3);
        let m = Model::new(b, &[a], dt);
        let mut out = vec![0.0; 200];
        m.simulate(&[1.0; 200], 0, &[0.0], 2.0, 3.0, &mut out);
        for (i, v) in out.iter().enumerate() {
            let t = i as f64 * dt;
            let theta = b / a * (t - (1.0 - (-a * t).exp()) / a);
            assert!(
                (v - (2.0 + 3.0 * theta)).abs() < 1e-9,
                "{i}: {v} vs {theta}"
            );
        }
        // A delay of d samples shifts it (the first command held before the record).
        let mut late = vec![0.0; 200];
        let u: Vec<f64> = (0..200).map(|i| if i < 5 { 0.0 } else { 1.0 }).collect();
        m.simulate(&u, 2, &[0.0], 2.0, 3.0, &mut late);
        assert!((late[50] - out[43]).abs() < 1e-9);
    }

    #[test]
    fn the_issues_record_is_identified_within_a_tenth_of_a_percent() {
        // 52000/(s²+31s+610) under P control, 0.3 Hz 2 N sine, ±0.5 V dither, 0.05 N noise,
        // 30 s at 1 kHz; started from the paper's motor (34 %, 26 % and 38 % off).
        let (y, u) = record(52000.0, 31.0, 610.0, 30.0, 2.0, 0.5, 1, 0.05, 0, 11);
        let fit = identify_oe(
            1e-3,
            &y,
            &u,
            &[],
            K,
            &[paper_start()],
            &OeOptions::default(),
        )
        .expect("identified");
        let id = &fit.id;
        assert_eq!(fit.delay_samples, 0);
        for (got, want) in [
            (id.motor_num[0], 52000.0),
            (id.motor_den[1], 31.0),
            (id.motor_den[2], 610.0),
        ] {
            assert!(rel(got, want) < 3e-3, "{got} vs {want}");
        }
        assert!(rel(id.dc_gain, 52000.0 / 610.0) < 1e-3);
        for p in &id.poles {
            assert!(rel(p.norm(), 610f64.sqrt()) < 1e-3, "{p}");
        }
        for (got, want, sd) in [
            (id.motor_num[0], 52000.0, id.motor_num_std[0]),
            (id.motor_den[1], 31.0, id.motor_den_std[1]),
            (id.motor_den[2], 610.0, id.motor_den_std[2]),
        ] {
            assert!((got - want).abs() < 3.0 * sd, "{got} vs {want} ± {sd}");
        }
        // Honest uncertainty: the truth within 3 sigma, and the noise seen as it was.
        assert!((id.dc_gain - 52000.0 / 610.0).abs() < 3.0 * id.dc_gain_std);
        assert!(
            (fit.rms_error_n - 0.05).abs() < 0.005,
            "{}",
            fit.rms_error_n
        );
        assert!(id.fit_percent > 90.0, "{}", id.fit_percent);
        assert!((fit.initial_force_n - 20.0).abs() < 0.1);
        // The increments' sampled model: its DC gain is k G(0) T, its poles e^(pT).
        let (a, b) = &id.discrete;
        let dc = b.iter().sum::<f64>() / a.iter().sum::<f64>();
        assert!(rel(dc, K * id.dc_gain * 1e-3) < 1e-9, "{dc}");
        let a_d = Poly::from_descending(&id.discrete.0);
        for z in a_d.roots().expect("roots") {
            let s = z.ln() / 1e-3;
            assert!(
                id.poles.iter().any(|p| (p - s).norm() < 1e-6 * p.norm()),
                "{s}"
            );
        }
    }

    #[test]
    fn a_command_applied_one_period_late_is_found_and_identified() {
        let (y, u) = record(60000.0, 45.0, 1000.0, 20.0, 2.0, 0.5, 1, 0.05, 1, 5);
        let fit = identify_oe(
            1e-3,
            &y,
            &u,
            &[],
            K,
            &[paper_start()],
            &OeOptions::default(),
        )
        .expect("identified");
        assert_eq!(fit.delay_samples, 1);
        assert!(rel(fit.id.dc_gain, 60.0) < 2e-3, "{}", fit.id.dc_gain);
        assert!(rel(fit.id.poles[0].norm(), 1000f64.sqrt()) < 2e-3);
    }

    #[test]
    fn standard_deviations_are_honest_over_seeds() {
        // 12 seeds of a 10 s record: the truth inside 3 sigma of every DC gain and pole
        // magnitude (at 3 sigma a miss has 0.3 % odds each).
        let mut inside = 0;
        let total = 12 * 3;
        for seed in 0..12 {
            let (y, u) = record(52000.0, 31.0, 610.0, 10.0, 2.0, 0.5, 1, 0.05, 0, 100 + seed);
            let fit = identify_oe(
                1e-3,
                &y,
                &u,
                &[],
                K,
                &[paper_start()],
                &OeOptions::default(),
            )
            .expect("identified");
            let id = &fit.id;
            inside += usize::from((id.dc_gain - 52000.0 / 610.0).abs() < 3.0 * id.dc_gain_std);
            for (p, s) in id.poles.iter().zip(&id.pole_magnitude_std) {
                inside += usize::from((p.norm() - 610f64.sqrt()).abs() < 3.0 * s);
            }
        }
        assert!(inside >= total - 1, "{inside} of {total} inside 3 sigma");
    }

    #[test]
    fn uninformative_records_are_refused_with_what_they_lack() {
        let opts = OeOptions::default();
        let id = |y: &[f64], u: &[f64]| {
            identify_oe(1e-3, y, u, &[], K, &[paper_start()], &opts)
                .expect_err("refused")
                .to_string()
        };
        // Too short.
        let (y, u) = record(52000.0, 31.0, 610.0, 0.5, 2.0, 0.5, 1, 0.05, 0, 1);
        assert!(id(&y, &u).contains("length"), "{}", id(&y, &u));
        // A command that does not move the force above the noise.
        let (y, _) = record(52000.0, 31.0, 610.0, 10.0, 0.0, 0.0, 1, 0.05, 0, 2);
        let u: Vec<f64> = (0..y.len()).map(|i| 1e-6 * ((i / 7) % 2) as f64).collect();
        let e = id(&y, &u);
        assert!(e.contains("amplitude"), "{e}");
        // Only a slow sine on the command (no feedback, whose noise would excite the motor at
        // every frequency): the DC gain is seen, the poles are not.
        let u: Vec<f64> = (0..10_000)
            .map(|i| 0.02 * (2.0 * std::f64::consts::PI * 0.1 * i as f64 * 1e-3).sin())
            .collect();
        let y = open_loop(52000.0, 31.0, 610.0, &u, 0.05, 3);
        let e = id(&y, &u);
        assert!(
            e.contains("does not determine") && e.contains("bandwidth"),
            "{e}"
        );
        // A constant command.
        let e = id(&y, &vec![0.3; y.len()]);
        assert!(e.contains("amplitude"), "{e}");
    }

    #[test]
    fn starts_of_another_order_keep_the_dc_gain() {
        let s = paper_start();
        for n in 1..=4 {
            let p = start_of_order(&s, n).expect("start");
            assert_eq!(p.len(), n + 1);
            assert!(rel(p[0] / p[n], 69788.0 / 840.0) < 1e-9, "{n}: {p:?}");
            assert!(admissible(&p, n));
        }
        let unstable = OeStart {
            label: "x".into(),
            b0: 1.0,
            den: vec![1.0, -1.0, 1.0],
        };
        assert!(start_of_order(&unstable, 2).is_none());
    }
}
