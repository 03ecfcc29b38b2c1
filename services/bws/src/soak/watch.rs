//! The soak's watcher: a task beside the schedule that every second reads the loop's
//! statistics, every 10 s the memory and open files of every process of the stack, and closes
//! each minute's timing figures (lateness, late periods, dropped samples, the supervisor's
//! reply times). It runs on its own clock, so a long episode (a 40 s walk) does not hide what
//! happened during it; a restarted process is a new life of its name.

use super::Seen;
use crate::fleet::status::AbortOnDrop;
use bws_control::metrics::quantile;
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Memory and files of one process at one time.
#[derive(Debug, Clone, Serialize)]
pub struct MemPoint {
    /// Service name.
    pub name: String,
    /// Its process id (a restart: a new one).
    pub pid: u32,
    /// Soak time, s.
    pub t_s: f64,
    /// Resident set, bytes.
    pub rss_bytes: u64,
    /// Open file descriptors.
    pub fds: u64,
}

/// One minute's figures.
#[derive(Debug, Default, Clone, Serialize)]
pub struct Minute {
    /// Minute of the soak, from 0.
    pub minute: u64,
    /// Largest of the loop's per-second lateness p99 in this minute, µs.
    pub lateness_p99_max_us: f64,
    /// Median of the loop's per-second lateness p50, µs.
    pub lateness_p50_us: f64,
    /// Late periods (overruns) in this minute.
    pub late_periods: u64,
    /// Samples the loop's publisher dropped in this minute.
    pub dropped_samples: u64,
    /// I/O node link only: periods without a usable reading (none, or older than
    /// `io.max_reading_age_ms`) and sequence gaps beyond `io.max_missed`, in this minute.
    pub io_stale_periods: u64,
    /// See `io_stale_periods`.
    pub io_gaps: u64,
    /// I/O node link only: the longest interval between two readings' arrivals at the loop,
    /// ms (about one node period when well; a stall shows here even when nothing is lost).
    pub io_arrival_gap_max_ms: f64,
    /// Commands answered in this minute...
    pub replies: usize,
    /// ...their reply time's p99, ms...
    pub reply_p99_ms: f64,
    /// ...and the slowest, ms.
    pub reply_max_ms: f64,
    /// Time the hypervisor ran something else while this machine's CPUs had work, summed over
    /// the CPUs, ms (`steal` in `/proc/stat`): the host's share in a minute's lateness.
    pub steal_ms: f64,
}

/// What the watcher saw.
#[derive(Debug, Default)]
pub struct Watched {
    /// Every 10 s, every process.
    pub memory: Vec<MemPoint>,
    /// Closed minutes.
    pub minutes: Vec<Minute>,
    current: Minute,
    p50s: Vec<f64>,
    /// The counters of the last report read.
    last: Option<Counters>,
    /// The machine's steal time at the last tick, ns (all CPUs).
    steal_ns: Option<u64>,
}

/// A loop report's counters since the loop's start.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Counters {
    /// Periods run.
    pub periods: u64,
    /// Late periods.
    pub overruns: u64,
    /// Samples dropped by the publisher.
    pub dropped: u64,
    /// The I/O link's stale periods and gaps (0 on other hardware).
    pub io_stale: u64,
    /// See `io_stale`.
    pub io_gaps: u64,
}

/// What the watcher reads: the soak's subscriptions, its reply times (soak time, ms) and the
/// stack's process ids (kept current by the runner).
#[derive(Clone)]
pub struct Inputs {
    /// The subscriptions' state.
    pub seen: Arc<Mutex<Seen>>,
    /// (soak time s, reply ms) of every command.
    pub replies: Arc<Mutex<Vec<(f64, f64)>>>,
    /// (service, pid) of the running processes.
    pub pids: Arc<Mutex<Vec<(String, u32)>>>,
    /// The soak's start.
    pub t0: Instant,
}

/// Starts the watcher; it stops when the handle is dropped.
pub fn spawn(inputs: Inputs, out: Arc<Mutex<Watched>>) -> AbortOnDrop {
    AbortOnDrop(tokio::spawn(async move {
        let mut tick = tokio::time::interval(Duration::from_secs(1));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let mut n: u64 = 0;
        loop {
            tick.tick().await;
            let t = inputs.t0.elapsed().as_secs_f64();
            let mem = if n % 10 == 0 {
                memory(&inputs, t)
            } else {
                vec![]
            };
            n += 1;
            let (stats, gap_us) = inputs.seen.lock().map_or((None, 0.0), |mut g| {
                (g.stats.clone(), std::mem::take(&mut g.io_arrival_gap_us))
            });
            let steal: u64 = bws_hardware::rt::steal_ns_per_cpu().iter().sum();
            let Ok(mut w) = out.lock() else { return };
            w.memory.extend(mem);
            w.read_steal(steal);
            w.current.io_arrival_gap_max_ms = w.current.io_arrival_gap_max_ms.max(gap_us / 1e3);
            if let Some(st) = stats {
                let c = Counters {
                    periods: st.periods,
                    overruns: st.overruns,
                    dropped: st.dropped_samples,
                    io_stale: st.io.as_ref().map_or(0, |io| io.stale_periods),
                    io_gaps: st.io.as_ref().map_or(0, |io| io.gap_events),
                };
                w.read_stats(c, st.lateness_recent_p50_us, st.lateness_recent_p99_us);
            }
            if t >= 60.0 * (w.current.minute + 1) as f64 {
                let replies = inputs.replies.lock().map(|r| r.clone()).unwrap_or_default();
                w.close_minute(&replies);
            }
        }
    }))
}

fn memory(inputs: &Inputs, t: f64) -> Vec<MemPoint> {
    let pids = inputs.pids.lock().map(|p| p.clone()).unwrap_or_default();
    pids.into_iter()
        .filter_map(|(name, pid)| {
            usage(pid).map(|(rss_bytes, fds)| MemPoint {
                name,
                pid,
                t_s: t,
                rss_bytes,
                fds,
            })
        })
        .collect()
}

impl Watched {
    /// Takes in the machine's steal time (ns since boot, all CPUs): what passed since the last
    /// tick counts in this minute.
    fn read_steal(&mut self, steal_ns: u64) {
        if let Some(last) = self.steal_ns {
            self.current.steal_ms += steal_ns.saturating_sub(last) as f64 / 1e6;
        }
        self.steal_ns = Some(steal_ns);
    }

    /// Takes in one statistics report: counters since the loop's start (a restarted loop
    /// starts them again: then all of its count is new), lateness over its last second.
    fn read_stats(&mut self, c: Counters, p50: f64, p99: f64) {
        let new = match self.last {
            // The same report again (the loop is dead or has not reported): nothing new.
            Some(l) if l.periods == c.periods => return,
            Some(l) if l.periods < c.periods => Counters {
                periods: c.periods - l.periods,
                overruns: c.overruns.saturating_sub(l.overruns),
                dropped: c.dropped.saturating_sub(l.dropped),
                io_stale: c.io_stale.saturating_sub(l.io_stale),
                io_gaps: c.io_gaps.saturating_sub(l.io_gaps),
            },
            // The first report, or a restarted loop (its periods started again).
            _ => c,
        };
        // The first report counts from the soak's start only if the loop started with it.
        let first = self.last.is_none();
        self.last = Some(c);
        if !first {
            self.current.late_periods += new.overruns;
            self.current.dropped_samples += new.dropped;
            self.current.io_stale_periods += new.io_stale;
            self.current.io_gaps += new.io_gaps;
        }
        self.current.lateness_p99_max_us = self.current.lateness_p99_max_us.max(p99);
        self.p50s.push(p50);
    }

    /// Closes the current minute with the replies answered in it.
    fn close_minute(&mut self, replies: &[(f64, f64)]) {
        let m = self.current.minute;
        let mut r: Vec<f64> = replies
            .iter()
            .filter(|(at, _)| (60.0 * m as f64..60.0 * (m + 1) as f64).contains(at))
            .map(|(_, ms)| *ms)
            .collect();
        self.current.replies = r.len();
        self.current.reply_p99_ms = quantile(&mut r, 0.99).unwrap_or(0.0);
        self.current.reply_max_ms = r.last().copied().unwrap_or(0.0);
        self.current.lateness_p50_us = quantile(&mut self.p50s, 0.5).unwrap_or(0.0);
        self.p50s.clear();
        let next = Minute {
            minute: m + 1,
            ..Minute::default()
        };
        self.minutes
            .push(std::mem::replace(&mut self.current, next));
    }

    /// Closes the minute in progress at the end of the run, if it has anything in it.
    pub fn finish(&mut self, replies: &[(f64, f64)]) {
        if !self.p50s.is_empty() {
            self.close_minute(replies);
        }
    }
}

/// Memory and file growth of one service.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Growth {
    /// RSS slope of its longest life, after that life's first minute, bytes per hour.
    pub rss_bytes_per_hour: f64,
    /// Open files' slope over the same points, per hour.
    pub fds_per_hour: f64,
    /// Points in that fit.
    pub points: usize,
    /// Minutes that fit spans.
    pub minutes: f64,
    /// Lives (starts) of the service during the soak.
    pub lives: usize,
    /// RSS at the start and the end of that fit, bytes.
    pub rss_first_bytes: u64,
    /// See `rss_first_bytes`.
    pub rss_last_bytes: u64,
    /// One RSS slope fitted to every life at once, bytes per hour: each life after its first
    /// minute, about its own mean (a life's level is its own, the slope is shared), so a
    /// service that the schedule kills every few minutes still has an hour's figure.
    pub pooled_rss_bytes_per_hour: f64,
    /// Lives (at least 3 points after their first minute) in the pooled fit.
    pub pooled_lives: usize,
    /// Minutes the pooled fit spans, summed over its lives.
    pub pooled_minutes: f64,
}

/// Each service's growth: of each life (one pid) the points after its first minute; of the
/// longest such life, the least-squares slopes; over all such lives, the pooled RSS slope
/// ([`pooled_per_hour`]). A life needs at least 3 points, else it has no figure.
pub fn growth(memory: &[MemPoint]) -> BTreeMap<String, Growth> {
    let mut lives: BTreeMap<(String, u32), Vec<&MemPoint>> = BTreeMap::new();
    for p in memory {
        lives.entry((p.name.clone(), p.pid)).or_default().push(p);
    }
    let mut out: BTreeMap<String, Growth> = BTreeMap::new();
    let mut count: BTreeMap<String, usize> = BTreeMap::new();
    let mut fitted: BTreeMap<String, Vec<Vec<(f64, f64)>>> = BTreeMap::new();
    for ((name, _), pts) in &lives {
        *count.entry(name.clone()).or_default() += 1;
        let start = pts[0].t_s;
        let fit: Vec<&&MemPoint> = pts.iter().filter(|p| p.t_s >= start + 60.0).collect();
        if fit.len() < 3 {
            continue;
        }
        let span = fit[fit.len() - 1].t_s - fit[0].t_s;
        let rss: Vec<(f64, f64)> = fit.iter().map(|p| (p.t_s, p.rss_bytes as f64)).collect();
        let fds: Vec<(f64, f64)> = fit.iter().map(|p| (p.t_s, p.fds as f64)).collect();
        let g = Growth {
            rss_bytes_per_hour: per_hour(&rss),
            fds_per_hour: per_hour(&fds),
            points: fit.len(),
            minutes: span / 60.0,
            lives: 0,
            rss_first_bytes: fit[0].rss_bytes,
            rss_last_bytes: fit[fit.len() - 1].rss_bytes,
            pooled_rss_bytes_per_hour: 0.0,
            pooled_lives: 0,
            pooled_minutes: 0.0,
        };
        fitted.entry(name.clone()).or_default().push(rss);
        if out.get(name).is_none_or(|o| o.minutes < g.minutes) {
            out.insert(name.clone(), g);
        }
    }
    for (name, g) in out.iter_mut() {
        g.lives = count.get(name).copied().unwrap_or(0);
        let f = &fitted[name];
        g.pooled_rss_bytes_per_hour = pooled_per_hour(f);
        g.pooled_lives = f.len();
        g.pooled_minutes = f.iter().map(|l| (l[l.len() - 1].0 - l[0].0) / 60.0).sum();
    }
    out
}

/// Pooled fits shorter than this, minutes, are not judged against [`MAX_RSS_GROWTH_PER_HOUR`]:
/// over a few minutes the allocator's settling after start-up is not yet told from growth.
pub const MIN_JUDGED_MINUTES: f64 = 30.0;

/// The most RSS a service may gain per hour after each life's first minute, bytes (the soak's
/// done-criterion: under 1 MB/h).
pub const MAX_RSS_GROWTH_PER_HOUR: f64 = 1e6;

/// The services whose pooled RSS slope, fitted over at least [`MIN_JUDGED_MINUTES`], exceeds
/// [`MAX_RSS_GROWTH_PER_HOUR`], each said in a sentence.
pub fn growth_problems(growth: &BTreeMap<String, Growth>) -> Vec<String> {
    growth
        .iter()
        .filter(|(_, g)| {
            g.pooled_minutes >= MIN_JUDGED_MINUTES
                && g.pooled_rss_bytes_per_hour > MAX_RSS_GROWTH_PER_HOUR
        })
        .map(|(name, g)| {
            format!(
                "{name}: RSS grew {:.2} MB/h over {:.0} min of {} lives (after each life's \
                 first minute), more than {:.0} MB/h",
                g.pooled_rss_bytes_per_hour / 1e6,
                g.pooled_minutes,
                g.pooled_lives,
                MAX_RSS_GROWTH_PER_HOUR / 1e6
            )
        })
        .collect()
}

/// RSS (bytes) and open files of `pid`; `None` once it is gone.
pub fn usage(pid: u32) -> Option<(u64, u64)> {
    Some((
        bws_service::procfs::rss_bytes(pid)?,
        bws_service::procfs::open_files(pid)?,
    ))
}

/// The least-squares slope shared by several series of `(t_s, y)`, each about its own mean
/// (a fixed-effects fit: every series has its own level), per hour; 0 without any spread in
/// time. One series gives [`per_hour`]'s slope.
pub fn pooled_per_hour(series: &[Vec<(f64, f64)>]) -> f64 {
    let (mut num, mut den) = (0.0, 0.0);
    for points in series {
        let n = points.len() as f64;
        if n < 2.0 {
            continue;
        }
        let (mt, my) = points
            .iter()
            .fold((0.0, 0.0), |(a, b), (t, y)| (a + t / n, b + y / n));
        for (t, y) in points {
            num += (t - mt) * (y - my);
            den += (t - mt).powi(2);
        }
    }
    if den > 0.0 {
        num / den * 3600.0
    } else {
        0.0
    }
}

/// Least-squares slope of `(t_s, y)`, per hour.
pub fn per_hour(points: &[(f64, f64)]) -> f64 {
    pooled_per_hour(&[points.to_vec()])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pt(name: &str, pid: u32, t_s: f64, mb: f64) -> MemPoint {
        MemPoint {
            name: name.into(),
            pid,
            t_s,
            rss_bytes: (mb * 1e6) as u64,
            fds: 20,
        }
    }

    #[test]
    fn the_slope_of_a_line_is_its_rate_per_hour() {
        // 1 MB per 10 s is 360 MB per hour.
        let pts: Vec<(f64, f64)> = (0..10).map(|i| (i as f64 * 10.0, i as f64 * 1e6)).collect();
        assert!((per_hour(&pts) - 360e6).abs() < 1.0);
        assert_eq!(per_hour(&[(0.0, 5.0)]), 0.0);
        assert_eq!(per_hour(&[(1.0, 5.0), (1.0, 7.0)]), 0.0);
    }

    #[test]
    fn the_pooled_slope_is_shared_by_lives_at_different_levels() {
        // Two lives growing 1 MB per minute (60 MB/h), the second 500 MB higher: one line
        // through both would see the jump between them; the pooled fit sees 60 MB/h.
        let a: Vec<(f64, f64)> = (0..10)
            .map(|i| (i as f64 * 10.0, i as f64 * 1e6 / 6.0))
            .collect();
        let b: Vec<(f64, f64)> = (0..10)
            .map(|i| (200.0 + i as f64 * 10.0, 500e6 + i as f64 * 1e6 / 6.0))
            .collect();
        assert!((pooled_per_hour(&[a.clone(), b.clone()]) - 60e6).abs() < 1.0);
        assert!((pooled_per_hour(std::slice::from_ref(&a)) - per_hour(&a)).abs() < 1e-6);
        let joined: Vec<(f64, f64)> = a.iter().chain(&b).copied().collect();
        assert!(
            per_hour(&joined) > 1e9,
            "one line through both sees the jump"
        );
        // Flat lives at any levels: 0; a lone point adds nothing.
        let flat = |t0: f64, y: f64| (0..5).map(|i| (t0 + i as f64, y)).collect::<Vec<_>>();
        assert_eq!(
            pooled_per_hour(&[flat(0.0, 1.0), flat(50.0, 9.0), vec![(99.0, 5.0)]]),
            0.0
        );
        assert_eq!(pooled_per_hour(&[]), 0.0);
    }

    #[test]
    fn growth_is_judged_only_over_long_enough_pooled_fits() {
        let g = |pooled_mb_h: f64, minutes: f64| Growth {
            rss_bytes_per_hour: 0.0,
            fds_per_hour: 0.0,
            points: 0,
            minutes: 0.0,
            lives: 3,
            rss_first_bytes: 0,
            rss_last_bytes: 0,
            pooled_rss_bytes_per_hour: pooled_mb_h * 1e6,
            pooled_lives: 3,
            pooled_minutes: minutes,
        };
        let m: BTreeMap<String, Growth> = [
            ("viewer".to_string(), g(1.5, 45.0)),
            ("loop".to_string(), g(0.9, 45.0)),
            ("short".to_string(), g(9.0, 10.0)),
        ]
        .into();
        let p = growth_problems(&m);
        assert_eq!(p.len(), 1, "{p:?}");
        assert!(
            p[0].starts_with("viewer: RSS grew 1.50 MB/h over 45 min of 3 lives"),
            "{p:?}"
        );
    }

    #[test]
    fn growth_skips_each_lifes_first_minute_and_takes_the_longest_life() {
        let mut m = Vec::new();
        // The viewer's first life: 50 MB in its first minute (start-up), then flat at 60 MB
        // for 5 minutes; its second life is 2 minutes long and grows 1 MB a minute.
        for i in 0..=36 {
            let t = i as f64 * 10.0;
            m.push(pt("viewer", 10, t, if t < 60.0 { 10.0 + t } else { 60.0 }));
        }
        for i in 0..=18 {
            let t = 400.0 + i as f64 * 10.0;
            m.push(pt("viewer", 11, t, 60.0 + (t - 400.0) / 60.0));
        }
        let g = growth(&m);
        let v = &g["viewer"];
        assert_eq!(v.lives, 2);
        assert_eq!(v.rss_bytes_per_hour, 0.0, "{v:?}");
        assert_eq!(v.points, 31);
        assert!((v.minutes - 5.0).abs() < 1e-9);
        // Pooled: 5 flat minutes (31 points) and, after the second life's first minute, 2
        // minutes at 60 MB/h (13 points), each weighted by its spread in time, Σ(t - t̄)² =
        // n(n² - 1)/12 × (10 s)²: 248 000 and 18 200 s², so 60 × 18 200 / 266 200 = 4.10 MB/h.
        assert_eq!((v.pooled_lives, v.pooled_minutes), (2, 7.0));
        let want = 60e6 * 18_200.0 / 266_200.0;
        assert!((v.pooled_rss_bytes_per_hour - want).abs() < 1.0, "{v:?}");
        // A life shorter than a minute and 3 points has no figure.
        let short = growth(&[pt("x", 1, 0.0, 1.0), pt("x", 1, 65.0, 2.0)]);
        assert!(short.is_empty());
    }

    #[test]
    fn minutes_count_what_is_new_across_a_loop_restart() {
        let mut w = Watched::default();
        let c = |periods, overruns, dropped, io_stale| Counters {
            periods,
            overruns,
            dropped,
            io_stale,
            io_gaps: io_stale / 2,
        };
        w.read_stats(c(1000, 5, 0, 4), 20.0, 60.0);
        // 100 late periods in the next report, then the same report again (nothing new).
        w.read_stats(c(2000, 105, 1, 10), 21.0, 70.0);
        w.read_stats(c(2000, 105, 1, 10), 21.0, 70.0);
        // The loop restarted: its counters start again, all of them new.
        w.read_stats(c(500, 7, 0, 2), 22.0, 900.0);
        // Steal: the first reading is the reference; 3 ms and 1.5 ms after it.
        for ns in [10_000_000_000, 10_003_000_000, 10_004_500_000] {
            w.read_steal(ns);
        }
        w.close_minute(&[(10.0, 2.0), (20.0, 4.0), (61.0, 100.0)]);
        let m = &w.minutes[0];
        assert_eq!((m.late_periods, m.dropped_samples), (107, 1));
        assert_eq!((m.io_stale_periods, m.io_gaps), (8, 4));
        assert_eq!(m.lateness_p99_max_us, 900.0);
        assert_eq!(m.lateness_p50_us, 21.0);
        assert_eq!((m.replies, m.reply_max_ms), (2, 4.0));
        assert_eq!(m.steal_ms, 4.5);
        assert_eq!(w.current.minute, 1);
        w.read_steal(10_005_500_000);
        assert_eq!(
            w.current.steal_ms, 1.0,
            "the next minute counts from the last tick"
        );
    }
}
