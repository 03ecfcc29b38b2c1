//! Identification of the motor model `G(s)` from a closed-loop excitation run.
//!
//! The structure is the paper's: `P(s) = G(s)/s * k` with `k = (r/K_g) K_s` known (the
//! winch, the gear and the spring, from `[plant]`), so only `G(s) = b0/(s^n + a_1 s^(n-1) +
//! ... + a_n)` is estimated, from the command `u` (V) to the measured force `y` (N).
//!
//! Two estimators: [`identify_oe`] (module `oe`: output error, from any informative record,
//! whatever controller ran; `bws identify`'s default) and [`identify`] / [`identify_record`]
//! (below: refined instrumental variables, which need the controller that ran, for bws's own
//! experiments).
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

mod continuous;
mod oe;
mod riv;

pub use oe::{identify_oe, OeFit, OeOptions, OeStart, MAX_RELATIVE_STD};

use continuous::*;
use riv::*;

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
