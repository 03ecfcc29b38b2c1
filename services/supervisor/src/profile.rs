//! Test profiles on the support setpoint: the paper's 0.5 Hz sine and 0-2 Hz chirp, run by the
//! supervisor around the support target while the patient is supported, and the multisine
//! excitation of an identification experiment (`bws ctl identify`).
//!
//! `p(t) = A · w(t) · sin φ(t)` for `0 <= t <= D`, zero outside, where `φ = 2π f t` (sine) or
//! `φ = 2π (f0 t + (f1 - f0) t² / (2 D))` (linear chirp, instantaneous frequency f0 → f1), and
//! `w` is a raised-cosine taper over `taper_s` at both ends, so the setpoint leaves and rejoins
//! the target with zero rate. A profile is accepted only if its peak rate and acceleration
//! (scanned on a fine grid) stay inside the supervisor's `rate` and `accel_n_per_s2` limits:
//! the limits are honoured by construction, nothing is clipped on the way.
//!
//! The multisine is `p(t) = a · w(t) · Σ_{k=1..K} cos(2π k f0 t + φ_k)` with `K = ⌊f1/f0⌋`
//! lines, Schroeder's phases `φ_k = -π k (k-1) / K` (a low crest factor: the peak is about
//! 1.5-2 times the RMS instead of √(2K) times with equal phases) and `a` chosen so that the
//! peak of the sum is the amplitude asked for. It is periodic with period `1/f0`, has equal
//! power at every multiple of `f0` up to `f1` and none elsewhere (persistently exciting of
//! order `2K`), and no mean, so the operating point stays where it was. It is an excitation:
//! small and fast, so its rate is held to the supervisor's largest rate
//! (`supervisor.max_rate_n_per_s`) and its amplitude to `supervisor.max_excitation_n`, while
//! the acceleration limit of therapist setpoints (`accel_n_per_s2`) does not apply to it. Pure.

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
    /// Identification excitation: equal lines at every multiple of `f0_hz` up to `f1_hz`.
    Multisine {
        /// Lowest line and line spacing, Hz (the period is `1/f0_hz`).
        f0_hz: f64,
        /// Highest line, Hz.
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
    /// Multisine only: amplitude of each line, N (`amplitude_n` is the peak of their sum).
    line_n: f64,
    /// Multisine only: peak rate of the untapered sum, N/s.
    line_rate_peak: f64,
}

/// Largest profile frequency accepted, Hz (well below any loop's Nyquist rate; the paper's
/// tests end at 2 Hz).
pub const MAX_PROFILE_HZ: f64 = 20.0;
/// Longest profile, s.
pub const MAX_PROFILE_S: f64 = 600.0;
/// Most lines of a multisine (`⌊f1/f0⌋`): 200 lines keep its peak search (one period, 64
/// points per cycle of the highest line) within a few milliseconds.
pub const MAX_MULTISINE_LINES: usize = 200;

/// Number of lines of a multisine from `f0_hz` to `f1_hz`.
fn lines(f0_hz: f64, f1_hz: f64) -> usize {
    (f1_hz / f0_hz + 1e-9).floor() as usize
}

/// Schroeder's phase of line `k` of `n`.
fn schroeder(k: usize, n: usize) -> f64 {
    -PI * (k * (k - 1)) as f64 / n as f64
}

/// Peak |value| and peak |rate| (1/s) of `Σ_{k=1..n} cos(2π k f0 t + φ_k)` over one period,
/// on 64 points per cycle of the highest line (phasors rotated point to point).
fn multisine_peaks(f0_hz: f64, n: usize) -> (f64, f64) {
    let m = 64 * n.max(32);
    let h = 1.0 / (f0_hz * m as f64);
    let mut z: Vec<(f64, f64)> = (1..=n)
        .map(|k| {
            let p = schroeder(k, n);
            (p.cos(), p.sin())
        })
        .collect();
    let rot: Vec<(f64, f64, f64)> = (1..=n)
        .map(|k| {
            let w = 2.0 * PI * k as f64 * f0_hz;
            ((w * h).cos(), (w * h).sin(), w)
        })
        .collect();
    let (mut peak, mut rate) = (0.0f64, 0.0f64);
    for _ in 0..m {
        let (mut v, mut d) = (0.0, 0.0);
        for (zk, &(c, s, w)) in z.iter_mut().zip(&rot) {
            v += zk.0;
            d -= w * zk.1;
            *zk = (zk.0 * c - zk.1 * s, zk.0 * s + zk.1 * c);
        }
        peak = peak.max(v.abs());
        rate = rate.max(d.abs());
    }
    (peak, rate)
}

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
            Shape::Multisine { f0_hz, f1_hz } => {
                freq_ok("f0_hz", f0_hz)?;
                freq_ok("f1_hz", f1_hz)?;
                if !(f0_hz > 0.0 && f1_hz >= f0_hz) {
                    return Err(format!(
                        "f0_hz = {f0_hz} Hz must be > 0 and at most f1_hz = {f1_hz} Hz"
                    ));
                }
                let n = lines(f0_hz, f1_hz);
                if n > MAX_MULTISINE_LINES {
                    return Err(format!(
                        "f1_hz / f0_hz = {n} lines: at most {MAX_MULTISINE_LINES} (raise f0_hz \
                         or lower f1_hz)"
                    ));
                }
                if duration_s < 1.0 / f0_hz {
                    return Err(format!(
                        "duration_s = {duration_s} s must cover at least one period 1/f0_hz = \
                         {} s",
                        1.0 / f0_hz
                    ));
                }
                if !(taper_s > 0.0) {
                    return Err(format!(
                        "taper_s = {taper_s} s must be > 0 for a multisine (it does not start \
                         at zero)"
                    ));
                }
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
        let (line_n, line_rate_peak) = match shape {
            Shape::Multisine { f0_hz, f1_hz } => {
                let (peak, rate) = multisine_peaks(f0_hz, lines(f0_hz, f1_hz));
                let a = amplitude_n / peak;
                (a, a * rate)
            }
            _ => (0.0, 0.0),
        };
        Ok(Profile {
            shape,
            amplitude_n,
            duration_s,
            taper_s,
            line_n,
            line_rate_peak,
        })
    }

    /// True for an identification excitation (a multisine): limits apply to it differently.
    pub fn is_excitation(&self) -> bool {
        matches!(self.shape, Shape::Multisine { .. })
    }

    /// The rate handed to the setpoint shaper when the profile ends at `t`, N/s. A sine or
    /// chirp hands its own, so the setpoint glides on; an excitation hands none: its rate (up
    /// to `max_rate_n_per_s`) would carry the shaper tens of newtons past the target before
    /// `accel_n_per_s2` stops it, while from rest the shaper is back at the target within the
    /// excitation's amplitude.
    pub fn handoff_rate(&self, t: f64) -> f64 {
        if self.is_excitation() {
            0.0
        } else {
            self.rate(t)
        }
    }

    /// The untapered waveform at `t`, N.
    fn wave(&self, t: f64) -> f64 {
        match self.shape {
            Shape::Sine { hz } => self.amplitude_n * (2.0 * PI * hz * t).sin(),
            Shape::Chirp { f0_hz, f1_hz } => {
                self.amplitude_n
                    * (2.0 * PI * (f0_hz * t + (f1_hz - f0_hz) * t * t / (2.0 * self.duration_s)))
                        .sin()
            }
            Shape::Multisine { f0_hz, f1_hz } => {
                let n = lines(f0_hz, f1_hz);
                // The phase of each line is reduced modulo a period first, so that a long
                // experiment keeps full precision.
                let tp = t.rem_euclid(1.0 / f0_hz);
                (1..=n)
                    .map(|k| (2.0 * PI * k as f64 * f0_hz * tp + schroeder(k, n)).cos())
                    .sum::<f64>()
                    * self.line_n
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
        self.taper(t) * self.wave(t)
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
            Shape::Chirp { f0_hz, f1_hz } | Shape::Multisine { f0_hz, f1_hz } => f0_hz.max(f1_hz),
        };
        let per_cycle = (self.duration_s * f_max.max(0.1) * 200.0).ceil() as usize;
        per_cycle.clamp(2_000, 200_000)
    }

    /// Peak rate of an excitation, N/s: the untapered peak plus what the taper adds at most
    /// (`|w' p| <= π/(2 taper_s) · amplitude_n`), a bound instead of a scan of the whole run.
    pub fn excitation_rate_bound(&self) -> f64 {
        self.line_rate_peak + PI / (2.0 * self.taper_s) * self.amplitude_n
    }

    /// Rejects an excitation faster than `max_rate`, N/s; the message names the limit and the
    /// amplitude that would fit.
    pub fn check_excitation_rate(&self, max_rate: f64) -> Result<(), String> {
        let rate = self.excitation_rate_bound();
        if rate > max_rate {
            return Err(format!(
                "excitation peak rate {rate:.1} N/s exceeds max_rate_n_per_s = {max_rate} N/s; \
                 amplitude_n <= {:.2} N fits (or lower f1_hz)",
                (100.0 * self.amplitude_n * max_rate / rate).floor() / 100.0
            ));
        }
        Ok(())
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
            Shape::Multisine { f0_hz, f1_hz } => format!(
                "multisine {f0_hz}-{f1_hz} Hz ({} lines), ±{:.2} N peak, {} s",
                lines(f0_hz, f1_hz),
                self.amplitude_n,
                self.duration_s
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

    fn multisine(amplitude: f64, f0: f64, f1: f64, duration: f64) -> Profile {
        Profile::new(
            Shape::Multisine {
                f0_hz: f0,
                f1_hz: f1,
            },
            amplitude,
            duration,
            1.0,
        )
        .expect("valid multisine")
    }

    #[test]
    fn a_multisine_has_equal_lines_at_the_multiples_of_f0_and_nothing_else() {
        // 0.5-10 Hz: 20 lines. One whole period (2 s) inside the untapered middle, sampled at
        // 1 kHz: the DFT bin of every line is the line's amplitude, every other bin is zero.
        let p = multisine(4.0, 0.5, 10.0, 8.0);
        let (n, t0) = (2000usize, 3.0);
        let x: Vec<f64> = (0..n).map(|i| p.value(t0 + i as f64 / 1000.0)).collect();
        let bin = |k: usize| {
            let (mut re, mut im) = (0.0, 0.0);
            for (i, v) in x.iter().enumerate() {
                let a = 2.0 * PI * (k * i) as f64 / n as f64;
                re += v * a.cos();
                im -= v * a.sin();
            }
            2.0 * (re * re + im * im).sqrt() / n as f64
        };
        let line = p.line_n;
        assert!(bin(0).abs() < 1e-9, "no mean");
        for k in 1..=20 {
            assert!(
                (bin(k) - line).abs() < 1e-9 * line.max(1.0),
                "line {k}: {}",
                bin(k)
            );
        }
        for k in [21, 22, 40, 100] {
            assert!(bin(k) < 1e-9, "bin {k}: {}", bin(k));
        }
        // Its peak is the amplitude asked for (scanned finer than the constructor did), and
        // Schroeder's phases keep the crest factor low: equal phases would peak at
        // sqrt(2 * 20) = 6.3 times the RMS.
        let peak = (0..200_000)
            .map(|i| p.value(t0 + i as f64 * 1e-5).abs())
            .fold(0.0, f64::max);
        assert!((peak - 4.0).abs() < 0.01 * 4.0, "peak {peak}");
        let rms = line * (20.0f64 / 2.0).sqrt();
        assert!(peak / rms < 2.2, "crest factor {}", peak / rms);
    }

    #[test]
    fn the_excitation_rate_bound_covers_the_scanned_rate_and_is_not_loose() {
        for (f0, f1, d) in [(0.5, 10.0, 6.0), (0.1, 8.0, 20.0), (1.0, 1.0, 3.0)] {
            let p = multisine(3.0, f0, f1, d);
            let (rate, _) = p.peaks(2_000_000);
            let bound = p.excitation_rate_bound();
            assert!(
                bound >= rate,
                "{f0}-{f1} Hz: bound {bound} < scanned {rate}"
            );
            assert!(
                bound <= 1.3 * rate,
                "{f0}-{f1} Hz: bound {bound} vs scanned {rate}"
            );
            // It starts and ends on the operating point, at rest.
            assert!(p.value(0.0).abs() < 1e-12 && p.value(d).abs() < 1e-12);
            assert!(p.check_limits(1e9, 1e12).is_ok());
        }
        let p = multisine(3.0, 0.1, 8.0, 20.0);
        let e = p.check_excitation_rate(50.0).expect_err("too fast");
        assert!(e.contains("max_rate_n_per_s = 50"), "{e}");
        // The amplitude it names fits.
        let fit: f64 = e
            .split("amplitude_n <= ")
            .nth(1)
            .and_then(|r| r.split(' ').next())
            .and_then(|v| v.parse().ok())
            .expect("amplitude in the message");
        assert!(multisine(fit, 0.1, 8.0, 20.0)
            .check_excitation_rate(50.0)
            .is_ok());
        // An excitation hands no rate to the shaper when it ends; a sine hands its own.
        assert_eq!(p.handoff_rate(5.03), 0.0);
        let sine = Profile::new(Shape::Sine { hz: 0.5 }, 20.0, 10.0, 1.0).expect("sine");
        assert!(sine.handoff_rate(5.0).abs() > 10.0);
    }

    #[test]
    fn bad_multisines_name_the_field() {
        let m = |f0: f64, f1: f64, d: f64, taper: f64| {
            Profile::new(
                Shape::Multisine {
                    f0_hz: f0,
                    f1_hz: f1,
                },
                2.0,
                d,
                taper,
            )
        };
        for (r, field) in [
            (m(0.0, 5.0, 10.0, 1.0), "f0_hz"),
            (m(2.0, 1.0, 10.0, 1.0), "f0_hz"),
            (m(0.1, 25.0, 10.0, 1.0), "f1_hz"),
            (m(0.01, 10.0, 200.0, 1.0), "lines"),
            (m(0.1, 10.0, 5.0, 1.0), "one period"),
            (m(0.5, 10.0, 10.0, 0.0), "taper_s"),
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
