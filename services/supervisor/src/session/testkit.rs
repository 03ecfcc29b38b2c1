//! What the session's unit tests share: the default configuration, loop samples and
//! statistics, a session driven through time ([`Sim`]), and a way to reach any state.

pub(crate) use super::*;
pub(crate) use crate::profile::Shape;
pub(crate) use bws_config::G;
pub(crate) use bws_messages::{flags, LoopState, LoopStats, Sample};
pub(crate) use SessionState::*;

pub(crate) fn cfg() -> SupervisorConfig {
    bws_config::default_config().expect("config").supervisor
}

pub(crate) fn sample(t: f64, reference: f64, force: f64, fl: u32) -> Sample {
    Sample {
        flags: fl,
        ..Sample::tracking(0, t, reference, force)
    }
}

/// A sample of the loop holding a caught patient: the force and harness height it reports.
pub(crate) fn arrested(t: f64, force: f64, harness_m: f64) -> Sample {
    Sample {
        state: LoopState::Arrested,
        harness_est_m: Some(harness_m),
        ..sample(t, force, force, flags::FALL | flags::SENSOR_SATURATED)
    }
}

/// Loop statistics at t = 1 s with nothing to report, naming `epoch`.
pub(crate) fn stats(epoch: u64) -> LoopStats {
    LoopStats {
        version: 1,
        unit: "u".into(),
        t_s: 1.0,
        rate_hz: 1000.0,
        periods: 0,
        startup_ms: 0.0,
        period_mean_us: 0.0,
        period_error_p50_us: 0.0,
        period_error_p99_us: 0.0,
        period_error_max_us: 0.0,
        lateness_p50_us: 0.0,
        lateness_p99_us: 0.0,
        lateness_max_us: 0.0,
        lateness_recent_p50_us: 0.0,
        lateness_recent_p99_us: 0.0,
        overruns: 0,
        dropped_samples: 0,
        step_cpu_mean_ns: 0.0,
        step_cpu_max_ns: 0.0,
        setpoints_accepted: 0,
        patient_mass_kg: Some(75.0),
        fall_limit_m: Some(0.07),
        setpoints_ignored: 0,
        rt: Default::default(),
        flags: 0,
        state: LoopState::Tracking,
        controller: bws_messages::ControllerKind::TwoDof,
        epoch,
        foreign_messages: 0,
        io: None,
        late: Default::default(),
        setpoint_path: Default::default(),
    }
}

/// A supervisor with a perfectly tracking loop, run until `until` holds or 60 s pass.
pub(crate) struct Sim {
    pub(crate) s: Session,
    pub(crate) t: f64,
}

impl Sim {
    pub(crate) fn new() -> Sim {
        let mut s = Session::new(cfg(), "u", Some(75.0));
        s.on_sample(&sample(0.0, 0.0, 0.0, 0), 0.0);
        Sim { s, t: 0.0 }
    }
    pub(crate) fn run(&mut self, secs: f64) {
        let dt = 0.002;
        for _ in 0..(secs / dt) as usize {
            self.t += dt;
            let sp = self.s.tick(self.t, dt);
            self.s.on_sample(&sample(self.t, sp, sp, 0), self.t);
        }
    }
    pub(crate) fn cmd(&mut self, c: SessionCommand) -> Result<String, Rejection> {
        self.s.command(&c, self.t).0
    }
    pub(crate) fn until(&mut self, st: SessionState) {
        for _ in 0..30_000 {
            if self.s.state() == st {
                return;
            }
            self.run(0.002);
        }
        panic!("never reached {st:?}, in {:?}", self.s.state());
    }
}

/// Drives a fresh supervisor into `st`.
pub(crate) fn reach(st: SessionState) -> Sim {
    let mut m = Sim::new();
    match st {
        Idle => {}
        Pretensioning => {
            m.cmd(SessionCommand::SetSupportN(200.0)).expect("target");
            m.cmd(SessionCommand::Start).expect("start");
        }
        Ramping => {
            m.cmd(SessionCommand::SetSupportN(200.0)).expect("target");
            m.cmd(SessionCommand::Start).expect("start");
            m.until(Ramping);
        }
        Supporting => {
            m.cmd(SessionCommand::SetSupportN(100.0)).expect("target");
            m.cmd(SessionCommand::Start).expect("start");
            m.until(Supporting);
        }
        Unloading => {
            m = reach(Supporting);
            m.cmd(SessionCommand::Stop).expect("stop");
        }
        Fault => {
            m = reach(Supporting);
            m.s.on_sample(&sample(m.t, 100.0, 100.0, flags::SENSOR_FAULT), m.t);
        }
        EmergencyStop => {
            m = reach(Supporting);
            m.cmd(SessionCommand::EStop).expect("estop");
        }
        FallArrested => {
            m = reach(Supporting);
            m.s.on_sample(&arrested(m.t, 229.9, -0.07), m.t);
        }
    }
    assert_eq!(m.s.state(), st);
    m
}

pub(crate) const ALL: [SessionState; 8] = [
    Idle,
    Pretensioning,
    Ramping,
    Supporting,
    Unloading,
    Fault,
    EmergencyStop,
    FallArrested,
];

pub(crate) fn excitation(amplitude: f64, seconds: f64) -> Profile {
    Profile::new(
        Shape::Multisine {
            f0_hz: 0.5,
            f1_hz: 8.0,
        },
        amplitude,
        seconds,
        0.5,
    )
    .expect("multisine")
}
