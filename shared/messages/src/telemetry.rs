//! Control loop → everyone: the loop's samples (in batches) and its statistics, with the
//! real-time grant, late periods, setpoint receipts and the I/O node link's figures.

use crate::ControllerKind;
use serde::{Deserialize, Serialize};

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
    /// How far the harness estimate is below the standing height, m (the fall limit applies
    /// to it; negative above), while the loop carries the patient.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub below_standing_m: Option<f64>,
}

impl Sample {
    /// A tracking sample with its sequence number, loop time, reference and measured force
    /// (error = reference - force), 0 V, no flags and none of the optional channels: what
    /// tests and tools build on (`Sample { harness_m: Some(z), ..Sample::tracking(..) }`).
    pub fn tracking(seq: u64, t_s: f64, reference_n: f64, force_n: f64) -> Sample {
        Sample {
            seq,
            t_s,
            reference_n,
            force_n,
            command_v: 0.0,
            error_n: reference_n - force_n,
            state: LoopState::Tracking,
            flags: 0,
            drive_force_n: None,
            harness_est_m: None,
            true_force_n: None,
            harness_m: None,
            below_standing_m: None,
        }
    }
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
    /// Median lateness over the interval since the previous report (about 1 s), µs: unlike
    /// the figures above (since the loop's start), it shows what the loop does now.
    #[serde(default)]
    pub lateness_recent_p50_us: f64,
    /// 99th percentile lateness over the interval since the previous report, µs.
    #[serde(default)]
    pub lateness_recent_p99_us: f64,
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
    /// The patient mass the loop holds, kg (null: none known).
    #[serde(default)]
    pub patient_mass_kg: Option<f64>,
    /// The fall limit the loop holds, m (null: none known).
    #[serde(default)]
    pub fall_limit_m: Option<f64>,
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
    /// Longest interval between two readings' arrivals, over the link's life, µs: a link or a
    /// node that stalled, whether or not readings were lost (at 1 kHz, about 1000 when well).
    #[serde(default)]
    pub arrival_gap_max_us: f64,
    /// The same since the previous report (about 1 s), µs.
    #[serde(default)]
    pub arrival_gap_recent_max_us: f64,
    /// Of the life's longest gap: the node's own clock across it (how far apart the node made
    /// the two readings), µs ([`crate::io::PathClock`]).
    #[serde(default)]
    pub arrival_gap_max_node_us: f64,
    /// Of the life's longest gap: the later reading's time on the path (the node's sender,
    /// Zenoh, the network, the loop's receive thread) beyond the path's fastest, µs.
    #[serde(default)]
    pub arrival_gap_max_path_us: f64,
    /// The same two of the recent longest gap, µs.
    #[serde(default)]
    pub arrival_gap_recent_node_us: f64,
    /// The recent longest gap's path delay, µs.
    #[serde(default)]
    pub arrival_gap_recent_path_us: f64,
    /// The node's fault bits in its latest reading (`io::faults`).
    pub node_faults: u16,
    /// The link's most recent fault ("" if none yet): no_reading, stale, gap, watchdog.
    pub last_fault: String,
}
