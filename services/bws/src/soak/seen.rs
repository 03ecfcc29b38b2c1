//! What the soak's subscriptions saw: the supervisor's status and states, every sample (its
//! sequence gaps, the last 30 s kept for a failure report, the force error of each kind of
//! episode), and the loop's statistics (the I/O link's outages and the overruns, each report
//! that had new ones, for [`super::host`]'s attribution). Each message is folded in by a pure
//! method, so what is counted is tested without a bus.

use super::{host, report};
use bws_messages::{IoLinkStats, LoopState, LoopStats, Sample, SessionState, Status};
use std::collections::VecDeque;

/// Samples kept for a failure report (30 s at 1 kHz).
pub(super) const KEEP: usize = 30_000;

/// What the soak's subscriptions saw.
#[derive(Default)]
pub struct Seen {
    pub(super) status: Option<Status>,
    /// Statuses received (a check that must see the state after a moment waits on it).
    pub(super) statuses: u64,
    /// The supervisor's states in the order seen (each change once).
    pub(super) states: Vec<SessionState>,
    /// The newest samples, at most [`KEEP`].
    pub(super) last: VecDeque<Sample>,
    pub(super) samples: u64,
    /// Samples missing between those received (by sequence number).
    pub(super) seq_gaps: u64,
    next_seq: Option<u64>,
    pub(super) stats: Option<LoopStats>,
    /// The longest interval between two of the I/O node's readings the loop's reports told
    /// since the watcher last looked, µs (each report's own interval: none is missed).
    pub(super) io_arrival_gap_us: f64,
    /// The I/O link's stale periods in the last report (a restarted loop counts again), and
    /// every report that had new ones.
    io_stale: Option<u64>,
    pub(super) link_outages: Vec<host::LinkOutage>,
    /// The last of `link_outages`, when its report's longest gap is too short to have made
    /// its stale periods: the gap was still open at that report, and the next report's
    /// longest gap (the one that closed it) is the outage's.
    open_gap: Option<usize>,
    /// The stale periods the loop's first report counted (the link's whole life, from the
    /// loop's start-up), as an outage since the soak's start: not among `link_outages` (a
    /// loop that came up well has none), but the cause a unit that came up in a fault is
    /// judged on ([`super::Soak::reset_if_up_in_fault`]).
    pub(super) start_up_outage: Option<host::LinkOutage>,
    /// The loop's overruns in the last report (a restarted loop counts again), and every
    /// report that had new ones.
    overruns: Option<u64>,
    pub(super) loop_overruns: Vec<host::LoopOverruns>,
    /// Soak time the supervisor's status first named its overrun monitor's trip (the last
    /// such trip).
    pub(super) overrun_trip_s: Option<f64>,
    /// Statistics reports received.
    pub(super) stats_reports: u64,
    /// The episode running (its name), and the force error of each kind of episode.
    pub(super) phase: &'static str,
    pub(super) errors: std::collections::BTreeMap<&'static str, report::ForceError>,
}

impl Seen {
    /// A status at soak time `t_s`: a new state is appended; the time an overrun trip first
    /// shows is kept.
    pub(super) fn on_status(&mut self, st: Status, t_s: f64) {
        if self.states.last() != Some(&st.state) {
            self.states.push(st.state);
        }
        if st.fault_is_overrun_trip()
            && !self
                .status
                .as_ref()
                .is_some_and(Status::fault_is_overrun_trip)
        {
            self.overrun_trip_s = Some(t_s);
        }
        self.status = Some(st);
        self.statuses += 1;
    }

    /// A batch of samples: counted, gaps in their sequence numbers counted, kept (the newest
    /// [`KEEP`]), and each tracking sample's true force error added to the episode's.
    pub(super) fn on_batch(&mut self, samples: Vec<Sample>) {
        for s in samples {
            if let Some(n) = self.next_seq {
                if s.seq > n {
                    self.seq_gaps += s.seq - n;
                }
            }
            self.next_seq = Some(s.seq + 1);
            self.samples += 1;
            if self.last.len() == KEEP {
                self.last.pop_front();
            }
            if let (LoopState::Tracking, Some(f)) = (s.state, s.true_force_n) {
                let phase = self.phase;
                self.errors.entry(phase).or_default().add(f - s.reference_n);
            }
            self.last.push_back(s);
        }
    }

    /// The loop's statistics at soak time `t_s`.
    pub(super) fn on_stats(&mut self, st: LoopStats, t_s: f64) {
        let period_ms = if st.rate_hz > 0.0 {
            1e3 / st.rate_hz
        } else {
            1.0
        };
        self.count(st.overruns, st.io.as_ref(), t_s, period_ms);
        self.stats = Some(st);
    }

    /// The counters of a statistics report: new stale periods of the I/O link become a
    /// [`host::LinkOutage`], new overruns a [`host::LoopOverruns`] (none for a first report
    /// or a restarted loop's, [`new_since`]).
    ///
    /// A report's stale periods come from a reading gap still open when the report was made
    /// when its longest (closed) gap is shorter than `new + 1` periods of `period_ms` (a gap
    /// that made `new` stale periods is at least `io.max_reading_age_ms` plus those): that
    /// gap closes in the next report, whose longest gap the outage then takes (the I/O-node
    /// run of 2026-12-22, 04:05: 6 stale periods in a report whose longest gap was 1 ms, the
    /// 22 ms gap in the next).
    fn count(&mut self, overruns: u64, io: Option<&IoLinkStats>, t_s: f64, period_ms: f64) {
        if let Some(io) = io {
            self.io_arrival_gap_us = self.io_arrival_gap_us.max(io.arrival_gap_recent_max_us);
            if self.io_stale.is_none() && io.stale_periods > 0 {
                self.start_up_outage = Some(host::LinkOutage {
                    from_s: 0.0,
                    at_s: t_s,
                    stale_periods: io.stale_periods,
                    gap_ms: io.arrival_gap_max_us / 1e3,
                    node_ms: io.arrival_gap_max_node_us / 1e3,
                    path_ms: io.arrival_gap_max_path_us / 1e3,
                });
            }
            let (gap_ms, node_ms, path_ms) = (
                io.arrival_gap_recent_max_us / 1e3,
                io.arrival_gap_recent_node_us / 1e3,
                io.arrival_gap_recent_path_us / 1e3,
            );
            if let Some(o) = self
                .open_gap
                .take()
                .and_then(|i| self.link_outages.get_mut(i))
            {
                if gap_ms > o.gap_ms {
                    (o.gap_ms, o.node_ms, o.path_ms) = (gap_ms, node_ms, path_ms);
                }
            }
            let new = new_since(&mut self.io_stale, io.stale_periods);
            if new > 0 {
                self.link_outages.push(host::LinkOutage {
                    from_s: t_s - host::REPORT_SPAN_S,
                    at_s: t_s,
                    stale_periods: new,
                    gap_ms,
                    node_ms,
                    path_ms,
                });
                if gap_ms < (new + 1) as f64 * period_ms {
                    self.open_gap = Some(self.link_outages.len() - 1);
                }
            }
        }
        let new = new_since(&mut self.overruns, overruns);
        if new > 0 {
            self.loop_overruns.push(host::LoopOverruns {
                at_s: t_s,
                overruns: new,
            });
        }
        self.stats_reports += 1;
    }
}

/// What a loop's counter (`now`) gained since the last report (`last`, then set to `now`): 0
/// for the first report (its count may be the loop's start-up) and for a restarted loop's
/// (a count that went down; a stale link at its start is the kill's).
fn new_since(last: &mut Option<u64>, now: u64) -> u64 {
    let new = match *last {
        Some(before) if before <= now => now - before,
        _ => 0,
    };
    *last = Some(now);
    new
}

#[cfg(test)]
pub(in crate::soak) mod tests {
    use super::*;

    #[test]
    fn a_counter_counts_what_is_new_and_nothing_across_a_restart() {
        let mut last = None;
        assert_eq!(new_since(&mut last, 40), 0, "the first report: start-up");
        assert_eq!(new_since(&mut last, 45), 5);
        assert_eq!(new_since(&mut last, 45), 0);
        assert_eq!(new_since(&mut last, 3), 0, "a restarted loop counts again");
        assert_eq!(new_since(&mut last, 10), 7);
    }

    #[test]
    fn samples_are_counted_their_gaps_too_and_the_newest_kept() {
        let mut g = Seen {
            phase: "walk",
            ..Seen::default()
        };
        let batch = |seqs: std::ops::Range<u64>| {
            seqs.map(|i| Sample {
                true_force_n: Some(221.0),
                ..Sample::tracking(i, i as f64 * 1e-3, 220.0, 220.0)
            })
            .collect::<Vec<_>>()
        };
        g.on_batch(batch(0..10));
        g.on_batch(batch(13..20)); // 10, 11 and 12 lost
        assert_eq!((g.samples, g.seq_gaps), (17, 3));
        // Only the newest KEEP stay; the count goes on.
        g.on_batch(batch(20..(20 + KEEP as u64)));
        assert_eq!(g.last.len(), KEEP);
        assert_eq!(g.last.front().map(|s| s.seq), Some(20));
        assert_eq!(g.samples, 17 + KEEP as u64);
        // The error is the true force's (221 N), not the measured one's (220 N).
        let e = &g.errors["walk"];
        let mut want = report::ForceError::default();
        for _ in 0..g.samples {
            want.add(1.0);
        }
        assert_eq!(*e, want);
    }

    #[test]
    fn stale_periods_and_overruns_are_outages_once_and_not_across_a_restart() {
        let mut g = Seen::default();
        let io = |stale: u64, gap_us: f64| IoLinkStats {
            stale_periods: stale,
            arrival_gap_recent_max_us: gap_us,
            arrival_gap_max_us: gap_us.max(31_000.0),
            arrival_gap_recent_node_us: 1000.0,
            arrival_gap_recent_path_us: gap_us - 1000.0,
            arrival_gap_max_node_us: 2000.0,
            arrival_gap_max_path_us: gap_us.max(31_000.0) - 2000.0,
            ..IoLinkStats::default()
        };
        g.count(2, Some(&io(5, 1000.0)), 1.0, 1.0); // the loop's start-up
        g.count(2, Some(&io(5, 1000.0)), 2.0, 1.0);
        g.count(40, Some(&io(96, 101_000.0)), 3.0, 1.0);
        g.count(0, Some(&io(8, 12_000.0)), 4.0, 1.0); // a restarted loop: its start is the kill's
        g.count(1, Some(&io(8, 1000.0)), 5.0, 1.0);
        assert_eq!(g.stats_reports, 5);
        let outages: Vec<_> = g
            .link_outages
            .iter()
            .map(|o| (o.at_s, o.stale_periods, o.gap_ms, o.node_ms, o.path_ms))
            .collect();
        assert_eq!(
            outages,
            [(3.0, 91, 101.0, 1.0, 100.0)],
            "the recent gap, with its split"
        );
        assert_eq!(g.link_outages[0].from_s, 3.0 - host::REPORT_SPAN_S);
        // The first report's count is the link's life, kept apart: since the soak's start, with
        // the life's longest gap.
        let s = g.start_up_outage.as_ref().expect("start-up outage");
        assert_eq!(
            (
                s.from_s,
                s.at_s,
                s.stale_periods,
                s.gap_ms,
                s.node_ms,
                s.path_ms
            ),
            (0.0, 1.0, 5, 31.0, 2.0, 29.0)
        );
        let mut clean = Seen::default();
        clean.count(0, Some(&io(0, 1000.0)), 1.0, 1.0);
        clean.count(0, Some(&io(3, 9000.0)), 2.0, 1.0);
        assert_eq!(
            clean.start_up_outage, None,
            "a loop that came up well has none"
        );
        let overruns: Vec<_> = g
            .loop_overruns
            .iter()
            .map(|o| (o.at_s, o.overruns))
            .collect();
        assert_eq!(overruns, [(3.0, 38), (5.0, 1)]);
        assert_eq!(g.io_arrival_gap_us, 101_000.0, "the longest gap until read");
    }

    #[test]
    fn stale_periods_of_a_gap_still_open_at_their_report_take_the_gap_that_closes_it() {
        // The I/O-node run of 2026-12-22, 04:05: a 22 ms gap across two reports, 6 stale
        // periods in each; the first report's longest closed gap was 1 ms.
        let io = |stale: u64, gap_us: f64| IoLinkStats {
            stale_periods: stale,
            arrival_gap_recent_max_us: gap_us,
            arrival_gap_recent_node_us: 1000.0,
            arrival_gap_recent_path_us: gap_us - 1000.0,
            ..IoLinkStats::default()
        };
        let mut g = Seen::default();
        g.count(0, Some(&io(0, 1000.0)), 1.0, 1.0);
        g.count(0, Some(&io(6, 1000.0)), 2.0, 1.0);
        assert_eq!(g.link_outages[0].gap_ms, 1.0, "until the next report");
        g.count(0, Some(&io(12, 22_000.0)), 3.0, 1.0);
        g.count(0, Some(&io(12, 30_000.0)), 4.0, 1.0);
        let outages: Vec<_> = g
            .link_outages
            .iter()
            .map(|o| (o.at_s, o.stale_periods, o.gap_ms, o.path_ms))
            .collect();
        assert_eq!(
            outages,
            [(2.0, 6, 22.0, 21.0), (3.0, 6, 22.0, 21.0)],
            "the first takes the gap that closed it, once"
        );
        // A gap long enough for its stale periods keeps its own, and so does an open one
        // whose next report has a shorter gap.
        let mut g = Seen::default();
        g.count(0, Some(&io(0, 1000.0)), 1.0, 1.0);
        g.count(0, Some(&io(3, 14_000.0)), 2.0, 1.0);
        g.count(0, Some(&io(3, 30_000.0)), 3.0, 1.0);
        g.count(0, Some(&io(5, 2000.0)), 4.0, 1.0);
        g.count(0, Some(&io(5, 1000.0)), 5.0, 1.0);
        let gaps: Vec<f64> = g.link_outages.iter().map(|o| o.gap_ms).collect();
        assert_eq!(gaps, [14.0, 2.0]);
    }

    /// A supervisor's status in `state` (its wire name) holding 220 N, with `fault`.
    pub(in crate::soak) fn status(state: &str, fault: Option<&str>) -> Status {
        serde_json::from_value(serde_json::json!({
            "version": 1, "unit": "u", "state": state, "target_n": 220.0,
            "setpoint_n": 220.0, "force_n": 219.5, "rate_n_per_s": 50.0,
            "patient_mass_kg": 75.0, "fault": fault, "controller": null,
            "loop_flags": 0, "profile": null
        }))
        .expect("status")
    }

    #[test]
    fn states_are_kept_once_each_and_an_overrun_trip_at_its_first_status() {
        let mut g = Seen::default();
        let trip = "loop overruns rising: 140/s over the last 1 s";
        g.on_status(status("supporting", None), 1.0);
        g.on_status(status("supporting", None), 2.0);
        g.on_status(status("fault", Some(trip)), 3.0);
        g.on_status(status("fault", Some(trip)), 4.0);
        assert_eq!(g.overrun_trip_s, Some(3.0));
        g.on_status(status("idle", None), 5.0);
        g.on_status(status("fault", Some("sensor fault")), 6.0);
        assert_eq!(g.overrun_trip_s, Some(3.0), "another fault is not the trip");
        g.on_status(status("fault", Some(trip)), 7.0);
        assert_eq!(g.overrun_trip_s, Some(7.0), "the last trip");
        assert_eq!(
            g.states,
            [
                SessionState::Supporting,
                SessionState::Fault,
                SessionState::Idle,
                SessionState::Fault
            ]
        );
    }
}
