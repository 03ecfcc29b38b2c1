//! The samples published before this viewer subscribed: the loop's last `loop.history_s`
//! seconds (`bws/<unit>/loop/history`), asked for once at start and recorded ahead of the
//! live samples, so that what was published while no viewer ran (a restart after a crash)
//! is in a recording too.
//!
//! The viewer subscribes first and asks second, so the history and the first live batches
//! overlap: [`Backfill::merge`] keeps each sample once, by its sequence number. A sample its
//! predecessor had already recorded is in both files (the same `seq`): every sample is
//! recorded at least once.

use bws_messages::Sample;

/// The history not yet recorded, and what of it was.
#[derive(Debug, Default)]
pub struct Backfill {
    pending: Option<Vec<Sample>>,
    /// The sequence numbers recorded from the history before any live sample came.
    recorded: Option<(u64, u64)>,
}

impl Backfill {
    /// The history as replied (sorted by sequence, each sample once).
    pub fn new(mut history: Vec<Sample>) -> Self {
        history.sort_by_key(|s| s.seq);
        history.dedup_by_key(|s| s.seq);
        Backfill {
            pending: (!history.is_empty()).then_some(history),
            recorded: None,
        }
    }

    /// Samples of the history still to record.
    pub fn pending(&self) -> usize {
        self.pending.as_ref().map_or(0, Vec::len)
    }

    /// What to record for a live batch: first the history up to the batch (once), then the
    /// batch without what the history already gave.
    pub fn merge(&mut self, mut live: Vec<Sample>) -> Vec<Sample> {
        if let Some((lo, hi)) = self.recorded {
            live.retain(|s| !(lo..=hi).contains(&s.seq));
            if live.first().is_some_and(|s| s.seq > hi) {
                self.recorded = None;
            }
        }
        let Some(mut history) = self.pending.take() else {
            return live;
        };
        match live.first() {
            // The live samples continue the history (or overlap it): the history up to them.
            Some(first) if first.seq >= history[0].seq => history.retain(|s| s.seq < first.seq),
            // A loop that restarted since (its sequence began again): both, the history first.
            Some(_) => {}
            None => {
                self.recorded = Some((history[0].seq, history[history.len() - 1].seq));
            }
        }
        history.extend(live);
        history
    }

    /// The history alone, when no live sample came to merge it with (a loop that publishes
    /// nothing now); live samples it already holds are then left out by [`Backfill::merge`].
    pub fn flush(&mut self) -> Vec<Sample> {
        self.merge(Vec::new())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(from: u64, to: u64) -> Vec<Sample> {
        (from..to)
            .map(|seq| Sample::tracking(seq, seq as f64 * 1e-3, 20.0, 20.0))
            .collect()
    }

    fn seqs(v: &[Sample]) -> Vec<u64> {
        v.iter().map(|s| s.seq).collect()
    }

    #[test]
    fn the_history_overlapping_the_first_live_batches_is_recorded_once() {
        // Subscribed at seq 900, the history replied up to 1049: 900..1050 came both ways.
        let mut shuffled = run(0, 1050);
        shuffled.reverse();
        let mut b = Backfill::new(shuffled);
        assert_eq!(b.pending(), 1050);
        let first = b.merge(run(900, 950));
        assert_eq!(seqs(&first), (0..950).collect::<Vec<_>>());
        assert_eq!(b.pending(), 0);
        // Later batches pass unchanged.
        assert_eq!(
            seqs(&b.merge(run(950, 1000))),
            (950..1000).collect::<Vec<_>>()
        );
    }

    #[test]
    fn a_history_flushed_before_any_live_sample_is_not_recorded_again() {
        let mut b = Backfill::new(run(0, 100));
        assert_eq!(seqs(&b.flush()), (0..100).collect::<Vec<_>>());
        assert!(b.flush().is_empty());
        // The first live batch overlaps what was flushed: only the new samples.
        assert_eq!(seqs(&b.merge(run(90, 120))), (100..120).collect::<Vec<_>>());
        // Then nothing is filtered any more: a restarted loop's seq 0.. is recorded.
        assert_eq!(seqs(&b.merge(run(0, 10))), (0..10).collect::<Vec<_>>());
    }

    #[test]
    fn a_restarted_loop_keeps_both_and_no_history_changes_nothing() {
        let mut b = Backfill::new(run(5000, 5100));
        assert_eq!(seqs(&b.merge(run(0, 10))).len(), 110);
        let mut none = Backfill::new(Vec::new());
        assert_eq!(none.pending(), 0);
        assert_eq!(seqs(&none.merge(run(3, 6))), [3, 4, 5]);
        assert!(none.flush().is_empty());
    }
}
