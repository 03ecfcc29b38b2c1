//! Identification of the motor model `G(s)` from a closed-loop excitation run.
//!
//! The structure is the paper's: `P(s) = G(s)/s * k` with `k = (r/K_g) K_s` known (the
//! winch, the gear and the spring, from `[plant]`), so only `G(s) = b0/(s^n + a_1 s^(n-1) +
//! ... + a_n)` is estimated, from the command `u` (V) to the measured force `y` (N).
//!
//! **Model.** Sampled with a zero-order hold at `T`, `P` is exactly
//! `(1 - q^-1) y[k] = B(q^-1)/A(q^-1) u[k]`: the integrator is known, so the force's
//! increments `Δy[k] = y[k] - y[k-1]` obey `A(q^-1) Δy[k] = B(q^-1) u[k] + e[k]` with `A` of
//! degree `n` and `B = b_1 q^-1 + ... + b_(n+1) q^-(n+1)`.
//!
//! **Estimator: refined instrumental variables in closed loop** (Young's RIV, with the
//! instruments of the closed-loop IV of Gilson and Van den Hof). In closed loop the command
//! answers the sensor noise `v`, so any regressor built from the measured force is correlated
//! with the equation error and least squares is not consistent. Written as
//! `A y = B w + c + A v` with `w[k] = sum_(i<=k) u[i]` (the integrator moved to the input) and
//! prefiltered by `1/Â` from the current estimate, the equation error is the white sensor
//! noise itself. The instruments are the same prefiltered signals of the loop **simulated
//! noise-free**: the controller that ran (it is known: `bws` designed it) closing the loop
//! around the current model, driven by the recorded reference (exogenous: set by the therapist
//! or the excitation, never by the noise). Instruments built that way are uncorrelated with
//! the noise and as correlated with the regressors as signals can be, so the estimate is
//! consistent with closed-loop data and sensor noise and close to efficient; iterated five
//! times from a least-squares start on low-passed increments (biased, but stable).
//! Regressors are backward differences of the lags (successive lags at 1 kHz are nearly
//! equal) and columns are scaled for the solve. Covariances are the sandwich form with a few
//! lags of autocorrelation allowed for.
//!
//! **Back to continuous time.** The poles map exactly, `s_i = ln(z_i)/T`; the gain from the
//! increments' DC gain, `B(1)/A(1) = k G(0) T`. `B`'s sampling zeros are not part of `G`.
//! Standard deviations of `G`'s coefficients, poles and gain follow by the delta method.
//! **Fit** is the NRMSE fit (100 % = exact) of the model's simulation from the measured `u` on
//! the held-out end of the record (`validation_fraction`), simulated from the record's start,
//! the mean error over the held-out part (the integrator's offset) removed.
//!
//! **Gaps.** A record may carry samples that were not measured (a loop period skipped: the
//! command held, the force interpolated; see [`identify_record`]). Runs of more than
//! [`TRUSTED_FILL`] such samples are kept in the signals (the filters run through them) but
//! the equations that see them, up to where the prefilters have forgotten them, are left out
//! of the estimate.

use crate::controller::DiscreteController;
use crate::error::{ControlError, Result};
use crate::poly::{Poly, C64};
use crate::tf::TransferFunction;
use nalgebra::{DMatrix, DVector};

/// Settings of [`identify`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IdentOptions {
    /// Order `n` of `G(s)` (2 for the paper's motor).
    pub order: usize,
    /// Share of the record held out at its end for the fit (0 < f < 0.9).
    pub validation_fraction: f64,
    /// Corner of the low-pass of the least-squares start, rad/s.
    pub prefilter_rad_s: f64,
    /// Refined instrumental-variable iterations after the least-squares start (at least 1).
    pub iterations: usize,
}

impl Default for IdentOptions {
    fn default() -> Self {
        IdentOptions {
            order: 2,
            validation_fraction: 0.25,
            prefilter_rad_s: 150.0,
            iterations: 5,
        }
    }
}

/// Filled runs of at most this many samples are used like measured ones: over 3 periods the
/// interpolated force is off by about `A ω² (3T)² / 8` (3 mN for 4 N at 4 Hz, 1 kHz), far
/// below the sensor noise.
pub const TRUSTED_FILL: usize = 3;

/// Rows of the regression needed per parameter: the record must leave this many, before and
/// after the equations near long gaps are left out.
const ROWS_PER_PARAMETER: usize = 500;

/// Largest order [`identify`] takes.
pub const MAX_IDENT_ORDER: usize = 8;

/// What [`identify`] found.
#[derive(Clone, Debug, PartialEq)]
pub struct Identification {
    /// Sample time of the record, s.
    pub dt_s: f64,
    /// `G(s)` numerator, descending (one coefficient: `b0`), rad/s per V.
    pub motor_num: Vec<f64>,
    /// `G(s)` denominator, descending, monic.
    pub motor_den: Vec<f64>,
    /// Standard deviations of `motor_num`.
    pub motor_num_std: Vec<f64>,
    /// Standard deviations of `motor_den` (0 for the leading 1).
    pub motor_den_std: Vec<f64>,
    /// Poles of `G(s)`, rad/s.
    pub poles: Vec<C64>,
    /// Standard deviations of the poles' magnitudes, rad/s.
    pub pole_magnitude_std: Vec<f64>,
    /// `G(0)`, rad/s per V.
    pub dc_gain: f64,
    /// Its standard deviation.
    pub dc_gain_std: f64,
    /// NRMSE fit of the simulated force on the held-out part, %.
    pub fit_percent: f64,
    /// The model's simulated force over the held-out part (its mean error removed), N: what
    /// the fit compares with `y[y.len() - held_out..]`.
    pub held_out_model_n: Vec<f64>,
    /// Rows of the final estimate (after the prefilter's start has died out), and samples
    /// held out.
    pub samples: (usize, usize),
    /// The sampled model: `A` (1, a_1..a_n) and `B` (b_1..b_(n+1)) of the increments.
    pub discrete: (Vec<f64>, Vec<f64>),
}

impl Identification {
    /// `G(s)`.
    pub fn motor_tf(&self) -> Result<TransferFunction> {
        TransferFunction::continuous(
            Poly::from_descending(&self.motor_num),
            Poly::from_descending(&self.motor_den),
        )
    }
}

fn bad(msg: String) -> ControlError {
    ControlError::InvalidData(msg)
}

/// Estimates `G(s)` from samples of the reference `r` (N), the measured force `y` (N) and the
/// command `u` (V) every `dt_s`, recorded while `controller` closed the loop, with `k` the
/// force per motor radian (`(r/K_g) K_s`, N/rad).
pub fn identify(
    dt_s: f64,
    r: &[f64],
    y: &[f64],
    u: &[f64],
    k: f64,
    controller: &DiscreteController,
    opts: &IdentOptions,
) -> Result<Identification> {
    identify_record(dt_s, r, y, u, &[], k, controller, opts)
}

/// [`identify`] for a record in which `filled[i]` marks the samples that were not measured
/// but filled in (empty: all measured): equations that depend on runs of more than
/// [`TRUSTED_FILL`] of them are left out.
#[allow(clippy::too_many_arguments)]
pub fn identify_record(
    dt_s: f64,
    r: &[f64],
    y: &[f64],
    u: &[f64],
    filled: &[bool],
    k: f64,
    controller: &DiscreteController,
    opts: &IdentOptions,
) -> Result<Identification> {
    crate::error::positive("dt_s", dt_s)?;
    crate::error::positive("force per motor radian", k)?;
    let n = opts.order;
    if n == 0 || n > MAX_IDENT_ORDER {
        return Err(bad(format!(
            "order {n}: identify takes orders 1 to {MAX_IDENT_ORDER}"
        )));
    }
    if !(opts.validation_fraction > 0.0 && opts.validation_fraction < 0.9) {
        return Err(bad(format!(
            "validation fraction {}: it must be in (0, 0.9)",
            opts.validation_fraction
        )));
    }
    if !filled.is_empty() && filled.len() != y.len() {
        return Err(bad(format!(
            "{} fill marks for {} samples",
            filled.len(),
            y.len()
        )));
    }
    if r.len() != y.len() || y.len() != u.len() {
        return Err(bad(format!(
            "columns of different lengths: r_n {}, y_n {}, u_v {}",
            r.len(),
            y.len(),
            u.len()
        )));
    }
    for (name, col) in [("r_n", r), ("y_n", y), ("u_v", u)] {
        if let Some(i) = col.iter().position(|v| !v.is_finite()) {
            return Err(bad(format!(
                "{name} is not finite at sample {i} ({})",
                col[i]
            )));
        }
    }
    let p = 2 * n + 1;
    let first = n + 2;
    let total = y.len();
    let n_val = (total as f64 * opts.validation_fraction).round() as usize;
    let n_est = total.saturating_sub(n_val);
    let rows = n_est.saturating_sub(first);
    let need = ROWS_PER_PARAMETER * p;
    if rows < need || n_val < 10 * (n + 2) {
        return Err(bad(format!(
            "too short: {total} samples leave {rows} rows for the estimate (at least {need} \
             needed for order {n}) and {n_val} to validate; record longer"
        )));
    }
    let spread = |c: &[f64]| {
        let m = c.iter().sum::<f64>() / c.len() as f64;
        (c.iter().map(|v| (v - m).powi(2)).sum::<f64>() / c.len() as f64).sqrt()
    };
    for (name, col) in [("r_n", r), ("u_v", u), ("y_n", y)] {
        if !(spread(&col[..n_est]) > 1e-9) {
            return Err(bad(format!(
                "no excitation: {name} is constant over the estimation part; record a run \
                 while the reference is excited (a chirp or steps around the support)"
            )));
        }
    }
    let untrusted = untrusted_runs(filled);
    let (theta, cov, rows_used) =
        refined_iv(dt_s, y, u, r, &untrusted, n, n_est, controller, opts)?;
    let th: Vec<f64> = theta.iter().copied().collect();
    let cont = to_continuous(&th, n, dt_s, k)?;
    // Delta method through a numerical Jacobian of the map to continuous time.
    let base = cont.flat();
    let mut jac = DMatrix::<f64>::zeros(base.len(), p);
    for j in 0..p {
        let hstep = 1e-6 * th[j].abs().max(1e-9);
        let (mut up, mut dn) = (th.clone(), th.clone());
        up[j] += hstep;
        dn[j] -= hstep;
        let (fu, fd) = match (
            to_continuous(&up, n, dt_s, k),
            to_continuous(&dn, n, dt_s, k),
        ) {
            (Ok(a), Ok(b)) => (a.flat(), b.flat()),
            _ => (base.clone(), base.clone()),
        };
        for i in 0..base.len() {
            jac[(i, j)] = (fu[i] - fd[i]) / (2.0 * hstep);
        }
    }
    let cov_c = &jac * cov * jac.transpose();
    let sd = |i: usize| cov_c[(i, i)].max(0.0).sqrt();
    // layout of flat(): den a_1..a_n, num b0, dc gain, pole magnitudes
    let motor_den_std: Vec<f64> = std::iter::once(0.0).chain((0..n).map(sd)).collect();
    let motor_num_std = vec![sd(n)];
    let dc_gain_std = sd(n + 1);
    let pole_magnitude_std = (0..n).map(|i| sd(n + 2 + i)).collect();
    let (fit_percent, held_out_model_n) = validation_fit(&th, n, y, u, n_est);
    Ok(Identification {
        dt_s,
        motor_num: vec![cont.b0],
        motor_den: std::iter::once(1.0)
            .chain(cont.den.iter().copied())
            .collect(),
        motor_num_std,
        motor_den_std,
        poles: cont.poles,
        pole_magnitude_std,
        dc_gain: cont.dc_gain,
        dc_gain_std,
        fit_percent,
        held_out_model_n,
        samples: (rows_used, n_val),
        discrete: (
            std::iter::once(1.0)
                .chain(th[..n].iter().copied())
                .collect(),
            th[n..].to_vec(),
        ),
    })
}

/// Start of the refined IV: least squares on the increments, both sides low-passed by
/// `((1 - p)/(1 - p q^-1))^(n+1)`: biased in closed loop, but a stable model to start from.
fn start_model(
    y: &[f64],
    u: &[f64],
    untrusted: &[(usize, usize)],
    n: usize,
    n_est: usize,
    dt_s: f64,
    opts: &IdentOptions,
) -> Result<Vec<f64>> {
    let dy: Vec<f64> = std::iter::once(0.0)
        .chain((1..y.len()).map(|i| y[i] - y[i - 1]))
        .collect();
    let pole = (-opts.prefilter_rad_s * dt_s).exp();
    let (dyf, uf) = (prefilter(&dy, pole, n + 1), prefilter(u, pole, n + 1));
    let first = n + 2 + 200;
    // The low-pass (n + 1 sections) has forgotten a gap to 1e-3 after this many samples.
    let tail = ((6.9 + 3.0 * n as f64) / -pole.ln()).ceil() as usize;
    let keep = kept_rows(first, n_est, untrusted, tail);
    let rows = keep.len();
    let p = 2 * n + 1;
    let mut phi = DMatrix::<f64>::zeros(rows, p);
    let mut t = DVector::<f64>::zeros(rows);
    for (row, &i) in keep.iter().enumerate() {
        t[row] = dyf[i];
        for d in 0..n {
            phi[(row, d)] = -backward_difference(&dyf, i - 1, d);
        }
        for d in 0..=n {
            phi[(row, n + d)] = backward_difference(&uf, i - 1, d);
        }
    }
    let th = difference_to_lags(n) * solve(&phi, &phi, &t)?;
    Ok(th.iter().copied().collect())
}

/// Runs `(start, end)` (end exclusive) of more than [`TRUSTED_FILL`] filled samples.
fn untrusted_runs(filled: &[bool]) -> Vec<(usize, usize)> {
    let mut runs = Vec::new();
    let mut i = 0;
    while i < filled.len() {
        if filled[i] {
            let s = i;
            while i < filled.len() && filled[i] {
                i += 1;
            }
            if i - s > TRUSTED_FILL {
                runs.push((s, i));
            }
        } else {
            i += 1;
        }
    }
    runs
}

/// Rows `first..end` except those within `[start - n_lag, end + tail)` of an untrusted run
/// (the regressors reach a few samples back; the filters remember `tail` samples).
fn kept_rows(first: usize, end: usize, untrusted: &[(usize, usize)], tail: usize) -> Vec<usize> {
    const LAG: usize = MAX_IDENT_ORDER + 2;
    (first..end)
        .filter(|&i| !untrusted.iter().any(|&(s, e)| i + LAG >= s && i < e + tail))
        .collect()
}

/// `x / A(q)`: the all-pole filter of the monic `a = [1, a_1, ..., a_n]`, from rest.
fn all_pole(x: &[f64], a: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; x.len()];
    for i in 0..x.len() {
        let mut v = x[i];
        for j in 1..a.len() {
            if i >= j {
                v -= a[j] * out[i - j];
            }
        }
        out[i] = v;
    }
    out
}

/// Young's refined instrumental variables for `y = B/((1 - q^-1) A) u + v`: with the
/// current `Â`, both sides are prefiltered so the equation error is the white sensor noise,
/// `A (y/Â) = B (Σu/Â) + c + v`, and the instruments are the same signals of the closed loop
/// simulated noise-free with the controller that ran and the current model. Returns the lag
/// parameters `(a_1..a_n, b_1..b_(n+1))` and their covariance (sandwich form).
#[allow(clippy::too_many_arguments)]
fn refined_iv(
    dt_s: f64,
    y: &[f64],
    u: &[f64],
    r: &[f64],
    untrusted: &[(usize, usize)],
    n: usize,
    n_est: usize,
    controller: &DiscreteController,
    opts: &IdentOptions,
) -> Result<(DVector<f64>, DMatrix<f64>, usize)> {
    let p = 2 * n + 1;
    let mut th = start_model(y, u, untrusted, n, n_est, dt_s, opts)?;
    let to_lags = difference_to_lags(n);
    let cumsum = |x: &[f64]| -> Vec<f64> {
        let mut s = 0.0;
        // inclusive: ∇w[k] = u[k], so that A y[k] = sum_j b_j w[k-j] + c
        x.iter()
            .map(|v| {
                s += v;
                s
            })
            .collect()
    };
    let w = cumsum(u);
    let mut last = None;
    for _ in 0..opts.iterations.max(1) {
        let a: Vec<f64> = std::iter::once(1.0)
            .chain(th[..n].iter().copied())
            .collect();
        let rho = Poly::from_descending(&a)
            .roots()?
            .iter()
            .fold(0.0_f64, |m, z| m.max(z.norm()));
        if !(rho < 1.0) {
            return Err(bad(format!(
                "the model estimated so far has a pole at |z| = {rho:.4} >= 1: excite more, \
                 or check [plant] (winch, gear, spring) and the order"
            )));
        }
        // Rows from where the prefilter's start has died out (to 1e-12).
        let settle = ((-27.6 / rho.max(1e-3).ln()).ceil() as usize).min(n_est / 4);
        let first = settle.max(n + 2);
        // A gap is forgotten (to 1e-3) by the prefilter 1/Â after this many samples.
        let tail = ((-6.9 / rho.max(1e-3).ln()).ceil() as usize).min(n_est / 4);
        let keep = kept_rows(first, n_est, untrusted, tail);
        let rows = keep.len();
        if rows < ROWS_PER_PARAMETER * p {
            return Err(bad(format!(
                "the record's gaps leave {rows} rows for the estimate (at least {} needed): \
                 record again",
                ROWS_PER_PARAMETER * p
            )));
        }
        let Some((dy_hat, u_hat)) = simulate_loop(&th, n, controller, r, y[0]) else {
            return Err(bad(
                "the model estimated so far is unstable in closed loop with the controller \
                 that ran: excite more, or check [plant] and the order"
                    .into(),
            ));
        };
        let mut y_hat = vec![y[0]; y.len()];
        for i in 1..y.len() {
            y_hat[i] = y_hat[i - 1] + dy_hat[i];
        }
        let (yf, wf) = (all_pole(y, &a), all_pole(&w, &a));
        let (yhf, whf) = (all_pole(&y_hat, &a), all_pole(&cumsum(&u_hat), &a));
        let ones = all_pole(&vec![1.0; y.len()], &a);
        let build = |yy: &[f64], ww: &[f64]| -> DMatrix<f64> {
            let mut m = DMatrix::<f64>::zeros(rows, p + 1);
            for (row, &i) in keep.iter().enumerate() {
                for d in 0..n {
                    m[(row, d)] = -backward_difference(yy, i - 1, d);
                }
                for d in 0..=n {
                    m[(row, n + d)] = backward_difference(ww, i - 1, d);
                }
                m[(row, p)] = ones[i];
            }
            m
        };
        let phi = build(&yf, &wf);
        let zeta = build(&yhf, &whf);
        let target = DVector::from_iterator(rows, keep.iter().map(|&i| yf[i]));
        let theta_d = solve(&zeta, &phi, &target)?;
        let lags = &to_lags * theta_d.rows(0, p);
        th = lags.iter().copied().collect();
        last = Some((phi, zeta, target, theta_d));
    }
    let (phi, zeta, target, theta_d) = last.expect("one iteration at least");
    // Sandwich covariance; the equation error is close to white, a few lags allowed for.
    let resid = &target - &phi * &theta_d;
    let zp_inv = (zeta.transpose() * &phi)
        .try_inverse()
        .ok_or_else(|| bad("the instruments do not determine the model".into()))?;
    let rows = phi.nrows();
    let lags = n + 1;
    let q = p + 1;
    let mut s = DMatrix::<f64>::zeros(q, q);
    for l in 0..=lags {
        let wgt = 1.0 - l as f64 / (lags as f64 + 1.0);
        let mut g = DMatrix::<f64>::zeros(q, q);
        for kk in l..rows {
            let a = zeta.row(kk) * resid[kk];
            let b = zeta.row(kk - l) * resid[kk - l];
            g += a.transpose() * b;
        }
        if l == 0 {
            s += g;
        } else {
            s += (&g + g.transpose()) * wgt;
        }
    }
    let cov_d = &zp_inv * s * zp_inv.transpose();
    let cov_dp = cov_d.view((0, 0), (p, p)).into_owned();
    let theta = &to_lags * theta_d.rows(0, p);
    let cov = &to_lags * cov_dp * to_lags.transpose();
    Ok((theta, cov, rows))
}

/// `L(q) x`: `m` first-order sections `(1 - p)/(1 - p q^-1)` in cascade (unit DC gain).
fn prefilter(x: &[f64], p: f64, m: usize) -> Vec<f64> {
    let mut out = x.to_vec();
    for _ in 0..m {
        let mut s = out.first().copied().unwrap_or(0.0);
        for v in out.iter_mut() {
            s = p * s + (1.0 - p) * *v;
            *v = s;
        }
    }
    out
}

/// `∇^d x[i] = sum_j (-1)^j C(d, j) x[i - j]`.
fn backward_difference(x: &[f64], i: usize, d: usize) -> f64 {
    let mut c = 1.0;
    let mut sum = 0.0;
    for j in 0..=d {
        sum += c * x[i - j];
        // next binomial coefficient, with the alternating sign
        c = -c * (d - j) as f64 / (j + 1) as f64;
    }
    sum
}

/// The matrix taking the parameters of the difference regressors (`n` for the increments,
/// `n + 1` for the command) to those of the lags: lag `j` gets `sum_d (-1)^j C(d, j) θ_d`.
fn difference_to_lags(n: usize) -> DMatrix<f64> {
    let p = 2 * n + 1;
    let mut t = DMatrix::<f64>::zeros(p, p);
    let binom = |d: usize, j: usize| -> f64 {
        (0..j).fold(1.0, |acc, i| acc * (d - i) as f64 / (i + 1) as f64)
    };
    for (offset, m) in [(0, n), (n, n + 1)] {
        for j in 0..m {
            for d in j..m {
                let sign = if j % 2 == 0 { 1.0 } else { -1.0 };
                t[(offset + j, offset + d)] = sign * binom(d, j);
            }
        }
    }
    t
}

/// `theta` from `z^T phi theta = z^T t` (least squares when `z = phi`), columns scaled to
/// unit norm for the solve.
fn solve(z: &DMatrix<f64>, phi: &DMatrix<f64>, t: &DVector<f64>) -> Result<DVector<f64>> {
    let scale = |m: &DMatrix<f64>| -> DVector<f64> {
        DVector::from_iterator(
            m.ncols(),
            m.column_iter().map(|c| {
                let n = c.norm();
                if n > 0.0 {
                    1.0 / n
                } else {
                    1.0
                }
            }),
        )
    };
    let (sz, sp) = (scale(z), scale(phi));
    let zs = z * DMatrix::from_diagonal(&sz);
    let ps = phi * DMatrix::from_diagonal(&sp);
    let m = zs.transpose() * ps;
    let rhs = zs.transpose() * t;
    m.lu()
        .solve(&rhs)
        .map(|v| v.component_mul(&sp))
        .filter(|v| v.iter().all(|x| x.is_finite()))
        .ok_or_else(|| {
            bad(
                "the record does not excite the loop enough to separate the model's \
                 parameters: excite more, or lower the order"
                    .into(),
            )
        })
}

/// The sampled model's increment at `k`, `Δy[k] = -sum a_j Δy[k-j] + sum b_j u[k-j]`, the
/// record before sample 0 taken at rest.
fn increment(th: &[f64], n: usize, dy: &[f64], u: &[f64], k: usize) -> f64 {
    let (a, b) = (&th[..n], &th[n..]);
    let mut d = 0.0;
    for j in 1..=n.min(k) {
        d -= a[j - 1] * dy[k - j];
    }
    for j in 1..=(n + 1).min(k) {
        d += b[j - 1] * u[k - j];
    }
    d
}

/// The loop of `controller` and the sampled model `th` run from the reference `r`, started
/// at rest at `y0`: its noise-free force increments and commands; `None` if it diverges.
fn simulate_loop(
    th: &[f64],
    n: usize,
    controller: &DiscreteController,
    r: &[f64],
    y0: f64,
) -> Option<(Vec<f64>, Vec<f64>)> {
    let mut st = controller.equilibrium(r[0], y0);
    let (mut dy, mut u) = (vec![0.0; r.len()], vec![0.0; r.len()]);
    let mut y = y0;
    for k in 0..r.len() {
        if k > 0 {
            dy[k] = increment(th, n, &dy, &u, k);
            y += dy[k];
        }
        u[k] = controller.step(&mut st, r[k], y).u;
        if !y.is_finite() || y.abs() > 1e9 {
            return None;
        }
    }
    Some((dy, u))
}

/// `G(s)` from the sampled model's parameters.
struct Continuous {
    /// a_1..a_n of the monic denominator, descending.
    den: Vec<f64>,
    b0: f64,
    dc_gain: f64,
    poles: Vec<C64>,
}

impl Continuous {
    fn flat(&self) -> Vec<f64> {
        let mut mags: Vec<f64> = self.poles.iter().map(|p| p.norm()).collect();
        mags.sort_by(|a, b| a.total_cmp(b));
        self.den
            .iter()
            .copied()
            .chain([self.b0, self.dc_gain])
            .chain(mags)
            .collect()
    }
}

fn to_continuous(th: &[f64], n: usize, dt_s: f64, k: f64) -> Result<Continuous> {
    // A(z) = z^n + a_1 z^(n-1) + ... + a_n
    let a_desc: Vec<f64> = std::iter::once(1.0)
        .chain(th[..n].iter().copied())
        .collect();
    let a = Poly::from_descending(&a_desc);
    let zs = a.roots()?;
    let mut poles = Vec::with_capacity(n);
    for z in zs {
        if z.norm() < 1e-12 || (z.im.abs() < 1e-12 && z.re < 0.0) {
            return Err(bad(format!(
                "the sampled model has a pole at z = {:.4}{:+.4}i, which no continuous pole \
                 maps to: the record does not fit order {n}",
                z.re, z.im
            )));
        }
        poles.push(C64::new(z.norm().ln() / dt_s, z.im.atan2(z.re) / dt_s));
    }
    let den_poly = Poly::from_roots(&poles, 1.0);
    let den_desc = den_poly.descending();
    let a1: f64 = a_desc.iter().sum();
    let b1: f64 = th[n..].iter().sum();
    if a1.abs() < 1e-300 {
        return Err(bad(
            "the sampled model has a second integrator (A(1) = 0)".into()
        ));
    }
    let dc_gain = b1 / (a1 * k * dt_s);
    let den0 = *den_desc.last().unwrap_or(&1.0);
    Ok(Continuous {
        den: den_desc[1..].to_vec(),
        b0: dc_gain * den0,
        dc_gain,
        poles,
    })
}

/// NRMSE fit (%) on `y[from..]` of the sampled model simulated from the measured `u` over the
/// whole record (from the first measured force, at rest: starting inside the record would
/// start from noisy increments, which the model's slow poles and integrator amplify), after
/// removing the mean error over the held-out part (the integrator's offset, which no input
/// determines).
fn validation_fit(th: &[f64], n: usize, y: &[f64], u: &[f64], from: usize) -> (f64, Vec<f64>) {
    let mut dys = vec![0.0; y.len()];
    let mut yhat = vec![y[0]; y.len()];
    for i in 1..y.len() {
        dys[i] = increment(th, n, &dys, u, i);
        yhat[i] = yhat[i - 1] + dys[i];
    }
    let m = (y.len() - from) as f64;
    let e_mean = (from..y.len()).map(|i| y[i] - yhat[i]).sum::<f64>() / m;
    let model: Vec<f64> = yhat[from..].iter().map(|v| v + e_mean).collect();
    let y_mean = y[from..].iter().sum::<f64>() / m;
    let err: f64 = y[from..]
        .iter()
        .zip(&model)
        .map(|(a, b)| (a - b).powi(2))
        .sum();
    let var: f64 = y[from..].iter().map(|v| (v - y_mean).powi(2)).sum();
    let fit = if var > 0.0 {
        100.0 * (1.0 - (err / var).sqrt())
    } else {
        0.0
    };
    (fit, model)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::noise::Rng;
    use crate::plant::SeaParams;
    use crate::signals::Reference;
    use crate::sim::{simulate, SimSpec};
    use crate::twodof::{design, Weights};

    /// A unit whose motor is not the paper's: gain, damping and natural frequency differ.
    fn unit() -> SeaParams {
        SeaParams {
            motor_num: vec![52000.0],
            motor_den: vec![1.0, 55.0, 1300.0],
            ..SeaParams::default()
        }
    }

    /// A closed-loop excitation run: a chirp of ±15 N around 100 N, the 2-DOF controller
    /// designed for the unit, sensor noise `sigma_n` N (the measured force is what the record
    /// holds, and what the controller saw).
    fn run(sea: &SeaParams, sigma_n: f64, seed: u64, secs: f64) -> Record {
        let plant = sea.plant().expect("plant");
        let ctl = design(&plant, Weights::new(3.0, 10.0, 2.0).expect("w"))
            .expect("design")
            .controller()
            .expect("controller");
        let rt = ctl
            .discretize(1e-3, crate::controller::Discretization::TUSTIN)
            .expect("discretize")
            .realize(f64::NEG_INFINITY, f64::INFINITY)
            .expect("realize");
        let chirp = Reference::Chirp {
            offset: 100.0,
            amplitude: 15.0,
            f0_hz: 0.2,
            f1_hz: 15.0,
            sweep_s: secs,
        };
        let spec = SimSpec {
            duration_s: secs,
            sigma_n_n: sigma_n,
            seed,
            ..SimSpec::default()
        };
        let tr = simulate(&plant, &ctl, &chirp, &spec).expect("sim");
        // The simulation's noise stream, drawn as it draws it (d then n, per sample).
        let mut rng = Rng::new(seed);
        let y: Vec<f64> = tr
            .y_n
            .iter()
            .map(|y| {
                if sigma_n > 0.0 {
                    let _d = rng.gaussian();
                    y + sigma_n * rng.gaussian()
                } else {
                    *y
                }
            })
            .collect();
        Record {
            r: tr.r_n,
            y,
            u: tr.u_v,
            ctl: rt,
            k: sea.force_per_motor_rad(),
        }
    }

    struct Record {
        r: Vec<f64>,
        y: Vec<f64>,
        u: Vec<f64>,
        ctl: DiscreteController,
        k: f64,
    }

    impl Record {
        fn identify(&self, o: &IdentOptions) -> Result<Identification> {
            identify(1e-3, &self.r, &self.y, &self.u, self.k, &self.ctl, o)
        }
    }

    #[test]
    fn noise_free_data_recovers_the_motor_exactly() {
        let sea = unit();
        let id = run(&sea, 0.0, 1, 20.0)
            .identify(&IdentOptions::default())
            .expect("identify");
        // Exact up to the rounding of the simulated record (1e-14 N on 100 N), which the
        // 1 kHz sampling's conditioning (poles at |z| ~ 0.97) amplifies to ~1e-6.
        let rel = |a: f64, b: f64| ((a - b) / b).abs();
        assert!(rel(id.motor_den[1], 55.0) < 1e-5, "{:?}", id.motor_den);
        assert!(rel(id.motor_den[2], 1300.0) < 1e-5, "{:?}", id.motor_den);
        assert!(rel(id.motor_num[0], 52000.0) < 1e-5, "{:?}", id.motor_num);
        assert!(rel(id.dc_gain, 40.0) < 1e-5, "{}", id.dc_gain);
        assert!(id.fit_percent > 99.9, "fit {}", id.fit_percent);
    }

    #[test]
    fn equations_that_see_a_long_filled_gap_are_left_out() {
        // A noise-free record in which three stretches (40, 120 and 25 samples) were not
        // measured: the force there is a straight line between the ends (what a filled skipped
        // period gets), far from the true 15 N chirp. Marked, the motor is still recovered
        // exactly; unmarked, the wrong forces bias it.
        let sea = unit();
        let mut rec = run(&sea, 0.0, 1, 20.0);
        let mut filled = vec![false; rec.y.len()];
        for (s, len) in [(3000usize, 40usize), (7000, 120), (11000, 25), (5000, 2)] {
            let (a, b) = (rec.y[s - 1], rec.y[s + len]);
            for j in 0..len {
                rec.y[s + j] = a + (b - a) * (j + 1) as f64 / (len + 1) as f64;
                filled[s + j] = true;
            }
        }
        let o = IdentOptions::default();
        let rel = |a: f64, b: f64| ((a - b) / b).abs();
        let id = identify_record(1e-3, &rec.r, &rec.y, &rec.u, &filled, rec.k, &rec.ctl, &o)
            .expect("identify");
        // The 2-sample run is trusted (TRUSTED_FILL): its interpolation error is what costs
        // the last digits here.
        assert!(rel(id.motor_den[2], 1300.0) < 1e-4, "{:?}", id.motor_den);
        assert!(rel(id.dc_gain, 40.0) < 1e-4, "{}", id.dc_gain);
        assert!(
            id.samples.0 < 14_000,
            "rows were left out: {:?}",
            id.samples
        );
        let blind = rec.identify(&o).expect("identify");
        assert!(
            rel(blind.motor_den[2], 1300.0) > 10.0 * rel(id.motor_den[2], 1300.0),
            "unmarked {:?} vs marked {:?}",
            blind.motor_den,
            id.motor_den
        );
        let e = identify_record(
            1e-3,
            &rec.r,
            &rec.y,
            &rec.u,
            &filled[1..],
            rec.k,
            &rec.ctl,
            &o,
        )
        .expect_err("lengths");
        assert!(e.to_string().contains("fill marks"), "{e}");
    }

    /// Mean and standard deviation across runs, and the mean reported standard deviation.
    fn spread(v: &[(f64, f64)]) -> (f64, f64, f64) {
        let m = v.len() as f64;
        let mean = v.iter().map(|x| x.0).sum::<f64>() / m;
        let sd = (v.iter().map(|x| (x.0 - mean).powi(2)).sum::<f64>() / (m - 1.0)).sqrt();
        let rep = v.iter().map(|x| x.1).sum::<f64>() / m;
        (mean, sd, rep)
    }

    /// Sensor noise of the noisy records, N (the simulated SEA's is 0.05 N).
    const NOISE_N: f64 = 0.1;

    #[test]
    fn noisy_closed_loop_data_is_unbiased_within_its_own_confidence() {
        let sea = unit();
        let (mut gain, mut a1, mut a2) = (vec![], vec![], vec![]);
        for seed in 1..=24 {
            let rec = run(&sea, NOISE_N, seed, 20.0);
            let id = rec.identify(&IdentOptions::default()).expect("identify");
            gain.push((id.dc_gain, id.dc_gain_std));
            a1.push((id.motor_den[1], id.motor_den_std[1]));
            a2.push((id.motor_den[2], id.motor_den_std[2]));
        }
        for (name, v, truth) in [
            ("dc gain", &gain, 40.0),
            ("a1", &a1, 55.0),
            ("a2", &a2, 1300.0),
        ] {
            let (mean, sd, rep) = spread(v);
            let m = v.len() as f64;
            // no bias beyond the mean's own 3-sigma interval
            assert!(
                (mean - truth).abs() < 3.0 * sd / m.sqrt(),
                "{name}: mean {mean} vs {truth}, spread {sd}"
            );
            // and the reported standard deviation describes the spread
            assert!(
                rep > 0.5 * sd && rep < 2.0 * sd,
                "{name}: reported {rep} vs spread {sd}"
            );
        }
    }

    #[test]
    fn bad_records_are_refused_with_what_is_wrong() {
        let sea = unit();
        let o = IdentOptions::default();
        let rec = run(&sea, 0.0, 1, 4.0);
        let (r, y, u, k, c) = (&rec.r, &rec.y, &rec.u, rec.k, &rec.ctl);
        let msg = |e: ControlError| e.to_string();
        assert!(
            msg(identify(1e-3, &r[..500], &y[..500], &u[..500], k, c, &o).expect_err("short"))
                .contains("too short")
        );
        assert!(
            msg(identify(1e-3, r, &y[..100], u, k, c, &o).expect_err("lengths"))
                .contains("different lengths")
        );
        let mut y2 = y.clone();
        y2[77] = f64::NAN;
        assert!(msg(identify(1e-3, r, &y2, u, k, c, &o).expect_err("nan"))
            .contains("y_n is not finite at sample 77"));
        let flat = vec![100.0; r.len()];
        assert!(
            msg(identify(1e-3, &flat, y, u, k, c, &o).expect_err("flat"))
                .contains("no excitation: r_n")
        );
        let zero = vec![0.0; u.len()];
        assert!(
            msg(identify(1e-3, r, y, &zero, k, c, &o).expect_err("no u"))
                .contains("no excitation: u_v")
        );
        assert!(msg(
            identify(1e-3, r, y, u, k, c, &IdentOptions { order: 0, ..o }).expect_err("order")
        )
        .contains("order 0"));
    }
}
