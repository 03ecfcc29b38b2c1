//! The machine's own stalls, measured in the same run, as `cyclictest` measures a machine's
//! floor: on each CPU a probe thread (pinned, `SCHED_FIFO` [`PROBE_PRIORITY`], above every
//! thread of the unit) wakes every millisecond and keeps each wake-up later than [`RECORD_MS`]
//! ([`HostStall`], with the CPU's steal time, `/proc/stat`, over the 100 ms around it: time
//! the hypervisor ran something else; a time-shared collector reads that and keeps the stalls,
//! so that a probe does no I/O, allocation or locking). A probe that cannot run for that long means the CPU
//! itself did not run: the hypervisor took it (this VM's takes a CPU for about 6 ms now and
//! then, and for about 100 ms now and again) or the kernel held it (not PREEMPT_RT). A loop or
//! an I/O node on that CPU stops for as long, and the loop then holds the cable (0 V) on a stale
//! link, as it must. [`attribute`] tells such a link outage from one of the software's own: an
//! outage is the machine's only when the CPUs' stalls cover a span as long as it; the soak then
//! checks the loop's answer and answers as a therapist would.

use serde::Serialize;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// A probe's wake-up later than this is a stall the report lists, ms: the loop holds 0 V on a
/// reading older than `io.command_hold_ms` (5 ms).
pub const STALL_MS: f64 = 5.0;

/// A probe's wake-up later than this is kept, ms: a missed deadline of the probe's own 1 ms
/// period. Stalls shorter than [`STALL_MS`] explain nothing alone, but the CPUs taken in turn
/// for 1-5 ms each leave a reading gap of 10 ms (as measured in minutes with over a second of
/// steal), and a loop misses a period in each (its overruns).
pub const RECORD_MS: f64 = 1.0;

/// The probes' priority: above the loop's thread (80) and everything of the unit's.
pub const PROBE_PRIORITY: i32 = 99;

/// How much shorter than the readings' gap a stall may be and still explain it, ms: the node's
/// period and the link's own time.
pub const GAP_SLACK_MS: f64 = 3.0;

/// A probe's period.
const PERIOD_NS: u64 = 1_000_000;

/// One stall of one CPU.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HostStall {
    /// CPU number.
    pub cpu: usize,
    /// Soak time of the probe's missed deadline, s.
    pub from_s: f64,
    /// Soak time it woke, s.
    pub to_s: f64,
    /// The wake-up's lateness, ms.
    pub ms: f64,
    /// The CPU's steal over the collector's pass (about 100 ms) that took it, ms: near `ms`,
    /// the hypervisor.
    pub steal_ms: f64,
}

/// A probe's wake-up at `woke_ns` for `deadline_ns`: a stall if later than [`RECORD_MS`]
/// (times in soak ns; `steal_ms`: the CPU's steal over the collector's pass).
pub fn stall(cpu: usize, deadline_ns: u64, woke_ns: u64, steal_ms: f64) -> Option<HostStall> {
    let ms = woke_ns.saturating_sub(deadline_ns) as f64 / 1e6;
    (ms > RECORD_MS).then_some(HostStall {
        cpu,
        from_s: deadline_ns as f64 / 1e9,
        to_s: woke_ns as f64 / 1e9,
        ms,
        steal_ms,
    })
}

/// The loop's link reported stale periods: in the statistics report that arrived at soak time
/// `at_s` (each report covers about the second before it: the outage began after `from_s`),
/// `stale_periods` of them, the longest interval between two readings' arrivals `gap_ms`, and
/// that interval's split (`node_ms`, `path_ms`: [`bws_messages::io::PathClock`]).
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct LinkOutage {
    /// The earliest soak time the outage may have begun, s: [`REPORT_SPAN_S`] before its
    /// report, or, for the loop's first report (which counts the link's whole life), the soak's
    /// start.
    pub from_s: f64,
    /// Soak time the report arrived, s.
    pub at_s: f64,
    /// Stale periods new in it.
    pub stale_periods: u64,
    /// Longest interval between readings in it, ms.
    pub gap_ms: f64,
    /// Of that interval: how far apart the node made the two readings, ms.
    pub node_ms: f64,
    /// Of that interval: how much longer than the path's fastest the later reading took on
    /// its way (the node's sender, Zenoh, the loop's receive thread), ms.
    pub path_ms: f64,
}

impl LinkOutage {
    /// "readings 11 ms apart: made 1.0 ms apart by the node, the later 10.1 ms slower than the
    /// path's fastest".
    pub fn gap_said(&self) -> String {
        format!(
            "readings {:.0} ms apart: made {:.1} ms apart by the node, the later {:.1} ms \
             slower than the path's fastest",
            self.gap_ms, self.node_ms, self.path_ms
        )
    }
}

/// How far before a report its outage may have begun, s: the report's own second, the
/// loop's publishing delay and the soak's reception of it.
pub const REPORT_SPAN_S: f64 = 2.5;

/// How long the CPUs' stalls among `stalls` cover of `[from_s, to_s]`, ms: the union over all
/// CPUs (while any CPU is stalled, the readings' path may be: the node, the link's threads and
/// the loop run on both, and the loop is pinned to one).
pub fn covered_ms(stalls: &[HostStall], from_s: f64, to_s: f64) -> f64 {
    let mut spans: Vec<(f64, f64)> = stalls
        .iter()
        .map(|s| (s.from_s.max(from_s), s.to_s.min(to_s)))
        .filter(|(a, b)| b > a)
        .collect();
    spans.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (mut total, mut end) = (0.0, f64::NEG_INFINITY);
    for (a, b) in spans {
        let a = a.max(end);
        if b > a {
            total += b - a;
            end = b;
        }
    }
    total * 1e3
}

/// Whether every one of `outages` (at least one) lies where the machine stalled: after its
/// `from_s` (the 2.5 s before its report) and before its report, a span as long as its readings' gap that the CPUs' stalls cover
/// but for [`GAP_SLACK_MS`] (one CPU stalled 100 ms; or, as measured here under a busy host,
/// the two taken in turn for 10 ms each). `Ok`: the stalls in the span that explains each;
/// `Err` names the first outage nothing explains.
pub fn attribute(outages: &[LinkOutage], stalls: &[HostStall]) -> Result<Vec<HostStall>, String> {
    if outages.is_empty() {
        return Err("no stale period of the I/O link".into());
    }
    let mut why = Vec::new();
    // A probe sees a stall from its next deadline on: one that began just after its last
    // wake-up began up to a period earlier than measured. Each stall counts from then (the
    // I/O-node hour of 2026-12-22 at 1950.1 s: readings over 12 ms apart under stalls of 5.0
    // and 7.1 ms of the two CPUs, 9.1 ms together as measured, 10.1 ms from a period before).
    let period_s = PERIOD_NS as f64 / 1e9;
    let began = |s: &HostStall| s.from_s - period_s;
    for o in outages {
        let (lo, hi) = (o.from_s, o.at_s + 0.5);
        let near: Vec<&HostStall> = stalls
            .iter()
            .filter(|s| s.to_s >= lo && began(s) <= hi)
            .collect();
        let spans: Vec<HostStall> = near
            .iter()
            .map(|s| HostStall {
                from_s: began(s),
                ..(*s).clone()
            })
            .collect();
        let gap_s = o.gap_ms / 1e3;
        // The best span starts where a stall does.
        let span = spans
            .iter()
            .map(|s| (s.from_s, s.from_s + gap_s))
            .find(|(a, b)| covered_ms(&spans, *a, *b) >= o.gap_ms - GAP_SLACK_MS);
        match span {
            Some((a, b)) => why.extend(
                near.into_iter()
                    .filter(|s| s.to_s > a && began(s) < b)
                    .cloned(),
            ),
            None => {
                return Err(format!(
                    "{} stale periods ({}) at {:.1} s with no stall of the machine as long \
                     measured within {:.1} s before",
                    o.stale_periods,
                    o.gap_said(),
                    o.at_s,
                    o.at_s - o.from_s
                ))
            }
        }
    }
    Ok(why)
}

/// The loop's statistics report that arrived at soak time `at_s` counted `overruns` new
/// missed periods (each report covers about the second before it).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LoopOverruns {
    /// Soak time the report arrived, s.
    pub at_s: f64,
    /// Missed periods new in it.
    pub overruns: u64,
}

/// The reports in this long a window before the trip was seen hold the overruns of the
/// supervisor's window ([`bws_messages::OVERRUN_WINDOW_S`]; a report covers the second before it), s.
pub const OVERRUN_WINDOW_S: f64 = 6.5;

/// Missed periods a window may hold beyond what the stalls explain: the loop's own late
/// steps (a step that ends past the next deadline) in a busy window.
pub const OVERRUN_SLACK: u64 = 10;

/// Whether the loop keeps time again after an overrun trip, at soak time `now_s`: the reports
/// of the last [`OVERRUN_WINDOW_S`] hold fewer missed periods than half of what trips the
/// supervisor (`limit_per_s` over its window). A reset before that trips
/// again at once: the supervisor's window still holds the stall's overruns (the simulated
/// hour, 2026-12-21, at 28 minutes: reset, "142/s over the last 5 s", 60 s in `fault`).
pub fn overruns_quiet(reports: &[LoopOverruns], now_s: f64, limit_per_s: f64) -> bool {
    let recent: u64 = reports
        .iter()
        .filter(|r| r.at_s > now_s - OVERRUN_WINDOW_S)
        .map(|r| r.overruns)
        .sum();
    (recent as f64) < limit_per_s * bws_messages::OVERRUN_WINDOW_S / 2.0
}

/// How long before an episode's start its link outages are looked at, s: a stale reading
/// that latched a sensor fault after the episode before had passed its checks is this one's
/// start (the I/O-node hour, 2026-12-21, at 26.5 minutes: "no stale period of the I/O link"
/// for the fault the next episode met).
pub const OUTAGE_LOOKBACK_S: f64 = 10.0;

/// Whether the loop's missed periods that tripped the supervisor's overrun monitor (seen at
/// soak time `trip_s`) were the machine's: the reports of the [`OVERRUN_WINDOW_S`] before it
/// hold no more missed periods of `period_ms` than the CPUs' stalls over that window (and the
/// [`REPORT_SPAN_S`] before it) cover, one more per stall (a stall that begins inside a period)
/// and [`OVERRUN_SLACK`]. A loop stalled `L` ms misses `L / period` deadlines, and it can stall
/// only where a CPU did. `Ok`: the stalls in the window; `Err` says what is left unexplained.
pub fn attribute_overruns(
    reports: &[LoopOverruns],
    stalls: &[HostStall],
    period_ms: f64,
    trip_s: f64,
) -> Result<Vec<HostStall>, String> {
    let from = trip_s - OVERRUN_WINDOW_S;
    let missed: u64 = reports
        .iter()
        .filter(|r| r.at_s >= from && r.at_s <= trip_s + 0.5)
        .map(|r| r.overruns)
        .sum();
    let (lo, hi) = (from - REPORT_SPAN_S, trip_s);
    let near: Vec<HostStall> = stalls
        .iter()
        .filter(|s| s.to_s > lo && s.from_s < hi)
        .cloned()
        .collect();
    let covered = covered_ms(&near, lo, hi);
    let explained = (covered / period_ms).floor() as u64 + near.len() as u64 + OVERRUN_SLACK;
    if missed == 0 {
        Err(format!(
            "no missed period reported in the {OVERRUN_WINDOW_S} s before {trip_s:.1} s"
        ))
    } else if missed > explained {
        Err(format!(
            "{missed} missed periods in the {OVERRUN_WINDOW_S} s before {trip_s:.1} s, and the \
             machine's {} stalls there cover {covered:.0} ms ({explained} periods with the slack)",
            near.len()
        ))
    } else {
        Ok(near)
    }
}

/// One pass of the collector: the probes' late wake-ups `late` (CPU, deadline, wake-up, in
/// monotonic ns), each CPU's steal (ns) at the previous pass and now, and the monotonic time
/// of the soak's start `t0_ns`; out: the stalls, in soak time, each with its CPU's steal over
/// the pass.
pub fn collect(
    late: impl IntoIterator<Item = (usize, u64, u64)>,
    steal_before: &[u64],
    steal_now: &[u64],
    t0_ns: u64,
) -> Vec<HostStall> {
    let rel = |ns: u64| ns.saturating_sub(t0_ns);
    late.into_iter()
        .filter_map(|(cpu, deadline, woke)| {
            let steal_ns = steal_now
                .get(cpu)
                .copied()
                .unwrap_or(0)
                .saturating_sub(steal_before.get(cpu).copied().unwrap_or(0));
            stall(cpu, rel(deadline), rel(woke), steal_ns as f64 / 1e6)
        })
        .collect()
}

/// Late wake-ups the probes may leave for the collector between two of its passes (100 ms):
/// a CPU late every period for longer than that loses the rest, which the collector counts.
const LATE_QUEUE: usize = 1024;

/// How often the collector reads the steal and takes the probes' late wake-ups.
const COLLECT_EVERY: std::time::Duration = std::time::Duration::from_millis(100);

/// The probes, one per CPU, and their collector: they run until dropped, keeping every stall in
/// `out`. A probe, at [`PROBE_PRIORITY`] above the unit's loop, only reads the clock and
/// pushes a late wake-up (CPU, deadline, wake-up) into a bounded lock-free queue; the
/// collector, time-shared, reads `/proc/stat`, makes the [`HostStall`]s and takes the lock.
pub struct Probes {
    stop: Arc<AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
    /// Set once the probes have stopped: the collector's last pass then takes all they left.
    stop_collector: Arc<AtomicBool>,
    collector: Option<std::thread::JoinHandle<()>>,
    /// What the system refused a probe (no root: not real-time, so no attribution is sound).
    pub refused: Vec<String>,
}

impl Probes {
    /// Starts a probe on each CPU and the collector, soak time from `t0`.
    pub fn spawn(t0: Instant, out: Arc<Mutex<Vec<HostStall>>>) -> std::io::Result<Probes> {
        use bws_hardware::rt;
        let stop = Arc::new(AtomicBool::new(false));
        let t0_ns = rt::monotonic_ns().saturating_sub(t0.elapsed().as_nanos() as u64);
        let cpus = rt::steal_ns_per_cpu().len().max(1);
        let late: Arc<crossbeam_queue::ArrayQueue<(usize, u64, u64)>> =
            Arc::new(crossbeam_queue::ArrayQueue::new(LATE_QUEUE));
        let stall_ns = (RECORD_MS * 1e6) as u64;
        let (tx, rx) = std::sync::mpsc::channel();
        let mut threads = Vec::new();
        for cpu in 0..cpus {
            let (s, late, tx) = (stop.clone(), late.clone(), tx.clone());
            threads.push(
                std::thread::Builder::new()
                    .name(format!("soak-probe-{cpu}"))
                    .spawn(move || {
                        let g = rt::apply_to_current_thread(PROBE_PRIORITY, Some(cpu), None);
                        let _ = tx.send(g.refused);
                        let mut deadline = rt::monotonic_ns() + PERIOD_NS;
                        while !s.load(Ordering::Relaxed) {
                            rt::sleep_until(deadline);
                            let woke = rt::monotonic_ns();
                            if woke.saturating_sub(deadline) > stall_ns {
                                // A full queue drops this one: the collector is behind.
                                let _ = late.push((cpu, deadline, woke));
                            }
                            deadline += PERIOD_NS;
                            if deadline < woke {
                                deadline = woke + PERIOD_NS;
                            }
                        }
                    })?,
            );
        }
        drop(tx);
        // Each probe says once what it was refused, then keeps running (and its sender).
        let refused = (0..cpus).filter_map(|_| rx.recv().ok()).flatten().collect();
        let stop_collector = Arc::new(AtomicBool::new(false));
        let s = stop_collector.clone();
        let collector = std::thread::Builder::new()
            .name("soak-stalls".into())
            .spawn(move || {
                let mut steal_at = rt::steal_ns_per_cpu();
                loop {
                    let stopping = s.load(Ordering::Relaxed);
                    if !stopping {
                        std::thread::sleep(COLLECT_EVERY);
                    }
                    // The steal since the last pass, then what the probes found in it.
                    let now = rt::steal_ns_per_cpu();
                    let found = collect(std::iter::from_fn(|| late.pop()), &steal_at, &now, t0_ns);
                    steal_at = now;
                    if !found.is_empty() {
                        if let Ok(mut g) = out.lock() {
                            g.extend(found);
                        }
                    }
                    if stopping {
                        return;
                    }
                }
            })?;
        Ok(Probes {
            stop,
            threads,
            stop_collector,
            collector: Some(collector),
            refused,
        })
    }
}

impl Drop for Probes {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
        // The probes have stopped: the collector takes what they left, then stops.
        self.stop_collector.store(true, Ordering::Relaxed);
        if let Some(c) = self.collector.take() {
            let _ = c.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_wake_up_later_than_the_hold_time_is_a_stall() {
        let ms = 1_000_000;
        assert_eq!(
            stall(1, 10_000 * ms, 10_001 * ms, 0.0),
            None,
            "1 ms: the probe's own period, not a stall"
        );
        assert!(
            stall(1, 10_000 * ms, 10_002 * ms, 0.0).is_some(),
            "2 ms: kept"
        );
        assert_eq!(
            stall(1, 10_000 * ms, 10_100 * ms, 100.0),
            Some(HostStall {
                cpu: 1,
                from_s: 10.0,
                to_s: 10.1,
                ms: 100.0,
                steal_ms: 100.0
            })
        );
        assert_eq!(stall(0, 5 * ms, 4 * ms, 0.0), None, "early: nothing");
    }

    #[test]
    fn probes_start_on_every_cpu_and_stop_when_dropped() {
        let out = Arc::new(Mutex::new(Vec::new()));
        let p = Probes::spawn(Instant::now(), out.clone()).expect("probes");
        assert_eq!(
            p.threads.len(),
            bws_hardware::rt::steal_ns_per_cpu().len().max(1)
        );
        // Without root or CAP_SYS_NICE the priority is refused, and said.
        for r in &p.refused {
            assert!(r.contains("refused"), "{r}");
        }
        drop(p);
        // Whatever stalled in between is a stall: later than RECORD_MS.
        assert!(out.lock().expect("lock").iter().all(|s| s.ms > RECORD_MS));
    }

    #[test]
    fn the_collector_makes_stalls_in_soak_time_with_their_cpus_steal() {
        let ms = 1_000_000u64;
        let t0 = 5_000 * ms;
        // CPU 1 woke 100 ms late at 10 s of soak time, CPU 0 0.5 ms late (its period's jitter).
        let late = [
            (1, t0 + 10_000 * ms, t0 + 10_100 * ms),
            (0, t0 + 10_000 * ms, t0 + 10_000 * ms + ms / 2),
            // A CPU the steal readings do not have: no steal known.
            (2, t0 + 10_000 * ms, t0 + 10_003 * ms),
        ];
        let got = collect(late, &[7 * ms, 40 * ms], &[9 * ms, 138 * ms], t0);
        assert_eq!(
            got,
            vec![
                HostStall {
                    cpu: 1,
                    from_s: 10.0,
                    to_s: 10.1,
                    ms: 100.0,
                    steal_ms: 98.0
                },
                HostStall {
                    cpu: 2,
                    from_s: 10.0,
                    to_s: 10.003,
                    ms: 3.0,
                    steal_ms: 0.0
                }
            ]
        );
        // Steal counters never run backwards; a reading that did (a CPU brought back) is 0.
        assert_eq!(
            collect(late, &[0, 50 * ms], &[0, 40 * ms], t0)[0].steal_ms,
            0.0
        );
    }

    #[test]
    fn an_outage_is_the_machines_only_where_a_stall_as_long_covers_it() {
        let stall = HostStall {
            cpu: 0,
            from_s: 99.9,
            to_s: 100.0,
            ms: 100.0,
            steal_ms: 100.0,
        };
        let at = |at_s: f64, gap_ms| LinkOutage {
            from_s: at_s - REPORT_SPAN_S,
            at_s,
            stale_periods: 91,
            gap_ms,
            node_ms: 1.0,
            path_ms: gap_ms - 1.0,
        };
        let one = std::slice::from_ref(&stall);
        // Reported 0.4 s after the stall (the report's second, its publication): the machine's.
        assert_eq!(attribute(&[at(100.4, 101.0)], one), Ok(vec![stall.clone()]));
        // A gap longer than the stall (from a probe period before its deadline: 101 ms),
        // less the slack, is not explained by it.
        assert!(attribute(&[at(100.4, 103.9)], one).is_ok());
        let e = attribute(&[at(100.4, 105.0)], one).expect_err("longer");
        assert!(
            e.contains("91 stale periods")
                && e.contains(
                    "readings 105 ms apart: made 1.0 ms apart by the node, the later \
                               104.0 ms slower than the path's fastest"
                ),
            "{e}"
        );
        // Reported 3 s after it: the stall was over before the report's second began.
        assert!(attribute(&[at(103.0, 101.0)], one).is_err());
        // Reported before the stall began: not it.
        assert!(attribute(&[at(99.0, 101.0)], one).is_err());
        // Two outages, one of them explained: not the machine's.
        assert!(attribute(&[at(100.4, 101.0), at(130.0, 17.0)], one).is_err());
        // No outage at all: nothing to attribute (the episode failed for another reason).
        assert!(attribute(&[], one).is_err());
        // The loop's first report counts the link's whole life: its outage may lie anywhere
        // since the soak's start (the probes run from before the unit's services), but not
        // before its `from_s`.
        let start_up = LinkOutage {
            from_s: 0.0,
            ..at(104.0, 101.0)
        };
        assert_eq!(
            attribute(std::slice::from_ref(&start_up), one),
            Ok(vec![stall.clone()])
        );
        let e = attribute(
            &[LinkOutage {
                from_s: 100.5,
                ..start_up
            }],
            one,
        )
        .expect_err("after the stall");
        assert!(e.contains("within 3.5 s before"), "{e}");
    }

    #[test]
    fn two_cpus_taken_in_turn_explain_a_gap_neither_does_alone() {
        let on = |cpu, from_s: f64, ms: f64| HostStall {
            cpu,
            from_s,
            to_s: from_s + ms / 1e3,
            ms,
            steal_ms: 10.0,
        };
        // As measured at 1453.75 s (I/O-node soak, seed 1, 06:54 UTC): CPU 1, CPU 0, CPU 1,
        // each about 10 ms, one after the other; the readings came 29 ms apart.
        let turns = [
            on(1, 1453.7554, 9.5),
            on(0, 1453.7650, 10.0),
            on(1, 1453.7749, 10.0),
        ];
        // 9.5 + 10 + 9.9 ms (the last overlaps the one before by 0.1 ms; 0.1 ms between the first two).
        assert!((covered_ms(&turns, 1453.7554, 1453.7849) - 29.4).abs() < 0.01);
        let gap = |gap_ms| LinkOutage {
            from_s: 1453.9 - REPORT_SPAN_S,
            at_s: 1453.9,
            stale_periods: 16,
            gap_ms,
            ..Default::default()
        };
        assert_eq!(attribute(&[gap(29.0)], &turns).map(|v| v.len()), Ok(3));
        // With a 10 ms hole between the turns, no 29 ms span is covered.
        let holes = [
            on(1, 1453.70, 9.5),
            on(0, 1453.72, 10.0),
            on(1, 1453.74, 10.0),
        ];
        assert!(attribute(&[gap(29.0)], &holes).is_err());
        // As measured at 1950.1 s (I/O-node hour, seed 1, 2026-12-22): readings "12 ms"
        // apart (the loop's 10 ms bound) under CPU 0 stalled 5.0 ms and CPU 1 7.1 ms,
        // overlapping: 9.1 ms together from the probes' deadlines, 10.1 ms from a period
        // before the first (each probe saw its stall only at its next deadline). The gap was
        // over 12.12 ms (9.12 ms did not cover it less the slack); 12.4 ms is not covered by
        // the stalls counted from their deadlines, and is from a period before.
        let both = [on(0, 1950.081752, 5.023484), on(1, 1950.083723, 7.147268)];
        assert!((covered_ms(&both, 1950.0, 1951.0) - 9.118).abs() < 0.01);
        let twelve = LinkOutage {
            from_s: 1950.5 - REPORT_SPAN_S,
            at_s: 1950.5,
            stale_periods: 1,
            gap_ms: 12.4,
            node_ms: 1.0,
            path_ms: 11.4,
        };
        assert_eq!(
            attribute(std::slice::from_ref(&twelve), &both),
            Ok(both.to_vec()),
            "the stalls as reported"
        );
        // Longer than that, less the slack: not the machine's.
        let fourteen = LinkOutage {
            gap_ms: 13.5,
            ..twelve
        };
        assert!(attribute(&[fourteen], &both).is_err());
        // Overlapping stalls count once.
        assert!(
            (covered_ms(&[on(0, 1.0, 10.0), on(1, 1.005, 10.0)], 0.0, 2.0) - 15.0).abs() < 1e-6
        );
    }

    #[test]
    fn the_loop_keeps_time_again_when_its_window_holds_few_overruns() {
        let r = |at_s: f64, overruns: u64| LoopOverruns { at_s, overruns };
        let reports = [r(100.0, 300), r(101.0, 400), r(104.0, 20), r(106.0, 5)];
        // 725 in the 6.5 s before 106.5: not quiet at 50/s (125 is half of 5 s' worth).
        assert!(!overruns_quiet(&reports, 106.5, 50.0));
        // At 108 the two big reports are out of the window: 25 left.
        assert!(overruns_quiet(&reports, 108.0, 50.0));
        // 120 in the window is quiet at 50/s, not at 40/s (100).
        assert!(overruns_quiet(&[r(10.0, 120)], 11.0, 50.0));
        assert!(!overruns_quiet(&[r(10.0, 120)], 11.0, 40.0));
        assert!(overruns_quiet(&[], 11.0, 50.0));
    }

    #[test]
    fn missed_periods_are_the_machines_only_as_far_as_its_stalls_cover_them() {
        let on = |from_s: f64, ms: f64| HostStall {
            cpu: 0,
            from_s,
            to_s: from_s + ms / 1e3,
            ms,
            steal_ms: ms,
        };
        // 30 stalls of 9.5 ms over the 5 s before the trip at 100 s: 285 ms stalled.
        let stalls: Vec<HostStall> = (0..30).map(|i| on(95.0 + 0.16 * i as f64, 9.5)).collect();
        let at = |at_s, overruns| LoopOverruns { at_s, overruns };
        let reports: Vec<LoopOverruns> = (0..6).map(|i| at(95.0 + i as f64, 50)).collect();
        // 300 missed 1 ms periods: 285 covered, 30 stalls begin inside a period, 10 slack.
        assert_eq!(
            attribute_overruns(&reports, &stalls, 1.0, 100.0).map(|v| v.len()),
            Ok(30)
        );
        // 400 missed: 75 more than the stalls explain.
        let more: Vec<LoopOverruns> = (0..8).map(|i| at(95.0 + 0.7 * i as f64, 50)).collect();
        let e = attribute_overruns(&more, &stalls, 1.0, 100.0).expect_err("too many");
        assert!(
            e.contains("400 missed periods") && e.contains("285 ms"),
            "{e}"
        );
        // The same stalls a minute earlier explain nothing now.
        let early: Vec<HostStall> = (0..30).map(|i| on(35.0 + 0.16 * i as f64, 9.5)).collect();
        assert!(attribute_overruns(&reports, &early, 1.0, 100.0).is_err());
        // Reports before the window are not this trip's; none at all: not the machine's.
        assert!(attribute_overruns(&[at(80.0, 300)], &stalls, 1.0, 100.0).is_err());
        // At 5 kHz the same stalls cover five times the periods.
        let fast: Vec<LoopOverruns> = (0..6).map(|i| at(95.0 + i as f64, 240)).collect();
        assert!(attribute_overruns(&fast, &stalls, 0.2, 100.0).is_ok());
    }
}
