//! The PID baseline: `C(s) = Kp + Ki/s + Kd N s/(s + N)` (parallel form) or
//! `Kp (1 + 1/(Ti s) + Td s/(1 + Td s/N'))` (ideal form, converted to parallel).
//!
//! The PID is expressed as a [`LinearController`] on the error (`num_r = -num_y`) with
//! denominator `s (s + N)`, so it is discretized, analysed and run by exactly the same code
//! as the 2-DOF controller. Its anti-windup polynomial `(s + 1/Tt)(s + N)` is the observer
//! form of classical back-calculation with tracking time `Tt` (default `sqrt(Ti Td)`, the
//! rule of Åström and Hägglund, or `Ti` without derivative action).

use crate::controller::LinearController;
use crate::error::{non_negative, positive, ControlError, Result};
use crate::poly::Poly;

/// Parallel-form PID gains.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PidParams {
    /// Proportional gain, V/N.
    pub kp: f64,
    /// Integral gain, V/(N s).
    pub ki: f64,
    /// Derivative gain, V s/N.
    pub kd: f64,
    /// Derivative filter bandwidth N, rad/s.
    pub n_rad_s: f64,
    /// Anti-windup tracking time Tt, s (`None`: the default rule).
    pub tracking_time_s: Option<f64>,
}

impl PidParams {
    /// Parallel form, validated: gains finite and non-negative, not all zero, N > 0.
    pub fn parallel(kp: f64, ki: f64, kd: f64, n_rad_s: f64) -> Result<Self> {
        let p = PidParams {
            kp: non_negative("kp", kp)?,
            ki: non_negative("ki", ki)?,
            kd: non_negative("kd", kd)?,
            n_rad_s: positive("n", n_rad_s)?,
            tracking_time_s: None,
        };
        if kp == 0.0 && ki == 0.0 && kd == 0.0 {
            return Err(ControlError::InvalidParameter {
                name: "kp",
                value: 0.0,
                reason: "kp, ki and kd cannot all be zero",
            });
        }
        Ok(p)
    }

    /// Ideal (ISA) form `Kp (1 + 1/(Ti s) + Td s / (1 + Td s / Nd))`, with `Nd` the usual
    /// dimensionless derivative filter factor (typically 5..20). `Ti = inf` removes the
    /// integral action, `Td = 0` the derivative action.
    pub fn ideal(kp: f64, ti_s: f64, td_s: f64, nd: f64) -> Result<Self> {
        positive("kp", kp)?;
        if !(ti_s > 0.0) {
            return Err(ControlError::InvalidParameter {
                name: "ti",
                value: ti_s,
                reason: "must be > 0 (inf for none)",
            });
        }
        non_negative("td", td_s)?;
        positive("nd", nd)?;
        let ki = if ti_s.is_infinite() { 0.0 } else { kp / ti_s };
        let kd = kp * td_s;
        let n = if td_s > 0.0 { nd / td_s } else { 1.0 };
        PidParams::parallel(kp, ki, kd, n)
    }

    /// With an explicit anti-windup tracking time.
    pub fn with_tracking_time(mut self, tt_s: f64) -> Result<Self> {
        self.tracking_time_s = Some(positive("tracking_time_s", tt_s)?);
        Ok(self)
    }

    /// `C(s)` numerator over `s (s + N)`: `Kp s (s+N) + Ki (s+N) + Kd N s^2`.
    pub fn numerator(&self) -> Poly {
        let n = self.n_rad_s;
        Poly::new(vec![
            self.ki * n,
            self.kp * n + self.ki,
            self.kp + self.kd * n,
        ])
    }

    /// The tracking time in use.
    pub fn tracking_time(&self) -> f64 {
        if let Some(t) = self.tracking_time_s {
            return t;
        }
        if self.ki > 0.0 {
            let ti = self.kp.max(f64::MIN_POSITIVE) / self.ki;
            let td = self.kd / self.kp.max(f64::MIN_POSITIVE);
            if self.kd > 0.0 && self.kp > 0.0 {
                (ti * td).sqrt()
            } else {
                ti
            }
        } else {
            1.0
        }
    }

    /// As a two-input controller `s(s+N) u = num (r - y)`.
    pub fn controller(&self) -> Result<LinearController> {
        let den = Poly::new(vec![0.0, self.n_rad_s, 1.0]);
        let num = self.numerator();
        let aw =
            &Poly::new(vec![1.0 / self.tracking_time(), 1.0]) * &Poly::new(vec![self.n_rad_s, 1.0]);
        LinearController::new(den, num.clone(), -&num, Some(aw))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::poly::C64;

    #[test]
    fn frequency_response_matches_the_formula() {
        let p = PidParams::parallel(0.08, 5e-6, 9.1e-3, 1000.0).expect("pid");
        let c = p.controller().expect("ctl").c1();
        for w in [0.1, 1.0, 10.0, 100.0] {
            let s = C64::new(0.0, w);
            let want = C64::new(p.kp, 0.0)
                + C64::new(p.ki, 0.0) / s
                + s * (p.kd * p.n_rad_s) / (s + p.n_rad_s);
            assert!((c.eval(s) - want).norm() < 1e-12 * want.norm());
        }
    }

    #[test]
    fn ideal_form_converts() {
        let p = PidParams::ideal(2.0, 4.0, 0.5, 10.0).expect("pid");
        assert_eq!((p.kp, p.ki, p.kd, p.n_rad_s), (2.0, 0.5, 1.0, 20.0));
        assert!((p.tracking_time() - (4.0_f64 * 0.5).sqrt()).abs() < 1e-15);
        let pi = PidParams::ideal(2.0, f64::INFINITY, 0.0, 10.0).expect("p only");
        assert_eq!(pi.ki, 0.0);
        assert_eq!(pi.kd, 0.0);
    }

    #[test]
    fn bad_gains() {
        assert!(PidParams::parallel(-1.0, 0.0, 0.0, 100.0)
            .expect_err("neg")
            .to_string()
            .contains("kp"));
        assert!(PidParams::parallel(1.0, f64::NAN, 0.0, 100.0)
            .expect_err("nan")
            .to_string()
            .contains("ki"));
        assert!(PidParams::parallel(1.0, 0.0, 0.0, 0.0)
            .expect_err("n")
            .to_string()
            .contains("n"));
        assert!(PidParams::parallel(0.0, 0.0, 0.0, 10.0).is_err());
        assert!(PidParams::ideal(1.0, 0.0, 0.0, 10.0).is_err());
    }
}
