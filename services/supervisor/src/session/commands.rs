//! One function per therapist command: what it does in each state, its refusals with the
//! limit or state named, and the effect the service performs (a message to the loop). The
//! state table of [`super`] is this file's summary.

use super::{Effect, Reply, Running, Session, Transition, MASS_RANGE_KG};
use crate::api::{reject, Rejection, SessionCommand};
use crate::profile::Profile;
use bws_config::G;
use bws_messages::{flags, ControllerRequest, SessionState};

/// The refusal of what needs the patient's mass before one was entered.
fn no_patient(what: &str) -> Rejection {
    reject(
        bws_messages::Reason::NoPatient,
        format!(
            "{what} needs the patient's mass: set_patient first (the loop arrests a fall with \
             the patient's weight)"
        ),
    )
}

impl Session {
    /// `status`: the reply carries the status; nothing changes.
    pub(super) fn report_status(&self) -> Result<String, Rejection> {
        Ok("status".to_string())
    }

    /// `estop`: from any state, the setpoint frozen and the loop told to stop the motor (the
    /// winch holds).
    pub(super) fn estop(&mut self) -> Reply {
        self.end_profile();
        self.shaper.freeze();
        self.go(
            SessionState::EmergencyStop,
            "emergency stop by the therapist",
            false,
        );
        (
            Ok("emergency stop: motor stopped, the winch holds the cable; reset to resume".into()),
            Effect::EStop,
        )
    }

    /// `set_ramp`: the setpoint rate, within `max_rate_n_per_s`.
    pub(super) fn set_ramp(&mut self, r: &f64) -> Result<String, Rejection> {
        if !(*r > 0.0) {
            Err(reject(
                bws_messages::Reason::LimitExceeded,
                format!("rate {r} N/s must be > 0"),
            ))
        } else if *r > self.cfg.max_rate_n_per_s {
            Err(reject(
                bws_messages::Reason::LimitExceeded,
                format!(
                    "rate {r} N/s exceeds max_rate_n_per_s = {} N/s",
                    self.cfg.max_rate_n_per_s
                ),
            ))
        } else {
            self.ramp.max_rate = *r;
            Ok(format!("setpoint rate {r} N/s"))
        }
    }

    /// `start_profile`: a sine, chirp or identification excitation around the operating
    /// point, inside the limits.
    pub(super) fn start_profile(
        &mut self,
        cmd: &SessionCommand,
        p: &Profile,
    ) -> Result<String, Rejection> {
        use SessionState::*;
        let s = self.state;
        let idle_excitation = s == Idle && p.is_excitation();
        if self.profile.is_some() {
            Err(self.invalid(cmd, "a profile is running: one at a time"))
        } else if s != Supporting && !idle_excitation {
            Err(self.invalid(
                cmd,
                "profiles run while supporting (an identification excitation also in \
                 idle, at the pretension)",
            ))
        } else {
            // Supporting: around the target; idle: around what the loop holds.
            let centre = if s == Supporting {
                self.target_n
            } else {
                self.shaper.value_n
            };
            self.check_profile(p, centre).map(|()| {
                self.profile = Some(Running {
                    p: *p,
                    t: 0.0,
                    centre_n: centre,
                });
                format!("{} around {centre:.1} N", p.describe())
            })
        }
    }

    /// `stop_profile`: the setpoint glides back to the target.
    pub(super) fn stop_profile(&mut self, cmd: &SessionCommand) -> Result<String, Rejection> {
        use SessionState::*;
        let s = self.state;
        if self.profile.is_none() {
            Err(self.invalid(cmd, "no profile is running"))
        } else {
            self.end_profile();
            if s == Supporting {
                self.go(Ramping, "profile stopped: back to the target", false);
            }
            Ok("profile stopped".into())
        }
    }

    /// `set_support` (N or % of body weight): the target, within the support limits; while
    /// supporting the session ramps to it.
    pub(super) fn set_support(&mut self, cmd: &SessionCommand) -> Result<String, Rejection> {
        use SessionState::*;
        let s = self.state;
        if self.profile.is_some() {
            let why = "a profile is running: stop_profile first";
            return Err(self.invalid(cmd, why));
        }
        if !matches!(s, Idle | Pretensioning | Ramping | Supporting) {
            Err(self.invalid(cmd, "set the support while idle or supporting"))
        } else {
            let f = match cmd {
                SessionCommand::SetSupportPct(p) => {
                    if let Some(m) = self.mass_kg.filter(|_| *p > 0.0) {
                        if *p > self.cfg.max_support_pct_bw {
                            Err(reject(
                                bws_messages::Reason::LimitExceeded,
                                format!(
                                    "support {p} % of body weight exceeds \
                                     max_support_pct_bw = {} %",
                                    self.cfg.max_support_pct_bw
                                ),
                            ))
                        } else {
                            Ok(p / 100.0 * m * G)
                        }
                    } else if self.mass_kg.is_none() {
                        Err(no_patient("support in % of body weight"))
                    } else {
                        Err(reject(
                            bws_messages::Reason::LimitExceeded,
                            format!("support {p} % must be > 0"),
                        ))
                    }
                }
                SessionCommand::SetSupportN(f) => Ok(*f),
                _ => Ok(0.0),
            };
            match f.and_then(|f| self.check_support(f)) {
                Err(e) => Err(e),
                Ok(f) => {
                    self.target_n = f;
                    match s {
                        Supporting => {
                            self.shaper.target_n = f;
                            self.go(Ramping, format!("new support target {f:.1} N"), false);
                        }
                        Ramping => self.shaper.target_n = f,
                        _ => {}
                    }
                    Ok(match self.mass_kg {
                        Some(m) => format!(
                            "support target {f:.1} N ({:.1} % of body weight)",
                            100.0 * f / (m * G)
                        ),
                        None => format!("support target {f:.1} N (no patient mass entered yet)"),
                    })
                }
            }
        }
    }

    /// `set_patient`: the patient's mass, between sessions, if the current target stays
    /// within the limits.
    pub(super) fn set_patient(
        &mut self,
        cmd: &SessionCommand,
        m: &f64,
    ) -> Result<String, Rejection> {
        use SessionState::*;
        let s = self.state;
        if s != Idle {
            Err(self.invalid(cmd, "the patient is set between sessions"))
        } else if !(*m >= MASS_RANGE_KG.0 && *m <= MASS_RANGE_KG.1) {
            Err(reject(
                bws_messages::Reason::LimitExceeded,
                format!(
                    "mass_kg = {m} is outside {}..={} kg",
                    MASS_RANGE_KG.0, MASS_RANGE_KG.1
                ),
            ))
        } else {
            let old = self.mass_kg;
            self.mass_kg = Some(*m);
            match self.check_support(self.target_n) {
                Ok(_) => Ok(format!(
                    "patient mass {m} kg: the loop arrests a fall of {:.0} N",
                    m * G
                )),
                Err(e) => {
                    self.mass_kg = old;
                    Err(reject(
                        e.reason,
                        format!(
                            "with mass {m} kg the current target would break a limit: {}",
                            e.message
                        ),
                    ))
                }
            }
        }
    }

    /// `set_fall_limit`: how far below the standing height the harness may go before the loop
    /// holds it, within `fall.min_limit_m..=fall.max_limit_m`, while the session has a support
    /// above the pretension to hold the patient with (not during a fall).
    pub(super) fn set_fall_limit(
        &mut self,
        cmd: &SessionCommand,
        l: &f64,
    ) -> Result<String, Rejection> {
        use SessionState::*;
        let c = &self.cfg;
        if !matches!(self.state, Idle | Pretensioning | Ramping | Supporting) {
            Err(self.invalid(cmd, "set the fall limit while idle or supporting"))
        } else if !(*l >= c.min_fall_limit_m && *l <= c.max_fall_limit_m) {
            Err(reject(
                bws_messages::Reason::LimitExceeded,
                format!(
                    "limit_m = {l} is outside fall.min_limit_m..=fall.max_limit_m = {}..={} m",
                    c.min_fall_limit_m, c.max_fall_limit_m
                ),
            ))
        } else if self.target_n <= c.pretension_n {
            Err(reject(
                bws_messages::Reason::LimitExceeded,
                format!(
                    "the support target {:.1} N is at the pretension ({} N): a fall limit is \
                     armed only with support to hold the patient; set the support first",
                    self.target_n, c.pretension_n
                ),
            ))
        } else {
            self.fall_limit_m = *l;
            self.fall_limit_armed = true;
            Ok(format!(
                "fall limit {:.1} cm below the standing height",
                l * 100.0
            ))
        }
    }

    /// `allow_sit`: the therapist lets the patient sit down (with support, or between
    /// sessions): the fall limit is off until `set_fall_limit` or the next session; the motion
    /// test (a fall) stays on.
    pub(super) fn allow_sit(&mut self, cmd: &SessionCommand) -> Result<String, Rejection> {
        use SessionState::*;
        if !matches!(self.state, Idle | Pretensioning | Ramping | Supporting) {
            Err(self.invalid(cmd, "a patient is let sit while idle or supporting"))
        } else {
            self.fall_limit_armed = false;
            Ok(
                "the patient may sit: fall limit off (falls are still caught); set_fall_limit \
                turns it on again once they stand"
                    .into(),
            )
        }
    }

    /// `start`: pretension, then ramp to the target; needs fresh telemetry and the patient's
    /// mass (the loop arrests a fall with it).
    pub(super) fn start(&mut self, cmd: &SessionCommand, now_s: f64) -> Result<String, Rejection> {
        use SessionState::*;
        let s = self.state;
        if s == Idle && self.profile.is_some() {
            // In idle a running profile is always an excitation.
            let why = "an identification excitation is running: stop_profile first";
            return Err(self.invalid(cmd, why));
        }
        if s != Idle {
            Err(self.invalid(cmd, "a session is already running or needs a reset"))
        } else if self.mass_kg.is_none() {
            Err(no_patient("a session"))
        } else if let Err(e) = self.check_support(self.target_n) {
            Err(e)
        } else if !self.telemetry_fresh(now_s) {
            Err(reject(
                bws_messages::Reason::LoopUnavailable,
                "no telemetry from the control loop: it is not running or not reachable",
            ))
        } else {
            self.shaper.target_n = self.cfg.pretension_n;
            self.falls_arrested = 0;
            self.fall_limit_armed = true;
            self.go(
                Pretensioning,
                format!(
                    "start: pretension {} N, then {:.1} N",
                    self.cfg.pretension_n, self.target_n
                ),
                false,
            );
            Ok("session started".into())
        }
    }

    /// `stop`: unload to the pretension; after a fall, end the session once the patient is
    /// lowered.
    pub(super) fn stop(&mut self, cmd: &SessionCommand, now_s: f64) -> Reply {
        use SessionState::*;
        let s = self.state;
        let r = match s {
            Pretensioning | Ramping | Supporting => {
                // A running profile ends first (its value handed to the shaper), then the
                // target is the pretension: ended after, it set the shaper's target back
                // to the support and the session went Idle at the support force.
                self.end_profile();
                self.shaper.target_n = self.cfg.pretension_n;
                self.go(Unloading, "stop: unloading to the pretension", false);
                Ok("unloading".into())
            }
            Unloading => Ok("already unloading".into()),
            FallArrested => {
                // The session ends once the patient is on the floor (or out of the
                // harness): the loop back to force control at what the cable carries.
                let f = self.force_n.unwrap_or(f64::INFINITY);
                if f > self.cfg.pretension_n + 1.0 {
                    Err(reject(
                        bws_messages::Reason::PatientNotLowered,
                        format!(
                            "the cable carries {f:.1} N, above the pretension ({} N): lower \
                             the patient first",
                            self.cfg.pretension_n
                        ),
                    ))
                } else {
                    self.shaper.reset_to(f.max(0.0));
                    self.fault = None;
                    self.error_since_s = None;
                    self.reset_sent_s = Some(now_s);
                    self.go(
                        Idle,
                        format!("session ended after the fall at {f:.1} N"),
                        false,
                    );
                    return (Ok("session ended".into()), Effect::Reset);
                }
            }
            _ => Err(self.invalid(cmd, "no session is running")),
        };
        (r, Effect::None)
    }

    /// `reset`: after a fault or emergency stop, resume from the measured force.
    pub(super) fn reset(&mut self, cmd: &SessionCommand, now_s: f64) -> Reply {
        use SessionState::*;
        let s = self.state;
        let motor_stopped = flags::stopping_arrest(self.loop_flags);
        let r = match s {
            Fault | EmergencyStop if self.patient_from_loop_pending => Err(reject(
                bws_messages::Reason::NoPatient,
                "this supervisor started while the control loop carried a patient, and the \
                 loop has not yet said who (their weight and fall limit come with its \
                 statistics, once a second): reset again in a second"
                    .to_string(),
            )),
            Fault | EmergencyStop => {
                // The loop re-seeds its setpoint at the measured force and restarts its
                // controller at equilibrium there; the supervisor resumes from the same
                // force, so nothing jumps, and later commands ramp from it.
                let f = self.force_n.unwrap_or(self.shaper.value_n).max(0.0);
                self.shaper.reset_to(f);
                self.fault = None;
                self.error_since_s = None;
                self.reset_sent_s = Some(now_s);
                let v = self.shaper.value_n;
                // The held force is the new target, within the limits a command must keep:
                // measured above them (noise or overshoot at a target on the limit), the
                // target is the limit and the setpoint glides down to it at the rate, so no
                // later command is refused for a target nobody set.
                let most = self.support_limit_n();
                self.glide = None;
                if v > most && v > self.cfg.pretension_n + 1.0 {
                    self.target_n = most;
                    self.shaper.target_n = most;
                    if v > self.cfg.force_band_max_n {
                        // Held above the band: it may not trip on the force it glides back
                        // from (SAFETY row 65). The glide takes (v - most) / rate, plus the
                        // rate's own ramp up and down, plus the tracking allowance for the
                        // force to follow.
                        let secs = (v - most) / self.ramp.max_rate
                            + self.ramp.max_rate / self.ramp.accel
                            + self.cfg.max_tracking_error_s;
                        self.glide = Some(super::Glide {
                            top_n: v + super::monitors::GLIDE_NOISE_N,
                            until_s: now_s + secs,
                        });
                    }
                    self.go(
                        Ramping,
                        format!(
                            "reset: holding {v:.1} N, above the support limit: gliding to \
                             {most:.1} N"
                        ),
                        false,
                    );
                } else if v > self.cfg.pretension_n + 1.0 {
                    self.target_n = v;
                    self.go(Supporting, format!("reset: holding {v:.1} N"), false);
                } else {
                    self.go(Idle, "reset", false);
                }
                return (Ok("reset".into()), Effect::Reset);
            }
            FallArrested => {
                let Some(stopped) = motor_stopped else {
                    return (
                        Err(self.invalid(
                            cmd,
                            "the loop holds the fall and no fault stops its motor: lower the \
                             patient or, once they stand, resume",
                        )),
                        Effect::None,
                    );
                };
                // A sensor, link or drive fault stopped the motor while the loop held the
                // caught patient (SAFETY row 56): the loop clears it and goes on holding the
                // fall where the patient is now; a lowering is commanded again.
                self.reset_sent_s = Some(now_s);
                // The therapist is told the fall's own cause again, as when it was caught.
                self.fault = self.fall_cause.clone();
                self.transitions.push(Transition {
                    from: s,
                    to: s,
                    why: format!(
                        "reset of {stopped}: the loop holds the fall where the patient is; \
                         lower or, once they stand, resume"
                    ),
                    fault: false,
                });
                return (
                    Ok("reset: the fall stays held; lower or resume".into()),
                    Effect::ResetKeepingFall,
                );
            }
            _ => Err(self.invalid(cmd, "there is no fault to reset")),
        };
        (r, Effect::None)
    }

    /// `lower`: after a fall, the loop lowers the caught patient.
    pub(super) fn lower(&mut self, cmd: &SessionCommand, rate: &f64) -> Reply {
        use SessionState::*;
        let s = self.state;
        let r = {
            if s != FallArrested {
                Err(self.invalid(cmd, "lowering is for a patient the loop caught in a fall"))
            } else if let Some(stopped) = flags::stopping_arrest(self.loop_flags) {
                Err(self.invalid(
                    cmd,
                    &format!(
                        "the control loop reports {stopped}: its motor is stopped; reset first \
                         (the fall stays held), then lower"
                    ),
                ))
            } else if !(*rate > 0.0 && *rate <= self.cfg.max_lower_rate_m_per_s) {
                Err(reject(
                    bws_messages::Reason::LimitExceeded,
                    format!(
                        "rate_m_per_s = {rate} must be > 0 and at most \
                         max_lower_rate_m_per_s = {} m/s",
                        self.cfg.max_lower_rate_m_per_s
                    ),
                ))
            } else {
                self.transitions.push(Transition {
                    from: s,
                    to: s,
                    why: format!("lowering the patient at {rate} m/s"),
                    fault: false,
                });
                return (
                    Ok(format!(
                        "lowering at {rate} m/s until the patient is on the floor"
                    )),
                    Effect::Lower(*rate),
                );
            }
        };
        (r, Effect::None)
    }

    /// `resume`: after a fall, the patient standing again: back to force control, ramping to
    /// the target.
    pub(super) fn resume(&mut self, cmd: &SessionCommand, now_s: f64) -> Reply {
        use SessionState::*;
        let s = self.state;
        let r = {
            if s != FallArrested {
                Err(self.invalid(cmd, "resume follows a fall"))
            } else if let Err(why) = self.standing() {
                Err(reject(bws_messages::Reason::PatientNotStanding, why))
            } else {
                let f = self.force_n.unwrap_or(self.shaper.value_n).max(0.0);
                self.shaper.reset_to(f);
                self.shaper.target_n = self.target_n;
                self.fault = None;
                self.error_since_s = None;
                self.reset_sent_s = Some(now_s);
                self.go(
                    Ramping,
                    format!(
                        "resume after the fall: from {f:.1} N to {:.1} N",
                        self.target_n
                    ),
                    false,
                );
                return (Ok("resumed".into()), Effect::Reset);
            }
        };
        (r, Effect::None)
    }

    /// `set_controller`: forwarded to the loop while idle.
    pub(super) fn set_controller(
        &mut self,
        cmd: &SessionCommand,
        req: &ControllerRequest,
    ) -> Reply {
        use SessionState::*;
        let s = self.state;
        let r = {
            if s != Idle {
                Err(self.invalid(cmd, "controllers change only while idle"))
            } else {
                return (
                    Ok("forwarded to the control loop".into()),
                    Effect::Controller(req.clone()),
                );
            }
        };
        (r, Effect::None)
    }
}

#[cfg(test)]
mod tests {
    use crate::session::testkit::*;
    #[test]
    fn transition_table_every_command_in_every_state() {
        // (command, states where accepted, state after when it changes)
        let ctl = ControllerRequest::to(bws_messages::ControllerKind::Pid);
        let table: Vec<(SessionCommand, Vec<SessionState>)> = vec![
            (
                SessionCommand::SetSupportN(150.0),
                vec![Idle, Pretensioning, Ramping, Supporting],
            ),
            (
                SessionCommand::SetSupportPct(20.0),
                vec![Idle, Pretensioning, Ramping, Supporting],
            ),
            (SessionCommand::SetRamp(30.0), ALL.to_vec()),
            (SessionCommand::SetPatient(80.0), vec![Idle]),
            (
                SessionCommand::AllowSit,
                vec![Idle, Pretensioning, Ramping, Supporting],
            ),
            // Refused in Idle too, at the pretension target (see below).
            (
                SessionCommand::SetFallLimit(0.1),
                vec![Pretensioning, Ramping, Supporting],
            ),
            (SessionCommand::Start, vec![Idle]),
            (
                SessionCommand::Stop,
                vec![Pretensioning, Ramping, Supporting, Unloading],
            ),
            (SessionCommand::EStop, ALL.to_vec()),
            (SessionCommand::Reset, vec![Fault, EmergencyStop]),
            (SessionCommand::SetController(ctl), vec![Idle]),
            (SessionCommand::Status, ALL.to_vec()),
            (
                SessionCommand::StartProfile(
                    Profile::new(Shape::Sine { hz: 0.5 }, 5.0, 4.0, 1.0).expect("profile"),
                ),
                vec![Supporting],
            ),
            (SessionCommand::StopProfile, vec![]),
            (SessionCommand::Lower(0.05), vec![FallArrested]),
            // Refused in FallArrested too while the patient hangs (see the fall test).
            (SessionCommand::Resume, vec![]),
        ];
        for (cmd, ok_in) in &table {
            for st in ALL {
                let mut m = reach(st);
                let r = m.cmd(cmd.clone());
                assert_eq!(
                    r.is_ok(),
                    ok_in.contains(&st),
                    "{} in {st:?}: {r:?}",
                    cmd.name()
                );
                if let Err(e) = &r {
                    if matches!((cmd, st), (SessionCommand::Resume, FallArrested)) {
                        assert_eq!(e.reason, bws_messages::Reason::PatientNotStanding, "{e:?}");
                    } else if matches!((cmd, st), (SessionCommand::SetFallLimit(_), Idle)) {
                        assert_eq!(e.reason, bws_messages::Reason::LimitExceeded, "{e:?}");
                    } else if matches!((cmd, st), (SessionCommand::Stop, FallArrested)) {
                        assert_eq!(e.reason, bws_messages::Reason::PatientNotLowered, "{e:?}");
                    } else {
                        assert_eq!(
                            e.reason,
                            bws_messages::Reason::InvalidState,
                            "{} in {st:?}",
                            cmd.name()
                        );
                        assert!(e.message.contains(&format!("{st:?}")), "{e:?}");
                    }
                }
                let after = m.s.state();
                let want = match (cmd, st, r.is_ok()) {
                    (_, s, false) => s,
                    (SessionCommand::Start, Idle, true) => Pretensioning,
                    (SessionCommand::Stop, _, true) => Unloading,
                    (SessionCommand::EStop, _, true) => EmergencyStop,
                    (SessionCommand::Reset, _, true) => Supporting, // held 100 N > pretension
                    (
                        SessionCommand::SetSupportN(_) | SessionCommand::SetSupportPct(_),
                        Supporting,
                        true,
                    ) => Ramping,
                    (_, s, true) => s,
                };
                assert_eq!(after, want, "{} in {st:?}", cmd.name());
            }
        }
    }

    #[test]
    fn after_a_fall_the_session_ends_only_once_the_patient_is_lowered() {
        let mut m = reach(FallArrested);
        let e = m.cmd(SessionCommand::Stop).expect_err("hanging");
        assert_eq!(e.reason, bws_messages::Reason::PatientNotLowered);
        // Lowered: the cable carries 12 N, the patient lies on the floor.
        m.s.on_sample(&arrested(m.t, 12.0, -0.9), m.t);
        let (r, e) = m.s.command(&SessionCommand::Stop, m.t);
        assert!(r.is_ok(), "{r:?}");
        assert_eq!(e, Effect::Reset);
        assert_eq!(m.s.state(), Idle);
        assert_eq!(m.s.setpoint_n(), 12.0, "from what the cable carries");
        assert!(m.s.status().fault.is_none());
    }

    #[test]
    fn without_a_patient_mass_nothing_starts_and_the_loop_is_told_none() {
        // A supervisor starts with no patient (the configuration's [patient] is the simulated
        // world's, never the session's): start and support in % are refused by name, and the
        // heartbeat carries no patient, so the loop applies nothing above the pretension.
        let mut s = Session::new(cfg(), "u", None);
        s.on_sample(&sample(0.0, 0.0, 0.0, 0), 0.0);
        assert_eq!(s.patient(), None);
        for c in [SessionCommand::Start, SessionCommand::SetSupportPct(30.0)] {
            let e = s.command(&c, 0.0).0.expect_err("no patient");
            assert_eq!(e.reason, bws_messages::Reason::NoPatient, "{e:?}");
            assert!(e.message.contains("set_patient"), "{e:?}");
        }
        assert_eq!(s.status().patient_mass_kg, None);
        s.command(&SessionCommand::SetPatient(95.0), 0.0)
            .0
            .expect("mass");
        let p = s.patient().expect("a patient for the loop");
        assert_eq!(
            (p.mass_kg, p.fall_limit_m),
            (95.0, cfg().default_fall_limit_m)
        );
        s.command(&SessionCommand::SetSupportPct(20.0), 0.0)
            .0
            .expect("20 % of 95 kg");
        assert!((s.target_n() - 0.2 * 95.0 * G).abs() < 1e-9);
        s.command(&SessionCommand::Start, 0.0).0.expect("start");
    }

    #[test]
    fn the_fall_limit_is_set_within_its_range_with_support_to_hold_with() {
        let c = cfg();
        let mut m = reach(Idle);
        let e = m
            .cmd(SessionCommand::SetFallLimit(0.1))
            .expect_err("at pretension");
        assert!(e.message.contains("pretension"), "{e:?}");
        m.cmd(SessionCommand::SetSupportN(100.0)).expect("support");
        for bad in [
            c.min_fall_limit_m - 0.001,
            c.max_fall_limit_m + 0.001,
            f64::NAN,
            -0.07,
        ] {
            let e = m
                .cmd(SessionCommand::SetFallLimit(bad))
                .expect_err("out of range");
            assert_eq!(e.reason, bws_messages::Reason::LimitExceeded);
            assert!(e.message.contains("fall.min_limit_m"), "{e:?}");
            assert_eq!(
                m.s.status().fall_limit_m,
                c.default_fall_limit_m,
                "unchanged"
            );
        }
        m.cmd(SessionCommand::SetFallLimit(c.min_fall_limit_m))
            .expect("smallest");
        assert_eq!(m.s.patient().expect("p").fall_limit_m, c.min_fall_limit_m);
        assert_eq!(m.s.status().fall_limit_m, c.min_fall_limit_m);
        // The therapist lets the patient sit: the loop is told "off" (0), until re-armed.
        m.cmd(SessionCommand::AllowSit).expect("allow sit");
        assert_eq!(m.s.patient().expect("p").fall_limit_m, 0.0);
        assert!(!m.s.status().fall_limit_armed);
        m.cmd(SessionCommand::SetFallLimit(0.1)).expect("re-armed");
        assert_eq!(m.s.patient().expect("p").fall_limit_m, 0.1);
        assert!(m.s.status().fall_limit_armed);
    }

    #[test]
    fn falls_are_counted_per_session_and_the_bar_follows_the_harness() {
        let mut m = reach(Supporting);
        let limit = m.s.status().fall_limit_m;
        let mut s = sample(m.t, 100.0, 100.0, 0);
        s.below_standing_m = Some(limit / 2.0);
        m.s.on_sample(&s, m.t);
        assert!((m.s.status().fall_fraction.expect("bar") - 0.5).abs() < 1e-12);
        for n in 1..=2 {
            m.s.on_sample(&arrested(m.t, 229.9, 0.0), m.t);
            assert_eq!(m.s.status().falls_arrested, n);
            assert!(m
                .s
                .status()
                .fault
                .expect("cause")
                .contains(&format!("fall {n} of")));
            // The patient stands again: resume.
            let mut up = sample(m.t, 100.0, 100.0, 0);
            up.harness_est_m = Some(0.0);
            m.s.on_sample(&up, m.t);
            m.cmd(SessionCommand::Resume).expect("resume");
            m.run(5.0);
        }
        m.cmd(SessionCommand::Stop).expect("stop");
        m.until(Idle);
        m.cmd(SessionCommand::Start).expect("start");
        assert_eq!(
            m.s.status().falls_arrested,
            0,
            "a new session counts afresh"
        );
    }

    #[test]
    fn start_needs_telemetry() {
        let mut s = Session::new(cfg(), "u", Some(75.0));
        let (r, _) = s.command(&SessionCommand::Start, 0.0);
        assert_eq!(
            r.expect_err("no loop").reason,
            bws_messages::Reason::LoopUnavailable
        );
    }

    #[test]
    fn stop_during_a_profile_unloads_to_the_pretension() {
        // Stop while a sine runs: the session unloads from where the setpoint is down to the
        // pretension and only then is Idle (it once ended at once, at the support force).
        let mut m = reach(Supporting); // 100 N
        let sine = Profile::new(Shape::Sine { hz: 0.5 }, 10.0, 8.0, 1.0).expect("profile");
        m.cmd(SessionCommand::StartProfile(sine)).expect("sine");
        m.run(2.0);
        m.cmd(SessionCommand::Stop).expect("stop");
        assert_eq!(m.s.state(), Unloading);
        m.until(Idle);
        assert_eq!(m.s.setpoint_n(), 20.0, "unloaded to the pretension");
    }

    #[test]
    fn a_reset_above_the_support_limit_glides_to_the_limit_and_leaves_no_target_above_it() {
        // A session at max_support_n (225 N) e-stopped while the cable reads 225.4 N (noise
        // at the limit): the reset holds 225.4 N and then glides to 225 N at the rate. Before,
        // 225.4 N became the target, a target no command may set, and the next session's
        // set_patient was refused for it (the soak, seed 7).
        let limit = cfg().max_support_n;
        let mut m = Sim::new();
        m.cmd(SessionCommand::SetSupportN(limit)).expect("target");
        m.cmd(SessionCommand::Start).expect("start");
        m.until(Supporting);
        m.cmd(SessionCommand::EStop).expect("estop");
        m.s.on_sample(&sample(m.t, limit, limit + 0.4, flags::ESTOP), m.t);
        m.cmd(SessionCommand::Reset).expect("reset");
        assert_eq!(m.s.setpoint_n(), limit + 0.4, "no step at the reset");
        assert_eq!(m.s.state(), Ramping);
        assert!(m.s.status().target_n <= limit, "{:?}", m.s.status());
        m.until(Supporting);
        assert!((m.s.setpoint_n() - limit).abs() < 1e-9);
        m.cmd(SessionCommand::Stop).expect("stop");
        m.until(Idle);
        m.cmd(SessionCommand::SetPatient(95.0))
            .expect("a new patient: no target above the limit left over");
    }

    /// A session at the support limit (225 N) whose link went stale while the patient walked:
    /// the loop holds the cable at `held` (above the band's 227 N), and the therapist resets.
    fn reset_while_held_above_the_band(held: f64) -> Sim {
        let limit = cfg().max_support_n;
        assert!(held > cfg().force_band_max_n);
        let mut m = Sim::new();
        m.cmd(SessionCommand::SetSupportN(limit)).expect("target");
        m.cmd(SessionCommand::Start).expect("start");
        m.until(Supporting);
        m.s.on_sample(&sample(m.t, limit, held, flags::SENSOR_FAULT), m.t);
        assert_eq!(m.s.state(), Fault);
        m.t += 0.002;
        m.s.on_sample(&sample(m.t, held, held, 0), m.t);
        m.cmd(SessionCommand::Reset).expect("reset");
        assert_eq!(m.s.setpoint_n(), held, "no step at the reset");
        assert_eq!(m.s.state(), Ramping);
        m
    }

    #[test]
    fn a_reset_from_a_held_force_above_the_band_glides_back_into_it() {
        // The soak's I/O node (2026-12-22, seed 3): held at 227.4 N, every reset went to
        // ramping and the band tripped on the very next sample, so no reset could leave the
        // fault (SAFETY row 65). Now the glide is allowed back, with the sensor's noise.
        let held = 227.4;
        let mut m = reset_while_held_above_the_band(held);
        let top = held + crate::session::monitors::GLIDE_NOISE_N;
        for force in [held + 0.14, held - 0.1, top] {
            m.t += 0.002;
            m.s.on_sample(&sample(m.t, held, force, 0), m.t);
            assert_eq!(m.s.state(), Ramping, "{force} N: {:?}", m.s.status().fault);
        }
        m.until(Supporting);
        assert!((m.s.setpoint_n() - cfg().max_support_n).abs() < 1e-9);
        // Back inside: the band is the configured one again.
        m.t += 0.002;
        m.s.on_sample(&sample(m.t, 225.0, 227.2, 0), m.t);
        assert_eq!(
            m.s.state(),
            Fault,
            "227.2 N is outside [0, 227] N once back in"
        );
    }

    #[test]
    fn a_glide_back_into_the_band_still_trips_on_a_force_that_climbs_or_stays_out() {
        let held = 227.4;
        let noise = crate::session::monitors::GLIDE_NOISE_N;
        // Climbing past where it began: not coming back.
        let mut m = reset_while_held_above_the_band(held);
        m.t += 0.002;
        m.s.on_sample(&sample(m.t, held, held + noise + 0.05, 0), m.t);
        assert_eq!(m.s.state(), Fault);
        let fault = m.s.status().fault.expect("fault");
        assert!(fault.contains("glides back from"), "{fault}");
        // Staying out past the glide's time (2.4 N at 50 N/s, the rate's ramp, the tracking
        // allowance: 0.7 s): the band as configured.
        let mut m = reset_while_held_above_the_band(held);
        let t0 = m.t;
        while m.t < t0 + 0.6 {
            m.t += 0.002;
            m.s.on_sample(&sample(m.t, 226.0, held, 0), m.t);
            assert_eq!(m.s.state(), Ramping, "at {:.3} s", m.t - t0);
        }
        while m.s.state() == Ramping && m.t < t0 + 2.0 {
            m.t += 0.002;
            m.s.on_sample(&sample(m.t, 226.0, held, 0), m.t);
        }
        assert_eq!(m.s.state(), Fault);
        assert!(m.t - t0 < 0.75, "tripped at {:.3} s", m.t - t0);
    }

    #[test]
    fn reset_after_estop_resumes_from_the_measured_force() {
        let mut m = reach(EmergencyStop);
        m.s.on_sample(&sample(m.t, 100.0, 93.0, flags::ESTOP), m.t);
        assert_eq!(
            m.s.state(),
            EmergencyStop,
            "the loop's estop flag is expected here"
        );
        let (r, e) = m.s.command(&SessionCommand::Reset, m.t);
        r.expect("reset");
        assert_eq!(e, Effect::Reset);
        assert_eq!(m.s.state(), Supporting);
        assert_eq!(m.s.setpoint_n(), 93.0);
    }
}
