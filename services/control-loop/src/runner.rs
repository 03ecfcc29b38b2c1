//! The real-time thread: sleeps to absolute deadlines, runs one [`LoopEngine`] tick per
//! period, and exchanges data with the async side only through [`Shared`]: bounded lock-free
//! queues (crossbeam `ArrayQueue`, no allocation on push or pop) and atomics.
//!
//! When the publisher falls behind, samples are dropped and counted; the loop never waits.
//! A deadline that has already passed when the previous period ends is an overrun: it is
//! counted and the loop resynchronizes to the next future deadline instead of bursting.

use crate::engine::{ControllerKind, LoopEngine, SwapRefusal};
use crate::hardware::Hardware;
use crate::rt;
use crate::timing::Timing;
use bws_control::DiscreteController;
use bws_messages::{LoopState, RtGrant, Sample, Setpoint};

/// A message from the supervisor for the real-time thread, in arrival order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Inbound {
    /// A force setpoint.
    Setpoint(Setpoint),
    /// A fault reset of this epoch.
    Reset(u64),
    /// Lower a caught patient: epoch, rate (m/s).
    Lower(u64, f64),
}

/// Capacity of the setpoint queue: a full one drops (and counts) what arrives.
pub const INBOX_CAPACITY: usize = 256;

/// Capacity of the queue of resets and lower commands (a few a session), apart from the
/// setpoints so that no setpoint flood can crowd them out.
pub const COMMANDS_CAPACITY: usize = 16;
use crossbeam_queue::ArrayQueue;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, AtomicU8, Ordering::*};
use std::sync::{Arc, OnceLock};

/// A controller change request passed to the real-time thread.
#[derive(Debug, Clone, Copy)]
pub struct Swap {
    /// Request id, echoed in the answer.
    pub id: u64,
    /// The new controller (designed and discretized on the async side).
    pub controller: DiscreteController,
    /// Its family.
    pub kind: ControllerKind,
}

/// Everything shared between the real-time thread and the async side.
pub struct Shared {
    /// When this was made (CLOCK_MONOTONIC ns): start-up is measured from here.
    pub created_ns: u64,
    /// Loop epoch (CLOCK_MONOTONIC ns): `t = 0`, taken by the real-time thread when it is ready
    /// to run its first period (scheduling, affinity and memory applied); 0 before.
    pub epoch_ns: AtomicU64,
    /// From creation to the epoch, ns: start-up work, never counted as overruns.
    pub startup_ns: AtomicU64,
    /// Set by the async side to stop the loop.
    pub stop: AtomicBool,
    /// Setpoints, in arrival order.
    pub inbox: ArrayQueue<Inbound>,
    /// Resets and lower commands, in arrival order (served before the setpoints).
    pub commands: ArrayQueue<Inbound>,
    /// Heartbeats of the followed epoch received (a counter: nothing can crowd it out).
    pub beats_followed: AtomicU64,
    /// The latest heartbeat's epoch when it is not the followed one (0: none since the last
    /// period): a supervisor that may take over once the followed one is silent.
    pub beat_other: AtomicU64,
    /// Samples to publish.
    pub samples: ArrayQueue<Sample>,
    /// Samples dropped because `samples` was full.
    pub dropped: AtomicU64,
    /// Inbound messages dropped because `inbox` was full, or malformed.
    pub setpoints_overflow: AtomicU64,
    /// Controller change requests and their answers.
    pub swaps: ArrayQueue<Swap>,
    /// Answers: (id, result).
    pub swap_results: ArrayQueue<(u64, Result<(), SwapRefusal>)>,
    /// Emergency stop request (honoured from anyone; never queued behind anything).
    pub estop: AtomicBool,
    /// The supervisor epoch the loop follows (0: none).
    pub epoch: AtomicU64,
    /// Messages ignored because they came from another epoch.
    pub foreign: AtomicU64,
    /// Timing statistics.
    pub timing: Timing,
    /// Counters mirrored from the engine for the statistics.
    pub setpoints_accepted: AtomicU64,
    /// Ignored setpoints (engine count plus queue overflow).
    pub setpoints_ignored: AtomicU64,
    /// Latest flags.
    pub flags: AtomicU32,
    /// Latest state (index into [`state_from_u8`]).
    pub state: AtomicU8,
    /// Active controller (0 twodof, 1 pid).
    pub controller: AtomicU8,
    /// Periods run.
    pub periods: AtomicU64,
    /// What the OS granted the thread (written once at start).
    pub grant: OnceLock<RtGrant>,
    /// Set when the thread has run its first period.
    pub running: AtomicBool,
    /// The I/O node link, with `hardware.kind = "io_node"` (for the statistics).
    pub io: OnceLock<Arc<crate::io_node::IoLink>>,
}

impl Shared {
    /// Shared state with the given queue capacity.
    pub fn new(queue_capacity: usize) -> Self {
        Shared {
            created_ns: rt::monotonic_ns(),
            epoch_ns: AtomicU64::new(0),
            startup_ns: AtomicU64::new(0),
            stop: AtomicBool::new(false),
            inbox: ArrayQueue::new(INBOX_CAPACITY),
            commands: ArrayQueue::new(COMMANDS_CAPACITY),
            beats_followed: AtomicU64::new(0),
            beat_other: AtomicU64::new(0),
            samples: ArrayQueue::new(queue_capacity),
            dropped: AtomicU64::new(0),
            setpoints_overflow: AtomicU64::new(0),
            swaps: ArrayQueue::new(4),
            swap_results: ArrayQueue::new(4),
            estop: AtomicBool::new(false),
            epoch: AtomicU64::new(0),
            foreign: AtomicU64::new(0),
            timing: Timing::default(),
            setpoints_accepted: AtomicU64::new(0),
            setpoints_ignored: AtomicU64::new(0),
            flags: AtomicU32::new(0),
            state: AtomicU8::new(0),
            controller: AtomicU8::new(0),
            periods: AtomicU64::new(0),
            grant: OnceLock::new(),
            running: AtomicBool::new(false),
            io: OnceLock::new(),
        }
    }

    /// Now, ns since epoch.
    pub fn now_ns(&self) -> u64 {
        match self.epoch_ns.load(Acquire) {
            0 => 0,
            e => rt::monotonic_ns().saturating_sub(e),
        }
    }

    /// Queues a message for the real-time thread (setpoints in one queue, resets and lower
    /// commands in another); a full queue drops and counts it.
    pub fn deliver(&self, m: Inbound) {
        let q = match m {
            Inbound::Setpoint(_) => &self.inbox,
            Inbound::Reset(_) | Inbound::Lower(..) => &self.commands,
        };
        if q.push(m).is_err() {
            self.setpoints_overflow.fetch_add(1, Relaxed);
        }
    }

    /// A heartbeat of `epoch`: counted when it is the followed epoch's, else kept as the
    /// latest other epoch's. Never queued, so a flood of setpoints (or of another epoch's
    /// heartbeats) cannot make the followed supervisor look lost.
    pub fn heartbeat(&self, epoch: u64) {
        if epoch != 0 && epoch == self.epoch.load(Acquire) {
            self.beats_followed.fetch_add(1, AcqRel);
        } else {
            self.beat_other.store(epoch, Release);
        }
    }

    /// For the real-time thread, once a period: whether the followed epoch beat since
    /// `seen` (updated), and another epoch's latest heartbeat, if any.
    pub fn take_heartbeats(&self, seen: &mut u64) -> (bool, Option<u64>) {
        let beats = self.beats_followed.load(Acquire);
        let followed = beats != *seen;
        *seen = beats;
        let other = match self.beat_other.swap(0, AcqRel) {
            0 => None,
            e => Some(e),
        };
        (followed, other)
    }
}

/// Encodes a state for the atomic.
pub fn state_to_u8(s: LoopState) -> u8 {
    match s {
        LoopState::Tracking => 0,
        LoopState::Holding => 1,
        LoopState::MotorStopped => 2,
        LoopState::Shutdown => 3,
        LoopState::AwaitingSetpoint => 4,
        LoopState::Arrested => 5,
        LoopState::Lowering => 6,
    }
}

/// Decodes the atomic state.
pub fn state_from_u8(v: u8) -> LoopState {
    match v {
        0 => LoopState::Tracking,
        1 => LoopState::Holding,
        2 => LoopState::MotorStopped,
        4 => LoopState::AwaitingSetpoint,
        5 => LoopState::Arrested,
        6 => LoopState::Lowering,
        _ => LoopState::Shutdown,
    }
}

/// Real-time requests.
#[derive(Debug, Clone)]
pub struct RtRequest {
    /// SCHED_FIFO priority, 0 = none.
    pub fifo_priority: i32,
    /// CPU to pin to.
    pub cpu: Option<usize>,
    /// Result of the process-wide mlockall, if asked for.
    pub memory_locked: Option<Result<(), String>>,
    /// The PM QoS CPU wake-up latency held for the loop, µs, if granted.
    pub cpu_dma_latency_us: Option<i32>,
    /// Requests refused before the thread started (PM QoS), in words.
    pub refused: Vec<String>,
}

/// Spawns the loop thread. It runs until `shared.stop`, then runs one final shutdown tick
/// (0 V, SHUTDOWN flag) and returns.
pub fn spawn<H: Hardware + 'static>(
    mut engine: LoopEngine<H>,
    shared: Arc<Shared>,
    rate_hz: f64,
    req: RtRequest,
) -> std::io::Result<std::thread::JoinHandle<()>> {
    std::thread::Builder::new()
        .name("bws-rt-loop".into())
        .spawn(move || {
            let mut grant =
                rt::apply_to_current_thread(req.fifo_priority, req.cpu, req.memory_locked);
            grant.cpu_dma_latency_us = req.cpu_dma_latency_us;
            grant.refused.extend(req.refused);
            let _ = shared.grant.set(grant);
            // 256 KiB of stack mapped now, not in the middle of a period.
            rt::prefault_stack::<{ 256 * 1024 }>();
            run(&mut engine, &shared, rate_hz);
        })
}

fn run<H: Hardware>(engine: &mut LoopEngine<H>, shared: &Shared, rate_hz: f64) {
    let period_ns = (1e9 / rate_hz).round() as u64;
    let dt_s = period_ns as f64 * 1e-9;
    let mut k: u64 = 0;
    // The epoch is now: everything before (thread start, scheduling, the hardware) is
    // start-up, not a string of missed deadlines.
    let epoch = rt::monotonic_ns();
    shared
        .startup_ns
        .store(epoch.saturating_sub(shared.created_ns), Release);
    shared.epoch_ns.store(epoch, Release);
    let mut deadline = epoch + period_ns;
    let mut prev_wake: Option<u64> = None;
    let mut seen_beats = 0u64;
    loop {
        rt::sleep_until(deadline);
        let wake = rt::monotonic_ns();
        let cpu0 = rt::thread_cpu_ns();
        let t = &shared.timing;
        t.lateness.record(wake.saturating_sub(deadline));
        if let Some(p) = prev_wake {
            let period = wake - p;
            t.period_error.record(period.abs_diff(period_ns));
            t.period_sum_ns.fetch_add(period, Relaxed);
        }
        prev_wake = Some(wake);
        // Loop time is the deadline of this period (k+1 periods after the epoch).
        let t_loop = (k + 1) as f64 * dt_s;
        // An emergency stop first, then heartbeats, resets and lower commands, setpoints in
        // arrival order, controller changes.
        if shared.estop.swap(false, AcqRel) {
            engine.estop();
        }
        let (followed, other) = shared.take_heartbeats(&mut seen_beats);
        if let (true, Some(e)) = (followed, engine.epoch()) {
            engine.offer_heartbeat(e, t_loop);
        }
        if let Some(e) = other {
            engine.offer_heartbeat(e, t_loop);
        }
        while let Some(m) = shared.commands.pop().or_else(|| shared.inbox.pop()) {
            match m {
                Inbound::Setpoint(sp) => {
                    engine.offer_setpoint(sp);
                }
                Inbound::Reset(epoch) => {
                    engine.reset_faults(epoch);
                }
                Inbound::Lower(epoch, rate) => {
                    // Refused when not arrested, out of range or foreign: the samples show
                    // whether the loop lowers (state `lowering`).
                    let _ = engine.lower(epoch, rate);
                }
            }
        }
        while let Some(sw) = shared.swaps.pop() {
            let r = engine.try_swap_controller(sw.controller, sw.kind);
            let _ = shared.swap_results.push((sw.id, r));
        }
        let stopping = shared.stop.load(Acquire);
        let sample = engine.tick(t_loop, stopping);
        if shared.samples.push(sample).is_err() {
            shared.dropped.fetch_add(1, Relaxed);
        }
        shared.flags.store(sample.flags, Relaxed);
        shared.state.store(state_to_u8(sample.state), Relaxed);
        shared.controller.store(
            if engine.kind() == ControllerKind::Pid {
                1
            } else {
                0
            },
            Relaxed,
        );
        shared.setpoints_accepted.store(engine.accepted, Relaxed);
        shared.setpoints_ignored.store(engine.ignored, Relaxed);
        shared.epoch.store(engine.epoch().unwrap_or(0), Relaxed);
        shared.foreign.store(engine.foreign, Relaxed);
        shared.periods.fetch_add(1, Relaxed);
        shared.running.store(true, Release);
        t.step_cpu.record(rt::thread_cpu_ns().saturating_sub(cpu0));
        if stopping {
            return;
        }
        k += 1;
        deadline += period_ns;
        let now = rt::monotonic_ns();
        if deadline <= now {
            // Missed: count every skipped deadline and resynchronize.
            let missed = (now - deadline) / period_ns + 1;
            t.overruns.fetch_add(missed, Relaxed);
            deadline += missed * period_ns;
            k += missed;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::EngineConfig;
    use crate::hardware::Reading;
    use bws_control::{Discretization, PidParams};

    struct Constant;
    impl Hardware for Constant {
        fn read(&mut self, _t: f64) -> Reading {
            Reading {
                force_n: 1.0,
                ..Reading::default()
            }
        }
        fn write(&mut self, _u: f64) {}
        fn name(&self) -> &'static str {
            "constant"
        }
    }

    fn engine(dt: f64) -> LoopEngine<Constant> {
        let ctl = PidParams::parallel(0.01, 0.0, 0.0, 100.0)
            .expect("pid")
            .controller()
            .expect("c")
            .discretize(dt, Discretization::TUSTIN)
            .expect("d")
            .realize(-10.0, 10.0)
            .expect("rt");
        let mut cfg = EngineConfig::from_config(&bws_config::default_config().expect("defaults"))
            .expect("engine config");
        cfg.dt_s = dt;
        LoopEngine::new(Constant, ctl, ControllerKind::Pid, cfg)
    }

    #[test]
    fn a_full_queue_drops_and_counts_without_blocking() {
        let shared = Arc::new(Shared::new(64));
        let req = RtRequest {
            fifo_priority: 0,
            cpu: None,
            memory_locked: None,
            cpu_dma_latency_us: None,
            refused: vec![],
        };
        let wall = std::time::Instant::now();
        let h = spawn(engine(1e-3), shared.clone(), 1000.0, req).expect("spawn");
        // Nobody drains: after ~200 ms, 64 samples are queued and the rest dropped.
        while shared.periods.load(Acquire) < 200 {
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        shared.stop.store(true, Release);
        h.join().expect("join");
        let periods = shared.periods.load(Acquire);
        assert_eq!(shared.samples.len(), 64);
        assert_eq!(shared.dropped.load(Acquire), periods - 64);
        // the samples kept are the first 64, consecutive
        let mut prev = None;
        while let Some(s) = shared.samples.pop() {
            if let Some(p) = prev {
                assert_eq!(s.seq, p + 1);
            }
            prev = Some(s.seq);
        }
        let wall_ns = wall.elapsed().as_nanos() as f64;
        // Every period after the first is measured once; how long they took is the machine's
        // business (the `bench` subcommand measures it), but their sum is wall time.
        let measured = shared.timing.period_error.count();
        assert_eq!(measured, periods - 1);
        let sum_ns = shared.timing.period_mean_us() * 1000.0 * measured as f64;
        assert!(
            sum_ns > 0.0 && sum_ns <= wall_ns,
            "{sum_ns} ns of periods in {wall_ns} ns"
        );
    }

    #[test]
    fn a_setpoint_flood_crowds_out_no_heartbeat_and_no_reset() {
        let shared = Shared::new(64);
        // Nobody drains: the setpoint queue is full, as under a rogue peer's flood.
        let foreign = |seq| {
            Inbound::Setpoint(Setpoint {
                version: 1,
                epoch: 9,
                seq,
                force_n: 0.0,
            })
        };
        for seq in 0..(INBOX_CAPACITY as u64 + 100) {
            shared.deliver(foreign(seq));
        }
        assert_eq!(shared.setpoints_overflow.load(Acquire), 100);
        let mut seen = 0;
        // A supervisor's first heartbeat (no epoch followed yet) still arrives...
        shared.heartbeat(5);
        assert_eq!(shared.take_heartbeats(&mut seen), (false, Some(5)));
        // ...and, once its epoch is followed, every one is counted, whatever else arrives.
        shared.epoch.store(5, Release);
        shared.heartbeat(5);
        shared.heartbeat(7); // another epoch's
        shared.deliver(foreign(1_000));
        assert_eq!(shared.take_heartbeats(&mut seen), (true, Some(7)));
        assert_eq!(shared.take_heartbeats(&mut seen), (false, None));
        // A reset and a lower command have a queue of their own, served first.
        shared.deliver(Inbound::Reset(5));
        shared.deliver(Inbound::Lower(5, 0.05));
        assert!(matches!(shared.commands.pop(), Some(Inbound::Reset(5))));
        assert!(matches!(shared.commands.pop(), Some(Inbound::Lower(5, _))));
        assert_eq!(shared.setpoints_overflow.load(Acquire), 101);
    }

    #[test]
    fn setpoints_cross_to_the_loop_and_stop_is_final() {
        let shared = Arc::new(Shared::new(4096));
        let req = RtRequest {
            fifo_priority: 0,
            cpu: None,
            memory_locked: None,
            cpu_dma_latency_us: None,
            refused: vec![],
        };
        let h = spawn(engine(1e-3), shared.clone(), 1000.0, req).expect("spawn");
        // A setpoint before the loop's first reading is not taken: wait for a period.
        while shared.periods.load(Acquire) < 1 {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        shared.heartbeat(5);
        shared.deliver(Inbound::Setpoint(Setpoint {
            version: 1,
            epoch: 5,
            seq: 1,
            force_n: 42.0,
        }));
        while shared.setpoints_accepted.load(Acquire) < 1 {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        shared.stop.store(true, Release);
        h.join().expect("join");
        let mut last = None;
        while let Some(s) = shared.samples.pop() {
            last = Some(s);
        }
        let last = last.expect("samples");
        assert_eq!(last.state, LoopState::Shutdown);
        assert_eq!(last.command_v, 0.0);
        assert_eq!(shared.epoch.load(Acquire), 5);
        // The reference left the measured 1 N toward 42 N, at most at the slew limit.
        assert!(last.reference_n > 1.0 && last.reference_n <= 42.0);
    }
}
