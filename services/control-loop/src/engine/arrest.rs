//! Fall detection and arrest: the harness estimate, the fall test, the catch, the hold on the
//! encoder, and lowering.
//!
//! With a motor encoder the harness height is the cable wound in minus the spring's stretch.
//! A harness that descends fast, is well below its slow baseline and still accelerates
//! downward is a fall ([`FallDetector`], `[fall]`): the engine latches `FALL` and the winch
//! first catches (the cable force regulated toward `fall.catch_force_pct_bw` of body weight
//! until the body's momentum is spent), then holds the cable where it stopped (a position hold
//! on the encoder, paying out only while the drive's force estimate is above
//! `fall.peak_force_pct_bw` of body weight), state `arrested`, until the supervisor lowers
//! the patient ([`FallArrest::lower`], state `lowering` down to `fall.lowered_force_n`) or
//! resets. No fall is read from a reading the loop distrusts or from a slack cable. SAFETY.md's
//! fall rows are implemented here.

use super::detection::{taut, Channels};
use super::{limited, EngineConfig};
use bws_config::FallConfig;
use bws_messages::{flags, LoopState};

/// Most loop-period steps the fall estimator takes for one late reading.
pub const MAX_FALL_SUBSTEPS: f64 = 1000.0;
/// The catch's admittance: cable speed per newton of force error, m/s/N. On the end stop
/// (15 kN/m) that closes the force loop at about 15 rad/s, inside the motor's 29 rad/s.
pub const CATCH_ADMITTANCE_M_PER_S_PER_N: f64 = 1e-3;
/// Longest catch before the winch holds, s (a fall at 30 % is caught in about 0.15 s).
pub const CATCH_MAX_S: f64 = 0.5;
/// Most cable the catch winds in before the winch holds, m.
pub const CATCH_MAX_WIND_M: f64 = 0.05;
/// Pay-out gain of the arrest above its force limit, V per N of excess (100 N: 1 V).
pub const ARREST_FORCE_GAIN_V_PER_N: f64 = 0.01;
/// Take-up of spring stretch while holding: the cable winds in at this rate per metre of the
/// spring's travel left, 1/s (the stretch closes with a 0.1 s time constant, so the end stop
/// is met at the body's own speed, not struck by the winch)...
pub const TAKE_UP_PER_S: f64 = 5.0;
/// ...at most this fast, m/s...
pub const TAKE_UP_MAX_M_PER_S: f64 = 1.5;
/// ...and at least this fast on the end stop (15 kN/m: 750 N/s), m/s.
pub const TAKE_UP_MIN_M_PER_S: f64 = 0.05;
/// The take-up stops this close to the sensor's end of range, N.
pub const TAKE_UP_END_N: f64 = 1.0;
/// Damping ratio of the harness-motion estimator.
pub const ESTIMATOR_DAMPING: f64 = 0.8;

/// The latched flags under which no fall is read: a reading the loop no longer trusts (a
/// glitch, a stuck or drifting sensor, a slack cable) moves the estimate without the harness.
/// The end of the sensor's range and the force limit are what a real fall looks like; they
/// are not here.
pub const DISTRUST: u32 = flags::FALL
    | flags::ESTOP
    | flags::HARDWARE_FAULT
    | flags::SENSOR_FAULT
    | flags::SENSOR_RATE
    | flags::SENSOR_STUCK
    | flags::MODEL_RESIDUAL
    | flags::CABLE_SLACK;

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
    /// The height last taken, m: where the next reading's span starts.
    pub last_input_m: f64,
}

impl FallDetector {
    /// At rest at height `z`.
    pub fn at(z: f64) -> Self {
        FallDetector {
            z_m: z,
            v_m_per_s: 0.0,
            a_m_per_s2: 0.0,
            baseline_m: z,
            last_input_m: z,
        }
    }

    /// Takes the height `z` of a reading that spans `dt`, in `steps` equal steps (the
    /// estimator's explicit update is stable only for short ones) along the straight line from
    /// the last height taken: a reading late over a network spans several loop periods in
    /// which the harness moved all the way. Given `z` at every step, the estimator saw the
    /// whole span's motion at once, an acceleration that was not there: a patient sitting
    /// down at 0.24 m/s, whose speed and drop already meet the motion test, read as falling
    /// after one 6 ms gap in the node's readings (SAFETY row 61). Returns whether the last
    /// step looks like a fall.
    pub fn update_span(&mut self, z: f64, dt: f64, steps: u32, c: &FallConfig) -> bool {
        let (from, n) = (self.last_input_m, f64::from(steps.max(1)));
        let mut fell = false;
        for i in 1..=steps.max(1) {
            fell = self.update(from + (z - from) * f64::from(i) / n, dt / n, c);
        }
        fell
    }

    /// Takes the height `z` of one period `dt`; returns whether it looks like a fall.
    pub fn update(&mut self, z: f64, dt: f64, c: &FallConfig) -> bool {
        self.last_input_m = z;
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

/// A caught fall: where the winch holds the cable and the harness, and the lowering under way.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Arrest {
    hold_cable_m: f64,
    /// The raw harness height held: the winch takes up spring stretch to bring the harness
    /// back to it while the cable carries less than the body weight (never above it, never
    /// past the weight: it does not lift a patient who stands).
    hold_harness_m: f64,
    /// Lowering speed, m/s (0: holding).
    lower_m_per_s: f64,
    /// Catching: the body's velocity from its momentum (cable force minus weight, the legs
    /// gone), m/s; `None` once it has stopped and the winch holds.
    catching_v_m_per_s: Option<f64>,
    /// How long the catch has lasted, s.
    catch_s: f64,
    /// The spring's travel left when the catch began, m: cable the take-up may wind in
    /// without lifting anyone (the spring alone carries less than a body).
    catch_travel_m: f64,
}

/// The spring's travel left at reading `force_n`, m (0 at the sensor's end of range).
fn travel_left_m(cfg: &EngineConfig, force_n: f64) -> f64 {
    (cfg.sensor_max_n() - force_n).max(0.0) / cfg.spring_n_per_m
}

/// The raw harness height (cable minus stretch), m.
pub fn harness_raw_m(cfg: &EngineConfig, cable_m: f64, y: f64) -> f64 {
    cable_m - y.min(cfg.sensor_max_n()) / cfg.spring_n_per_m
}

/// Where the loop stands when it watches for a fall.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Watching {
    /// The flags latched so far (a distrusted reading reads no fall).
    pub latched: u32,
    /// The loop is stopping (no fall is latched then).
    pub stopping: bool,
    /// The loop carries the patient: it has an encoder and has taken over.
    pub carrying: bool,
    /// The fall limit armed, m below the standing height (`None`: not armed, at the
    /// pretension or without a patient weight).
    pub limit_m: Option<f64>,
    /// A session carries the patient: the target above the pretension with a patient weight
    /// (with the limit armed, or off for sitting down).
    pub supporting: bool,
}

/// The harness estimate, the fall test and the arrest under way.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FallArrest {
    /// The harness height where the loop took over, m (the estimate is relative to it).
    harness_origin_m: f64,
    harness_est_m: Option<f64>,
    fall: FallDetector,
    arrest: Option<Arrest>,
    /// The standing height relative to the origin, m: the harness height's slow mean
    /// (`fall.standing_s`) while the loop carries the patient and holds no fall.
    standing_m: f64,
    /// The fall limit was armed in the last period.
    armed: bool,
    /// A session carried the patient in the last period ([`Watching::supporting`]).
    supporting: bool,
}

impl FallArrest {
    /// The fall detector's state.
    pub fn detector(&self) -> &FallDetector {
        &self.fall
    }

    /// The harness height relative to the takeover, m, when the loop estimates it.
    pub fn harness_est_m(&self) -> Option<f64> {
        self.harness_est_m
    }

    /// How far the harness is below its standing height, m, when the loop estimates it.
    pub fn below_standing_m(&self) -> Option<f64> {
        self.harness_est_m.map(|_| self.standing_m - self.fall.z_m)
    }

    /// Starts afresh at a takeover with the harness at `raw_m` (raw height). Within a session
    /// (a session carried the patient in the last period: a reset after a fault or an
    /// emergency stop, a resume after a fall) heights stay measured from where the session
    /// started, wherever the harness is now: a reset with the patient seated put the origin on
    /// the seat, and after a later fall the standing patient could not be resumed ("45 cm
    /// above where the session started", SAFETY row 58). Otherwise (the loop's first takeover,
    /// or one between sessions) the origin is here; the next session's start moves it where
    /// that session starts.
    pub fn take_over(&mut self, raw_m: f64) {
        let z = if self.supporting {
            raw_m - self.harness_origin_m
        } else {
            self.harness_origin_m = raw_m;
            0.0
        };
        self.fall = FallDetector::at(z);
        self.arrest = None;
        // The standing height restarts from the 1 s baseline, here, when the limit is armed
        // again (the next period), as after a takeover before.
        self.standing_m = z;
        self.armed = false;
    }

    /// A reset that keeps the fall: the arrest holds the cable and the harness where they are
    /// now, not lowering (the lowering a fault stopped is commanded again), not catching.
    /// Without an arrest under way the next arrest period starts afresh, holding here.
    pub fn hold_here(&mut self, cfg: &EngineConfig, cable_m: f64, force_n: f64) {
        let harness = harness_raw_m(cfg, cable_m, force_n);
        if let Some(a) = self.arrest.as_mut() {
            a.hold_cable_m = cable_m;
            a.hold_harness_m = harness;
            a.lower_m_per_s = 0.0;
            a.catching_v_m_per_s = None;
        }
    }

    /// Updates the harness estimate from reading `y` and, while the loop carries the patient
    /// ([`Watching::carrying`]), the fall test and the standing height over `dt`; returns
    /// whether a fall is to be latched (the motion test fired, or the harness passed
    /// the armed fall limit, on a taut cable, nothing latched that is distrusted, detection
    /// on, not stopping).
    pub fn watch(
        &mut self,
        cfg: &EngineConfig,
        ch: &Channels,
        y: f64,
        dt: f64,
        w: Watching,
    ) -> bool {
        if !w.carrying {
            self.harness_est_m = None;
            self.armed = false;
            self.supporting = false;
            return false;
        }
        let z = harness_raw_m(cfg, ch.cable_m, y) - self.harness_origin_m;
        self.harness_est_m = Some(z);
        if dt <= 0.0 {
            // The same reading again: the harness estimate has nothing new.
            return false;
        }
        // A reading that spans several periods (late over a network) is taken in loop-period
        // steps: the estimator's explicit update is stable only for short steps.
        let steps = (dt / cfg.dt_s).round().clamp(1.0, MAX_FALL_SUBSTEPS) as u32;
        let fell = self.fall.update_span(z, dt, steps, &cfg.fall);
        // Nor from a slack cable: its end moves without the harness (a cable paid out under
        // a standing patient reads as a harness going down), so a fall is read only from a
        // cable that carries at least `limits.slack_force_n`.
        let trusted = w.latched & DISTRUST == 0;
        // The standing height: the slow mean of the filtered height while nothing is held.
        // Armed anew (the support rose above the pretension), it starts from the 1 s
        // baseline, which a gait's oscillation hardly moves, not from wherever in a step the
        // harness happens to be.
        if w.supporting && !self.supporting {
            // A session's support (or a resume's) rose above the pretension: heights are
            // measured from here, where the session starts. The origin of the last takeover
            // may be anywhere: a reset on the floor after a lowered fall put it 0.9 m down,
            // and the standing patient of the next session read "91 cm above where the
            // session started", so a resume was refused (SAFETY row 53). Shifted with the
            // estimator's state, so the fall test sees no jump.
            // The shift is the filtered height (20 Hz: settled within a tenth of a second of
            // the patient standing up), not the 1 s baseline, which may still be rising.
            // Not when the limit is merely armed again within a session (set_fall_limit
            // after allow_sit): the patient may still be seated, 45 cm below where the
            // session started (SAFETY row 54).
            let shift = self.fall.z_m;
            self.harness_origin_m += shift;
            self.fall.z_m = 0.0;
            self.fall.baseline_m -= shift;
            self.fall.last_input_m -= shift;
            self.standing_m = self.fall.baseline_m;
            self.harness_est_m = Some(z - shift);
        } else if w.limit_m.is_some() && !self.armed {
            // Armed anew within a session: the standing height starts from the 1 s
            // baseline, which a gait's oscillation hardly moves, not from wherever in a step
            // the harness happens to be.
            self.standing_m = self.fall.baseline_m;
        } else if trusted && w.latched & flags::FALL == 0 {
            self.standing_m +=
                (self.fall.z_m - self.standing_m) * (dt / cfg.fall.standing_s).min(1.0);
        }
        self.armed = w.limit_m.is_some();
        self.supporting = w.supporting;
        let below = w
            .limit_m
            .is_some_and(|limit| self.standing_m - self.fall.z_m > limit);
        let watching = cfg.fall.enabled && !w.stopping && taut(cfg, y) && trusted;
        if watching && (fell || below) {
            self.arrest = None;
            true
        } else {
            false
        }
    }

    /// Lowers a caught patient at `rate_m_per_s` if the loop holds a fall (`holding`); `Err`
    /// says why not.
    pub fn lower(
        &mut self,
        cfg: &FallConfig,
        rate_m_per_s: f64,
        holding: bool,
    ) -> Result<(), &'static str> {
        if !(rate_m_per_s > 0.0 && rate_m_per_s <= cfg.max_lower_rate_m_per_s) {
            return Err("rate_out_of_range");
        }
        match self.arrest.as_mut() {
            Some(a) if holding => {
                a.lower_m_per_s = rate_m_per_s;
                Ok(())
            }
            _ => Err("no_fall_arrested"),
        }
    }

    /// The arrest's command at measured force `force` for a patient of weight `weight_n`:
    /// catch a falling body, then hold (or lower) the cable on the encoder, taking up spring
    /// stretch to keep the harness where it was held, paying out above the force limit; the
    /// state it is in. Without a weight the winch only holds the cable where it is (no catch
    /// force, no take-up and no force limit can be computed): never pays it out.
    pub fn command(
        &mut self,
        cfg: &EngineConfig,
        ch: &Channels,
        force: f64,
        weight_n: Option<f64>,
    ) -> (f64, LoopState) {
        let fc = &cfg.fall;
        let dt = cfg.dt_s;
        let cable = ch.cable_m;
        let v0 = self.fall.v_m_per_s.min(0.0);
        let harness = harness_raw_m(cfg, cable, force);
        // A body that moves slowly (a sit, a slow collapse past the fall limit) has no
        // momentum to catch: the winch holds at once.
        let moving = -v0 > fc.speed_m_per_s && weight_n.is_some();
        let a = self.arrest.get_or_insert(Arrest {
            hold_cable_m: cable,
            hold_harness_m: harness,
            lower_m_per_s: 0.0,
            catching_v_m_per_s: moving.then_some(v0),
            catch_s: 0.0,
            catch_travel_m: if fc.catch_take_up_per_s > 0.0 {
                travel_left_m(cfg, force)
            } else {
                0.0
            },
        });
        let w = weight_n.unwrap_or(f64::INFINITY);
        let load = ch.drive_n.unwrap_or(force);
        let max = cfg.limits.max_command_v;
        if let Some(v) = a.catching_v_m_per_s.as_mut() {
            // Catch: the winch regulates the cable force to fall.catch_force_pct_bw (an
            // admittance: cable speed proportional to the force error) until the body's
            // momentum is spent, then holds where it stopped.
            *v += (load - w) / (w / bws_config::G) * dt;
            a.catch_s += dt;
            // Legs that came back (a stumble) carry weight the observer does not see: the
            // catch also ends after CATCH_MAX_S or CATCH_MAX_WIND_M of cable wound in beyond
            // the spring's travel, so it never lifts a patient who stands again.
            let wound = cable - a.hold_cable_m - a.catch_travel_m;
            if *v >= 0.0 || a.catch_s >= CATCH_MAX_S || wound >= CATCH_MAX_WIND_M {
                a.catching_v_m_per_s = None;
                a.hold_cable_m = cable;
                a.hold_harness_m = harness;
            } else {
                // Paying out at the body's own speed would keep the stretch (and the force)
                // where it is: `fall.catch_payout_share` of it softens the catch, the rest
                // stretches the cable; the admittance term brings the force to the target.
                let target = fc.catch_force_pct_bw / 100.0 * w;
                let admittance =
                    fc.catch_payout_share * *v + CATCH_ADMITTANCE_M_PER_S_PER_N * (target - load);
                // Take-up: the spring carries at most its end of range (230 N), less than a
                // body: until the end stop takes the load the winch winds the spring's travel
                // in, fast while much is left, slowing as it closes (a time constant of
                // 1 / fall.catch_take_up_per_s), so that the end stop is met at the body's own
                // speed instead of after it has fallen the whole travel.
                let travel = travel_left_m(cfg, force);
                let speed = if fc.catch_take_up_per_s > 0.0 {
                    admittance.max(fc.catch_take_up_per_s * travel)
                } else {
                    admittance
                };
                let u = speed / cfg.cable_speed_m_per_s_per_v;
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
                a.hold_harness_m -= a.lower_m_per_s * dt;
                ff = -a.lower_m_per_s / cfg.cable_speed_m_per_s_per_v;
            }
        } else if load < fc.catch_force_pct_bw / 100.0 * w
            && harness < a.hold_harness_m
            && force < cfg.sensor_max_n() - TAKE_UP_END_N
        {
            // Take-up: a patient who sinks further into the harness (the soft spring
            // stretches under a held cable: 22 cm per 100 N) is brought back toward the held
            // height by winding the spring's stretch in, while the cable carries less than
            // the catch force (never above the held height) and the spring has travel left
            // (the end stop's sag is not wound in: that would only raise the force).
            let want = cable + (a.hold_harness_m - harness);
            let travel = travel_left_m(cfg, force);
            let speed = (TAKE_UP_PER_S * travel).clamp(TAKE_UP_MIN_M_PER_S, TAKE_UP_MAX_M_PER_S);
            let next = want.min(a.hold_cable_m + speed * dt).max(a.hold_cable_m);
            ff = (next - a.hold_cable_m) / dt / cfg.cable_speed_m_per_s_per_v;
            a.hold_cable_m = next;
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
            // Paid out: that is where the cable and the harness are held now.
            a.hold_cable_m = a.hold_cable_m.min(cable);
            a.hold_harness_m = a.hold_harness_m.min(harness);
        }
        (limited(u, max), state)
    }
}

#[cfg(test)]
mod tests {
    use crate::engine::testkit::*;
    use crate::engine::*;
    use bws_messages::PatientSettings;
    #[test]
    fn heights_are_measured_from_where_the_session_starts_not_from_the_last_takeover() {
        // A reset with the patient lowered to the floor re-anchors the loop there (the
        // takeover: origin 0.9 m below standing). The patient stands up at the pretension
        // (limit not armed), then a session's support arms the limit: from then on the
        // standing patient reads about 0 m, not +0.9 m (which refused every resume).
        let cfg = config(limits());
        let mut a = arrest::FallArrest::default();
        let floor = -0.9;
        a.take_over(floor);
        let ch = |cable_m| detection::Channels {
            cable_m,
            encoder: true,
            drive_n: None,
        };
        // Raw harness height = cable - force / k: standing (0 m) at 20 N, then at 150 N.
        let at = |z: f64, f: f64| (z + f / cfg.spring_n_per_m, f);
        let w = |limit_m: Option<f64>| arrest::Watching {
            latched: 0,
            stopping: false,
            carrying: true,
            limit_m,
            supporting: limit_m.is_some(),
        };
        for _ in 0..10_000 {
            let (cable, f) = at(0.0, 20.0);
            assert!(!a.watch(&cfg, &ch(cable), f, DT, w(None)));
        }
        let before = a.harness_est_m().expect("estimate");
        assert!((before - 0.9).abs() < 0.01, "{before}");
        for _ in 0..3000 {
            let (cable, f) = at(0.0, 150.0);
            assert!(!a.watch(&cfg, &ch(cable), f, DT, w(Some(0.07))), "no fall");
        }
        let z = a.harness_est_m().expect("estimate");
        assert!(z.abs() < 0.01, "{z}");
        assert!(a.below_standing_m().expect("below").abs() < 0.01);
        // Stood up only a moment before the session starts (the 1 s baseline still low):
        // the origin is where the harness is, all the same.
        let mut b = arrest::FallArrest::default();
        b.take_over(floor);
        for i in 0..3000 {
            let raw = if i < 2500 {
                -0.9 + 0.9 * i as f64 / 2500.0
            } else {
                0.0
            };
            let (cable, f) = at(raw, 20.0);
            b.watch(&cfg, &ch(cable), f, DT, w(None));
        }
        for _ in 0..300 {
            let (cable, f) = at(0.0, 150.0);
            b.watch(&cfg, &ch(cable), f, DT, w(Some(0.07)));
        }
        let z = b.harness_est_m().expect("estimate");
        assert!(z.abs() < 0.02, "{z}");
    }

    /// The channels of a cable at `cable_m` read by the motor encoder, no drive force.
    fn on_encoder(cable_m: f64) -> detection::Channels {
        detection::Channels {
            cable_m,
            encoder: true,
            drive_n: None,
        }
    }

    /// A session supporting the patient, the fall limit at `limit_m` (`None`: allow_sit).
    fn supporting(limit_m: Option<f64>) -> arrest::Watching {
        arrest::Watching {
            latched: 0,
            stopping: false,
            carrying: true,
            limit_m,
            supporting: true,
        }
    }

    /// A raised cosine from 0 to 1 over `x` in 0..=1.
    fn raised(x: f64) -> f64 {
        0.5 - 0.5 * (std::f64::consts::PI * x.clamp(0.0, 1.0)).cos()
    }

    /// The readings of a cable at `cable(t)` from a node 6 ms late every 100 ms (five periods
    /// without a new reading, then one spanning six) at a cable force of `f` N, given to `a`
    /// with `limit(t)`: the time of the first period it reads a fall at, and the estimate's
    /// largest downward acceleration before it, over `periods`.
    fn with_late_readings(
        a: &mut arrest::FallArrest,
        periods: usize,
        f: f64,
        cable: impl Fn(f64) -> f64,
        limit: impl Fn(f64) -> Option<f64>,
    ) -> (Option<f64>, f64) {
        let cfg = config(limits());
        let mut last = (0.0, cable(0.0));
        let mut worst = f64::INFINITY;
        for i in 0..periods {
            let t = i as f64 * DT;
            let (dt, c) = if i % 100 >= 95 {
                (0.0, last.1)
            } else {
                let span = if i == 0 { DT } else { t - last.0 };
                last = (t, cable(t));
                (span, last.1)
            };
            if a.watch(&cfg, &on_encoder(c), f, dt, supporting(limit(t))) {
                return (Some(t), worst);
            }
            worst = worst.min(a.detector().a_m_per_s2);
        }
        (None, worst)
    }

    #[test]
    fn a_patient_sitting_down_is_not_read_as_falling_when_readings_come_late() {
        // SAFETY row 61 (the I/O-node soak, seed 1, episode 56): allow_sit, the patient sits
        // 0.45 m down over 2.5 s (a raised cosine, 0.28 m/s at most: faster than
        // fall.speed_m_per_s, lower than the baseline by more than fall.drop_m, so only the
        // acceleration tells it from a fall), at 150 N, the node 6 ms late every 100 ms.
        // Taken at its end height in every step, each late reading was an acceleration down.
        let cfg = config(limits());
        let spring = |f: f64| f / cfg.spring_n_per_m;
        let mut a = arrest::FallArrest::default();
        a.take_over(0.0);
        let sit = |t: f64| -0.45 * raised((t - 1.0) / 2.5) + spring(150.0);
        let (fell, worst) =
            with_late_readings(&mut a, 5000, 150.0, sit, |t| (t < 1.0).then_some(0.07));
        assert_eq!(fell, None, "a fall read: {:?}", a.detector());
        let z = a.harness_est_m().expect("estimate");
        assert!((z + 0.45).abs() < 0.01, "seated at {z}");
        // The estimate's largest downward acceleration is the sit's own (π²/2 × 0.45 m /
        // (2.5 s)² = 0.36 m/s² at its start), not the gaps' (1.0 m/s² without the fix).
        assert!(worst > -0.6, "{worst} m/s²");
        // The same gaps under a fall (free fall at 0.6 g from 1 s): still read as one.
        let mut b = arrest::FallArrest::default();
        b.take_over(0.0);
        let falling = |t: f64| -0.5 * 6.0 * (t - 1.0).max(0.0).powi(2) + spring(150.0);
        let (fell, _) = with_late_readings(&mut b, 1400, 150.0, falling, |_| None);
        let at = fell.expect("the fall is read");
        assert!(at < 1.15, "read at {at} s");
    }

    /// A session at 150 N (heights from the standing patient), then allow_sit (limit off
    /// over `off`, still supporting): the patient sits 0.45 m down over 2.5 s (a raised
    /// cosine) from 3 s, stays seated, and stands up again over 2.5 s from 9 s. `seated` is
    /// called at 7 s with the arrest and the raw harness height. Returns the harness height
    /// at the end, relative to the session's origin (no fall read on the way).
    fn sit_and_stand(
        off: std::ops::Range<usize>,
        mut seated: impl FnMut(&mut arrest::FallArrest, f64),
    ) -> f64 {
        let cfg = config(limits());
        let mut a = arrest::FallArrest::default();
        a.take_over(0.0);
        let (ch, w) = (on_encoder, supporting);
        let height = |i: usize| {
            let t = i as f64 * DT;
            if t < 3.0 {
                0.0
            } else if t < 9.0 {
                -0.45 * raised((t - 3.0) / 2.5)
            } else {
                -0.45 + 0.45 * raised((t - 9.0) / 2.5)
            }
        };
        let f = 150.0;
        for i in 0..15_000 {
            let limit = if off.contains(&i) { None } else { Some(0.07) };
            let cable = height(i) + f / cfg.spring_n_per_m;
            if i == 7000 {
                let z = a.harness_est_m().expect("estimate");
                assert!((z + 0.45).abs() < 0.01, "seated at {z}");
                seated(&mut a, arrest::harness_raw_m(&cfg, cable, f));
            }
            assert!(
                !a.watch(&cfg, &ch(cable), f, DT, w(limit)),
                "no fall at {i}"
            );
        }
        a.harness_est_m().expect("estimate")
    }

    #[test]
    fn arming_the_limit_again_with_the_patient_seated_keeps_the_sessions_heights() {
        // The therapist sets the fall limit again at 7 s while the patient is seated, and
        // they stand up: the standing patient reads about 0 m, not +0.45 m (re-anchored on
        // the seat, a resume after a later fall would be refused as "45 cm above where the
        // session started", SAFETY row 54).
        let z = sit_and_stand(3000..7000, |_, _| {});
        assert!(
            z.abs() < 0.01,
            "standing again at {z} m from where the session started"
        );
    }

    #[test]
    fn a_reset_with_the_patient_seated_keeps_the_sessions_heights() {
        // An emergency stop and a reset while the patient is seated (a takeover within the
        // session), then they stand up: the standing patient reads about 0 m. Re-anchored on
        // the seat at the takeover, they read +0.45 m and a resume after a later fall was
        // refused ("45 cm above where the session started", SAFETY row 58).
        let z = sit_and_stand(3000..12_000, |a, raw| a.take_over(raw));
        assert!(
            z.abs() < 0.01,
            "standing again at {z} m from where the session started"
        );
        // Between sessions (nothing supported in the last period) a takeover is where the
        // heights start.
        let cfg = config(limits());
        let ch = detection::Channels {
            cable_m: -0.9 + 20.0 / cfg.spring_n_per_m,
            encoder: true,
            drive_n: None,
        };
        let w = arrest::Watching {
            latched: 0,
            stopping: false,
            carrying: true,
            limit_m: None,
            supporting: false,
        };
        let mut b = arrest::FallArrest::default();
        b.take_over(-0.9);
        b.watch(&cfg, &ch, 20.0, DT, w);
        assert!(b.harness_est_m().expect("estimate").abs() < 1e-9);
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
            e.set_patient(PATIENT).expect("patient");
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

    /// Hardware whose harness sinks at `speed` m/s from period 100 on, slower than any fall
    /// (the cable held at 150 N: the encoder pays out as the harness goes down).
    struct Sinking {
        speed: f64,
        metres_per_rad: f64,
        k: usize,
    }
    impl Hardware for Sinking {
        fn read(&mut self, _t: f64) -> Reading {
            let t = self.k.saturating_sub(100) as f64 * DT;
            self.k += 1;
            Reading {
                force_n: 150.0 + 0.01 * (self.k % 3) as f64,
                motor_angle_rad: Some(-self.speed * t / self.metres_per_rad),
                drive_force_n: Some(150.0),
                ..Reading::default()
            }
        }
        fn write(&mut self, _u: f64) {}
        fn name(&self) -> &'static str {
            "sinking"
        }
    }

    /// Runs a sinking harness (`speed` m/s) for `n` periods with `patient` (or none) at
    /// `support` N; the index of the first `FALL` and the depth below standing there.
    fn sink(speed: f64, patient: Option<PatientSettings>, n: usize) -> Option<(usize, f64)> {
        let cfg = config(limits());
        let hw = Sinking {
            speed,
            metres_per_rad: cfg.motor.metres_per_rad(),
            k: 0,
        };
        let mut e = LoopEngine::new(hw, controller(), ControllerKind::TwoDof, cfg);
        e.offer_heartbeat(EPOCH, 0.0);
        if let Some(p) = patient {
            e.set_patient(p).expect("patient");
        }
        e.tick(0.0, false);
        e.offer_setpoint(sp(1, 150.0));
        let mut t = 0.0;
        let s = ticks(&mut e, &mut t, n);
        s.iter()
            .position(|x| x.flags & flags::FALL != 0)
            .map(|k| (k, s[k].below_standing_m.expect("estimated")))
    }

    #[test]
    fn a_harness_past_the_fall_limit_is_held_however_slowly_it_went() {
        // 5 cm/s is far below the motion test's 0.2 m/s: only the fall limit catches it
        // (SAFETY row 42). The limit is the patient's own: 5 and 12 cm.
        for limit in [0.05, 0.12] {
            let p = PatientSettings {
                mass_kg: 75.0,
                fall_limit_m: limit,
            };
            let (k, depth) = sink(0.05, Some(p), 4000).expect("held at the limit");
            assert!((depth - limit).abs() < 0.005, "{limit}: {depth} m at {k}");
            // The standing height (a 10 s mean) follows the sink a little: the trip comes
            // somewhat after the harness is `limit` below where it stood.
            let when = 100 + (limit / 0.05 / DT) as usize;
            assert!(
                k >= when - 50 && k < when + when / 4,
                "{limit}: {k} vs {when}"
            );
        }
        // Without a weight the loop is at the pretension at most (it took no 150 N): the
        // limit is not armed, and nothing is latched.
        assert_eq!(sink(0.05, None, 4000), None);
    }

    #[test]
    fn the_standing_height_follows_a_slow_change_of_posture_only() {
        // 1 mm/s for 60 s (6 cm) with a 5 cm limit: the standing height (10 s mean) follows
        // it, the harness is never 5 cm below it; a 5 cm/s sink is caught.
        let p = PatientSettings {
            mass_kg: 75.0,
            fall_limit_m: 0.05,
        };
        assert_eq!(sink(0.001, Some(p), 60_000), None);
    }

    #[test]
    fn a_slow_trip_holds_at_once_a_fast_one_catches_first() {
        // The arrest's command of a slow trip is the hold (no catch to spend momentum):
        // the first arrested command is the hold's, within the hold's gain of 0 V.
        let cfg = config(limits());
        let hw = Sinking {
            speed: 0.05,
            metres_per_rad: cfg.motor.metres_per_rad(),
            k: 0,
        };
        let mut e = LoopEngine::new(hw, controller(), ControllerKind::TwoDof, cfg);
        e.offer_heartbeat(EPOCH, 0.0);
        e.set_patient(PATIENT).expect("patient");
        e.tick(0.0, false);
        e.offer_setpoint(sp(1, 150.0));
        let mut t = 0.0;
        let s = ticks(&mut e, &mut t, 3000);
        let k = s
            .iter()
            .position(|x| x.flags & flags::FALL != 0)
            .expect("held");
        assert_eq!(s[k].state, LoopState::Arrested);
        // The harness keeps sinking under a held cable here (the script's encoder pays
        // out): the take-up winds in, never beyond TAKE_UP_MAX_M_PER_S.
        let v_max = super::TAKE_UP_MAX_M_PER_S / cfg.cable_speed_m_per_s_per_v;
        for x in &s[k..] {
            assert!(x.command_v >= -1e-9, "never pays out: {x:?}");
            assert!(
                x.command_v <= v_max + cfg.fall.hold_gain_v_per_m * 0.01,
                "{x:?}"
            );
        }
    }
}
