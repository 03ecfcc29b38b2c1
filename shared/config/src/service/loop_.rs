//! `[loop]`, `[limits]`, `[hardware]`, `[io]` and `[fall]`: the control loop's own sections.

use super::*;
use crate::{invalid, nonneg, pos, within, ConfigError};
use serde::Deserialize;

/// `[loop]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct RawLoop {
    pub unit: String,
    pub rate_hz: f64,
    pub heartbeat_timeout_ms: f64,
    pub unloaded_threshold_n: f64,
    pub batch_max_samples: usize,
    pub drain_period_ms: u64,
    pub queue_capacity: usize,
    pub sched_fifo_priority: i32,
    pub cpu_affinity: i32,
    pub lock_memory: bool,
    #[serde(default)]
    pub cpu_dma_latency_us: Option<i32>,
    #[serde(default = "default_history_s")]
    pub history_s: f64,
}

fn default_history_s() -> f64 {
    20.0
}

/// What the loop runs against: `[hardware] kind`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum HardwareKind {
    /// The simulated SEA and patient inside the loop's process (the default: simplest and
    /// fastest, one process less).
    #[default]
    Simulated,
    /// A remote I/O node over Zenoh (`bws/<unit>/io/reading` and `.../io/command`): a real
    /// unit's node, or the simulated SEA as its own process (`bws-sea-node`).
    IoNode,
}

impl HardwareKind {
    /// Its name in the configuration.
    pub fn name(self) -> &'static str {
        match self {
            HardwareKind::Simulated => "simulated",
            HardwareKind::IoNode => "io_node",
        }
    }
}

/// `[hardware]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HardwareConfig {
    /// `"simulated"` or `"io_node"`.
    pub kind: HardwareKind,
}

/// `[io]`: the I/O node link (see `bws_messages::io`), read as written and checked in place
/// by [`validate_io`].
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IoConfig {
    /// The node's period rate, Hz (`bws-sea-node`; a real node has its own).
    pub node_rate_hz: f64,
    /// The node's command watchdog: no valid command within it → 0 V and a fault, ms.
    pub watchdog_ms: f64,
    /// The longest the node drives a command without a fresher one (then 0 V, no fault), ms.
    pub command_hold_ms: f64,
    /// The node's output range, ±V: commands beyond it are clamped on the node too.
    pub output_range_v: f64,
    /// The node refuses a command that answers a reading more than this many readings older
    /// than its newest (a command delayed in the network).
    pub max_answer_lag: u32,
    /// The loop: a reading older than this is a sensor fault (hold), ms.
    pub max_reading_age_ms: f64,
    /// The loop: more missed readings than this between two received ones is a sensor fault.
    pub max_missed: u32,
    /// Motor encoder counts per revolution the node reports (0: the node has no encoder).
    pub encoder_counts_per_rev: u32,
    /// How long the loop waits at start for the node's first reading, s.
    pub connect_timeout_s: f64,
    /// SCHED_FIFO priority of Zenoh's link threads (receive, transmit, and the connector's and
    /// acceptor's that watch the sockets) in the loop and the node (0 = left as Zenoh makes
    /// them): the link's readings and commands pass through them.
    pub link_fifo_priority: i32,
}

impl Default for IoConfig {
    fn default() -> Self {
        IoConfig {
            node_rate_hz: 1000.0,
            watchdog_ms: 50.0,
            command_hold_ms: 5.0,
            output_range_v: 10.0,
            max_answer_lag: 20,
            max_reading_age_ms: 10.0,
            max_missed: 5,
            encoder_counts_per_rev: 4096,
            connect_timeout_s: 10.0,
            link_fifo_priority: 70,
        }
    }
}

impl IoConfig {
    /// The node's period, s.
    pub fn node_dt_s(&self) -> f64 {
        1.0 / self.node_rate_hz
    }
}

/// Checks `[io]` (`loop_fifo_priority`: `loop.sched_fifo_priority`, which the link's threads
/// must stay below); the error names the key.
pub fn validate_io(io: &IoConfig, loop_fifo_priority: i32) -> Result<(), ConfigError> {
    within("io.link_fifo_priority", io.link_fifo_priority, 0..=99)?;
    require(
        loop_fifo_priority == 0 || io.link_fifo_priority < loop_fifo_priority,
        "io.link_fifo_priority",
        io.link_fifo_priority,
        &format!(
            "must be below loop.sched_fifo_priority = {loop_fifo_priority}: the loop's period \
             must preempt the link's threads"
        ),
    )?;
    within("io.node_rate_hz", io.node_rate_hz, 100.0..=20_000.0)?;
    pos("io.watchdog_ms", io.watchdog_ms)?;
    pos("io.output_range_v", io.output_range_v)?;
    pos("io.max_reading_age_ms", io.max_reading_age_ms)?;
    pos("io.connect_timeout_s", io.connect_timeout_s)?;
    require(
        io.max_answer_lag >= 1,
        "io.max_answer_lag",
        io.max_answer_lag,
        "must be at least 1 (a command answers the newest reading or an older one)",
    )?;
    require(
        io.watchdog_ms >= 2000.0 / io.node_rate_hz,
        "io.watchdog_ms",
        io.watchdog_ms,
        &format!(
            "must span at least two node periods ({} ms at io.node_rate_hz = {})",
            2000.0 / io.node_rate_hz,
            io.node_rate_hz
        ),
    )?;
    pos("io.command_hold_ms", io.command_hold_ms)?;
    require(
        io.command_hold_ms <= io.watchdog_ms,
        "io.command_hold_ms",
        io.command_hold_ms,
        &format!("must not exceed io.watchdog_ms = {}", io.watchdog_ms),
    )?;
    Ok(())
}

/// The hardest command the servo input takes, V: no configuration may exceed it.
pub const SERVO_INPUT_LIMIT_V: f64 = 10.0;

/// Validated `[loop]`.
#[derive(Debug, Clone, PartialEq)]
#[allow(missing_docs)]
pub struct LoopConfig {
    pub unit: String,
    pub rate_hz: f64,
    pub heartbeat_timeout_s: f64,
    pub unloaded_threshold_n: f64,
    pub batch_max_samples: usize,
    pub drain_period_ms: u64,
    pub queue_capacity: usize,
    /// 0 = do not ask.
    pub sched_fifo_priority: i32,
    /// `None` = do not pin.
    pub cpu_affinity: Option<usize>,
    pub lock_memory: bool,
    /// PM QoS CPU wake-up latency to hold while the loop runs, µs; `None` = leave alone.
    pub cpu_dma_latency_us: Option<i32>,
    /// How many seconds of published samples the loop keeps for `bws/<unit>/loop/history`
    /// (a viewer that starts records them first), s; 0 = none.
    pub history_s: f64,
}

impl LoopConfig {
    /// Control period, s.
    pub fn dt_s(&self) -> f64 {
        1.0 / self.rate_hz
    }
}

/// `[limits]`: read as written, checked in place by [`validate_limits`].
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct Limits {
    pub max_command_v: f64,
    pub max_force_n: f64,
    pub min_plausible_n: f64,
    pub max_plausible_n: f64,
    pub max_setpoint_n: f64,
    /// Hard slew limit of the loop's reference, N/s: a setpoint jump becomes a ramp.
    pub max_setpoint_rate_n_per_s: f64,
    /// Travel of the spring's displacement sensor, m: the end of its range is not a force.
    pub sensor_range_m: f64,
    /// Fastest change of the reading the spring can make, N/s.
    pub max_force_rate_n_per_s: f64,
    /// Predicted force change with an unchanged reading that means a stuck sensor, N.
    pub stuck_force_n: f64,
    /// Largest distance between the measured force and the motor model's prediction, N.
    pub max_residual_n: f64,
    /// Time constant with which the residual's baseline follows slow motion, s.
    pub residual_window_s: f64,
    /// Below this force, with the motor winding in, the cable is slack, N.
    pub slack_force_n: f64,
    /// How long the slack condition must last, ms.
    pub slack_time_ms: f64,
}

impl Limits {
    /// How long the slack condition must last, s.
    pub fn slack_time_s(&self) -> f64 {
        self.slack_time_ms / 1000.0
    }
}

/// `[fall]`: detection and arrest in the loop; read as written, checked in place by
/// [`validate_fall`].
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct FallConfig {
    pub enabled: bool,
    /// Downward harness speed above which a fall is possible, m/s.
    pub speed_m_per_s: f64,
    /// Drop below the harness' slow baseline above which a fall is possible, m.
    pub drop_m: f64,
    /// Downward acceleration above which a fall is possible, m/s².
    pub accel_m_per_s2: f64,
    /// Bandwidth of the harness-motion estimator, Hz.
    pub filter_hz: f64,
    /// Time constant of the harness' baseline, s.
    pub baseline_s: f64,
    /// Gain of the arrest's cable-position hold, V per metre of cable.
    pub hold_gain_v_per_m: f64,
    /// Cable force the catch regulates to while the body decelerates, % of body weight.
    pub catch_force_pct_bw: f64,
    /// Share of the body's descent speed the catch pays out at (0: the winch holds and the
    /// cable takes the impact; 1: the stretch stays and only the force loop catches).
    pub catch_payout_share: f64,
    /// While catching, the winch winds in the spring's travel left at this rate, 1/s (0: no
    /// take-up, the catch of bws before issue 24).
    pub catch_take_up_per_s: f64,
    /// Cable force the arrest pays out above (the drive's estimate), % of body weight.
    pub peak_force_pct_bw: f64,
    /// Fastest lowering the loop accepts, m/s.
    pub max_lower_rate_m_per_s: f64,
    /// Lowering ends (the winch holds) when the cable force is below this: on the floor, N.
    pub lowered_force_n: f64,
    /// The fall limit a session starts with: how far below its standing height the harness
    /// may go before the loop holds, m.
    pub default_limit_m: f64,
    /// The smallest and largest fall limit a therapist may set, m.
    pub min_limit_m: f64,
    #[allow(missing_docs)]
    pub max_limit_m: f64,
    /// Time constant of the standing height (the harness height's slow mean while the loop
    /// carries the patient), s.
    pub standing_s: f64,
}

impl FallConfig {
    /// Whether `limit_m` is a fall limit a therapist may set.
    pub fn limit_allowed(&self, limit_m: f64) -> bool {
        limit_m >= self.min_limit_m && limit_m <= self.max_limit_m
    }
}

pub(crate) fn validate_loop(l: &RawLoop) -> Result<LoopConfig, ConfigError> {
    if l.unit.is_empty()
        || !l
            .unit
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
    {
        return Err(invalid(
            "loop.unit",
            &l.unit,
            "must be non-empty ASCII letters, digits, '-' or '_' (it is a Zenoh key chunk)",
        ));
    }
    let rate = within(
        "loop.rate_hz",
        pos("loop.rate_hz", l.rate_hz)?,
        100.0..=20_000.0,
    )?;
    within("loop.batch_max_samples", l.batch_max_samples, 1..=1000)?;
    within("loop.drain_period_ms", l.drain_period_ms, 1..=1000)?;
    within("loop.queue_capacity", l.queue_capacity, 64..=1 << 22)?;
    let history_s = within("loop.history_s", l.history_s, 0.0..=300.0)?;
    if !(0..=99).contains(&l.sched_fifo_priority) {
        return Err(invalid(
            "loop.sched_fifo_priority",
            l.sched_fifo_priority,
            "must be 0 (off) or 1..=99",
        ));
    }
    if l.cpu_affinity < -1 {
        return Err(invalid(
            "loop.cpu_affinity",
            l.cpu_affinity,
            "must be -1 (off) or a CPU index",
        ));
    }
    Ok(LoopConfig {
        unit: l.unit.clone(),
        rate_hz: rate,
        heartbeat_timeout_s: pos("loop.heartbeat_timeout_ms", l.heartbeat_timeout_ms)? / 1000.0,
        unloaded_threshold_n: nonneg("loop.unloaded_threshold_n", l.unloaded_threshold_n)?,
        batch_max_samples: l.batch_max_samples,
        drain_period_ms: l.drain_period_ms,
        queue_capacity: l.queue_capacity,
        sched_fifo_priority: l.sched_fifo_priority,
        cpu_affinity: usize::try_from(l.cpu_affinity).ok(),
        lock_memory: l.lock_memory,
        history_s,
        cpu_dma_latency_us: match l.cpu_dma_latency_us {
            None | Some(-1) => None,
            Some(us) if us >= 0 => Some(us),
            Some(us) => {
                return Err(invalid(
                    "loop.cpu_dma_latency_us",
                    us,
                    "must be -1 (leave alone) or a latency >= 0 µs",
                ))
            }
        },
    })
}

/// Checks `[limits]`; the error names the key.
pub fn validate_limits(l: &Limits) -> Result<(), ConfigError> {
    let v = pos("limits.max_command_v", l.max_command_v)?;
    if v > SERVO_INPUT_LIMIT_V {
        return Err(invalid(
            "limits.max_command_v",
            v,
            format!("must be <= {SERVO_INPUT_LIMIT_V} V, the servo's input range"),
        ));
    }
    let lo = crate::fin("limits.min_plausible_n", l.min_plausible_n)?;
    let hi = pos("limits.max_plausible_n", l.max_plausible_n)?;
    require(
        lo < hi,
        "limits.min_plausible_n",
        lo,
        "must be below limits.max_plausible_n",
    )?;
    let fmax = pos("limits.max_force_n", l.max_force_n)?;
    require(
        fmax <= hi,
        "limits.max_force_n",
        fmax,
        "must not exceed limits.max_plausible_n",
    )?;
    let smax = pos("limits.max_setpoint_n", l.max_setpoint_n)?;
    require(
        smax < fmax,
        "limits.max_setpoint_n",
        smax,
        "must be below limits.max_force_n",
    )?;
    pos("limits.max_residual_n", l.max_residual_n)?;
    pos("limits.stuck_force_n", l.stuck_force_n)?;
    pos(
        "limits.max_setpoint_rate_n_per_s",
        l.max_setpoint_rate_n_per_s,
    )?;
    pos("limits.sensor_range_m", l.sensor_range_m)?;
    pos("limits.max_force_rate_n_per_s", l.max_force_rate_n_per_s)?;
    pos("limits.residual_window_s", l.residual_window_s)?;
    pos("limits.slack_force_n", l.slack_force_n)?;
    pos("limits.slack_time_ms", l.slack_time_ms)?;
    Ok(())
}

/// Checks `[fall]`; the error names the key.
pub fn validate_fall(f: &FallConfig) -> Result<(), ConfigError> {
    let peak = pos("fall.peak_force_pct_bw", f.peak_force_pct_bw)?;
    require(
        peak > 100.0,
        "fall.peak_force_pct_bw",
        peak,
        "must be above 100 % (the arrest must be able to carry the whole body)",
    )?;
    let catch = pos("fall.catch_force_pct_bw", f.catch_force_pct_bw)?;
    require(
        catch > 100.0 && catch < peak,
        "fall.catch_force_pct_bw",
        catch,
        "must be above 100 % (to decelerate the body) and below fall.peak_force_pct_bw",
    )?;
    let share = nonneg("fall.catch_payout_share", f.catch_payout_share)?;
    require(
        share <= 1.0,
        "fall.catch_payout_share",
        share,
        "must be at most 1",
    )?;
    pos("fall.speed_m_per_s", f.speed_m_per_s)?;
    pos("fall.drop_m", f.drop_m)?;
    pos("fall.accel_m_per_s2", f.accel_m_per_s2)?;
    pos("fall.filter_hz", f.filter_hz)?;
    pos("fall.baseline_s", f.baseline_s)?;
    pos("fall.hold_gain_v_per_m", f.hold_gain_v_per_m)?;
    pos("fall.max_lower_rate_m_per_s", f.max_lower_rate_m_per_s)?;
    pos("fall.lowered_force_n", f.lowered_force_n)?;
    pos("fall.standing_s", f.standing_s)?;
    let take_up = nonneg("fall.catch_take_up_per_s", f.catch_take_up_per_s)?;
    require(
        take_up <= 100.0,
        "fall.catch_take_up_per_s",
        take_up,
        "must be at most 100 /s (the motor's own bandwidth is 29 rad/s)",
    )?;
    let min = pos("fall.min_limit_m", f.min_limit_m)?;
    require(
        min < f.max_limit_m,
        "fall.min_limit_m",
        min,
        "must be below fall.max_limit_m",
    )?;
    require(
        f.max_limit_m <= 1.0,
        "fall.max_limit_m",
        f.max_limit_m,
        "must be at most 1 m (a fall limit is centimetres below standing)",
    )?;
    require(
        f.limit_allowed(f.default_limit_m),
        "fall.default_limit_m",
        f.default_limit_m,
        "must be within fall.min_limit_m..=fall.max_limit_m",
    )?;
    Ok(())
}
