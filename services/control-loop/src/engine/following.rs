//! Following one supervisor: heartbeats, setpoints, epochs, and the slew-limited reference.
//!
//! Setpoints and resets are followed from one supervisor epoch at a time (see
//! `bws_messages`); the epoch changes only through a heartbeat after the followed
//! supervisor's heartbeats stopped (`loop.heartbeat_timeout_ms`). A setpoint is applied only
//! if it is of the followed epoch, newer than the last one by at most
//! [`MAX_SEQ_STEP`], finite, non-negative and at most `limits.max_setpoint_n`; the others
//! are ignored and counted. Until the first applied setpoint the loop awaits (0 V, the winch
//! holds) with the measured force as its reference; the reference the controller tracks moves
//! toward the applied setpoint at most at `limits.max_setpoint_rate_n_per_s`, so any jump
//! becomes a ramp. If the heartbeat is older than the timeout the loop keeps tracking the
//! last applied setpoint (it does not drop the patient) and raises `SUPERVISOR_LOST`.
//! SAFETY.md's rows on foreign setpoints, reused ids, huge sequence numbers, a lost or
//! restarted supervisor and setpoint jumps are implemented here.

use bws_messages::{flags, Setpoint, MAX_SEQ_STEP};

/// What an offered setpoint did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Offer {
    /// Not applied (foreign, stale, out of limits, or nothing measured yet).
    Ignored,
    /// Applied as the new target.
    Applied,
    /// The first applied setpoint: applied, and the loop takes over at the measured force.
    TakeOver,
}

/// The supervisor the loop follows and what it asked for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Following {
    /// The last applied setpoint, N.
    pub target_n: f64,
    /// The slew-limited reference the controller tracks, N.
    pub reference_n: f64,
    /// No setpoint applied yet: the loop holds.
    pub awaiting: bool,
    epoch: Option<u64>,
    last_heartbeat_s: Option<f64>,
    last_seq: Option<u64>,
    /// Setpoints applied.
    pub accepted: u64,
    /// Setpoints ignored (stale, duplicate, out of order, out of limits, foreign).
    pub ignored: u64,
    /// Setpoints, heartbeats, resets and lower commands of an epoch the loop does not follow.
    pub foreign: u64,
    /// Flags for the next sample (a setpoint out of limits).
    pending: u32,
}

impl Default for Following {
    fn default() -> Self {
        Following {
            target_n: 0.0,
            reference_n: 0.0,
            awaiting: true,
            epoch: None,
            last_heartbeat_s: None,
            last_seq: None,
            accepted: 0,
            ignored: 0,
            foreign: 0,
            pending: 0,
        }
    }
}

impl Following {
    /// The supervisor epoch followed, if any.
    pub fn epoch(&self) -> Option<u64> {
        self.epoch
    }

    /// Whether the followed supervisor's heartbeat is older than `timeout_s` at `t_s` (or
    /// there never was one).
    pub fn supervisor_lost(&self, t_s: f64, timeout_s: f64) -> bool {
        self.last_heartbeat_s.is_none_or(|h| t_s - h > timeout_s)
    }

    /// Whether a message of `epoch` is the followed supervisor's; one that is not is counted
    /// as foreign.
    pub fn follows(&mut self, epoch: u64) -> bool {
        if self.epoch == Some(epoch) {
            true
        } else {
            self.foreign += 1;
            false
        }
    }

    /// A supervisor heartbeat of `epoch` at loop time `t_s`. A heartbeat of another epoch
    /// takes the loop over only when the followed epoch's heartbeats have stopped (older than
    /// `timeout_s`); returns whether it was followed.
    pub fn offer_heartbeat(&mut self, epoch: u64, t_s: f64, timeout_s: f64) -> bool {
        if epoch == 0 {
            self.foreign += 1;
            return false;
        }
        match self.epoch {
            Some(e) if e == epoch => {}
            Some(_) if !self.supervisor_lost(t_s, timeout_s) => {
                self.foreign += 1;
                return false;
            }
            _ => {
                // No supervisor yet, or the followed one is silent: this one takes over.
                self.epoch = Some(epoch);
                self.last_seq = None;
            }
        }
        self.last_heartbeat_s = Some(t_s);
        true
    }

    /// Offers a setpoint against `max_setpoint_n`; `measured` says whether the loop has a
    /// reading to take over at (without one, the first setpoint waits for the next).
    pub fn offer_setpoint(&mut self, sp: Setpoint, max_setpoint_n: f64, measured: bool) -> Offer {
        if self.epoch != Some(sp.epoch) {
            self.foreign += 1;
            self.ignored += 1;
            return Offer::Ignored;
        }
        let fresh = self
            .last_seq
            .is_none_or(|l| sp.seq > l && sp.seq - l <= MAX_SEQ_STEP);
        let in_limits = sp.force_n.is_finite() && sp.force_n >= 0.0 && sp.force_n <= max_setpoint_n;
        if !fresh || (self.awaiting && !measured) {
            // Stale, or nothing measured yet to take over at (the next one will do).
            self.ignored += 1;
            return Offer::Ignored;
        }
        // The sequence number is consumed either way: a later setpoint must be newer.
        self.last_seq = Some(sp.seq);
        if !in_limits {
            self.ignored += 1;
            self.pending |= flags::SETPOINT_REJECTED;
            return Offer::Ignored;
        }
        let took_over = std::mem::replace(&mut self.awaiting, false);
        self.target_n = sp.force_n;
        self.accepted += 1;
        if took_over {
            Offer::TakeOver
        } else {
            Offer::Applied
        }
    }

    /// The flags raised since the last sample (taken: the next sample starts clean).
    pub fn take_pending(&mut self) -> u32 {
        std::mem::take(&mut self.pending)
    }

    /// One period of the reference at force `force_n`: while awaiting it shows what the cable
    /// carries; else it moves toward the target by at most `step_n`.
    pub fn advance(&mut self, force_n: f64, step_n: f64) {
        if self.awaiting {
            self.reference_n = force_n;
            self.target_n = force_n;
        } else {
            self.reference_n += (self.target_n - self.reference_n).clamp(-step_n, step_n);
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::engine::testkit::*;
    use crate::engine::*;
    #[test]
    fn setpoint_filter_counts_stale_duplicate_out_of_limit_and_foreign() {
        let mut e = engine(vec![0.0]);
        assert!(e.offer_setpoint(sp(1, 50.0)));
        assert!(!e.offer_setpoint(sp(1, 60.0))); // duplicate
        assert!(!e.offer_setpoint(sp(0, 70.0))); // out of order
        assert!(!e.offer_setpoint(sp(2, 5000.0))); // above max_setpoint_n
        assert!(!e.offer_setpoint(sp(3, f64::NAN)));
        assert!(!e.offer_setpoint(sp(4, -1.0)));
        assert!(e.offer_setpoint(sp(5, 80.0)));
        let mut other = sp(6, 0.0);
        other.epoch = EPOCH + 1;
        assert!(!e.offer_setpoint(other)); // another supervisor's
        assert_eq!(
            (e.follow.accepted, e.follow.ignored, e.follow.foreign),
            (2, 6, 1)
        );
        assert_eq!(e.target_n(), 80.0);
        let s = e.tick(0.0, false);
        assert_ne!(s.flags & flags::SETPOINT_REJECTED, 0);
        let s = e.tick(DT, false);
        assert_eq!(s.flags & flags::SETPOINT_REJECTED, 0);
    }

    #[test]
    fn no_takeover_before_the_first_reading() {
        let mut e = LoopEngine::new(
            script(vec![150.0]),
            controller(),
            ControllerKind::TwoDof,
            config(limits()),
        );
        e.offer_heartbeat(EPOCH, 0.0);
        e.set_patient(PATIENT).expect("patient");
        // Nothing measured yet: there is no force to take over at.
        assert!(!e.offer_setpoint(sp(1, 150.0)));
        let s = e.tick(0.0, false);
        assert_eq!(s.state, LoopState::AwaitingSetpoint);
        assert!(e.offer_setpoint(sp(2, 150.0)));
        let s = e.tick(DT, false);
        assert_eq!(s.reference_n, 150.0);
        assert!(s.command_v.abs() < 1e-9);
    }

    #[test]
    fn a_huge_sequence_number_locks_nobody_out() {
        let mut e = engine(vec![0.0]);
        assert!(e.offer_setpoint(sp(1_000, 50.0)));
        // Same epoch (peer mode has no authentication), seq = u64::MAX, 0 N: ignored.
        assert!(!e.offer_setpoint(sp(u64::MAX, 0.0)));
        assert_eq!(e.target_n(), 50.0);
        // and the supervisor's next setpoint still goes through
        assert!(e.offer_setpoint(sp(1_001, 60.0)));
        assert!(e.offer_setpoint(sp(1_001 + MAX_SEQ_STEP, 61.0)));
        assert!(!e.offer_setpoint(sp(1_002 + 2 * MAX_SEQ_STEP, 62.0)));
        assert_eq!(e.target_n(), 61.0);
    }

    #[test]
    fn before_the_first_setpoint_the_motor_holds_and_the_reference_is_the_force() {
        let mut e = engine(vec![200.0]);
        let mut t = 0.0;
        for s in run(&mut e, &mut t, 50) {
            assert_eq!(s.command_v, 0.0);
            assert_eq!(s.state, LoopState::AwaitingSetpoint);
            assert_ne!(s.flags & flags::AWAITING_SETPOINT, 0);
            assert_eq!(s.reference_n, 200.0);
        }
        // The first setpoint takes over bumplessly at the measured force.
        assert!(e.offer_setpoint(sp(1, 200.0)));
        for s in run(&mut e, &mut t, 500) {
            assert_eq!(s.state, LoopState::Tracking);
            assert_eq!(s.flags & flags::AWAITING_SETPOINT, 0);
            assert!(s.command_v.abs() < 1e-6, "kick {} V", s.command_v);
        }
        assert!(e.hardware().commands.iter().all(|u| u.abs() < 1e-6));
    }

    #[test]
    fn a_setpoint_jump_becomes_a_ramp_at_the_loop_slew_limit() {
        let lim = limits();
        let mut e = engine(vec![100.0]);
        e.offer_setpoint(sp(1, 100.0));
        let mut t = 0.0;
        run(&mut e, &mut t, 1);
        e.offer_setpoint(sp(2, 0.0)); // a foreign-looking drop to nothing, same epoch
        let step = lim.max_setpoint_rate_n_per_s * DT;
        let mut prev = 100.0;
        for s in run(&mut e, &mut t, 100) {
            assert!(
                (prev - s.reference_n) <= step + 1e-9,
                "{prev} -> {}",
                s.reference_n
            );
            prev = s.reference_n;
        }
        assert!((prev - (100.0 - 100.0 * step)).abs() < 1e-6, "{prev}");
    }

    #[test]
    fn a_new_supervisor_takes_over_only_after_the_old_one_stops() {
        let mut e = engine(vec![50.0]);
        let mut t = 0.0;
        e.offer_setpoint(sp(1, 50.0));
        run(&mut e, &mut t, 10);
        // A second epoch while the first one beats: ignored, and so are its setpoints/resets.
        assert!(!e.offer_heartbeat(EPOCH + 1, t));
        let mut rogue = sp(1, 0.0);
        rogue.epoch = EPOCH + 1;
        assert!(!e.offer_setpoint(rogue));
        e.estop(); // anyone's emergency stop holds the cable
        assert!(!e.reset_faults(EPOCH + 1)); // but only the followed supervisor resets it
        let s = e.tick(t + DT, false);
        assert_ne!(s.flags & flags::ESTOP, 0);
        assert!(e.reset_faults(EPOCH));
        assert_eq!(e.epoch(), Some(EPOCH));
        // The first supervisor falls silent for longer than the timeout: the next takes over
        // with sequence numbers of its own.
        let later = t + 0.3;
        assert!(e.offer_heartbeat(EPOCH + 1, later));
        assert_eq!(e.epoch(), Some(EPOCH + 1));
        assert!(e.offer_setpoint(rogue));
        assert!(!e.offer_setpoint(sp(2, 10.0)));
    }

    #[test]
    fn reset_is_bumpless_at_the_measured_force() {
        // Held at 100 N by the supervisor, a fault latches, the force drifts to 130 N while the
        // motor is stopped; after the reset the loop tracks 130 N without a kick.
        let mut readings = vec![100.0; 100];
        readings.extend(vec![130.0; 2000]);
        let mut lim = limits();
        lim.max_force_rate_n_per_s = 1e6; // the scripted 30 N step is not what is tested here
        let mut e = engine_with(readings, lim);
        e.offer_setpoint(sp(1, 100.0));
        let mut t = 0.0;
        run(&mut e, &mut t, 50);
        e.estop();
        run(&mut e, &mut t, 100);
        assert!(e.reset_faults(EPOCH));
        assert_eq!(e.target_n(), 130.0);
        for s in run(&mut e, &mut t, 500) {
            assert_eq!(s.reference_n, 130.0);
            assert!(s.command_v.abs() < 1e-6, "kick {} V", s.command_v);
        }
    }

    #[test]
    fn holds_the_setpoint_when_the_supervisor_is_lost() {
        let mut e = engine(vec![100.0]);
        e.offer_setpoint(sp(1, 120.0));
        let s = e.tick(0.1, false);
        assert_eq!(s.state, LoopState::Tracking, "{:?}", flags::names(s.flags));
        assert_eq!(s.flags & flags::SUPERVISOR_LOST, 0);
        let s = e.tick(0.3, false);
        assert_eq!(s.state, LoopState::Holding);
        assert_ne!(s.flags & flags::SUPERVISOR_LOST, 0);
        assert!(s.command_v > 0.0, "still pulling toward the held setpoint");
    }
}
