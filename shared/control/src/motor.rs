//! The motor-angle model `θ(s)/u(s) = G(s)/s`, stepped exactly (ZOH, delta form) once per
//! sample with fixed arrays: the simulated SEA's motor, and the control loop's prediction of
//! how far the cable end has moved (for its model-based stuck-sensor and drift detectors).
//!
//! Built once (it allocates while it computes the matrices); [`MotorModel::step`] does not
//! allocate.

use crate::tf::delta_matrices;
use crate::{ControlError, Poly, Result, SeaParams, TransferFunction};

/// Largest model order held in the fixed arrays.
pub const MAX_MOTOR_STATES: usize = 6;

/// Motor angle driven by the command, with the cable end it moves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorModel {
    n: usize,
    /// `T A_δ`, row-major.
    a: [f64; MAX_MOTOR_STATES * MAX_MOTOR_STATES],
    /// `T B_δ`.
    b: [f64; MAX_MOTOR_STATES],
    /// Output row: motor angle.
    c: [f64; MAX_MOTOR_STATES],
    /// The state at rest with unit angle (null vector of `A`, scaled to `c · x = 1`).
    rest: [f64; MAX_MOTOR_STATES],
    x: [f64; MAX_MOTOR_STATES],
    metres_per_rad: f64,
}

impl MotorModel {
    /// The model of `params`' motor, stepped every `dt_s`, at rest at angle 0.
    pub fn new(params: &SeaParams, dt_s: f64) -> Result<Self> {
        params.validate()?;
        if !(dt_s > 0.0 && dt_s.is_finite()) {
            return Err(ControlError::InvalidParameter {
                name: "dt_s",
                value: dt_s,
                reason: "must be a positive finite sample time",
            });
        }
        let g = params.motor_tf()?;
        let angle = TransferFunction::continuous(g.num.clone(), &g.den * &Poly::s())?;
        let ss = angle.to_state_space()?;
        let n = ss.order();
        if n > MAX_MOTOR_STATES {
            return Err(ControlError::OrderTooHigh {
                order: n,
                max: MAX_MOTOR_STATES,
            });
        }
        let (ad, bd) = delta_matrices(&ss.a, &ss.b, dt_s);
        // The integrator makes A singular; its null vector is the state at rest.
        let svd = ss.a.clone().svd(false, true);
        let v_t = svd.v_t.ok_or(ControlError::InvalidModel {
            what: "motor model",
            reason: "no singular value decomposition".into(),
        })?;
        let (k_min, _) =
            svd.singular_values
                .iter()
                .enumerate()
                .fold(
                    (0, f64::INFINITY),
                    |(ki, m), (i, &s)| {
                        if s < m {
                            (i, s)
                        } else {
                            (ki, m)
                        }
                    },
                );
        let mut m = MotorModel {
            n,
            a: [0.0; MAX_MOTOR_STATES * MAX_MOTOR_STATES],
            b: [0.0; MAX_MOTOR_STATES],
            c: [0.0; MAX_MOTOR_STATES],
            rest: [0.0; MAX_MOTOR_STATES],
            x: [0.0; MAX_MOTOR_STATES],
            metres_per_rad: params.winch_radius_m / params.gear_ratio,
        };
        let mut c_dot_v = 0.0;
        for i in 0..n {
            for j in 0..n {
                m.a[i * n + j] = ad[(i, j)] * dt_s;
            }
            m.b[i] = bd[(i, 0)] * dt_s;
            m.c[i] = ss.c[(0, i)];
            c_dot_v += m.c[i] * v_t[(k_min, i)];
        }
        if c_dot_v.abs() < 1e-300 {
            return Err(ControlError::InvalidModel {
                what: "motor model",
                reason: "the angle does not see the integrator's state".into(),
            });
        }
        for i in 0..n {
            m.rest[i] = v_t[(k_min, i)] / c_dot_v;
        }
        Ok(m)
    }

    /// Advances one sample with command `u_v` held over it.
    #[inline]
    pub fn step(&mut self, u_v: f64) {
        let n = self.n;
        let mut dx = [0.0; MAX_MOTOR_STATES];
        for (i, d) in dx.iter_mut().enumerate().take(n) {
            let mut acc = self.b[i] * u_v;
            for j in 0..n {
                acc += self.a[i * n + j] * self.x[j];
            }
            *d = acc;
        }
        for (x, d) in self.x.iter_mut().zip(dx).take(n) {
            *x += d;
        }
    }

    /// Motor angle, rad.
    #[inline]
    pub fn angle_rad(&self) -> f64 {
        (0..self.n).map(|i| self.c[i] * self.x[i]).sum()
    }

    /// Cable wound in by the winch since angle 0, m.
    #[inline]
    pub fn cable_m(&self) -> f64 {
        self.angle_rad() * self.metres_per_rad
    }

    /// Cable per motor radian (winch radius over gear ratio), m/rad.
    #[inline]
    pub fn metres_per_rad(&self) -> f64 {
        self.metres_per_rad
    }

    /// Puts the motor at rest (no velocity) at `angle_rad`.
    pub fn set_at_rest(&mut self, angle_rad: f64) {
        for i in 0..self.n {
            self.x[i] = self.rest[i] * angle_rad;
        }
    }

    /// Puts the motor at rest with `cable_m` of cable wound in.
    pub fn set_cable_at_rest(&mut self, cable_m: f64) {
        self.set_at_rest(cable_m / self.metres_per_rad);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_constant_command_settles_to_the_dc_velocity() {
        // G(0) = 69788/840 rad/s per V: after the transient the angle grows at 1 V * G(0).
        let dt = 1e-3;
        let mut m = MotorModel::new(&SeaParams::default(), dt).expect("model");
        for _ in 0..2000 {
            m.step(1.0);
        }
        let a0 = m.angle_rad();
        m.step(1.0);
        let w = (m.angle_rad() - a0) / dt;
        assert!((w - 69788.0 / 840.0).abs() < 1e-6, "{w}");
    }

    #[test]
    fn at_rest_it_stays_put_and_reports_the_cable() {
        let p = SeaParams::default();
        let mut m = MotorModel::new(&p, 1e-3).expect("model");
        m.set_cable_at_rest(0.4);
        assert!((m.cable_m() - 0.4).abs() < 1e-12);
        for _ in 0..5000 {
            m.step(0.0);
        }
        assert!((m.cable_m() - 0.4).abs() < 1e-9, "{}", m.cable_m());
        assert!(
            (m.angle_rad() - 0.4 * p.gear_ratio / p.winch_radius_m).abs() < 1e-6,
            "{}",
            m.angle_rad()
        );
    }
}
