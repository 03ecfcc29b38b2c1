//! Service sections: `[loop]`, `[limits]`, `[sea]`, `[patient]`, `[zenoh]`.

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
}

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

/// `[zenoh]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct RawZenoh {
    pub mode: String,
    pub multicast_scouting: bool,
    pub control_loop_listen: String,
    pub supervisor_listen: String,
    pub viewer_listen: String,
    pub routers: Vec<String>,
    #[serde(default)]
    pub router_listen: Vec<String>,
    #[serde(default)]
    pub launch_router: bool,
    /// Peer mode: where the I/O node listens (with `hardware.kind = "io_node"`).
    #[serde(default = "default_io_node_listen")]
    pub io_node_listen: String,
    #[serde(default)]
    pub security: RawSecurity,
}

fn default_io_node_listen() -> String {
    "tcp/127.0.0.1:7450".into()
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
        }
    }
}

impl IoConfig {
    /// The node's period, s.
    pub fn node_dt_s(&self) -> f64 {
        1.0 / self.node_rate_hz
    }
}

/// Checks `[io]`; the error names the key.
pub fn validate_io(io: &IoConfig) -> Result<(), ConfigError> {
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

/// `[zenoh.security]` as written.
#[derive(Debug, Clone, Deserialize, Default)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct RawSecurity {
    #[serde(default)]
    pub tls: bool,
    #[serde(default)]
    pub auth: bool,
    #[serde(default)]
    pub certs_dir: String,
    #[serde(default)]
    pub acl_file: String,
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
    /// Cable force the arrest pays out above (the drive's estimate), % of body weight.
    pub peak_force_pct_bw: f64,
    /// Fastest lowering the loop accepts, m/s.
    pub max_lower_rate_m_per_s: f64,
    /// Lowering ends (the winch holds) when the cable force is below this: on the floor, N.
    pub lowered_force_n: f64,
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

/// The bws services, for their Zenoh endpoints and identities.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Service {
    /// The control loop.
    ControlLoop,
    /// The supervisor.
    Supervisor,
    /// The viewer.
    Viewer,
    /// The I/O node (`bws-sea-node`, or a unit's firmware).
    IoNode,
}

impl Service {
    /// The role name: the user name it logs in with and its certificate's common name.
    pub fn name(self) -> &'static str {
        match self {
            Service::ControlLoop => "control-loop",
            Service::Supervisor => "supervisor",
            Service::Viewer => "viewer",
            Service::IoNode => "io-node",
        }
    }
}

/// Validated `[zenoh.security]`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Security {
    /// Mutual TLS on every link.
    pub tls: bool,
    /// User/password authentication.
    pub auth: bool,
    /// Certificates and passwords (config/zenoh/make-certs.sh).
    pub certs_dir: std::path::PathBuf,
    /// The router's access-control rules (None = no access control).
    pub acl_file: Option<std::path::PathBuf>,
}

/// Validated `[zenoh]`: the deployment's topology.
#[derive(Debug, Clone, PartialEq)]
pub struct ZenohSettings {
    /// "peer" or "client".
    pub mode: String,
    /// Multicast scouting on or off.
    pub multicast_scouting: bool,
    /// Listen endpoint of each service in peer mode.
    pub control_loop_listen: String,
    /// Supervisor's listen endpoint.
    pub supervisor_listen: String,
    /// Viewer's listen endpoint.
    pub viewer_listen: String,
    /// Routers for client mode.
    pub routers: Vec<String>,
    /// Where `bws router` listens.
    pub router_listen: Vec<String>,
    /// `bws up` starts a router first.
    pub launch_router: bool,
    /// The I/O node's listen endpoint in peer mode.
    pub io_node_listen: String,
    /// The deployment has an I/O node (`hardware.kind = "io_node"`): peers connect to it.
    pub io_node: bool,
    /// TLS, authentication, access control.
    pub security: Security,
}

impl ZenohSettings {
    /// The listen endpoint of service `s` in peer mode.
    pub fn listen_of(&self, s: Service) -> &str {
        match s {
            Service::ControlLoop => &self.control_loop_listen,
            Service::Supervisor => &self.supervisor_listen,
            Service::Viewer => &self.viewer_listen,
            Service::IoNode => &self.io_node_listen,
        }
    }
}

/// `Ok` when `ok` holds, else the error naming `key`, its value and the rule it breaks.
pub(crate) fn require(
    ok: bool,
    key: &str,
    value: impl std::fmt::Display,
    rule: &str,
) -> Result<(), ConfigError> {
    if ok {
        Ok(())
    } else {
        Err(invalid(key, value, rule))
    }
}

/// Checks a Zenoh endpoint's form (`proto/host:port`).
pub fn check_endpoint(key: &str, ep: &str) -> Result<(), ConfigError> {
    let ok = ep.split_once('/').is_some_and(|(proto, addr)| {
        !proto.is_empty()
            && addr
                .rsplit_once(':')
                .is_some_and(|(h, p)| !h.is_empty() && p.parse::<u16>().is_ok())
    });
    if ok {
        Ok(())
    } else {
        Err(invalid(key, ep, "must look like tcp/127.0.0.1:7447"))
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
    Ok(())
}

pub(crate) fn validate_zenoh(z: &RawZenoh) -> Result<ZenohSettings, ConfigError> {
    if z.mode != "peer" && z.mode != "client" {
        return Err(invalid(
            "zenoh.mode",
            &z.mode,
            "must be \"peer\" or \"client\"",
        ));
    }
    check_endpoint("zenoh.control_loop_listen", &z.control_loop_listen)?;
    check_endpoint("zenoh.supervisor_listen", &z.supervisor_listen)?;
    check_endpoint("zenoh.viewer_listen", &z.viewer_listen)?;
    check_endpoint("zenoh.io_node_listen", &z.io_node_listen)?;
    for ep in &z.routers {
        check_endpoint("zenoh.routers", ep)?;
    }
    for ep in &z.router_listen {
        check_endpoint("zenoh.router_listen", ep)?;
    }
    if z.mode == "client" && z.routers.is_empty() {
        return Err(invalid(
            "zenoh.routers",
            "[]",
            "client mode needs at least one router endpoint",
        ));
    }
    if z.launch_router && z.mode != "client" {
        return Err(invalid(
            "zenoh.launch_router",
            "true",
            "needs zenoh.mode = \"client\" (in peer mode there is no router to start)",
        ));
    }
    let sec = &z.security;
    if z.mode == "client" && !sec.acl_file.is_empty() && !sec.auth {
        // The rules are by role, and the role is the login: without logins the router matches
        // no rule and denies every message, silently (a session just never gets an answer).
        return Err(invalid(
            "zenoh.security.acl_file",
            &sec.acl_file,
            "needs zenoh.security.auth = true in client mode (its rules name login roles; \
             without logins the router denies everything); set acl_file = \"\" to run without access control",
        ));
    }
    for (key, on) in [
        ("zenoh.security.tls", sec.tls),
        ("zenoh.security.auth", sec.auth),
    ] {
        if on && z.mode != "client" {
            return Err(invalid(
                key,
                "true",
                "needs zenoh.mode = \"client\": the services then reach each other only through \
                 the router, which enforces it",
            ));
        }
        if on && sec.certs_dir.is_empty() {
            return Err(invalid(
                "zenoh.security.certs_dir",
                "\"\"",
                "must name the folder made by config/zenoh/make-certs.sh",
            ));
        }
    }
    if sec.tls {
        for (key, list) in [
            ("zenoh.routers", &z.routers),
            ("zenoh.router_listen", &z.router_listen),
        ] {
            if let Some(ep) = list
                .iter()
                .find(|e| !e.starts_with("quic/") && !e.starts_with("tls/"))
            {
                return Err(invalid(
                    key,
                    ep,
                    "must be a quic/ (or tls/) endpoint when zenoh.security.tls = true",
                ));
            }
        }
    }
    Ok(ZenohSettings {
        mode: z.mode.clone(),
        multicast_scouting: z.multicast_scouting,
        control_loop_listen: z.control_loop_listen.clone(),
        supervisor_listen: z.supervisor_listen.clone(),
        viewer_listen: z.viewer_listen.clone(),
        routers: z.routers.clone(),
        router_listen: z.router_listen.clone(),
        launch_router: z.launch_router,
        io_node_listen: z.io_node_listen.clone(),
        io_node: false,
        security: Security {
            tls: sec.tls,
            auth: sec.auth,
            certs_dir: std::path::PathBuf::from(&sec.certs_dir),
            acl_file: (!sec.acl_file.is_empty()).then(|| std::path::PathBuf::from(&sec.acl_file)),
        },
    })
}

/// `[supervisor]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct RawSupervisor {
    pub max_support_n: f64,
    pub max_support_pct_bw: f64,
    pub pretension_n: f64,
    pub min_pretension_n: f64,
    pub default_rate_n_per_s: f64,
    pub max_rate_n_per_s: f64,
    pub accel_n_per_s2: f64,
    pub max_tracking_error_n: f64,
    pub max_tracking_error_s: f64,
    pub force_band_min_n: f64,
    pub force_band_max_n: f64,
    pub telemetry_timeout_ms: f64,
    pub estop_confirm_ms: f64,
    pub max_overruns_per_s: f64,
    pub heartbeat_hz: f64,
    pub tick_hz: f64,
    pub audit_path: String,
    pub max_lower_rate_m_per_s: f64,
    pub resume_height_m: f64,
    pub max_excitation_n: f64,
}

/// Validated `[supervisor]`.
#[derive(Debug, Clone, PartialEq)]
#[allow(missing_docs)]
pub struct SupervisorConfig {
    pub max_support_n: f64,
    pub max_support_pct_bw: f64,
    pub pretension_n: f64,
    pub min_pretension_n: f64,
    pub default_rate_n_per_s: f64,
    pub max_rate_n_per_s: f64,
    pub accel_n_per_s2: f64,
    pub max_tracking_error_n: f64,
    pub max_tracking_error_s: f64,
    pub force_band_min_n: f64,
    pub force_band_max_n: f64,
    pub telemetry_timeout_s: f64,
    /// How long an emergency stop is repeated to the loop while waiting for a sample that
    /// shows it, s.
    pub estop_confirm_s: f64,
    pub max_overruns_per_s: f64,
    pub heartbeat_hz: f64,
    pub tick_hz: f64,
    /// `None` = no audit file.
    pub audit_path: Option<String>,
    /// Fastest lowering a therapist may command after a fall, m/s.
    pub max_lower_rate_m_per_s: f64,
    /// `resume` after a fall needs the loop's harness estimate within this of where the
    /// session started (the patient stands again), m.
    pub resume_height_m: f64,
    /// Largest peak of an identification excitation around the operating point, N.
    pub max_excitation_n: f64,
}

pub(crate) fn validate_supervisor(
    s: &RawSupervisor,
    limits: &Limits,
) -> Result<SupervisorConfig, ConfigError> {
    let max_support = pos("supervisor.max_support_n", s.max_support_n)?;
    if max_support > limits.max_setpoint_n {
        return Err(invalid(
            "supervisor.max_support_n",
            max_support,
            format!(
                "must not exceed limits.max_setpoint_n = {}",
                limits.max_setpoint_n
            ),
        ));
    }
    let pct = pos("supervisor.max_support_pct_bw", s.max_support_pct_bw)?;
    if pct > 100.0 {
        return Err(invalid(
            "supervisor.max_support_pct_bw",
            pct,
            "must be <= 100",
        ));
    }
    let pre = pos("supervisor.pretension_n", s.pretension_n)?;
    let min_pre = pos("supervisor.min_pretension_n", s.min_pretension_n)?;
    require(
        min_pre <= pre,
        "supervisor.min_pretension_n",
        min_pre,
        "must not exceed supervisor.pretension_n",
    )?;
    require(
        pre < max_support,
        "supervisor.pretension_n",
        pre,
        "must be below supervisor.max_support_n",
    )?;
    let rate = pos("supervisor.default_rate_n_per_s", s.default_rate_n_per_s)?;
    let max_rate = pos("supervisor.max_rate_n_per_s", s.max_rate_n_per_s)?;
    require(
        rate <= max_rate,
        "supervisor.default_rate_n_per_s",
        rate,
        "must not exceed supervisor.max_rate_n_per_s",
    )?;
    let band_min = nonneg("supervisor.force_band_min_n", s.force_band_min_n)?;
    let band_max = pos("supervisor.force_band_max_n", s.force_band_max_n)?;
    require(
        band_min < band_max,
        "supervisor.force_band_min_n",
        band_min,
        "must be below supervisor.force_band_max_n",
    )?;
    require(
        band_max >= max_support,
        "supervisor.force_band_max_n",
        band_max,
        "must be at least supervisor.max_support_n",
    )?;
    let hz = |key: &str, v: f64| -> Result<f64, ConfigError> {
        let v = pos(key, v)?;
        if v > 1000.0 {
            return Err(invalid(key, v, "must be within 1..=1000"));
        }
        Ok(v)
    };
    Ok(SupervisorConfig {
        max_support_n: max_support,
        max_support_pct_bw: pct,
        pretension_n: pre,
        min_pretension_n: min_pre,
        default_rate_n_per_s: rate,
        max_rate_n_per_s: max_rate,
        accel_n_per_s2: pos("supervisor.accel_n_per_s2", s.accel_n_per_s2)?,
        max_tracking_error_n: pos("supervisor.max_tracking_error_n", s.max_tracking_error_n)?,
        max_tracking_error_s: pos("supervisor.max_tracking_error_s", s.max_tracking_error_s)?,
        force_band_min_n: band_min,
        force_band_max_n: band_max,
        telemetry_timeout_s: pos("supervisor.telemetry_timeout_ms", s.telemetry_timeout_ms)?
            / 1000.0,
        estop_confirm_s: pos("supervisor.estop_confirm_ms", s.estop_confirm_ms)? / 1000.0,
        max_lower_rate_m_per_s: pos(
            "supervisor.max_lower_rate_m_per_s",
            s.max_lower_rate_m_per_s,
        )?,
        resume_height_m: pos("supervisor.resume_height_m", s.resume_height_m)?,
        max_excitation_n: {
            let v = pos("supervisor.max_excitation_n", s.max_excitation_n)?;
            require(
                v < s.max_tracking_error_n,
                "supervisor.max_excitation_n",
                v,
                "must be below supervisor.max_tracking_error_n (the excitation alone would \
                 trip the tracking monitor)",
            )?;
            v
        },
        max_overruns_per_s: pos("supervisor.max_overruns_per_s", s.max_overruns_per_s)?,
        heartbeat_hz: hz("supervisor.heartbeat_hz", s.heartbeat_hz)?,
        tick_hz: if s.heartbeat_hz > s.tick_hz {
            // The heartbeat goes out on a tick: it cannot be faster.
            return Err(invalid(
                "supervisor.heartbeat_hz",
                s.heartbeat_hz,
                format!(
                    "must not exceed supervisor.tick_hz = {} (heartbeats are sent on ticks)",
                    s.tick_hz
                ),
            ));
        } else {
            hz("supervisor.tick_hz", s.tick_hz)?
        },
        audit_path: if s.audit_path.is_empty() {
            None
        } else {
            Some(s.audit_path.clone())
        },
    })
}

/// `[viewer]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct RawViewer {
    pub mode: String,
    pub recordings_dir: String,
    pub live_url: String,
}

/// Validated `[viewer]`.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewerConfig {
    /// Save a recording file.
    pub save: bool,
    /// Stream to a live viewer.
    pub live: bool,
    /// Folder for recordings.
    pub recordings_dir: String,
    /// gRPC proxy URL of the live viewer.
    pub live_url: String,
}

pub(crate) fn validate_viewer(v: &RawViewer) -> Result<ViewerConfig, ConfigError> {
    let (save, live) = match v.mode.as_str() {
        "save" => (true, false),
        "live" => (false, true),
        "both" => (true, true),
        other => {
            return Err(invalid(
                "viewer.mode",
                other,
                "must be \"save\", \"live\" or \"both\"",
            ))
        }
    };
    if v.recordings_dir.is_empty() {
        return Err(invalid(
            "viewer.recordings_dir",
            "\"\"",
            "must name a folder",
        ));
    }
    if !(v.live_url.starts_with("rerun+http://") || v.live_url.starts_with("rerun+https://")) {
        return Err(invalid(
            "viewer.live_url",
            &v.live_url,
            "must look like rerun+http://127.0.0.1:9876/proxy",
        ));
    }
    Ok(ViewerConfig {
        save,
        live,
        recordings_dir: v.recordings_dir.clone(),
        live_url: v.live_url.clone(),
    })
}
