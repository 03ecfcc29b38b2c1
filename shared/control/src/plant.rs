//! The SEA body-weight-support plant: from motor command (V) to cable force (N).
//!
//! The servo drive makes the motor a velocity source with identified dynamics
//! `G(s) = omega_m/u` (rad/s per V). The winch turns motor angle into cable travel
//! (`r / K_g` metres per motor radian) and the spring turns travel into force (`K_s` N/m):
//!
//! `P(s) = G(s) * (1/s) * (r / K_g) * K_s`.
//!
//! With the paper's `G(s) = 69788/(s^2 + 39.2 s + 840)`, `r = 0.02 m`, `K_g = 3.5`,
//! `K_s = 460 N/m` the gain is `69788 * 0.02 / 3.5 * 460 = 183442.74`, while the paper prints
//! `183440` (rounded to five figures). The defaults build `P` from the components, so the
//! simulated SEA and the design model are one and the same chain; the 0.0015 % difference is
//! far below identification accuracy. [`SeaParams::printed_gain`] selects the printed value.

use crate::error::{positive, ControlError, Result};
use crate::poly::Poly;
use crate::tf::TransferFunction;

/// Physical parameters of the series-elastic actuator.
#[derive(Clone, Debug, PartialEq)]
pub struct SeaParams {
    /// Numerator of `G(s)` (voltage to motor velocity), descending powers, rad/s per V.
    pub motor_num: Vec<f64>,
    /// Denominator of `G(s)`, descending powers.
    pub motor_den: Vec<f64>,
    /// Winch (cable drum) radius, m.
    pub winch_radius_m: f64,
    /// Gear reduction ratio between motor and winch (dimensionless, > 0).
    pub gear_ratio: f64,
    /// Spring stiffness, N/m.
    pub spring_n_per_m: f64,
    /// When set, the numerator gain of `P(s)` is replaced by this value (N/V/s^k), e.g. the
    /// paper's printed 183440, instead of the product of the components.
    pub printed_gain: Option<f64>,
}

impl Default for SeaParams {
    /// The paper's identified values (Sun et al., Section II-C).
    fn default() -> Self {
        SeaParams {
            motor_num: vec![69788.0],
            motor_den: vec![1.0, 39.2, 840.0],
            winch_radius_m: 0.02,
            gear_ratio: 3.5,
            spring_n_per_m: 460.0,
            printed_gain: None,
        }
    }
}

impl SeaParams {
    /// Validates the parameters.
    pub fn validate(&self) -> Result<()> {
        positive("winch_radius_m", self.winch_radius_m)?;
        positive("gear_ratio", self.gear_ratio)?;
        positive("spring_n_per_m", self.spring_n_per_m)?;
        if let Some(g) = self.printed_gain {
            positive("printed_gain", g)?;
        }
        let g = self.motor_tf()?;
        if g.relative_degree() < 0 {
            return Err(ControlError::InvalidModel {
                what: "motor model G(s)",
                reason: "must be proper".into(),
            });
        }
        Ok(())
    }

    /// `G(s)`, motor command (V) to motor velocity (rad/s).
    pub fn motor_tf(&self) -> Result<TransferFunction> {
        TransferFunction::continuous(
            Poly::from_descending(&self.motor_num),
            Poly::from_descending(&self.motor_den),
        )
    }

    /// Newtons of cable force per radian of motor angle: `r / K_g * K_s`.
    pub fn force_per_motor_rad(&self) -> f64 {
        self.winch_radius_m / self.gear_ratio * self.spring_n_per_m
    }

    /// `P(s) = G(s) (1/s) (r/K_g) K_s`, command (V) to cable force (N).
    pub fn plant(&self) -> Result<TransferFunction> {
        self.validate()?;
        let g = self.motor_tf()?;
        let mut num = g.num.scale(self.force_per_motor_rad());
        if let Some(k) = self.printed_gain {
            if num.degree() != 0 {
                return Err(ControlError::InvalidModel {
                    what: "plant",
                    reason: "printed_gain needs a motor model with a constant numerator".into(),
                });
            }
            num = Poly::constant(k);
        }
        TransferFunction::continuous(num, g.den.shift(1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_plant_from_components() {
        let p = SeaParams::default().plant().expect("plant");
        assert_eq!(p.den.descending(), vec![1.0, 39.2, 840.0, 0.0]);
        // 69788 * 0.02 / 3.5 * 460, by hand: 1395.76 / 3.5 = 398.78857..., * 460 = 183442.742857...
        assert!((p.num.coeff(0) - 183_442.742_857_142_8).abs() < 1e-6);
        // within 0.0015 % of the printed 183440
        assert!((p.num.coeff(0) / 183_440.0 - 1.0).abs() < 1.5e-5);
        let printed = SeaParams {
            printed_gain: Some(183_440.0),
            ..SeaParams::default()
        };
        assert_eq!(printed.plant().expect("plant").num.coeff(0), 183_440.0);
    }

    #[test]
    fn bad_parameters_name_the_key() {
        let bad = SeaParams {
            gear_ratio: 0.0,
            ..SeaParams::default()
        };
        let e = bad.plant().expect_err("zero gear");
        assert!(e.to_string().contains("gear_ratio"), "{e}");
        let bad = SeaParams {
            spring_n_per_m: f64::NAN,
            ..SeaParams::default()
        };
        assert!(bad
            .plant()
            .expect_err("nan")
            .to_string()
            .contains("spring_n_per_m"));
    }
}
