//! The simulated patient: a body of the patient's mass hanging in the harness.
//!
//! The harness point is the body's centre of mass, height `z` (m, up, 0 = standing). It is
//! pulled up by the cable (whatever force the spring and end stop carry) and by the legs,
//! down by gravity, and stopped by a seat (after `sit`) and the floor
//! (`patient.floor_drop_m` below standing). The legs are a posture controller: they carry
//! the weight the body expects the harness not to carry (a slow average of the cable force),
//! plus a stiffness and damping (`patient.leg_*`) toward the posture path: still standing,
//! the walking oscillation (amplitude faded in and out over a second), or a smooth
//! (raised-cosine) move down onto the seat or back up. Legs push, never pull. Their
//! strength is scaled by the events: a fall decays it to zero over `fall_time_s` (and it
//! stays there), a stumble removes it for `stumble_time_s`, `stand` restores it.
//!
//! In the `prescribed` model the harness follows the posture path exactly: the reference the
//! earlier figures were measured with; it takes no fall, stumble, sit or stand.
//!
//! Stepped by the simulated SEA once per loop period (in sub-steps of at most
//! [`MAX_SUBSTEP_S`], semi-implicit Euler); no allocation.

use bws_config::{PatientConfig, PatientMode, PatientModel};

/// Longest integration step, s (the stiffest contact, 50 kN/m on 75 kg, needs < 77 ms·2/ω).
pub const MAX_SUBSTEP_S: f64 = 1e-3;
/// Stiffness and damping of the seat and the floor, N/m and N·s/m.
pub const CONTACT_N_PER_M: f64 = 50_000.0;
/// See [`CONTACT_N_PER_M`].
pub const CONTACT_N_S_PER_M: f64 = 3_000.0;
/// The body's expectation of the harness force follows the cable with this time constant, s.
pub const SUPPORT_ADAPT_S: f64 = 0.5;
/// Walking's amplitude fades in and out over this time, s.
pub const GAIT_FADE_S: f64 = 1.0;
/// Leg strength comes back over this time after `stand` or a stumble, s.
pub const RECOVER_S: f64 = 0.3;

/// What the patient is told to do.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PatientEvent {
    /// Hold the standing posture.
    Standing,
    /// Walk (the centre-of-mass oscillation).
    Walking,
    /// The legs give way over this time, s.
    Fall(f64),
    /// The legs are lost for this time, s.
    Stumble(f64),
    /// Sit down onto the seat over this time, s.
    Sit(f64),
    /// Recover and rise to standing over this time, s.
    Stand(f64),
}

impl PatientEvent {
    /// Validates a wire message against the patient's model; the error names the field.
    pub fn from_message(
        m: &bws_messages::PatientCommand,
        cfg: &PatientConfig,
    ) -> Result<Self, String> {
        if !(m.duration_s.is_finite() && m.duration_s >= 0.0) {
            return Err(format!(
                "duration_s = {} must be >= 0 and finite",
                m.duration_s
            ));
        }
        let or = |d: f64| if m.duration_s > 0.0 { m.duration_s } else { d };
        let e = match m.mode.as_str() {
            "standing" => PatientEvent::Standing,
            "walking" => PatientEvent::Walking,
            "fall" => PatientEvent::Fall(or(cfg.fall_time_s)),
            "stumble" => PatientEvent::Stumble(or(cfg.stumble_time_s)),
            "sit" => PatientEvent::Sit(or(cfg.sit_time_s)),
            "stand" => PatientEvent::Stand(or(cfg.sit_time_s)),
            other => {
                return Err(format!(
                    "mode {other:?} is not one of standing, walking, fall, stumble, sit, stand"
                ))
            }
        };
        let dynamic_only = !matches!(e, PatientEvent::Standing | PatientEvent::Walking);
        if dynamic_only && cfg.model == PatientModel::Prescribed {
            return Err(format!(
                "mode {:?} needs patient.model = \"dynamic\" (this patient is prescribed)",
                m.mode
            ));
        }
        Ok(e)
    }
}

/// A smooth move of the posture height from `from` to `to`, starting at `t0`, lasting `dur`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Move {
    from: f64,
    to: f64,
    t0: f64,
    dur: f64,
}

impl Move {
    fn still(z: f64) -> Self {
        Move {
            from: z,
            to: z,
            t0: 0.0,
            dur: 1.0,
        }
    }
    /// (height, velocity, acceleration) at `t`.
    fn at(&self, t: f64) -> (f64, f64, f64) {
        let x = ((t - self.t0) / self.dur).clamp(0.0, 1.0);
        if x <= 0.0 || x >= 1.0 {
            return (if x >= 1.0 { self.to } else { self.from }, 0.0, 0.0);
        }
        let pi = std::f64::consts::PI;
        let d = self.to - self.from;
        let w = pi / self.dur;
        (
            self.from + d * 0.5 * (1.0 - (pi * x).cos()),
            d * 0.5 * w * (pi * x).sin(),
            d * 0.5 * w * w * (pi * x).cos(),
        )
    }
}

/// Leg strength over time.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Strength {
    /// From `from` to 1 over [`RECOVER_S`] from `t0`.
    Recovering { from: f64, t0: f64 },
    /// From `from` to 0 over `dur` from `t0`, then 0.
    Failing { from: f64, t0: f64, dur: f64 },
    /// 0 for `dur` from `t0` (with 20 ms edges), then back.
    Lost { t0: f64, dur: f64 },
}

impl Strength {
    fn at(&self, t: f64) -> f64 {
        match *self {
            Strength::Recovering { from, t0 } => {
                from + (1.0 - from) * ((t - t0) / RECOVER_S).clamp(0.0, 1.0)
            }
            Strength::Failing { from, t0, dur } => from * (1.0 - ((t - t0) / dur).clamp(0.0, 1.0)),
            Strength::Lost { t0, dur } => {
                let edge = 0.02;
                let down = ((t - t0) / edge).clamp(0.0, 1.0);
                let up = ((t - t0 - dur) / edge).clamp(0.0, 1.0);
                1.0 - down + up
            }
        }
    }
}

/// Forces on the body in the last step, N (up positive), for reports.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BodyForces {
    /// The cable.
    pub cable_n: f64,
    /// The legs.
    pub legs_n: f64,
    /// Seat and floor.
    pub contact_n: f64,
}

/// The patient's body.
#[derive(Debug, Clone)]
pub struct Body {
    cfg: PatientConfig,
    /// Height, m (0 = standing).
    pub z: f64,
    /// Velocity, m/s (up).
    pub v: f64,
    posture: Move,
    walking: bool,
    /// Walking amplitude envelope, 0..1.
    gait: f64,
    phase: f64,
    strength: Strength,
    seat: Option<f64>,
    support_n: f64,
    /// Forces of the last step.
    pub forces: BodyForces,
}

impl Body {
    /// A body standing (or walking, as configured) with `support_n` already in the harness.
    pub fn new(cfg: PatientConfig, support_n: f64) -> Self {
        Body {
            cfg,
            z: 0.0,
            v: 0.0,
            posture: Move::still(0.0),
            walking: cfg.mode == PatientMode::Walking,
            gait: if cfg.mode == PatientMode::Walking {
                1.0
            } else {
                0.0
            },
            phase: 0.0,
            strength: Strength::Recovering { from: 1.0, t0: 0.0 },
            seat: None,
            support_n,
            forces: BodyForces {
                cable_n: support_n,
                legs_n: cfg.weight_n() - support_n,
                contact_n: 0.0,
            },
        }
    }

    /// Whether the posture path is walking.
    pub fn walking(&self) -> bool {
        self.walking
    }

    /// Leg strength at `t`, 0..1.
    pub fn strength(&self, t: f64) -> f64 {
        self.strength.at(t)
    }

    /// Applies an event at time `t`.
    pub fn apply(&mut self, e: PatientEvent, t: f64) {
        let s = self.strength.at(t);
        let (z_now, _, _) = self.posture.at(t);
        match e {
            PatientEvent::Standing => self.walking = false,
            PatientEvent::Walking => self.walking = true,
            PatientEvent::Fall(dur) => {
                self.strength = Strength::Failing {
                    from: s,
                    t0: t,
                    dur,
                };
            }
            PatientEvent::Stumble(dur) => self.strength = Strength::Lost { t0: t, dur },
            PatientEvent::Sit(dur) => {
                self.walking = false;
                let seat = -self.cfg.sit_depth_m;
                self.seat = Some(seat);
                self.posture = Move {
                    from: z_now,
                    to: seat,
                    t0: t,
                    dur,
                };
            }
            PatientEvent::Stand(dur) => {
                self.walking = false;
                self.strength = Strength::Recovering { from: s, t0: t };
                // Rise from where the body is (seat, floor or hanging).
                self.posture = Move {
                    from: self.z,
                    to: 0.0,
                    t0: t,
                    dur,
                };
            }
        }
    }

    /// The posture path at `t`: (height, velocity, acceleration).
    fn path(&mut self, t: f64, dt: f64) -> (f64, f64, f64) {
        let (mut z, mut v, mut a) = self.posture.at(t);
        let target = if self.walking { 1.0 } else { 0.0 };
        self.gait += (target - self.gait).clamp(-dt / GAIT_FADE_S, dt / GAIT_FADE_S);
        if self.gait > 0.0 {
            self.phase += std::f64::consts::TAU * self.cfg.cadence_steps_per_s * dt;
            if self.phase > std::f64::consts::TAU {
                self.phase -= std::f64::consts::TAU;
            }
            let w = std::f64::consts::TAU * self.cfg.cadence_steps_per_s;
            let amp = self.cfg.amplitude_m * self.gait;
            z += amp * self.phase.sin();
            v += amp * w * self.phase.cos();
            a -= amp * w * w * self.phase.sin();
        } else {
            self.phase = 0.0;
        }
        if t >= self.posture.t0 + self.posture.dur && self.posture.to >= 0.0 {
            // Standing again: the seat is gone.
            self.seat = None;
        }
        (z, v, a)
    }

    /// Advances by `dt` from time `t`; `cable(z, v)` is the cable force on the body at height
    /// `z` moving at `v` (the caller's spring, end stop and winch).
    pub fn step(&mut self, t: f64, dt: f64, cable: impl Fn(f64, f64) -> f64) {
        let n = (dt / MAX_SUBSTEP_S).ceil().max(1.0) as usize;
        let h = dt / n as f64;
        let m = self.cfg.mass_kg;
        let w = self.cfg.weight_n();
        for i in 0..n {
            let ti = t + i as f64 * h;
            let (zd, vd, ad) = self.path(ti, h);
            if self.cfg.model == PatientModel::Prescribed {
                self.z = zd;
                self.v = vd;
                let fc = cable(self.z, self.v);
                self.forces = BodyForces {
                    cable_n: fc,
                    legs_n: w - fc + m * ad,
                    contact_n: 0.0,
                };
                continue;
            }
            let fc = cable(self.z, self.v);
            self.support_n += (fc - self.support_n) * (h / SUPPORT_ADAPT_S);
            let want = w - self.support_n
                + m * ad
                + self.cfg.leg_stiffness_n_per_m * (zd - self.z)
                + self.cfg.leg_damping_n_s_per_m * (vd - self.v);
            let legs = self.strength.at(ti) * want.clamp(0.0, 3.0 * w);
            let mut contact = 0.0;
            for ground in [self.seat, Some(-self.cfg.floor_drop_m)]
                .into_iter()
                .flatten()
            {
                if self.z < ground {
                    contact +=
                        (CONTACT_N_PER_M * (ground - self.z) - CONTACT_N_S_PER_M * self.v).max(0.0);
                }
            }
            let a = (fc + legs + contact - w) / m;
            self.v += a * h;
            self.z += self.v * h;
            self.forces = BodyForces {
                cable_n: fc,
                legs_n: legs,
                contact_n: contact,
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bws_config::G;

    fn cfg(model: PatientModel) -> PatientConfig {
        let mut c = bws_config::default_config().expect("defaults").patient;
        c.model = model;
        c
    }

    /// A damped spring hanging from a fixed point: `k (x0 - z) - c v` while taut.
    fn spring(k: f64, c: f64, x0: f64) -> impl Fn(f64, f64) -> f64 {
        move |z, v| (k * (x0 - z) - c * v).max(0.0)
    }

    #[test]
    fn a_standing_body_stays_put_whatever_the_steady_support() {
        for support in [0.0, 100.0, 220.0] {
            let mut b = Body::new(cfg(PatientModel::Dynamic), support);
            let cable = move |_z: f64, _v: f64| support;
            for k in 0..5000 {
                b.step(k as f64 * 1e-3, 1e-3, cable);
            }
            assert!(b.z.abs() < 1e-9, "{support} N: z = {}", b.z);
            let w = b.cfg.weight_n();
            assert!((b.forces.legs_n - (w - support)).abs() < 1e-6);
        }
    }

    #[test]
    fn a_fall_with_no_support_is_free_fall_onto_the_floor() {
        let c = cfg(PatientModel::Dynamic);
        let mut b = Body::new(c, 0.0);
        b.apply(PatientEvent::Fall(0.2), 0.0);
        let (mut t, dt) = (0.0, 1e-3);
        // The legs fight it while they weaken (posture stiffness), so the body sinks less
        // than a linear loss of leg force would let it.
        while t < 0.2 + 0.5 * dt {
            b.step(t, dt, |_, _| 0.0);
            t += dt;
        }
        assert!(b.z < 0.0 && b.z > -G * 0.2 * 0.2 / 6.0, "{}", b.z);
        // Then nothing holds it: free fall until the floor.
        let v0 = b.v;
        b.step(t, dt, |_, _| 0.0);
        t += dt;
        assert!(
            (b.v - (v0 - G * dt)).abs() < 1e-9,
            "{} vs {}",
            b.v,
            v0 - G * dt
        );
        for _ in 0..2000 {
            b.step(t, dt, |_, _| 0.0);
            t += dt;
        }
        // On the floor, pressed in by its weight over the contact stiffness.
        let rest = -c.floor_drop_m - c.weight_n() / CONTACT_N_PER_M;
        assert!((b.z - rest).abs() < 1e-3, "{} vs {rest}", b.z);
        assert!(b.v.abs() < 1e-3);
    }

    #[test]
    fn walking_oscillates_at_the_cadence_with_the_amplitude() {
        let c = cfg(PatientModel::Dynamic);
        let mut b = Body::new(c, 100.0);
        b.apply(PatientEvent::Walking, 0.0);
        let (mut lo, mut hi, mut crossings, mut prev) = (0.0f64, 0.0f64, 0, 0.0);
        for k in 0..12_000 {
            b.step(k as f64 * 1e-3, 1e-3, |_, _| 100.0);
            if k > 2000 {
                lo = lo.min(b.z);
                hi = hi.max(b.z);
                if prev < 0.0 && b.z >= 0.0 {
                    crossings += 1;
                }
            }
            prev = b.z;
        }
        assert!((hi - c.amplitude_m).abs() < 2e-3 && (lo + c.amplitude_m).abs() < 2e-3);
        // 1.8 per second over 10 s.
        assert!((17..=19).contains(&crossings), "{crossings}");
    }

    #[test]
    fn sitting_lands_on_the_seat_and_standing_comes_back() {
        let c = cfg(PatientModel::Dynamic);
        let mut b = Body::new(c, 50.0);
        b.apply(PatientEvent::Sit(2.0), 0.0);
        let mut vmax: f64 = 0.0;
        let mut t = 0.0;
        for _ in 0..4000 {
            b.step(t, 1e-3, |_, _| 50.0);
            vmax = vmax.max(b.v.abs());
            t += 1e-3;
        }
        assert!((b.z + c.sit_depth_m).abs() < 0.01, "{}", b.z);
        // Raised cosine: peak speed π/2 · depth / time.
        let want = std::f64::consts::FRAC_PI_2 * c.sit_depth_m / 2.0;
        assert!((vmax - want).abs() < 0.02, "{vmax} vs {want}");
        b.apply(PatientEvent::Stand(2.0), t);
        for _ in 0..4000 {
            b.step(t, 1e-3, |_, _| 50.0);
            t += 1e-3;
        }
        assert!(b.z.abs() < 2e-3, "{}", b.z);
    }

    #[test]
    fn a_stumble_drops_a_little_and_recovers() {
        let c = cfg(PatientModel::Dynamic);
        let mut b = Body::new(c, 200.0);
        b.apply(PatientEvent::Stumble(0.1), 0.0);
        let mut low: f64 = 0.0;
        for k in 0..3000 {
            b.step(k as f64 * 1e-3, 1e-3, |_, _| 200.0);
            low = low.min(b.z);
        }
        // (W - 200 N)/m for ~0.12 s: about 4 cm, then the legs bring it back.
        assert!(low < -0.02 && low > -0.08, "{low}");
        assert!(b.z.abs() < 5e-3, "{}", b.z);
    }

    #[test]
    fn a_spring_catches_a_fall_at_its_static_stretch() {
        // Hanging from a 20 kN/m spring with no legs: settles where k·x = W.
        let c = cfg(PatientModel::Dynamic);
        let w = c.weight_n();
        let x0 = 200.0 / 20_000.0;
        let mut b = Body::new(c, 200.0);
        b.apply(PatientEvent::Fall(0.2), 0.0);
        for k in 0..20_000 {
            b.step(k as f64 * 1e-3, 1e-3, spring(20_000.0, 500.0, x0));
        }
        let want = x0 - w / 20_000.0;
        assert!((b.z - want).abs() < 1e-3, "{} vs {want}", b.z);
    }

    #[test]
    fn events_are_validated_against_the_model() {
        let m = |mode: &str, d: f64| bws_messages::PatientCommand {
            version: 1,
            mode: mode.into(),
            duration_s: d,
        };
        let dynamic = cfg(PatientModel::Dynamic);
        assert_eq!(
            PatientEvent::from_message(&m("fall", 0.0), &dynamic),
            Ok(PatientEvent::Fall(dynamic.fall_time_s))
        );
        assert_eq!(
            PatientEvent::from_message(&m("sit", 1.5), &dynamic),
            Ok(PatientEvent::Sit(1.5))
        );
        let e = PatientEvent::from_message(&m("jump", 0.0), &dynamic).expect_err("mode");
        assert!(e.contains("jump") && e.contains("stumble"), "{e}");
        let e = PatientEvent::from_message(&m("fall", -1.0), &dynamic).expect_err("dur");
        assert!(e.contains("duration_s"), "{e}");
        let e = PatientEvent::from_message(&m("fall", 0.0), &cfg(PatientModel::Prescribed))
            .expect_err("prescribed");
        assert!(e.contains("patient.model"), "{e}");
    }
}
