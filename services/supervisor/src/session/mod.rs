//! The session state machine, the safety limits and the monitors: pure logic, time passed in.
//!
//! One concern per file: [`commands`] (one function per therapist command), [`transitions`]
//! (state changes, trips, the shaped setpoint and the automatic transitions), [`monitors`]
//! (what the loop's samples and statistics tell: adoption at start-up, falls, loop faults,
//! tracking, force band, silence, overruns, a foreign epoch) and [`limits`] (support, mass,
//! profile and resume checks). [`Session`] holds the state they share.
//!
//! | state \ command | set_support | set_ramp | set_patient | start | stop | estop | reset | set_controller | start_profile | stop_profile | lower | resume | status |
//! |---|---|---|---|---|---|---|---|---|---|---|---|---|---|
//! | Idle | store target | yes | yes | → Pretensioning (refused while an excitation runs) | refused | → EmergencyStop | refused | forwarded to loop | excitation only, at the held pretension (stays) | stays | refused | refused | yes |
//! | Pretensioning | store target | yes | refused | refused | → Unloading | → EmergencyStop | refused | refused | refused | refused | refused | refused | yes |
//! | Ramping | retarget | yes | refused | refused | → Unloading | → EmergencyStop | refused | refused | refused | refused | refused | refused | yes |
//! | Supporting | → Ramping (refused while a profile runs) | yes | refused | refused | → Unloading | → EmergencyStop | refused | refused | yes (stays) | → Ramping if one runs | refused | refused | yes |
//! | Unloading | refused | yes | refused | refused | yes (no-op) | → EmergencyStop | refused | refused | refused | refused | refused | refused | yes |
//! | Fault | refused | yes | refused | refused | refused | → EmergencyStop | → Supporting / Idle | refused | refused | refused | refused | refused | yes |
//! | EmergencyStop | refused | yes | refused | refused | refused | yes (again) | → Supporting / Idle | refused | refused | refused | refused | refused | yes |
//! | FallArrested | refused | yes | refused | refused | → Idle (once lowered) | → EmergencyStop | refused (lower or resume) | refused | refused | refused | forwarded to loop (stays) | → Ramping (patient standing) | yes |
//!
//! A profile (sine or chirp, [`crate::profile`]) runs on the setpoint around the target while
//! Supporting; it ends by itself (an event says so), by stop_profile (the setpoint glides back
//! to the target), or by leaving Supporting (stop unloads from where the setpoint is; a fault
//! or emergency stop freezes it there). An identification excitation (multisine) runs the same
//! way around the support target while Supporting, or in Idle around the pretension the loop
//! holds after a session (the cable taut: its trough stays above `min_pretension_n`); it is
//! held to `max_excitation_n` and `max_rate_n_per_s` instead of the acceleration limit, and it
//! hands the shaper no rate when it ends (the setpoint glides back from rest, within the
//! excitation's amplitude of the operating point). While one runs in Idle the tracking monitor
//! is on as it is while supporting, and start is refused until it ends.
//!
//! Automatic transitions: Pretensioning → Ramping (or Supporting when the target is the
//! pretension) when the shaped setpoint reaches the pretension; Ramping → Supporting at the
//! target; Unloading → Idle at the pretension; any state but EmergencyStop → Fault when a
//! monitor trips. In Fault the setpoint is frozen where it was (the patient is held, not
//! released) until a therapist reset; a reset resumes from the held setpoint (Fault) or from
//! the measured force (EmergencyStop, where the motor was stopped), so nothing jumps.
//!
//! Start-up: the first loop sample is adopted. A loop at rest is taken over in Idle with the
//! setpoint where the loop is; a loop that carries load (the supervisor restarted while a
//! patient hangs in the harness) is held at that force in Fault until a therapist reset.
//! Nothing is published to the loop before that first sample.
//!
//! Falls: a loop sample flagged `FALL` moves any state but EmergencyStop to FallArrested: the
//! loop has caught the patient and holds them; the setpoint is frozen, and the supervisor's
//! monitors only record what they see (the loop keeps holding). `lower` (at most
//! `max_lower_rate_m_per_s`) has the loop lower the patient to the floor; `resume` is taken
//! once the loop's harness estimate is back within `resume_height_m` of where the session
//! started and the force within `max_support_n` (the patient stands again): the loop resets
//! to force control at the measured force and the session ramps from there to its target.
//! `stop` ends the session once the patient is lowered (the cable carries no more than the
//! pretension): the loop resets to force control at the measured force, the supervisor is Idle.
//!
//! Monitors: tracking error above `max_tracking_error_n` for longer than
//! `max_tracking_error_s` (in the ramping and supporting states); force outside
//! `[force_band_min_n, force_band_max_n]` while ramping or supporting (after a reset from a held
//! force above the band, while the setpoint glides back: [`Glide`]); telemetry silent past
//! `telemetry_timeout_ms` (once telemetry has been seen); loop overruns above
//! `max_overruns_per_s` averaged over [`OVERRUN_WINDOW_S`]; the loop's own fault flags.

mod commands;
pub mod limits;
pub mod monitors;
#[cfg(test)]
mod testkit;
pub mod transitions;

pub use limits::MASS_RANGE_KG;
pub use monitors::{FOREIGN_EPOCH_REPORTS, OVERRUN_MIN_SPAN_S, OVERRUN_WINDOW_S, RESET_GRACE_S};

use crate::api::{Rejection, SessionCommand};
use crate::profile::Profile;
use crate::shaper::{Shaper, ShaperLimits};
use bws_config::SupervisorConfig;
use bws_messages::{ControllerRequest, SessionState, Status, PROTOCOL_VERSION};

/// What the shell must do besides replying.
#[derive(Debug, Clone, PartialEq)]
pub enum Effect {
    /// Nothing.
    None,
    /// Tell the loop to stop the motor.
    EStop,
    /// Tell the loop to clear its latched faults.
    Reset,
    /// Tell the loop to clear its latched faults but the fall it holds.
    ResetKeepingFall,
    /// Tell the loop to lower the caught patient at this rate, m/s.
    Lower(f64),
    /// Forward a controller change to the loop and relay its answer.
    Controller(ControllerRequest),
}

/// A state change, for the event stream.
#[derive(Debug, Clone, PartialEq)]
pub struct Transition {
    /// Before.
    pub from: SessionState,
    /// After.
    pub to: SessionState,
    /// Why, in words.
    pub why: String,
    /// True when a monitor caused it.
    pub fault: bool,
}

/// A command's reply text or rejection, and what the service must do besides replying.
pub type Reply = (Result<String, Rejection>, Effect);

/// The therapy session: its state, target, shaped setpoint, patient, and what the loop last
/// reported. The service's logic (the actor) holds one.
#[derive(Debug, Clone)]
pub struct Session {
    cfg: SupervisorConfig,
    unit: String,
    state: SessionState,
    target_n: f64,
    shaper: Shaper,
    /// The shaper's limits (the rate changes with `set_ramp`).
    ramp: ShaperLimits,
    /// The patient's mass, kg: none until a therapist enters it (`set_patient`).
    mass_kg: Option<f64>,
    /// The fall limit, m below the standing height.
    fall_limit_m: f64,
    /// The fall limit is on (off after `allow_sit`).
    fall_limit_armed: bool,
    /// Falls the loop arrested since the session started.
    falls_arrested: u32,
    /// The loop's harness depth below the standing height in its last sample, m.
    below_standing_m: Option<f64>,
    fault: Option<String>,
    /// The last caught fall's cause as the therapist was told it: the fault while the loop
    /// holds that fall and nothing else has tripped since (then `fault` says what did).
    fall_cause: Option<String>,
    force_n: Option<f64>,
    last_telemetry_s: Option<f64>,
    error_since_s: Option<f64>,
    loop_flags: u32,
    /// (loop time, overrun count) of recent statistics, for the windowed overrun rate.
    overruns: std::collections::VecDeque<(f64, u64)>,
    controller: Option<bws_messages::ControllerKind>,
    transitions: Vec<Transition>,
    /// Running profile.
    profile: Option<Running>,
    /// This supervisor's session epoch (stamped on everything it sends the loop).
    epoch: u64,
    /// Consecutive loop statistics that named another epoch.
    foreign_stats: u32,
    /// When a reset was sent to the loop (command time), until a sample shows it applied.
    reset_sent_s: Option<f64>,
    /// The loop's current wait for a first setpoint has been taken over already (later
    /// samples of the same wait, still on their way, change nothing).
    awaiting_adopted: bool,
    /// The loop's harness estimate in its last sample, m.
    harness_est_m: Option<f64>,
    /// Started while the loop carried load, this supervisor has not yet had the loop's
    /// statistics in its own epoch, and the loop's samples do not say it knows no patient
    /// (`no_patient_weight`): the patient the loop carries (their weight, the fall limit) is
    /// not known yet, so no reset may resume the session (SAFETY row 55).
    patient_from_loop_pending: bool,
    /// A reset's way back into the force band, while it lasts ([`Glide`]).
    glide: Option<Glide>,
}

/// A reset that found the loop holding the cable above `force_band_max_n` (the patient
/// walked on while a stale link held the motor, SAFETY row 65) glides the setpoint from there
/// down to the support limit. Until the force is back inside the band, and at most until
/// `until_s`, the band's top is where the glide began plus [`monitors::GLIDE_NOISE_N`]: the
/// band trips on a force that climbs further, not on the one the reset came back from (that
/// would re-latch the fault at once, and no reset could ever leave it).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Glide {
    /// The band's top while gliding, N.
    top_n: f64,
    /// Supervisor time past which the configured band holds again, s.
    until_s: f64,
}

/// A profile that runs.
#[derive(Debug, Clone, Copy)]
struct Running {
    p: Profile,
    /// Elapsed time, s.
    t: f64,
    /// The operating point it runs around, N.
    centre_n: f64,
}

impl Session {
    /// A supervisor in Idle with setpoint 0, with the patient's mass if known (a service starts
    /// with none: `start` then waits for `set_patient`).
    pub fn new(cfg: SupervisorConfig, unit: &str, mass_kg: Option<f64>) -> Self {
        let shaper = Shaper::new(0.0);
        let limits = ShaperLimits {
            max_rate: cfg.default_rate_n_per_s,
            accel: cfg.accel_n_per_s2,
        };
        Session {
            target_n: cfg.pretension_n,
            fall_limit_m: cfg.default_fall_limit_m,
            fall_limit_armed: true,
            cfg,
            unit: unit.to_string(),
            state: SessionState::Idle,
            shaper,
            ramp: limits,
            mass_kg,
            falls_arrested: 0,
            below_standing_m: None,
            fault: None,
            fall_cause: None,
            force_n: None,
            last_telemetry_s: None,
            error_since_s: None,
            loop_flags: 0,
            overruns: std::collections::VecDeque::new(),
            controller: None,
            transitions: Vec::new(),
            profile: None,
            epoch: 1,
            foreign_stats: 0,
            reset_sent_s: None,
            awaiting_adopted: false,
            patient_from_loop_pending: false,
            glide: None,
            harness_est_m: None,
        }
    }

    /// Sets this supervisor's session epoch (non-zero; drawn once at start).
    pub fn set_epoch(&mut self, epoch: u64) {
        self.epoch = epoch.max(1);
    }

    /// This supervisor's session epoch.
    pub fn epoch(&self) -> u64 {
        self.epoch
    }

    /// Current state.
    pub fn state(&self) -> SessionState {
        self.state
    }

    /// Current shaped setpoint, N.
    pub fn setpoint_n(&self) -> f64 {
        self.shaper.value_n
    }

    /// Support target, N.
    pub fn target_n(&self) -> f64 {
        self.target_n
    }

    /// The patient the loop must know (rides on every heartbeat), once a mass is entered.
    pub fn patient(&self) -> Option<bws_messages::PatientSettings> {
        self.mass_kg.map(|m| bws_messages::PatientSettings {
            mass_kg: m,
            fall_limit_m: if self.fall_limit_armed {
                self.fall_limit_m
            } else {
                0.0
            },
        })
    }

    /// Takes the transitions since the last call.
    pub fn drain_transitions(&mut self) -> Vec<Transition> {
        std::mem::take(&mut self.transitions)
    }

    /// Status for replies and the status stream.
    pub fn status(&self) -> Status {
        Status {
            version: PROTOCOL_VERSION,
            unit: self.unit.clone(),
            state: self.state,
            target_n: self.target_n,
            setpoint_n: self.shaper.value_n,
            force_n: self.force_n,
            rate_n_per_s: self.ramp.max_rate,
            patient_mass_kg: self.mass_kg,
            fall_limit_m: self.fall_limit_m,
            fall_limit_armed: self.fall_limit_armed,
            falls_arrested: self.falls_arrested,
            fall_fraction: self
                .below_standing_m
                .map(|d| (d / self.fall_limit_m).max(0.0)),
            fault: self.fault.clone(),
            fault_is_fall: self.state == SessionState::FallArrested
                && self.fault.is_some()
                && self.fault == self.fall_cause,
            controller: self.controller,
            loop_flags: self.loop_flags,
            profile: self.profile.as_ref().map(|r| r.p.describe()),
            support_limit_n: Some(self.support_limit_n()),
        }
    }

    /// Handles one command at time `now_s`: the reply text or a rejection, and an effect.
    pub fn command(&mut self, cmd: &SessionCommand, now_s: f64) -> Reply {
        match cmd {
            SessionCommand::Status => (self.report_status(), Effect::None),
            SessionCommand::EStop => self.estop(),
            SessionCommand::SetRamp(r) => (self.set_ramp(r), Effect::None),
            SessionCommand::StartProfile(p) => (self.start_profile(cmd, p), Effect::None),
            SessionCommand::StopProfile => (self.stop_profile(cmd), Effect::None),
            SessionCommand::SetSupportN(_) | SessionCommand::SetSupportPct(_) => {
                (self.set_support(cmd), Effect::None)
            }
            SessionCommand::SetPatient(m) => (self.set_patient(cmd, m), Effect::None),
            SessionCommand::SetFallLimit(l) => (self.set_fall_limit(cmd, l), Effect::None),
            SessionCommand::AllowSit => (self.allow_sit(cmd), Effect::None),
            SessionCommand::Start => (self.start(cmd, now_s), Effect::None),
            SessionCommand::Stop => self.stop(cmd, now_s),
            SessionCommand::Reset => self.reset(cmd, now_s),
            SessionCommand::Lower(rate) => self.lower(cmd, rate),
            SessionCommand::Resume => self.resume(cmd, now_s),
            SessionCommand::SetController(req) => self.set_controller(cmd, req),
        }
    }
}
