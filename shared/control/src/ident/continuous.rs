//! From the discrete estimate back to continuous time (exact pole map, the DC gain from the
//! increments), and the held-out fit.

use super::*;

/// `G(s)` from the sampled model's parameters.
pub(super) struct Continuous {
    /// a_1..a_n of the monic denominator, descending.
    pub(super) den: Vec<f64>,
    pub(super) b0: f64,
    pub(super) dc_gain: f64,
    pub(super) poles: Vec<C64>,
}

impl Continuous {
    pub(super) fn flat(&self) -> Vec<f64> {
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

pub(super) fn to_continuous(th: &[f64], n: usize, dt_s: f64, k: f64) -> Result<Continuous> {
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
pub(super) fn validation_fit(
    th: &[f64],
    n: usize,
    y: &[f64],
    u: &[f64],
    from: usize,
) -> (f64, Vec<f64>) {
    let mut dys = vec![0.0; y.len()];
    let mut yhat = vec![y[0]; y.len()];
    for i in 1..y.len() {
        dys[i] = increment(th, n, &dys, u, i);
        yhat[i] = yhat[i - 1] + dys[i];
    }
    held_out_fit(&y[from..], &yhat[from..])
}

/// NRMSE fit (%) of the simulated `yhat` on the measured `y` (the same held-out samples),
/// after removing the mean error (the integrator's offset, which no input determines); and
/// the model so shifted.
pub(super) fn held_out_fit(y: &[f64], yhat: &[f64]) -> (f64, Vec<f64>) {
    let m = y.len() as f64;
    let e_mean = y.iter().zip(yhat).map(|(a, b)| a - b).sum::<f64>() / m;
    let model: Vec<f64> = yhat.iter().map(|v| v + e_mean).collect();
    let y_mean = y.iter().sum::<f64>() / m;
    let err: f64 = y.iter().zip(&model).map(|(a, b)| (a - b).powi(2)).sum();
    let var: f64 = y.iter().map(|v| (v - y_mean).powi(2)).sum();
    let fit = if var > 0.0 {
        100.0 * (1.0 - (err / var).sqrt())
    } else {
        0.0
    };
    (fit, model)
}
