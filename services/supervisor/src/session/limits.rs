//! The session's limits, checked before anything changes: support (force, pretension, % of
//! body weight), patient mass, profiles and excitations, and whether a caught patient stands
//! again (resume). Every refusal names the limit and its configured value.

use super::Session;
use crate::api::{reject, Rejection};
use crate::profile::Profile;
use bws_config::G;

/// Accepted patient masses, kg.
pub const MASS_RANGE_KG: (f64, f64) = (10.0, 300.0);

impl Session {
    /// The most support a command may set: `max_support_n`, and `max_support_pct_bw` of the
    /// patient's weight when a mass is entered.
    pub(super) fn support_limit_n(&self) -> f64 {
        let c = &self.cfg;
        self.mass_kg.map_or(c.max_support_n, |m| {
            c.max_support_n.min(c.max_support_pct_bw / 100.0 * m * G)
        })
    }

    /// A support force within `max_support_n`, above the pretension and within
    /// `max_support_pct_bw` of the patient's weight.
    pub(super) fn check_support(&self, f: f64) -> Result<f64, Rejection> {
        let c = &self.cfg;
        if f > c.max_support_n {
            return Err(reject(
                bws_messages::Reason::LimitExceeded,
                format!(
                    "support {f:.1} N exceeds max_support_n = {} N",
                    c.max_support_n
                ),
            ));
        }
        if f < c.pretension_n {
            return Err(reject(
                bws_messages::Reason::LimitExceeded,
                format!(
                    "support {f:.1} N is below pretension_n = {} N (the cable must stay taut)",
                    c.pretension_n
                ),
            ));
        }
        let Some(mass_kg) = self.mass_kg else {
            // Without a mass there is no share to check: `start` needs one, and checks again.
            return Ok(f);
        };
        let pct = 100.0 * f / (mass_kg * G);
        if pct > c.max_support_pct_bw {
            return Err(reject(
                bws_messages::Reason::LimitExceeded,
                format!(
                    "support {f:.1} N is {pct:.1} % of the {} kg patient's weight, above \
                     max_support_pct_bw = {} %",
                    mass_kg, c.max_support_pct_bw
                ),
            ));
        }
        Ok(f)
    }

    /// A profile must keep the setpoint inside the support limits and the shaper's rate and
    /// acceleration limits; an excitation inside `max_excitation_n`, `max_rate_n_per_s` and a
    /// taut cable (`min_pretension_n`) instead.
    pub(super) fn check_profile(&self, p: &Profile, centre: f64) -> Result<(), Rejection> {
        let hi = centre + p.amplitude_n;
        let lo = centre - p.amplitude_n;
        let limit = |m: String| reject(bws_messages::Reason::LimitExceeded, m);
        if p.is_excitation() {
            if p.amplitude_n > self.cfg.max_excitation_n {
                return Err(limit(format!(
                    "excitation amplitude {} N exceeds max_excitation_n = {} N",
                    p.amplitude_n, self.cfg.max_excitation_n
                )));
            }
            if lo < self.cfg.min_pretension_n {
                return Err(limit(format!(
                    "excitation trough {lo:.1} N is below min_pretension_n = {} N: the cable \
                     must stay taut (the loop holds {centre:.1} N; start a session to \
                     pretension it, or identify while supporting)",
                    self.cfg.min_pretension_n
                )));
            }
        }
        self.check_support(hi).map_err(|e| {
            reject(
                e.reason,
                format!("profile peak {hi:.1} N breaks a limit: {}", e.message),
            )
        })?;
        if p.is_excitation() {
            return p
                .check_excitation_rate(self.cfg.max_rate_n_per_s)
                .map_err(limit);
        }
        if lo < self.cfg.pretension_n {
            return Err(reject(
                bws_messages::Reason::LimitExceeded,
                format!(
                    "profile trough {lo:.1} N is below pretension_n = {} N",
                    self.cfg.pretension_n
                ),
            ));
        }
        p.check_limits(self.ramp.max_rate, self.cfg.accel_n_per_s2)
            .map_err(|m| reject(bws_messages::Reason::LimitExceeded, m))
    }

    /// Whether the loop's telemetry shows a patient standing again after a fall.
    pub(super) fn standing(&self) -> Result<(), String> {
        let f = self.force_n.unwrap_or(f64::INFINITY);
        if f > self.cfg.max_support_n {
            return Err(format!(
                "the cable carries {f:.1} N, above max_support_n = {} N: the patient is not \
                 standing on their own (lower them first)",
                self.cfg.max_support_n
            ));
        }
        match self.harness_est_m {
            Some(z) if z.abs() <= self.cfg.resume_height_m => Ok(()),
            Some(z) => Err(format!(
                "the harness is {:.0} cm {} where the session started (resume_height_m = {} m): \
                 the patient is not standing",
                z.abs() * 100.0,
                if z < 0.0 { "below" } else { "above" },
                self.cfg.resume_height_m
            )),
            None => Err("the loop reports no harness height (no motor encoder)".into()),
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::session::testkit::*;
    #[test]
    fn limits_are_named_in_rejections() {
        let mut m = Sim::new();
        for (c, needle) in [
            (
                SessionCommand::SetSupportN(900.0),
                "support 900.0 N exceeds max_support_n = 225 N",
            ),
            (SessionCommand::SetSupportN(5.0), "pretension_n = 20 N"),
            (
                SessionCommand::SetSupportPct(75.0),
                "max_support_pct_bw = 60 %",
            ),
            (SessionCommand::SetSupportPct(-3.0), "must be > 0"),
            (SessionCommand::SetRamp(500.0), "max_rate_n_per_s = 200 N/s"),
            (SessionCommand::SetRamp(0.0), "must be > 0"),
            (SessionCommand::SetPatient(5.0), "10..=300 kg"),
        ] {
            let e = m.cmd(c.clone()).expect_err(c.name());
            assert_eq!(e.reason, bws_messages::Reason::LimitExceeded);
            assert!(e.message.contains(needle), "{c:?}: {}", e.message);
        }
        // Nothing changed.
        assert_eq!(m.s.target_n(), 20.0);
        assert_eq!(m.s.state(), Idle);
        // The status says the most a command may set: max_support_n without a patient...
        assert_eq!(m.s.status().support_limit_n, Some(225.0));
        // A force within max_support_n can still be too much for a light patient: 200 N is
        // 68 % of 30 kg; the status says 60 % of 30 kg = 176.5 N.
        m.cmd(SessionCommand::SetPatient(30.0)).expect("30 kg");
        let limit = m.s.status().support_limit_n.expect("limit");
        assert!((limit - 0.6 * 30.0 * 9.80665).abs() < 1e-9, "{limit}");
        let e = m
            .cmd(SessionCommand::SetSupportN(200.0))
            .expect_err("share");
        assert!(
            e.message.contains("max_support_pct_bw = 60 %"),
            "{}",
            e.message
        );
    }

    #[test]
    fn profiles_run_around_the_target_inside_the_limits() {
        let mut m = reach(Supporting); // 100 N
        m.cmd(SessionCommand::SetRamp(200.0)).expect("rate");
        let sine = Profile::new(Shape::Sine { hz: 0.5 }, 20.0, 4.0, 1.0).expect("profile");
        m.cmd(SessionCommand::StartProfile(sine))
            .expect("sine fits");
        assert!(m.s.status().profile.is_some());
        let e = m.cmd(SessionCommand::SetSupportN(150.0)).expect_err("busy");
        assert_eq!(e.reason, bws_messages::Reason::InvalidState);
        let e = m
            .cmd(SessionCommand::StartProfile(sine))
            .expect_err("one at a time");
        assert_eq!(e.reason, bws_messages::Reason::InvalidState);
        // The setpoint is the target plus the profile, tick by tick.
        let dt = 0.002;
        let mut t_p = 0.0;
        for _ in 0..3000 {
            m.t += dt;
            t_p += dt;
            let sp = m.s.tick(m.t, dt);
            m.s.on_sample(&sample(m.t, sp, sp, 0), m.t);
            if m.s.status().profile.is_none() {
                break;
            }
            assert!((sp - (100.0 + sine.value(t_p))).abs() < 1e-9, "{t_p}");
        }
        assert!(
            (t_p - 4.0).abs() < 1.5 * dt,
            "ended at {t_p}: {:?} {:?}",
            m.s.state(),
            m.s.drain_transitions()
        );
        assert_eq!(m.s.state(), Supporting);
        assert_eq!(m.s.setpoint_n(), 100.0);
        assert!(m
            .s
            .drain_transitions()
            .iter()
            .any(|t| t.why.contains("profile finished")));
        // Limits: acceleration, pretension, support.
        let chirp = Profile::new(
            Shape::Chirp {
                f0_hz: 0.0,
                f1_hz: 2.0,
            },
            10.0,
            10.0,
            1.0,
        )
        .expect("p");
        let e = m
            .cmd(SessionCommand::StartProfile(chirp))
            .expect_err("too fast");
        assert!(e.message.contains("accel_n_per_s2"), "{e:?}");
        let deep = Profile::new(Shape::Sine { hz: 0.1 }, 90.0, 10.0, 1.0).expect("p");
        let e = m
            .cmd(SessionCommand::StartProfile(deep))
            .expect_err("below pretension");
        assert!(e.message.contains("pretension_n"), "{e:?}");
        let slow = Profile::new(Shape::Sine { hz: 0.05 }, 30.0, 100.0, 1.0).expect("p");
        let e = m.cmd(SessionCommand::StartProfile(slow)).expect("fits");
        assert!(e.contains("sine"));
        m.cmd(SessionCommand::StopProfile).expect("stop");
        // Stopping mid-profile glides back: no step beyond the rate limit.
        let mut last = m.s.setpoint_n();
        for _ in 0..5000 {
            m.t += dt;
            let sp = m.s.tick(m.t, dt);
            m.s.on_sample(&sample(m.t, sp, sp, 0), m.t);
            assert!((sp - last).abs() <= 200.0 * dt * 1.01, "{last} -> {sp}");
            last = sp;
        }
        assert_eq!(m.s.state(), Supporting);
        assert_eq!(m.s.setpoint_n(), 100.0);
        // A fault during a profile freezes the setpoint where it is.
        m.cmd(SessionCommand::StartProfile(sine)).expect("again");
        m.run(0.5);
        let held = m.s.setpoint_n();
        m.s.on_sample(&sample(m.t, held, held, flags::SENSOR_FAULT), m.t);
        assert_eq!(m.s.state(), Fault);
        assert!(m.s.status().profile.is_none());
        m.run(0.5);
        assert_eq!(m.s.setpoint_n(), held);
    }

    #[test]
    fn an_excitation_runs_at_the_pretension_in_idle_or_around_the_support() {
        // Before any session the cable is not pretensioned: refused, naming the limit.
        let mut m = Sim::new();
        let e = m
            .cmd(SessionCommand::StartProfile(excitation(4.0, 4.0)))
            .expect_err("slack cable");
        assert!(e.message.contains("min_pretension_n"), "{e:?}");
        // A sine is still for supporting only.
        let sine = Profile::new(Shape::Sine { hz: 0.5 }, 2.0, 4.0, 1.0).expect("sine");
        assert_eq!(
            m.cmd(SessionCommand::StartProfile(sine))
                .expect_err("idle")
                .reason,
            bws_messages::Reason::InvalidState
        );
        // After a session the loop holds the pretension: it runs there, Idle stays Idle.
        let mut m = reach(Supporting);
        m.cmd(SessionCommand::Stop).expect("stop");
        m.until(Idle);
        let p = excitation(4.0, 4.0);
        m.cmd(SessionCommand::StartProfile(p))
            .expect("at the pretension");
        let e = m.cmd(SessionCommand::Start).expect_err("running");
        assert!(e.message.contains("stop_profile"), "{e:?}");
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        let dt = 0.002;
        for _ in 0..2500 {
            m.t += dt;
            let sp = m.s.tick(m.t, dt);
            m.s.on_sample(&sample(m.t, sp, sp, 0), m.t);
            (lo, hi) = (lo.min(sp), hi.max(sp));
        }
        assert_eq!(m.s.state(), Idle);
        assert!(m.s.status().profile.is_none());
        assert_eq!(m.s.setpoint_n(), 20.0);
        assert!(lo >= 16.0 - 1e-9 && hi <= 24.0 + 1e-9, "{lo}..{hi}");
        assert!(hi - lo > 6.0, "it did excite: {lo}..{hi}");
        // The tracking monitor is on while it runs in Idle.
        m.cmd(SessionCommand::StartProfile(p)).expect("again");
        for _ in 0..400 {
            m.t += dt;
            let sp = m.s.tick(m.t, dt);
            m.s.on_sample(&sample(m.t, sp, sp - 30.0, 0), m.t);
        }
        assert_eq!(m.s.state(), Fault, "tracking error while exciting in idle");
        // Limits: amplitude, rate; both named.
        let mut m = reach(Supporting);
        let e = m
            .cmd(SessionCommand::StartProfile(excitation(6.0, 4.0)))
            .expect_err("above max_excitation_n");
        assert!(e.message.contains("max_excitation_n = 5"), "{e:?}");
        let fast = Profile::new(
            Shape::Multisine {
                f0_hz: 0.5,
                f1_hz: 20.0,
            },
            5.0,
            4.0,
            0.5,
        )
        .expect("p");
        let e = m
            .cmd(SessionCommand::StartProfile(fast))
            .expect_err("too fast");
        assert!(e.message.contains("max_rate_n_per_s = 200"), "{e:?}");
    }
}
