//! Anyone → the simulated world: patient events and injected faults (`bws/<unit>/sim/...`).

use serde::{Deserialize, Serialize};

/// What the simulated patient does (`bws/<unit>/sim/patient`).
///
/// | `mode` | effect (dynamic patient, `patient.model = "dynamic"`) |
/// |---|---|
/// | `standing` | the legs hold the standing posture |
/// | `walking` | the legs produce the centre-of-mass oscillation (`patient.cadence_steps_per_s`, `patient.amplitude_m`) |
/// | `fall` | the legs give way: their force decays to zero over `duration_s` (0: `patient.fall_time_s`) |
/// | `stumble` | the leg force is lost for `duration_s` (0: `patient.stumble_time_s`), then back |
/// | `sit` | the patient sits down onto a seat `patient.sit_depth_m` lower, over `duration_s` (0: `patient.sit_time_s`) |
/// | `stand` | the legs recover and the patient rises to the standing posture over `duration_s` (0: `patient.sit_time_s`) from wherever they are (seat, floor, harness) |
///
/// A prescribed patient (`patient.model = "prescribed"`) takes only `standing` and `walking`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PatientCommand {
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// See the table.
    pub mode: String,
    /// See the table, s.
    #[serde(default)]
    pub duration_s: f64,
}

/// A fault injected into the simulated SEA (`bws/<unit>/sim/fault`), for tests and drills.
///
/// `kind` and what `magnitude` means:
///
/// | kind | magnitude | effect |
/// |---|---|---|
/// | `stuck` | — | the reading freezes at its current value |
/// | `drift` | N/s | an offset growing at this rate is added to the reading |
/// | `jump` | N | a step offset is added to the reading |
/// | `noise_burst` | N | extra Gaussian noise of this standard deviation |
/// | `dropout` | — | the reading is missing (NaN) |
/// | `slack` | m | this much cable pays out at once (the cable goes slack until wound in) |
/// | `cable_break` | — | the cable carries no force |
/// | `drive_fault` | — | the drive reports a fault and holds the motor |
/// | `clear` | — | ends every active fault |
///
/// A fault starts `delay_s` after it arrives and lasts `duration_s` (0: until `clear`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimFault {
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// See the table.
    pub kind: String,
    /// See the table.
    #[serde(default)]
    pub magnitude: f64,
    /// Start after arrival, s.
    #[serde(default)]
    pub delay_s: f64,
    /// Length, s (0: until cleared).
    #[serde(default)]
    pub duration_s: f64,
}
