//! `[sea]` and `[patient]`: the simulated world (the SEA's physics, the simulated patient).

use super::*;
use crate::{invalid, nonneg, pos, ConfigError};
use serde::Deserialize;

/// `[patient]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct RawPatient {
    pub model: String,
    pub mode: String,
    pub mass_kg: f64,
    pub cadence_steps_per_s: f64,
    pub amplitude_m: f64,
    pub leg_stiffness_n_per_m: f64,
    pub leg_damping_n_s_per_m: f64,
    pub fall_time_s: f64,
    pub stumble_time_s: f64,
    pub sit_depth_m: f64,
    pub sit_time_s: f64,
    pub floor_drop_m: f64,
}

/// `[sea]`: read as written, checked in place by [`validate_sea`].
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct SeaSimConfig {
    pub sensor_noise_n: f64,
    pub sensor_resolution_m: f64,
    pub seed: u64,
    /// The simulated harness starts hanging at this cable force (the motor at rest), N.
    pub initial_force_n: f64,
    /// Stiffness of the mechanical end stop (cable and harness) that carries the load once
    /// the spring is stretched to the end of its travel (`limits.sensor_range_m`), N/m.
    pub end_stop_n_per_m: f64,
    /// Its damping, N·s/m.
    pub end_stop_damping_n_s_per_m: f64,
    /// Standard deviation of the drive's cable-force estimate (from its motor current), N.
    pub drive_force_noise_n: f64,
    /// Motor encoder resolution, counts per motor revolution (0 = no encoder channel).
    pub encoder_counts_per_rev: u32,
    /// Periods the loop skips pass in the physics (the drive holding the last command for
    /// `io.command_hold_ms`, then 0 V), as on the machine; off: one period per loop step.
    #[serde(default)]
    pub skipped_periods_pass: bool,
}

/// How the simulated patient's harness point moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PatientModel {
    /// A body of the patient's mass, pulled by the cable and the legs, pulled down by gravity.
    Dynamic,
    /// The harness point follows the posture path exactly, whatever the cable does (the
    /// reference of the earlier figures; falls cannot happen).
    Prescribed,
}

/// Patient motion.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PatientMode {
    /// Still.
    Standing,
    /// Vertical centre-of-mass oscillation at the cadence.
    Walking,
}

impl PatientMode {
    /// Parses `"standing"` / `"walking"`.
    pub fn parse(key: &str, s: &str) -> Result<Self, ConfigError> {
        match s {
            "standing" => Ok(PatientMode::Standing),
            "walking" => Ok(PatientMode::Walking),
            _ => Err(invalid(key, s, "must be \"standing\" or \"walking\"")),
        }
    }
}

/// Validated `[patient]`.
#[derive(Debug, Clone, Copy, PartialEq)]
#[allow(missing_docs)]
pub struct PatientConfig {
    pub model: PatientModel,
    pub mode: PatientMode,
    pub mass_kg: f64,
    pub cadence_steps_per_s: f64,
    pub amplitude_m: f64,
    /// Posture stiffness and damping of the legs, N/m and N·s/m.
    pub leg_stiffness_n_per_m: f64,
    pub leg_damping_n_s_per_m: f64,
    /// A fall: leg force decays to zero over this time, s.
    pub fall_time_s: f64,
    /// A stumble: leg force is lost for this long, s.
    pub stumble_time_s: f64,
    /// Sitting down lowers the harness this far onto a seat, m, over `sit_time_s`.
    pub sit_depth_m: f64,
    pub sit_time_s: f64,
    /// The floor is this far below the standing harness height, m.
    pub floor_drop_m: f64,
}

/// Standard gravity, m/s².
pub const G: f64 = 9.806_65;

impl PatientConfig {
    /// Body weight, N (standard gravity).
    pub fn weight_n(&self) -> f64 {
        self.mass_kg * G
    }
}

/// Checks `[sea]`; the error names the key.
pub fn validate_sea(s: &SeaSimConfig) -> Result<(), ConfigError> {
    nonneg("sea.sensor_noise_n", s.sensor_noise_n)?;
    nonneg("sea.sensor_resolution_m", s.sensor_resolution_m)?;
    nonneg("sea.initial_force_n", s.initial_force_n)?;
    pos("sea.end_stop_n_per_m", s.end_stop_n_per_m)?;
    nonneg(
        "sea.end_stop_damping_n_s_per_m",
        s.end_stop_damping_n_s_per_m,
    )?;
    nonneg("sea.drive_force_noise_n", s.drive_force_noise_n)?;
    Ok(())
}

pub(crate) fn validate_patient(p: &RawPatient) -> Result<PatientConfig, ConfigError> {
    let model = match p.model.as_str() {
        "dynamic" => PatientModel::Dynamic,
        "prescribed" => PatientModel::Prescribed,
        _ => {
            return Err(invalid(
                "patient.model",
                &p.model,
                "must be \"dynamic\" or \"prescribed\"",
            ))
        }
    };
    let sit_depth_m = pos("patient.sit_depth_m", p.sit_depth_m)?;
    let floor_drop_m = pos("patient.floor_drop_m", p.floor_drop_m)?;
    require(
        sit_depth_m < floor_drop_m,
        "patient.sit_depth_m",
        sit_depth_m,
        "must be above the floor (less than patient.floor_drop_m)",
    )?;
    Ok(PatientConfig {
        model,
        mode: PatientMode::parse("patient.mode", &p.mode)?,
        mass_kg: pos("patient.mass_kg", p.mass_kg)?,
        cadence_steps_per_s: pos("patient.cadence_steps_per_s", p.cadence_steps_per_s)?,
        amplitude_m: nonneg("patient.amplitude_m", p.amplitude_m)?,
        leg_stiffness_n_per_m: pos("patient.leg_stiffness_n_per_m", p.leg_stiffness_n_per_m)?,
        leg_damping_n_s_per_m: nonneg("patient.leg_damping_n_s_per_m", p.leg_damping_n_s_per_m)?,
        fall_time_s: pos("patient.fall_time_s", p.fall_time_s)?,
        stumble_time_s: pos("patient.stumble_time_s", p.stumble_time_s)?,
        sit_depth_m,
        sit_time_s: pos("patient.sit_time_s", p.sit_time_s)?,
        floor_drop_m,
    })
}
