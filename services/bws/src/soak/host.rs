//! The host's own stalls, measured in the same run: a thread beside the soak reads each CPU's
//! steal time (`/proc/stat`: time the hypervisor ran something else while the CPU had work)
//! every 10 ms and keeps every burst ([`HostStall`]: at least [`STALL_MS`] of steal on one
//! CPU, and at least half the time between two readings). On a virtual machine the hypervisor
//! may take a CPU for 100 ms at a time; a loop or an I/O node on it stops for that long, and the
//! loop then holds the cable (0 V) on a stale link, as it must. [`attribute`] tells such a link
//! outage from one of the software's own: an outage is the host's only when a measured stall
//! covers it, and the soak then checks the loop's answer and answers as a therapist would.

use serde::Serialize;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Steal on one CPU between two readings that makes a stall, ms: five periods of the loop's
/// link limit (`io.max_reading_age_ms`, 10 ms) and more than the host's steady share (under a
/// build, under 1 ms in 10 ms here).
pub const STALL_MS: f64 = 50.0;

/// How often the steal is read.
const EVERY: Duration = Duration::from_millis(10);

/// One burst of steal on one CPU.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HostStall {
    /// CPU number.
    pub cpu: usize,
    /// Soak time of the reading before and of the one that saw it, s: the stall lies inside.
    pub from_s: f64,
    /// See `from_s`.
    pub to_s: f64,
    /// Steal on that CPU between the two, ms.
    pub steal_ms: f64,
}

/// The stalls in one step of the readings: `before` and `now` are each CPU's steal, ns, read
/// at soak times `from_s` and `to_s`.
pub fn stalls_between(before: &[u64], now: &[u64], from_s: f64, to_s: f64) -> Vec<HostStall> {
    let wall_ms = (to_s - from_s) * 1e3;
    before
        .iter()
        .zip(now)
        .enumerate()
        .filter_map(|(cpu, (a, b))| {
            let steal_ms = b.saturating_sub(*a) as f64 / 1e6;
            (steal_ms >= STALL_MS && steal_ms >= 0.5 * wall_ms).then_some(HostStall {
                cpu,
                from_s,
                to_s,
                steal_ms,
            })
        })
        .collect()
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

/// Whether every one of `outages` (at least one) lies where a stall of `stalls` was measured:
/// the stall that covers each, or `Err` naming the first outage no stall explains.
pub fn attribute(outages: &[LinkOutage], stalls: &[HostStall]) -> Result<Vec<HostStall>, String> {
    if outages.is_empty() {
        return Err("no stale period of the I/O link".into());
    }
    outages
        .iter()
        .map(|o| {
            stalls
                .iter()
                .find(|s| s.to_s >= o.at_s - REPORT_SPAN_S && s.from_s <= o.at_s + 0.5)
                .cloned()
                .ok_or_else(|| {
                    format!(
                        "{} stale periods (readings {:.0} ms apart) at {:.1} s with no host stall \
                         measured within {REPORT_SPAN_S} s before",
                        o.stale_periods, o.gap_ms, o.at_s
                    )
                })
        })
        .collect()
}

/// The sampler: runs until dropped, keeping every stall in `out`.
pub struct Sampler {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Sampler {
    /// Starts reading every [`EVERY`], soak time from `t0`.
    pub fn spawn(t0: Instant, out: Arc<Mutex<Vec<HostStall>>>) -> std::io::Result<Sampler> {
        let stop = Arc::new(AtomicBool::new(false));
        let s = stop.clone();
        let thread = std::thread::Builder::new()
            .name("soak-steal".into())
            .spawn(move || {
                let mut before = bws_hardware::rt::steal_ns_per_cpu();
                let mut from_s = t0.elapsed().as_secs_f64();
                while !s.load(Ordering::Relaxed) {
                    std::thread::sleep(EVERY);
                    let now = bws_hardware::rt::steal_ns_per_cpu();
                    let to_s = t0.elapsed().as_secs_f64();
                    let found = stalls_between(&before, &now, from_s, to_s);
                    if !found.is_empty() {
                        if let Ok(mut g) = out.lock() {
                            g.extend(found);
                        }
                    }
                    (before, from_s) = (now, to_s);
                }
            })?;
        Ok(Sampler {
            stop,
            thread: Some(thread),
        })
    }
}

impl Drop for Sampler {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_burst_of_steal_on_one_cpu_is_a_stall_and_the_steady_share_is_not() {
        let ms = |v: u64| v * 1_000_000;
        // CPU 1 lost 100 ms of a 110 ms step (as measured here, 05:38 UTC): a stall; CPU 0 lost
        // 10 ms, the host's steady share under a build.
        let s = stalls_between(&[ms(500), ms(900)], &[ms(510), ms(1000)], 10.0, 10.11);
        assert_eq!(
            s,
            vec![HostStall {
                cpu: 1,
                from_s: 10.0,
                to_s: 10.11,
                steal_ms: 100.0
            }]
        );
        // 60 ms of steal over a 2 s step (the sampler itself kept waiting): a steady share, not
        // a stall.
        assert!(stalls_between(&[0], &[ms(60)], 0.0, 2.0).is_empty());
        // A CPU gone from the list (or a counter that went back) is nothing.
        assert!(stalls_between(&[ms(100), ms(5)], &[ms(90)], 0.0, 0.1).is_empty());
    }

    #[test]
    fn an_outage_is_the_hosts_only_where_a_stall_covers_it() {
        let stall = HostStall {
            cpu: 0,
            from_s: 99.9,
            to_s: 100.0,
            steal_ms: 100.0,
        };
        let at = |at_s| LinkOutage {
            at_s,
            stale_periods: 91,
            gap_ms: 101.0,
        };
        // Reported 0.4 s after the stall (the report's second, its publication): the host's.
        assert_eq!(
            attribute(&[at(100.4)], std::slice::from_ref(&stall)),
            Ok(vec![stall.clone()])
        );
        // Reported 3 s after it: the stall was over before the report's second began.
        let e = attribute(&[at(103.0)], std::slice::from_ref(&stall)).expect_err("too late");
        assert!(
            e.contains("91 stale periods") && e.contains("101 ms"),
            "{e}"
        );
        // Reported before the stall began: not it.
        assert!(attribute(&[at(99.0)], std::slice::from_ref(&stall)).is_err());
        // Two outages, one of them explained: not the host's.
        assert!(attribute(&[at(100.4), at(130.0)], std::slice::from_ref(&stall)).is_err());
        // No outage at all: nothing to attribute (the episode failed for another reason).
        assert!(attribute(&[], &[stall]).is_err());
    }
}
