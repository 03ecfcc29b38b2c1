//! What the page shows live: the supervisor's newest status (with when it arrived) and the
//! force trace, decimated to `console.trace_hz` points a second, each the minimum and maximum
//! of target and measured force over its interval, so that no peak is hidden. The last
//! [`TRACE_SECONDS`] are kept, so a page that (re)connects draws them at once.

use bws_messages::{Sample, Status};
use std::collections::VecDeque;
use std::time::Instant;

/// Seconds of trace kept for a page that connects.
pub const TRACE_SECONDS: f64 = 30.0;

/// One interval of the trace.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct TracePoint {
    /// Sequence number (increasing: a page asks for what came after the last it has).
    pub n: u64,
    /// Loop time at the interval's end, s.
    pub t_s: f64,
    /// The loop's reference, least and most, N.
    pub reference_min_n: f64,
    #[allow(missing_docs)]
    pub reference_max_n: f64,
    /// The measured force, least and most, N.
    pub force_min_n: f64,
    #[allow(missing_docs)]
    pub force_max_n: f64,
}

/// The console's view of the unit.
#[derive(Debug)]
pub struct Live {
    /// The newest status and when it arrived.
    pub status: Option<(Status, Instant)>,
    trace: VecDeque<TracePoint>,
    open: Option<TracePoint>,
    interval_s: f64,
    next_n: u64,
}

impl Live {
    /// A view decimating to `trace_hz` points a second.
    pub fn new(trace_hz: f64) -> Live {
        Live {
            status: None,
            trace: VecDeque::new(),
            open: None,
            interval_s: 1.0 / trace_hz,
            next_n: 1,
        }
    }

    /// A status arrived at `now`.
    pub fn on_status(&mut self, st: Status, now: Instant) {
        self.status = Some((st, now));
    }

    /// A loop sample arrived.
    pub fn on_sample(&mut self, s: &Sample) {
        if let Some(p) = self.open.as_mut() {
            if s.t_s < p.t_s - self.interval_s || s.t_s > p.t_s + 1.0 {
                // The loop restarted (its clock went back) or was silent: start afresh.
                self.open = None;
            }
        }
        match self.open.as_mut() {
            Some(p) if s.t_s <= p.t_s => {
                p.reference_min_n = p.reference_min_n.min(s.reference_n);
                p.reference_max_n = p.reference_max_n.max(s.reference_n);
                p.force_min_n = p.force_min_n.min(s.force_n);
                p.force_max_n = p.force_max_n.max(s.force_n);
            }
            _ => {
                if let Some(done) = self.open.take() {
                    self.push(done);
                }
                let end = (s.t_s / self.interval_s).ceil() * self.interval_s;
                self.open = Some(TracePoint {
                    n: 0,
                    t_s: end.max(s.t_s),
                    reference_min_n: s.reference_n,
                    reference_max_n: s.reference_n,
                    force_min_n: s.force_n,
                    force_max_n: s.force_n,
                });
            }
        }
    }

    fn push(&mut self, mut p: TracePoint) {
        p.n = self.next_n;
        self.next_n += 1;
        self.trace.push_back(p);
        while self
            .trace
            .front()
            .is_some_and(|f| p.t_s - f.t_s > TRACE_SECONDS)
        {
            self.trace.pop_front();
        }
    }

    /// The trace points after `after` (0: all kept).
    pub fn trace_after(&self, after: u64) -> Vec<TracePoint> {
        self.trace.iter().filter(|p| p.n > after).copied().collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t: f64, r: f64, y: f64) -> Sample {
        Sample::tracking(0, t, r, y)
    }

    #[test]
    fn the_trace_keeps_every_peak_at_50_points_a_second() {
        let mut l = Live::new(50.0);
        for k in 1..=2000 {
            let t = k as f64 * 1e-3;
            // A 1 ms spike to 300 N at 1.2345 s must survive the decimation.
            let y = if k == 1234 { 300.0 } else { 100.0 };
            l.on_sample(&sample(t, 100.0, y));
        }
        let p = l.trace_after(0);
        assert!((p.len() as i64 - 99).abs() <= 1, "{}", p.len());
        assert!(p.iter().any(|x| x.force_max_n == 300.0));
        assert!(p.windows(2).all(|w| w[1].n == w[0].n + 1));
        let last = p.last().expect("p").n;
        assert!(l.trace_after(last).is_empty());
        // 40 s later only the last 30 s are kept.
        for k in 2001..=42_000 {
            l.on_sample(&sample(k as f64 * 1e-3, 100.0, 100.0));
        }
        let p = l.trace_after(0);
        let span = p.last().expect("l").t_s - p[0].t_s;
        assert!(span <= TRACE_SECONDS + 0.05, "{span}");
    }
}
