//! Test profiles on the support setpoint: the paper's 0.5 Hz sine and 0-2 Hz chirp, run by the
//! supervisor around the support target while the patient is supported.
//!
//! `p(t) = A · w(t) · sin φ(t)` for `0 <= t <= D`, zero outside, where `φ = 2π f t` (sine) or
//! `φ = 2π (f0 t + (f1 - f0) t² / (2 D))` (linear chirp, instantaneous frequency f0 → f1), and
//! `w` is a raised-cosine taper over `taper_s` at both ends, so the setpoint leaves and rejoins
//! the target with zero rate. A profile is accepted only if its peak rate and acceleration
//! (scanned on a fine grid) stay inside the supervisor's `rate` and `accel_n_per_s2` limits:
//! the limits are honoured by construction, nothing is clipped on the way. Pure.

use std::f64::consts::PI;

/// The waveform.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// Constant frequency, Hz.
    Sine {
        /// Frequency, Hz.
        hz: f64,
    },
    /// Linear sweep over the profile's duration.
    Chirp {
        /// Start frequency, Hz.
        f0_hz: f64,
        /// End frequency, Hz.
        f1_hz: f64,
    },
}

/// A setpoint profile around the support target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Profile {
    /// Waveform.
    pub shape: Shape,
    /// Amplitude, N.
    pub amplitude_n: f64,
    /// Length, s.
    pub duration_s: f64,
    /// Fade-in and fade-out time, s (0 = none).
    pub taper_s: f64,
}

/// Largest profile frequency accepted, Hz (well below any loop's Nyquist rate; the paper's
/// tests end at 2 Hz).
pub const MAX_PROFILE_HZ: f64 = 20.0;
/// Longest profile, s.
pub const MAX_PROFILE_S: f64 = 600.0;

impl Profile {
    /// Checks the numbers themselves (limits that depend on the session are checked by
    /// [`Profile::check_limits`]); the error names the field.
    pub fn new(
        shape: Shape,
        amplitude_n: f64,
        duration_s: f64,
        taper_s: f64,
    ) -> Result<Self, String> {
        let freq_ok = |name: &str, f: f64| {
            if (0.0..=MAX_PROFILE_HZ).contains(&f) {
                Ok(())
            } else {
                Err(format!(
                    "{name} = {f} Hz must be in 0..={MAX_PROFILE_HZ} Hz"
                ))
            }
        };
        match shape {
            Shape::Sine { hz } => {
                freq_ok("frequency_hz", hz)?;
                if hz <= 0.0 {
                    return Err(format!("frequency_hz = {hz} Hz must be > 0"));
                }
            }
            Shape::Chirp { f0_hz, f1_hz } => {
                freq_ok("f0_hz", f0_hz)?;
                freq_ok("f1_hz", f1_hz)?;
            }
        }
        if !(amplitude_n > 0.0) {
            return Err(format!("amplitude_n = {amplitude_n} N must be > 0"));
        }
        if !(duration_s > 0.0 && duration_s <= MAX_PROFILE_S) {
            return Err(format!(
                "duration_s = {duration_s} s must be in (0, {MAX_PROFILE_S}] s"
            ));
        }
        if !(taper_s >= 0.0 && 2.0 * taper_s <= duration_s) {
            return Err(format!(
                "taper_s = {taper_s} s must be >= 0 and at most half of duration_s = {duration_s} s"
            ));
        }
        Ok(Profile {
            shape,
            amplitude_n,
            duration_s,
            taper_s,
        })
    }

    fn phase(&self, t: f64) -> f64 {
        match self.shape {
            Shape::Sine { hz } => 2.0 * PI * hz * t,
            Shape::Chirp { f0_hz, f1_hz } => {
                2.0 * PI * (f0_hz * t + (f1_hz - f0_hz) * t * t / (2.0 * self.duration_s))
            }
        }
    }

    fn taper(&self, t: f64) -> f64 {
        let w = self.taper_s;
        if w <= 0.0 {
            return 1.0;
        }
        let edge = t.min(self.duration_s - t);
        if edge >= w {
            1.0
        } else {
            0.5 * (1.0 - (PI * edge / w).cos())
        }
    }

    /// Offset from the support target at profile time `t`, N (0 outside the profile).
    pub fn value(&self, t: f64) -> f64 {
        if !(0.0..=self.duration_s).contains(&t) {
            return 0.0;
        }
        self.amplitude_n * self.taper(t) * self.phase(t).sin()
    }

    /// Peak |rate| (N/s) and |acceleration| (N/s²) by central differences on a grid of
    /// `steps` points (the tests check it against the analytic `A ω` and `A ω²`).
    pub fn peaks(&self, steps: usize) -> (f64, f64) {
        let n = steps.max(16);
        let h = self.duration_s / n as f64;
        let (mut rate, mut accel) = (0.0f64, 0.0f64);
        for k in 1..n {
            let t = k as f64 * h;
            let (a, b, c) = (self.value(t - h), self.value(t), self.value(t + h));
            rate = rate.max(((c - a) / (2.0 * h)).abs());
            accel = accel.max(((c - 2.0 * b + a) / (h * h)).abs());
        }
        (rate, accel)
    }

    /// Grid used for [`Profile::check_limits`]: 200 points per cycle of the highest frequency,
    /// at least 2,000 and at most 200,000 points (a check stays in the millisecond range).
    fn grid(&self) -> usize {
        let f_max = match self.shape {
            Shape::Sine { hz } => hz,
            Shape::Chirp { f0_hz, f1_hz } => f0_hz.max(f1_hz),
        };
        let per_cycle = (self.duration_s * f_max.max(0.1) * 200.0).ceil() as usize;
        per_cycle.clamp(2_000, 200_000)
    }

    /// Rejects a profile whose rate or acceleration would exceed the session's limits; the
    /// message names the limit and the amplitude that would fit.
    pub fn check_limits(&self, max_rate: f64, max_accel: f64) -> Result<(), String> {
        // The end is checked like the middle: a profile that ends away from the target would
        // step back to it (it starts at phase 0, on the target, by construction).
        let end = self.value(self.duration_s);
        if end.abs() > 1e-6 * self.amplitude_n.max(1.0) {
            return Err(format!(
                "profile ends {end:.2} N away from the target: it would step back at its end; \
                 choose a duration_s that ends on a zero crossing or a taper_s > 0"
            ));
        }
        let (rate, accel) = self.peaks(self.grid());
        if rate > max_rate {
            return Err(format!(
                "profile peak rate {rate:.1} N/s exceeds the setpoint rate {max_rate} N/s \
                 (set_ramp, at most max_rate_n_per_s); amplitude_n <= {:.2} N fits",
                self.amplitude_n * max_rate / rate
            ));
        }
        if accel > max_accel {
            return Err(format!(
                "profile peak acceleration {accel:.1} N/s^2 exceeds accel_n_per_s2 = \
                 {max_accel} N/s^2; amplitude_n <= {:.2} N fits",
                self.amplitude_n * max_accel / accel
            ));
        }
        Ok(())
    }

    /// Rate of the profile at `t`, N/s (central difference), for handing over to the shaper.
    pub fn rate(&self, t: f64) -> f64 {
        let h = 1e-5;
        (self.value(t + h) - self.value(t - h)) / (2.0 * h)
    }

    /// Short description for status and events.
    pub fn describe(&self) -> String {
        match self.shape {
            Shape::Sine { hz } => format!(
                "sine {hz} Hz, ±{:.2} N, {} s",
                self.amplitude_n, self.duration_s
            ),
            Shape::Chirp { f0_hz, f1_hz } => format!(
                "chirp {f0_hz}-{f1_hz} Hz, ±{:.2} N, {} s",
                self.amplitude_n, self.duration_s
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn untapered_sine_peaks_are_a_omega_and_a_omega_squared() {
        let p = Profile::new(Shape::Sine { hz: 0.5 }, 20.0, 10.0, 0.0).expect("valid");
        let (r, a) = p.peaks(100_000);
        let w = 2.0 * PI * 0.5;
        assert!((r - 20.0 * w).abs() < 1e-3 * 20.0 * w, "{r}");
        assert!((a - 20.0 * w * w).abs() < 1e-3 * 20.0 * w * w, "{a}");
        // By hand: quarter period 0.5 s is the peak of sin(π t).
        assert!((p.value(0.5) - 20.0).abs() < 1e-12);
        assert_eq!(p.value(-0.1), 0.0);
        assert_eq!(p.value(10.1), 0.0);
    }

    #[test]
    fn chirp_frequency_sweeps_linearly() {
        let p = Profile::new(
            Shape::Chirp {
                f0_hz: 0.0,
                f1_hz: 2.0,
            },
            2.0,
            10.0,
            0.0,
        )
        .expect("ok");
        // φ(T) = 2π (0 + 2 · 10 / 2) = 20π: ends at a zero; φ(5) = 2π · 2.5 = 5π.
        assert!(p.value(10.0).abs() < 1e-9);
        assert!(p.value(5.0).abs() < 1e-9);
        // Peak acceleration near the end ≈ A (2π f1)² = 2 · 158 = 316 N/s².
        let (_, a) = p.peaks(200_000);
        assert!((a - 2.0 * (4.0 * PI).powi(2)).abs() < 0.03 * a, "{a}");
    }

    #[test]
    fn taper_starts_and_ends_at_rest() {
        let p = Profile::new(Shape::Sine { hz: 0.5 }, 20.0, 10.0, 1.0).expect("valid");
        let h = 1e-4;
        for t in [0.0, 10.0] {
            assert!(p.value(t).abs() < 1e-12);
        }
        assert!(
            ((p.value(h) - p.value(0.0)) / h).abs() < 0.01,
            "zero rate at the start"
        );
        assert!(
            ((p.value(10.0) - p.value(10.0 - h)) / h).abs() < 0.01,
            "zero rate at the end"
        );
        // The taper never raises the peak rate much above A ω (it only fades in).
        let (r, _) = p.peaks(100_000);
        assert!(r <= 20.0 * PI * 1.05, "{r}");
    }

    #[test]
    fn limits_are_named_with_the_amplitude_that_fits() {
        let p = Profile::new(
            Shape::Chirp {
                f0_hz: 0.0,
                f1_hz: 2.0,
            },
            10.0,
            10.0,
            1.0,
        )
        .expect("ok");
        let e = p
            .check_limits(200.0, 400.0)
            .expect_err("10 N at 2 Hz is 1580 N/s²");
        assert!(e.contains("accel_n_per_s2 = 400"), "{e}");
        let e = Profile::new(Shape::Sine { hz: 0.5 }, 20.0, 10.0, 1.0)
            .expect("ok")
            .check_limits(50.0, 400.0)
            .expect_err("62.8 N/s > 50");
        assert!(e.contains("setpoint rate 50"), "{e}");
        assert!(Profile::new(Shape::Sine { hz: 0.5 }, 20.0, 10.0, 1.0)
            .expect("ok")
            .check_limits(200.0, 400.0)
            .is_ok());
    }

    #[test]
    fn bad_numbers_name_the_field() {
        for (r, field) in [
            (
                Profile::new(Shape::Sine { hz: 0.0 }, 1.0, 1.0, 0.0),
                "frequency_hz",
            ),
            (
                Profile::new(Shape::Sine { hz: 50.0 }, 1.0, 1.0, 0.0),
                "frequency_hz",
            ),
            (
                Profile::new(
                    Shape::Chirp {
                        f0_hz: -1.0,
                        f1_hz: 2.0,
                    },
                    1.0,
                    1.0,
                    0.0,
                ),
                "f0_hz",
            ),
            (
                Profile::new(Shape::Sine { hz: 1.0 }, -1.0, 1.0, 0.0),
                "amplitude_n",
            ),
            (
                Profile::new(Shape::Sine { hz: 1.0 }, 1.0, 0.0, 0.0),
                "duration_s",
            ),
            (
                Profile::new(Shape::Sine { hz: 1.0 }, 1.0, 1.0, 0.6),
                "taper_s",
            ),
            (
                Profile::new(Shape::Sine { hz: 1.0 }, f64::NAN, 1.0, 0.0),
                "amplitude_n",
            ),
        ] {
            let e = r.expect_err(field);
            assert!(e.contains(field), "{e}");
        }
    }

    #[test]
    fn a_profile_that_would_end_with_a_step_is_refused() {
        // 0.5 Hz for 2.5 s without a taper ends at sin(2.5 pi) = 1: a 2 N step back to the
        // target.
        let p = Profile::new(Shape::Sine { hz: 0.5 }, 2.0, 2.5, 0.0).expect("valid numbers");
        let e = p.check_limits(200.0, 400.0).expect_err("end step");
        assert!(
            e.contains("ends 2.00 N away") && e.contains("taper_s"),
            "{e}"
        );
        // Ending on a zero crossing (2 s) or with a taper, it is fine.
        let p = Profile::new(Shape::Sine { hz: 0.5 }, 2.0, 2.0, 0.0).expect("p");
        assert!(p.check_limits(200.0, 400.0).is_ok());
        let p = Profile::new(Shape::Sine { hz: 0.5 }, 2.0, 2.5, 0.5).expect("p");
        assert!(p.check_limits(200.0, 400.0).is_ok());
    }
}
