//! The `io_node` hardware: the loop's side of the I/O node protocol ([`bws_messages::io`]).
//!
//! The Zenoh reading callback decodes each frame and hands it, stamped with its arrival time,
//! to the real-time thread through a bounded lock-free queue ([`IoLink::readings`]; a full
//! queue drops its oldest). Each period [`IoNodeHardware::read`] takes everything that
//! arrived, in order, into the [`LinkMonitor`] and uses the newest reading. The loop runs on
//! its own clock (the default, and the only mode): it keeps its fixed rate and its timing
//! statistics whatever the node does, and a node that goes silent is seen by the loop's clock
//! as a stale reading within `io.max_reading_age_ms` — a loop clocked by the node's readings
//! would stop, and stop judging, exactly when the node fails. The longest interval between
//! two arrivals is reported with its split ([`io::PathClock`]): how far apart the node made
//! the two readings, and how much longer than the fastest the later one took on its way.
//!
//! A stale reading, a sequence gap beyond `io.max_missed` or the node's "sensor" fault bit is
//! a sensor fault (the reading is given to the engine as non-finite: `SENSOR_FAULT`, 0 V, the
//! winch holds); the node's "drive" bit, or its watchdog tripping on this loop's commands, is
//! a hardware fault (`HARDWARE_FAULT`, 0 V). A watchdog bit left from a previous loop
//! instance (another session) is not: a loop that restarts under load adopts the force the
//! node held. A reading older than `io.command_hold_ms` (but not yet stale) is marked
//! [`Reading::late`]: the engine does not control on it and holds (0 V) until a newer one. [`IoNodeHardware::write`] queues the command for the sender thread
//! ([`run_sender`]) and wakes it (`unpark`: an atomic and at most one futex wake, never a
//! wait), which publishes the newest command on Zenoh.

use crate::timing::Histogram;
use bws_hardware::rt;
use bws_hardware::{Hardware, Reading};
use bws_messages::io::{self, channels, faults, DriveCommand, LinkFault, LinkMonitor, NO_LATENCY};
use bws_messages::IoLinkStats;
use crossbeam_queue::ArrayQueue;
use std::sync::atomic::{AtomicBool, AtomicU16, AtomicU32, AtomicU64, AtomicU8, Ordering::*};
use std::sync::{Arc, Mutex, OnceLock};

/// Readings that may wait for the real-time thread (at 1 kHz, 64 ms of them).
pub const READINGS_CAPACITY: usize = 64;

/// What the Zenoh side and the real-time thread share.
pub struct IoLink {
    /// Decoded readings with their arrival time (CLOCK_MONOTONIC ns), in arrival order.
    pub readings: ArrayQueue<(io::Reading, u64)>,
    /// Commands for the sender (a full queue drops its oldest).
    pub commands: ArrayQueue<DriveCommand>,
    /// The sender thread, woken after each command.
    pub sender: OnceLock<std::thread::Thread>,
    /// The sender stops when this is set.
    pub stop: AtomicBool,
    /// This loop instance's session (random, never 0).
    pub session: u32,
    /// Frames that did not decode.
    pub malformed: AtomicU64,
    /// Readings dropped because the queue was full.
    pub overflow: AtomicU64,
    /// Reading age at use.
    pub age: Histogram,
    /// The node's reading-to-command round trip.
    pub round_trip: Histogram,
    received: AtomicU64,
    missed: AtomicU64,
    out_of_order: AtomicU64,
    commands_total: AtomicU64,
    superseded: AtomicU64,
    stale_periods: AtomicU64,
    gap_events: AtomicU64,
    watchdog_periods: AtomicU64,
    late_periods: AtomicU64,
    /// The latest arrival (CLOCK_MONOTONIC ns, 0: none yet), and the longest interval between
    /// two readings' arrivals: over the link's life and since the last [`IoLink::stats`].
    last_arrival_ns: AtomicU64,
    arrival_gap_max_ns: AtomicU64,
    arrival_gap_recent_ns: AtomicU64,
    /// Of each of the two longest gaps: the node's gap (µs, high 32 bits) and the path's
    /// delay (µs, low 32 bits) of the reading that ended it ([`io::PathClock`]).
    arrival_gap_max_split: AtomicU64,
    arrival_gap_recent_split: AtomicU64,
    /// The path's floor, kept by the reading callback (the only one to lock it).
    path: Mutex<io::PathClock>,
    node_faults: AtomicU16,
    last_fault: AtomicU8,
    /// The simulated world's latest truth (`bws/<unit>/sim/truth`): force and harness height
    /// as two `f32`s in one word, and the reading it belongs to (written after the word).
    truth: AtomicU64,
    truth_seq: AtomicU32,
}

/// A link fault as an atomic's value: 0 none, else its place in [`LinkFault::ALL`] + 1.
fn fault_code(f: LinkFault) -> u8 {
    LinkFault::ALL
        .iter()
        .position(|&g| g == f)
        .map_or(0, |i| i as u8 + 1)
}

fn fault_name(code: u8) -> &'static str {
    (code as usize)
        .checked_sub(1)
        .and_then(|i| LinkFault::ALL.get(i))
        .map_or("", |f| f.name())
}

/// A gap's split word as (node's gap, path's delay), µs.
fn split_us(word: u64) -> (f64, f64) {
    ((word >> 32) as f64, (word & 0xffff_ffff) as f64)
}

/// A session number for a new loop instance: never 0, different at each start.
pub fn new_session() -> u32 {
    let t = rt::monotonic_ns() ^ (u64::from(std::process::id()) << 32);
    // SplitMix64 finalizer: consecutive starts give unrelated sessions.
    let mut z = t.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    ((z ^ (z >> 31)) as u32).max(1)
}

impl IoLink {
    /// A link for the loop instance `session`.
    pub fn new(session: u32) -> Self {
        IoLink {
            readings: ArrayQueue::new(READINGS_CAPACITY),
            commands: ArrayQueue::new(8),
            sender: OnceLock::new(),
            stop: AtomicBool::new(false),
            session,
            malformed: AtomicU64::new(0),
            overflow: AtomicU64::new(0),
            age: Histogram::default(),
            round_trip: Histogram::default(),
            received: AtomicU64::new(0),
            missed: AtomicU64::new(0),
            out_of_order: AtomicU64::new(0),
            commands_total: AtomicU64::new(0),
            superseded: AtomicU64::new(0),
            stale_periods: AtomicU64::new(0),
            gap_events: AtomicU64::new(0),
            watchdog_periods: AtomicU64::new(0),
            late_periods: AtomicU64::new(0),
            node_faults: AtomicU16::new(0),
            last_fault: AtomicU8::new(0),
            last_arrival_ns: AtomicU64::new(0),
            arrival_gap_max_ns: AtomicU64::new(0),
            arrival_gap_recent_ns: AtomicU64::new(0),
            arrival_gap_max_split: AtomicU64::new(0),
            arrival_gap_recent_split: AtomicU64::new(0),
            path: Mutex::new(io::PathClock::default()),
            truth: AtomicU64::new(0),
            truth_seq: AtomicU32::new(0),
        }
    }

    /// The Zenoh callback's part: decodes a frame and queues it with its arrival time.
    pub fn deliver(&self, bytes: &[u8]) -> Result<(), io::FrameError> {
        let r = io::Reading::decode(bytes).inspect_err(|_| {
            self.malformed.fetch_add(1, Relaxed);
        })?;
        self.arrived(&r, rt::monotonic_ns());
        Ok(())
    }

    /// Queues decoded reading `r`, arrived at `at_ns`, and measures the interval since the
    /// one before: a link that stalls shows here whether or not it loses readings, and each
    /// longest interval is kept with its split into the node's part and the path's.
    fn arrived(&self, r: &io::Reading, at_ns: u64) {
        let split = match self.path.lock() {
            Ok(mut p) => {
                let a = p.observe(at_ns, r.node_time_us);
                (a.node_gap_us.min(u32::MAX.into()) << 32) | a.path_us.min(u32::MAX.into())
            }
            Err(_) => 0,
        };
        let before = self.last_arrival_ns.swap(at_ns, Relaxed);
        if before != 0 {
            let gap = at_ns.saturating_sub(before);
            for (longest, its_split) in [
                (&self.arrival_gap_max_ns, &self.arrival_gap_max_split),
                (&self.arrival_gap_recent_ns, &self.arrival_gap_recent_split),
            ] {
                if longest.fetch_max(gap, Relaxed) < gap {
                    its_split.store(split, Relaxed);
                }
            }
        }
        if self.readings.force_push((*r, at_ns)).is_some() {
            self.overflow.fetch_add(1, Relaxed);
        }
    }

    /// Takes a truth frame of the simulated world (`bws/<unit>/sim/truth`).
    pub fn deliver_truth(&self, bytes: &[u8]) -> Result<(), String> {
        let t = bws_messages::TruthFrame::decode(bytes)?;
        let word = (u64::from(t.force_n.to_bits()) << 32) | u64::from(t.harness_m.to_bits());
        self.truth.store(word, Release);
        self.truth_seq.store(t.seq, Release);
        Ok(())
    }

    /// The world's truth of reading `seq` (or of the one before it: the frame follows its
    /// reading), if a simulated node publishes it.
    pub fn truth_of(&self, seq: u32) -> Option<bws_hardware::Truth> {
        let s1 = self.truth_seq.load(Acquire);
        let word = self.truth.load(Acquire);
        let s2 = self.truth_seq.load(Acquire);
        if s1 != s2 || word == 0 || seq.wrapping_sub(s1) > 1 {
            return None;
        }
        let force_n = f64::from(f32::from_bits((word >> 32) as u32));
        let harness_m = f64::from(f32::from_bits(word as u32));
        (force_n.is_finite() && harness_m.is_finite())
            .then_some(bws_hardware::Truth { force_n, harness_m })
    }

    /// The statistics now (the recent arrival gap: since the last call, which starts a new
    /// interval; the loop's statistics publisher is the one caller).
    pub fn stats(&self) -> IoLinkStats {
        let p50 = self.round_trip.quantile_us(0.5);
        let p99 = self.round_trip.quantile_us(0.99);
        let max_split = self.arrival_gap_max_split.load(Relaxed);
        let recent_split = self.arrival_gap_recent_split.swap(0, Relaxed);
        IoLinkStats {
            readings: self.received.load(Relaxed),
            missed: self.missed.load(Relaxed),
            out_of_order: self.out_of_order.load(Relaxed),
            malformed: self.malformed.load(Relaxed),
            reading_age_p50_us: self.age.quantile_us(0.5),
            reading_age_p99_us: self.age.quantile_us(0.99),
            reading_age_max_us: self.age.max_ns() as f64 / 1000.0,
            round_trip_p50_us: p50,
            round_trip_p99_us: p99,
            round_trip_max_us: self.round_trip.max_ns() as f64 / 1000.0,
            round_trip_jitter_us: p99 - p50,
            commands: self.commands_total.load(Relaxed),
            commands_superseded: self.superseded.load(Relaxed),
            stale_periods: self.stale_periods.load(Relaxed),
            gap_events: self.gap_events.load(Relaxed),
            watchdog_periods: self.watchdog_periods.load(Relaxed),
            late_periods: self.late_periods.load(Relaxed),
            arrival_gap_max_us: self.arrival_gap_max_ns.load(Relaxed) as f64 / 1000.0,
            arrival_gap_recent_max_us: self.arrival_gap_recent_ns.swap(0, Relaxed) as f64 / 1000.0,
            arrival_gap_max_node_us: split_us(max_split).0,
            arrival_gap_max_path_us: split_us(max_split).1,
            arrival_gap_recent_node_us: split_us(recent_split).0,
            arrival_gap_recent_path_us: split_us(recent_split).1,
            node_faults: self.node_faults.load(Relaxed),
            last_fault: fault_name(self.last_fault.load(Relaxed)).into(),
        }
    }
}

/// The loop's hardware when it is a remote I/O node.
pub struct IoNodeHardware {
    link: Arc<IoLink>,
    monitor: LinkMonitor,
    counts_per_rev: u32,
    /// Unwrapped encoder count (the node's i32 wraps).
    encoder: Option<(i32, i64)>,
    answers: u32,
    seq: u32,
    last_latency_seq: u32,
    /// A reading older than this is not controlled on: the command is 0 V until a newer one.
    hold_ns: u64,
    /// This period's reading is older than `hold_ns` (or none is usable).
    late: bool,
    /// The (seq, node time) of the reading returned last.
    last_used: Option<(u32, u64)>,
}

impl IoNodeHardware {
    /// The hardware on `link`, with the link limits of `[io]`.
    pub fn new(link: Arc<IoLink>, io: &bws_config::IoConfig) -> Self {
        let session = link.session;
        IoNodeHardware {
            link,
            monitor: LinkMonitor::new((io.max_reading_age_ms * 1e6) as u64, io.max_missed, session),
            counts_per_rev: io.encoder_counts_per_rev,
            encoder: None,
            answers: 0,
            seq: 0,
            last_latency_seq: 0,
            hold_ns: (io.command_hold_ms * 1e6) as u64,
            late: true,
            last_used: None,
        }
    }

    fn angle_rad(&mut self, count: i32) -> f64 {
        let total = match self.encoder {
            Some((prev, total)) => total + i64::from(count.wrapping_sub(prev)),
            None => i64::from(count),
        };
        self.encoder = Some((count, total));
        total as f64 * std::f64::consts::TAU / f64::from(self.counts_per_rev)
    }

    /// Reads at CLOCK_MONOTONIC `now_ns` (the real-time thread passes the clock; tests their
    /// own).
    pub fn read_at(&mut self, now_ns: u64) -> Reading {
        let l = &*self.link;
        while let Some((r, at)) = l.readings.pop() {
            self.monitor.offer(r, at);
        }
        l.received.store(self.monitor.received, Relaxed);
        l.missed.store(self.monitor.missed, Relaxed);
        l.out_of_order.store(self.monitor.out_of_order, Relaxed);
        let checked = self.monitor.check(now_ns).map(|(r, age)| (*r, age));
        let fault = checked.as_ref().err().copied();
        if let Some(f) = fault {
            l.last_fault.store(fault_code(f), Relaxed);
        }
        self.late = !matches!(checked, Ok((_, age)) if age <= self.hold_ns);
        if self.late {
            l.late_periods.fetch_add(1, Relaxed);
        }
        let r = match checked {
            Ok((r, age)) => {
                l.age.record(age);
                r
            }
            Err(f) => {
                match f {
                    LinkFault::Gap => l.gap_events.fetch_add(1, Relaxed),
                    LinkFault::Watchdog => l.watchdog_periods.fetch_add(1, Relaxed),
                    LinkFault::Stale | LinkFault::NoReading => {
                        l.stale_periods.fetch_add(1, Relaxed)
                    }
                };
                match (f, self.monitor.latest()) {
                    // The node's reading is fresh but it no longer drives this loop's commands.
                    (LinkFault::Watchdog, Some(r)) => *r,
                    _ => {
                        return Reading {
                            force_n: f64::NAN,
                            ..Default::default()
                        }
                    }
                }
            }
        };
        l.node_faults.store(r.faults, Relaxed);
        self.answers = r.seq;
        let since_last_s = self.last_used.map(|(seq, t_us)| {
            if seq == r.seq {
                0.0
            } else {
                r.node_time_us.saturating_sub(t_us) as f64 * 1e-6
            }
        });
        self.last_used = Some((r.seq, r.node_time_us));
        if r.command_session == l.session
            && r.latency_us != NO_LATENCY
            && r.command_seq != self.last_latency_seq
        {
            self.last_latency_seq = r.command_seq;
            l.round_trip.record(u64::from(r.latency_us) * 1000);
        }
        let sensor_ok = r.faults & faults::SENSOR == 0;
        let truth = l.truth_of(r.seq);
        Reading {
            force_n: if sensor_ok {
                f64::from(r.force_n)
            } else {
                f64::NAN
            },
            fault: r.faults & faults::DRIVE != 0 || fault == Some(LinkFault::Watchdog),
            motor_angle_rad: (r.channels & channels::ENCODER != 0 && self.counts_per_rev > 0)
                .then(|| self.angle_rad(r.encoder_count)),
            drive_force_n: (r.channels & channels::DRIVE_FORCE != 0)
                .then_some(f64::from(r.drive_force_n)),
            truth,
            since_last_s,
            late: self.late,
        }
    }
}

impl Hardware for IoNodeHardware {
    fn read(&mut self, _t_s: f64) -> Reading {
        self.read_at(rt::monotonic_ns())
    }

    fn write(&mut self, command_v: f64) {
        self.seq = self.seq.wrapping_add(1).max(1);
        let c = DriveCommand {
            flags: if command_v == 0.0 {
                io::command_flags::HOLD
            } else {
                0
            },
            session: self.link.session,
            seq: self.seq,
            answers: self.answers,
            command_v: command_v as f32,
        };
        self.link.commands_total.fetch_add(1, Relaxed);
        if self.link.commands.force_push(c).is_some() {
            self.link.superseded.fetch_add(1, Relaxed);
        }
        if let Some(t) = self.link.sender.get() {
            t.unpark();
        }
    }

    fn name(&self) -> &'static str {
        "io-node"
    }
}

/// The sender thread's body: publishes the newest queued command each time it is woken (and
/// at least every 100 ms to notice `stop`), with `put` (any sink: Zenoh in the service,
/// a vector in tests). Commands replaced by a newer one before they went out are counted.
pub fn run_sender(link: &IoLink, mut put: impl FnMut(&[u8])) {
    rt::drain_when_woken(&link.stop, || {
        let mut newest = None;
        while let Some(c) = link.commands.pop() {
            if newest.replace(c).is_some() {
                link.superseded.fetch_add(1, Relaxed);
            }
        }
        if let Some(c) = newest {
            put(&c.encode());
        }
    })
}

/// The Zenoh side of the link while the loop runs: the reading subscriber, the command
/// sender thread and the task that keeps Zenoh's link threads at `io.link_fifo_priority`.
pub struct IoSide {
    link: Arc<IoLink>,
    _readings: zenoh::pubsub::Subscriber<()>,
    _truth: zenoh::pubsub::Subscriber<()>,
    sender: Option<std::thread::JoinHandle<()>>,
    raiser: Option<tokio::task::JoinHandle<()>>,
}

/// Subscribes to the node's readings, starts the command sender and waits for the node's
/// first reading (`io.connect_timeout_s`): the hardware is open only once the node is heard.
pub async fn connect(
    session: &zenoh::Session,
    cfg: &bws_config::Config,
    link: Arc<IoLink>,
) -> anyhow::Result<IoSide> {
    use anyhow::{anyhow, bail};
    let unit = &cfg.loop_.unit;
    let l = link.clone();
    let reading_key = io::reading_key(unit);
    let readings = session
        .declare_subscriber(&reading_key)
        .callback(move |s| {
            if let Err(e) = l.deliver(&s.payload().to_bytes()) {
                // The first few are logged; all are counted in the statistics.
                if l.malformed.load(Relaxed) <= 3 {
                    tracing::warn!("control-loop: ignored I/O node reading: {e}");
                }
            }
        })
        .await
        .map_err(|e| anyhow!("subscribing to {reading_key}: {e}"))?;
    // The simulated world's truth, when the node is bws-sea-node (a real node sends none).
    let l = link.clone();
    let truth_key = bws_messages::keys::sim_truth(unit);
    let truth = session
        .declare_subscriber(&truth_key)
        .callback(move |s| {
            if let Err(e) = l.deliver_truth(&s.payload().to_bytes()) {
                tracing::debug!("control-loop: ignored truth frame: {e}");
            }
        })
        .await
        .map_err(|e| anyhow!("subscribing to {truth_key}: {e}"))?;
    let publisher = session
        .declare_publisher(io::command_key(unit))
        .priority(bws_bus::CONTROL_PRIORITY)
        .express(true)
        .congestion_control(zenoh::qos::CongestionControl::Drop)
        .await
        .map_err(|e| anyhow!("declaring {}: {e}", io::command_key(unit)))?;
    let l = link.clone();
    // Just below the loop's own priority: a command waits for nothing but the loop itself.
    let prio = (cfg.loop_.sched_fifo_priority - 1).max(0);
    let sender = std::thread::Builder::new()
        .name("bws-io-sender".into())
        .spawn(move || {
            use zenoh::Wait;
            if prio > 0 {
                for r in rt::apply_to_current_thread(prio, None, None).refused {
                    tracing::warn!("control-loop: I/O sender real-time request refused: {r}");
                }
            }
            run_sender(&l, |b| {
                if let Err(e) = publisher.put(b.to_vec()).wait() {
                    tracing::warn!("control-loop: I/O command not sent: {e}");
                }
            })
        })?;
    let _ = link.sender.set(sender.thread().clone());
    let mut side = IoSide {
        link: link.clone(),
        _readings: readings,
        _truth: truth,
        sender: Some(sender),
        raiser: None,
    };
    let t0 = std::time::Instant::now();
    let timeout = std::time::Duration::from_secs_f64(cfg.io.connect_timeout_s);
    while link.readings.is_empty() {
        if t0.elapsed() > timeout {
            side.close();
            bail!(
                "no reading from the I/O node on {reading_key} within {} s \
                 (io.connect_timeout_s): is the node running and connected to this loop \
                 (zenoh.io_node_listen, --connect)?",
                cfg.io.connect_timeout_s
            );
        }
        tokio::time::sleep(std::time::Duration::from_millis(2)).await;
    }
    // The link is up: its threads are raised before the loop controls on it, and a task
    // raises any made later.
    let mut threads =
        bws_service::link_threads::LinkThreads::new(cfg.io.link_fifo_priority, "control-loop");
    threads.pass();
    side.raiser = Some(tokio::spawn(threads.run()));
    Ok(side)
}

impl IoSide {
    /// Stops the sender after it has published the last queued command (the loop's final
    /// 0 V), and unsubscribes.
    pub fn close(mut self) {
        if let Some(r) = self.raiser.take() {
            r.abort();
        }
        self.link.stop.store(true, Release);
        if let Some(t) = self.sender.take() {
            t.thread().unpark();
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn io_cfg() -> bws_config::IoConfig {
        bws_config::IoConfig::default()
    }

    fn frame(seq: u32, force: f32, faults: u16, session: u32) -> Vec<u8> {
        io::Reading {
            channels: channels::ENCODER | channels::DRIVE_FORCE,
            faults,
            seq,
            node_time_us: u64::from(seq) * 1000,
            raw: 0,
            force_n: force,
            encoder_count: (i32::MAX - 1).wrapping_add(seq as i32 % 4),
            velocity_rad_s: 0.0,
            drive_force_n: force,
            output_v: 0.0,
            command_session: session,
            command_seq: seq,
            latency_us: 700,
        }
        .encode()
        .to_vec()
    }

    #[test]
    fn the_longest_interval_between_arrivals_is_kept_for_life_and_per_report() {
        let link = IoLink::new(5);
        let r = |seq| io::Reading::decode(&frame(seq, 100.0, 0, 5)).expect("frame");
        link.arrived(&r(1), 1_000_000_000);
        assert_eq!(
            link.stats().arrival_gap_max_us,
            0.0,
            "one arrival: no interval"
        );
        link.arrived(&r(2), 1_001_000_000);
        link.arrived(&r(3), 1_101_000_000);
        link.arrived(&r(4), 1_102_000_000);
        let s = link.stats();
        assert_eq!(
            (s.arrival_gap_max_us, s.arrival_gap_recent_max_us),
            (100_000.0, 100_000.0)
        );
        // The node made readings 2 and 3 1 ms apart (its clock: seq ms); reading 3 spent
        // 99 ms more than the fastest on its way.
        assert_eq!(
            (s.arrival_gap_max_node_us, s.arrival_gap_max_path_us),
            (1_000.0, 99_000.0),
            "the gap was the path's"
        );
        assert_eq!(
            (s.arrival_gap_recent_node_us, s.arrival_gap_recent_path_us),
            (1_000.0, 99_000.0)
        );
        link.arrived(&r(5), 1_103_500_000);
        let s = link.stats();
        assert_eq!(
            (s.arrival_gap_max_us, s.arrival_gap_recent_max_us),
            (100_000.0, 1_500.0),
            "a new report: the recent interval starts again, the life's stays"
        );
        assert_eq!(
            (s.arrival_gap_max_node_us, s.arrival_gap_max_path_us),
            (1_000.0, 99_000.0),
            "the life's split stays with the life's gap"
        );
        assert_eq!(
            (s.arrival_gap_recent_node_us, s.arrival_gap_recent_path_us),
            (1_000.0, 99_500.0)
        );
        // Reading 200 is made 195 ms after reading 5 and is on the path's floor again: the
        // node's own lateness.
        link.arrived(&r(200), 1_199_000_000);
        let s = link.stats();
        assert_eq!(
            (s.arrival_gap_recent_node_us, s.arrival_gap_recent_path_us),
            (195_000.0, 0.0),
            "the gap was the node's"
        );
        assert_eq!(link.readings.len(), 6, "every reading is queued");
    }

    #[test]
    fn fresh_readings_are_used_and_a_stale_one_is_a_sensor_fault() {
        let link = Arc::new(IoLink::new(5));
        let mut hw = IoNodeHardware::new(link.clone(), &io_cfg());
        assert!(
            hw.read_at(0).force_n.is_nan(),
            "no reading yet: not a force"
        );
        link.deliver(&frame(1, 200.0, 0, 5)).expect("frame");
        let now = rt::monotonic_ns();
        let r = hw.read_at(now);
        assert_eq!(
            (r.force_n, r.fault, r.drive_force_n),
            (200.0, false, Some(200.0))
        );
        assert!(r.motor_angle_rad.is_some());
        // 10 ms later (io.max_reading_age_ms) nothing new arrived: stale.
        assert!(hw.read_at(now + 10_000_001).force_n.is_nan());
        let s = link.stats();
        assert_eq!(
            (s.readings, s.stale_periods, s.last_fault.as_str()),
            (1, 2, "stale")
        );
        // (1 µs histogram bins)
        assert!(
            (s.round_trip_p50_us - 700.0).abs() <= 1.0,
            "the node's round trip: {s:?}"
        );
    }

    #[test]
    fn the_simulated_worlds_truth_joins_its_own_reading_only() {
        let link = Arc::new(IoLink::new(5));
        let mut hw = IoNodeHardware::new(link.clone(), &io_cfg());
        let now = rt::monotonic_ns();
        link.deliver(&frame(1, 100.0, 0, 5)).expect("frame");
        assert_eq!(hw.read_at(now).truth, None, "a real node sends none");
        let t = |seq, force_n| bws_messages::TruthFrame {
            seq,
            force_n,
            harness_m: -0.07,
        };
        link.deliver_truth(&t(2, 101.5).encode()).expect("truth");
        link.deliver(&frame(2, 100.0, 0, 5)).expect("frame");
        let got = hw.read_at(now).truth.expect("the truth of reading 2");
        assert_eq!(got.force_n, 101.5);
        assert!((got.harness_m + 0.07).abs() < 1e-6);
        // One period behind is still its reading's; older is not.
        link.deliver(&frame(3, 100.0, 0, 5)).expect("frame");
        assert!(hw.read_at(now).truth.is_some());
        link.deliver(&frame(4, 100.0, 0, 5)).expect("frame");
        assert_eq!(hw.read_at(now).truth, None);
        assert!(link.deliver_truth(&[0; 5]).is_err());
    }

    #[test]
    fn a_gap_the_node_watchdog_and_the_nodes_faults_hold() {
        let link = Arc::new(IoLink::new(5));
        let mut hw = IoNodeHardware::new(link.clone(), &io_cfg());
        link.deliver(&frame(1, 100.0, 0, 5)).expect("frame");
        let now = rt::monotonic_ns();
        assert!(hw.read_at(now).force_n.is_finite());
        // Six readings missing (io.max_missed = 5): a gap, reported in this period.
        link.deliver(&frame(8, 100.0, 0, 5)).expect("frame");
        assert!(hw.read_at(now).force_n.is_nan());
        assert_eq!(link.stats().gap_events, 1);
        // The node's watchdog on this loop's commands: a hardware fault, the force still read.
        link.deliver(&frame(9, 100.0, faults::WATCHDOG, 5))
            .expect("frame");
        let r = hw.read_at(now);
        assert!(r.fault && r.force_n == 100.0);
        // Left over from a previous loop (session 4): no fault, the held force is adopted.
        link.deliver(&frame(10, 100.0, faults::WATCHDOG, 4))
            .expect("frame");
        assert!(!hw.read_at(now).fault);
        // The node's own bits.
        link.deliver(&frame(11, 100.0, faults::SENSOR, 5))
            .expect("frame");
        assert!(hw.read_at(now).force_n.is_nan());
        link.deliver(&frame(12, 100.0, faults::DRIVE, 5))
            .expect("frame");
        assert!(hw.read_at(now).fault);
        // Malformed frames are counted and never used.
        assert!(link.deliver(&[1, 2, 3]).is_err());
        assert_eq!(link.stats().malformed, 1);
    }

    #[test]
    fn a_reading_older_than_the_hold_time_is_marked_late() {
        let link = Arc::new(IoLink::new(5));
        let mut hw = IoNodeHardware::new(link.clone(), &io_cfg());
        link.deliver(&frame(1, 100.0, 0, 5)).expect("frame");
        let now = rt::monotonic_ns();
        assert!(!hw.read_at(now).late);
        // 6 ms later (io.command_hold_ms = 5) nothing new: still no fault, but late.
        let r = hw.read_at(now + 6_000_000);
        assert_eq!(
            (r.force_n, r.late, r.since_last_s),
            (100.0, true, Some(0.0))
        );
        assert_eq!(link.stats().late_periods, 1);
    }

    #[test]
    fn the_encoder_unwraps_across_the_i32_boundary() {
        let link = Arc::new(IoLink::new(5));
        let mut cfg = io_cfg();
        cfg.encoder_counts_per_rev = 4;
        let mut hw = IoNodeHardware::new(link, &cfg);
        let a0 = hw.angle_rad(i32::MAX);
        let a1 = hw.angle_rad(i32::MIN); // one count further
        assert!((a1 - a0 - std::f64::consts::TAU / 4.0).abs() < 1e-6);
    }

    #[test]
    fn commands_carry_the_session_sequence_and_the_reading_they_answer() {
        let link = Arc::new(IoLink::new(77));
        let mut hw = IoNodeHardware::new(link.clone(), &io_cfg());
        link.deliver(&frame(41, 50.0, 0, 0)).expect("frame");
        hw.read_at(rt::monotonic_ns());
        // Two commands before the sender runs: it publishes the newest only.
        hw.write(1.25);
        hw.write(0.0);
        let sent = Arc::new(std::sync::Mutex::new(Vec::new()));
        let (l, out) = (link.clone(), sent.clone());
        let t = std::thread::spawn(move || {
            run_sender(&l, |b| out.lock().expect("sink").push(b.to_vec()))
        });
        link.sender.set(t.thread().clone()).expect("once");
        t.thread().unpark();
        let t0 = std::time::Instant::now();
        while sent.lock().expect("sink").is_empty() && t0.elapsed().as_secs() < 10 {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        link.stop.store(true, Release);
        t.thread().unpark();
        t.join().expect("sender");
        let sent = sent.lock().expect("sink");
        let c = DriveCommand::decode(&sent[0]).expect("a command frame");
        assert_eq!((c.session, c.seq, c.answers, c.command_v), (77, 2, 41, 0.0));
        assert_eq!(c.flags, io::command_flags::HOLD);
        assert_eq!(link.stats().commands_superseded, 1);
        assert_eq!(link.stats().commands, 2);
    }
}
