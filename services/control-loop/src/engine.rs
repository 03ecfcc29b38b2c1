//! One control period, without timing or I/O: what the real-time thread runs each tick.
//!
//! The engine owns the hardware, the active controller and its state, the setpoint filter, the
//! fault detectors and the hard limits. It is driven by [`crate::runner`] in real time and by
//! the offline reports (walking disturbance) as fast as the CPU goes; unit tests drive it
//! sample by sample.
//!
//! The safe reaction is always to hold the cable: 0 V on the velocity-controlled motor, so the
//! winch keeps whatever the cable carries. Never to drop to zero force, never to step it.
//! - Until the first accepted setpoint the loop holds (0 V, [`LoopState::AwaitingSetpoint`]),
//!   and reports the measured force as its reference: a loop that starts or restarts while a
//!   patient hangs in the harness does not pay the cable out.
//! - The reference the controller tracks moves toward the accepted setpoint at most at
//!   `limits.max_setpoint_rate_n_per_s`: any jump becomes a ramp.
//! - Takeover (first setpoint, fault reset, controller swap) is bumpless: the reference is
//!   seeded with the measured force and the controller state set to its equilibrium there
//!   (`u = 0` with `r = y`, [`DiscreteController::equilibrium`]).
//! - Setpoints and resets are followed from one supervisor epoch at a time (see
//!   `bws_messages`); the epoch changes only through a heartbeat after the followed
//!   supervisor's heartbeats stopped. An emergency stop is honoured from anyone.
//! - Detectors, each latching a flag and commanding 0 V in the sample that detects it:
//!   non-finite or implausible reading (`SENSOR_FAULT`), reading at the sensor's end of range
//!   (`SENSOR_SATURATED`), force above `limits.max_force_n` (`FORCE_LIMIT`), a reading that
//!   moves faster than the spring can (`SENSOR_RATE`; a drop to nothing that fast is a broken
//!   cable, `CABLE_SLACK`), an unchanged reading while the motor model says the cable moved
//!   (`SENSOR_STUCK`), a measured force that leaves the motor model's prediction
//!   (`MODEL_RESIDUAL`: offset drift, or a harness that moved beyond a body's motion), force
//!   near zero while the motor winds in (`CABLE_SLACK`), and the drive's own fault
//!   (`HARDWARE_FAULT`). Setpoints above `limits.max_setpoint_n`, negative or non-finite are
//!   ignored and counted. With a drive that reports its own cable-force estimate (motor
//!   current) the residual compares the sensor with it instead, which harness motion (walking,
//!   sitting down, standing up) cannot move.
//! - Fall detection and arrest ([`FallDetector`], `[fall]`), with a motor encoder: the harness
//!   height is the cable wound in minus the spring's stretch. A harness that descends fast,
//!   is well below its slow baseline and still accelerates downward is a fall: `FALL` is
//!   latched and the winch holds the cable where it was (a position hold on the encoder,
//!   paying out only while the drive's force estimate is above `fall.peak_force_pct_bw` of
//!   body weight), state `arrested`, until the supervisor lowers the patient
//!   ([`LoopEngine::lower`], state `lowering` down to `fall.lowered_force_n`) or resets
//!   (force tracking resumes bumplessly from the measured force).
//!
//! Latched faults stay until [`LoopEngine::reset_faults`]. If the supervisor's heartbeat is
//! older than the timeout the loop keeps tracking the last accepted setpoint (it does not drop
//! the patient) and raises `SUPERVISOR_LOST`.

use crate::hardware::{Hardware, Reading};
use bws_config::{Config, FallConfig, Limits};
use bws_control::{ControlError, ControllerState, DiscreteController, MotorModel};
use bws_messages::{flags, LoopState, Sample, Setpoint, MAX_SEQ_STEP};

/// A reading at or above this share of the sensor's range is at its end stop.
pub const SATURATION_SHARE: f64 = 0.999;
/// Most loop-period steps the fall estimator takes for one late reading.
pub const MAX_FALL_SUBSTEPS: f64 = 1000.0;
/// Time constant of the sensor-versus-drive force residual, s.
pub const DRIVE_RESIDUAL_TAU_S: f64 = 0.1;

/// Fixed settings of the engine.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EngineConfig {
    /// Control period, s.
    pub dt_s: f64,
    /// Hard limits and detector thresholds.
    pub limits: Limits,
    /// Supervisor heartbeat timeout, s.
    pub heartbeat_timeout_s: f64,
    /// "Unloaded" threshold for controller changes, N.
    pub unloaded_threshold_n: f64,
    /// Spring stiffness `K_s`, N/m: force per metre of cable.
    pub spring_n_per_m: f64,
    /// The motor-angle model of the model-based detectors, at rest.
    pub motor: MotorModel,
    /// Fall detection and arrest.
    pub fall: FallConfig,
    /// The patient's body weight, N (the arrest's force limit is a share of it).
    pub weight_n: f64,
    /// Cable speed per volt at steady state, m/s/V (`r / K_g · G(0)`).
    pub cable_speed_m_per_s_per_v: f64,
}

impl EngineConfig {
    /// The engine settings of a configuration (the one place they are built).
    pub fn from_config(cfg: &Config) -> Result<Self, ControlError> {
        let dt_s = cfg.loop_.dt_s();
        Ok(EngineConfig {
            dt_s,
            limits: cfg.limits,
            heartbeat_timeout_s: cfg.loop_.heartbeat_timeout_s,
            unloaded_threshold_n: cfg.loop_.unloaded_threshold_n,
            spring_n_per_m: cfg.plant.spring_n_per_m,
            motor: MotorModel::new(&cfg.plant, dt_s)?,
            fall: cfg.fall,
            weight_n: cfg.patient.weight_n(),
            cable_speed_m_per_s_per_v: cable_speed_per_volt(&cfg.plant)?,
        })
    }

    /// The force at the sensor's end of range, N.
    pub fn sensor_max_n(&self) -> f64 {
        self.limits.sensor_range_m * self.spring_n_per_m
    }
}

/// A command within `±max` V; a non-finite one is 0 V (the winch holds).
#[inline]
fn limited(u: f64, max: f64) -> f64 {
    if u.is_finite() {
        u.clamp(-max, max)
    } else {
        0.0
    }
}

/// Steady-state cable speed per volt, m/s/V: `r / K_g · G(0)`.
pub fn cable_speed_per_volt(p: &bws_control::SeaParams) -> Result<f64, ControlError> {
    Ok(p.winch_radius_m / p.gear_ratio * p.motor_tf()?.dc_gain())
}

/// The catch's admittance: cable speed per newton of force error, m/s/N. On the end stop
/// (15 kN/m) that closes the force loop at about 15 rad/s, inside the motor's 29 rad/s.
pub const CATCH_ADMITTANCE_M_PER_S_PER_N: f64 = 1e-3;
/// Longest catch before the winch holds, s (a fall at 30 % is caught in about 0.15 s).
pub const CATCH_MAX_S: f64 = 0.5;
/// Most cable the catch winds in before the winch holds, m.
pub const CATCH_MAX_WIND_M: f64 = 0.05;
/// Pay-out gain of the arrest above its force limit, V per N of excess (100 N: 1 V).
pub const ARREST_FORCE_GAIN_V_PER_N: f64 = 0.01;
/// Damping ratio of the harness-motion estimator.
pub const ESTIMATOR_DAMPING: f64 = 0.8;

/// The harness-motion estimator and fall test: a second-order state-variable filter on the
/// harness height (bandwidth `fall.filter_hz`) gives height, velocity and acceleration; a
/// first-order low-pass (`fall.baseline_s`) gives the baseline the drop is measured from.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FallDetector {
    /// Filtered height, m.
    pub z_m: f64,
    /// Velocity, m/s (up).
    pub v_m_per_s: f64,
    /// Acceleration, m/s² (up), low-passed at the same bandwidth.
    pub a_m_per_s2: f64,
    /// Slow baseline, m.
    pub baseline_m: f64,
}

impl FallDetector {
    /// At rest at height `z`.
    pub fn at(z: f64) -> Self {
        FallDetector {
            z_m: z,
            v_m_per_s: 0.0,
            a_m_per_s2: 0.0,
            baseline_m: z,
        }
    }

    /// Takes the height `z` of one period `dt`; returns whether it looks like a fall.
    pub fn update(&mut self, z: f64, dt: f64, c: &FallConfig) -> bool {
        let w = std::f64::consts::TAU * c.filter_hz;
        let a = w * w * (z - self.z_m) - 2.0 * ESTIMATOR_DAMPING * w * self.v_m_per_s;
        self.v_m_per_s += a * dt;
        self.z_m += self.v_m_per_s * dt;
        self.a_m_per_s2 += (a - self.a_m_per_s2) * (w * dt).min(1.0);
        self.baseline_m += (self.z_m - self.baseline_m) * (dt / c.baseline_s).min(1.0);
        -self.v_m_per_s > c.speed_m_per_s
            && self.baseline_m - self.z_m > c.drop_m
            && -self.a_m_per_s2 > c.accel_m_per_s2
    }
}

/// A caught fall: where the winch holds the cable, and the lowering under way.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Arrest {
    hold_cable_m: f64,
    /// Lowering speed, m/s (0: holding).
    lower_m_per_s: f64,
    /// Catching: the body's velocity from its momentum (cable force minus weight, the legs
    /// gone), m/s; `None` once it has stopped and the winch holds.
    catching_v_m_per_s: Option<f64>,
    /// How long the catch has lasted, s.
    catch_s: f64,
}

pub use bws_messages::ControllerKind;

/// Why a controller change was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SwapRefusal {
    /// The unit carries load: setpoint or force above the unloaded threshold.
    SupportingPatient,
    /// The new controller's sample time is not the loop's.
    WrongSampleTime,
}

/// The per-period logic.
pub struct LoopEngine<H: Hardware> {
    hw: H,
    ctl: DiscreteController,
    kind: ControllerKind,
    st: ControllerState,
    cfg: EngineConfig,
    /// The last accepted setpoint, N.
    target_n: f64,
    /// The slew-limited reference the controller tracks, N.
    reference_n: f64,
    awaiting: bool,
    epoch: Option<u64>,
    last_heartbeat_s: Option<f64>,
    last_seq: Option<u64>,
    /// Setpoints applied.
    pub accepted: u64,
    /// Setpoints ignored (stale, duplicate, out of order, out of limits, foreign).
    pub ignored: u64,
    /// Setpoints, heartbeats and resets of an epoch the loop does not follow.
    pub foreign: u64,
    latched: u32,
    pending: u32,
    seq: u64,
    last_force_n: f64,
    prev_reading_n: Option<f64>,
    state: LoopState,
    motor: MotorModel,
    last_command_v: f64,
    /// Cable position (model) when the reading last changed, m.
    stuck_anchor_m: f64,
    /// Baseline of the model residual, N.
    residual_base_n: f64,
    /// How long the slack condition has held, s.
    slack_s: f64,
    /// Cable wound in, m: the encoder's when the drive reports one, else the model's.
    cable_m: f64,
    encoder: bool,
    /// Low-passed sensor force minus the drive's estimate, N.
    drive_residual_n: Option<f64>,
    last_drive_n: Option<f64>,
    /// The harness height where the loop took over, m (the estimate is relative to it).
    harness_origin_m: f64,
    harness_est_m: Option<f64>,
    fall: FallDetector,
    arrest: Option<Arrest>,
}

impl<H: Hardware> LoopEngine<H> {
    /// An engine running `ctl` on `hw`; it holds (0 V) until its first accepted setpoint.
    pub fn new(hw: H, ctl: DiscreteController, kind: ControllerKind, cfg: EngineConfig) -> Self {
        LoopEngine {
            hw,
            ctl,
            kind,
            st: ControllerState::default(),
            cfg,
            target_n: 0.0,
            reference_n: 0.0,
            awaiting: true,
            epoch: None,
            last_heartbeat_s: None,
            last_seq: None,
            accepted: 0,
            ignored: 0,
            foreign: 0,
            latched: 0,
            pending: 0,
            seq: 0,
            last_force_n: 0.0,
            prev_reading_n: None,
            state: LoopState::AwaitingSetpoint,
            motor: cfg.motor,
            last_command_v: 0.0,
            stuck_anchor_m: 0.0,
            residual_base_n: 0.0,
            slack_s: 0.0,
            cable_m: 0.0,
            encoder: false,
            drive_residual_n: None,
            last_drive_n: None,
            harness_origin_m: 0.0,
            harness_est_m: None,
            fall: FallDetector::default(),
            arrest: None,
        }
    }

    /// The fall detector's state (for reports and tests).
    pub fn fall_detector(&self) -> &FallDetector {
        &self.fall
    }

    /// Lowers a caught patient at `rate_m_per_s` if `epoch` is the followed supervisor's and
    /// the loop holds a fall; `Err` says why not.
    pub fn lower(&mut self, epoch: u64, rate_m_per_s: f64) -> Result<(), &'static str> {
        if self.epoch != Some(epoch) {
            self.foreign += 1;
            return Err("foreign_epoch");
        }
        if !(rate_m_per_s > 0.0 && rate_m_per_s <= self.cfg.fall.max_lower_rate_m_per_s) {
            return Err("rate_out_of_range");
        }
        match self.arrest.as_mut() {
            Some(a) if self.latched & flags::FALL != 0 => {
                a.lower_m_per_s = rate_m_per_s;
                Ok(())
            }
            _ => Err("no_fall_arrested"),
        }
    }

    /// The raw harness height (cable minus stretch), m.
    fn harness_raw_m(&self, y: f64) -> f64 {
        self.cable_m - y.min(self.cfg.sensor_max_n()) / self.cfg.spring_n_per_m
    }

    /// The hardware (for reports that inspect the simulation).
    pub fn hardware(&self) -> &H {
        &self.hw
    }

    /// The reference the controller tracks now (slew-limited), N.
    pub fn setpoint_n(&self) -> f64 {
        self.reference_n
    }

    /// The last accepted setpoint, N.
    pub fn target_n(&self) -> f64 {
        self.target_n
    }

    /// Active controller.
    pub fn kind(&self) -> ControllerKind {
        self.kind
    }

    /// Current state.
    pub fn state(&self) -> LoopState {
        self.state
    }

    /// Latched fault flags.
    pub fn latched_faults(&self) -> u32 {
        self.latched
    }

    /// The supervisor epoch followed, if any.
    pub fn epoch(&self) -> Option<u64> {
        self.epoch
    }

    fn supervisor_lost(&self, t_s: f64) -> bool {
        self.last_heartbeat_s
            .is_none_or(|h| t_s - h > self.cfg.heartbeat_timeout_s)
    }

    /// A supervisor heartbeat of `epoch` at loop time `t_s`. A heartbeat of another epoch
    /// takes the loop over only when the followed epoch's heartbeats have stopped; returns
    /// whether it was followed.
    pub fn offer_heartbeat(&mut self, epoch: u64, t_s: f64) -> bool {
        if epoch == 0 {
            self.foreign += 1;
            return false;
        }
        match self.epoch {
            Some(e) if e == epoch => {}
            Some(_) if !self.supervisor_lost(t_s) => {
                self.foreign += 1;
                return false;
            }
            _ => {
                // No supervisor yet, or the followed one is silent: this one takes over.
                self.epoch = Some(epoch);
                self.last_seq = None;
            }
        }
        self.last_heartbeat_s = Some(t_s);
        true
    }

    /// Offers a setpoint; returns whether it was applied.
    pub fn offer_setpoint(&mut self, sp: Setpoint) -> bool {
        if self.epoch != Some(sp.epoch) {
            self.foreign += 1;
            self.ignored += 1;
            return false;
        }
        let fresh = self
            .last_seq
            .is_none_or(|l| sp.seq > l && sp.seq - l <= MAX_SEQ_STEP);
        let in_limits = sp.force_n.is_finite()
            && sp.force_n >= 0.0
            && sp.force_n <= self.cfg.limits.max_setpoint_n;
        if !fresh || (self.awaiting && self.prev_reading_n.is_none()) {
            // Stale, or nothing measured yet to take over at (the next one will do).
            self.ignored += 1;
            return false;
        }
        // The sequence number is consumed either way: a later setpoint must be newer.
        self.last_seq = Some(sp.seq);
        if !in_limits {
            self.ignored += 1;
            self.pending |= flags::SETPOINT_REJECTED;
            return false;
        }
        if self.awaiting {
            self.awaiting = false;
            self.take_over_here();
        }
        self.target_n = sp.force_n;
        self.accepted += 1;
        true
    }

    /// Bumpless takeover at the measured force: reference there, controller at equilibrium,
    /// detectors re-anchored.
    fn take_over_here(&mut self) {
        let f = self.last_force_n;
        self.reference_n = f;
        self.st = self.ctl.equilibrium(f, f);
        self.residual_base_n = self.residual_n(f);
        self.stuck_anchor_m = self.cable_m;
        self.slack_s = 0.0;
        self.harness_origin_m = self.harness_raw_m(f);
        self.fall = FallDetector::at(0.0);
        self.arrest = None;
    }

    /// True when the unit carries no load (controller changes allowed).
    pub fn unloaded(&self) -> bool {
        self.target_n.max(self.reference_n) <= self.cfg.unloaded_threshold_n
            && self.last_force_n <= self.cfg.unloaded_threshold_n
    }

    /// Replaces the controller if the unit is unloaded; the new one starts at its
    /// equilibrium at the measured force.
    pub fn try_swap_controller(
        &mut self,
        ctl: DiscreteController,
        kind: ControllerKind,
    ) -> Result<(), SwapRefusal> {
        if !self.unloaded() {
            return Err(SwapRefusal::SupportingPatient);
        }
        if (ctl.dt_s() - self.cfg.dt_s).abs() > 1e-12 * self.cfg.dt_s {
            return Err(SwapRefusal::WrongSampleTime);
        }
        self.ctl = ctl;
        self.kind = kind;
        self.st = self.ctl.equilibrium(self.reference_n, self.last_force_n);
        Ok(())
    }

    /// Emergency stop: the motor goes to 0 V (the winch holds) from this sample until a reset.
    pub fn estop(&mut self) {
        self.latched |= flags::ESTOP;
    }

    /// Clears latched faults if `epoch` is the followed supervisor's; the loop resumes
    /// bumplessly from the measured force (reference and setpoint re-seeded there). Returns
    /// whether it was applied.
    pub fn reset_faults(&mut self, epoch: u64) -> bool {
        if self.epoch != Some(epoch) {
            self.foreign += 1;
            return false;
        }
        self.latched = 0;
        if !self.awaiting {
            self.take_over_here();
            self.target_n = self.last_force_n;
        }
        true
    }

    /// `K_s` times the cable the motor model has wound in, minus the measured force: `K_s`
    /// times the harness' own displacement, N.
    fn residual_n(&self, y: f64) -> f64 {
        self.cfg.spring_n_per_m * self.cable_m - y
    }

    /// Whether reading `y` is of a taut cable (at least `limits.slack_force_n`): only then do
    /// force and cable position say where the harness is.
    fn taut(&self, y: f64) -> bool {
        y >= self.cfg.limits.slack_force_n
    }

    /// Runs the detectors on reading `y` (finite) and returns the flags they raise.
    /// `dt` is the time since the previous reading (0: the same reading again: nothing that
    /// differentiates learns from it).
    fn detect(&mut self, y: f64, active: bool, dt: f64) -> u32 {
        let lim = self.cfg.limits;
        let fresh = dt > 0.0;
        let mut f = 0;
        if y < lim.min_plausible_n || y > lim.max_plausible_n {
            f |= flags::SENSOR_FAULT;
        } else if y >= SATURATION_SHARE * self.cfg.sensor_max_n() {
            f |= flags::SENSOR_SATURATED;
        } else if y > lim.max_force_n {
            f |= flags::FORCE_LIMIT;
        }
        match self.prev_reading_n {
            _ if !fresh => {}
            Some(p) if (y - p).abs() > lim.max_force_rate_n_per_s * dt => {
                // Faster than the spring can move: a glitch, or a cable that broke.
                f |= if !self.taut(y) {
                    flags::CABLE_SLACK
                } else {
                    flags::SENSOR_RATE
                };
            }
            Some(p) if p == y && self.taut(y) => {
                let moved_n = self.cfg.spring_n_per_m * (self.cable_m - self.stuck_anchor_m).abs();
                if active && moved_n > lim.stuck_force_n {
                    f |= flags::SENSOR_STUCK;
                }
            }
            _ => self.stuck_anchor_m = self.cable_m,
        }
        if !fresh {
            // The residuals learn nothing from a repeated reading.
        } else if let Some(d) = self.last_drive_n {
            // Two force channels: the sensor and the drive's current. Harness motion moves
            // both; a drifting or offset sensor moves one. Compared within the sensor's range.
            let diff = y - d;
            let r = self.drive_residual_n.get_or_insert(diff);
            *r += (diff - *r) * (dt / DRIVE_RESIDUAL_TAU_S).min(1.0);
            let in_range = y < SATURATION_SHARE * self.cfg.sensor_max_n();
            if active && in_range && r.abs() > lim.max_residual_n {
                f |= flags::MODEL_RESIDUAL;
            }
        } else {
            f |= self.model_residual(y, active, dt);
        }
        if active {
            let dt = self.cfg.dt_s;
            let slack = !self.taut(y)
                && self.reference_n > 2.0 * lim.slack_force_n
                && self.last_command_v > 0.0;
            self.slack_s = if slack { self.slack_s + dt } else { 0.0 };
            if self.slack_s >= lim.slack_time_s() {
                f |= flags::CABLE_SLACK;
            }
        } else {
            self.slack_s = 0.0;
        }
        f
    }

    /// Without a drive force channel: the reading against the cable the motor wound in; what
    /// is left is the harness' own motion (or a sensor offset), beyond `max_residual_n` from a
    /// baseline that follows slow motion.
    fn model_residual(&mut self, y: f64, active: bool, dt: f64) -> u32 {
        let lim = &self.cfg.limits;
        let mut f = 0;
        // The model relates force and cable only while the cable is taut; below the slack
        // threshold the slack detector watches and the residual's baseline follows.
        let res = self.residual_n(y);
        if active && self.taut(y) {
            self.residual_base_n += (res - self.residual_base_n) * (dt / lim.residual_window_s);
            if (res - self.residual_base_n).abs() > lim.max_residual_n {
                f |= flags::MODEL_RESIDUAL;
            }
        } else {
            self.residual_base_n = res;
        }
        f
    }

    /// The arrest's command: hold (or lower) the cable on the encoder, pay out above the
    /// force limit; the state it is in.
    fn arrest_command(&mut self, force: f64) -> (f64, LoopState) {
        let fc = &self.cfg.fall;
        let dt = self.cfg.dt_s;
        let cable = self.cable_m;
        let v0 = self.fall.v_m_per_s.min(0.0);
        let a = self.arrest.get_or_insert(Arrest {
            hold_cable_m: cable,
            lower_m_per_s: 0.0,
            catching_v_m_per_s: Some(v0),
            catch_s: 0.0,
        });
        let w = self.cfg.weight_n;
        let load = self.last_drive_n.unwrap_or(force);
        let max = self.cfg.limits.max_command_v;
        if let Some(v) = a.catching_v_m_per_s.as_mut() {
            // Catch: the winch regulates the cable force to fall.catch_force_pct_bw (an
            // admittance: cable speed proportional to the force error) until the body's
            // momentum is spent, then holds where it stopped.
            *v += (load - w) / (w / bws_config::G) * dt;
            a.catch_s += dt;
            // Legs that came back (a stumble) carry weight the observer does not see: the
            // catch also ends after CATCH_MAX_S or CATCH_MAX_WIND_M of cable wound in, so it
            // never lifts a patient who stands again.
            let wound = cable - a.hold_cable_m;
            if *v >= 0.0 || a.catch_s >= CATCH_MAX_S || wound >= CATCH_MAX_WIND_M {
                a.catching_v_m_per_s = None;
                a.hold_cable_m = cable;
            } else {
                // Paying out at the body's own speed would keep the stretch (and the force)
                // where it is: `fall.catch_payout_share` of it softens the catch, the rest
                // stretches the cable; the admittance term brings the force to the target.
                let target = fc.catch_force_pct_bw / 100.0 * w;
                let speed =
                    fc.catch_payout_share * *v + CATCH_ADMITTANCE_M_PER_S_PER_N * (target - load);
                let u = speed / self.cfg.cable_speed_m_per_s_per_v;
                return (limited(u, max), LoopState::Arrested);
            }
        }
        let mut ff = 0.0;
        if a.lower_m_per_s > 0.0 {
            if force < fc.lowered_force_n {
                // On the floor: hold here.
                a.lower_m_per_s = 0.0;
                a.hold_cable_m = cable;
            } else {
                a.hold_cable_m -= a.lower_m_per_s * dt;
                ff = -a.lower_m_per_s / self.cfg.cable_speed_m_per_s_per_v;
            }
        }
        let state = if a.lower_m_per_s > 0.0 {
            LoopState::Lowering
        } else {
            LoopState::Arrested
        };
        let mut u = ff + fc.hold_gain_v_per_m * (a.hold_cable_m - cable);
        let limit = fc.peak_force_pct_bw / 100.0 * w;
        if load > limit {
            u -= ARREST_FORCE_GAIN_V_PER_N * (load - limit);
            // Paid out: that is where the cable is held now.
            a.hold_cable_m = a.hold_cable_m.min(cable);
        }
        (limited(u, max), state)
    }

    /// The drive's channels of this reading: the encoder (else the motor model) gives the
    /// cable wound in; the drive's force estimate, when finite.
    fn take_channels(&mut self, r: &Reading) {
        match r.motor_angle_rad.filter(|a| a.is_finite()) {
            Some(a) => {
                self.cable_m = a * self.motor.metres_per_rad();
                self.encoder = true;
            }
            None => {
                self.cable_m = self.motor.cable_m();
                self.encoder = false;
            }
        }
        self.last_drive_n = r.drive_force_n.filter(|f| f.is_finite());
        if self.last_drive_n.is_none() {
            self.drive_residual_n = None;
        }
    }

    /// Updates the harness estimate and, while the loop carries the patient, the fall test.
    fn watch_for_falls(&mut self, y: f64, stopping: bool, dt: f64) {
        if !self.encoder || self.awaiting {
            self.harness_est_m = None;
            return;
        }
        let z = self.harness_raw_m(y) - self.harness_origin_m;
        self.harness_est_m = Some(z);
        if dt <= 0.0 {
            // The same reading again: the harness estimate has nothing new.
            return;
        }
        // A reading that spans several periods (late over a network) is taken in loop-period
        // steps: the estimator's explicit update is stable only for short steps.
        let steps = (dt / self.cfg.dt_s).round().clamp(1.0, MAX_FALL_SUBSTEPS);
        let mut fell = false;
        for _ in 0..steps as usize {
            fell = self.fall.update(z, dt / steps, &self.cfg.fall);
        }
        // A reading the loop no longer trusts (a glitch, a stuck or drifting sensor, a slack
        // cable) moves the estimate without the harness: no fall is read from it. The end of
        // the sensor's range and the force limit are what a real fall looks like; they stay.
        let distrust = flags::FALL
            | flags::ESTOP
            | flags::HARDWARE_FAULT
            | flags::SENSOR_FAULT
            | flags::SENSOR_RATE
            | flags::SENSOR_STUCK
            | flags::MODEL_RESIDUAL
            | flags::CABLE_SLACK;
        // Nor from a slack cable: its end moves without the harness (a cable paid out under
        // a standing patient reads as a harness going down), so a fall is read only from a
        // cable that carries at least `limits.slack_force_n`.
        let watching =
            self.cfg.fall.enabled && !stopping && self.taut(y) && self.latched & distrust == 0;
        if watching && fell {
            self.latched |= flags::FALL;
            self.arrest = None;
        }
    }

    /// One period at loop time `t_s`; `stopping` commands 0 V and marks the sample final.
    pub fn tick(&mut self, t_s: f64, stopping: bool) -> Sample {
        let reading = self.hw.read(t_s);
        // The model follows the command that was held over the period just ended.
        self.motor.step(self.last_command_v);
        self.take_channels(&reading);
        let mut fl = std::mem::take(&mut self.pending);
        let active = !self.awaiting && self.latched == 0 && !stopping;
        if reading.force_n.is_finite() {
            let dt = reading.since_last_s.unwrap_or(self.cfg.dt_s);
            self.latched |= self.detect(reading.force_n, active, dt);
            self.prev_reading_n = Some(reading.force_n);
            self.last_force_n = reading.force_n;
            self.watch_for_falls(reading.force_n, stopping, dt);
        } else {
            self.latched |= flags::SENSOR_FAULT;
            self.prev_reading_n = None;
        }
        if reading.fault {
            self.latched |= flags::HARDWARE_FAULT;
        }
        if self.supervisor_lost(t_s) {
            fl |= flags::SUPERVISOR_LOST;
        }
        let force = self.last_force_n;
        if self.awaiting {
            // Nothing to track yet: the reference shows what the cable carries.
            self.reference_n = force;
            self.target_n = force;
            fl |= flags::AWAITING_SETPOINT;
        } else {
            let step = self.cfg.limits.max_setpoint_rate_n_per_s * self.cfg.dt_s;
            self.reference_n += (self.target_n - self.reference_n).clamp(-step, step);
        }
        let (command, state) = if stopping {
            fl |= flags::SHUTDOWN;
            (0.0, LoopState::Shutdown)
        } else if self.latched & flags::FALL != 0
            && self.latched & (flags::ESTOP | flags::HARDWARE_FAULT) == 0
        {
            self.arrest_command(force)
        } else if self.latched != 0 {
            (0.0, LoopState::MotorStopped)
        } else if self.awaiting {
            (0.0, LoopState::AwaitingSetpoint)
        } else {
            let out = self.ctl.step(&mut self.st, self.reference_n, force);
            let max = self.cfg.limits.max_command_v;
            let u = limited(out.u, max);
            if out.saturated || u != out.u {
                fl |= flags::SATURATED;
            }
            let state = if fl & flags::SUPERVISOR_LOST != 0 {
                LoopState::Holding
            } else {
                LoopState::Tracking
            };
            (u, state)
        };
        // Nothing is driven on a reading older than the hardware's hold time (an I/O node link
        // running late), whatever computed the command: the cable is held (0 V), and the
        // sample and the motor model say so. (Without it the loop controlled blind on a frozen
        // reading until the staleness fault: 13 N of drift at 100 N with a 250 ms limit.)
        let command = if reading.late { 0.0 } else { command };
        self.hw.write(command);
        self.last_command_v = command;
        self.state = state;
        let s = Sample {
            seq: self.seq,
            t_s,
            reference_n: self.reference_n,
            force_n: force,
            command_v: command,
            error_n: self.reference_n - force,
            state,
            flags: fl | self.latched,
            drive_force_n: self.last_drive_n,
            harness_est_m: self.harness_est_m,
            true_force_n: reading.truth.map(|t| t.force_n),
            harness_m: reading.truth.map(|t| t.harness_m),
        };
        self.seq += 1;
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hardware::Reading;
    use bws_control::{design, Discretization, SeaParams, Weights};
    use bws_messages::PROTOCOL_VERSION;
    use std::sync::Arc;

    const EPOCH: u64 = 77;
    const DT: f64 = 1e-3;

    /// Hardware that returns scripted readings and records commands.
    struct Script {
        readings: Vec<f64>,
        k: usize,
        commands: Vec<f64>,
        fault_at: Option<usize>,
        /// `since_last_s` of each reading (empty: one loop period each).
        since: Vec<Option<f64>>,
    }

    impl Hardware for Script {
        fn read(&mut self, _t: f64) -> Reading {
            let f = self.readings[self.k.min(self.readings.len() - 1)];
            let fault = self.fault_at.is_some_and(|k| self.k >= k);
            let since_last_s = self.since.get(self.k).copied().flatten();
            self.k += 1;
            Reading {
                force_n: f,
                fault,
                since_last_s,
                ..Reading::default()
            }
        }
        fn write(&mut self, u: f64) {
            self.commands.push(u);
        }
        fn name(&self) -> &'static str {
            "script"
        }
    }

    fn limits() -> Limits {
        bws_config::default_config().expect("defaults").limits
    }

    fn controller() -> DiscreteController {
        let plant = SeaParams::default().plant().expect("plant");
        design(&plant, Weights::new(10.0, 1000.0, 0.1).expect("w"))
            .expect("design")
            .controller()
            .expect("ctl")
            .discretize(DT, Discretization::TUSTIN)
            .expect("disc")
            .realize(-10.0, 10.0)
            .expect("rt")
    }

    fn config(limits: Limits) -> EngineConfig {
        EngineConfig {
            dt_s: DT,
            limits,
            heartbeat_timeout_s: 0.2,
            unloaded_threshold_n: 5.0,
            spring_n_per_m: 460.0,
            motor: MotorModel::new(&SeaParams::default(), DT).expect("motor"),
            fall: bws_config::default_config().expect("defaults").fall,
            weight_n: 75.0 * 9.806_65,
            cable_speed_m_per_s_per_v: cable_speed_per_volt(&SeaParams::default()).expect("g"),
        }
    }

    fn engine_with(readings: Vec<f64>, limits: Limits) -> LoopEngine<Script> {
        let mut e = LoopEngine::new(
            Script {
                readings,
                k: 0,
                commands: vec![],
                fault_at: None,
                since: vec![],
            },
            controller(),
            ControllerKind::TwoDof,
            config(limits),
        );
        assert!(e.offer_heartbeat(EPOCH, 0.0));
        // One period before any setpoint, as in service: the loop has read the force.
        let s = e.tick(0.0, false);
        assert_eq!(s.command_v, 0.0);
        e
    }

    fn engine(readings: Vec<f64>) -> LoopEngine<Script> {
        engine_with(readings, limits())
    }

    fn sp(seq: u64, force_n: f64) -> Setpoint {
        Setpoint {
            version: PROTOCOL_VERSION,
            epoch: EPOCH,
            seq,
            force_n,
        }
    }

    /// `n` periods with a fresh heartbeat each.
    fn run(e: &mut LoopEngine<Script>, t0: &mut f64, n: usize) -> Vec<Sample> {
        (0..n)
            .map(|_| {
                *t0 += DT;
                e.offer_heartbeat(EPOCH, *t0);
                e.tick(*t0, false)
            })
            .collect()
    }

    #[test]
    fn setpoint_filter_counts_stale_duplicate_out_of_limit_and_foreign() {
        let mut e = engine(vec![0.0]);
        assert!(e.offer_setpoint(sp(1, 50.0)));
        assert!(!e.offer_setpoint(sp(1, 60.0))); // duplicate
        assert!(!e.offer_setpoint(sp(0, 70.0))); // out of order
        assert!(!e.offer_setpoint(sp(2, 5000.0))); // above max_setpoint_n
        assert!(!e.offer_setpoint(sp(3, f64::NAN)));
        assert!(!e.offer_setpoint(sp(4, -1.0)));
        assert!(e.offer_setpoint(sp(5, 80.0)));
        let mut other = sp(6, 0.0);
        other.epoch = EPOCH + 1;
        assert!(!e.offer_setpoint(other)); // another supervisor's
        assert_eq!((e.accepted, e.ignored, e.foreign), (2, 6, 1));
        assert_eq!(e.target_n(), 80.0);
        let s = e.tick(0.0, false);
        assert_ne!(s.flags & flags::SETPOINT_REJECTED, 0);
        let s = e.tick(DT, false);
        assert_eq!(s.flags & flags::SETPOINT_REJECTED, 0);
    }

    #[test]
    fn no_takeover_before_the_first_reading() {
        let mut e = LoopEngine::new(
            Script {
                readings: vec![150.0],
                k: 0,
                commands: vec![],
                fault_at: None,
                since: vec![],
            },
            controller(),
            ControllerKind::TwoDof,
            config(limits()),
        );
        e.offer_heartbeat(EPOCH, 0.0);
        // Nothing measured yet: there is no force to take over at.
        assert!(!e.offer_setpoint(sp(1, 150.0)));
        let s = e.tick(0.0, false);
        assert_eq!(s.state, LoopState::AwaitingSetpoint);
        assert!(e.offer_setpoint(sp(2, 150.0)));
        let s = e.tick(DT, false);
        assert_eq!(s.reference_n, 150.0);
        assert!(s.command_v.abs() < 1e-9);
    }

    #[test]
    fn a_huge_sequence_number_locks_nobody_out() {
        let mut e = engine(vec![0.0]);
        assert!(e.offer_setpoint(sp(1_000, 50.0)));
        // Same epoch (peer mode has no authentication), seq = u64::MAX, 0 N: ignored.
        assert!(!e.offer_setpoint(sp(u64::MAX, 0.0)));
        assert_eq!(e.target_n(), 50.0);
        // and the supervisor's next setpoint still goes through
        assert!(e.offer_setpoint(sp(1_001, 60.0)));
        assert!(e.offer_setpoint(sp(1_001 + MAX_SEQ_STEP, 61.0)));
        assert!(!e.offer_setpoint(sp(1_002 + 2 * MAX_SEQ_STEP, 62.0)));
        assert_eq!(e.target_n(), 61.0);
    }

    #[test]
    fn before_the_first_setpoint_the_motor_holds_and_the_reference_is_the_force() {
        let mut e = engine(vec![200.0]);
        let mut t = 0.0;
        for s in run(&mut e, &mut t, 50) {
            assert_eq!(s.command_v, 0.0);
            assert_eq!(s.state, LoopState::AwaitingSetpoint);
            assert_ne!(s.flags & flags::AWAITING_SETPOINT, 0);
            assert_eq!(s.reference_n, 200.0);
        }
        // The first setpoint takes over bumplessly at the measured force.
        assert!(e.offer_setpoint(sp(1, 200.0)));
        for s in run(&mut e, &mut t, 500) {
            assert_eq!(s.state, LoopState::Tracking);
            assert_eq!(s.flags & flags::AWAITING_SETPOINT, 0);
            assert!(s.command_v.abs() < 1e-6, "kick {} V", s.command_v);
        }
        assert!(e.hardware().commands.iter().all(|u| u.abs() < 1e-6));
    }

    #[test]
    fn a_setpoint_jump_becomes_a_ramp_at_the_loop_slew_limit() {
        let lim = limits();
        let mut e = engine(vec![100.0]);
        e.offer_setpoint(sp(1, 100.0));
        let mut t = 0.0;
        run(&mut e, &mut t, 1);
        e.offer_setpoint(sp(2, 0.0)); // a foreign-looking drop to nothing, same epoch
        let step = lim.max_setpoint_rate_n_per_s * DT;
        let mut prev = 100.0;
        for s in run(&mut e, &mut t, 100) {
            assert!(
                (prev - s.reference_n) <= step + 1e-9,
                "{prev} -> {}",
                s.reference_n
            );
            prev = s.reference_n;
        }
        assert!((prev - (100.0 - 100.0 * step)).abs() < 1e-6, "{prev}");
    }

    #[test]
    fn a_new_supervisor_takes_over_only_after_the_old_one_stops() {
        let mut e = engine(vec![50.0]);
        let mut t = 0.0;
        e.offer_setpoint(sp(1, 50.0));
        run(&mut e, &mut t, 10);
        // A second epoch while the first one beats: ignored, and so are its setpoints/resets.
        assert!(!e.offer_heartbeat(EPOCH + 1, t));
        let mut rogue = sp(1, 0.0);
        rogue.epoch = EPOCH + 1;
        assert!(!e.offer_setpoint(rogue));
        e.estop(); // anyone's emergency stop holds the cable
        assert!(!e.reset_faults(EPOCH + 1)); // but only the followed supervisor resets it
        let s = e.tick(t + DT, false);
        assert_ne!(s.flags & flags::ESTOP, 0);
        assert!(e.reset_faults(EPOCH));
        assert_eq!(e.epoch(), Some(EPOCH));
        // The first supervisor falls silent for longer than the timeout: the next takes over
        // with sequence numbers of its own.
        let later = t + 0.3;
        assert!(e.offer_heartbeat(EPOCH + 1, later));
        assert_eq!(e.epoch(), Some(EPOCH + 1));
        assert!(e.offer_setpoint(rogue));
        assert!(!e.offer_setpoint(sp(2, 10.0)));
    }

    #[test]
    fn reset_is_bumpless_at_the_measured_force() {
        // Held at 100 N by the supervisor, a fault latches, the force drifts to 130 N while the
        // motor is stopped; after the reset the loop tracks 130 N without a kick.
        let mut readings = vec![100.0; 100];
        readings.extend(vec![130.0; 2000]);
        let mut lim = limits();
        lim.max_force_rate_n_per_s = 1e6; // the scripted 30 N step is not what is tested here
        let mut e = engine_with(readings, lim);
        e.offer_setpoint(sp(1, 100.0));
        let mut t = 0.0;
        run(&mut e, &mut t, 50);
        e.estop();
        run(&mut e, &mut t, 100);
        assert!(e.reset_faults(EPOCH));
        assert_eq!(e.target_n(), 130.0);
        for s in run(&mut e, &mut t, 500) {
            assert_eq!(s.reference_n, 130.0);
            assert!(s.command_v.abs() < 1e-6, "kick {} V", s.command_v);
        }
    }

    #[test]
    fn sensor_fault_stops_the_motor_in_the_same_sample_and_latches() {
        let mut readings = vec![10.0; 6];
        readings.push(f64::NAN);
        readings.extend(vec![10.0; 5]);
        let mut e = engine(readings);
        e.offer_setpoint(sp(1, 100.0));
        let mut t = 0.0;
        for s in run(&mut e, &mut t, 5) {
            assert_ne!(s.command_v, 0.0);
        }
        let s = run(&mut e, &mut t, 1)[0];
        assert_eq!(s.command_v, 0.0);
        assert_eq!(s.state, LoopState::MotorStopped);
        assert_ne!(s.flags & flags::SENSOR_FAULT, 0);
        assert!(s.force_n.is_finite());
        // latched although the sensor recovered
        let s = run(&mut e, &mut t, 1)[0];
        assert_eq!(s.command_v, 0.0);
        e.reset_faults(EPOCH);
        let s = run(&mut e, &mut t, 1)[0];
        assert_eq!(s.state, LoopState::Tracking);
        e.estop();
        let s = run(&mut e, &mut t, 1)[0];
        assert_eq!((s.command_v, s.state), (0.0, LoopState::MotorStopped));
        assert_ne!(s.flags & flags::ESTOP, 0);
    }

    #[test]
    fn implausible_saturated_and_overforce_readings_stop_the_motor() {
        for (reading, flag) in [
            (2000.0, flags::SENSOR_FAULT),
            (-80.0, flags::SENSOR_FAULT),
            (230.0, flags::SENSOR_SATURATED),
            (229.0, flags::FORCE_LIMIT),
        ] {
            let mut e = engine(vec![reading]);
            e.offer_setpoint(sp(1, 100.0));
            let s = e.tick(0.0, false);
            assert_eq!(s.command_v, 0.0, "{reading}");
            assert_ne!(s.flags & flag, 0, "{reading}: {:?}", flags::names(s.flags));
        }
    }

    #[test]
    fn a_reading_faster_than_the_spring_is_a_glitch_and_a_drop_to_zero_a_broken_cable() {
        for (jump_to, flag) in [(120.0, flags::SENSOR_RATE), (0.0, flags::CABLE_SLACK)] {
            let mut readings = vec![100.0; 20];
            readings.push(jump_to);
            let mut e = engine(readings);
            e.offer_setpoint(sp(1, 100.0));
            let mut t = 0.0;
            let s = run(&mut e, &mut t, 25);
            let k = s
                .iter()
                .position(|x| x.flags & flags::DETECTED != 0)
                .expect("detected");
            assert_eq!(s[k].force_n, jump_to);
            assert_ne!(s[k].flags & flag, 0, "{:?}", flags::names(s[k].flags));
            assert_eq!(s[k].command_v, 0.0);
        }
    }

    #[test]
    fn a_late_reading_is_not_driven_and_the_sample_says_so() {
        struct Late(bool);
        impl Hardware for Late {
            fn read(&mut self, _t: f64) -> Reading {
                Reading {
                    force_n: 80.0,
                    late: self.0,
                    ..Reading::default()
                }
            }
            fn write(&mut self, _u: f64) {}
            fn name(&self) -> &'static str {
                "late"
            }
        }
        let mut e = LoopEngine::new(
            Late(false),
            controller(),
            ControllerKind::TwoDof,
            config(limits()),
        );
        e.offer_heartbeat(EPOCH, 0.0);
        e.tick(0.0, false);
        e.offer_setpoint(sp(1, 100.0));
        let mut t = 0.0;
        for _ in 0..20 {
            t += DT;
            e.offer_heartbeat(EPOCH, t);
            assert!(
                e.tick(t, false).command_v != 0.0,
                "tracking on fresh readings"
            );
        }
        e.hw.0 = true;
        t += DT;
        e.offer_heartbeat(EPOCH, t);
        let s = e.tick(t, false);
        assert_eq!(
            (s.command_v, s.state, s.flags & flags::DETECTED),
            (0.0, LoopState::Tracking, 0)
        );
        assert_eq!(
            e.last_command_v, 0.0,
            "the motor model follows what was driven"
        );
        // Nor is a held fall's command driven on a late reading.
        e.latched |= flags::FALL;
        e.hw.0 = true;
        t += DT;
        let s = e.tick(t, false);
        assert_eq!((s.command_v, s.state), (0.0, LoopState::Arrested));
    }

    #[test]
    fn a_reading_late_over_a_network_is_judged_on_its_own_time() {
        // The same 100 N for 40 periods (nothing new arrived), then 120 N that the hardware
        // says came 41 ms after the previous reading: 490 N/s, well within the spring's rate,
        // where one loop period would make it a glitch (the previous test). Repeats are no
        // stuck sensor either, and the fall estimator takes the late reading in steps.
        let mut readings = vec![100.0; 21];
        let mut since = vec![None; 21];
        readings.extend([100.0; 40]);
        since.extend([Some(0.0); 40]);
        readings.push(120.0);
        since.push(Some(0.041));
        readings.extend([120.0; 10]);
        since.extend([Some(0.001); 10]);
        let mut e = engine(readings);
        e.hw.since = since;
        e.hw.k = 1;
        e.offer_setpoint(sp(1, 100.0));
        let mut t = 0.0;
        let s = run(&mut e, &mut t, 70);
        assert!(
            s.iter().all(|x| x.flags & flags::DETECTED == 0),
            "{:?}",
            s.iter()
                .map(|x| flags::names(x.flags))
                .find(|f| !f.is_empty())
        );
        // Without the hardware's time the same jump is a glitch.
        let mut e = engine(vec![100.0; 21].into_iter().chain([120.0; 10]).collect());
        e.offer_setpoint(sp(1, 100.0));
        let s = run(&mut e, &mut t, 30);
        assert!(s.iter().any(|x| x.flags & flags::SENSOR_RATE != 0));
    }

    #[test]
    fn an_unchanged_reading_while_the_cable_moves_is_a_stuck_sensor() {
        // The reading stays at 50 N while the setpoint asks for 100 N: the motor winds in, the
        // model sees the cable move, the reading never changes.
        let mut e = engine(vec![50.0]);
        e.offer_setpoint(sp(1, 50.0));
        let mut t = 0.0;
        run(&mut e, &mut t, 1);
        e.offer_setpoint(sp(2, 100.0));
        let s = run(&mut e, &mut t, 2000);
        let k = s
            .iter()
            .position(|x| x.flags & flags::SENSOR_STUCK != 0)
            .expect("stuck detected");
        assert!(s[..k].iter().all(|x| x.flags & flags::DETECTED == 0));
        assert_eq!(s[k].command_v, 0.0);
        // detected once the model's cable moved stuck_force_n / K_s
        assert!(k < 500, "{k}");
    }

    /// Hardware without the drive's channels (no encoder, no drive force): the loop falls
    /// back on its motor model.
    struct NoDrive<H: Hardware>(H);

    impl<H: Hardware> Hardware for NoDrive<H> {
        fn read(&mut self, t: f64) -> Reading {
            Reading {
                motor_angle_rad: None,
                drive_force_n: None,
                ..self.0.read(t)
            }
        }
        fn write(&mut self, u: f64) {
            self.0.write(u)
        }
        fn name(&self) -> &'static str {
            "no-drive"
        }
    }

    /// The simulated SEA (noise-free sensor) hanging at 100 N, taken over and run 1 s.
    fn sea_at_100_n<H: Hardware>(
        wrap: impl FnOnce(crate::sim_sea::SimulatedSea) -> H,
    ) -> (LoopEngine<H>, Arc<crate::sim_sea::SimInputs>, f64) {
        use crate::sim_sea::{SimInputs, SimulatedSea};
        let cfg = bws_config::default_config().expect("defaults");
        let mut sea_cfg = cfg.sea;
        sea_cfg.sensor_noise_n = 0.0;
        sea_cfg.sensor_resolution_m = 0.0;
        sea_cfg.initial_force_n = 100.0;
        let inputs = Arc::new(SimInputs::default());
        let sea = SimulatedSea::new(
            &cfg.plant,
            sea_cfg,
            cfg.patient,
            inputs.clone(),
            cfg.limits.sensor_range_m,
            DT,
        )
        .expect("sea");
        let mut e = LoopEngine::new(
            wrap(sea),
            controller(),
            ControllerKind::TwoDof,
            config(limits()),
        );
        e.offer_heartbeat(EPOCH, 0.0);
        e.tick(0.0, false);
        e.offer_setpoint(sp(1, 100.0));
        let mut t = 0.0;
        let calm = ticks(&mut e, &mut t, 1000);
        assert!(calm.iter().all(|x| x.flags & flags::DETECTED == 0));
        (e, inputs, t)
    }

    fn ticks<H: Hardware>(e: &mut LoopEngine<H>, t: &mut f64, n: usize) -> Vec<Sample> {
        (0..n)
            .map(|_| {
                *t += DT;
                e.offer_heartbeat(EPOCH, *t);
                e.tick(*t, false)
            })
            .collect()
    }

    fn drift(inputs: &crate::sim_sea::SimInputs) {
        use crate::sim_sea::{FaultKind, FaultSpec};
        inputs
            .inject(FaultSpec {
                kind: FaultKind::Drift,
                magnitude: 20.0,
                delay_s: 0.0,
                duration_s: 0.0,
            })
            .expect("queue");
    }

    /// The first detected fault of `s`: its index, and it must be the residual at 0 V.
    fn residual_at(s: &[Sample]) -> usize {
        let k = s
            .iter()
            .position(|x| x.flags & flags::DETECTED != 0)
            .expect("detected");
        assert_ne!(
            s[k].flags & flags::MODEL_RESIDUAL,
            0,
            "{:?}",
            flags::names(s[k].flags)
        );
        assert_eq!(s[k].command_v, 0.0);
        k
    }

    #[test]
    fn a_sensor_that_leaves_the_drive_force_is_a_residual_fault() {
        // An offset drifting at 20 N/s: the loop follows the reading, so the true force sinks;
        // the drive's force estimate does not drift, and the residual (low-passed over 0.1 s)
        // trips at about 25 N of drift.
        let (mut e, inputs, mut t) = sea_at_100_n(|s| s);
        drift(&inputs);
        let s = ticks(&mut e, &mut t, 3000);
        let k = residual_at(&s);
        assert!((1200..=1500).contains(&k), "{k}");
        let lost = 100.0 - e.hardware().true_force_n;
        assert!(
            lost > 20.0 && lost < 32.0,
            "support lost before detection: {lost} N"
        );
    }

    #[test]
    fn without_a_drive_channel_the_motor_model_catches_the_drift_and_takes_a_sit_for_one() {
        let (mut e, inputs, mut t) = sea_at_100_n(NoDrive);
        drift(&inputs);
        let s = ticks(&mut e, &mut t, 3000);
        let k = residual_at(&s);
        assert!((1100..=1500).contains(&k), "{k}");
        // The limit of a single force channel: a patient who sits down moves the harness as a
        // drifting sensor would, and is held (0 V) on the residual. With the drive channel the
        // same sit is no fault (fall::tests::sitting_down_and_standing_up_is_not_a_fall).
        let (mut e, inputs, mut t) = sea_at_100_n(NoDrive);
        inputs
            .event(crate::patient::PatientEvent::Sit(2.5))
            .expect("q");
        let s = ticks(&mut e, &mut t, 3000);
        residual_at(&s);
        assert!(
            s.iter().all(|x| x.flags & flags::FALL == 0),
            "no encoder: no fall detection"
        );
    }

    #[test]
    fn lowering_is_refused_unless_the_followed_supervisor_holds_a_fall() {
        let (mut e, _, _) = sea_at_100_n(|s| s);
        assert_eq!(e.lower(EPOCH, 0.05), Err("no_fall_arrested"));
        assert_eq!(e.lower(EPOCH + 1, 0.05), Err("foreign_epoch"));
        assert_eq!(e.lower(EPOCH, 0.5), Err("rate_out_of_range"));
        assert_eq!(e.lower(EPOCH, 0.0), Err("rate_out_of_range"));
        assert_eq!(e.lower(EPOCH, f64::NAN), Err("rate_out_of_range"));
    }

    #[test]
    fn a_cable_paid_out_while_slack_is_not_a_fall_while_taut_it_is() {
        // The encoder says the cable end drops as in free fall from 50 ms on. Under a taut
        // cable (20 N) the harness goes with it: a fall. Under a slack one (0.5 N, the
        // patient stands and the cable hangs loose) the end moves without the harness: no
        // fall, whatever the encoder says (the I/O node's and Python node's false arrests at
        // pretension, SAFETY row 39).
        struct PayingOut {
            force_n: f64,
            metres_per_rad: f64,
            k: usize,
        }
        impl Hardware for PayingOut {
            fn read(&mut self, _t: f64) -> Reading {
                let t = self.k.saturating_sub(50) as f64 * DT;
                self.k += 1;
                Reading {
                    // (a live sensor: an unchanging one under a moving cable is stuck)
                    force_n: self.force_n + 0.01 * (self.k % 3) as f64,
                    motor_angle_rad: Some(-0.5 * 9.81 * t * t / self.metres_per_rad),
                    ..Reading::default()
                }
            }
            fn write(&mut self, _u: f64) {}
            fn name(&self) -> &'static str {
                "paying-out"
            }
        }
        let fell = |force_n: f64| {
            let cfg = config(limits());
            let hw = PayingOut {
                force_n,
                metres_per_rad: cfg.motor.metres_per_rad(),
                k: 0,
            };
            let mut e = LoopEngine::new(hw, controller(), ControllerKind::TwoDof, cfg);
            e.offer_heartbeat(EPOCH, 0.0);
            e.tick(0.0, false);
            e.offer_setpoint(sp(1, 20.0));
            let mut t = 0.0;
            let s = ticks(&mut e, &mut t, 150);
            s.iter().position(|x| x.flags & flags::FALL != 0)
        };
        let k = fell(20.0).expect("a taut cable's drop is a fall");
        assert!((50..120).contains(&k), "{k}");
        assert_eq!(fell(0.5), None, "a slack cable's drop is no fall");
    }

    #[test]
    fn force_near_zero_while_winding_in_is_a_slack_cable() {
        let mut e = engine(vec![0.5]);
        e.offer_setpoint(sp(1, 30.0));
        let mut t = 0.0;
        let s = run(&mut e, &mut t, 400);
        let k = s
            .iter()
            .position(|x| x.flags & flags::CABLE_SLACK != 0)
            .expect("slack detected");
        assert!((190..=260).contains(&k), "{k}");
        assert_eq!(s[k].command_v, 0.0);
    }

    #[test]
    fn a_drive_fault_stops_the_motor() {
        let mut e = engine(vec![20.0]);
        e.hw.fault_at = Some(4); // readings 1..=3 fine, the 4th faulted
        e.offer_setpoint(sp(1, 20.0));
        let mut t = 0.0;
        let s = run(&mut e, &mut t, 4);
        assert_eq!(s[2].flags & flags::HARDWARE_FAULT, 0);
        assert_ne!(s[3].flags & flags::HARDWARE_FAULT, 0);
        assert_eq!(s[3].command_v, 0.0);
    }

    #[test]
    fn holds_the_setpoint_when_the_supervisor_is_lost() {
        let mut e = engine(vec![100.0]);
        e.offer_setpoint(sp(1, 120.0));
        let s = e.tick(0.1, false);
        assert_eq!(s.state, LoopState::Tracking, "{:?}", flags::names(s.flags));
        assert_eq!(s.flags & flags::SUPERVISOR_LOST, 0);
        let s = e.tick(0.3, false);
        assert_eq!(s.state, LoopState::Holding);
        assert_ne!(s.flags & flags::SUPERVISOR_LOST, 0);
        assert!(s.command_v > 0.0, "still pulling toward the held setpoint");
    }

    #[test]
    fn command_limit_and_sequence_numbers() {
        let mut lim = limits();
        lim.stuck_force_n = 1e9;
        lim.max_residual_n = 1e9;
        let mut e = engine_with(vec![0.0], lim);
        e.offer_setpoint(sp(1, 200.0));
        let mut t = 0.0;
        for (k, s) in run(&mut e, &mut t, 100).iter().enumerate() {
            assert!(s.command_v.abs() <= 10.0);
            assert_eq!(s.seq, k as u64 + 1);
        }
        let s = e.tick(t, true);
        assert_eq!(s.command_v, 0.0);
        assert_eq!(s.state, LoopState::Shutdown);
    }

    #[test]
    fn controller_changes_only_while_unloaded_and_start_at_equilibrium() {
        let mut e = engine(vec![3.0]);
        e.offer_setpoint(sp(1, 3.0));
        let mut t = 0.0;
        run(&mut e, &mut t, 10);
        let pid = bws_control::PidParams::parallel(0.08, 5e-6, 9.1e-3, 1000.0)
            .expect("pid")
            .controller()
            .expect("c")
            .discretize(DT, Discretization::TUSTIN)
            .expect("d")
            .realize(-10.0, 10.0)
            .expect("rt");
        assert!(e.try_swap_controller(pid, ControllerKind::Pid).is_ok());
        assert_eq!(e.kind(), ControllerKind::Pid);
        for s in run(&mut e, &mut t, 200) {
            assert!(s.command_v.abs() < 1e-6, "kick {} V", s.command_v);
        }
        e.offer_setpoint(sp(2, 200.0));
        run(&mut e, &mut t, 1);
        assert_eq!(
            e.try_swap_controller(controller(), ControllerKind::TwoDof),
            Err(SwapRefusal::SupportingPatient)
        );
        let mut e = engine(vec![0.0]);
        let other = bws_control::PidParams::parallel(0.1, 0.0, 0.0, 100.0)
            .expect("pid")
            .controller()
            .expect("c")
            .discretize(2e-4, Discretization::TUSTIN)
            .expect("d")
            .realize(-10.0, 10.0)
            .expect("rt");
        assert_eq!(
            e.try_swap_controller(other, ControllerKind::Pid),
            Err(SwapRefusal::WrongSampleTime)
        );
    }
}
