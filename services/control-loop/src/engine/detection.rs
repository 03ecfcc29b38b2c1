//! The fault detectors: the sensor, the cable and the drive, judged on each reading.
//!
//! Each detector raises a flag that the engine latches, commanding 0 V (the winch holds) in
//! the sample that detects it: a non-finite or implausible reading (`SENSOR_FAULT`), a reading
//! at the sensor's end of range (`SENSOR_SATURATED`), force above `limits.max_force_n`
//! (`FORCE_LIMIT`), a reading that moves faster than the spring can (`SENSOR_RATE`; a drop to
//! nothing that fast is a broken cable, `CABLE_SLACK`), an unchanged reading while the cable
//! moved (`SENSOR_STUCK`), a measured force that leaves the drive's own force estimate or,
//! without one, the motor model's prediction (`MODEL_RESIDUAL`: offset drift, or a harness
//! that moved beyond a body's motion), and force near zero while the motor winds in
//! (`CABLE_SLACK`). The drive's channels of a reading ([`Channels`]: encoder, force estimate)
//! are taken here too. SAFETY.md's sensor, cable and drive rows are implemented here.

use super::EngineConfig;
use bws_control::MotorModel;
use bws_hardware::Reading;
use bws_messages::flags;

/// A reading at or above this share of the sensor's range is at its end stop.
pub const SATURATION_SHARE: f64 = 0.999;
/// Time constant of the sensor-versus-drive force residual, s.
pub const DRIVE_RESIDUAL_TAU_S: f64 = 0.1;

/// Whether reading `y` is of a taut cable (at least `limits.slack_force_n`): only then do
/// force and cable position say where the harness is.
pub fn taut(cfg: &EngineConfig, y: f64) -> bool {
    y >= cfg.limits.slack_force_n
}

/// The drive's channels of the latest reading.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Channels {
    /// Cable wound in, m: the encoder's when the drive reports one, else the motor model's.
    pub cable_m: f64,
    /// The cable position is the encoder's.
    pub encoder: bool,
    /// The drive's cable-force estimate (motor current), N, when finite.
    pub drive_n: Option<f64>,
}

impl Channels {
    /// Takes the drive's channels of reading `r`: the encoder (else `motor`, the model) gives
    /// the cable wound in; the drive's force estimate, when finite.
    pub fn take(&mut self, r: &Reading, motor: &MotorModel) {
        match r.motor_angle_rad.filter(|a| a.is_finite()) {
            Some(a) => {
                self.cable_m = a * motor.metres_per_rad();
                self.encoder = true;
            }
            None => {
                self.cable_m = motor.cable_m();
                self.encoder = false;
            }
        }
        self.drive_n = r.drive_force_n.filter(|f| f.is_finite());
    }
}

/// What the detectors judge a reading against, beside the reading itself.
#[derive(Debug, Clone, Copy)]
pub struct Context<'a> {
    /// The engine's settings.
    pub cfg: &'a EngineConfig,
    /// This reading's drive channels.
    pub ch: &'a Channels,
    /// The reference the controller tracks, N.
    pub reference_n: f64,
    /// The command held over the period just ended, V.
    pub last_command_v: f64,
    /// The loop is controlling (taken over, nothing latched, not stopping).
    pub active: bool,
}

/// The detectors' memory.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Detectors {
    prev_reading_n: Option<f64>,
    /// Cable position when the reading last changed, m.
    stuck_anchor_m: f64,
    /// Baseline of the model residual, N.
    residual_base_n: f64,
    /// How long the slack condition has held, s.
    slack_s: f64,
    /// Low-passed sensor force minus the drive's estimate, N.
    drive_residual_n: Option<f64>,
}

/// `K_s` times the cable wound in, minus the measured force: `K_s` times the harness' own
/// displacement, N.
fn residual_n(cfg: &EngineConfig, cable_m: f64, y: f64) -> f64 {
    cfg.spring_n_per_m * cable_m - y
}

impl Detectors {
    /// Whether a finite reading has been taken (the last one was finite).
    pub fn measured(&self) -> bool {
        self.prev_reading_n.is_some()
    }

    /// Remembers the reading just judged (`None`: it was not finite).
    pub fn remember(&mut self, y: Option<f64>) {
        self.prev_reading_n = y;
    }

    /// The drive reports no force estimate (any more): its residual starts afresh.
    pub fn forget_drive(&mut self) {
        self.drive_residual_n = None;
    }

    /// Re-anchors the detectors at force `f` and cable `cable_m` (a takeover).
    pub fn re_anchor(&mut self, cfg: &EngineConfig, f: f64, cable_m: f64) {
        self.residual_base_n = residual_n(cfg, cable_m, f);
        self.stuck_anchor_m = cable_m;
        self.slack_s = 0.0;
    }

    /// Runs the detectors on reading `y` (finite) and returns the flags they raise. `dt` is
    /// the time since the previous reading (0: the same reading again: nothing that
    /// differentiates learns from it).
    pub fn detect(&mut self, y: f64, dt: f64, cx: &Context) -> u32 {
        let cfg = cx.cfg;
        let lim = cfg.limits;
        let cable_m = cx.ch.cable_m;
        let fresh = dt > 0.0;
        let mut f = 0;
        if y < lim.min_plausible_n || y > lim.max_plausible_n {
            f |= flags::SENSOR_FAULT;
        } else if y >= SATURATION_SHARE * cfg.sensor_max_n() {
            f |= flags::SENSOR_SATURATED;
        } else if y > lim.max_force_n {
            f |= flags::FORCE_LIMIT;
        }
        match self.prev_reading_n {
            _ if !fresh => {}
            Some(p) if (y - p).abs() > lim.max_force_rate_n_per_s * dt => {
                // Faster than the spring can move: a glitch, or a cable that broke.
                f |= if !taut(cfg, y) {
                    flags::CABLE_SLACK
                } else {
                    flags::SENSOR_RATE
                };
            }
            Some(p) if p == y && taut(cfg, y) => {
                let moved_n = cfg.spring_n_per_m * (cable_m - self.stuck_anchor_m).abs();
                if cx.active && moved_n > lim.stuck_force_n {
                    f |= flags::SENSOR_STUCK;
                }
            }
            _ => self.stuck_anchor_m = cable_m,
        }
        if !fresh {
            // The residuals learn nothing from a repeated reading.
        } else if let Some(d) = cx.ch.drive_n {
            // Two force channels: the sensor and the drive's current. Harness motion moves
            // both; a drifting or offset sensor moves one. Compared within the sensor's range.
            let diff = y - d;
            let r = self.drive_residual_n.get_or_insert(diff);
            *r += (diff - *r) * (dt / DRIVE_RESIDUAL_TAU_S).min(1.0);
            let in_range = y < SATURATION_SHARE * cfg.sensor_max_n();
            if cx.active && in_range && r.abs() > lim.max_residual_n {
                f |= flags::MODEL_RESIDUAL;
            }
        } else {
            f |= self.model_residual(y, dt, cx);
        }
        if cx.active {
            let dt = cfg.dt_s;
            let slack = !taut(cfg, y)
                && cx.reference_n > 2.0 * lim.slack_force_n
                && cx.last_command_v > 0.0;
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
    fn model_residual(&mut self, y: f64, dt: f64, cx: &Context) -> u32 {
        let lim = &cx.cfg.limits;
        let mut f = 0;
        // The model relates force and cable only while the cable is taut; below the slack
        // threshold the slack detector watches and the residual's baseline follows.
        let res = residual_n(cx.cfg, cx.ch.cable_m, y);
        if cx.active && taut(cx.cfg, y) {
            self.residual_base_n += (res - self.residual_base_n) * (dt / lim.residual_window_s);
            if (res - self.residual_base_n).abs() > lim.max_residual_n {
                f |= flags::MODEL_RESIDUAL;
            }
        } else {
            self.residual_base_n = res;
        }
        f
    }
}

#[cfg(test)]
mod tests {
    use crate::engine::testkit::*;
    use crate::engine::*;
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
            .event(bws_sim::patient::PatientEvent::Sit(2.5))
            .expect("q");
        let s = ticks(&mut e, &mut t, 3000);
        residual_at(&s);
        assert!(
            s.iter().all(|x| x.flags & flags::FALL == 0),
            "no encoder: no fall detection"
        );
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
}
