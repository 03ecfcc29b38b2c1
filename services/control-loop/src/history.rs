//! The loop's recent past: the last `loop.history_s` seconds of published samples, kept by
//! the publishing task (never the real-time thread) and served on `bws/<unit>/loop/history`.
//!
//! A viewer that starts, or restarts after a crash, asks for it first and records it ahead of
//! what it receives live: the samples published while no viewer ran are then in a recording
//! too. The ring's memory is reserved once ([`History::new`]); pushing never allocates.

use bws_messages::{Sample, SampleBatch, PROTOCOL_VERSION};
use std::collections::VecDeque;

/// Samples per reply of [`History::batches`].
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

    /// The kept samples as batches of at most [`REPLY_SAMPLES`], oldest first (the replies of a
    /// history query), each stamped with `unit` and the loop's dropped count.
    pub fn batches(&self, unit: &str, dropped_total: u64) -> Vec<SampleBatch> {
        let (a, b) = self.ring.as_slices();
        let all: Vec<Sample> = a.iter().chain(b).copied().collect();
        all.chunks(REPLY_SAMPLES)
            .map(|c| SampleBatch {
                version: PROTOCOL_VERSION,
                unit: unit.to_string(),
                dropped_total,
                samples: c.to_vec(),
                setpoints: Vec::new(),
            })
            .collect()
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

    #[test]
    fn keeps_the_newest_seconds_in_order_and_replies_in_chunks() {
        let mut h = History::new(2.5, 1000.0);
        let reserved = h.ring.capacity();
        assert!(h.is_empty() && reserved >= 2500);
        for k in 0..100 {
            h.push(&samples(k * 50, 50));
        }
        // 5000 published, the newest 2500 kept: seq 2500..5000.
        assert_eq!(h.len(), 2500);
        let b = h.batches("u", 3);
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
        // The ring reserved its memory at the start: pushing did not grow it.
        assert_eq!(h.ring.capacity(), reserved);
    }

    #[test]
    fn zero_seconds_keeps_nothing() {
        let mut h = History::new(0.0, 1000.0);
        h.push(&samples(0, 10));
        assert!(h.is_empty());
        assert!(h.batches("u", 0).is_empty());
    }
}
