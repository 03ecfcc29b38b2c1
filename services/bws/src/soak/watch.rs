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
    /// Of it, anonymous memory (heap, stacks) and file-backed pages (the program's code as
    /// it first runs), bytes; 0 and 0 on a kernel without `RssAnon`/`RssFile`.
    pub anon_bytes: u64,
    /// See `anon_bytes`.
    pub file_bytes: u64,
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
            usage(pid).map(|(rss_bytes, fds)| {
                let (anon_bytes, file_bytes) =
                    bws_service::procfs::rss_split_bytes(pid).unwrap_or((0, 0));
                MemPoint {
                    name,
                    pid,
                    t_s: t,
                    rss_bytes,
                    anon_bytes,
                    file_bytes,
                    fds,
                }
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
    /// Of that slope, the anonymous memory's, bytes per hour: heap and stacks, where a leak
    /// grows (the rest is file-backed: code read in as it first runs, which levels off).
    pub anon_bytes_per_hour: f64,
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
    /// The pooled slope over the long lives only (at least [`LONG_LIFE_MINUTES`] after their
    /// first minute), bytes per hour: a shorter life is still settling (the allocator's
    /// arenas, Zenoh's buffers), and its slope is that, not growth.
    pub long_rss_bytes_per_hour: f64,
    /// Long lives in that fit, and the minutes it spans, summed.
    pub long_lives: usize,
    /// See `long_lives`.
    pub long_minutes: f64,
    /// RSS at the end of each life's first minute against the life's start, bytes per hour of
    /// the soak: a service the schedule restarts again and again grows across its lives only
    /// if this does (what each new life takes over: a longer audit, a fuller directory).
    pub equal_age_rss_bytes_per_hour: f64,
    /// Lives with a point after their first minute in that fit, and the minutes from the
    /// first such life's start to the last's.
    pub equal_age_lives: usize,
    /// See `equal_age_lives`.
    pub equal_age_minutes: f64,
    /// The anonymous memory's slope at equal age, bytes per hour of the soak.
    pub equal_age_anon_bytes_per_hour: f64,
}

/// A life at least this long after its first minute, minutes, is long enough for its slope
/// to be growth: the loop of an I/O-node soak, restarted every 2-3 minutes, gains about
/// 1.3 MB over its 3 minutes while it settles.
pub const LONG_LIFE_MINUTES: f64 = 10.0;

/// Lives the equal-age fit needs before it is judged.
pub const MIN_EQUAL_AGE_LIVES: usize = 5;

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
    let mut long: BTreeMap<String, Vec<Vec<(f64, f64)>>> = BTreeMap::new();
    let mut at_age: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
    let mut anon_at_age: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
    for ((name, _), pts) in &lives {
        *count.entry(name.clone()).or_default() += 1;
        let start = pts[0].t_s;
        let fit: Vec<&&MemPoint> = pts.iter().filter(|p| p.t_s >= start + 60.0).collect();
        if let Some(p) = fit.first() {
            at_age
                .entry(name.clone())
                .or_default()
                .push((start, p.rss_bytes as f64));
            anon_at_age
                .entry(name.clone())
                .or_default()
                .push((start, p.anon_bytes as f64));
        }
        if fit.len() < 3 {
            continue;
        }
        let span = fit[fit.len() - 1].t_s - fit[0].t_s;
        let rss: Vec<(f64, f64)> = fit.iter().map(|p| (p.t_s, p.rss_bytes as f64)).collect();
        let fds: Vec<(f64, f64)> = fit.iter().map(|p| (p.t_s, p.fds as f64)).collect();
        let anon: Vec<(f64, f64)> = fit.iter().map(|p| (p.t_s, p.anon_bytes as f64)).collect();
        let g = Growth {
            rss_bytes_per_hour: per_hour(&rss),
            anon_bytes_per_hour: per_hour(&anon),
            fds_per_hour: per_hour(&fds),
            points: fit.len(),
            minutes: span / 60.0,
            lives: 0,
            rss_first_bytes: fit[0].rss_bytes,
            rss_last_bytes: fit[fit.len() - 1].rss_bytes,
            pooled_rss_bytes_per_hour: 0.0,
            pooled_lives: 0,
            pooled_minutes: 0.0,
            long_rss_bytes_per_hour: 0.0,
            long_lives: 0,
            long_minutes: 0.0,
            equal_age_rss_bytes_per_hour: 0.0,
            equal_age_lives: 0,
            equal_age_minutes: 0.0,
            equal_age_anon_bytes_per_hour: 0.0,
        };
        if g.minutes >= LONG_LIFE_MINUTES {
            long.entry(name.clone()).or_default().push(rss.clone());
        }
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
        if let Some(l) = long.get(name) {
            g.long_rss_bytes_per_hour = pooled_per_hour(l);
            g.long_lives = l.len();
            g.long_minutes = l.iter().map(|l| (l[l.len() - 1].0 - l[0].0) / 60.0).sum();
        }
        if let Some(a) = at_age.get(name) {
            g.equal_age_rss_bytes_per_hour = per_hour(a);
            g.equal_age_lives = a.len();
            g.equal_age_minutes = (a[a.len() - 1].0 - a[0].0) / 60.0;
        }
        if let Some(a) = anon_at_age.get(name) {
            g.equal_age_anon_bytes_per_hour = per_hour(a);
        }
    }
    out
}

/// Fits shorter than this, minutes, are not judged against [`MAX_RSS_GROWTH_PER_HOUR`]: over a
/// few minutes the allocator's settling after start-up is not yet told from growth.
pub const MIN_JUDGED_MINUTES: f64 = 30.0;

/// The most RSS a service may gain per hour after each life's first minute, bytes (the soak's
/// done-criterion: under 1 MB/h).
pub const MAX_RSS_GROWTH_PER_HOUR: f64 = 1e6;

/// The services that grew more than [`MAX_RSS_GROWTH_PER_HOUR`], each said in a sentence:
/// within their long lives (pooled, at least [`MIN_JUDGED_MINUTES`] of them), or at equal
/// age across at least [`MIN_EQUAL_AGE_LIVES`] lives spread over [`MIN_JUDGED_MINUTES`]. A
/// service with neither is not judged ([`unjudged`] says which).
pub fn growth_problems(growth: &BTreeMap<String, Growth>) -> Vec<String> {
    let mut out = Vec::new();
    for (name, g) in growth {
        if g.long_minutes >= MIN_JUDGED_MINUTES
            && g.long_rss_bytes_per_hour > MAX_RSS_GROWTH_PER_HOUR
        {
            out.push(format!(
                "{name}: RSS grew {:.2} MB/h over {:.0} min of {} lives of {LONG_LIFE_MINUTES} min \
                 or more (after each life's first minute), more than {:.0} MB/h (its longest \
                 life: {:.2} MB/h, of it anonymous memory {:.2} MB/h)",
                g.long_rss_bytes_per_hour / 1e6,
                g.long_minutes,
                g.long_lives,
                MAX_RSS_GROWTH_PER_HOUR / 1e6,
                g.rss_bytes_per_hour / 1e6,
                g.anon_bytes_per_hour / 1e6
            ));
        }
        if equal_age_judged(g) && g.equal_age_rss_bytes_per_hour > MAX_RSS_GROWTH_PER_HOUR {
            out.push(format!(
                "{name}: RSS at the end of a life's first minute grew {:.2} MB/h across {} lives \
                 over {:.0} min, more than {:.0} MB/h (anonymous memory: {:.2} MB/h)",
                g.equal_age_rss_bytes_per_hour / 1e6,
                g.equal_age_lives,
                g.equal_age_minutes,
                MAX_RSS_GROWTH_PER_HOUR / 1e6,
                g.equal_age_anon_bytes_per_hour / 1e6
            ));
        }
    }
    out
}

fn equal_age_judged(g: &Growth) -> bool {
    g.equal_age_lives >= MIN_EQUAL_AGE_LIVES && g.equal_age_minutes >= MIN_JUDGED_MINUTES
}

/// The services neither criterion of [`growth_problems`] could judge (lives too short and
/// too few), each with why: the report says so rather than pass them.
pub fn unjudged(growth: &BTreeMap<String, Growth>) -> Vec<String> {
    growth
        .iter()
        .filter(|(_, g)| g.long_minutes < MIN_JUDGED_MINUTES && !equal_age_judged(g))
        .map(|(name, g)| {
            format!(
                "{name}: {:.0} min of lives of {LONG_LIFE_MINUTES} min or more (needs \
                 {MIN_JUDGED_MINUTES}), {} lives at equal age over {:.0} min (needs \
                 {MIN_EQUAL_AGE_LIVES} over {MIN_JUDGED_MINUTES})",
                g.long_minutes, g.equal_age_lives, g.equal_age_minutes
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
            anon_bytes: (mb * 0.25e6) as u64,
            file_bytes: (mb * 0.75e6) as u64,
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
    fn growth_is_judged_only_over_long_lives_or_many_lives_at_equal_age() {
        let g = |long_mb_h: f64, long_minutes: f64, age_mb_h: f64, lives: usize| Growth {
            rss_bytes_per_hour: 0.0,
            anon_bytes_per_hour: 0.0,
            fds_per_hour: 0.0,
            points: 0,
            minutes: 0.0,
            lives,
            rss_first_bytes: 0,
            rss_last_bytes: 0,
            pooled_rss_bytes_per_hour: 20e6,
            pooled_lives: lives,
            pooled_minutes: 45.0,
            long_rss_bytes_per_hour: long_mb_h * 1e6,
            long_lives: 1,
            long_minutes,
            equal_age_rss_bytes_per_hour: age_mb_h * 1e6,
            equal_age_lives: lives,
            equal_age_minutes: if lives > 1 { 50.0 } else { 0.0 },
            equal_age_anon_bytes_per_hour: 0.0,
        };
        let m: BTreeMap<String, Growth> = [
            ("viewer".to_string(), g(1.5, 45.0, 0.0, 1)),
            ("node".to_string(), g(0.9, 45.0, 0.0, 1)),
            // Killed every 2 minutes: its pooled 20 MB/h is settling; at equal age it grows.
            ("loop".to_string(), g(0.0, 0.0, 2.0, 25)),
            ("supervisor".to_string(), g(0.0, 0.0, 0.5, 30)),
            ("short".to_string(), g(9.0, 10.0, 9.0, 3)),
        ]
        .into();
        let p = growth_problems(&m);
        assert_eq!(p.len(), 2, "{p:?}");
        assert!(
            p[0].starts_with("loop: RSS at the end of a life's first minute grew 2.00 MB/h across 25 lives over 50 min"),
            "{p:?}"
        );
        assert!(
            p[1].starts_with("viewer: RSS grew 1.50 MB/h over 45 min of 1 lives of 10 min"),
            "{p:?}"
        );
        let u = unjudged(&m);
        assert_eq!(u.len(), 1, "{u:?}");
        assert!(u[0].starts_with("short: 10 min of lives"), "{u:?}");
    }

    #[test]
    fn lives_are_compared_at_the_end_of_their_first_minute() {
        let mut m = Vec::new();
        // Six lives of 3 minutes, 10 minutes apart, each settling 1 MB a minute from a level
        // 0.5 MB above the one before (3 MB/h across the run), and one long flat life.
        for life in 0..6u32 {
            let t0 = life as f64 * 600.0;
            for i in 0..=18 {
                let t = i as f64 * 10.0;
                m.push(pt(
                    "sup",
                    100 + life,
                    t0 + t,
                    30.0 + 0.5 * life as f64 + t / 60.0,
                ));
            }
        }
        for i in 0..=72 {
            m.push(pt("node", 7, i as f64 * 10.0, 20.0));
        }
        let g = growth(&m);
        let s = &g["sup"];
        assert_eq!((s.equal_age_lives, s.equal_age_minutes), (6, 50.0));
        assert!((s.equal_age_rss_bytes_per_hour - 3e6).abs() < 1.0, "{s:?}");
        // The points' anonymous memory is a quarter of their RSS (`pt`).
        assert!(
            (s.equal_age_anon_bytes_per_hour - 0.75e6).abs() < 1.0,
            "{s:?}"
        );
        assert!((s.pooled_rss_bytes_per_hour - 60e6).abs() < 10.0, "{s:?}");
        assert_eq!(s.long_lives, 0, "3-minute lives are not long");
        let n = &g["node"];
        assert_eq!((n.long_lives, n.long_minutes), (1, 11.0));
        assert_eq!(n.long_rss_bytes_per_hour, 0.0);
        let p = growth_problems(&g);
        assert!(p[0].starts_with("sup: RSS at the end"), "{p:?}");
        assert!(p[0].ends_with("(anonymous memory: 0.75 MB/h)"), "{p:?}");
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
