//! State changes and the shaped setpoint: [`Session::go`] records a transition (ending a
//! profile outside Supporting), [`Session::trip`] faults with the setpoint frozen (the patient
//! held, never released; in FallArrested the state stays and the cause is recorded), and
//! [`Session::tick`] advances the shaper or the running profile and makes the automatic
//! transitions (Pretensioning → Ramping or Supporting, Ramping → Supporting, Unloading → Idle).

use super::{Session, Transition};
use crate::api::{reject, Rejection, SessionCommand};
use bws_messages::SessionState;

impl Session {
    /// Ends a running profile, handing its current value and rate to the shaper (an
    /// excitation hands no rate: [`Profile::handoff_rate`]); the shaper's target is the
    /// profile's operating point.
    pub(super) fn end_profile(&mut self) {
        if let Some(r) = self.profile.take() {
            self.shaper.reset_to(r.centre_n + r.p.value(r.t));
            self.shaper.rate_n_per_s = r.p.handoff_rate(r.t);
            self.shaper.target_n = r.centre_n;
        }
    }

    /// Moves to `to` (recorded as a transition when the state changes); leaving Supporting
    /// ends a running profile, leaving FallArrested forgets the fall's cause.
    pub(super) fn go(&mut self, to: SessionState, why: impl Into<String>, fault: bool) {
        if to != SessionState::Supporting {
            self.end_profile();
        }
        if self.state != to {
            self.transitions.push(Transition {
                from: self.state,
                to,
                why: why.into(),
                fault,
            });
            self.state = to;
        }
        if to != SessionState::FallArrested {
            // The caught fall's cause means nothing once its arrest is over.
            self.fall_cause = None;
        }
    }

    /// A monitor tripped with `cause`: Fault, the setpoint frozen where it is.
    pub(super) fn trip(&mut self, cause: String) {
        let fall_cause_only = self.fault.is_none() || self.fault == self.fall_cause;
        if self.state == SessionState::FallArrested && fall_cause_only {
            // The loop holds the caught patient: the state stays, the therapist sees the first
            // monitor that tripped since (once: a silence's cause changes with every tick).
            self.transitions.push(Transition {
                from: self.state,
                to: self.state,
                why: cause.clone(),
                fault: true,
            });
            self.fault = Some(cause);
            return;
        }
        if matches!(
            self.state,
            SessionState::Fault | SessionState::EmergencyStop | SessionState::FallArrested
        ) {
            return;
        }
        self.end_profile();
        self.shaper.freeze();
        self.fault = Some(cause.clone());
        self.go(SessionState::Fault, cause, true);
    }

    /// The rejection of `cmd` in the current state, `why` saying what would allow it.
    pub(super) fn invalid(&self, cmd: &SessionCommand, why: &str) -> Rejection {
        reject(
            bws_messages::Reason::InvalidState,
            format!(
                "{} is not allowed in state {:?}: {why}",
                cmd.name(),
                self.state
            ),
        )
    }

    /// Longest time step the shaper and a profile advance in one tick, s: two tick periods.
    /// A supervisor that stalled (scheduling, swap, a debugger) resumes where it was instead
    /// of jumping the setpoint by the stalled time's worth of ramp.
    pub fn max_tick_dt_s(&self) -> f64 {
        2.0 / self.cfg.tick_hz
    }

    /// Advances the shaped setpoint by `dt_s` (clamped to [`Session::max_tick_dt_s`]) and
    /// runs the time-based monitors.
    pub fn tick(&mut self, now_s: f64, dt_s: f64) -> f64 {
        use SessionState::*;
        let dt_s = dt_s.clamp(0.0, self.max_tick_dt_s());
        if let Some(t) = self.last_telemetry_s {
            let silent = now_s - t;
            if silent > self.cfg.telemetry_timeout_s {
                self.trip(format!(
                    "control-loop telemetry silent for {:.0} ms (telemetry_timeout_ms = {:.0})",
                    silent * 1000.0,
                    self.cfg.telemetry_timeout_s * 1000.0
                ));
            }
        }
        if let Some(r) = &mut self.profile {
            r.t += dt_s;
            if r.t >= r.p.duration_s {
                let done = r.p.describe();
                // Handed to the shaper with its value and rate: it glides to the target.
                self.end_profile();
                self.transitions.push(Transition {
                    from: self.state,
                    to: self.state,
                    why: format!("profile finished: {done}"),
                    fault: false,
                });
            } else {
                let v = r.centre_n + r.p.value(r.t);
                let rate = r.p.rate(r.t);
                self.shaper.reset_to(v);
                self.shaper.rate_n_per_s = rate;
            }
            return self.shaper.value_n;
        }
        // Idle too: after an excitation there, the setpoint glides back to the pretension
        // (everywhere else in Idle the shaper is at rest on its target, and stepping it is
        // nothing).
        if matches!(
            self.state,
            Idle | Pretensioning | Ramping | Unloading | Supporting
        ) {
            self.shaper.step(&self.ramp, dt_s);
            if self.shaper.arrived() {
                match self.state {
                    Pretensioning => {
                        if self.target_n > self.cfg.pretension_n {
                            self.shaper.target_n = self.target_n;
                            self.go(
                                Ramping,
                                format!("pretension reached: ramping to {:.1} N", self.target_n),
                                false,
                            );
                        } else {
                            self.go(Supporting, "pretension reached", false);
                        }
                    }
                    Ramping => self.go(
                        Supporting,
                        format!("support {:.1} N reached", self.target_n),
                        false,
                    ),
                    Unloading => self.go(Idle, "unloaded to the pretension", false),
                    _ => {}
                }
            }
        }
        self.shaper.value_n
    }
}

#[cfg(test)]
mod tests {
    use crate::session::testkit::*;
    #[test]
    fn a_session_runs_through_every_automatic_transition() {
        let mut m = Sim::new();
        m.cmd(SessionCommand::SetSupportPct(30.0)).expect("30 %");
        assert!((m.s.target_n() - 0.3 * 75.0 * G).abs() < 1e-9);
        m.cmd(SessionCommand::Start).expect("start");
        m.until(Ramping);
        assert!((m.s.setpoint_n() - 20.0).abs() < 1e-9, "pretension first");
        m.until(Supporting);
        assert!((m.s.setpoint_n() - 0.3 * 75.0 * G).abs() < 1e-9);
        m.cmd(SessionCommand::Stop).expect("stop");
        m.until(Idle);
        assert_eq!(m.s.setpoint_n(), 20.0, "idle holds the pretension");
        let names: Vec<(SessionState, SessionState)> =
            m.s.drain_transitions()
                .iter()
                .map(|t| (t.from, t.to))
                .collect();
        assert_eq!(
            names,
            vec![
                (Idle, Pretensioning),
                (Pretensioning, Ramping),
                (Ramping, Supporting),
                (Supporting, Unloading),
                (Unloading, Idle)
            ]
        );
    }

    #[test]
    fn a_stopped_excitation_glides_back_from_rest_within_its_amplitude() {
        // Stopped where it moves fastest, an excitation hands the shaper no rate: the setpoint
        // returns to the target without leaving the excitation's band. Handed its rate (up to
        // 200 N/s), the shaper would overshoot by up to v^2 / (2 * accel) = 50 N.
        let p = excitation(4.0, 6.0);
        let t_fast = (0..3000)
            .map(|i| 1.0 + i as f64 * 0.001)
            .max_by(|a, b| p.rate(*a).abs().total_cmp(&p.rate(*b).abs()))
            .expect("t");
        assert!(p.rate(t_fast).abs() > 50.0, "{}", p.rate(t_fast));
        for stop in [SessionCommand::StopProfile, SessionCommand::Stop] {
            let mut m = reach(Supporting); // 100 N
            m.cmd(SessionCommand::StartProfile(p)).expect("excitation");
            let dt = 0.001;
            let mut t = 0.0;
            while t + dt <= t_fast + 1e-9 {
                m.t += dt;
                t += dt;
                let sp = m.s.tick(m.t, dt);
                m.s.on_sample(&sample(m.t, sp, sp, 0), m.t);
            }
            m.cmd(stop.clone()).expect("stop");
            let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
            for _ in 0..2000 {
                m.t += dt;
                let sp = m.s.tick(m.t, dt);
                m.s.on_sample(&sample(m.t, sp, sp, 0), m.t);
                (lo, hi) = (lo.min(sp), hi.max(sp));
            }
            if stop == SessionCommand::StopProfile {
                assert!(lo >= 96.0 - 1e-9 && hi <= 104.0 + 1e-9, "{lo}..{hi}");
                assert_eq!(m.s.setpoint_n(), 100.0);
                assert_eq!(m.s.state(), Supporting);
            } else {
                // stop: unloading from there, never above where it was.
                assert!(hi <= 104.0 + 1e-9, "{hi}");
                m.until(Idle);
                assert_eq!(m.s.setpoint_n(), 20.0);
            }
        }
        // An emergency stop or a fault freezes it where it is.
        let mut m = reach(Supporting);
        m.cmd(SessionCommand::StartProfile(p)).expect("excitation");
        m.run(2.0);
        m.cmd(SessionCommand::EStop).expect("estop");
        let held = m.s.setpoint_n();
        m.run(0.5);
        assert_eq!(m.s.setpoint_n(), held);
        assert!((held - 100.0).abs() <= 4.0 + 1e-9);
    }

    #[test]
    fn a_stalled_supervisor_resumes_where_it_was_instead_of_jumping() {
        let mut m = reach(Ramping);
        let before = m.s.setpoint_n();
        // 0.5 s without a tick (the process was stopped): one tick advances two periods.
        let after = m.s.tick(m.t + 0.5, 0.5);
        let max_step = cfg().max_rate_n_per_s * m.s.max_tick_dt_s();
        assert!(
            (after - before).abs() <= max_step + 1e-9,
            "{before} -> {after} N in one tick"
        );
    }
}
