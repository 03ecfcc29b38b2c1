//! One control period, without timing or I/O: what the real-time thread runs each tick.
//!
//! The engine owns the hardware, the active controller and its state, the setpoint filter and
//! the hard limits. It is driven by [`crate::runner`] in real time and by the offline reports
//! (walking disturbance) as fast as the CPU goes; unit tests drive it sample by sample.
//!
//! Hard limits are the last line of defence, whatever the supervisor says:
//! - the command never exceeds `limits.max_command_v` (and the servo's ±10 V);
//! - a non-finite or implausible force reading, or a hardware fault, stops the motor (0 V, the
//!   winch holds the cable) in the same sample and latches `SENSOR_FAULT`/`HARDWARE_FAULT`;
//! - a force above `limits.max_force_n` stops the motor and latches `FORCE_LIMIT`;
//! - setpoints above `limits.max_setpoint_n`, negative or non-finite are ignored and counted.
//!
//! Latched faults stay until [`LoopEngine::reset_faults`]. If the supervisor's heartbeat is
//! older than the timeout the loop keeps tracking the last accepted setpoint (it does not drop
//! the patient) and raises `SUPERVISOR_LOST`.

use crate::hardware::Hardware;
use bws_config::Limits;
use bws_control::{ControllerState, DiscreteController};
use bws_messages::{flags, LoopState, Sample, Setpoint};

/// Fixed settings of the engine.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EngineConfig {
    /// Control period, s.
    pub dt_s: f64,
    /// Hard limits.
    pub limits: Limits,
    /// Supervisor heartbeat timeout, s.
    pub heartbeat_timeout_s: f64,
    /// "Unloaded" threshold for controller changes, N.
    pub unloaded_threshold_n: f64,
    /// Setpoint before the first accepted one, N.
    pub initial_setpoint_n: f64,
}

/// Which controller runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControllerKind {
    /// 2-DOF.
    TwoDof,
    /// PID.
    Pid,
}

impl ControllerKind {
    /// Wire name.
    pub fn name(self) -> &'static str {
        match self {
            ControllerKind::TwoDof => "twodof",
            ControllerKind::Pid => "pid",
        }
    }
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
    setpoint_n: f64,
    last_seq: Option<u64>,
    /// Setpoints applied.
    pub accepted: u64,
    /// Setpoints ignored (stale, duplicate, out of order, out of limits).
    pub ignored: u64,
    latched: u32,
    pending: u32,
    seq: u64,
    last_force_n: f64,
    state: LoopState,
}

impl<H: Hardware> LoopEngine<H> {
    /// An engine running `ctl` on `hw`.
    pub fn new(hw: H, ctl: DiscreteController, kind: ControllerKind, cfg: EngineConfig) -> Self {
        LoopEngine {
            hw,
            ctl,
            kind,
            st: ControllerState::default(),
            cfg,
            setpoint_n: cfg.initial_setpoint_n,
            last_seq: None,
            accepted: 0,
            ignored: 0,
            latched: 0,
            pending: 0,
            seq: 0,
            last_force_n: 0.0,
            state: LoopState::Tracking,
        }
    }

    /// The hardware (for reports that inspect the simulation).
    pub fn hardware(&self) -> &H {
        &self.hw
    }

    /// Current setpoint, N.
    pub fn setpoint_n(&self) -> f64 {
        self.setpoint_n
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

    /// Offers a setpoint; returns whether it was applied.
    pub fn offer_setpoint(&mut self, sp: Setpoint) -> bool {
        let fresh = self.last_seq.is_none_or(|l| sp.seq > l);
        let in_limits = sp.force_n.is_finite()
            && sp.force_n >= 0.0
            && sp.force_n <= self.cfg.limits.max_setpoint_n;
        if !fresh {
            self.ignored += 1;
            return false;
        }
        if !in_limits {
            self.ignored += 1;
            self.pending |= flags::SETPOINT_REJECTED;
            // The sequence number is consumed: a later valid setpoint must still be newer.
            self.last_seq = Some(sp.seq);
            return false;
        }
        self.last_seq = Some(sp.seq);
        self.setpoint_n = sp.force_n;
        self.accepted += 1;
        true
    }

    /// True when the unit carries no load (controller changes allowed).
    pub fn unloaded(&self) -> bool {
        self.setpoint_n <= self.cfg.unloaded_threshold_n
            && self.last_force_n <= self.cfg.unloaded_threshold_n
    }

    /// Replaces the controller if the unit is unloaded.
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
        self.st = ControllerState::default();
        Ok(())
    }

    /// Emergency stop: the motor goes to 0 V (the winch holds) from this sample until a reset.
    pub fn estop(&mut self) {
        self.latched |= flags::ESTOP;
    }

    /// Clears latched faults; the controller restarts from rest.
    pub fn reset_faults(&mut self) {
        self.latched = 0;
        self.st = ControllerState::default();
    }

    /// One period at loop time `t_s`. `heartbeat_age_s` is the time since the last supervisor
    /// heartbeat (`None`: never heard); `stopping` commands 0 V and marks the sample final.
    pub fn tick(&mut self, t_s: f64, heartbeat_age_s: Option<f64>, stopping: bool) -> Sample {
        let reading = self.hw.read(t_s);
        let lim = &self.cfg.limits;
        let mut fl = std::mem::take(&mut self.pending);
        let plausible = reading.force_n.is_finite()
            && reading.force_n >= lim.min_plausible_n
            && reading.force_n <= lim.max_plausible_n;
        if !plausible {
            self.latched |= flags::SENSOR_FAULT;
        } else if reading.force_n > lim.max_force_n {
            self.latched |= flags::FORCE_LIMIT;
        }
        if reading.fault {
            self.latched |= flags::HARDWARE_FAULT;
        }
        if heartbeat_age_s.is_none_or(|a| a > self.cfg.heartbeat_timeout_s) {
            fl |= flags::SUPERVISOR_LOST;
        }
        let force = if reading.force_n.is_finite() {
            reading.force_n
        } else {
            0.0
        };
        self.last_force_n = force;
        let (command, state) = if stopping {
            fl |= flags::SHUTDOWN;
            (0.0, LoopState::Shutdown)
        } else if self.latched != 0 {
            (0.0, LoopState::MotorStopped)
        } else {
            let out = self
                .ctl
                .step(&mut self.st, self.setpoint_n, reading.force_n);
            let max = lim.max_command_v;
            let u = if out.u.is_finite() {
                out.u.clamp(-max, max)
            } else {
                0.0
            };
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
        self.hw.write(command);
        self.state = state;
        let s = Sample {
            seq: self.seq,
            t_s,
            reference_n: self.setpoint_n,
            force_n: force,
            command_v: command,
            error_n: self.setpoint_n - force,
            state,
            flags: fl | self.latched,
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

    /// Hardware that returns scripted readings and records commands.
    struct Script {
        readings: Vec<f64>,
        k: usize,
        commands: Vec<f64>,
    }

    impl Hardware for Script {
        fn read(&mut self, _t: f64) -> Reading {
            let f = self.readings[self.k.min(self.readings.len() - 1)];
            self.k += 1;
            Reading {
                force_n: f,
                fault: false,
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
        Limits {
            max_command_v: 10.0,
            max_force_n: 900.0,
            min_plausible_n: -50.0,
            max_plausible_n: 1500.0,
            max_setpoint_n: 800.0,
        }
    }

    fn controller() -> DiscreteController {
        let plant = SeaParams::default().plant().expect("plant");
        design(&plant, Weights::new(3.0, 10.0, 2.0).expect("w"))
            .expect("design")
            .controller()
            .expect("ctl")
            .discretize(1e-3, Discretization::TUSTIN)
            .expect("disc")
            .realize(-10.0, 10.0)
            .expect("rt")
    }

    fn engine(readings: Vec<f64>) -> LoopEngine<Script> {
        let cfg = EngineConfig {
            dt_s: 1e-3,
            limits: limits(),
            heartbeat_timeout_s: 0.2,
            unloaded_threshold_n: 5.0,
            initial_setpoint_n: 0.0,
        };
        LoopEngine::new(
            Script {
                readings,
                k: 0,
                commands: vec![],
            },
            controller(),
            ControllerKind::TwoDof,
            cfg,
        )
    }

    fn sp(seq: u64, force_n: f64) -> Setpoint {
        Setpoint {
            version: PROTOCOL_VERSION,
            seq,
            force_n,
        }
    }

    #[test]
    fn setpoint_filter_counts_stale_duplicate_and_out_of_limit() {
        let mut e = engine(vec![0.0]);
        assert!(e.offer_setpoint(sp(1, 50.0)));
        assert!(!e.offer_setpoint(sp(1, 60.0))); // duplicate
        assert!(!e.offer_setpoint(sp(0, 70.0))); // out of order
        assert!(!e.offer_setpoint(sp(2, 5000.0))); // above max_setpoint_n
        assert!(!e.offer_setpoint(sp(3, f64::NAN)));
        assert!(!e.offer_setpoint(sp(4, -1.0)));
        assert!(e.offer_setpoint(sp(5, 80.0)));
        assert_eq!((e.accepted, e.ignored), (2, 5));
        assert_eq!(e.setpoint_n(), 80.0);
        let s = e.tick(0.0, Some(0.0), false);
        assert_ne!(s.flags & flags::SETPOINT_REJECTED, 0);
        let s = e.tick(0.001, Some(0.0), false);
        assert_eq!(s.flags & flags::SETPOINT_REJECTED, 0);
    }

    #[test]
    fn sensor_fault_stops_the_motor_in_the_same_sample_and_latches() {
        let mut readings = vec![10.0; 5];
        readings.push(f64::NAN);
        readings.extend(vec![10.0; 5]);
        let mut e = engine(readings);
        e.offer_setpoint(sp(1, 100.0));
        for k in 0..5 {
            let s = e.tick(k as f64 * 1e-3, Some(0.0), false);
            assert_ne!(s.command_v, 0.0);
        }
        let s = e.tick(0.005, Some(0.0), false);
        assert_eq!(s.command_v, 0.0);
        assert_eq!(s.state, LoopState::MotorStopped);
        assert_ne!(s.flags & flags::SENSOR_FAULT, 0);
        assert!(s.force_n.is_finite());
        // latched although the sensor recovered
        let s = e.tick(0.006, Some(0.0), false);
        assert_eq!(s.command_v, 0.0);
        e.reset_faults();
        let s = e.tick(0.007, Some(0.0), false);
        assert_ne!(s.command_v, 0.0);
        assert_eq!(s.state, LoopState::Tracking);
        e.estop();
        let s = e.tick(0.008, Some(0.0), false);
        assert_eq!((s.command_v, s.state), (0.0, LoopState::MotorStopped));
        assert_ne!(s.flags & flags::ESTOP, 0);
    }

    #[test]
    fn implausible_and_overforce_readings_stop_the_motor() {
        for (reading, flag) in [
            (2000.0, flags::SENSOR_FAULT),
            (-80.0, flags::SENSOR_FAULT),
            (950.0, flags::FORCE_LIMIT),
        ] {
            let mut e = engine(vec![reading]);
            e.offer_setpoint(sp(1, 100.0));
            let s = e.tick(0.0, Some(0.0), false);
            assert_eq!(s.command_v, 0.0, "{reading}");
            assert_ne!(s.flags & flag, 0, "{reading}");
        }
    }

    #[test]
    fn holds_the_setpoint_when_the_supervisor_is_lost() {
        let mut e = engine(vec![100.0]);
        e.offer_setpoint(sp(1, 120.0));
        let s = e.tick(0.0, Some(0.1), false);
        assert_eq!(s.state, LoopState::Tracking);
        assert_eq!(s.flags & flags::SUPERVISOR_LOST, 0);
        let s = e.tick(0.001, Some(0.3), false);
        assert_eq!(s.state, LoopState::Holding);
        assert_ne!(s.flags & flags::SUPERVISOR_LOST, 0);
        assert_eq!(s.reference_n, 120.0);
        assert!(s.command_v > 0.0, "still pulling toward the held setpoint");
        let s = e.tick(0.002, None, false);
        assert_ne!(s.flags & flags::SUPERVISOR_LOST, 0);
    }

    #[test]
    fn command_limit_and_sequence_numbers() {
        let mut e = engine(vec![0.0]);
        e.offer_setpoint(sp(1, 700.0));
        for k in 0..20 {
            let s = e.tick(k as f64 * 1e-3, Some(0.0), false);
            assert!(s.command_v.abs() <= 10.0);
            assert_eq!(s.seq, k);
        }
        let s = e.tick(0.02, Some(0.0), false);
        assert_ne!(s.flags & flags::SATURATED, 0);
        let s = e.tick(0.021, Some(0.0), true);
        assert_eq!(s.command_v, 0.0);
        assert_eq!(s.state, LoopState::Shutdown);
    }

    #[test]
    fn controller_changes_only_while_unloaded() {
        let mut e = engine(vec![0.0]);
        assert!(e
            .try_swap_controller(controller(), ControllerKind::Pid)
            .is_ok());
        assert_eq!(e.kind(), ControllerKind::Pid);
        e.offer_setpoint(sp(1, 200.0));
        e.tick(0.0, Some(0.0), false);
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
