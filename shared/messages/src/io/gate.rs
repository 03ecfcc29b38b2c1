//! The pure logic both ends of the link run on the frames: the node's [`CommandGate`] (hold
//! time, watchdog, clamp, the fresh-command rule) and the loop's [`LinkMonitor`] (reading
//! age, sequence gaps, its own session's watchdog).

use super::*;

/// `a` is after `b` in wrapping sequence arithmetic (RFC 1982 style).
pub fn seq_after(a: u32, b: u32) -> bool {
    (a.wrapping_sub(b) as i32) > 0
}

/// Why the node refused a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// Session 0 is never a loop's.
    NoSession,
    /// Not after the last applied command of the same session (a duplicate or a replay).
    Old,
    /// It answers a reading that is too old (a command delayed in the network).
    Stale,
    /// After a watchdog trip: it answers a reading sent before the trip, so the loop has not
    /// seen the node's held state yet.
    NotFresh,
}

/// The node's command watchdog and output stage, as firmware implements it: pure, the node's
/// time and reading sequence passed in.
#[derive(Debug, Clone)]
pub struct CommandGate {
    watchdog_us: u64,
    hold_us: u64,
    holding: bool,
    max_v: f32,
    max_answer_lag: u32,
    output_v: f32,
    clamped: bool,
    last: Option<(u32, u32)>,
    last_valid_us: Option<u64>,
    /// Reading seq at the trip; commands must answer this one or a later one.
    tripped_at: Option<u32>,
    /// Watchdog trips so far.
    pub trips: u64,
    /// Commands refused so far.
    pub refused: u64,
}

impl CommandGate {
    /// A gate with the watchdog (µs), the longest a command is driven without a fresher one
    /// (`hold_us`, at most the watchdog: then 0 V, no fault), the servo's range (±`max_v`)
    /// and the oldest reading a command may answer (`max_answer_lag` readings behind the
    /// newest sent).
    pub fn new(watchdog_us: u64, hold_us: u64, max_v: f32, max_answer_lag: u32) -> Self {
        CommandGate {
            watchdog_us,
            hold_us: hold_us.min(watchdog_us),
            holding: false,
            max_v,
            max_answer_lag,
            output_v: 0.0,
            clamped: false,
            last: None,
            last_valid_us: None,
            tripped_at: None,
            trips: 0,
            refused: 0,
        }
    }

    /// Offers a decoded command at node time `now_us`, when the newest reading sent has
    /// sequence `reading_seq`. Applied: the output is the command within the servo's range.
    pub fn offer(
        &mut self,
        c: &DriveCommand,
        now_us: u64,
        reading_seq: u32,
    ) -> Result<(), Refusal> {
        let r = self.check(c, reading_seq);
        if r.is_err() {
            self.refused += 1;
            return r;
        }
        self.last = Some((c.session, c.seq));
        self.last_valid_us = Some(now_us);
        self.tripped_at = None;
        self.holding = false;
        let v = c.command_v.clamp(-self.max_v, self.max_v);
        self.clamped = v != c.command_v;
        self.output_v = v;
        Ok(())
    }

    fn check(&self, c: &DriveCommand, reading_seq: u32) -> Result<(), Refusal> {
        if c.session == 0 {
            return Err(Refusal::NoSession);
        }
        if let Some((s, q)) = self.last {
            if s == c.session && !seq_after(c.seq, q) {
                return Err(Refusal::Old);
            }
        }
        let lag = reading_seq.wrapping_sub(c.answers);
        if (lag as i32) < 0 || lag > self.max_answer_lag {
            return Err(Refusal::Stale);
        }
        if let Some(t) = self.tripped_at {
            if seq_after(t, c.answers) {
                return Err(Refusal::NotFresh);
            }
        }
        Ok(())
    }

    /// Once per node period, before driving the output: no valid command within the hold
    /// time → 0 V; within the watchdog → the watchdog trips (`reading_seq` is the reading
    /// about to be sent). Returns the output to drive, V.
    pub fn tick(&mut self, now_us: u64, reading_seq: u32) -> f32 {
        if let Some(t) = self.last_valid_us {
            let silent = now_us.saturating_sub(t);
            if !self.holding && silent > self.hold_us {
                // A stale command is never driven on: a dead loop's last (noisy) command
                // would wind or pay the cable out for the whole watchdog.
                self.holding = true;
                self.output_v = 0.0;
                self.clamped = false;
            }
            if self.tripped_at.is_none() && silent > self.watchdog_us {
                self.tripped_at = Some(reading_seq);
                self.trips += 1;
                self.output_v = 0.0;
                self.clamped = false;
            }
        }
        self.output_v
    }

    /// The [`faults`] bits the gate sets.
    pub fn faults(&self) -> u16 {
        let mut f = 0;
        if self.tripped_at.is_some() {
            f |= faults::WATCHDOG;
        }
        if self.clamped {
            f |= faults::CLAMPED;
        }
        if self.holding && self.tripped_at.is_none() {
            f |= faults::HOLDING;
        }
        f
    }

    /// The last applied command's (session, seq).
    pub fn last_applied(&self) -> Option<(u32, u32)> {
        self.last
    }
}

/// What [`LinkMonitor::check`] says of the link this period.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkFault {
    /// No reading yet.
    NoReading,
    /// The newest reading is older than the limit.
    Stale,
    /// More than the allowed readings were missed between two received ones.
    Gap,
    /// The node's watchdog tripped while it was applying this loop's commands.
    Watchdog,
}

impl LinkFault {
    /// Every link fault.
    pub const ALL: [LinkFault; 4] = [
        LinkFault::NoReading,
        LinkFault::Stale,
        LinkFault::Gap,
        LinkFault::Watchdog,
    ];

    /// Its name in statistics and logs.
    pub fn name(self) -> &'static str {
        match self {
            LinkFault::NoReading => "no_reading",
            LinkFault::Stale => "stale",
            LinkFault::Gap => "gap",
            LinkFault::Watchdog => "watchdog",
        }
    }
}

/// The loop's view of the link: every reading received in order, with its arrival time.
#[derive(Debug, Clone)]
pub struct LinkMonitor {
    max_age_ns: u64,
    max_missed: u32,
    session: u32,
    latest: Option<(Reading, u64)>,
    gap: bool,
    /// Readings received in order.
    pub received: u64,
    /// Readings missed (sequence gaps), in total.
    pub missed: u64,
    /// Readings that were not after the previous one (duplicates, reordered), ignored.
    pub out_of_order: u64,
}

impl LinkMonitor {
    /// A monitor for the loop instance `session`.
    pub fn new(max_age_ns: u64, max_missed: u32, session: u32) -> Self {
        LinkMonitor {
            max_age_ns,
            max_missed,
            session,
            latest: None,
            gap: false,
            received: 0,
            missed: 0,
            out_of_order: 0,
        }
    }

    /// A reading that arrived at `arrival_ns` (the loop's clock).
    pub fn offer(&mut self, r: Reading, arrival_ns: u64) {
        if let Some((prev, _)) = &self.latest {
            if !seq_after(r.seq, prev.seq) {
                self.out_of_order += 1;
                return;
            }
            let missed = r.seq.wrapping_sub(prev.seq) - 1;
            self.missed += u64::from(missed);
            if missed > self.max_missed {
                self.gap = true;
            }
        }
        self.received += 1;
        self.latest = Some((r, arrival_ns));
    }

    /// The newest reading and its age at `now_ns`, or the fault that makes it unusable. A gap
    /// is reported once, in the period after it.
    pub fn check(&mut self, now_ns: u64) -> Result<(&Reading, u64), LinkFault> {
        let gap = std::mem::take(&mut self.gap);
        let Some((r, at)) = &self.latest else {
            return Err(LinkFault::NoReading);
        };
        let age = now_ns.saturating_sub(*at);
        if gap {
            return Err(LinkFault::Gap);
        }
        if age > self.max_age_ns {
            return Err(LinkFault::Stale);
        }
        if r.faults & faults::WATCHDOG != 0 && r.command_session == self.session {
            return Err(LinkFault::Watchdog);
        }
        Ok((r, age))
    }

    /// The newest reading received, if any.
    pub fn latest(&self) -> Option<&Reading> {
        self.latest.as_ref().map(|(r, _)| r)
    }
}
