//! Where a late reading's time went: to the node (it sampled late) or to the path (the node's
//! sender, Zenoh, the network, the loop's receive thread).
//!
//! The node stamps each reading with its own clock (`node_time_us`), the loop stamps its
//! arrival with its own; the two clocks have an unknown offset. The difference
//! `arrival − node_time` is that offset plus the reading's time on the path, so its smallest
//! value over a short window is the offset plus the path's fastest, and each reading's excess
//! over it is the time it spent on the path beyond the fastest. A gap between two arrivals is
//! then split exactly: the node's own gap (the difference of the two node times) plus the
//! change of path delay. A loop that sees its readings 11 ms apart can so say "the node made
//! them 1 ms apart; the second was 10 ms slower on its way" — a node that stalls and a network
//! that stalls want different mends.
//!
//! The window is [`FLOOR_WINDOW_NS`] of the loop's clock, and the floor is the smaller of the
//! current and the previous window's minimum, so a real node's clock drifting against the
//! loop's (100 ppm is 0.1 ms a second) moves the floor with it. A node clock that goes back
//! (a restarted node) starts the floor again. Pure: the arrival time is passed in.

/// The span of one window of the path's floor, in the loop's clock (ns).
pub const FLOOR_WINDOW_NS: u64 = 1_000_000_000;

/// How one reading arrived, relative to the one before it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Arrival {
    /// The node's clock from the previous reading to this one, µs (0 for the first, or after
    /// a node clock that went back).
    pub node_gap_us: u64,
    /// This reading's time on the path beyond the fastest of the last one to two windows, µs.
    pub path_us: u64,
}

/// The path's floor, from the readings' two time stamps.
#[derive(Debug, Clone, Default)]
pub struct PathClock {
    /// The previous reading's node time, µs.
    last_node_us: Option<u64>,
    /// Smallest `arrival_us − node_time_us` (wrapping) of the previous and the current window.
    prev_min: Option<i64>,
    cur_min: Option<i64>,
    /// Where the current window began (the loop's clock, ns).
    window_start_ns: u64,
}

impl PathClock {
    /// A reading stamped `node_time_us` by the node arrived at `arrival_ns` (the loop's clock).
    pub fn observe(&mut self, arrival_ns: u64, node_time_us: u64) -> Arrival {
        let offset = (arrival_ns / 1000).wrapping_sub(node_time_us) as i64;
        let node_gap_us = match self.last_node_us {
            Some(before) if node_time_us >= before => node_time_us - before,
            Some(_) => {
                // The node's clock went back: a restarted node, a new offset.
                self.prev_min = None;
                self.cur_min = None;
                0
            }
            None => 0,
        };
        self.last_node_us = Some(node_time_us);
        if self.cur_min.is_none() && self.prev_min.is_none() {
            self.window_start_ns = arrival_ns;
        } else if arrival_ns.saturating_sub(self.window_start_ns) >= FLOOR_WINDOW_NS {
            self.prev_min = self.cur_min;
            self.cur_min = None;
            self.window_start_ns = arrival_ns;
        }
        self.cur_min = Some(self.cur_min.map_or(offset, |m| m.min(offset)));
        let floor = match (self.prev_min, self.cur_min) {
            (Some(p), Some(c)) => p.min(c),
            (p, c) => p.or(c).unwrap_or(offset),
        };
        Arrival {
            node_gap_us,
            path_us: offset.saturating_sub(floor).max(0) as u64,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn a_gap_is_split_into_the_nodes_part_and_the_paths() {
        // The node's clock is the loop's minus 5 s; readings every 1 ms take 200 µs to arrive.
        let mut p = PathClock::default();
        let node = |t_ns: u64| (t_ns - 5_000 * MS) / 1000;
        for k in 0..100u64 {
            let sent = 10_000 * MS + k * MS;
            let a = p.observe(sent + 200_000, node(sent));
            assert_eq!(a.path_us, 0, "a steady path is at its floor");
            assert_eq!(a.node_gap_us, if k == 0 { 0 } else { 1000 });
        }
        // Reading 100 is held 10 ms on the path: it arrives 11 ms after reading 99, made 1 ms
        // after it.
        let sent = 10_000 * MS + 100 * MS;
        let a = p.observe(sent + 200_000 + 10 * MS, node(sent));
        assert_eq!((a.node_gap_us, a.path_us), (1000, 10_000));
        // Reading 101 came right behind it (the path emptied).
        let a = p.observe(sent + MS + 200_000 + 10 * MS - 900_000, node(sent + MS));
        assert_eq!((a.node_gap_us, a.path_us), (1000, 9_100));
        // The node then sleeps 12 ms; the path is fast again: the gap is the node's.
        let sent = sent + 13 * MS;
        let a = p.observe(sent + 200_000, node(sent));
        assert_eq!((a.node_gap_us, a.path_us), (12_000, 0));
    }

    #[test]
    fn the_floor_follows_a_drifting_node_clock_and_a_restarted_node() {
        // The node's clock runs 100 ppm slow: over 10 s the offset grows by 1 ms. With the
        // floor of at most two 1 s windows, a steady path never reads over 0.2 ms slow.
        let mut p = PathClock::default();
        let mut worst = 0;
        for k in 0..10_000u64 {
            let loop_ns = 1_000 * MS + k * MS;
            let node_us = k * 1000 - k / 10;
            worst = worst.max(p.observe(loop_ns + 300_000, node_us).path_us);
        }
        assert!(
            worst <= 200,
            "a drifting clock read as a slow path: {worst} µs"
        );
        // A restarted node's clock starts again at 0: no node gap, and a new floor at once.
        let a = p.observe(1_011 * 1000 * MS, 0);
        assert_eq!(a, Arrival::default());
        let a = p.observe(1_011 * 1000 * MS + MS, 1000);
        assert_eq!((a.node_gap_us, a.path_us), (1000, 0));
    }

    #[test]
    fn a_reading_faster_than_the_floor_becomes_the_floor() {
        let mut p = PathClock::default();
        assert_eq!(p.observe(2 * MS, 0).path_us, 0);
        // 1 ms faster than the first: a new floor, not a negative delay.
        assert_eq!(p.observe(2 * MS, 1000).path_us, 0);
        assert_eq!(p.observe(4 * MS, 2000).path_us, 1000);
    }
}
