//! # bws-messages: the wire protocol between bws services
//!
//! Plain serde structs, encoded as JSON so that any Zenoh client in any language can read and
//! write them, each carrying [`PROTOCOL_VERSION`]. No library types (nalgebra, zenoh) appear
//! here. Key expressions are built by [`keys`]; all start with `bws/<unit>/`.
//!
//! | key | direction | payload |
//! |---|---|---|
//! | `bws/<unit>/loop/samples` | control loop → all | [`SampleBatch`] |
//! | `bws/<unit>/loop/stats` | control loop → all, ~1 Hz | [`LoopStats`] |
//! | `bws/<unit>/loop/setpoint` | supervisor → control loop | [`Setpoint`] |
//! | `bws/<unit>/supervisor/heartbeat` | supervisor → control loop | [`Heartbeat`] |
//! | `bws/<unit>/loop/controller` | queryable of the control loop | [`ControllerRequest`] → [`ControllerReply`] |
//! | `bws/<unit>/sim/patient` | any → simulated SEA | [`PatientCommand`] |
//! | `bws/<unit>/sim/fault` | tests → simulated SEA | [`SimFault`] (fault injection) |
//! | `bws/<unit>/loop/reset` | supervisor → control loop | [`LoopCommand`] (clear latched faults) |
//! | `bws/<unit>/loop/estop` | supervisor → control loop | [`LoopCommand`] (motor to 0 V, latched) |
//! | `bws/<unit>/loop/lower` | supervisor → control loop | [`LowerCommand`] (lower a caught patient) |
//! | `bws/<unit>/supervisor/command` | queryable of the supervisor | JSON command → [`CommandReply`] |
//! | `bws/<unit>/supervisor/status` | supervisor → all, 10 Hz and on change | [`Status`] |
//! | `bws/<unit>/supervisor/events` | supervisor → all | [`AuditEvent`] |
//!
//! Setpoints, heartbeats and the loop's reset carry the supervisor's session `epoch` (a number
//! each supervisor draws at start). The loop follows one epoch at a time: it takes a new one
//! only from a heartbeat, and only once the followed epoch's heartbeats have stopped for
//! `loop.heartbeat_timeout_ms`; setpoints and resets of any other epoch are ignored and
//! counted. Within the epoch a setpoint's `seq` must be newer than the last one and at most
//! [`MAX_SEQ_STEP`] ahead of it, so no sequence number, however large, locks anyone out.
//! An emergency stop is honoured from anyone: holding the cable is the safe reaction.

pub mod command;
pub mod io;

use serde::{Deserialize, Serialize};

/// Version of every payload in this crate; receivers reject other versions.
pub const PROTOCOL_VERSION: u32 = 1;

/// Which controller runs: the paper's 2-DOF controller or the PID baseline. Written `"twodof"`
/// (also accepted: `"2dof"`) or `"pid"` on the wire, in configuration and on command lines; the
/// one type for it everywhere.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ControllerKind {
    /// The paper's 2-DOF controller.
    #[default]
    #[serde(alias = "2dof")]
    TwoDof,
    /// The PID baseline.
    Pid,
}

impl ControllerKind {
    /// Both, in the order reports list them.
    pub const ALL: [ControllerKind; 2] = [ControllerKind::TwoDof, ControllerKind::Pid];

    /// The wire name.
    pub fn name(self) -> &'static str {
        match self {
            ControllerKind::TwoDof => "twodof",
            ControllerKind::Pid => "pid",
        }
    }
}

impl std::fmt::Display for ControllerKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for ControllerKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "twodof" | "2dof" => Ok(ControllerKind::TwoDof),
            "pid" => Ok(ControllerKind::Pid),
            _ => Err(format!("{s:?}: must be \"twodof\" or \"pid\"")),
        }
    }
}

/// Largest step of a setpoint's `seq` over the last accepted one that the loop accepts
/// (20 s of setpoints at 500 Hz); a larger one is ignored and does not move the window.
pub const MAX_SEQ_STEP: u64 = 10_000;

/// Key expressions.
pub mod keys {
    /// Batches of control-loop samples.
    pub fn samples(unit: &str) -> String {
        format!("bws/{unit}/loop/samples")
    }
    /// Loop timing statistics.
    pub fn stats(unit: &str) -> String {
        format!("bws/{unit}/loop/stats")
    }
    /// The control loop's force setpoint (written only by the supervisor).
    pub fn setpoint(unit: &str) -> String {
        format!("bws/{unit}/loop/setpoint")
    }
    /// The supervisor's heartbeat.
    pub fn heartbeat(unit: &str) -> String {
        format!("bws/{unit}/supervisor/heartbeat")
    }
    /// Controller change requests (queryable).
    pub fn controller(unit: &str) -> String {
        format!("bws/{unit}/loop/controller")
    }
    /// Simulated patient motion (simulated hardware only).
    pub fn patient(unit: &str) -> String {
        format!("bws/{unit}/sim/patient")
    }
    /// Fault injection into the simulated SEA (simulated hardware only).
    pub fn sim_fault(unit: &str) -> String {
        format!("bws/{unit}/sim/fault")
    }
    /// Clear the loop's latched faults.
    pub fn loop_reset(unit: &str) -> String {
        format!("bws/{unit}/loop/reset")
    }
    /// Emergency stop of the loop's motor.
    pub fn loop_estop(unit: &str) -> String {
        format!("bws/{unit}/loop/estop")
    }
    /// Lower a patient the loop has caught in a fall.
    pub fn loop_lower(unit: &str) -> String {
        format!("bws/{unit}/loop/lower")
    }
    /// Therapist commands (queryable).
    pub fn command(unit: &str) -> String {
        format!("bws/{unit}/supervisor/command")
    }
    /// Supervisor status.
    pub fn status(unit: &str) -> String {
        format!("bws/{unit}/supervisor/status")
    }
    /// Audit and state events.
    pub fn events(unit: &str) -> String {
        format!("bws/{unit}/supervisor/events")
    }
}

/// Bits of [`Sample::flags`].
pub mod flags {
    /// No supervisor heartbeat within the timeout: the loop holds the last setpoint.
    pub const SUPERVISOR_LOST: u32 = 1 << 0;
    /// A non-finite or implausible force reading: the motor is stopped (0 V).
    pub const SENSOR_FAULT: u32 = 1 << 1;
    /// The measured force exceeded `limits.max_force_n`: the motor is stopped (0 V).
    pub const FORCE_LIMIT: u32 = 1 << 2;
    /// The command was clipped by the actuator limit in this sample.
    pub const SATURATED: u32 = 1 << 3;
    /// The hardware (the servo drive) reports a fault of its own: the motor is stopped (0 V).
    pub const HARDWARE_FAULT: u32 = 1 << 4;
    /// The loop is shutting down (last samples of a run).
    pub const SHUTDOWN: u32 = 1 << 5;
    /// The setpoint was above `limits.max_setpoint_n` and was ignored.
    pub const SETPOINT_REJECTED: u32 = 1 << 6;
    /// Emergency stop: motor at 0 V until reset.
    pub const ESTOP: u32 = 1 << 7;
    /// No setpoint accepted since the loop started: the motor is held at 0 V (the winch
    /// holds whatever the cable carries) and the reference shows the measured force.
    pub const AWAITING_SETPOINT: u32 = 1 << 8;
    /// The reading did not change while the motor moved the cable enough to change it by
    /// `limits.stuck_force_n`: a stuck sensor; the motor is stopped (0 V).
    pub const SENSOR_STUCK: u32 = 1 << 9;
    /// The reading changed faster than the spring can (`limits.max_force_rate_n_per_s`):
    /// a glitch or noise burst; the motor is stopped (0 V).
    pub const SENSOR_RATE: u32 = 1 << 10;
    /// The reading is at the end of the sensor's travel (`limits.sensor_range_m`): it is no
    /// longer a force; the motor is stopped (0 V).
    pub const SENSOR_SATURATED: u32 = 1 << 11;
    /// The measured force left the motor model's prediction by more than
    /// `limits.max_residual_n`: sensor offset drift, or the harness moved further than a
    /// patient's body does; the motor is stopped (0 V).
    pub const MODEL_RESIDUAL: u32 = 1 << 12;
    /// Force near zero while the motor winds in (`limits.slack_*`): slack or broken cable;
    /// the motor is stopped (0 V).
    pub const CABLE_SLACK: u32 = 1 << 13;
    /// A fall was detected (`[fall]`): the loop arrests it, holding the cable where it was
    /// (it pays out only above `fall.peak_force_pct_bw` of body weight), latched until the
    /// supervisor lowers the patient or resets.
    pub const FALL: u32 = 1 << 14;
    /// Faults that latch and stop the motor until a reset.
    pub const LATCHED: u32 = SENSOR_FAULT
        | FORCE_LIMIT
        | HARDWARE_FAULT
        | ESTOP
        | SENSOR_STUCK
        | SENSOR_RATE
        | SENSOR_SATURATED
        | MODEL_RESIDUAL
        | CABLE_SLACK
        | FALL;
    /// The latched faults the loop detects itself (all but the emergency stop).
    pub const DETECTED: u32 = LATCHED & !ESTOP;
    /// Names of the set bits, for logs and tests.
    pub fn names(bits: u32) -> Vec<&'static str> {
        let all = [
            (SUPERVISOR_LOST, "supervisor_lost"),
            (SENSOR_FAULT, "sensor_fault"),
            (FORCE_LIMIT, "force_limit"),
            (SATURATED, "saturated"),
            (HARDWARE_FAULT, "hardware_fault"),
            (SHUTDOWN, "shutdown"),
            (SETPOINT_REJECTED, "setpoint_rejected"),
            (ESTOP, "estop"),
            (AWAITING_SETPOINT, "awaiting_setpoint"),
            (SENSOR_STUCK, "sensor_stuck"),
            (SENSOR_RATE, "sensor_rate"),
            (SENSOR_SATURATED, "sensor_saturated"),
            (MODEL_RESIDUAL, "model_residual"),
            (CABLE_SLACK, "cable_slack"),
            (FALL, "fall"),
        ];
        all.iter()
            .filter(|(b, _)| bits & b != 0)
            .map(|(_, n)| *n)
            .collect()
    }
}

/// What the control loop is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LoopState {
    /// Tracking the supervisor's setpoint.
    Tracking,
    /// Supervisor lost: holding the last accepted setpoint.
    Holding,
    /// Motor stopped at 0 V (the winch holds the cable) after a sensor or force fault.
    MotorStopped,
    /// Shutting down: motor at 0 V, final samples.
    Shutdown,
    /// Started, no setpoint accepted yet: motor at 0 V, the winch holds the cable.
    AwaitingSetpoint,
    /// A fall was caught: the winch holds the cable where it was at detection.
    Arrested,
    /// Lowering a caught patient at the commanded rate.
    Lowering,
}

/// One control period.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    /// Sequence number, consecutive from 0 at loop start.
    pub seq: u64,
    /// Loop time, s since loop start (the deadline of this period).
    pub t_s: f64,
    /// Force reference the controller tracked, N.
    pub reference_n: f64,
    /// Measured cable force, N.
    pub force_n: f64,
    /// Command sent to the servo, V.
    pub command_v: f64,
    /// `reference_n - force_n`, N.
    pub error_n: f64,
    /// Loop state.
    pub state: LoopState,
    /// [`flags`] bits.
    pub flags: u32,
    /// The drive's cable-force estimate (motor current), N, when the hardware reports one:
    /// it also reads beyond the sensor's range.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub drive_force_n: Option<f64>,
    /// The loop's estimate of the harness height (cable wound in minus the spring's
    /// stretch, from the encoder), m, relative to where the loop took over.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub harness_est_m: Option<f64>,
    /// Simulated hardware only: the true cable force (no sensor error, no end of range), N.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub true_force_n: Option<f64>,
    /// Simulated hardware only: the patient's true harness height, m (0 = standing).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub harness_m: Option<f64>,
}

/// A batch of consecutive samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SampleBatch {
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// Unit name.
    pub unit: String,
    /// Samples dropped so far because the publisher fell behind (cumulative).
    pub dropped_total: u64,
    /// The samples, in sequence order.
    pub samples: Vec<Sample>,
    /// Setpoints the loop took since the last batch: when each arrived and was first used.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub setpoints: Vec<SetpointReceipt>,
}

/// What the operating system granted the real-time thread.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct RtGrant {
    /// SCHED_FIFO priority granted (0 = normal scheduling).
    pub fifo_priority: i32,
    /// CPU the thread is pinned to, if any.
    pub cpu: Option<usize>,
    /// Memory locked with mlockall.
    pub memory_locked: bool,
    /// What was asked for and refused, in words.
    pub refused: Vec<String>,
    /// The PM QoS CPU wake-up latency (`/dev/cpu_dma_latency`) held while the loop runs, µs.
    #[serde(default)]
    pub cpu_dma_latency_us: Option<i32>,
}

/// Loop statistics since start.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LoopStats {
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// Unit name.
    pub unit: String,
    /// Loop time of this report, s.
    pub t_s: f64,
    /// Configured rate, Hz.
    pub rate_hz: f64,
    /// Periods run.
    pub periods: u64,
    /// Start-up time before the first period (thread start, real-time requests), ms; not
    /// counted in the timing figures.
    #[serde(default)]
    pub startup_ms: f64,
    /// Mean measured period, µs.
    pub period_mean_us: f64,
    /// Median |period - nominal|, µs.
    pub period_error_p50_us: f64,
    /// 99th percentile |period - nominal|, µs.
    pub period_error_p99_us: f64,
    /// Largest |period - nominal|, µs.
    pub period_error_max_us: f64,
    /// Median wake-up lateness after the deadline, µs.
    pub lateness_p50_us: f64,
    /// 99th percentile lateness, µs.
    pub lateness_p99_us: f64,
    /// Largest lateness, µs.
    pub lateness_max_us: f64,
    /// Periods whose deadline had already passed when the previous one finished.
    pub overruns: u64,
    /// Samples dropped because the publisher fell behind.
    pub dropped_samples: u64,
    /// Mean thread CPU time per step, ns.
    pub step_cpu_mean_ns: f64,
    /// Largest thread CPU time per step, ns.
    pub step_cpu_max_ns: f64,
    /// Setpoints applied.
    pub setpoints_accepted: u64,
    /// Setpoints ignored as stale, duplicate, out of order or out of limits.
    pub setpoints_ignored: u64,
    /// Real-time grant.
    pub rt: RtGrant,
    /// Current flags.
    pub flags: u32,
    /// Current state.
    pub state: LoopState,
    /// Active controller.
    pub controller: ControllerKind,
    /// The supervisor epoch the loop follows (0: none yet).
    #[serde(default)]
    pub epoch: u64,
    /// Setpoints, heartbeats and resets ignored because they came from another epoch.
    #[serde(default)]
    pub foreign_messages: u64,
    /// The I/O node link (with `hardware.kind = "io_node"`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub io: Option<IoLinkStats>,
    /// Late periods and what the loop attributes them to.
    #[serde(default)]
    pub late: LateStats,
    /// Setpoints from their arrival in the loop process to the period that used them.
    #[serde(default)]
    pub setpoint_path: SetpointPathStats,
}

/// Why a period started a whole period or more after its deadline, as the real-time thread
/// attributes it from its own clock and `getrusage(RUSAGE_THREAD)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LateCause {
    /// The step before was still running at this deadline, without faults, preemption or
    /// blocking: its own work took too long (the software).
    LongStep,
    /// The step before ran past this deadline and took page faults (memory neither locked nor
    /// pre-faulted: the software).
    PageFaults,
    /// The step before ran past this deadline and was preempted (a task of higher priority or
    /// the kernel ran on its CPU).
    Preempted,
    /// The step before ran past this deadline and blocked in the kernel (a syscall that
    /// slept: the software).
    Blocked,
    /// The thread slept past its deadline with nothing of its own to explain it: the machine
    /// (timer interrupt, a non-preemptible kernel section, the hypervisor not running the CPU).
    LateWakeup,
}

impl LateCause {
    /// Every cause, in the order of [`LateStats::by_cause`].
    pub const ALL: [LateCause; 5] = [
        LateCause::LongStep,
        LateCause::PageFaults,
        LateCause::Preempted,
        LateCause::Blocked,
        LateCause::LateWakeup,
    ];

    /// The cause's name, as serialized.
    pub fn name(self) -> &'static str {
        match self {
            LateCause::LongStep => "long_step",
            LateCause::PageFaults => "page_faults",
            LateCause::Preempted => "preempted",
            LateCause::Blocked => "blocked",
            LateCause::LateWakeup => "late_wakeup",
        }
    }
}

/// One late period.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LateEvent {
    /// Loop time of the deadline that was missed, s.
    pub t_s: f64,
    /// Wake-up after the deadline, µs.
    pub lateness_us: f64,
    /// What the loop attributes it to.
    pub cause: LateCause,
    /// Wall time of the step before it, µs.
    pub prev_step_us: f64,
    /// The thread's minor page faults in the period before it.
    pub minor_faults: u64,
    /// Its major page faults (from disk) in the period before it.
    pub major_faults: u64,
    /// Its involuntary context switches (preempted) in the period before it.
    pub involuntary_switches: u64,
    /// Its voluntary context switches in the period before it (1: the sleep itself).
    pub voluntary_switches: u64,
    /// The loop process's publisher was sending samples or statistics at the wake-up.
    pub publishing: bool,
}

/// Late periods of the loop, attributed ([`LateCause`]), and the thread's faults and
/// preemptions over the run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct LateStats {
    /// Periods that started a whole period or more late.
    pub events: u64,
    /// Of those, by cause, in [`LateCause::ALL`]'s order.
    pub by_cause: [u64; 5],
    /// The real-time thread's minor page faults since the epoch.
    pub minor_faults: u64,
    /// Its major page faults since the epoch.
    pub major_faults: u64,
    /// Its involuntary context switches since the epoch.
    pub involuntary_switches: u64,
    /// The latest late periods, oldest first (at most [`LateStats::RECENT`]).
    pub recent: Vec<LateEvent>,
}

impl LateStats {
    /// Late periods kept in [`LateStats::recent`].
    pub const RECENT: usize = 16;

    /// The count of one cause.
    pub fn count(&self, cause: LateCause) -> u64 {
        LateCause::ALL
            .iter()
            .position(|&c| c == cause)
            .map_or(0, |i| self.by_cause[i])
    }
}

/// A setpoint's arrival and use in the loop process (CLOCK_MONOTONIC, ns: comparable with
/// another process's clock on the same host only), published in [`SampleBatch::setpoints`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SetpointReceipt {
    /// The setpoint's epoch.
    pub epoch: u64,
    /// Its sequence number.
    pub seq: u64,
    /// When the loop process's subscriber queued it for the real-time thread.
    pub queued_ns: u64,
    /// When the real-time thread had computed the first sample that uses it.
    pub used_ns: u64,
    /// That sample's sequence number.
    pub sample_seq: u64,
}

/// Accepted setpoints from the queue to their first sample, µs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct SetpointPathStats {
    /// Setpoints measured.
    pub count: u64,
    /// Median time from queued to the first sample that used it, µs.
    pub queue_to_use_p50_us: f64,
    /// 99th percentile, µs.
    pub queue_to_use_p99_us: f64,
    /// Largest, µs.
    pub queue_to_use_max_us: f64,
}

/// Statistics of the loop's I/O node link (`bws_messages::io`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct IoLinkStats {
    /// Readings received in order.
    pub readings: u64,
    /// Readings missed (sequence gaps), in total.
    pub missed: u64,
    /// Readings ignored: duplicates or reordered.
    pub out_of_order: u64,
    /// Frames that did not decode (length, version, non-finite values).
    pub malformed: u64,
    /// Age of the reading each period used (arrival to use), µs.
    pub reading_age_p50_us: f64,
    /// 99th percentile.
    pub reading_age_p99_us: f64,
    /// Largest.
    pub reading_age_max_us: f64,
    /// Round trip the node measured: from sending a reading to receiving the command that
    /// answers it, µs.
    pub round_trip_p50_us: f64,
    /// 99th percentile.
    pub round_trip_p99_us: f64,
    /// Largest.
    pub round_trip_max_us: f64,
    /// Jitter of the round trip: p99 minus p50, µs.
    pub round_trip_jitter_us: f64,
    /// Commands handed to the sender.
    pub commands: u64,
    /// Commands replaced by a newer one before the sender published them.
    pub commands_superseded: u64,
    /// Periods without a usable reading: none yet, or the newest older than
    /// `io.max_reading_age_ms`.
    pub stale_periods: u64,
    /// Sequence gaps beyond `io.max_missed`.
    pub gap_events: u64,
    /// Periods with the node's watchdog tripped on this loop's commands.
    pub watchdog_periods: u64,
    /// Periods held at 0 V because the newest reading was older than `io.command_hold_ms`.
    #[serde(default)]
    pub late_periods: u64,
    /// The node's fault bits in its latest reading (`io::faults`).
    pub node_faults: u16,
    /// The link's most recent fault ("" if none yet): no_reading, stale, gap, watchdog.
    pub last_fault: String,
}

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

/// The supervisor's heartbeat.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Heartbeat {
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// The sending supervisor's session epoch.
    #[serde(default)]
    pub epoch: u64,
    /// Increasing counter.
    pub seq: u64,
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
    /// Patient mass, kg.
    pub patient_mass_kg: f64,
    /// Active fault cause, if any.
    pub fault: Option<String>,
    /// Active controller as reported by the loop.
    pub controller: Option<ControllerKind>,
    /// Loop flags of the last sample.
    pub loop_flags: u32,
    /// The setpoint profile running (sine or chirp), if any; absent in older payloads.
    #[serde(default)]
    pub profile: Option<String>,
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
    /// "command", "transition" or "fault".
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

/// Decodes a JSON payload and checks its version.
pub fn decode<T: for<'de> Deserialize<'de> + Versioned>(bytes: &[u8]) -> Result<T, String> {
    let v: T = serde_json::from_slice(bytes).map_err(|e| format!("malformed payload: {e}"))?;
    if v.version() != PROTOCOL_VERSION {
        return Err(format!(
            "protocol version {} is not the supported {PROTOCOL_VERSION}",
            v.version()
        ));
    }
    Ok(v)
}

/// Encodes a payload as JSON.
pub fn encode<T: Serialize>(v: &T) -> Vec<u8> {
    serde_json::to_vec(v).unwrap_or_default()
}

/// What a lifecycle line says.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Lifecycle {
    /// The service is up: its subscriptions and signal handlers are in place.
    Ready,
    /// The service has stopped cleanly (its closing report).
    Stopped,
}

/// The one JSON line a service prints on stdout when it is up (`ready`, which launchers and
/// tests wait for) and, for some, when it stops (`stopped`, with a closing report): the event,
/// the service, its unit and process id, and what is particular to it (`details`, flattened:
/// the control loop's `rate_hz`, `rt` grant and `state`, the supervisor's `epoch`, the
/// viewer's `recording` ...).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ServiceLine {
    /// Ready or stopped.
    pub event: Lifecycle,
    /// `control-loop`, `supervisor`, `viewer`, `router`, `bws-up`.
    pub service: String,
    /// The unit served, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub unit: Option<String>,
    /// The process id.
    pub pid: u32,
    /// The rest of the line.
    #[serde(flatten)]
    pub details: serde_json::Map<String, serde_json::Value>,
}

impl ServiceLine {
    /// A line of this process for `service`; `details` must be a JSON object (anything else is
    /// left out).
    pub fn new(
        event: Lifecycle,
        service: &str,
        unit: Option<&str>,
        details: serde_json::Value,
    ) -> Self {
        ServiceLine {
            event,
            service: service.to_string(),
            unit: unit.map(str::to_string),
            pid: std::process::id(),
            details: match details {
                serde_json::Value::Object(m) => m,
                _ => serde_json::Map::new(),
            },
        }
    }
}

/// Payloads with a protocol version.
pub trait Versioned {
    /// The payload's version field.
    fn version(&self) -> u32;
}

macro_rules! versioned {
    ($($t:ty),*) => { $(impl Versioned for $t { fn version(&self) -> u32 { self.version } })* };
}
versioned!(
    SampleBatch,
    LoopStats,
    Setpoint,
    Heartbeat,
    ControllerRequest,
    ControllerReply,
    PatientCommand,
    LoopCommand,
    LowerCommand,
    SimFault,
    Status,
    CommandReply,
    AuditEvent
);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reason_is_its_snake_case_name_and_an_unknown_one_is_other() {
        for r in [
            Reason::Malformed,
            Reason::LimitExceeded,
            Reason::RequestIdReused,
            Reason::Busy,
        ] {
            let text = serde_json::to_string(&r).expect("json");
            assert_eq!(text, format!("\"{}\"", r.as_str()));
            assert_eq!(serde_json::from_str::<Reason>(&text).expect("back"), r);
        }
        assert_eq!(
            serde_json::from_str::<Reason>("\"overheated\"").expect("other"),
            Reason::Other
        );
    }

    #[test]
    fn a_controller_kind_has_one_spelling_out_and_two_in() {
        for k in ControllerKind::ALL {
            let text = serde_json::to_string(&k).expect("json");
            assert_eq!(text, format!("\"{}\"", k.name()));
            assert_eq!(
                serde_json::from_str::<ControllerKind>(&text).expect("back"),
                k
            );
            assert_eq!(k.name().parse::<ControllerKind>(), Ok(k));
        }
        assert_eq!(
            serde_json::from_str::<ControllerKind>("\"2dof\"").ok(),
            Some(ControllerKind::TwoDof)
        );
        assert_eq!("2dof".parse::<ControllerKind>(), Ok(ControllerKind::TwoDof));
        let e = "lqr".parse::<ControllerKind>().expect_err("lqr");
        assert!(
            e.contains("lqr") && e.contains("twodof") && e.contains("pid"),
            "{e}"
        );
        assert!(serde_json::from_str::<ControllerKind>("\"PID\"").is_err());
    }

    #[test]
    fn round_trip_and_version_check() {
        let s = Setpoint {
            version: PROTOCOL_VERSION,
            epoch: 9,
            seq: 3,
            force_n: 220.5,
        };
        let back: Setpoint = decode(&encode(&s)).expect("decode");
        assert_eq!(back, s);
        let old = br#"{"version":0,"seq":1,"force_n":1.0}"#;
        assert!(decode::<Setpoint>(old)
            .expect_err("version")
            .contains("version"));
        assert!(decode::<Setpoint>(b"{")
            .expect_err("malformed")
            .contains("malformed"));
        assert_eq!(keys::samples("u1"), "bws/u1/loop/samples");
        assert_eq!(
            flags::names(flags::SENSOR_FAULT | flags::SATURATED),
            vec!["sensor_fault", "saturated"]
        );
        let json = serde_json::to_string(&LoopState::MotorStopped).expect("json");
        assert_eq!(json, "\"motor_stopped\"");
    }
}
