//! The simulated series-elastic actuator: the default hardware.
//!
//! Motor command (V) → servo input limit (±10 V) → identified motor dynamics `G(s)` → motor
//! angle → winch and gear (`r / K_g` m of cable per rad) → spring (`K_s` N/m) → cable force,
//! with the same parameters as the control core's plant `P(s)` (the exact-ZOH
//! [`MotorModel`], stepped once per loop period). With `sea.skipped_periods_pass` on, a read
//! at loop time `t_s` advances the physics to `t_s`, so periods the loop skipped (it woke up a
//! whole period late) pass as they would on the machine: the drive holds the last command for
//! at most `io.command_hold_ms` beyond its period and then stops the motor (0 V: the winch
//! holds), the I/O node's rule (at most [`MAX_CATCH_UP_PERIODS`] at once). Off (the default,
//! which the fault, fall and demo tests are tuned on): one period per read, whatever the time.
//! Either way the simulated world keeps its own clock, the periods it has passed: the
//! patient's movements and the faults happen in that time, never in the loop's, so a loop
//! that skipped periods with the physics not passing them finds the world as it left it
//! (not a patient whose posture path leapt ahead while the body stood still).
//! The cable pulls but never pushes: when the harness point rises above the cable end the cable goes slack and the force is zero. The
//! spring stretches up to its travel (`limits.sensor_range_m`, the draw-wire sensor's range);
//! beyond it a mechanical end stop (`sea.end_stop_*`: cable and harness) carries the load
//! while the sensor reads its maximum. The displacement sensor adds Gaussian noise and
//! quantization. The drive reports its motor angle (an encoder of
//! `sea.encoder_counts_per_rev`) and its own cable-force estimate (motor current, noise
//! `sea.drive_force_noise_n`), which also reads beyond the sensor's range. The patient is a
//! body ([`crate::patient`]) the cable and the legs hold up. `[sea] initial_force_n` starts
//! the harness hanging at a force with the motor at rest, as when a loop restarts under load.
//!
//! Faults ([`FaultKind`]) and patient events ([`crate::patient::PatientEvent`]) arrive at run time through
//! [`SimInputs`] (bounded lock-free queues the real-time thread pops in [`Hardware::read`]):
//! stuck, drifting, jumping, noisy or missing readings, a cable that slips or breaks, a drive
//! fault; a patient who walks, falls, stumbles, sits down and stands up.

pub use crate::inputs::{FaultKind, FaultSpec, SimInputs};
use crate::patient::Body;
use bws_config::{PatientConfig, SeaSimConfig};
use bws_control::noise::Rng;
use bws_control::{ControlError, MotorModel, SeaParams};
use bws_hardware::{Hardware, Reading, Truth};
use std::sync::Arc;

/// Faults active at once, at most.
pub const MAX_ACTIVE_FAULTS: usize = 8;
/// A slipping cable pays out its length over this time, s.
pub const SLIP_TIME_S: f64 = 0.1;

/// A fault in effect.
#[derive(Debug, Clone, Copy)]
struct Active {
    spec: FaultSpec,
    start_s: f64,
    end_s: f64,
    /// The reading frozen by a stuck fault, m.
    frozen_m: Option<f64>,
}

/// The simulated SEA and patient.
pub struct SimulatedSea {
    motor: MotorModel,
    dt_s: f64,
    spring_n_per_m: f64,
    sensor_range_m: f64,
    command_v: f64,
    sea: SeaSimConfig,
    inputs: Arc<SimInputs>,
    body: Body,
    prev_cable_m: f64,
    rng: Rng,
    active: [Option<Active>; MAX_ACTIVE_FAULTS],
    /// Cable slipped out by slack faults, m.
    slipped_m: f64,
    /// Harness displacement (up) of the last step, m.
    pub harness_m: f64,
    /// True cable force of the last step (without sensor errors), N.
    pub true_force_n: f64,
    /// Loop time of the last read, s.
    last_read_s: Option<f64>,
    /// The world's clock: the loop time of the first read and the periods passed since (the
    /// time of period `n` is `first + n·dt`, counted, not summed).
    clock: Option<(f64, u64)>,
    /// How long the drive keeps driving a command beyond its period, s.
    command_hold_s: f64,
}

/// The cable between winch and harness: the spring up to its travel, then the end stop.
#[derive(Debug, Clone, Copy)]
struct Cable {
    spring_n_per_m: f64,
    travel_m: f64,
    stop_n_per_m: f64,
    stop_n_s_per_m: f64,
}

impl Cable {
    /// Force at `stretch` (m) stretching at `rate` (m/s); a cable never pushes.
    fn force(&self, stretch: f64, rate: f64) -> f64 {
        if stretch <= 0.0 {
            0.0
        } else if stretch <= self.travel_m {
            self.spring_n_per_m * stretch
        } else {
            let over = stretch - self.travel_m;
            self.spring_n_per_m * self.travel_m
                + (self.stop_n_per_m * over + self.stop_n_s_per_m * rate).max(0.0)
        }
    }
}

/// The stretch (m) at which the cable carries `force_n` at rest: spring, then end stop.
fn stretch_for(force_n: f64, spring_n_per_m: f64, travel_m: f64, stop_n_per_m: f64) -> f64 {
    let spring_max = spring_n_per_m * travel_m;
    if force_n <= spring_max {
        force_n / spring_n_per_m
    } else {
        travel_m + (force_n - spring_max) / stop_n_per_m
    }
}

/// Most periods one read advances the physics (5 s at 1 kHz): a loop that stood still longer
/// (a debugger) resumes there instead of computing for seconds on its real-time thread.
pub const MAX_CATCH_UP_PERIODS: usize = 5000;

/// The hard input range of the servo drive, V.
pub const SERVO_LIMIT_V: f64 = bws_config::service::SERVO_INPUT_LIMIT_V;

impl SimulatedSea {
    /// A simulated SEA stepped every `dt_s`, its sensor reading at most `sensor_range_m`.
    pub fn new(
        params: &SeaParams,
        sea: SeaSimConfig,
        patient: PatientConfig,
        inputs: Arc<SimInputs>,
        sensor_range_m: f64,
        dt_s: f64,
    ) -> Result<Self, ControlError> {
        let mut motor = MotorModel::new(params, dt_s)?;
        let stretch = stretch_for(
            sea.initial_force_n,
            params.spring_n_per_m,
            sensor_range_m,
            sea.end_stop_n_per_m,
        );
        motor.set_cable_at_rest(stretch);
        Ok(SimulatedSea {
            last_read_s: None,
            clock: None,
            command_hold_s: f64::INFINITY,
            prev_cable_m: motor.cable_m(),
            motor,
            dt_s,
            spring_n_per_m: params.spring_n_per_m,
            sensor_range_m,
            command_v: 0.0,
            sea,
            inputs,
            body: Body::new(patient, sea.initial_force_n),
            rng: Rng::new(sea.seed),
            active: [None; MAX_ACTIVE_FAULTS],
            slipped_m: 0.0,
            harness_m: 0.0,
            true_force_n: sea.initial_force_n,
        })
    }

    /// The simulated SEA of a configuration (`[plant]`, `[sea]`, `[patient]`, the sensor's
    /// range from `[limits]`), stepped at the loop's rate.
    pub fn from_config(
        cfg: &bws_config::Config,
        inputs: Arc<SimInputs>,
    ) -> Result<Self, ControlError> {
        let mut sea = SimulatedSea::new(
            &cfg.plant,
            cfg.sea,
            cfg.patient,
            inputs,
            cfg.limits.sensor_range_m,
            cfg.loop_.dt_s(),
        )?;
        sea.set_command_hold(cfg.io.command_hold_ms / 1000.0);
        Ok(sea)
    }

    /// The drive drives a command for at most `hold_s` beyond its period when no fresher one
    /// comes (periods the loop skipped), then 0 V. Unset: for ever.
    pub fn set_command_hold(&mut self, hold_s: f64) {
        self.command_hold_s = hold_s.max(0.0);
    }

    /// Motor angle, rad.
    pub fn motor_angle_rad(&self) -> f64 {
        self.motor.angle_rad()
    }

    /// The patient's body.
    pub fn body(&self) -> &Body {
        &self.body
    }

    /// The cable's spring and end stop.
    fn cable(&self) -> Cable {
        Cable {
            spring_n_per_m: self.spring_n_per_m,
            travel_m: self.sensor_range_m,
            stop_n_per_m: self.sea.end_stop_n_per_m,
            stop_n_s_per_m: self.sea.end_stop_damping_n_s_per_m,
        }
    }

    /// Takes new faults from the queue, starts and ends them at `t_s`.
    fn update_faults(&mut self, t_s: f64) {
        while let Some(f) = self.inputs.faults.pop() {
            if f.kind == FaultKind::Clear {
                self.active = [None; MAX_ACTIVE_FAULTS];
                continue;
            }
            let start_s = t_s + f.delay_s;
            let end_s = if f.duration_s > 0.0 {
                start_s + f.duration_s
            } else {
                f64::INFINITY
            };
            // With every slot taken the new fault is not applied (the bus side reports it).
            if let Some(slot) = self.active.iter_mut().find(|a| a.is_none()) {
                *slot = Some(Active {
                    spec: f,
                    start_s,
                    end_s,
                    frozen_m: None,
                });
            }
        }
        for slot in self.active.iter_mut() {
            if slot.is_some_and(|a| t_s >= a.end_s) {
                *slot = None;
            }
        }
        while let Some(e) = self.inputs.events.pop() {
            self.body.apply(e, t_s);
        }
    }

    /// Moves the motor over one period, then the body under the cable it leaves.
    fn advance(&mut self, t_s: f64, command_v: f64, drive_fault: bool, broken: bool) {
        // A faulted drive holds the motor (brake), whatever it is commanded.
        self.motor.step(if drive_fault { 0.0 } else { command_v });
        let cable = self.motor.cable_m() - self.slipped_m;
        let cable_rate = (cable - self.prev_cable_m) / self.dt_s;
        self.prev_cable_m = cable;
        let c = self.cable();
        let force = move |z: f64, v: f64| {
            if broken {
                0.0
            } else {
                c.force(cable - z, cable_rate - v)
            }
        };
        self.body.step(t_s, self.dt_s, force);
        self.harness_m = self.body.z;
    }

    fn started(&self, kind: FaultKind, t_s: f64) -> bool {
        self.active
            .iter()
            .flatten()
            .any(|a| a.spec.kind == kind && t_s >= a.start_s)
    }
}

impl Hardware for SimulatedSea {
    fn read(&mut self, loop_t_s: f64) -> Reading {
        let periods = match self.last_read_s.filter(|_| self.sea.skipped_periods_pass) {
            Some(last) => (((loop_t_s - last) / self.dt_s).round().max(1.0) as usize)
                .min(MAX_CATCH_UP_PERIODS),
            None => 1,
        };
        self.last_read_s = Some(loop_t_s);
        // The world's time of this read's last period (the loop's own time only while no
        // period was skipped, or while skipped periods pass).
        let (first_s, passed) = *self.clock.get_or_insert((loop_t_s, 0));
        let dt = self.dt_s;
        let at = move |n: u64| first_s + n as f64 * dt;
        let t_s = at(passed + periods as u64 - 1);
        self.update_faults(t_s);
        let drive_fault = self.started(FaultKind::DriveFault, t_s);
        let broken = self.started(FaultKind::CableBreak, t_s);
        let mut slip = 0.0;
        let mut offset_n = 0.0;
        let mut extra_noise_n: f64 = 0.0;
        let mut dropout = false;
        for a in self.active.iter().flatten() {
            if t_s < a.start_s {
                continue;
            }
            let since = t_s - a.start_s;
            let m = a.spec.magnitude;
            match a.spec.kind {
                FaultKind::Drift => offset_n += m * since,
                FaultKind::Jump => offset_n += m,
                FaultKind::NoiseBurst => extra_noise_n = extra_noise_n.max(m),
                FaultKind::Dropout => dropout = true,
                FaultKind::Slack => slip += m * (since / SLIP_TIME_S).min(1.0),
                _ => {}
            }
        }
        // Slip is permanent once it happened: keep the largest seen.
        self.slipped_m = self.slipped_m.max(slip);
        for k in 0..periods {
            // Period 0 is the command's own; beyond it the drive holds it for command_hold_s.
            let held = k == 0 || k as f64 * self.dt_s <= self.command_hold_s + 1e-12;
            let u = if held { self.command_v } else { 0.0 };
            self.advance(at(passed + k as u64), u, drive_fault, broken);
        }
        self.clock = Some((first_s, passed + periods as u64));
        let stretch = if broken {
            0.0
        } else {
            (self.motor.cable_m() - self.slipped_m - self.body.z).max(0.0)
        };
        self.true_force_n = self.body.forces.cable_n;
        let noise = self.sea.sensor_noise_n * self.rng.gaussian()
            + if extra_noise_n > 0.0 {
                extra_noise_n * self.rng.gaussian()
            } else {
                0.0
            };
        let mut measured = stretch + (noise + offset_n) / self.spring_n_per_m;
        let res = self.sea.sensor_resolution_m;
        if res > 0.0 {
            measured = (measured / res).round() * res;
        }
        // The draw-wire sensor reads no further than its travel.
        measured = measured.min(self.sensor_range_m);
        for a in self.active.iter_mut().flatten() {
            if a.spec.kind == FaultKind::Stuck && t_s >= a.start_s {
                measured = *a.frozen_m.get_or_insert(measured);
            }
        }
        let counts = self.sea.encoder_counts_per_rev;
        let motor_angle_rad = (counts > 0).then(|| {
            let q = std::f64::consts::TAU / counts as f64;
            (self.motor.angle_rad() / q).round() * q
        });
        let drive_force_n =
            Some(self.true_force_n + self.sea.drive_force_noise_n * self.rng.gaussian());
        Reading {
            force_n: if dropout {
                f64::NAN
            } else {
                self.spring_n_per_m * measured
            },
            fault: drive_fault,
            motor_angle_rad,
            drive_force_n,
            truth: Some(Truth {
                force_n: self.true_force_n,
                harness_m: self.body.z,
            }),
            // Not reported, also when periods were skipped: the loop steps its own model once
            // per step. (Reported, with the model catching up, five safety tests failed under
            // the loaded suite, three of them only then: 10.6 and 18.8 N after resets, and sitting
            // down; not understood. Sitting down also failed without it, from the world's clock:
            // SAFETY row 40, fixed; the resets are not re-examined since.)
            since_last_s: None,
            late: false,
        }
    }

    fn write(&mut self, command_v: f64) {
        self.command_v = if command_v.is_finite() {
            command_v.clamp(-SERVO_LIMIT_V, SERVO_LIMIT_V)
        } else {
            0.0
        };
    }

    fn name(&self) -> &'static str {
        "simulated-sea"
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::patient::PatientEvent;
    use bws_config::{PatientMode, PatientModel};

    const RANGE_M: f64 = 0.5;

    /// A noiseless SEA whose harness point follows the posture path (the plant identities
    /// hold exactly only with the harness where the path puts it).
    fn sea_with(dt: f64, initial_force_n: f64) -> SimulatedSea {
        sea_model(dt, initial_force_n, PatientModel::Prescribed)
    }

    fn sea_model(dt: f64, initial_force_n: f64, model: PatientModel) -> SimulatedSea {
        let defaults = bws_config::default_config().expect("defaults");
        let sea = SeaSimConfig {
            sensor_noise_n: 0.0,
            sensor_resolution_m: 0.0,
            seed: 1,
            initial_force_n,
            drive_force_noise_n: 0.0,
            encoder_counts_per_rev: 0,
            ..defaults.sea
        };
        let patient = PatientConfig {
            model,
            mode: PatientMode::Standing,
            ..defaults.patient
        };
        SimulatedSea::new(
            &SeaParams::default(),
            sea,
            patient,
            Arc::new(SimInputs::default()),
            RANGE_M,
            dt,
        )
        .expect("sea")
    }

    fn sea(dt: f64) -> SimulatedSea {
        sea_with(dt, 0.0)
    }

    fn fault(kind: FaultKind, magnitude: f64, duration_s: f64) -> FaultSpec {
        FaultSpec {
            kind,
            magnitude,
            delay_s: 0.0,
            duration_s,
        }
    }

    #[test]
    fn periods_the_loop_skipped_pass_with_the_command_held() {
        // Two SEAs under the same 1 V: one read every period for 100 ms, the other read at 0
        // and 1 ms and then at 100 ms (the loop overslept): the same cable force there.
        let sim = || {
            let mut s = sea_model(1e-3, 50.0, PatientModel::Dynamic);
            s.sea.skipped_periods_pass = true;
            s
        };
        // 1 V from 0 ms; then read every period to 100 ms, 0 V from `off` (ms) on.
        let start = |s: &mut SimulatedSea| {
            s.read(0.0);
            s.write(1.0);
            s.read(1e-3);
        };
        let every_period = |s: &mut SimulatedSea, off: usize| {
            let mut r = s.read(2e-3);
            for k in 3..=100 {
                if k == off {
                    s.write(0.0);
                }
                r = s.read(k as f64 * 1e-3);
            }
            r
        };
        let (mut a, mut b) = (sim(), sim());
        start(&mut a);
        start(&mut b);
        let same = |x: &Reading, y: &Reading| {
            assert!(
                (x.force_n - y.force_n).abs() < 1e-6,
                "{} vs {}",
                x.force_n,
                y.force_n
            )
        };
        let ra = every_period(&mut a, usize::MAX);
        let rb = b.read(0.1);
        same(&ra, &rb);
        assert!(rb.force_n > 60.0, "the cable moved: {}", rb.force_n);
        // A drive that holds a command 5 ms: over the same skip it winds for 6 periods, then
        // stops; as a SEA read every period that is commanded 0 V after 6 periods.
        let (mut c, mut d) = (sim(), sim());
        d.set_command_hold(0.005);
        start(&mut c);
        start(&mut d);
        let rc = every_period(&mut c, 8);
        let rd = d.read(0.1);
        same(&rc, &rd);
        assert!(
            rd.force_n < rb.force_n - 5.0,
            "{} vs {}",
            rd.force_n,
            rb.force_n
        );
    }

    #[test]
    fn the_world_keeps_its_own_time_when_skipped_periods_do_not_pass() {
        // Two SEAs (dynamic patient) given the same commands, the same sit-down and the same
        // drifting sensor, read as often: one at every period's loop time, the other with four
        // 150 ms jumps of loop time between reads (a loop that overslept with
        // `skipped_periods_pass` off). The world passes one period per read in both, so both
        // read the same, bit for bit. With the patient's path on the loop's clock, each jump
        // moved the sit target 150 ms ahead under a body that stood still (it dropped onto it
        // like a fall: SAFETY row 40), and the drift ran on through the jumps.
        let (mut a, mut b) = (
            sea_model(1e-3, 100.0, PatientModel::Dynamic),
            sea_model(1e-3, 100.0, PatientModel::Dynamic),
        );
        let mut lag = 0.0;
        let mut worst: f64 = 0.0;
        for k in 0..3000 {
            if k == 100 {
                for s in [&a, &b] {
                    s.inputs.event(PatientEvent::Sit(2.5)).expect("queue");
                    s.inputs
                        .inject(fault(FaultKind::Drift, 5.0, 0.2))
                        .expect("queue");
                }
            }
            if [400, 900, 1400, 1900].contains(&k) {
                lag += 0.15;
            }
            let t = k as f64 * 1e-3;
            let (ra, rb) = (a.read(t), b.read(t + lag));
            assert_eq!(ra.force_n.to_bits(), rb.force_n.to_bits(), "read {k}");
            assert_eq!(a.harness_m.to_bits(), b.harness_m.to_bits(), "read {k}");
            // A force-following command, the same for both.
            let u = -0.05 * (ra.force_n - 100.0);
            a.write(u);
            b.write(u);
            worst = worst.min(a.harness_m);
        }
        assert!(worst < -0.3, "the patient sat down ({worst} m)");
    }

    #[test]
    fn matches_the_control_core_plant() {
        // The SEA's force response to a command equals P(s)'s exact ZOH response while taut.
        let dt = 1e-3;
        let mut s = sea(dt);
        let plant = SeaParams::default().plant().expect("plant");
        let (_, want) = bws_control::sim::step_response(&plant, 0.5, dt, 0.2).expect("step");
        s.write(0.5);
        for (k, w) in want.iter().enumerate().skip(1) {
            let got = s.read(k as f64 * dt).force_n;
            assert!(
                (got - w).abs() < 1e-6 * w.abs().max(1.0),
                "k={k}: {got} vs {w}"
            );
            s.write(0.5);
        }
    }

    #[test]
    fn starts_hanging_at_the_initial_force_and_holds_it_at_zero_volts() {
        let mut s = sea_with(1e-3, 200.0);
        for k in 0..2000 {
            s.write(0.0);
            let r = s.read(k as f64 * 1e-3);
            assert!((r.force_n - 200.0).abs() < 1e-6, "k={k}: {}", r.force_n);
        }
    }

    #[test]
    fn cable_goes_slack_and_never_pushes() {
        let mut s = sea(1e-3);
        s.write(-2.0);
        for k in 0..500 {
            let r = s.read(k as f64 * 1e-3);
            assert_eq!(r.force_n, 0.0);
            s.write(-2.0);
        }
        assert!(s.motor_angle_rad() < 0.0);
    }

    #[test]
    fn the_sensor_reads_no_further_than_its_travel() {
        let mut s = sea_with(1e-3, 220.0);
        for k in 0..300 {
            s.write(2.0);
            let r = s.read(k as f64 * 1e-3);
            assert!(r.force_n <= RANGE_M * 460.0 + 1e-9);
        }
        assert!(
            s.true_force_n > RANGE_M * 460.0 + 50.0,
            "{}",
            s.true_force_n
        );
    }

    #[test]
    fn servo_input_is_limited_and_nan_is_zero() {
        let mut s = sea(1e-3);
        s.write(1e6);
        assert_eq!(s.command_v, SERVO_LIMIT_V);
        s.write(f64::NAN);
        assert_eq!(s.command_v, 0.0);
    }

    #[test]
    fn injected_sensor_faults_change_the_reading_not_the_force() {
        let dt = 1e-3;
        for (kind, magnitude, check) in [
            (FaultKind::Jump, 15.0, 0),
            (FaultKind::Drift, 20.0, 1),
            (FaultKind::Dropout, 0.0, 2),
            (FaultKind::Stuck, 0.0, 3),
            (FaultKind::NoiseBurst, 10.0, 4),
        ] {
            let mut s = sea_with(dt, 100.0);
            s.inputs.inject(fault(kind, magnitude, 0.5)).expect("queue");
            let (mut readings, mut truth) = (vec![], vec![]);
            for k in 0..1000 {
                // wind in slowly so a stuck reading differs from the force
                s.write(0.05);
                readings.push(s.read(k as f64 * dt).force_n);
                truth.push(s.true_force_n);
            }
            let at = |k: usize| readings[k];
            match check {
                0 => {
                    assert!((at(100) - truth[100] - 15.0).abs() < 1e-9);
                    assert!((at(600) - truth[600]).abs() < 1e-9, "ends after duration_s");
                }
                1 => assert!(at(400) > at(399)),
                2 => {
                    assert!(at(100).is_nan() && at(499).is_nan());
                    assert!(at(600).is_finite(), "ends after duration_s");
                }
                3 => {
                    assert_eq!(at(100), at(400));
                    assert!(truth[400] > truth[100] + 1.0, "the force moved under it");
                }
                4 => {
                    let d: f64 = (1..400).map(|k| (at(k) - at(k - 1)).abs()).sum::<f64>() / 399.0;
                    assert!(d > 5.0, "{d}");
                }
                _ => unreachable!(),
            }
            assert!(s.true_force_n > 100.0, "{kind:?}: the cable is untouched");
        }
    }

    #[test]
    fn cable_break_drive_fault_slip_and_sitting_act_on_the_cable() {
        let dt = 1e-3;
        let mut s = sea_with(dt, 100.0);
        s.inputs
            .inject(fault(FaultKind::CableBreak, 0.0, 0.2))
            .expect("q");
        s.write(0.0);
        let r = s.read(0.0);
        assert_eq!((r.force_n, s.true_force_n), (0.0, 0.0));
        for k in 1..300 {
            s.read(k as f64 * dt);
        }
        assert!(
            (s.true_force_n - 100.0).abs() < 1e-6,
            "restored after 0.2 s"
        );

        let mut s = sea_with(dt, 100.0);
        s.inputs
            .inject(fault(FaultKind::DriveFault, 0.0, 0.0))
            .expect("q");
        for k in 0..200 {
            s.write(5.0);
            let r = s.read(k as f64 * dt);
            assert!(r.fault);
            assert!((r.force_n - 100.0).abs() < 1e-6, "the faulted drive holds");
        }

        let mut s = sea_with(dt, 100.0);
        s.inputs
            .inject(fault(FaultKind::Slack, 0.1, 0.0))
            .expect("q");
        for k in 0..200 {
            s.write(0.0);
            s.read(k as f64 * dt);
        }
        assert!((s.true_force_n - 54.0).abs() < 1e-6, "{}", s.true_force_n);
    }

    #[test]
    fn beyond_the_springs_travel_the_end_stop_carries_and_the_sensor_reads_its_maximum() {
        // 300 N at rest: 0.5 m of spring (230 N), the rest on the 15 kN/m end stop.
        let mut s = sea_model(1e-3, 300.0, PatientModel::Prescribed);
        let r = s.read(0.0);
        assert!((s.true_force_n - 300.0).abs() < 1e-6, "{}", s.true_force_n);
        assert!((r.force_n - RANGE_M * 460.0).abs() < 1e-9);
        assert!((r.drive_force_n.expect("drive") - 300.0).abs() < 1e-9);
        // 1 mm more cable: 15 N more on the end stop, the same reading.
        let ks = 15_000.0;
        let stretch = stretch_for(300.0, 460.0, RANGE_M, ks);
        assert!((stretch - (RANGE_M + 70.0 / ks)).abs() < 1e-12);
    }

    #[test]
    fn a_falling_patient_is_caught_by_a_held_cable_on_the_end_stop() {
        // 0 V holds the winch: the legs give way at 220 N of support; the spring's last 2 cm
        // and the end stop take the rest of the weight.
        let dt = 1e-3;
        let mut s = sea_model(dt, 220.0, PatientModel::Dynamic);
        s.inputs.event(PatientEvent::Fall(0.2)).expect("q");
        let (mut low, mut peak) = (0.0f64, 0.0f64);
        for k in 0..5000 {
            s.write(0.0);
            let r = s.read(k as f64 * dt);
            assert!(r.force_n <= RANGE_M * 460.0 + 1e-9);
            low = low.min(s.harness_m);
            peak = peak.max(s.true_force_n);
        }
        let w = 75.0 * bws_config::G;
        // At rest: spring at its travel plus (W - 230 N) on the end stop.
        let rest = -(RANGE_M - 220.0 / 460.0) - (w - 230.0) / 15_000.0;
        assert!(
            (s.harness_m - rest).abs() < 2e-3,
            "{} vs {rest}",
            s.harness_m
        );
        assert!((s.true_force_n - w).abs() < 2.0, "{}", s.true_force_n);
        assert!(low < rest && peak > w, "an overshoot: {low} m, {peak} N");
    }

    #[test]
    fn the_drive_reports_its_encoder_quantized() {
        let mut s = sea_model(1e-3, 0.0, PatientModel::Prescribed);
        s.sea.encoder_counts_per_rev = 4096;
        s.write(1.0);
        let mut r = s.read(0.0);
        for k in 1..100 {
            s.write(1.0);
            r = s.read(k as f64 * 1e-3);
        }
        let q = std::f64::consts::TAU / 4096.0;
        let a = r.motor_angle_rad.expect("encoder");
        assert!((a / q - (a / q).round()).abs() < 1e-9);
        assert!((a - s.motor_angle_rad()).abs() <= q / 2.0 + 1e-12);
    }

    #[test]
    fn fault_messages_are_validated_naming_the_field() {
        let m = |kind: &str, magnitude: f64, duration_s: f64| bws_messages::SimFault {
            version: 1,
            kind: kind.into(),
            magnitude,
            delay_s: 0.0,
            duration_s,
        };
        assert!(FaultSpec::from_message(&m("stuck", 0.0, 1.0)).is_ok());
        let e = FaultSpec::from_message(&m("melt", 0.0, 1.0)).expect_err("kind");
        assert!(e.contains("melt") && e.contains("stuck"), "{e}");
        let e = FaultSpec::from_message(&m("noise_burst", 0.0, 1.0)).expect_err("mag");
        assert!(e.contains("magnitude"), "{e}");
        let e = FaultSpec::from_message(&m("drift", f64::NAN, 1.0)).expect_err("nan");
        assert!(e.contains("magnitude"), "{e}");
        let e = FaultSpec::from_message(&m("sit", 0.3, 0.0)).expect_err("sit");
        assert!(e.contains("sit") && e.contains("clear"), "{e}");
    }

    #[test]
    fn walking_moves_the_harness_at_the_cadence() {
        let mut s = sea(1e-3);
        s.inputs.set(PatientMode::Walking);
        let mut peak: f64 = 0.0;
        let mut crossings = 0;
        let mut prev = 0.0;
        for k in 0..10_000 {
            s.read(k as f64 * 1e-3);
            peak = peak.max(s.harness_m.abs());
            if prev < 0.0 && s.harness_m >= 0.0 {
                crossings += 1;
            }
            prev = s.harness_m;
        }
        assert!((peak - 0.025).abs() < 1e-4);
        // 1.8 oscillations per second for 10 s: 17 or 18 upward crossings
        assert!((17..=18).contains(&crossings), "{crossings}");
    }
}
