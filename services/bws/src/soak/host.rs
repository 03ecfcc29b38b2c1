//! The machine's own stalls, measured in the same run, as `cyclictest` measures a machine's
//! floor: on each CPU a probe thread (pinned, `SCHED_FIFO` [`PROBE_PRIORITY`], above every
//! thread of the unit) wakes every millisecond and keeps each wake-up later than [`STALL_MS`]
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

/// A probe's wake-up later than this is a stall, ms: the loop holds 0 V on a reading older than
/// `io.command_hold_ms` (5 ms).
pub const STALL_MS: f64 = 5.0;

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

/// A probe's wake-up at `woke_ns` for `deadline_ns`: a stall if later than [`STALL_MS`]
/// (times in soak ns; `steal_ms`: the CPU's steal over the collector's pass).
pub fn stall(cpu: usize, deadline_ns: u64, woke_ns: u64, steal_ms: f64) -> Option<HostStall> {
    let ms = woke_ns.saturating_sub(deadline_ns) as f64 / 1e6;
    (ms > STALL_MS).then_some(HostStall {
        cpu,
        from_s: deadline_ns as f64 / 1e9,
        to_s: woke_ns as f64 / 1e9,
        ms,
        steal_ms,
    })
}

/// The loop's link reported stale periods: in the statistics report that arrived at soak time
/// `at_s` (each report covers about the second before it), `stale_periods` of them, the longest
/// interval between two readings' arrivals `gap_ms`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LinkOutage {
    /// Soak time the report arrived, s.
    pub at_s: f64,
    /// Stale periods new in it.
    pub stale_periods: u64,
    /// Longest interval between readings in it, ms.
    pub gap_ms: f64,
}

/// How far before a report its outage may have begun, s: the report's own second, the
/// loop's publishing delay and the soak's reception of it.
const REPORT_SPAN_S: f64 = 2.5;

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

/// Whether every one of `outages` (at least one) lies where the machine stalled: within the
/// 2.5 s before its report, a span as long as its readings' gap that the CPUs' stalls cover
/// but for [`GAP_SLACK_MS`] (one CPU stalled 100 ms; or, as measured here under a busy host,
/// the two taken in turn for 10 ms each). `Ok`: the stalls in the span that explains each;
/// `Err` names the first outage nothing explains.
pub fn attribute(outages: &[LinkOutage], stalls: &[HostStall]) -> Result<Vec<HostStall>, String> {
    if outages.is_empty() {
        return Err("no stale period of the I/O link".into());
    }
    let mut why = Vec::new();
    for o in outages {
        let (lo, hi) = (o.at_s - REPORT_SPAN_S, o.at_s + 0.5);
        let near: Vec<HostStall> = stalls
            .iter()
            .filter(|s| s.to_s >= lo && s.from_s <= hi)
            .cloned()
            .collect();
        let gap_s = o.gap_ms / 1e3;
        // The best span starts where a stall does.
        let span = near
            .iter()
            .map(|s| (s.from_s, s.from_s + gap_s))
            .find(|(a, b)| covered_ms(&near, *a, *b) >= o.gap_ms - GAP_SLACK_MS);
        match span {
            Some((a, b)) => why.extend(near.into_iter().filter(|s| s.to_s > a && s.from_s < b)),
            None => {
                return Err(format!(
                    "{} stale periods (readings {:.0} ms apart) at {:.1} s with no stall of the \
                     machine as long measured within {REPORT_SPAN_S} s before",
                    o.stale_periods, o.gap_ms, o.at_s
                ))
            }
        }
    }
    Ok(why)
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
        let stall_ns = (STALL_MS * 1e6) as u64;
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
                let rel = |ns: u64| ns.saturating_sub(t0_ns);
                loop {
                    let stopping = s.load(Ordering::Relaxed);
                    if !stopping {
                        std::thread::sleep(COLLECT_EVERY);
                    }
                    // The steal since the last pass, then what the probes found in it.
                    let now = rt::steal_ns_per_cpu();
                    let found: Vec<HostStall> = std::iter::from_fn(|| late.pop())
                        .filter_map(|(cpu, deadline, woke)| {
                            let steal_ns = now
                                .get(cpu)
                                .copied()
                                .unwrap_or(0)
                                .saturating_sub(steal_at.get(cpu).copied().unwrap_or(0));
                            stall(cpu, rel(deadline), rel(woke), steal_ns as f64 / 1e6)
                        })
                        .collect();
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
            stall(1, 10_000 * ms, 10_004 * ms, 0.0),
            None,
            "4 ms: not a stall"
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
        // Whatever stalled in between is a stall: later than STALL_MS.
        assert!(out.lock().expect("lock").iter().all(|s| s.ms > STALL_MS));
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
        let at = |at_s, gap_ms| LinkOutage {
            at_s,
            stale_periods: 91,
            gap_ms,
        };
        let one = std::slice::from_ref(&stall);
        // Reported 0.4 s after the stall (the report's second, its publication): the machine's.
        assert_eq!(attribute(&[at(100.4, 101.0)], one), Ok(vec![stall.clone()]));
        // A gap longer than the stall (less the slack) is not explained by it.
        let e = attribute(&[at(100.4, 104.0)], one).expect_err("longer");
        assert!(
            e.contains("91 stale periods") && e.contains("104 ms"),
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
            at_s: 1453.9,
            stale_periods: 16,
            gap_ms,
        };
        assert_eq!(attribute(&[gap(29.0)], &turns).map(|v| v.len()), Ok(3));
        // With a 10 ms hole between the turns, no 29 ms span is covered.
        let holes = [
            on(1, 1453.70, 9.5),
            on(0, 1453.72, 10.0),
            on(1, 1453.74, 10.0),
        ];
        assert!(attribute(&[gap(29.0)], &holes).is_err());
        // Overlapping stalls count once.
        assert!(
            (covered_ms(&[on(0, 1.0, 10.0), on(1, 1.005, 10.0)], 0.0, 2.0) - 15.0).abs() < 1e-6
        );
    }
}
