//! The refined instrumental-variable estimator's numerics: all-pole prefilters, backward
//! differences of the lags, the scaled IV solve, the increments' equation and the noise-free
//! closed loop that gives the instruments.

use super::*;

/// `x / A(q)`: the all-pole filter of the monic `a = [1, a_1, ..., a_n]`, from rest.
pub(super) fn all_pole(x: &[f64], a: &[f64]) -> Vec<f64> {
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
pub(super) fn refined_iv(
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
pub(super) fn prefilter(x: &[f64], p: f64, m: usize) -> Vec<f64> {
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
pub(super) fn backward_difference(x: &[f64], i: usize, d: usize) -> f64 {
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
pub(super) fn difference_to_lags(n: usize) -> DMatrix<f64> {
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
pub(super) fn solve(
    z: &DMatrix<f64>,
    phi: &DMatrix<f64>,
    t: &DVector<f64>,
) -> Result<DVector<f64>> {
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
pub(super) fn increment(th: &[f64], n: usize, dy: &[f64], u: &[f64], k: usize) -> f64 {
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
pub(super) fn simulate_loop(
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
