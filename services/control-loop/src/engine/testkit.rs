//! What the engine's unit tests share: scripted hardware, the default limits and controller,
//! an engine taken over by a test supervisor, and the simulated SEA hanging at 100 N.

pub(crate) use super::*;
pub(crate) use bws_control::{design, Discretization, SeaParams, Weights};
pub(crate) use bws_hardware::Reading;
pub(crate) use bws_messages::{MAX_SEQ_STEP, PROTOCOL_VERSION};
pub(crate) use std::sync::Arc;

pub(crate) const EPOCH: u64 = 77;
/// The test supervisor's patient: 75 kg, the default fall limit.
pub(crate) const PATIENT: PatientSettings = PatientSettings {
    mass_kg: 75.0,
    fall_limit_m: 0.07,
};
pub(crate) const DT: f64 = 1e-3;

/// Hardware that returns scripted readings and records commands.
pub(crate) struct Script {
    pub(crate) readings: Vec<f64>,
    pub(crate) k: usize,
    pub(crate) commands: Vec<f64>,
    pub(crate) fault_at: Option<usize>,
    /// `since_last_s` of each reading (empty: one loop period each).
    pub(crate) since: Vec<Option<f64>>,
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

pub(crate) fn limits() -> Limits {
    bws_config::default_config().expect("defaults").limits
}

pub(crate) fn controller() -> DiscreteController {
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

pub(crate) fn config(limits: Limits) -> EngineConfig {
    EngineConfig {
        dt_s: DT,
        limits,
        heartbeat_timeout_s: 0.2,
        unloaded_threshold_n: 5.0,
        spring_n_per_m: 460.0,
        motor: MotorModel::new(&SeaParams::default(), DT).expect("motor"),
        fall: bws_config::default_config().expect("defaults").fall,
        pretension_n: 20.0,
        cable_speed_m_per_s_per_v: cable_speed_per_volt(&SeaParams::default()).expect("g"),
    }
}

/// Scripted hardware that returns `readings` (the last one for ever) and records commands.
pub(crate) fn script(readings: Vec<f64>) -> Script {
    Script {
        readings,
        k: 0,
        commands: vec![],
        fault_at: None,
        since: vec![],
    }
}

pub(crate) fn engine_with(readings: Vec<f64>, limits: Limits) -> LoopEngine<Script> {
    let mut e = LoopEngine::new(
        script(readings),
        controller(),
        ControllerKind::TwoDof,
        config(limits),
    );
    assert!(e.offer_heartbeat(EPOCH, 0.0));
    e.set_patient(PATIENT).expect("patient");
    // One period before any setpoint, as in service: the loop has read the force.
    let s = e.tick(0.0, false);
    assert_eq!(s.command_v, 0.0);
    e
}

pub(crate) fn engine(readings: Vec<f64>) -> LoopEngine<Script> {
    engine_with(readings, limits())
}

pub(crate) fn sp(seq: u64, force_n: f64) -> Setpoint {
    Setpoint {
        version: PROTOCOL_VERSION,
        epoch: EPOCH,
        seq,
        force_n,
    }
}

/// `n` periods with a fresh heartbeat each.
pub(crate) fn run(e: &mut LoopEngine<Script>, t0: &mut f64, n: usize) -> Vec<Sample> {
    (0..n)
        .map(|_| {
            *t0 += DT;
            e.offer_heartbeat(EPOCH, *t0);
            e.tick(*t0, false)
        })
        .collect()
}

/// Hardware without the drive's channels (no encoder, no drive force): the loop falls
/// back on its motor model.
pub(crate) struct NoDrive<H: Hardware>(pub(crate) H);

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
pub(crate) fn sea_at_100_n<H: Hardware>(
    wrap: impl FnOnce(bws_sim::sea::SimulatedSea) -> H,
) -> (LoopEngine<H>, Arc<bws_sim::sea::SimInputs>, f64) {
    use bws_sim::sea::{SimInputs, SimulatedSea};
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
    let mut e = taken_over(wrap(sea), 100.0);
    let mut t = 0.0;
    let calm = ticks(&mut e, &mut t, 1000);
    assert!(calm.iter().all(|x| x.flags & flags::DETECTED == 0));
    (e, inputs, t)
}

pub(crate) fn ticks<H: Hardware>(e: &mut LoopEngine<H>, t: &mut f64, n: usize) -> Vec<Sample> {
    (0..n)
        .map(|_| {
            *t += DT;
            e.offer_heartbeat(EPOCH, *t);
            e.tick(*t, false)
        })
        .collect()
}

pub(crate) fn drift(inputs: &bws_sim::sea::SimInputs) {
    use bws_sim::sea::{FaultKind, FaultSpec};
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
pub(crate) fn residual_at(s: &[Sample]) -> usize {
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

/// An engine on `hw` with the default controller and limits, following the test supervisor,
/// one period read, and taken over by a setpoint of `force_n`.
pub(crate) fn taken_over<H: Hardware>(hw: H, force_n: f64) -> LoopEngine<H> {
    let mut e = LoopEngine::new(hw, controller(), ControllerKind::TwoDof, config(limits()));
    e.offer_heartbeat(EPOCH, 0.0);
    e.set_patient(PATIENT).expect("patient");
    e.tick(0.0, false);
    e.offer_setpoint(sp(1, force_n));
    e
}
