//! Supervisor → control loop: setpoints, heartbeats, controller changes (a query and its
//! reply), the reset, the emergency stop and the lowering of a caught patient.

use crate::{ControllerKind, PROTOCOL_VERSION};
use serde::{Deserialize, Serialize};

/// A force setpoint from the supervisor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Setpoint {
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// The sending supervisor's session epoch (see the crate docs); 0 = none, never followed.
    #[serde(default)]
    pub epoch: u64,
    /// Strictly increasing within the epoch, by at most [`MAX_SEQ_STEP`] per message.
    pub seq: u64,
    /// Force, N.
    pub force_n: f64,
}

/// The supervisor's heartbeat. It carries the session's patient: the loop takes the weight
/// and the fall limit from the heartbeats of the epoch it follows, so a loop that restarts
/// knows them again within one heartbeat period, and no single lost message leaves it without.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Heartbeat {
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// The sending supervisor's session epoch.
    #[serde(default)]
    pub epoch: u64,
    /// Increasing counter.
    pub seq: u64,
    /// The patient the session carries; absent until a therapist entered one (the loop then
    /// keeps what it was last given).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub patient: Option<PatientSettings>,
}

/// What the loop must know of the patient it carries (from the supervisor's `set_patient`
/// and `set_fall_limit`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PatientSettings {
    /// Body mass, kg: the arrest's catch force, momentum and peak limit are shares of its
    /// weight.
    pub mass_kg: f64,
    /// How far below the standing height the harness may descend before the loop holds, m;
    /// 0: off (the therapist let the patient sit, `allow_sit`).
    pub fall_limit_m: f64,
}

/// A request to change the active controller (accepted only while unloaded).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerRequest {
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// Which controller.
    pub kind: ControllerKind,
    /// 2-DOF weights (kind = "twodof").
    pub rho: Option<f64>,
    /// 2-DOF disturbance weight.
    pub lambda: Option<f64>,
    /// 2-DOF noise weight.
    pub kappa: Option<f64>,
    /// PID gains (kind = "pid").
    pub kp: Option<f64>,
    /// Integral gain.
    pub ki: Option<f64>,
    /// Derivative gain.
    pub kd: Option<f64>,
    /// Derivative filter, rad/s.
    pub n_rad_s: Option<f64>,
}

impl ControllerRequest {
    /// A change to `kind` with the configured parameters (no override set).
    pub fn to(kind: ControllerKind) -> Self {
        ControllerRequest {
            version: PROTOCOL_VERSION,
            kind,
            rho: None,
            lambda: None,
            kappa: None,
            kp: None,
            ki: None,
            kd: None,
            n_rad_s: None,
        }
    }
}

/// The control loop's answer to a [`ControllerRequest`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControllerReply {
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// Whether the new controller now runs.
    pub accepted: bool,
    /// Machine-readable reason when refused (`supporting_patient`, `invalid_parameters`, ...).
    pub reason: Option<String>,
    /// Human sentence.
    pub message: String,
}

/// Lower a patient the loop caught in a fall (`bws/<unit>/loop/lower`): the winch pays out
/// at `rate_m_per_s` (at most `fall.max_lower_rate_m_per_s`) until the cable force is below
/// `fall.lowered_force_n`. Only the followed epoch's command is applied, only while arrested.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LowerCommand {
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// The sending supervisor's session epoch.
    pub epoch: u64,
    /// Lowering speed of the cable, m/s (> 0).
    pub rate_m_per_s: f64,
}

/// A bare command to the loop (reset, estop).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LoopCommand {
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// The sending supervisor's session epoch: a reset of another epoch is ignored.
    #[serde(default)]
    pub epoch: u64,
    /// Why, for the loop's log.
    pub reason: String,
    /// A reset (`bws/<unit>/loop/reset`) that clears every latched fault but a held fall: the
    /// arrest goes on holding the caught patient where they are and may lower them again.
    /// Absent (false): the fall too is cleared and the loop resumes force control at the
    /// measured force.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub keep_fall: bool,
}
