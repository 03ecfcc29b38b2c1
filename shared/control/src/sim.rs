//! Closed-loop simulation of plant and controller on a fixed time grid.
//!
//! * **Discrete**: the plant's exact ZOH equivalent in step with the discrete controller, as
//!   the real-time loop runs it (saturation, anti-windup, optional one-sample delay).
//! * **Continuous**: the continuous closed loop of plant and continuous controller, advanced
//!   exactly by the matrix exponential, with `r`, `d` and `n` held constant between output
//!   samples. This mode is linear (no saturation) and is the reference the discrete
//!   simulations converge to as `dt -> 0`.
//!
//! The disturbance `d` (V) is added to the command at the plant input; the noise `n` (N) is
//! added to the measured force. Both are Gaussian, white at the sample rate, from a fixed seed.

use crate::controller::{ControllerState, Discretization, LinearController};
use crate::error::{non_negative, positive, ControlError, Result};
use crate::noise::Rng;
use crate::poly::Poly;
use crate::signals::Reference;
use crate::tf::{delta_is_stable, delta_matrices, z_of_delta, zoh_matrices, TransferFunction};
use nalgebra::{DMatrix, DVector};

/// How the loop is simulated.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SimMode {
    /// Sampled loop with the controller discretized by `method`.
    Discrete {
        /// Controller discretization.
        method: Discretization,
        /// Apply `u[k]` at sample `k+1` (a one-sample computation delay).
        delay: bool,
    },
    /// Exact continuous-time closed loop (linear).
    Continuous,
}

/// Simulation settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SimSpec {
    /// Sample (and output) time step, s.
    pub dt_s: f64,
    /// Length of the record, s.
    pub duration_s: f64,
    /// Discrete or continuous.
    pub mode: SimMode,
    /// Symmetric command limit |u| <= u_max (V); `None` for none.
    pub u_max_v: Option<f64>,
    /// Standard deviation of the input disturbance, V.
    pub sigma_d_v: f64,
    /// Standard deviation of the measurement noise, N.
    pub sigma_n_n: f64,
    /// Seed of the noise generator.
    pub seed: u64,
}

impl Default for SimSpec {
    fn default() -> Self {
        SimSpec {
            dt_s: 1e-3,
            duration_s: 5.0,
            mode: SimMode::Discrete {
                method: Discretization::TUSTIN,
                delay: false,
            },
            u_max_v: None,
            sigma_d_v: 0.0,
            sigma_n_n: 0.0,
            seed: 1,
        }
    }
}

/// The recorded signals, one entry per sample.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SimTrace {
    /// Time, s.
    pub t_s: Vec<f64>,
    /// Reference, N.
    pub r_n: Vec<f64>,
    /// True cable force (without measurement noise), N.
    pub y_n: Vec<f64>,
    /// Command computed by the controller at each sample (after saturation), V.
    pub u_v: Vec<f64>,
    /// Number of samples at which the command saturated.
    pub saturated_samples: usize,
}

/// Largest number of samples one simulation may produce.
pub const MAX_SAMPLES: usize = 50_000_000;

/// Simulates the closed loop of `plant` and `ctl` tracking `reference`.
pub fn simulate(
    plant: &TransferFunction,
    ctl: &LinearController,
    reference: &Reference,
    spec: &SimSpec,
) -> Result<SimTrace> {
    let mut trace = SimTrace::default();
    simulate_into(plant, ctl, reference, spec, &mut trace)?;
    Ok(trace)
}

/// As [`simulate`], writing into `trace` and reusing its buffers (for sweeps and searches
/// that run many simulations of the same length).
pub fn simulate_into(
    plant: &TransferFunction,
    ctl: &LinearController,
    reference: &Reference,
    spec: &SimSpec,
    trace: &mut SimTrace,
) -> Result<()> {
    positive("dt_s", spec.dt_s)?;
    positive("duration_s", spec.duration_s)?;
    non_negative("sigma_d", spec.sigma_d_v)?;
    non_negative("sigma_n", spec.sigma_n_n)?;
    if let Some(u) = spec.u_max_v {
        positive("u_max", u)?;
    }
    reference.validate()?;
    if plant.relative_degree() < 1 {
        return Err(ControlError::ImproperPlant {
            num_degree: plant.num.degree(),
            den_degree: plant.den.degree(),
        });
    }
    let steps = (spec.duration_s / spec.dt_s).round();
    if steps > MAX_SAMPLES as f64 {
        return Err(ControlError::InvalidSimulation(format!(
            "duration/dt = {steps} samples exceeds the limit of {MAX_SAMPLES}"
        )));
    }
    let n = steps as usize + 1;
    let mut rng = Rng::new(spec.seed);
    for v in [
        &mut trace.t_s,
        &mut trace.r_n,
        &mut trace.y_n,
        &mut trace.u_v,
    ] {
        v.clear();
        v.resize(n, 0.0);
    }
    for (k, t) in trace.t_s.iter_mut().enumerate() {
        *t = k as f64 * spec.dt_s;
    }
    reference.sample_into(spec.dt_s, &mut trace.r_n);
    trace.saturated_samples = 0;
    let pss = plant.to_state_space()?;
    match spec.mode {
        SimMode::Discrete { method, delay } => {
            let dtf = ctl.discretize(spec.dt_s, method)?;
            check_sampled_loop(plant, ctl, &dtf, delay, spec.dt_s)?;
            let lim = spec.u_max_v.unwrap_or(f64::INFINITY);
            let rt = dtf.realize(-lim, lim)?;
            // Plant in delta form, x += T (A_δ x + B_δ u): the exact ZOH without rounding near
            // z = 1.
            let (ad, bd) = delta_matrices(&pss.a, &pss.b, spec.dt_s);
            let loop_ = SampledLoop {
                rt: &rt,
                delay,
                sigma_d_v: spec.sigma_d_v,
                sigma_n_n: spec.sigma_n_n,
            };
            let np = pss.order();
            let run = match np {
                0..=3 => SampledLoop::run::<3>,
                4 => SampledLoop::run::<4>,
                5 | 6 => SampledLoop::run::<6>,
                7 | 8 => SampledLoop::run::<8>,
                9..=MAX_PLANT_ORDER => SampledLoop::run::<MAX_PLANT_ORDER>,
                _ => {
                    return Err(ControlError::InvalidSimulation(format!(
                        "the plant has order {np}; the simulation takes at most \
                         {MAX_PLANT_ORDER}"
                    )))
                }
            };
            run(
                &loop_,
                &(ad * spec.dt_s),
                &(bd * spec.dt_s),
                &pss.c,
                &mut rng,
                trace,
            );
        }
        SimMode::Continuous => {
            if spec.u_max_v.is_some() {
                return Err(ControlError::InvalidSimulation(
                    "the continuous mode is the exact linear loop: it has no saturation (drop \
                     --u-max or use a discrete mode)"
                        .into(),
                ));
            }
            let css = ctl.state_space();
            let (np, nc) = (pss.order(), css.order());
            let nx = np + nc;
            // inputs [r, d, n]
            let (ap, bp, cp) = (&pss.a, &pss.b, &pss.c);
            let (ac, bc, cc, dc) = (&css.a, &css.b, &css.c, &css.d);
            let (dr, dy) = (dc[(0, 0)], dc[(0, 1)]);
            let mut a = DMatrix::<f64>::zeros(nx, nx);
            let mut b = DMatrix::<f64>::zeros(nx, 3);
            // xp' = (Ap + Bp Dy Cp) xp + Bp Cc xc + Bp Dr r + Bp d + Bp Dy n
            a.view_mut((0, 0), (np, np)).copy_from(&(ap + bp * cp * dy));
            a.view_mut((0, np), (np, nc)).copy_from(&(bp * cc));
            b.view_mut((0, 0), (np, 1)).copy_from(&(bp * dr));
            b.view_mut((0, 1), (np, 1)).copy_from(bp);
            b.view_mut((0, 2), (np, 1)).copy_from(&(bp * dy));
            // xc' = Bc_y Cp xp + Ac xc + Bc_r r + Bc_y n
            let bcy = bc.column(1).into_owned();
            let bcr = bc.column(0).into_owned();
            a.view_mut((np, 0), (nc, np)).copy_from(&(&bcy * cp));
            a.view_mut((np, np), (nc, nc)).copy_from(ac);
            b.view_mut((np, 0), (nc, 1)).copy_from(&bcr);
            b.view_mut((np, 2), (nc, 1)).copy_from(&bcy);
            let (phi, gamma) = zoh_matrices(&a, &b, spec.dt_s);
            let mut x = DVector::<f64>::zeros(nx);
            for k in 0..n {
                let r = trace.r_n[k];
                let (d, nz) = (
                    spec.sigma_d_v * rng.gaussian(),
                    spec.sigma_n_n * rng.gaussian(),
                );
                let y = (cp * x.rows(0, np))[(0, 0)];
                let u = (cc * x.rows(np, nc))[(0, 0)] + dr * r + dy * (y + nz);
                let w = DVector::from_vec(vec![r, d, nz]);
                x = &phi * &x + &gamma * w;
                trace.y_n[k] = y;
                trace.u_v[k] = u;
            }
        }
    }
    Ok(())
}

/// Largest plant order [`simulate`] takes.
pub const MAX_PLANT_ORDER: usize = 16;

/// The discrete loop's settings, for [`SampledLoop::run`].
struct SampledLoop<'a> {
    rt: &'a crate::controller::DiscreteController,
    delay: bool,
    sigma_d_v: f64,
    sigma_n_n: f64,
}

impl SampledLoop<'_> {
    /// Runs the sampled loop over `trace` (its columns sized, `t_s` and `r_n` filled), the
    /// plant given by its delta-form matrices `T A_δ` (`at`), `T B_δ` (`bt`) and `C` (`c`),
    /// of order `np`, and compiled for order `N >= np` (the states beyond `np` are zero and stay zero, so the
    /// padding changes no result). This loop is the hot path of every simulation: fixed-size
    /// arrays, and the next output computed straight from the current state and command,
    /// `y[k+1] = (C + C T A_δ) x[k] + C T B_δ w[k]`, so the chain from one controller step to
    /// the next is one multiply-add; the state update runs beside it.
    fn run<const N: usize>(
        &self,
        at: &DMatrix<f64>,
        bt: &DMatrix<f64>,
        c: &DMatrix<f64>,
        rng: &mut Rng,
        trace: &mut SimTrace,
    ) {
        let np = at.nrows();
        let (mut a, mut b, mut cy) = ([[0.0; N]; N], [0.0; N], [0.0; N]);
        for (i, row) in a.iter_mut().enumerate().take(np) {
            b[i] = bt[(i, 0)];
            for (j, aij) in row.iter_mut().enumerate().take(np) {
                *aij = at[(i, j)];
            }
        }
        let cb = (c * bt)[(0, 0)];
        // C + C T A_δ
        let c_next = c + c * at;
        for (j, cyj) in cy.iter_mut().enumerate().take(np) {
            *cyj = c_next[(0, j)];
        }
        let mut x = [0.0; N];
        let mut st = ControllerState::default();
        let mut u_prev = 0.0;
        let noisy = self.sigma_d_v > 0.0 || self.sigma_n_n > 0.0;
        let mut y = 0.0; // C x[0], x[0] = 0
        let mut saturated = 0;
        for ((&r, y_out), u_out) in trace
            .r_n
            .iter()
            .zip(trace.y_n.iter_mut())
            .zip(trace.u_v.iter_mut())
        {
            // Both streams are drawn whenever either is on, so each depends only on the seed.
            let (d, nz) = if noisy {
                (
                    self.sigma_d_v * rng.gaussian(),
                    self.sigma_n_n * rng.gaussian(),
                )
            } else {
                (0.0, 0.0)
            };
            let out = self.rt.step(&mut st, r, y + nz);
            saturated += usize::from(out.saturated);
            let applied = if self.delay {
                std::mem::replace(&mut u_prev, out.u)
            } else {
                out.u
            };
            let w = applied + d;
            let mut y_next = cb * w;
            for j in 0..N {
                y_next += cy[j] * x[j];
            }
            let mut dx = [0.0; N];
            for i in 0..N {
                dx[i] = b[i] * w;
                for j in 0..N {
                    dx[i] += a[i][j] * x[j];
                }
            }
            for i in 0..N {
                x[i] += dx[i];
            }
            *y_out = y;
            *u_out = out.u;
            y = y_next;
        }
        trace.saturated_samples = saturated;
    }
}

/// Errors unless the sampled loop is stable; blames the sample time when the continuous loop
/// is stable and only the sampled one is not.
fn check_sampled_loop(
    plant: &TransferFunction,
    ctl: &LinearController,
    dtf: &crate::controller::DiscreteTf,
    delay: bool,
    dt_s: f64,
) -> Result<()> {
    if crate::analysis::discrete_loop_is_stable(plant, dtf, delay)? == Some(true) {
        return Ok(());
    }
    let deltas = crate::analysis::analyze_discrete_poles(plant, dtf, delay)?;
    if let Some(bad) = deltas.iter().copied().find(|&d| !delta_is_stable(d, dt_s)) {
        let worst = z_of_delta(bad, dt_s);
        {
            let chi = &(&plant.den * &ctl.den) - &(&plant.num * &ctl.num_y);
            let cont_stable = chi.roots()?.iter().all(|p| p.re < 0.0);
            if cont_stable {
                return Err(ControlError::SampleTimeTooLarge {
                    dt_s,
                    reason: format!(
                        "the continuous loop is stable but the sampled loop has a pole at |z| = \
                         {:.6} >= 1",
                        worst.norm()
                    ),
                });
            }
            return Err(ControlError::UnstableClosedLoop {
                re: worst.re,
                im: worst.im,
            });
        }
    }
    Ok(())
}

/// Exact step response of a proper continuous transfer function, sampled every `dt_s` for
/// `duration_s` (the matrix exponential, no integration error).
pub fn step_response(
    tf: &TransferFunction,
    amplitude: f64,
    dt_s: f64,
    duration_s: f64,
) -> Result<(Vec<f64>, Vec<f64>)> {
    positive("dt_s", dt_s)?;
    positive("duration_s", duration_s)?;
    let ss = tf.to_state_space()?.zoh(dt_s)?;
    let n = (duration_s / dt_s).round() as usize + 1;
    let m = ss.order();
    // Plain row-major copies: this loop runs ~1e5 times per call in `tune`.
    let a: Vec<f64> = (0..m * m).map(|k| ss.a[(k / m, k % m)]).collect();
    let b: Vec<f64> = (0..m).map(|i| ss.b[(i, 0)] * amplitude).collect();
    let c: Vec<f64> = (0..m).map(|i| ss.c[(0, i)]).collect();
    let d = ss.d[(0, 0)] * amplitude;
    let mut x = vec![0.0; m];
    let mut xn = vec![0.0; m];
    let (mut t, mut y) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for k in 0..n {
        t.push(k as f64 * dt_s);
        y.push(c.iter().zip(&x).map(|(ci, xi)| ci * xi).sum::<f64>() + d);
        for i in 0..m {
            xn[i] = b[i] + (0..m).map(|j| a[i * m + j] * x[j]).sum::<f64>();
        }
        std::mem::swap(&mut x, &mut xn);
    }
    Ok((t, y))
}

/// `num/den` as a continuous transfer function (helper for analytic maps).
pub fn tf(num: Poly, den: Poly) -> Result<TransferFunction> {
    TransferFunction::continuous(num, den)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::step_metrics;
    use crate::pid::PidParams;
    use crate::plant::SeaParams;
    use crate::twodof::{design, Weights};

    fn plant() -> TransferFunction {
        SeaParams::default().plant().expect("plant")
    }

    fn step10() -> Reference {
        Reference::Step {
            initial: 0.0,
            final_value: 10.0,
            at_s: 0.0,
        }
    }

    #[test]
    fn continuous_simulation_matches_the_analytic_tracking_map() {
        let d = design(&plant(), Weights::new(0.5, 1.0, 0.5).expect("w")).expect("design");
        let spec = SimSpec {
            mode: SimMode::Continuous,
            duration_s: 1.0,
            ..SimSpec::default()
        };
        let tr = simulate(&plant(), &d.controller().expect("ctl"), &step10(), &spec).expect("sim");
        let (_, want) = step_response(&d.tracking_tf(), 10.0, spec.dt_s, 1.0).expect("step");
        for (a, b) in tr.y_n.iter().zip(&want) {
            assert!((a - b).abs() < 1e-6, "{a} vs {b}");
        }
    }

    #[test]
    fn fine_discrete_converges_to_continuous() {
        let d = design(&plant(), Weights::new(0.3, 0.53, 0.17).expect("w")).expect("design");
        let ctl = d.controller().expect("ctl");
        let base = SimSpec {
            duration_s: 0.5,
            dt_s: 1e-5,
            ..SimSpec::default()
        };
        let cont = simulate(
            &plant(),
            &ctl,
            &step10(),
            &SimSpec {
                mode: SimMode::Continuous,
                ..base
            },
        )
        .expect("c");
        for method in [Discretization::TUSTIN, Discretization::Zoh] {
            let disc = simulate(
                &plant(),
                &ctl,
                &step10(),
                &SimSpec {
                    mode: SimMode::Discrete {
                        method,
                        delay: false,
                    },
                    ..base
                },
            )
            .expect("d");
            let err = cont
                .y_n
                .iter()
                .zip(&disc.y_n)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            // ZOH of the controller is a first-order approximation in dt (Tustin second order)
            assert!(err < 0.02, "{method:?}: max difference {err} N");
        }
        // and the difference shrinks with dt (Tustin)
        let coarse = simulate(
            &plant(),
            &ctl,
            &step10(),
            &SimSpec {
                dt_s: 1e-3,
                mode: SimMode::Continuous,
                ..base
            },
        )
        .expect("c");
        let coarse_d =
            simulate(&plant(), &ctl, &step10(), &SimSpec { dt_s: 1e-3, ..base }).expect("d");
        let fine_d = simulate(&plant(), &ctl, &step10(), &base).expect("d");
        let e_coarse = coarse
            .y_n
            .iter()
            .zip(&coarse_d.y_n)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        let e_fine = cont
            .y_n
            .iter()
            .zip(&fine_d.y_n)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(e_fine < e_coarse / 10.0, "{e_fine} vs {e_coarse}");
    }

    #[test]
    fn anti_windup_keeps_a_saturated_2dof_well_behaved() {
        // The paper's Group A weights ask for u(0+) = 10 N / rho = 110 V on a 10 N step.
        let d = design(&plant(), Weights::new(0.091, 0.53, 0.1715).expect("w")).expect("design");
        let ctl = d.controller().expect("ctl");
        let spec = SimSpec {
            u_max_v: Some(10.0),
            duration_s: 3.0,
            ..SimSpec::default()
        };
        let step = Reference::Step {
            initial: 0.0,
            final_value: 100.0,
            at_s: 0.0,
        };
        let aw = simulate(&plant(), &ctl, &step, &spec).expect("aw");
        let naive_ctl = LinearController {
            anti_windup: None,
            ..ctl.clone()
        };
        let naive = simulate(&plant(), &naive_ctl, &step, &spec).expect("naive");
        assert!(aw.saturated_samples > 0);
        assert!(aw.u_v.iter().all(|u| u.abs() <= 10.0));
        let m_aw = step_metrics(&aw.t_s, &aw.y_n, 0.0, 0.0, 100.0).expect("m");
        let m_naive = step_metrics(&naive.t_s, &naive.y_n, 0.0, 0.0, 100.0).expect("m");
        // With anti-windup: settles within half a second and stays settled (no limit cycle),
        // with well under half the windup overshoot of the naive controller (measured: 31.7 %
        // against 95.2 %; the rest is the motor's own inertia at full speed, see DESIGN notes).
        let ts = m_aw.settling_time_2pct_s.expect("settles");
        assert!(ts < 0.6, "{m_aw:?}");
        assert!(aw.y_n[aw.y_n.len() - 1000..]
            .iter()
            .all(|y| (y - 100.0).abs() < 2.0));
        assert!(m_aw.steady_state_error_n.abs() < 0.05);
        assert!(
            m_naive.overshoot_pct > 2.0 * m_aw.overshoot_pct,
            "naive {m_naive:?} vs aw {m_aw:?}"
        );
    }

    #[test]
    fn noise_is_reproducible_and_changes_with_the_seed() {
        let pid = PidParams::parallel(0.08, 5e-6, 9.1e-3, 1000.0)
            .expect("pid")
            .controller()
            .expect("ctl");
        let spec = SimSpec {
            sigma_d_v: 0.5,
            sigma_n_n: 0.2,
            seed: 7,
            duration_s: 1.0,
            ..SimSpec::default()
        };
        let a = simulate(&plant(), &pid, &step10(), &spec).expect("a");
        let b = simulate(&plant(), &pid, &step10(), &spec).expect("b");
        let c = simulate(&plant(), &pid, &step10(), &SimSpec { seed: 8, ..spec }).expect("c");
        assert_eq!(a, b);
        assert_ne!(a.y_n, c.y_n);
    }

    #[test]
    fn bad_settings_are_errors() {
        let pid = PidParams::parallel(0.08, 5e-6, 9.1e-3, 1000.0)
            .expect("pid")
            .controller()
            .expect("ctl");
        let p = plant();
        let r = step10();
        for (spec, key) in [
            (
                SimSpec {
                    dt_s: 0.0,
                    ..SimSpec::default()
                },
                "dt_s",
            ),
            (
                SimSpec {
                    duration_s: f64::NAN,
                    ..SimSpec::default()
                },
                "duration_s",
            ),
            (
                SimSpec {
                    sigma_n_n: -1.0,
                    ..SimSpec::default()
                },
                "sigma_n",
            ),
            (
                SimSpec {
                    u_max_v: Some(0.0),
                    ..SimSpec::default()
                },
                "u_max",
            ),
        ] {
            let e = simulate(&p, &pid, &r, &spec).expect_err("bad");
            assert!(e.to_string().contains(key), "{e}");
        }
        // a sample time far too large for the loop
        let e = simulate(
            &p,
            &pid,
            &r,
            &SimSpec {
                dt_s: 0.02,
                ..SimSpec::default()
            },
        )
        .expect_err("dt");
        assert!(matches!(e, ControlError::SampleTimeTooLarge { .. }), "{e}");
        let e = simulate(
            &p,
            &pid,
            &r,
            &SimSpec {
                mode: SimMode::Continuous,
                u_max_v: Some(10.0),
                ..SimSpec::default()
            },
        );
        assert!(e.is_err());
    }
}
