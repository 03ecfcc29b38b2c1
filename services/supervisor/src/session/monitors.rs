//! What the loop's telemetry tells the session: [`Session::on_sample`] (adoption at start-up
//! and after a loop restart, falls, the loop's fault flags with a grace after a reset,
//! tracking error, force band) and [`Session::on_stats`] (a loop following another
//! supervisor, overruns over a window); the silence monitor runs in [`Session::tick`].

use super::{Session, Transition};
use bws_messages::{flags, LoopStats, Sample, SessionState, OVERRUN_TRIP_PREFIX};

/// The overrun rate is averaged over this window, s (defined with the trip's text, for the
/// clients that answer it).
pub use bws_messages::OVERRUN_WINDOW_S;
/// Shortest span the rate is computed over, s.
pub const OVERRUN_MIN_SPAN_S: f64 = 1.0;

/// How long after a reset the loop's samples may still carry the faults it cleared (they were
/// on their way), s. A fault still flagged after that is a fault again.
pub const RESET_GRACE_S: f64 = 0.5;

/// While a reset glides the setpoint back from a held force above the band ([`super::Glide`]),
/// how far above that force the measured one may read, N: the sensor's noise (±0.15 N on the
/// I/O node, a few tenths after the controller's restart at equilibrium). A force that climbs
/// further is not coming back, and the band trips as usual.
pub const GLIDE_NOISE_N: f64 = 0.5;

/// Consecutive loop statistics (about 1 Hz) naming another supervisor's epoch before this
/// one faults: a takeover takes one heartbeat timeout, so two reports are transitional.
pub const FOREIGN_EPOCH_REPORTS: u32 = 3;

impl Session {
    /// Whether the loop's last sample is within `telemetry_timeout_ms` of `now_s`.
    pub(super) fn telemetry_fresh(&self, now_s: f64) -> bool {
        self.last_telemetry_s
            .is_some_and(|t| now_s - t <= self.cfg.telemetry_timeout_s)
    }

    /// (a restarted supervisor must not command anything before it knows what the loop holds).
    pub fn has_telemetry(&self) -> bool {
        self.last_telemetry_s.is_some()
    }

    /// The first sample after start-up: the supervisor takes over what the loop holds. A loop
    /// that carries load (a supervisor restart while a patient hangs in the harness) is held
    /// there in Fault until a therapist reset resumes the session bumplessly; never released.
    fn adopt(&mut self, s: &Sample) {
        let held = s.reference_n.max(0.0);
        let loaded = held > self.cfg.pretension_n + 1.0;
        // Who hangs there (the previous supervisor's patient) comes with the loop's next
        // statistics in this supervisor's epoch: until then no reset.
        self.patient_from_loop_pending =
            loaded && self.mass_kg.is_none() && s.flags & flags::NO_PATIENT_WEIGHT == 0;
        self.take_over(
            held,
            loaded,
            format!(
                "supervisor started while the control loop held {held:.1} N: holding it; \
             reset to resume the session"
            ),
        );
    }

    /// A loop waiting for its first setpoint (it started, or restarted, since the supervisor
    /// last commanded it) holds the cable at 0 V: the supervisor's next setpoint starts at the
    /// force it measures. A session in progress is held there in Fault until a reset.
    fn readopt(&mut self, s: &Sample) {
        use SessionState::*;
        let f = s.force_n.max(0.0);
        let (loaded, what) = match self.state {
            Pretensioning | Ramping | Supporting | Unloading => (true, "restarted"),
            Fault | EmergencyStop | FallArrested => (false, ""),
            Idle => (f > self.cfg.pretension_n + 1.0, "started"),
        };
        self.take_over(
            f,
            loaded,
            format!(
                "the control loop {what} while the cable carried {f:.1} N: holding it; \
             reset to resume the session"
            ),
        );
    }

    /// The setpoint jumps to `f` at rest (what the loop holds, so the patient feels nothing);
    /// a loaded cable is held there in Fault with `cause` until a reset.
    fn take_over(&mut self, f: f64, loaded: bool, cause: String) {
        self.shaper.reset_to(f);
        self.profile = None;
        if loaded {
            self.target_n = f;
            self.trip(cause);
        }
    }

    /// Feeds one control-loop sample (arrival time `now_s`).
    pub fn on_sample(&mut self, s: &Sample, now_s: f64) {
        use SessionState::*;
        let awaiting = s.flags & flags::AWAITING_SETPOINT != 0;
        if self.last_telemetry_s.is_none() && self.state == Idle {
            self.adopt(s);
        } else if awaiting && !self.awaiting_adopted {
            self.readopt(s);
        }
        self.awaiting_adopted = awaiting;
        if s.flags & flags::NO_PATIENT_WEIGHT != 0 {
            // The loop knows no patient: there is none to wait for.
            self.patient_from_loop_pending = false;
        }
        self.last_telemetry_s = Some(now_s);
        self.force_n = Some(s.force_n);
        self.harness_est_m = s.harness_est_m;
        self.below_standing_m = s.below_standing_m;
        self.loop_flags = s.flags;
        let fell = s.flags & flags::FALL != 0;
        let fresh = self.reset_sent_s.is_none_or(|t| now_s - t >= RESET_GRACE_S);
        if fell && fresh && self.state != EmergencyStop {
            if self.state != FallArrested {
                self.end_profile();
                self.shaper.freeze();
                self.falls_arrested += 1;
                let cause = format!(
                    "fall: the control loop caught the patient at {:.1} N and holds them (fall \
                     {} of this session); lower or, once they stand, resume",
                    s.force_n, self.falls_arrested
                );
                self.fault = Some(cause.clone());
                self.fall_cause = Some(cause.clone());
                self.go(FallArrested, cause, true);
            }
            // The loop's other flags of a fall (the sensor at its end, the force limit, a fast
            // change, the harness far from the model) are part of it: they do not replace the
            // cause the therapist sees. A fault of the sensor, its link or the drive is not: it
            // stops the motor, so a lowering under way stops where it is, and the therapist is
            // told (once; the state stays, the patient is held). SAFETY row 56.
            if let Some(stopped) = flags::stopping_arrest(s.flags) {
                if self.state == FallArrested {
                    self.trip(format!(
                        "control loop reports {stopped} while holding the fall: the motor is \
                         stopped and any lowering with it; the patient is held (reset: the fall \
                         stays held, then lower)"
                    ));
                }
            }
            return;
        }
        let loop_faults = s.flags & flags::DETECTED;
        if loop_faults == 0 {
            self.reset_sent_s = None;
        } else if self.reset_sent_s.is_some_and(|t| now_s - t < RESET_GRACE_S) {
            // Sent before the loop applied the reset: not a new fault (yet).
            return;
        }
        if loop_faults != 0 {
            self.trip(format!(
                "control loop reports {}",
                flags::names(loop_faults).join(", ")
            ));
            return;
        }
        let tracking = matches!(self.state, Pretensioning | Ramping | Supporting | Unloading)
            || self.profile.is_some();
        let err = (s.reference_n - s.force_n).abs();
        if tracking && err > self.cfg.max_tracking_error_n {
            let since = *self.error_since_s.get_or_insert(s.t_s);
            if s.t_s - since > self.cfg.max_tracking_error_s {
                self.trip(format!(
                    "tracking error {err:.1} N above max_tracking_error_n = {} N for more than \
                     max_tracking_error_s = {} s",
                    self.cfg.max_tracking_error_n, self.cfg.max_tracking_error_s
                ));
            }
        } else {
            self.error_since_s = None;
        }
        let (lo, hi) = (self.cfg.force_band_min_n, self.cfg.force_band_max_n);
        if s.force_n <= hi {
            // Back inside the band (or never out): a reset's glide is over.
            self.glide = None;
        }
        let glide = self
            .glide
            .filter(|g| self.state == Ramping && now_s <= g.until_s);
        let top = glide.map_or(hi, |g| g.top_n.max(hi));
        if matches!(self.state, Ramping | Supporting) && (s.force_n < lo || s.force_n > top) {
            let gliding = glide.map_or(String::new(), |g| {
                format!(
                    ", and above the {:.1} N the reset glides back from",
                    g.top_n - GLIDE_NOISE_N
                )
            });
            self.trip(format!(
                "force {:.1} N outside the allowed band [{lo}, {hi}] N (supervisor.force_band_*)\
                 {gliding}",
                s.force_n
            ));
        }
    }

    /// A supervisor that started while the loop carries someone (it adopted a loaded loop, so
    /// it is not Idle) and knows no patient takes the one the loop holds, the previous
    /// supervisor's entry: the patient in the harness is the same. Between sessions (Idle) the
    /// next patient must be entered anew.
    fn adopt_patient(&mut self, st: &LoopStats) {
        let (None, Some(m)) = (self.mass_kg, st.patient_mass_kg) else {
            return;
        };
        if self.state == SessionState::Idle || st.epoch != self.epoch {
            return;
        }
        self.mass_kg = Some(m);
        if let Some(l) = st.fall_limit_m {
            self.fall_limit_armed = l > 0.0;
            if l > 0.0 {
                self.fall_limit_m = l;
            }
        }
        self.transitions.push(Transition {
            from: self.state,
            to: self.state,
            why: format!(
                "patient {m} kg (fall limit {}) taken from the control loop, which carries them \
                 since before this supervisor started",
                st.fall_limit_m
                    .filter(|l| *l > 0.0)
                    .map_or("off".to_string(), |l| format!("{:.1} cm", l * 100.0))
            ),
            fault: false,
        });
    }

    /// Feeds loop statistics (arrival time `now_s`).
    pub fn on_stats(&mut self, st: &LoopStats, _now_s: f64) {
        self.controller = Some(st.controller);
        if st.epoch != 0 && st.epoch != self.epoch {
            self.foreign_stats += 1;
            if self.foreign_stats >= FOREIGN_EPOCH_REPORTS {
                let cause = format!(
                    "the control loop follows another supervisor (epoch {}, this one is {}): it \
                     ignores this supervisor's setpoints and resets",
                    st.epoch, self.epoch
                );
                let faulted = matches!(
                    self.state,
                    SessionState::Fault | SessionState::EmergencyStop
                );
                if !faulted {
                    self.trip(cause);
                } else if self.foreign_stats == FOREIGN_EPOCH_REPORTS {
                    // Already faulted (say, it started while the loop carried load): the
                    // cause the therapist sees is this one now.
                    self.fault = Some(cause.clone());
                    self.transitions.push(Transition {
                        from: self.state,
                        to: self.state,
                        why: cause,
                        fault: true,
                    });
                }
            }
        } else {
            self.foreign_stats = 0;
            self.adopt_patient(st);
            if st.epoch == self.epoch {
                // The loop has said whom it carries (maybe no one): a reset may resume.
                self.patient_from_loop_pending = false;
            }
        }
        // A new loop life (a restarted loop: its clock and its count start again) starts the
        // window again. Mixed with the last life's points, the baseline was the old life's:
        // its count minus the old one's read as a burst once the new clock passed the old one
        // (a false trip, the I/O-node soak), and as nothing before that (blind for as long as
        // the old life had run; SAFETY row 62).
        if self
            .overruns
            .back()
            .is_some_and(|&(t, n)| st.t_s < t || st.overruns < n)
        {
            self.overruns.clear();
        }
        // Keep the newest point at least a window old as the baseline, and everything after it.
        self.overruns.push_back((st.t_s, st.overruns));
        while self
            .overruns
            .get(1)
            .is_some_and(|(t, _)| *t <= st.t_s - OVERRUN_WINDOW_S)
        {
            self.overruns.pop_front();
        }
        if let Some(&(t0, n0)) = self.overruns.front() {
            let dt = st.t_s - t0;
            if dt >= OVERRUN_MIN_SPAN_S {
                let rate = st.overruns.saturating_sub(n0) as f64 / dt;
                if rate > self.cfg.max_overruns_per_s {
                    self.trip(format!(
                        "{OVERRUN_TRIP_PREFIX}: {rate:.0}/s over the last {dt:.0} s, above \
                         max_overruns_per_s = {}",
                        self.cfg.max_overruns_per_s
                    ));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::session::testkit::*;
    #[test]
    fn a_fall_is_held_lowered_and_resumed_only_once_the_patient_stands() {
        let mut m = reach(Supporting);
        let before = m.s.setpoint_n();
        m.s.drain_transitions();
        // A fall flagged together with other loop faults: the fall wins.
        m.s.on_sample(&arrested(m.t, 229.9, -0.07), m.t);
        assert_eq!(m.s.state(), FallArrested);
        let tr = m.s.drain_transitions();
        assert_eq!(
            (tr[0].from, tr[0].to, tr[0].fault),
            (Supporting, FallArrested, true)
        );
        assert!(tr[0].why.contains("fall"), "{tr:?}");
        // Frozen: the setpoint does not move while the loop holds.
        m.t += 1.0;
        assert_eq!(m.s.tick(m.t, 0.002), before);
        // Other monitors record, the state stays.
        m.s.tick(m.t + 10.0, 0.002);
        assert_eq!(m.s.state(), FallArrested);
        assert!(m.s.status().fault.expect("cause").contains("telemetry"));
        // Recorded once, not on every tick of the silence.
        m.s.drain_transitions();
        m.s.tick(m.t + 10.01, 0.002);
        m.s.tick(m.t + 10.02, 0.002);
        assert!(m.s.drain_transitions().is_empty());
        m.s.on_sample(&arrested(m.t, 229.9, -0.07), m.t);
        // Lowering: bounded, forwarded.
        let (r, e) = m.s.command(&SessionCommand::Lower(0.5), m.t);
        assert_eq!(
            r.expect_err("too fast").reason,
            bws_messages::Reason::LimitExceeded
        );
        assert_eq!(e, Effect::None);
        let (r, e) = m.s.command(&SessionCommand::Lower(0.05), m.t);
        assert!(r.is_ok());
        assert_eq!(e, Effect::Lower(0.05));
        // Resume: refused while hanging, or while not back at standing height.
        let e = m.cmd(SessionCommand::Resume).expect_err("hanging");
        assert!(e.message.contains("max_support_n"), "{e:?}");
        m.s.on_sample(&arrested(m.t, 150.0, -0.4), m.t);
        let e = m.cmd(SessionCommand::Resume).expect_err("low");
        assert!(e.message.contains("40 cm below"), "{e:?}");
        m.s.on_sample(&arrested(m.t, 150.0, -0.03), m.t);
        let (r, e) = m.s.command(&SessionCommand::Resume, m.t);
        assert!(r.is_ok(), "{r:?}");
        assert_eq!(e, Effect::Reset);
        assert_eq!(m.s.state(), Ramping);
        // From the measured force, back to the session's target.
        assert_eq!(m.s.setpoint_n(), 150.0);
        assert!(m.s.status().fault.is_none());
        // The loop's samples still flag the fall until the reset lands: not a new fall.
        m.s.on_sample(&arrested(m.t + 0.1, 150.0, -0.03), m.t + 0.1);
        assert_eq!(m.s.state(), Ramping);
        m.run(10.0);
        assert_eq!(m.s.state(), Supporting);
        assert_eq!(m.s.setpoint_n(), before);
    }

    #[test]
    fn a_link_or_drive_fault_while_a_fall_is_held_is_told_once_and_the_fall_stays() {
        // The I/O-node soak: lowering a caught patient, the link went stale and the node's
        // watchdog held the motor; the loop latched sensor_fault and hardware_fault, the
        // lowering stopped at 115.8 N, and the therapist saw "lowering" for a minute.
        let mut m = reach(FallArrested);
        m.s.drain_transitions();
        // The fall's own companions (the sensor at its end, the force limit) say nothing new.
        let own = Sample {
            flags: flags::FALL_HELD,
            ..arrested(m.t, 229.9, -0.07)
        };
        m.s.on_sample(&own, m.t);
        assert!(m.s.drain_transitions().is_empty());
        assert!(m.s.status().fault.unwrap_or_default().starts_with("fall:"));
        assert!(
            m.s.status().fault_is_fall,
            "only the fall: a console offers lower"
        );
        let stale = Sample {
            flags: flags::FALL | flags::SENSOR_FAULT | flags::HARDWARE_FAULT,
            ..arrested(m.t + 0.1, 115.8, -0.4)
        };
        for k in 0..50 {
            m.s.on_sample(&stale, m.t + 0.1 + 0.002 * k as f64);
        }
        assert_eq!(
            m.s.state(),
            FallArrested,
            "the patient is held, the fall stays"
        );
        let told = m.s.drain_transitions();
        assert_eq!(told.len(), 1, "{told:?}");
        assert!(told[0].fault);
        let fault = m.s.status().fault.unwrap_or_default();
        assert!(
            fault.contains("sensor_fault") && fault.contains("hardware_fault"),
            "{fault}"
        );
        assert!(fault.contains("lowering"), "{fault}");
        assert!(
            !m.s.status().fault_is_fall,
            "a fault on top of the fall: a console says reset first"
        );
    }

    #[test]
    fn a_fault_that_stopped_a_lowering_is_reset_with_the_fall_held_and_the_lowering_goes_on() {
        // Row 56's second half: after the link or drive fault the therapist resets, the loop
        // clears it but keeps the fall (the patient stays held where they are), and the
        // lowering can be commanded again. Before, reset was refused in fall_arrested ("there
        // is no fault to reset") and the only way down was estop, reset (force control) and
        // stop.
        let mut m = reach(FallArrested);
        m.s.drain_transitions();
        let rate = m.s.cfg.max_lower_rate_m_per_s / 2.0;
        let nothing = m.cmd(SessionCommand::Reset).expect_err("no fault to reset");
        assert!(
            nothing.message.contains("no fault stops its motor"),
            "{nothing:?}"
        );
        let stale = Sample {
            flags: flags::FALL | flags::SENSOR_FAULT | flags::HARDWARE_FAULT,
            ..arrested(m.t + 0.1, 115.8, -0.4)
        };
        m.t += 0.1;
        m.s.on_sample(&stale, m.t);
        let refused = m
            .cmd(SessionCommand::Lower(rate))
            .expect_err("motor stopped");
        assert!(
            refused.message.contains("reset first") && refused.message.contains("hardware_fault"),
            "{refused:?}"
        );
        let (r, e) = m.s.command(&SessionCommand::Reset, m.t);
        r.expect("reset keeping the fall");
        assert_eq!(e, Effect::ResetKeepingFall);
        assert_eq!(m.s.state(), FallArrested, "the fall stays held");
        assert!(m.s.status().fault.unwrap_or_default().starts_with("fall:"));
        assert!(m.s.status().fault_is_fall);
        // Samples sent before the loop applied it still carry the faults: not told again.
        m.s.drain_transitions();
        m.s.on_sample(&stale, m.t + 0.01);
        assert!(m.s.drain_transitions().is_empty());
        // The loop applied it: only the fall is latched.
        let held = Sample {
            flags: flags::FALL,
            ..arrested(m.t + RESET_GRACE_S + 0.01, 115.8, -0.4)
        };
        m.t += RESET_GRACE_S + 0.01;
        m.s.on_sample(&held, m.t);
        assert_eq!(m.s.state(), FallArrested);
        assert!(m.s.drain_transitions().is_empty());
        let (r, e) = m.s.command(&SessionCommand::Lower(rate), m.t);
        r.expect("lowering again");
        assert_eq!(e, Effect::Lower(rate));
        // A second fault is told again.
        m.s.on_sample(&stale, m.t + 0.1);
        assert_eq!(m.s.drain_transitions().len(), 2, "the lower, and the fault");
    }

    #[test]
    fn an_emergency_stop_overrides_a_held_fall_and_a_fall_in_fault_is_a_fall() {
        let mut m = reach(FallArrested);
        m.cmd(SessionCommand::EStop).expect("estop");
        assert_eq!(m.s.state(), EmergencyStop);
        m.s.on_sample(&arrested(m.t, 229.9, -0.07), m.t);
        assert_eq!(m.s.state(), EmergencyStop, "the e-stop stays");
        let mut m = reach(Fault);
        m.s.on_sample(&arrested(m.t, 229.9, -0.07), m.t + 1.0);
        assert_eq!(m.s.state(), FallArrested);
    }

    #[test]
    fn monitors_trip_and_hold_the_setpoint() {
        // Tracking error too large for too long.
        let mut m = reach(Supporting);
        let sp = m.s.setpoint_n();
        for k in 0..400 {
            let t = m.t + k as f64 * 0.002;
            m.s.tick(t, 0.002);
            m.s.on_sample(&sample(t, sp, sp - 40.0, 0), t);
        }
        assert_eq!(m.s.state(), Fault);
        assert!(m
            .s
            .status()
            .fault
            .expect("cause")
            .contains("max_tracking_error_n = 25 N"));
        assert_eq!(m.s.setpoint_n(), sp, "held, not released");
        // A short excursion does not trip.
        let mut m = reach(Supporting);
        for k in 0..100 {
            let t = m.t + k as f64 * 0.002;
            m.s.on_sample(&sample(t, sp, sp - 40.0, 0), t);
        }
        assert_eq!(m.s.state(), Supporting);
        // Force out of band.
        let mut m = reach(Supporting);
        m.s.on_sample(&sample(m.t, 100.0, 750.0, 0), m.t);
        assert_eq!(m.s.state(), Fault);
        // Telemetry silent.
        let mut m = reach(Supporting);
        let t = m.t;
        m.s.tick(t + 0.2, 0.002);
        assert_eq!(m.s.state(), Supporting);
        m.s.tick(t + 0.3, 0.002);
        assert_eq!(m.s.state(), Fault);
        assert!(m
            .s
            .status()
            .fault
            .expect("cause")
            .contains("telemetry silent"));
        // Idle too: losing the loop is a fault even between sessions.
        let mut m = reach(Idle);
        m.s.tick(m.t + 1.0, 0.002);
        assert_eq!(m.s.state(), Fault);
        // Overruns rising.
        let mut m = reach(Supporting);
        let mut st = stats(0);
        m.s.on_stats(&st, 1.0);
        st.t_s = 2.0;
        st.overruns = 10;
        m.s.on_stats(&st, 2.0);
        assert_eq!(m.s.state(), Supporting);
        st.t_s = 3.0;
        st.overruns = 500;
        m.s.on_stats(&st, 3.0);
        assert_eq!(m.s.state(), Fault);
        // Named as the overrun trip, which a client can tell from other faults.
        assert!(
            m.s.status().fault_is_overrun_trip(),
            "{:?}",
            m.s.status().fault
        );
        // Averaged over 5 s: a one-second burst after calm seconds does not trip, a sustained
        // rate above the limit does.
        let mut m = reach(Supporting);
        let mut n = 0;
        for t in 1..=6 {
            st.t_s = t as f64;
            n += if t == 6 { 200 } else { 5 };
            st.overruns = n;
            m.s.on_stats(&st, t as f64);
        }
        assert_eq!(m.s.state(), Supporting, "(200 + 4 * 5) / 5 s = 44/s");
        for t in 7..=12 {
            st.t_s = t as f64;
            n += 60;
            st.overruns = n;
            m.s.on_stats(&st, t as f64);
        }
        assert_eq!(m.s.state(), Fault, "60/s for 5 s");
        // Another fault is not the overrun trip.
        let mut m = reach(Idle);
        m.s.tick(m.t + 1.0, 0.002);
        assert_eq!(m.s.state(), Fault);
        assert!(!m.s.status().fault_is_overrun_trip());
    }

    #[test]
    fn the_overrun_window_starts_again_with_a_restarted_loop() {
        // SAFETY row 62 (the I/O-node soak, seed 1, 668 s): a loop killed at 88.6 s of its
        // clock with 50 overruns; its successor, at 89.6 s of its own, had 190 since its start
        // (about 2/s, its start-up among them). Against the old life's last point that read as
        // 140/s over 1 s, and the supervisor faulted a session nothing was wrong with (here, 129/s).
        let mut m = reach(Supporting);
        let mut st = stats(0);
        for t in 80..=88 {
            st.t_s = t as f64 + 0.6;
            st.overruns = 50;
            m.s.on_stats(&st, t as f64);
        }
        for t in 1..=89 {
            st.t_s = t as f64 + 0.6;
            st.overruns = 190 * t / 89;
            m.s.on_stats(&st, 100.0 + t as f64);
        }
        assert_eq!(m.s.state(), Supporting, "{:?}", m.s.status().fault);
        // The other half: a loop that ran long, then a successor whose count is below the old
        // one's. Its own burst of 60/s for 6 s trips the monitor as it would have in a first
        // life (before, the old baseline hid it until the new clock passed the old one).
        let mut m = reach(Supporting);
        for t in 1000..=1005 {
            st.t_s = t as f64;
            st.overruns = 3000;
            m.s.on_stats(&st, t as f64);
        }
        let mut n = 0;
        for t in 1..=12 {
            st.t_s = t as f64;
            n += if t > 6 { 60 } else { 1 };
            st.overruns = n;
            m.s.on_stats(&st, 2000.0 + t as f64);
        }
        assert_eq!(m.s.state(), Fault, "60/s for 6 s of the new life");
    }

    #[test]
    fn a_restarted_supervisor_adopts_the_held_force() {
        // First sample: the loop holds 150 N for a patient (the previous supervisor died).
        let mut s = Session::new(cfg(), "u", Some(75.0));
        assert!(!s.has_telemetry());
        s.on_sample(&sample(0.0, 150.0, 149.8, flags::SUPERVISOR_LOST), 0.0);
        assert!(s.has_telemetry());
        assert_eq!(s.state(), Fault);
        assert_eq!(s.setpoint_n(), 150.0);
        assert!(s.status().fault.unwrap_or_default().contains("150.0 N"));
        // Ticks do not move the held setpoint; a reset resumes supporting at it.
        for k in 0..100 {
            s.on_sample(&sample(0.002 * k as f64, 150.0, 150.0, 0), 0.002 * k as f64);
            assert_eq!(s.tick(0.002 * k as f64, 0.002), 150.0);
        }
        let (r, e) = s.command(&SessionCommand::Reset, 0.2);
        assert!(r.is_ok());
        assert_eq!(e, Effect::Reset);
        assert_eq!(s.state(), Supporting);
        assert_eq!(s.tick(0.202, 0.002), 150.0);
        // A restarted supervisor knows no patient: it takes the one the loaded loop holds
        // (the same patient hangs in the harness), and says so.
        let mut s = Session::new(cfg(), "u", None);
        s.on_sample(&sample(0.0, 150.0, 149.8, flags::SUPERVISOR_LOST), 0.0);
        s.drain_transitions();
        let mut st = stats(s.epoch());
        st.patient_mass_kg = Some(82.0);
        st.fall_limit_m = Some(0.09);
        s.on_stats(&st, 0.1);
        assert_eq!(s.status().patient_mass_kg, Some(82.0));
        assert_eq!(s.patient().expect("p").fall_limit_m, 0.09);
        assert!(s.drain_transitions()[0].why.contains("82 kg"));
        // Not another epoch's, and not between sessions.
        let mut s = Session::new(cfg(), "u", None);
        s.on_sample(&sample(0.0, 20.0, 20.1, 0), 0.0);
        s.on_stats(&stats(s.epoch()), 0.1);
        assert_eq!(
            s.status().patient_mass_kg,
            None,
            "idle: enter the next patient"
        );
        // A loop at rest is simply taken over: Idle, setpoint where the loop is.
        let mut s = Session::new(cfg(), "u", Some(75.0));
        s.on_sample(&sample(0.0, 20.0, 20.1, 0), 0.0);
        assert_eq!(s.state(), Idle);
        assert_eq!(s.setpoint_n(), 20.0);
        assert_eq!(s.tick(0.002, 0.002), 20.0);
    }

    #[test]
    fn a_restarted_supervisor_resumes_only_once_it_knows_the_patient_in_the_harness() {
        // The supervisor died during a session at 70 N (a 30 kg child: 60 % is 176.5 N); the
        // new one starts, holds the loop in fault, and the therapist resets at once. Before
        // the loop's statistics say who hangs there, a reset would resume a session with no
        // weight: every share-of-weight limit off (225 N could be set, 76 % of the child).
        let mut s = Session::new(cfg(), "u", None);
        s.on_sample(&sample(0.0, 70.0, 70.1, flags::SUPERVISOR_LOST), 0.0);
        assert_eq!(s.state(), Fault);
        let (r, e) = s.command(&SessionCommand::Reset, 0.5);
        let why = r.expect_err("not yet");
        assert_eq!(why.reason, bws_messages::Reason::NoPatient);
        assert!(
            why.message.contains("reset again in a second"),
            "{}",
            why.message
        );
        assert_eq!((e, s.state()), (Effect::None, Fault));
        // Another epoch's statistics (the loop still follows the dead supervisor) say nothing.
        s.on_stats(&stats(s.epoch() + 1), 0.6);
        assert!(s.command(&SessionCommand::Reset, 0.7).0.is_err());
        // Its own: the child is known again, and the reset resumes within their limits.
        let mut st = stats(s.epoch());
        st.patient_mass_kg = Some(30.0);
        s.on_stats(&st, 1.0);
        let (r, e) = s.command(&SessionCommand::Reset, 1.1);
        r.expect("reset");
        assert_eq!((e, s.state()), (Effect::Reset, Supporting));
        assert_eq!(s.status().patient_mass_kg, Some(30.0));
        let most = s.status().support_limit_n.expect("limit");
        assert!((most - 0.6 * 30.0 * 9.80665).abs() < 1e-9, "{most}");
        assert!(s
            .command(&SessionCommand::SetSupportN(225.0), 1.2)
            .0
            .is_err());
        // A loop that says in its samples that it knows no patient (a loop started under
        // load) does not hold the reset back.
        let mut s = Session::new(cfg(), "u", None);
        s.on_sample(
            &sample(
                0.0,
                70.0,
                70.1,
                flags::NO_PATIENT_WEIGHT | flags::AWAITING_SETPOINT,
            ),
            0.0,
        );
        assert_eq!(s.state(), Fault);
        assert!(s.command(&SessionCommand::Reset, 0.1).0.is_ok());
        // Nor statistics without a patient.
        let mut s = Session::new(cfg(), "u", None);
        s.on_sample(&sample(0.0, 70.0, 70.1, flags::SUPERVISOR_LOST), 0.0);
        let mut st = stats(s.epoch());
        st.patient_mass_kg = None;
        s.on_stats(&st, 1.0);
        assert!(s.command(&SessionCommand::Reset, 1.1).0.is_ok());
    }

    #[test]
    fn a_loop_that_restarts_is_held_at_its_measured_force() {
        let mut m = reach(Supporting); // 100 N
        let mut s = sample(m.t, 96.0, 96.0, flags::AWAITING_SETPOINT);
        s.state = LoopState::AwaitingSetpoint;
        m.s.on_sample(&s, m.t);
        assert_eq!(m.s.state(), Fault);
        assert_eq!(m.s.setpoint_n(), 96.0);
        assert!(m.s.status().fault.unwrap_or_default().contains("restarted"));
        // More samples of the same wait (on their way before the loop took the setpoint)
        // change nothing.
        let mut later = sample(m.t, 95.9, 95.9, flags::AWAITING_SETPOINT);
        later.state = LoopState::AwaitingSetpoint;
        m.s.on_sample(&later, m.t);
        assert_eq!(m.s.setpoint_n(), 96.0);
        // The force drifted while the loop was away: reset resumes from what it measures.
        m.s.on_sample(&sample(m.t, 96.0, 93.0, 0), m.t);
        let (r, e) = m.s.command(&SessionCommand::Reset, m.t);
        assert!(r.is_ok());
        assert_eq!(e, Effect::Reset);
        assert_eq!((m.s.state(), m.s.setpoint_n()), (Supporting, 93.0));
        assert_eq!(m.s.tick(m.t + 0.002, 0.002), 93.0);
    }

    #[test]
    fn a_loop_following_another_supervisor_is_a_fault() {
        let mut m = reach(Supporting);
        m.s.set_epoch(5);
        let mut st = stats(6);
        for k in 1..FOREIGN_EPOCH_REPORTS {
            st.t_s = k as f64;
            m.s.on_stats(&st, k as f64);
            assert_eq!(m.s.state(), Supporting);
        }
        st.epoch = 5; // back to this one: the count restarts
        m.s.on_stats(&st, 10.0);
        st.epoch = 6;
        for k in 0..FOREIGN_EPOCH_REPORTS {
            m.s.on_stats(&st, 11.0 + k as f64);
        }
        assert_eq!(m.s.state(), Fault);
        assert!(m.s.status().fault.unwrap_or_default().contains("epoch 6"));
    }

    #[test]
    fn samples_in_flight_during_a_reset_do_not_re_fault_but_a_persisting_fault_does() {
        let mut m = reach(Fault); // a sensor fault at 100 N
        let t = m.t;
        m.cmd(SessionCommand::Reset).expect("reset");
        assert_eq!(m.s.state(), Supporting);
        // A batch sent before the loop applied the reset still carries the flag.
        m.s.on_sample(&sample(t, 100.0, 100.0, flags::SENSOR_FAULT), t + 0.01);
        assert_eq!(m.s.state(), Supporting);
        // The loop applied it; a new fault afterwards trips at once.
        m.s.on_sample(&sample(t, 100.0, 100.0, 0), t + 0.02);
        m.s.on_sample(&sample(t, 100.0, 100.0, flags::SENSOR_STUCK), t + 0.03);
        assert_eq!(m.s.state(), Fault);
        // A fault the loop still flags after the grace time was not cleared: Fault again.
        let t = t + 1.0;
        m.s.on_sample(&sample(t, 100.0, 100.0, flags::SENSOR_STUCK), t);
        m.t = t;
        m.cmd(SessionCommand::Reset).expect("reset");
        m.s.on_sample(
            &sample(t, 100.0, 100.0, flags::SENSOR_STUCK),
            t + RESET_GRACE_S + 0.01,
        );
        assert_eq!(m.s.state(), Fault);
    }
}
