//! One control period, without timing or I/O: what the real-time thread runs each tick.
//!
//! The engine owns the hardware, the active controller and its state, and three parts, each in
//! its own file: [`following`] (the supervisor followed: heartbeats, setpoints, epochs, the
//! slew-limited reference), [`detection`] (the sensor, cable and drive detectors) and
//! [`arrest`] (the harness estimate, the fall test, catch, hold and lowering). [`LoopEngine::
//! tick`] composes them; it is driven by [`crate::runner`] in real time and by the offline
//! reports as fast as the CPU goes; unit tests drive it sample by sample.
//!
//! The safe reaction is always to hold the cable: 0 V on the velocity-controlled motor, so the
//! winch keeps whatever the cable carries. Never to drop to zero force, never to step it.
//! - Until the first accepted setpoint the loop holds (0 V, [`LoopState::AwaitingSetpoint`]),
//!   and reports the measured force as its reference: a loop that starts or restarts while a
//!   patient hangs in the harness does not pay the cable out.
//! - Takeover (first setpoint, fault reset, controller swap) is bumpless: the reference is
//!   seeded with the measured force and the controller state set to its equilibrium there
//!   (`u = 0` with `r = y`, [`DiscreteController::equilibrium`]).
//! - A detector's flag, an emergency stop (honoured from anyone) or the drive's own fault
//!   (`HARDWARE_FAULT`) latches, and the motor gets 0 V from the detecting sample until
//!   [`LoopEngine::reset_faults`]; with `FALL` latched (and no e-stop, drive fault or
//!   distrusted reading, [`flags::STOPS_ARREST`]) the arrest commands the motor instead, and
//!   [`LoopEngine::reset_keeping_fall`] clears the others while it goes on holding the fall.
//! - Nothing is driven on a reading older than the hardware's hold time ([`bws_hardware::Reading::late`]).
//! - Controller changes only while the unit is unloaded ([`LoopEngine::try_swap_controller`]).

pub mod arrest;
pub mod detection;
pub mod following;
#[cfg(test)]
mod testkit;

pub use arrest::{FallArrest, FallDetector};
pub use bws_messages::ControllerKind;
pub use detection::{Channels, Detectors};
pub use following::{Following, Offer};

use bws_config::{Config, FallConfig, Limits};
use bws_control::{ControlError, ControllerState, DiscreteController, MotorModel};
use bws_hardware::Hardware;
use bws_messages::{flags, LoopState, PatientSettings, Sample, Setpoint};

/// The patient masses the loop accepts, kg (the supervisor's `set_patient` range).
pub const MASS_RANGE_KG: (f64, f64) = (10.0, 300.0);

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
    /// The supervisor's idle pretension, N: without a patient weight the loop applies no
    /// setpoint above it.
    pub pretension_n: f64,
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
            pretension_n: cfg.supervisor.pretension_n,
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
    follow: Following,
    detectors: Detectors,
    ch: Channels,
    arrest: FallArrest,
    latched: u32,
    seq: u64,
    last_force_n: f64,
    state: LoopState,
    motor: MotorModel,
    last_command_v: f64,
    /// The patient the loop carries, as the followed supervisor last said (kept across
    /// supervisor changes: the patient in the harness is the same).
    patient: Option<PatientSettings>,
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
            follow: Following::default(),
            detectors: Detectors::default(),
            ch: Channels::default(),
            arrest: FallArrest::default(),
            latched: 0,
            seq: 0,
            last_force_n: 0.0,
            state: LoopState::AwaitingSetpoint,
            motor: cfg.motor,
            last_command_v: 0.0,
            patient: None,
        }
    }

    /// The patient the loop carries, if a supervisor has said.
    pub fn patient(&self) -> Option<PatientSettings> {
        self.patient
    }

    /// The patient's weight, N, if known.
    pub fn weight_n(&self) -> Option<f64> {
        self.patient.map(|p| p.mass_kg * bws_config::G)
    }

    /// Takes the patient of a followed supervisor's heartbeat: mass within
    /// [`MASS_RANGE_KG`], fall limit within `fall.min_limit_m..=fall.max_limit_m` or 0 (off:
    /// the therapist let the patient sit). `Err` names what is wrong (the loop keeps what it
    /// had).
    pub fn set_patient(&mut self, p: PatientSettings) -> Result<(), &'static str> {
        if !(p.mass_kg >= MASS_RANGE_KG.0 && p.mass_kg <= MASS_RANGE_KG.1) {
            return Err("mass_out_of_range");
        }
        if p.fall_limit_m != 0.0 && !self.cfg.fall.limit_allowed(p.fall_limit_m) {
            return Err("fall_limit_out_of_range");
        }
        self.patient = Some(p);
        Ok(())
    }

    /// The fall detector's state (for reports and tests).
    pub fn fall_detector(&self) -> &FallDetector {
        self.arrest.detector()
    }

    /// The hardware (for reports that inspect the simulation).
    pub fn hardware(&self) -> &H {
        &self.hw
    }

    /// The reference the controller tracks now (slew-limited), N.
    pub fn setpoint_n(&self) -> f64 {
        self.follow.reference_n
    }

    /// The last accepted setpoint, N.
    pub fn target_n(&self) -> f64 {
        self.follow.target_n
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
        self.follow.epoch()
    }

    /// Setpoints applied, ignored, and messages of a foreign epoch, so far.
    pub fn counts(&self) -> (u64, u64, u64) {
        (
            self.follow.accepted,
            self.follow.ignored,
            self.follow.foreign,
        )
    }

    /// A supervisor heartbeat of `epoch` at loop time `t_s` ([`Following::offer_heartbeat`]);
    /// returns whether it was followed.
    pub fn offer_heartbeat(&mut self, epoch: u64, t_s: f64) -> bool {
        self.follow
            .offer_heartbeat(epoch, t_s, self.cfg.heartbeat_timeout_s)
    }

    /// Offers a setpoint ([`Following::offer_setpoint`]); returns whether it was applied.
    pub fn offer_setpoint(&mut self, sp: Setpoint) -> bool {
        let measured = self.detectors.measured();
        // Without the patient's weight the loop could not arrest a fall: it carries no more
        // than the pretension (a setpoint above it is out of limits, and flagged).
        let max = if self.patient.is_some() {
            self.cfg.limits.max_setpoint_n
        } else {
            self.cfg.pretension_n.min(self.cfg.limits.max_setpoint_n)
        };
        match self.follow.offer_setpoint(sp, max, measured) {
            Offer::Ignored => false,
            Offer::Applied => true,
            Offer::TakeOver => {
                self.take_over_here();
                true
            }
        }
    }

    /// Lowers a caught patient at `rate_m_per_s` if `epoch` is the followed supervisor's and
    /// the loop holds a fall; `Err` says why not.
    pub fn lower(&mut self, epoch: u64, rate_m_per_s: f64) -> Result<(), &'static str> {
        if !self.follow.follows(epoch) {
            return Err("foreign_epoch");
        }
        let holding = self.latched & flags::FALL != 0;
        self.arrest.lower(&self.cfg.fall, rate_m_per_s, holding)
    }

    /// The fall limit in force, m: the patient's, while the loop knows the weight and its
    /// target is above the pretension (at the pretension nothing carries the patient: the
    /// limit is not armed, as on commercial units at zero support).
    pub fn armed_limit_m(&self) -> Option<f64> {
        self.patient
            .filter(|p| self.supporting() && p.fall_limit_m > 0.0)
            .map(|p| p.fall_limit_m)
    }

    /// A session carries the patient: the target above the pretension, the patient's weight
    /// known, a setpoint followed (the fall limit armed, or off for sitting down).
    fn supporting(&self) -> bool {
        self.follow.target_n > self.cfg.pretension_n
            && self.patient.is_some()
            && !self.follow.awaiting
    }

    /// Bumpless takeover at the measured force: reference there, controller at equilibrium,
    /// detectors and the fall test re-anchored.
    fn take_over_here(&mut self) {
        let f = self.last_force_n;
        self.follow.reference_n = f;
        self.st = self.ctl.equilibrium(f, f);
        self.detectors.re_anchor(&self.cfg, f, self.ch.cable_m);
        self.arrest
            .take_over(arrest::harness_raw_m(&self.cfg, self.ch.cable_m, f));
    }

    /// True when the unit carries no load (controller changes allowed).
    pub fn unloaded(&self) -> bool {
        self.follow.target_n.max(self.follow.reference_n) <= self.cfg.unloaded_threshold_n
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
        self.st = self
            .ctl
            .equilibrium(self.follow.reference_n, self.last_force_n);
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
        if !self.follow.follows(epoch) {
            return false;
        }
        self.latched = 0;
        if !self.follow.awaiting {
            self.take_over_here();
            self.follow.target_n = self.last_force_n;
        }
        true
    }

    /// Clears every latched fault but the fall, if `epoch` is the followed supervisor's and
    /// the loop holds a fall: a sensor, link or drive fault (or an emergency stop) stopped the
    /// motor while it held a caught patient, and the arrest gets it back, holding the cable
    /// and the harness where they are now (bumpless: it commands nothing until a `lower`). The
    /// fall stays latched, so a lowering can be commanded again (SAFETY row 56). `Err` says
    /// why not.
    pub fn reset_keeping_fall(&mut self, epoch: u64) -> Result<(), &'static str> {
        if !self.follow.follows(epoch) {
            return Err("foreign_epoch");
        }
        if self.latched & flags::FALL == 0 {
            return Err("no_fall_arrested");
        }
        self.latched = flags::FALL;
        let f = self.last_force_n;
        self.detectors.re_anchor(&self.cfg, f, self.ch.cable_m);
        self.arrest.hold_here(&self.cfg, self.ch.cable_m, f);
        Ok(())
    }

    /// One period at loop time `t_s`; `stopping` commands 0 V and marks the sample final.
    pub fn tick(&mut self, t_s: f64, stopping: bool) -> Sample {
        let reading = self.hw.read(t_s);
        // The model follows the command that was held over the period just ended.
        self.motor.step(self.last_command_v);
        self.ch.take(&reading, &self.motor);
        if self.ch.drive_n.is_none() {
            self.detectors.forget_drive();
        }
        let mut fl = self.follow.take_pending();
        let active = !self.follow.awaiting && self.latched == 0 && !stopping;
        if reading.force_n.is_finite() {
            let y = reading.force_n;
            let dt = reading.since_last_s.unwrap_or(self.cfg.dt_s);
            let cx = detection::Context {
                cfg: &self.cfg,
                ch: &self.ch,
                reference_n: self.follow.reference_n,
                last_command_v: self.last_command_v,
                active,
            };
            self.latched |= self.detectors.detect(y, dt, &cx);
            self.detectors.remember(Some(y));
            self.last_force_n = y;
            let watching = arrest::Watching {
                latched: self.latched,
                stopping,
                carrying: self.ch.encoder && !self.follow.awaiting,
                limit_m: self.armed_limit_m(),
                supporting: self.supporting(),
            };
            if self.arrest.watch(&self.cfg, &self.ch, y, dt, watching) {
                self.latched |= flags::FALL;
            }
        } else {
            self.latched |= flags::SENSOR_FAULT;
            self.detectors.remember(None);
        }
        if reading.fault {
            self.latched |= flags::HARDWARE_FAULT;
        }
        if self
            .follow
            .supervisor_lost(t_s, self.cfg.heartbeat_timeout_s)
        {
            fl |= flags::SUPERVISOR_LOST;
        }
        let force = self.last_force_n;
        if self.follow.awaiting {
            // Nothing to track yet: the reference shows what the cable carries.
            fl |= flags::AWAITING_SETPOINT;
        }
        if self.patient.is_none() {
            fl |= flags::NO_PATIENT_WEIGHT;
        }
        let step = self.cfg.limits.max_setpoint_rate_n_per_s * self.cfg.dt_s;
        self.follow.advance(force, step);
        let reference = self.follow.reference_n;
        let (command, state) = if stopping {
            fl |= flags::SHUTDOWN;
            (0.0, LoopState::Shutdown)
        } else if self.latched & flags::FALL != 0 && self.latched & flags::STOPS_ARREST == 0 {
            let w = self.weight_n();
            self.arrest.command(&self.cfg, &self.ch, force, w)
        } else if self.latched != 0 {
            (0.0, LoopState::MotorStopped)
        } else if self.follow.awaiting {
            (0.0, LoopState::AwaitingSetpoint)
        } else {
            let out = self.ctl.step(&mut self.st, reference, force);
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
            reference_n: reference,
            force_n: force,
            command_v: command,
            error_n: reference - force,
            state,
            flags: fl | self.latched,
            drive_force_n: self.ch.drive_n,
            harness_est_m: self.arrest.harness_est_m(),
            true_force_n: reading.truth.map(|t| t.force_n),
            harness_m: reading.truth.map(|t| t.harness_m),
            below_standing_m: self.arrest.below_standing_m(),
        };
        self.seq += 1;
        s
    }
}

#[cfg(test)]
mod tests {
    use crate::engine::testkit::*;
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
        let mut e = taken_over(Late(false), 100.0);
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
    fn without_a_patient_weight_the_loop_carries_no_more_than_the_pretension() {
        // A loop that knows nobody's weight could not arrest a fall: it does not leave
        // awaiting_setpoint for a setpoint above the pretension (SAFETY row 41), says why in
        // every sample, and takes the setpoint once a followed supervisor names the patient.
        let mut e = LoopEngine::new(
            script(vec![20.0]),
            controller(),
            ControllerKind::TwoDof,
            config(limits()),
        );
        e.offer_heartbeat(EPOCH, 0.0);
        let s = e.tick(0.0, false);
        assert_ne!(s.flags & flags::NO_PATIENT_WEIGHT, 0);
        assert!(!e.offer_setpoint(sp(1, 150.0)), "150 N without a weight");
        let s = e.tick(DT, false);
        assert_eq!(s.state, LoopState::AwaitingSetpoint);
        assert_ne!(s.flags & flags::SETPOINT_REJECTED, 0);
        assert!(e.armed_limit_m().is_none());
        // The pretension itself is taken (the cable stays taut between patients).
        assert!(e.offer_setpoint(sp(2, 20.0)));
        assert!(!e.offer_setpoint(sp(3, 21.0)));
        // A patient out of range is refused by name and changes nothing.
        let mut bad = PATIENT;
        bad.mass_kg = 5.0;
        assert_eq!(e.set_patient(bad), Err("mass_out_of_range"));
        bad = PATIENT;
        bad.fall_limit_m = 0.5;
        assert_eq!(e.set_patient(bad), Err("fall_limit_out_of_range"));
        assert_eq!(e.patient(), None);
        e.set_patient(PATIENT).expect("patient");
        assert!(e.offer_setpoint(sp(4, 150.0)));
        let s = e.tick(2.0 * DT, false);
        assert_eq!(s.flags & flags::NO_PATIENT_WEIGHT, 0);
        assert_eq!(e.target_n(), 150.0);
        assert_eq!(e.armed_limit_m(), Some(PATIENT.fall_limit_m));
        // The therapist let the patient sit: a limit of 0 is "off", the weight stays.
        let mut sit = PATIENT;
        sit.fall_limit_m = 0.0;
        e.set_patient(sit).expect("off");
        assert_eq!(e.armed_limit_m(), None);
        assert!(e.weight_n().is_some());
        assert!((e.weight_n().expect("w") - 75.0 * bws_config::G).abs() < 1e-9);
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
