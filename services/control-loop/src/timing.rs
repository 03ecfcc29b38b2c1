//! Loop timing statistics shared lock-free between the real-time thread (writer) and the
//! publisher (reader): fixed histograms of atomics in 1 µs bins, counters, maxima.
//!
//! The writer only does relaxed atomic increments, so it never waits on the reader; the
//! reader scans the histograms to report percentiles about once a second.

use std::sync::atomic::{AtomicU32, AtomicU64, Ordering::Relaxed};

/// Histogram bins (1 µs each); the last bin collects everything at or above it.
pub const BINS: usize = 20_000;

/// Where a reader of a [`Histogram`] left off ([`Histogram::quantiles_since_us`]).
#[derive(Debug, Default)]
pub struct WindowCursor {
    prev: Vec<u32>,
    now: Vec<u32>,
}

/// A histogram of microsecond values.
pub struct Histogram {
    bins: Box<[AtomicU32]>,
    count: AtomicU64,
    sum_ns: AtomicU64,
    max_ns: AtomicU64,
}

impl Default for Histogram {
    fn default() -> Self {
        Histogram {
            bins: (0..BINS).map(|_| AtomicU32::new(0)).collect(),
            count: AtomicU64::new(0),
            sum_ns: AtomicU64::new(0),
            max_ns: AtomicU64::new(0),
        }
    }
}

impl Histogram {
    /// Records one value, ns.
    #[inline]
    pub fn record(&self, ns: u64) {
        let bin = ((ns / 1000) as usize).min(BINS - 1);
        self.bins[bin].fetch_add(1, Relaxed);
        self.count.fetch_add(1, Relaxed);
        self.sum_ns.fetch_add(ns, Relaxed);
        self.max_ns.fetch_max(ns, Relaxed);
    }

    /// Number of values.
    pub fn count(&self) -> u64 {
        self.count.load(Relaxed)
    }

    /// Mean, ns.
    pub fn mean_ns(&self) -> f64 {
        let n = self.count();
        if n == 0 {
            0.0
        } else {
            self.sum_ns.load(Relaxed) as f64 / n as f64
        }
    }

    /// Largest, ns.
    pub fn max_ns(&self) -> u64 {
        self.max_ns.load(Relaxed)
    }

    /// The `q` quantile (0..=1), µs, at the upper edge of its bin.
    pub fn quantile_us(&self, q: f64) -> f64 {
        let n: u64 = self.bins.iter().map(|b| b.load(Relaxed) as u64).sum();
        if n == 0 {
            return 0.0;
        }
        let target = ((q * n as f64).ceil() as u64).max(1);
        let mut acc = 0u64;
        for (i, b) in self.bins.iter().enumerate() {
            acc += b.load(Relaxed) as u64;
            if acc >= target {
                return (i + 1) as f64;
            }
        }
        BINS as f64
    }

    /// The `qs` quantiles (each 0..=1, µs, at the upper edge of its bin) of the values recorded
    /// since the previous call with the same cursor (since the start the first time), and the
    /// cursor moved on to now. For the reader only (two passes over its own copies, reused).
    pub fn quantiles_since_us(&self, c: &mut WindowCursor, qs: &[f64]) -> Vec<f64> {
        c.prev.resize(BINS, 0);
        c.now.resize(BINS, 0);
        let mut n = 0u64;
        for ((now, prev), b) in c.now.iter_mut().zip(&c.prev).zip(self.bins.iter()) {
            *now = b.load(Relaxed);
            n += u64::from(now.wrapping_sub(*prev));
        }
        let mut out = vec![0.0; qs.len()];
        if n > 0 {
            let targets: Vec<u64> = qs
                .iter()
                .map(|q| ((q * n as f64).ceil() as u64).clamp(1, n))
                .collect();
            let mut acc = 0u64;
            let mut k = 0;
            for (i, (now, prev)) in c.now.iter().zip(&c.prev).enumerate() {
                acc += u64::from(now.wrapping_sub(*prev));
                while k < targets.len() && acc >= targets[k] {
                    out[k] = (i + 1) as f64;
                    k += 1;
                }
            }
        }
        std::mem::swap(&mut c.prev, &mut c.now);
        out
    }

    /// Values of at least `us` µs (by bin: `us` itself counts).
    pub fn count_at_least_us(&self, us: u64) -> u64 {
        let from = (us as usize).min(BINS - 1);
        self.bins[from..]
            .iter()
            .map(|b| u64::from(b.load(Relaxed)))
            .sum()
    }

    /// Adds every value recorded in `other` (pooling runs: the bench's interleaved rounds).
    pub fn add(&self, other: &Histogram) {
        for (a, b) in self.bins.iter().zip(other.bins.iter()) {
            a.fetch_add(b.load(Relaxed), Relaxed);
        }
        self.count.fetch_add(other.count(), Relaxed);
        self.sum_ns.fetch_add(other.sum_ns.load(Relaxed), Relaxed);
        self.max_ns.fetch_max(other.max_ns(), Relaxed);
    }

    /// The wake-up figures of this histogram (of lateness, ns) over `seconds`, a wake-up
    /// later than `period_us` counted as late.
    pub fn wakeups(&self, seconds: f64, period_us: u64) -> Wakeups {
        Wakeups {
            p50_us: self.quantile_us(0.5),
            p99_us: self.quantile_us(0.99),
            p999_us: self.quantile_us(0.999),
            max_us: self.max_ns() as f64 / 1000.0,
            late_per_s: self.count_at_least_us(period_us) as f64 / seconds.max(1e-9),
            count: self.count(),
        }
    }
}

/// Wake-up lateness of a loop, summarized: what `bench` compares between the bare loop and
/// the service loop.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Wakeups {
    /// Median lateness, µs.
    pub p50_us: f64,
    /// 99th percentile, µs.
    pub p99_us: f64,
    /// 99.9th percentile, µs.
    pub p999_us: f64,
    /// Largest, µs.
    pub max_us: f64,
    /// Wake-ups more than one period late, per second.
    pub late_per_s: f64,
    /// Wake-ups measured.
    pub count: u64,
}

/// All timing figures of the loop.
#[derive(Default)]
pub struct Timing {
    /// |period - nominal|.
    pub period_error: Histogram,
    /// Measured periods (for the mean).
    pub period_sum_ns: AtomicU64,
    /// Wake-up lateness after the deadline.
    pub lateness: Histogram,
    /// Thread CPU time of one step.
    pub step_cpu: Histogram,
    /// Deadlines missed entirely.
    pub overruns: AtomicU64,
    /// Periods that started a whole period or more late.
    pub late_events: AtomicU64,
    /// Of those, by cause (`bws_messages::LateCause::ALL`'s order).
    pub late_by_cause: [AtomicU64; 5],
    /// The real-time thread's minor page faults since the epoch.
    pub minor_faults: AtomicU64,
    /// Its major page faults since the epoch.
    pub major_faults: AtomicU64,
    /// Its involuntary context switches since the epoch.
    pub involuntary_switches: AtomicU64,
    /// Accepted setpoints, from queued by the subscriber to the first sample that used them.
    pub setpoint_queue_to_use: Histogram,
}

impl Timing {
    /// Mean period, µs.
    pub fn period_mean_us(&self) -> f64 {
        let n = self.period_error.count();
        if n == 0 {
            0.0
        } else {
            self.period_sum_ns.load(Relaxed) as f64 / n as f64 / 1000.0
        }
    }
}

#[cfg(test)]
mod tests {

    #[test]
    fn quantiles_since_a_cursor_cover_only_the_new_values() {
        let h = Histogram::default();
        let mut c = WindowCursor::default();
        for _ in 0..1000 {
            h.record(5_500); // 5.5 µs: bin 5, upper edge 6 µs
        }
        assert_eq!(h.quantiles_since_us(&mut c, &[0.5, 0.99]), vec![6.0, 6.0]);
        // Then 990 fast and 10 slow ones: the window's p99 is the slow edge, the
        // cumulative p99 is not.
        for _ in 0..980 {
            h.record(1_200);
        }
        for _ in 0..20 {
            h.record(700_100);
        }
        assert_eq!(h.quantiles_since_us(&mut c, &[0.5, 0.99]), vec![2.0, 701.0]);
        assert_eq!(
            h.quantile_us(0.99),
            6.0,
            "since the start the slow tail is hidden"
        );
        // Nothing new: zeros.
        assert_eq!(h.quantiles_since_us(&mut c, &[0.99]), vec![0.0]);
        h.record(3_000);
        assert_eq!(h.quantiles_since_us(&mut c, &[0.0, 1.0]), vec![4.0, 4.0]);
    }

    use super::*;

    #[test]
    fn wakeup_figures_count_the_late_ones() {
        let h = Histogram::default();
        for us in [10u64, 20, 30, 1000, 2500] {
            h.record(us * 1000);
        }
        let w = h.wakeups(2.0, 1000);
        assert_eq!(w.count, 5);
        assert_eq!(
            w.late_per_s, 1.0,
            "two of five at or beyond one period, in 2 s"
        );
        assert_eq!(w.max_us, 2500.0);
        assert_eq!(h.count_at_least_us(0), 5);
    }

    #[test]
    fn quantiles_by_hand() {
        let h = Histogram::default();
        for us in 0..100u64 {
            h.record(us * 1000 + 500);
        }
        // values 0.5 .. 99.5 µs, one per bin: p50 falls in bin 49 -> upper edge 50 µs
        assert_eq!(h.quantile_us(0.5), 50.0);
        assert_eq!(h.quantile_us(0.99), 99.0);
        assert_eq!(h.quantile_us(1.0), 100.0);
        assert_eq!(h.max_ns(), 99_500);
        assert!((h.mean_ns() - 50_000.0).abs() < 1e-9);
        h.record(u64::MAX / 4);
        assert_eq!(h.quantile_us(1.0), BINS as f64);
    }

    #[test]
    fn pooled_histograms_are_the_histogram_of_all_values() {
        let (a, b, all) = (
            Histogram::default(),
            Histogram::default(),
            Histogram::default(),
        );
        for (k, us) in [5u64, 7, 7, 40, 1200, 3, 9, 2500].into_iter().enumerate() {
            let h = if k % 3 == 0 { &a } else { &b };
            h.record(us * 1000 + 17);
            all.record(us * 1000 + 17);
        }
        let pooled = Histogram::default();
        pooled.add(&a);
        pooled.add(&b);
        assert_eq!(pooled.wakeups(2.0, 1000), all.wakeups(2.0, 1000));
        assert_eq!(pooled.mean_ns(), all.mean_ns());
        assert_eq!(pooled.max_ns(), 2_500_017);
        assert_eq!(pooled.count(), 8);
    }

    #[test]
    fn empty_is_zero() {
        let t = Timing::default();
        assert_eq!(t.period_mean_us(), 0.0);
        assert_eq!(t.lateness.quantile_us(0.99), 0.0);
    }
}
