//! `bws-sea-node`: the simulated SEA and patient as their own process, an I/O node speaking the
//! I/O node protocol (`bws_messages::io`) over Zenoh, as a unit's microcontroller or DAQ host
//! would.
//!
//! A dedicated thread owns the physics clock: every node period (`io.node_rate_hz`) it takes the
//! commands that arrived, runs the command gate (watchdog `io.watchdog_ms`, clamp to
//! `±io.output_range_v`, the fresh-command rule), drives the simulated motor with the gate's
//! output for one period, and hands the reading (and the world's truth of it) to the sender
//! thread through a bounded lock-free queue, waking it (`unpark`): the sender, just below the
//! physics thread's priority, encodes and publishes every reading in order on
//! `bws/<unit>/io/reading`. The physics thread neither allocates nor waits on Zenoh; like the
//! loop, the process locks its memory (`loop.lock_memory`) before its threads exist. Patient events
//! and faults arrive as for the in-process simulation (`bws/<unit>/sim/patient`,
//! `.../sim/fault`), plus the link's own faults: `io_stall` (no readings for `duration_s`) and
//! `io_gap` (`magnitude` sequence numbers skipped once). Because the patient lives here, a
//! control loop that dies or restarts leaves the patient hanging in the harness, held by the
//! node's watchdog, as on a real unit.
//!
//! Prints `{"event":"ready",...}` when it is up and publishing, and a `stopped` report (readings
//! sent, commands applied and refused, watchdog trips) on SIGINT/SIGTERM.

use anyhow::{anyhow, Context, Result};
use bws_hardware::rt;
use bws_hardware::Hardware;
use bws_messages::io::{self, channels, faults, CommandGate, NO_LATENCY};
use bws_sim::sea::{FaultKind, SimInputs, SimulatedSea};
use crossbeam_queue::ArrayQueue;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering::*};
use std::sync::Arc;

/// The service's command line: the common service flags and its own.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// `--config` and logging.
    #[command(flatten)]
    pub service: bws_service::ServiceArgs,
    /// The Zenoh flags (`--unit`, `--listen`, `--connect`, ...).
    #[command(flatten)]
    pub common: bws_bus::CommonArgs,
    /// Ask for no real-time scheduling for the physics thread or the link's threads, and no
    /// memory locking (overrides loop.sched_fifo_priority, io.link_fifo_priority and
    /// loop.lock_memory).
    #[arg(long)]
    pub no_rt: bool,
}

/// Counters the physics thread keeps for the report.
#[derive(Default)]
struct Counters {
    sent: AtomicU64,
    stalled: AtomicU64,
    applied: AtomicU64,
    refused: AtomicU64,
    malformed: AtomicU64,
    trips: AtomicU64,
    /// Readings the sender had not taken when the queue was full (the oldest is dropped: the
    /// loop sees a sequence gap).
    dropped: AtomicU64,
    /// Periods the thread woke a whole period or more after their deadline.
    late_wakes: AtomicU64,
    /// Since the watcher last looked: the latest wake-up after a deadline, and the longest
    /// publication of a period's reading and truth, ns.
    late_max_ns: AtomicU64,
    put_max_ns: AtomicU64,
    /// The same over the node's life: the windows' maxima, folded by whoever closes a window
    /// (the watcher, and the stop), never by the physics thread.
    worst_late_ns: AtomicU64,
    worst_put_ns: AtomicU64,
}

impl Counters {
    /// One period's wake-up, on the physics thread: `late_ns` after its deadline;
    /// `period_ns` tells a late wake-up.
    fn woke(&self, late_ns: u64, period_ns: u64) {
        if late_ns >= period_ns {
            self.late_wakes.fetch_add(1, Relaxed);
        }
        self.late_max_ns.fetch_max(late_ns, Relaxed);
    }

    /// One reading's publication, on the sender thread: from the physics thread's hand-over
    /// to the end of its `put`s, `put_ns`; `sent`: Zenoh took it.
    fn published(&self, put_ns: u64, sent: bool) {
        if sent {
            self.sent.fetch_add(1, Relaxed);
        }
        self.put_max_ns.fetch_max(put_ns, Relaxed);
    }

    /// Closes the window: its latest wake-up and longest publication, ns, folded into the
    /// life's worst.
    fn close_window(&self) -> (u64, u64) {
        let late = self.late_max_ns.swap(0, Relaxed);
        let put = self.put_max_ns.swap(0, Relaxed);
        self.worst_late_ns.fetch_max(late, Relaxed);
        self.worst_put_ns.fetch_max(put, Relaxed);
        (late, put)
    }

    /// What the watcher says of the time since it last looked (and starts a new window): the
    /// physics thread woke or published later than `limit_ns` (the loop holds 0 V on a
    /// reading older than `io.command_hold_ms`), so the loop saw its readings late.
    fn window_report(&self, limit_ns: u64) -> Option<String> {
        let (late, put) = self.close_window();
        (late > limit_ns || put > limit_ns).then(|| {
            format!(
                "the physics thread woke up to {:.1} ms after a deadline and published a \
                 period's reading in up to {:.1} ms (the loop holds beyond {:.1} ms)",
                late as f64 / 1e6,
                put as f64 / 1e6,
                limit_ns as f64 / 1e6
            )
        })
    }
}

/// Readings remembered for the round trip (the node time each was sent).
const SENT_RING: usize = 256;

/// Readings that may wait for the sender (at 1 kHz, 64 ms of them).
const OUTBOX_CAPACITY: usize = 64;

/// What the physics thread hands the sender: a period's reading, the world's truth of it, and
/// when it was handed over (CLOCK_MONOTONIC ns).
type Outgoing = (io::Reading, bws_messages::TruthFrame, u64);

/// The physics thread's side of the hand-over: queues a reading for the sender (a full queue
/// drops its oldest, counted) and wakes it (an atomic and at most one futex wake, never a
/// wait).
fn hand_over(
    outbox: &ArrayQueue<Outgoing>,
    sender: &std::thread::Thread,
    item: Outgoing,
    n: &Counters,
) {
    if outbox.force_push(item).is_some() {
        n.dropped.fetch_add(1, Relaxed);
    }
    sender.unpark();
}

/// The sender thread's body: publishes every queued reading, oldest first, with `put` (any
/// sink: Zenoh in the service, a vector in tests; true when the reading went out) each time
/// it is woken, and at least every 100 ms to notice `stop`; what is queued when `stop` is set
/// still goes out.
fn run_sender(
    outbox: &ArrayQueue<Outgoing>,
    stop: &AtomicBool,
    n: &Counters,
    mut put: impl FnMut(&io::Reading, &bws_messages::TruthFrame) -> bool,
) {
    rt::drain_when_woken(stop, || {
        while let Some((r, truth, handed_ns)) = outbox.pop() {
            let sent = put(&r, &truth);
            n.published(rt::monotonic_ns().saturating_sub(handed_ns), sent);
        }
    })
}

/// The node's state between periods, on the physics thread.
struct Node {
    sea: SimulatedSea,
    inputs: Arc<SimInputs>,
    gate: CommandGate,
    seq: u32,
    sent_us: [(u32, u64); SENT_RING],
    latency_us: u32,
    stall_until_us: u64,
    counts_per_rev: u32,
    raw_n_per_count: f64,
    dt_s: f64,
}

impl Node {
    fn new(cfg: &bws_config::Config) -> Result<Self> {
        let inputs = Arc::new(SimInputs::with_link());
        inputs.set(cfg.patient.mode);
        let dt_s = cfg.io.node_dt_s();
        // The world does not wait for a late node: the periods it skipped pass in the physics
        // (see `run`), whatever `sea.skipped_periods_pass` says for the loop's own simulation.
        let mut world = cfg.sea;
        world.skipped_periods_pass = true;
        let mut sea = SimulatedSea::new(
            &cfg.plant,
            world,
            cfg.patient,
            inputs.clone(),
            cfg.limits.sensor_range_m,
            dt_s,
        )?;
        // Periods the node itself skips: its drive holds a command no longer than it would.
        sea.set_command_hold(cfg.io.command_hold_ms / 1000.0);
        let res = cfg.sea.sensor_resolution_m * cfg.plant.spring_n_per_m;
        Ok(Node {
            sea,
            inputs,
            gate: CommandGate::new(
                (cfg.io.watchdog_ms * 1000.0) as u64,
                (cfg.io.command_hold_ms * 1000.0) as u64,
                cfg.io.output_range_v as f32,
                cfg.io.max_answer_lag,
            ),
            seq: 0,
            sent_us: [(0, 0); SENT_RING],
            latency_us: NO_LATENCY,
            stall_until_us: 0,
            counts_per_rev: cfg.io.encoder_counts_per_rev,
            raw_n_per_count: if res > 0.0 { res } else { 1e-3 },
            dt_s,
        })
    }

    /// A command that arrived at node time `at_us`.
    fn command(&mut self, c: &io::DriveCommand, at_us: u64, n: &Counters) {
        match self.gate.offer(c, at_us, self.seq) {
            Ok(()) => {
                n.applied.fetch_add(1, Relaxed);
                let (s, t) = self.sent_us[c.answers as usize % SENT_RING];
                if s == c.answers && t > 0 {
                    self.latency_us = at_us.saturating_sub(t).min(u64::from(u32::MAX - 1)) as u32;
                }
            }
            Err(r) => {
                let k = n.refused.fetch_add(1, Relaxed);
                if k < 5 {
                    tracing::warn!("bws-sea-node: command refused: {r:?} ({c:?})");
                }
            }
        }
    }

    /// The reading of the world's period `k` (the node's clock in whole periods, see `run`),
    /// taken at node time `now_us`: the reading to publish and the world's truth of it (None
    /// while stalled). The reading is stamped with its period's time, `k` periods: the world
    /// moved exactly that far since the last, also when `k` skipped periods (a late node),
    /// which the loop's detectors differentiate over (`since_last_s`; SAFETY row 60).
    fn period(&mut self, k: u64, now_us: u64) -> Option<(io::Reading, bws_messages::TruthFrame)> {
        while let Some(f) = self.inputs.take_link_fault() {
            let start = now_us + (f.delay_s * 1e6) as u64;
            match f.kind {
                FaultKind::IoStall => {
                    self.stall_until_us = start + (f.duration_s * 1e6) as u64;
                    tracing::info!("bws-sea-node: readings stall for {} s", f.duration_s);
                }
                FaultKind::IoGap => {
                    self.seq = self.seq.wrapping_add(f.magnitude.round() as u32);
                    tracing::info!("bws-sea-node: {} readings skipped", f.magnitude.round());
                }
                _ => {}
            }
        }
        self.seq = self.seq.wrapping_add(1);
        let v = self.gate.tick(now_us, self.seq);
        self.sea.write(f64::from(v));
        let r = self.sea.read(k as f64 * self.dt_s);
        let mut fault_bits = self.gate.faults();
        if r.fault {
            fault_bits |= faults::DRIVE;
        }
        if !r.force_n.is_finite() {
            fault_bits |= faults::SENSOR;
        }
        let mut ch = 0;
        let encoder_count = match r.motor_angle_rad {
            Some(a) if self.counts_per_rev > 0 => {
                ch |= channels::ENCODER;
                // The count wraps as an i32 register does.
                (a * f64::from(self.counts_per_rev) / std::f64::consts::TAU).round() as i64 as i32
            }
            _ => 0,
        };
        if r.drive_force_n.is_some() {
            ch |= channels::DRIVE_FORCE;
        }
        let (command_session, command_seq) = self.gate.last_applied().unwrap_or((0, 0));
        let reading = io::Reading {
            channels: ch,
            faults: fault_bits,
            seq: self.seq,
            node_time_us: (k as f64 * self.dt_s * 1e6).round() as u64,
            raw: if r.force_n.is_finite() {
                (r.force_n / self.raw_n_per_count).round() as i32
            } else {
                i32::MIN
            },
            force_n: r.force_n as f32,
            encoder_count,
            velocity_rad_s: 0.0,
            drive_force_n: r.drive_force_n.unwrap_or(0.0) as f32,
            output_v: v,
            command_session,
            command_seq,
            latency_us: self.latency_us,
        };
        if now_us < self.stall_until_us {
            return None;
        }
        self.sent_us[self.seq as usize % SENT_RING] = (self.seq, now_us.max(1));
        let truth = bws_messages::TruthFrame {
            seq: self.seq,
            force_n: r.truth.map_or(f32::NAN, |t| t.force_n as f32),
            harness_m: r.truth.map_or(f32::NAN, |t| t.harness_m as f32),
        };
        Some((reading, truth))
    }
}

/// Runs the service until a signal: the ready line once it is up, the stopped line at the end.
pub fn run(cli: Args) -> Result<()> {
    let (mut cfg, z) = bws_service::configure(
        cli.service.config.as_deref(),
        &cli.common,
        bws_config::Service::IoNode,
    )?;
    if cli.no_rt {
        cfg.loop_.sched_fifo_priority = 0;
        cfg.io.link_fifo_priority = 0;
        cfg.loop_.lock_memory = false;
    }
    // mlockall is process-wide: asked before the threads and buffers exist. A node whose
    // physics pages are swapped or not yet in memory stalls on a page fault, and the loop
    // holds on a stale link.
    let memory_locked = cfg.loop_.lock_memory.then(rt::lock_memory);
    match &memory_locked {
        Some(Err(e)) => tracing::warn!("bws-sea-node: real-time request refused: {e}"),
        // Its heaps resident and locked now, not page by page over the first hour.
        Some(Ok(())) => {
            bws_service::procfs::reserve_heap(bws_service::procfs::HEAP_RESERVE_BYTES);
        }
        None => {}
    }
    let cfg = Arc::new(cfg);
    let unit = cfg.loop_.unit.clone();
    let mut node = Node::new(&cfg).context("building the simulated SEA")?;
    let inputs = node.inputs.clone();
    let counters = Arc::new(Counters::default());
    let stop = Arc::new(AtomicBool::new(false));
    let commands: Arc<ArrayQueue<(io::DriveCommand, u64)>> = Arc::new(ArrayQueue::new(64));
    let t0 = rt::monotonic_ns();
    let now_us = move || (rt::monotonic_ns() - t0) / 1000;

    bws_service::runtime(1)?.block_on(async move {
        let session = bws_bus::open(&z).await?;
        // Every command arrives, and every reading leaves, through Zenoh's link threads.
        let raiser = tokio::spawn(
            bws_service::link_threads::LinkThreads::new(cfg.io.link_fifo_priority, "bws-sea-node")
                .run(),
        );
        let (q, n) = (commands.clone(), counters.clone());
        let command_key = io::command_key(&unit);
        let _commands_sub = session
            .declare_subscriber(&command_key)
            .callback(
                move |s| match io::DriveCommand::decode(&s.payload().to_bytes()) {
                    Ok(c) => {
                        let _ = q.force_push((c, now_us()));
                    }
                    Err(e) => {
                        if n.malformed.fetch_add(1, Relaxed) < 3 {
                            tracing::warn!("bws-sea-node: ignored command frame: {e}");
                        }
                    }
                },
            )
            .await
            .map_err(|e| anyhow!("subscribing to {command_key}: {e}"))?;
        let _sim_subs =
            bws_sim::subscribe::subscribe(&session, &unit, cfg.patient, inputs, "bws-sea-node")
                .await?;
        let publisher = session
            .declare_publisher(io::reading_key(&unit))
            .priority(bws_bus::CONTROL_PRIORITY)
            .express(true)
            .congestion_control(zenoh::qos::CongestionControl::Drop)
            .await
            .map_err(|e| anyhow!("declaring {}: {e}", io::reading_key(&unit)))?;
        // The world's truth (simulation only): after the reading, never before it.
        let truth_key = bws_messages::keys::sim_truth(&unit);
        let truth_pub = session
            .declare_publisher(truth_key.clone())
            .congestion_control(zenoh::qos::CongestionControl::Drop)
            .await
            .map_err(|e| anyhow!("declaring {truth_key}: {e}"))?;
        let outbox: Arc<ArrayQueue<Outgoing>> = Arc::new(ArrayQueue::new(OUTBOX_CAPACITY));
        let rate = cfg.io.node_rate_hz;
        let prio = cfg.loop_.sched_fifo_priority;
        // The sender publishes what the physics thread hands it, just below its priority: a
        // reading waits for nothing but the physics itself. It stops after the physics
        // thread, once it has sent what was left.
        let sender_stop = Arc::new(AtomicBool::new(false));
        let (o, st, n) = (outbox.clone(), sender_stop.clone(), counters.clone());
        let sender = std::thread::Builder::new()
            .name("bws-sea-sender".into())
            .spawn(move || {
                use zenoh::Wait;
                if prio > 1 {
                    for r in rt::apply_to_current_thread(prio - 1, None, None).refused {
                        tracing::warn!("bws-sea-node: sender real-time request refused: {r}");
                    }
                }
                run_sender(&o, &st, &n, |r, truth| {
                    let sent = publisher.put(r.encode().to_vec()).wait();
                    // The world's truth (simulation only): after the reading, never before it.
                    let _ = truth_pub.put(truth.encode().to_vec()).wait();
                    sent.is_ok()
                })
            })?;
        let wake_sender = sender.thread().clone();
        let (st, n, q, o) = (
            stop.clone(),
            counters.clone(),
            commands.clone(),
            outbox.clone(),
        );
        let physics = std::thread::Builder::new()
            .name("bws-sea-physics".into())
            .spawn(move || {
                let grant = rt::apply_to_current_thread(prio, None, None);
                for r in &grant.refused {
                    tracing::warn!("bws-sea-node: real-time request refused: {r}");
                }
                let period_ns = (1e9 / rate).round() as u64;
                let period_us = 1e6 / rate;
                let mut deadline = rt::monotonic_ns() + period_ns;
                let mut k = 0u64;
                while !st.load(Acquire) {
                    rt::sleep_until(deadline);
                    let woke_ns = rt::monotonic_ns();
                    let now = now_us();
                    while let Some((c, at)) = q.pop() {
                        node.command(&c, at, &n);
                    }
                    // The world's period: the node's clock in whole periods, at least one on.
                    // A node woken late samples a world that moved on while it slept, as a
                    // real node's sensor does; counted one period per wake-up, the world
                    // lagged the clock the readings are stamped with, and a walking patient
                    // read as falling (SAFETY row 60).
                    k = ((now as f64 / period_us).round() as u64).max(k + 1);
                    match node.period(k, now) {
                        Some((r, truth)) => {
                            hand_over(&o, &wake_sender, (r, truth, rt::monotonic_ns()), &n);
                        }
                        None => {
                            n.stalled.fetch_add(1, Relaxed);
                        }
                    }
                    n.woke(woke_ns.saturating_sub(deadline), period_ns);
                    n.trips.store(node.gate.trips, Relaxed);
                    deadline += period_ns;
                    let now = rt::monotonic_ns();
                    if deadline < now {
                        // Behind (the machine was busy): resynchronize, never burst.
                        deadline = now + period_ns;
                    }
                }
            })?;
        // Once a second: a physics thread that fell behind is said in the log, with how far.
        let (n, limit_ns) = (counters.clone(), (cfg.io.command_hold_ms * 1e6) as u64);
        let timing_watch = tokio::spawn(async move {
            let mut tick = tokio::time::interval(std::time::Duration::from_secs(1));
            loop {
                tick.tick().await;
                if let Some(m) = n.window_report(limit_ns) {
                    tracing::warn!("bws-sea-node: {m}");
                }
            }
        });
        let mut signals = bws_service::Signals::install()?;
        // Ready once the first readings are out.
        while counters.sent.load(Acquire) == 0 {
            tokio::time::sleep(std::time::Duration::from_millis(1)).await;
        }
        bws_service::announce(&bws_messages::ServiceLine::new(
            bws_messages::Lifecycle::Ready,
            "sea-node",
            Some(&unit),
            serde_json::json!({
                "node_rate_hz": rate, "listen": z.listen,
                "reading_key": io::reading_key(&unit), "command_key": io::command_key(&unit),
                "watchdog_ms": cfg.io.watchdog_ms, "initial_force_n": cfg.sea.initial_force_n,
                "link_fifo_priority": cfg.io.link_fifo_priority,
                "memory_locked": memory_locked.as_ref().map(|r| r.is_ok()),
            }),
        ));
        let sig = signals.recv().await;
        tracing::info!("bws-sea-node: {sig}, stopping");
        raiser.abort();
        timing_watch.abort();
        stop.store(true, Release);
        let _ = tokio::task::spawn_blocking(move || physics.join()).await;
        sender_stop.store(true, Release);
        sender.thread().unpark();
        let _ = tokio::task::spawn_blocking(move || sender.join()).await;
        session.close().await.map_err(|e| anyhow!("{e}"))?;
        let c = &counters;
        // The last window, which the watcher did not close.
        c.close_window();
        bws_service::announce(&bws_messages::ServiceLine::new(
            bws_messages::Lifecycle::Stopped,
            "sea-node",
            Some(&unit),
            serde_json::json!({
                "readings_sent": c.sent.load(Acquire),
                "readings_stalled": c.stalled.load(Acquire),
                "commands_applied": c.applied.load(Acquire),
                "commands_refused": c.refused.load(Acquire),
                "commands_malformed": c.malformed.load(Acquire),
                "watchdog_trips": c.trips.load(Acquire),
                "readings_dropped": c.dropped.load(Acquire),
                "late_wakes": c.late_wakes.load(Acquire),
                "worst_late_ms": c.worst_late_ns.load(Acquire) as f64 / 1e6,
                "worst_publish_ms": c.worst_put_ns.load(Acquire) as f64 / 1e6,
            }),
        ));
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn node_at(force: f64) -> Node {
        let mut cfg = bws_config::default_config().expect("defaults");
        cfg.sea.initial_force_n = force;
        cfg.sea.sensor_noise_n = 0.0;
        Node::new(&cfg).expect("node")
    }

    fn cmd(seq: u32, answers: u32, v: f32) -> io::DriveCommand {
        io::DriveCommand {
            flags: 0,
            session: 3,
            seq,
            answers,
            command_v: v,
        }
    }

    #[test]
    fn without_commands_the_node_holds_the_hanging_patient() {
        let mut node = node_at(200.0);
        let n = Counters::default();
        let mut last = None;
        for k in 1..=2000u64 {
            if k == 10 {
                node.command(&cmd(1, node.seq, 0.0), k * 1000, &n);
            }
            last = node.period(k, k * 1000);
        }
        let (r, truth) = last.expect("a reading");
        // The world's truth of the same reading: the true force the sensor reads with noise.
        assert_eq!(truth.seq, r.seq);
        assert!((truth.force_n - r.force_n).abs() < 1.0, "{truth:?} {r:?}");
        assert!(truth.harness_m.abs() < 0.05, "{truth:?}");
        assert!((f64::from(r.force_n) - 200.0).abs() < 10.0, "{r:?}");
        assert_eq!(
            r.faults & faults::WATCHDOG,
            faults::WATCHDOG,
            "watchdog after 50 ms"
        );
        assert_eq!(r.output_v, 0.0);
        assert_eq!(node.gate.trips, 1);
        assert_eq!((r.command_session, r.command_seq), (3, 1));
    }

    #[test]
    fn a_late_node_samples_the_world_where_it_has_moved_and_stamps_that_period() {
        // SAFETY row 60: a node woken 5 ms late (period 101 taken at 106 ms). Its reading is of
        // the world at period 106, as an on-time node's is, stamped 106 ms, with the next
        // sequence number (nothing was lost on the link). Before, the world moved one period
        // per wake-up, stamped with the clock: 5 ms said, 1 ms moved.
        let mut cfg = bws_config::default_config().expect("defaults");
        cfg.sea.initial_force_n = 100.0;
        cfg.sea.sensor_noise_n = 0.0;
        cfg.patient.mode = bws_config::PatientMode::Walking;
        let (mut on_time, mut late) = (
            Node::new(&cfg).expect("node"),
            Node::new(&cfg).expect("node"),
        );
        let mut want = None;
        for k in 1..=106u64 {
            want = on_time.period(k, k * 1000);
        }
        for k in 1..=100u64 {
            late.period(k, k * 1000);
        }
        let (r, truth) = late.period(106, 106_300).expect("reading");
        let (w, wtruth) = want.expect("reading");
        assert_eq!((r.node_time_us, r.seq), (106_000, 101));
        assert!(
            (truth.harness_m - wtruth.harness_m).abs() < 1e-6,
            "{truth:?} vs on time {wtruth:?}"
        );
        assert_eq!(r.encoder_count, w.encoder_count);
        assert!((r.force_n - w.force_n).abs() < 1e-3, "{r:?} vs {w:?}");
        // The walking patient moved in those 5 ms: the readings' heights differ from one
        // period on by more than the comparison's tolerance.
        let mut one = Node::new(&cfg).expect("node");
        let mut prev = None;
        for k in 1..=101u64 {
            prev = one.period(k, k * 1000);
        }
        let (_, t101) = prev.expect("reading");
        assert!(
            (t101.harness_m - wtruth.harness_m).abs() > 1e-4,
            "{t101:?} {wtruth:?}"
        );
    }

    #[test]
    fn commands_drive_the_motor_are_clamped_and_the_round_trip_is_measured() {
        let mut node = node_at(50.0);
        let n = Counters::default();
        let (r1, _) = node.period(1, 1000).expect("reading");
        node.command(&cmd(1, r1.seq, 25.0), 1600, &n);
        let (r2, _) = node.period(2, 2000).expect("reading");
        assert_eq!(r2.output_v, 10.0, "clamped to io.output_range_v");
        assert_eq!(r2.faults & faults::CLAMPED, faults::CLAMPED);
        assert_eq!(
            r2.latency_us, 600,
            "reading 1 sent at 1000 µs, answered at 1600 µs"
        );
        for k in 3..300 {
            node.period(k, k * 1000);
            node.command(&cmd(k as u32, node.seq, 2.0), k * 1000 + 500, &n);
        }
        let (r, _) = node.period(300, 300_000).expect("reading");
        assert!(
            f64::from(r.force_n) > 60.0,
            "winding in raises the force: {r:?}"
        );
        assert!(r.channels & channels::ENCODER != 0 && r.channels & channels::DRIVE_FORCE != 0);
    }

    #[test]
    fn a_late_wake_or_a_slow_publication_is_reported_once_per_window() {
        let n = Counters::default();
        let (period, limit) = (1_000_000, 5_000_000);
        n.woke(20_000, period);
        n.published(50_000, true);
        assert_eq!(n.window_report(limit), None, "on time: nothing to say");
        n.woke(2_000_000, period);
        n.published(30_000, true);
        n.woke(12_500_000, period);
        n.published(40_000, false);
        n.woke(30_000, period);
        n.published(7_000_000, true);
        assert_eq!(
            n.sent.load(Relaxed),
            3,
            "the one Zenoh refused is not counted sent"
        );
        let m = n.window_report(limit).expect("late and slow");
        assert!(m.contains("12.5 ms after") && m.contains("7.0 ms"), "{m}");
        assert_eq!(n.window_report(limit), None, "a new window starts");
        assert_eq!(
            n.late_wakes.load(Relaxed),
            2,
            "two wake-ups a period or more late"
        );
        assert_eq!(n.worst_late_ns.load(Relaxed), 12_500_000);
        assert_eq!(n.worst_put_ns.load(Relaxed), 7_000_000);
        // A window the watcher never closed still counts in the life's worst at the stop.
        n.woke(40_000_000, period);
        assert_eq!(n.worst_late_ns.load(Relaxed), 12_500_000, "still open");
        assert_eq!(n.close_window(), (40_000_000, 0));
        assert_eq!(n.worst_late_ns.load(Relaxed), 40_000_000);
    }

    #[test]
    fn the_sender_publishes_every_reading_in_order_and_drains_at_the_stop() {
        // The physics thread hands readings over without waiting; the sender thread publishes
        // each, oldest first, and what was queued when the stop came still goes out.
        let mut node = node_at(100.0);
        let outbox: Arc<ArrayQueue<Outgoing>> = Arc::new(ArrayQueue::new(OUTBOX_CAPACITY));
        let (stop, n) = (
            Arc::new(AtomicBool::new(false)),
            Arc::new(Counters::default()),
        );
        let out = Arc::new(std::sync::Mutex::new(Vec::new()));
        let (o, st, c, got) = (outbox.clone(), stop.clone(), n.clone(), out.clone());
        let sender = std::thread::spawn(move || {
            run_sender(&o, &st, &c, |r, t| {
                assert_eq!(r.seq, t.seq, "a reading goes out with its own truth");
                got.lock().expect("lock").push(r.seq);
                true
            })
        });
        for k in 1..=500u64 {
            let (r, t) = node.period(k, k * 1000).expect("reading");
            hand_over(&outbox, sender.thread(), (r, t, rt::monotonic_ns()), &n);
            if k % 50 == 0 {
                // The sender keeps up when it may run.
                let t0 = std::time::Instant::now();
                while !outbox.is_empty() && t0.elapsed().as_secs() < 10 {
                    std::thread::yield_now();
                }
            }
        }
        stop.store(true, Release);
        sender.thread().unpark();
        sender.join().expect("sender");
        let seqs = out.lock().expect("lock").clone();
        let dropped = n.dropped.load(Relaxed) as usize;
        assert_eq!(
            seqs.len() + dropped,
            500,
            "every reading sent or counted dropped"
        );
        assert!(seqs.windows(2).all(|w| w[0] < w[1]), "in order: {seqs:?}");
        assert_eq!(seqs.last(), Some(&500), "the last one went out at the stop");
        assert_eq!(n.sent.load(Relaxed) as usize, seqs.len());
    }

    #[test]
    fn a_publication_that_blocks_never_holds_the_physics_thread() {
        // The sender is stuck in its first `put` (a link that blocks). The physics thread goes
        // on handing readings over without waiting: the queue keeps the newest, the oldest are
        // dropped and counted (the loop sees the gap), and once the link frees, what was kept
        // goes out in order.
        let mut node = node_at(100.0);
        let outbox: Arc<ArrayQueue<Outgoing>> = Arc::new(ArrayQueue::new(4));
        let (stop, n) = (
            Arc::new(AtomicBool::new(false)),
            Arc::new(Counters::default()),
        );
        let (release, blocked) = std::sync::mpsc::channel::<()>();
        let (entered_tx, entered) = std::sync::mpsc::channel::<()>();
        let out = Arc::new(std::sync::Mutex::new(Vec::new()));
        let (o, st, c, got) = (outbox.clone(), stop.clone(), n.clone(), out.clone());
        let sender = std::thread::spawn(move || {
            let mut first = true;
            run_sender(&o, &st, &c, |r, _| {
                if std::mem::take(&mut first) {
                    let _ = entered_tx.send(());
                    let _ = blocked.recv();
                }
                got.lock().expect("lock").push(r.seq);
                true
            })
        });
        let (r, t) = node.period(1, 1000).expect("reading");
        hand_over(&outbox, sender.thread(), (r, t, 0), &n);
        entered
            .recv()
            .expect("the sender took reading 1 and blocks");
        for k in 2..=10u64 {
            let (r, t) = node.period(k, k * 1000).expect("reading");
            hand_over(&outbox, sender.thread(), (r, t, 0), &n);
        }
        assert_eq!(
            n.dropped.load(Relaxed),
            5,
            "2..=6 dropped, the newest 4 kept"
        );
        release.send(()).expect("release");
        stop.store(true, Release);
        sender.thread().unpark();
        sender.join().expect("sender");
        assert_eq!(*out.lock().expect("lock"), [1, 7, 8, 9, 10]);
    }

    #[test]
    fn link_faults_stall_and_skip_readings() {
        let mut node = node_at(0.0);
        let spec = |kind, magnitude, duration_s| bws_sim::sea::FaultSpec {
            kind,
            magnitude,
            delay_s: 0.0,
            duration_s,
        };
        node.inputs
            .inject(spec(FaultKind::IoGap, 7.0, 0.0))
            .expect("gap");
        let (a, _) = node.period(1, 1000).expect("reading");
        assert_eq!(a.seq, 8, "seven skipped");
        node.inputs
            .inject(spec(FaultKind::IoStall, 0.0, 0.01))
            .expect("stall");
        assert!(node.period(2, 2000).is_none());
        assert!(node.period(3, 11_999).is_none());
        assert!(node.period(4, 12_000).is_some(), "10 ms later it resumes");
        // The in-process simulation has no link: a clear error, not a silent no-op.
        let e = SimInputs::default()
            .inject(spec(FaultKind::IoStall, 0.0, 1.0))
            .expect_err("no link");
        assert!(e.contains("io_node"), "{e}");
    }
}
