//! Reference signals for simulations and the paper's tests.

use crate::error::{finite, non_negative, positive, Result};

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
