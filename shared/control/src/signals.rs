//! Reference signals for simulations and the paper's tests.

use crate::error::{finite, non_negative, positive, Result};

/// Samples between exact re-evaluations of the phasors in [`Reference::sample_into`].
pub const RESYNC: usize = 256;

/// Interleaved phasors in [`Reference::sample_into`] (divides [`RESYNC`]).
pub const LANES: usize = 4;

/// A phase in cycles, `base + freq (t - t_ref) + rate (t - t_ref)^2 / 2`.
#[derive(Clone, Copy, Debug)]
struct PhaseLaw {
    base: f64,
    t_ref: f64,
    freq: f64,
    rate: f64,
}

impl PhaseLaw {
    fn phase(&self, t: f64) -> f64 {
        let u = t - self.t_ref;
        self.base + self.freq * u + self.rate * u * u / 2.0
    }

    /// `phase(t + h) - phase(t)`, without the cancellation of the difference.
    fn advance(&self, t: f64, h: f64) -> f64 {
        let u = t - self.t_ref;
        self.freq * h + self.rate * h * (2.0 * u + h) / 2.0
    }
}

/// A reference force trajectory r(t), N.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Reference {
    /// `value` for all t.
    Constant {
        /// Force, N.
        value: f64,
    },
    /// `initial` before `at_s`, `final_value` from `at_s` on.
    Step {
        /// Force before the step, N.
        initial: f64,
        /// Force after the step, N.
        final_value: f64,
        /// Step instant, s.
        at_s: f64,
    },
    /// `offset + amplitude sin(2 pi f t)`.
    Sine {
        /// Mean force, N.
        offset: f64,
        /// Amplitude, N.
        amplitude: f64,
        /// Frequency, Hz.
        freq_hz: f64,
    },
    /// Linear chirp from `f0_hz` to `f1_hz` over `sweep_s`, then steady at `f1_hz`:
    /// `offset + amplitude sin(2 pi (f0 t + (f1 - f0) t^2 / (2 T)))`.
    Chirp {
        /// Mean force, N.
        offset: f64,
        /// Amplitude, N.
        amplitude: f64,
        /// Start frequency, Hz.
        f0_hz: f64,
        /// End frequency, Hz.
        f1_hz: f64,
        /// Sweep duration T, s.
        sweep_s: f64,
    },
}

impl Reference {
    /// Checks that every parameter is finite and in range.
    pub fn validate(&self) -> Result<()> {
        match *self {
            Reference::Constant { value } => {
                finite("value", value)?;
            }
            Reference::Step {
                initial,
                final_value,
                at_s,
            } => {
                finite("offset", initial)?;
                finite("amplitude", final_value - initial)?;
                non_negative("step_at_s", at_s)?;
            }
            Reference::Sine {
                offset,
                amplitude,
                freq_hz,
            } => {
                finite("offset", offset)?;
                finite("amplitude", amplitude)?;
                positive("freq_hz", freq_hz)?;
            }
            Reference::Chirp {
                offset,
                amplitude,
                f0_hz,
                f1_hz,
                sweep_s,
            } => {
                finite("offset", offset)?;
                finite("amplitude", amplitude)?;
                non_negative("f0_hz", f0_hz)?;
                non_negative("f1_hz", f1_hz)?;
                positive("sweep_s", sweep_s)?;
            }
        }
        Ok(())
    }

    /// r(t).
    pub fn value(&self, t: f64) -> f64 {
        use std::f64::consts::TAU;
        match *self {
            Reference::Constant { value } => value,
            Reference::Step {
                initial,
                final_value,
                at_s,
            } => {
                if t >= at_s {
                    final_value
                } else {
                    initial
                }
            }
            Reference::Sine {
                offset,
                amplitude,
                freq_hz,
            } => offset + amplitude * (TAU * freq_hz * t).sin(),
            Reference::Chirp {
                offset,
                amplitude,
                f0_hz,
                f1_hz,
                sweep_s,
            } => {
                let phase = if t <= sweep_s {
                    f0_hz * t + (f1_hz - f0_hz) * t * t / (2.0 * sweep_s)
                } else {
                    f0_hz * sweep_s + (f1_hz - f0_hz) * sweep_s / 2.0 + f1_hz * (t - sweep_s)
                };
                offset + amplitude * (TAU * phase).sin()
            }
        }
    }

    /// Fills `out[k]` with `r(k dt)`, as [`Reference::value`] gives it to within a few
    /// units in the last place of the amplitude, at a fraction of its cost: a simulation
    /// reads the reference from here instead of calling `sin` once per sample.
    ///
    /// Sines and chirps advance unit phasors by a complex rotation: [`LANES`] interleaved
    /// phasors, each taking every `LANES`-th sample, so their multiplications overlap (for
    /// the chirp each rotation itself turns by a constant angle per advance, as the phase is
    /// quadratic in `k`). Every [`RESYNC`] samples phasors and rotations are recomputed
    /// exactly from `value`'s phase, so rounding cannot accumulate over long records. A block
    /// that contains the chirp's end of sweep is evaluated sample by sample.
    pub fn sample_into(&self, dt_s: f64, out: &mut [f64]) {
        use std::f64::consts::TAU;
        let (offset, amplitude) = match *self {
            Reference::Constant { .. } | Reference::Step { .. } => {
                for (k, r) in out.iter_mut().enumerate() {
                    *r = self.value(k as f64 * dt_s);
                }
                return;
            }
            Reference::Sine {
                offset, amplitude, ..
            }
            | Reference::Chirp {
                offset, amplitude, ..
            } => (offset, amplitude),
        };
        let lane_dt = LANES as f64 * dt_s;
        for (block, chunk) in out.chunks_mut(RESYNC).enumerate() {
            let k0 = block * RESYNC;
            let law = self.phase_law(k0 as f64 * dt_s, (k0 + chunk.len() - 1) as f64 * dt_s);
            let Some(law) = law.filter(|_| chunk.len() == RESYNC) else {
                for (j, r) in chunk.iter_mut().enumerate() {
                    *r = self.value((k0 + j) as f64 * dt_s);
                }
                continue;
            };
            let mut phasor = [(0.0, 0.0); LANES];
            let mut rotation = [(0.0, 0.0); LANES];
            for j in 0..LANES {
                let t = (k0 + j) as f64 * dt_s;
                phasor[j] = (TAU * law.phase(t)).sin_cos();
                rotation[j] = (TAU * law.advance(t, lane_dt)).sin_cos();
            }
            let (ts, tc) = (TAU * law.rate * lane_dt * lane_dt).sin_cos();
            for group in chunk.chunks_exact_mut(LANES) {
                for j in 0..LANES {
                    let ((s, c), (rs, rc)) = (phasor[j], rotation[j]);
                    group[j] = offset + amplitude * s;
                    phasor[j] = (s * rc + c * rs, c * rc - s * rs);
                    rotation[j] = (rs * tc + rc * ts, rc * tc - rs * ts);
                }
            }
        }
    }

    /// The phase of a sine or chirp over `t0..=t1` as one quadratic law; `None` where one
    /// law does not cover the interval (the chirp's end of sweep inside it).
    fn phase_law(&self, t0: f64, t1: f64) -> Option<PhaseLaw> {
        match *self {
            Reference::Sine { freq_hz, .. } => Some(PhaseLaw {
                base: 0.0,
                t_ref: 0.0,
                freq: freq_hz,
                rate: 0.0,
            }),
            Reference::Chirp {
                f0_hz,
                f1_hz,
                sweep_s,
                ..
            } => {
                if t1 <= sweep_s {
                    Some(PhaseLaw {
                        base: 0.0,
                        t_ref: 0.0,
                        freq: f0_hz,
                        rate: (f1_hz - f0_hz) / sweep_s,
                    })
                } else if t0 > sweep_s {
                    Some(PhaseLaw {
                        base: f0_hz * sweep_s + (f1_hz - f0_hz) * sweep_s / 2.0,
                        t_ref: sweep_s,
                        freq: f1_hz,
                        rate: 0.0,
                    })
                } else {
                    None
                }
            }
            Reference::Constant { .. } | Reference::Step { .. } => None,
        }
    }

    /// `(t0, r0, r1)` when the signal is a step, for step-response metrics.
    pub fn step_change(&self) -> Option<(f64, f64, f64)> {
        match *self {
            Reference::Step {
                initial,
                final_value,
                at_s,
            } if final_value != initial => Some((at_s, initial, final_value)),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chirp_frequency_sweeps_linearly() {
        let c = Reference::Chirp {
            offset: 0.0,
            amplitude: 1.0,
            f0_hz: 0.0,
            f1_hz: 2.0,
            sweep_s: 10.0,
        };
        // instantaneous frequency f0 + (f1 - f0) t / T: zero crossings of sin(2 pi * t^2/10)
        // at t = sqrt(5 k): the first after zero is at sqrt(5).
        assert!(c.value(5.0_f64.sqrt()).abs() < 1e-12);
        assert!(c.value(1.0) > 0.0);
        // phase continues at f1 after the sweep: phase(10) = 10, so r(10 + 1/8) = sin(2 pi 10.25) = 1
        assert!((c.value(10.125) - 1.0).abs() < 1e-9);
        assert!(c.validate().is_ok());
        let bad = Reference::Sine {
            offset: 0.0,
            amplitude: 1.0,
            freq_hz: -1.0,
        };
        assert!(bad
            .validate()
            .expect_err("neg")
            .to_string()
            .contains("freq_hz"));
    }

    #[test]
    fn sampled_references_equal_value_at_every_sample() {
        let refs = [
            Reference::Constant { value: 3.0 },
            Reference::Step {
                initial: 1.0,
                final_value: 11.0,
                at_s: 0.5005,
            },
            Reference::Sine {
                offset: 200.0,
                amplitude: 30.0,
                freq_hz: 1.7,
            },
            // the end of the sweep falls inside a block, and the record runs past it
            Reference::Chirp {
                offset: 100.0,
                amplitude: 10.0,
                f0_hz: 0.3,
                f1_hz: 25.0,
                sweep_s: 3.3333,
            },
            Reference::Chirp {
                offset: 0.0,
                amplitude: 10.0,
                f0_hz: 8.0,
                f1_hz: 0.5,
                sweep_s: 2.0,
            },
        ];
        for (dt, n) in [(1e-3, 10_001), (1e-4, 70_001), (0.0137, 999)] {
            for r in refs {
                let mut out = vec![f64::NAN; n];
                r.sample_into(dt, &mut out);
                let amp = match r {
                    Reference::Sine { amplitude, .. } | Reference::Chirp { amplitude, .. } => {
                        amplitude
                    }
                    _ => 1.0,
                };
                for (k, got) in out.iter().enumerate() {
                    let want = r.value(k as f64 * dt);
                    // phases reach ~1e3 cycles: value's own sin argument carries ~1e-13
                    assert!(
                        (got - want).abs() <= 1e-11 * amp,
                        "{r:?} dt {dt} k {k}: {got} vs {want}"
                    );
                }
            }
        }
    }

    #[test]
    fn step_values() {
        let s = Reference::Step {
            initial: 1.0,
            final_value: 11.0,
            at_s: 0.5,
        };
        assert_eq!(s.value(0.49), 1.0);
        assert_eq!(s.value(0.5), 11.0);
        assert_eq!(s.step_change(), Some((0.5, 1.0, 11.0)));
        assert_eq!(Reference::Constant { value: 3.0 }.step_change(), None);
    }
}
