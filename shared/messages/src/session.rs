//! Supervisor → everyone: the session's state and status, command replies and their reasons,
//! and the audit events.

use crate::ControllerKind;
use serde::{Deserialize, Serialize};

/// The supervisor's session states.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SessionState {
    /// No session: the loop holds the pretension (or nothing before the first start).
    Idle,
    /// Ramping to the pretension at the start of a session.
    Pretensioning,
    /// Ramping to the support target.
    Ramping,
    /// Holding the support target.
    Supporting,
    /// Ramping down to the pretension at the end of a session.
    Unloading,
    /// A monitor tripped: the setpoint is held, a therapist reset is needed.
    Fault,
    /// Emergency stop: the motor is stopped (winch holds), a therapist reset is needed.
    EmergencyStop,
    /// The loop caught a fall and holds the patient; the therapist lowers them (`lower`) or,
    /// once they stand again, resumes the support (`resume`).
    FallArrested,
}

/// The supervisor's status.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Status {
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// Unit name.
    pub unit: String,
    /// Session state.
    pub state: SessionState,
    /// Support target, N.
    pub target_n: f64,
    /// Setpoint currently sent to the loop, N.
    pub setpoint_n: f64,
    /// Last measured force, N (null before telemetry).
    pub force_n: Option<f64>,
    /// Setpoint rate, N/s.
    pub rate_n_per_s: f64,
    /// Patient mass, kg (null until a therapist enters it).
    pub patient_mass_kg: Option<f64>,
    /// The fall limit, m below the standing height.
    #[serde(default)]
    pub fall_limit_m: f64,
    /// Whether the fall limit is on (off after `allow_sit`, until `set_fall_limit` or the next
    /// session).
    #[serde(default = "on")]
    pub fall_limit_armed: bool,
    /// Falls the loop arrested in this session (since the last start).
    #[serde(default)]
    pub falls_arrested: u32,
    /// How close the harness is to the fall limit: its depth below the standing height as a
    /// share of the limit (0 standing, 1 at the limit; null when the loop does not estimate it).
    #[serde(default)]
    pub fall_fraction: Option<f64>,
    /// Active fault cause, if any.
    pub fault: Option<String>,
    /// Whether the active fault is the caught fall itself and nothing since
    /// (`fall_arrested`, the motor running: lower, or resume once the patient stands); false
    /// for a fault on top of it, which stopped the motor (reset first; the fall stays held).
    /// Absent in older payloads.
    #[serde(default)]
    pub fault_is_fall: bool,
    /// Active controller as reported by the loop.
    pub controller: Option<ControllerKind>,
    /// Loop flags of the last sample.
    pub loop_flags: u32,
    /// The setpoint profile running (sine or chirp), if any; absent in older payloads.
    #[serde(default)]
    pub profile: Option<String>,
    /// The most support a command may set now, N: `supervisor.max_support_n`, and
    /// `supervisor.max_support_pct_bw` of the entered weight; absent in older payloads.
    #[serde(default)]
    pub support_limit_n: Option<f64>,
}

/// How the supervisor's overrun monitor begins the fault text of its trip ([`Status::fault`]):
/// "loop overruns rising: <rate>/s over the last <span> s, above max_overruns_per_s = <limit>".
/// The loop missed periods faster than the limit allows; on a shared host that can be the
/// machine, not the loop, and a client that answers it (the soak waits until the loop keeps
/// time again before it resets) asks [`Status::fault_is_overrun_trip`].
pub const OVERRUN_TRIP_PREFIX: &str = "loop overruns rising";

/// The window the supervisor's overrun monitor averages the loop's missed periods over, s: a
/// non-real-time host misses bursts of deadlines (while other processes start, say) that say
/// nothing about the loop keeping up. A client that waits for the loop to keep time before a
/// reset waits for this window to clear.
pub const OVERRUN_WINDOW_S: f64 = 5.0;

impl Status {
    /// Whether the active fault is the supervisor's overrun trip ([`OVERRUN_TRIP_PREFIX`]).
    pub fn fault_is_overrun_trip(&self) -> bool {
        self.fault
            .as_deref()
            .is_some_and(|f| f.starts_with(OVERRUN_TRIP_PREFIX))
    }
}

/// Why the supervisor rejected a command: the machine-readable half of a rejection (the
/// message says the rest, naming the field or the limit). Written in snake case on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reason {
    /// Not a request of this protocol: bad JSON, a missing, unknown or mistyped field.
    Malformed,
    /// A `version` other than [`PROTOCOL_VERSION`].
    UnsupportedVersion,
    /// A `command` the supervisor does not know.
    UnknownCommand,
    /// Not allowed in the session's state.
    InvalidState,
    /// Beyond a configured limit (the message names it).
    LimitExceeded,
    /// The control loop did not answer (or did not show an e-stop in time).
    LoopUnavailable,
    /// The control loop refused a controller change.
    LoopRefused,
    /// `resume` after a fall while the patient is not standing.
    PatientNotStanding,
    /// `stop` after a fall before the patient is lowered.
    PatientNotLowered,
    /// `start` (or support in % of body weight) before the patient's mass was entered.
    NoPatient,
    /// A `request_id` this client already used for another command.
    RequestIdReused,
    /// The supervisor's queue is full: nothing was applied, retry.
    Busy,
    /// A reason this version does not know (a newer supervisor's).
    #[serde(other)]
    Other,
}

impl Reason {
    /// The wire name.
    pub fn as_str(self) -> &'static str {
        match self {
            Reason::Malformed => "malformed",
            Reason::UnsupportedVersion => "unsupported_version",
            Reason::UnknownCommand => "unknown_command",
            Reason::InvalidState => "invalid_state",
            Reason::LimitExceeded => "limit_exceeded",
            Reason::LoopUnavailable => "loop_unavailable",
            Reason::LoopRefused => "loop_refused",
            Reason::PatientNotStanding => "patient_not_standing",
            Reason::PatientNotLowered => "patient_not_lowered",
            Reason::NoPatient => "no_patient",
            Reason::RequestIdReused => "request_id_reused",
            Reason::Busy => "busy",
            Reason::Other => "other",
        }
    }
}

impl std::fmt::Display for Reason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The reply to every therapist command.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CommandReply {
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// Accepted or rejected.
    pub accepted: bool,
    /// Machine-readable reason when rejected.
    pub reason: Option<Reason>,
    /// A sentence for people; names the limit broken.
    pub message: String,
    /// Status after the command.
    pub status: Status,
}

/// One entry of the audit stream and file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AuditEvent {
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// Wall-clock time, s since the Unix epoch.
    pub time_unix_s: f64,
    /// "command", "transition" or "fault"; "start" and "stop" of the supervisor itself (in the
    /// audit file only).
    pub kind: String,
    /// Who sent the command: the client's own `client` field and the Zenoh source, if known.
    pub client: Option<String>,
    /// The command as received (raw text, possibly malformed).
    pub command: Option<String>,
    /// Accepted?
    pub accepted: Option<bool>,
    /// Reason code when rejected.
    pub reason: Option<Reason>,
    /// Human sentence.
    pub message: String,
    /// State before.
    pub from: SessionState,
    /// State after.
    pub to: SessionState,
}

fn on() -> bool {
    true
}
