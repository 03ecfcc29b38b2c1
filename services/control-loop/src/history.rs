//! The loop's recent past: the last `loop.history_s` seconds of published samples, kept by
//! the publishing task (never the real-time thread) and served on `bws/<unit>/loop/history`.
//!
//! A viewer that starts, or restarts after a crash, asks for it first and records it ahead of
//! what it receives live: the samples published while no viewer ran are then in a recording
//! too. The ring's memory is reserved once ([`History::new`]); pushing never allocates.

use bws_messages::{Sample, SampleBatch, PROTOCOL_VERSION};
use std::collections::VecDeque;

/// Samples per reply of a history query ([`Cursor::next`]).
pub const REPLY_SAMPLES: usize = 1000;

/// A ring of the newest published samples.
#[derive(Debug)]
pub struct History {
    ring: VecDeque<Sample>,
    capacity: usize,
}

impl History {
    /// A ring for `seconds` of samples at `rate_hz` (0 s keeps nothing).
    pub fn new(seconds: f64, rate_hz: f64) -> Self {
        let capacity = (seconds * rate_hz).ceil().max(0.0) as usize;
        History {
            ring: VecDeque::with_capacity(capacity),
            capacity,
        }
    }

    /// Keeps `samples`, forgetting the oldest beyond the capacity.
    pub fn push(&mut self, samples: &[Sample]) {
        if self.capacity == 0 {
            return;
        }
        for s in samples {
            if self.ring.len() == self.capacity {
                self.ring.pop_front();
            }
            self.ring.push_back(*s);
        }
    }

    /// Samples kept.
    pub fn len(&self) -> usize {
        self.ring.len()
    }

    /// Whether nothing is kept.
    pub fn is_empty(&self) -> bool {
        self.ring.is_empty()
    }

    /// The sequence numbers of the oldest and the newest sample kept (`None`: nothing kept).
    pub fn span(&self) -> Option<(u64, u64)> {
        Some((self.ring.front()?.seq, self.ring.back()?.seq))
    }

    /// Where the reply to a query that comes now starts and ends: from the oldest kept sample
    /// to the newest (`None`: nothing kept).
    pub fn cursor(&self) -> Option<Cursor> {
        let (from, until) = self.span()?;
        Some(Cursor { from, until })
    }

    /// At most [`REPLY_SAMPLES`] kept samples from sequence number `from` to `until`, oldest
    /// first, stamped with `unit` and the loop's dropped count; `None` when none is kept there.
    fn batch(&self, from: u64, until: u64, unit: &str, dropped_total: u64) -> Option<SampleBatch> {
        let start = self.ring.partition_point(|s| s.seq < from);
        let samples: Vec<Sample> = self
            .ring
            .range(start..)
            .take_while(|s| s.seq <= until)
            .take(REPLY_SAMPLES)
            .copied()
            .collect();
        (!samples.is_empty()).then(|| SampleBatch {
            version: PROTOCOL_VERSION,
            unit: unit.to_string(),
            dropped_total,
            samples,
            setpoints: Vec::new(),
        })
    }
}

/// A history query's reply in progress. It is answered batch by batch ([`Cursor::next`]),
/// each batch copied out under the history's lock on its own: one batch in memory at a time,
/// not the whole history and its JSON at once (20 s of samples are about 8 MB of JSON, and
/// each viewer start left that much in the allocator's arenas).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Cursor {
    from: u64,
    until: u64,
}

impl Cursor {
    /// The reply's next batch, stamped with `unit` and the loop's dropped count: the kept
    /// samples after the last batch's (what was forgotten since is skipped), up to the newest
    /// of when the query came; `None` once the reply is whole.
    pub fn next(&mut self, h: &History, unit: &str, dropped_total: u64) -> Option<SampleBatch> {
        let b = h.batch(self.from, self.until, unit, dropped_total)?;
        // A batch is never empty.
        self.from = b.samples[b.samples.len() - 1].seq + 1;
        Some(b)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn samples(from: u64, n: u64) -> Vec<Sample> {
        (from..from + n)
            .map(|seq| Sample::tracking(seq, seq as f64 * 1e-3, 20.0, 20.0))
            .collect()
    }

    /// The batches a query that comes now gets.
    fn query(h: &History) -> Vec<SampleBatch> {
        let Some(mut c) = h.cursor() else {
            return vec![];
        };
        std::iter::from_fn(|| c.next(h, "u", 3)).collect()
    }

    #[test]
    fn keeps_the_newest_seconds_in_order_and_replies_in_chunks() {
        let mut h = History::new(2.5, 1000.0);
        let reserved = h.ring.capacity();
        assert!(h.is_empty() && reserved >= 2500);
        for k in 0..100 {
            h.push(&samples(k * 50, 50));
        }
        assert_eq!(h.len(), 2500);
        assert_eq!(h.span(), Some((2500, 4999)));
        let b = query(&h);
        assert_eq!(
            b.iter().map(|b| b.samples.len()).collect::<Vec<_>>(),
            [1000, 1000, 500]
        );
        let seqs: Vec<u64> = b
            .iter()
            .flat_map(|b| b.samples.iter().map(|s| s.seq))
            .collect();
        assert_eq!(seqs, (2500..5000).collect::<Vec<_>>());
        assert!(b.iter().all(|b| b.unit == "u" && b.dropped_total == 3));
        assert_eq!(h.ring.capacity(), reserved);
    }

    #[test]
    fn a_query_answered_while_samples_come_gives_each_once_up_to_where_it_began() {
        // Between two batches of a reply the publisher pushes more and the oldest go: the
        // reply goes on from where it was (what was forgotten meanwhile is skipped), each
        // sample once, in order, and ends at the newest sample of when it began.
        let mut h = History::new(2.5, 1000.0);
        h.push(&samples(0, 2500));
        let mut c = h.cursor().expect("cursor");
        let first = c.next(&h, "u", 0).expect("first");
        h.push(&samples(2500, 1200));
        let mut seqs: Vec<u64> = first.samples.iter().map(|s| s.seq).collect();
        while let Some(b) = c.next(&h, "u", 0) {
            seqs.extend(b.samples.iter().map(|s| s.seq));
        }
        let want: Vec<u64> = (0..1000).chain(1200..2500).collect();
        assert_eq!(seqs, want);
    }

    #[test]
    fn zero_seconds_keeps_nothing() {
        let mut h = History::new(0.0, 1000.0);
        h.push(&samples(0, 10));
        assert!(h.is_empty());
        assert_eq!(h.span(), None);
        assert!(query(&h).is_empty());
    }
}
