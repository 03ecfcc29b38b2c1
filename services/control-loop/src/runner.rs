//! The real-time thread: sleeps to absolute deadlines, runs one [`LoopEngine`] tick per
//! period, and exchanges data with the async side only through [`Shared`]: bounded lock-free
//! queues (crossbeam `ArrayQueue`, no allocation on push or pop) and atomics.
//!
//! When the publisher falls behind, samples are dropped and counted; the loop never waits.
//! A deadline that has already passed when the previous period ends is an overrun: it is
//! counted and the loop resynchronizes to the next future deadline instead of bursting.

use crate::engine::{ControllerKind, LoopEngine, SwapRefusal};
use crate::timing::Timing;
use bws_control::DiscreteController;
use bws_hardware::rt;
use bws_hardware::Hardware;
use bws_messages::{
    LateCause, LateEvent, LoopState, PatientSettings, RtGrant, Sample, Setpoint, SetpointReceipt,
};

/// A message from the supervisor for the real-time thread, in arrival order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Inbound {
    /// A force setpoint, and when the subscriber queued it (CLOCK_MONOTONIC ns).
    Setpoint(Setpoint, u64),
    /// A fault reset of this epoch.
    Reset(u64),
    /// A fault reset of this epoch that keeps a held fall ([`LoopEngine::reset_keeping_fall`]).
    ResetKeepingFall(u64),
    /// Lower a caught patient: epoch, rate (m/s).
    Lower(u64, f64),
}

/// Capacity of the setpoint queue: a full one drops (and counts) what arrives.
pub const INBOX_CAPACITY: usize = 256;

/// Setpoints of one period given a receipt, at most (the newest).
pub const RECEIPTS_PER_PERIOD: usize = 4;
/// Capacity of the queues of late-period events and setpoint receipts to the async side (a
/// full one drops the oldest).
pub const REPORT_CAPACITY: usize = 256;

/// Capacity of the queue of resets and lower commands (a few a session), apart from the
/// setpoints so that no setpoint flood can crowd them out.
pub const COMMANDS_CAPACITY: usize = 16;
use crossbeam_queue::ArrayQueue;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, AtomicU8, Ordering::*};
use std::sync::{Arc, OnceLock};

/// The patient in one word, so that the real-time thread reads mass and fall limit together:
/// mass in grams (high 32 bits), fall limit in hundredths of a millimetre (low 32); 0 is none.
/// Values outside what fits (or not finite) pack as 0: none.
pub fn pack_patient(p: PatientSettings) -> u64 {
    let g = (p.mass_kg * 1000.0).round();
    let l = (p.fall_limit_m * 1e5).round();
    let fits = |v: f64, least: f64| v.is_finite() && v >= least && v <= u32::MAX as f64;
    // (A limit of 0 is the therapist's "off": it packs as 0 in the low word.)
    if fits(g, 1.0) && fits(l, 0.0) {
        ((g as u64) << 32) | l as u64
    } else {
        0
    }
}

/// The patient of [`pack_patient`]'s word (`None` for 0).
pub fn unpack_patient(w: u64) -> Option<PatientSettings> {
    (w != 0).then(|| PatientSettings {
        mass_kg: (w >> 32) as f64 / 1000.0,
        fall_limit_m: (w & 0xffff_ffff) as f64 / 1e5,
    })
}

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
    /// The followed supervisor's patient, packed ([`pack_patient`]; 0: none received).
    pub patient_in: AtomicU64,
    /// The patient the engine holds, packed (for the statistics).
    pub patient_held: AtomicU64,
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
    /// Late periods, attributed, for the statistics (oldest dropped when full).
    pub late_events: ArrayQueue<LateEvent>,
    /// The latest late periods reported; touched by the async side only.
    pub recent_late: std::sync::Mutex<std::collections::VecDeque<LateEvent>>,
    /// Accepted setpoints' arrival and first use, for the sample batches (oldest dropped).
    pub receipts: ArrayQueue<SetpointReceipt>,
    /// Set by the async side while it publishes samples or statistics (what ran when a
    /// period was late).
    pub publishing: AtomicBool,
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
            patient_in: AtomicU64::new(0),
            patient_held: AtomicU64::new(0),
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
            late_events: ArrayQueue::new(REPORT_CAPACITY),
            recent_late: Default::default(),
            receipts: ArrayQueue::new(REPORT_CAPACITY),
            publishing: AtomicBool::new(false),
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
            Inbound::Setpoint(..) => &self.inbox,
            Inbound::Reset(_) | Inbound::ResetKeepingFall(_) | Inbound::Lower(..) => &self.commands,
        };
        if q.push(m).is_err() {
            self.setpoints_overflow.fetch_add(1, Relaxed);
        }
    }

    /// A heartbeat of `epoch`: counted when it is the followed epoch's, else kept as the
    /// latest other epoch's. Never queued, so a flood of setpoints (or of another epoch's
    /// heartbeats) cannot make the followed supervisor look lost.
    pub fn heartbeat(&self, epoch: u64, patient: Option<PatientSettings>) {
        if epoch != 0 && epoch == self.epoch.load(Acquire) {
            if let Some(p) = patient {
                self.patient_in.store(pack_patient(p), Release);
            }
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

/// What the real-time thread knows of the period before the current one, reported with a
/// late wake-up.
#[derive(Debug, Clone, Copy, Default)]
struct PrevStep {
    /// Its wall time, ns.
    wall_ns: u64,
    /// Faults and switches from the end of the step before it to its own end.
    usage: rt::ThreadUsage,
}

/// The cause of a step that ran past the next deadline, from its faults and switches (one
/// voluntary switch is the sleep before it), the most telling first: faults (which may also
/// sleep), blocking, preemption, else its own work.
fn attribute_step(usage: &rt::ThreadUsage) -> LateCause {
    if usage.minor_faults + usage.major_faults > 0 {
        LateCause::PageFaults
    } else if usage.voluntary_switches > 1 {
        LateCause::Blocked
    } else if usage.involuntary_switches > 0 {
        LateCause::Preempted
    } else {
        LateCause::LongStep
    }
}

/// Counts and queues one late period.
fn report_late(shared: &Shared, e: LateEvent) {
    let t = &shared.timing;
    t.late_events.fetch_add(1, Relaxed);
    if let Some(i) = LateCause::ALL.iter().position(|&c| c == e.cause) {
        t.late_by_cause[i].fetch_add(1, Relaxed);
    }
    shared.late_events.force_push(e);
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
    let mut seen_patient = 0u64;
    let mut usage_prev = rt::ThreadUsage::now();
    let mut prev = PrevStep::default();
    loop {
        rt::sleep_until(deadline);
        let wake = rt::monotonic_ns();
        let cpu0 = rt::thread_cpu_ns();
        let t = &shared.timing;
        let lateness = wake.saturating_sub(deadline);
        t.lateness.record(lateness);
        if let Some(p) = prev_wake {
            let period = wake - p;
            t.period_error.record(period.abs_diff(period_ns));
            t.period_sum_ns.fetch_add(period, Relaxed);
        }
        prev_wake = Some(wake);
        // Loop time is the deadline of this period (k+1 periods after the epoch).
        let t_loop = (k + 1) as f64 * dt_s;
        if lateness >= period_ns {
            // Asleep at the deadline (a step that ran over resynchronizes to a future one):
            // nothing of the thread's own delayed it.
            report_late(
                shared,
                LateEvent {
                    t_s: t_loop,
                    lateness_us: lateness as f64 / 1000.0,
                    cause: LateCause::LateWakeup,
                    prev_step_us: prev.wall_ns as f64 / 1000.0,
                    minor_faults: prev.usage.minor_faults,
                    major_faults: prev.usage.major_faults,
                    involuntary_switches: prev.usage.involuntary_switches,
                    voluntary_switches: prev.usage.voluntary_switches,
                    publishing: shared.publishing.load(Relaxed),
                },
            );
        }
        // An emergency stop first, then heartbeats, resets and lower commands, setpoints in
        // arrival order, controller changes.
        if shared.estop.swap(false, AcqRel) {
            engine.estop();
        }
        let (followed, other) = shared.take_heartbeats(&mut seen_beats);
        let patient = shared.patient_in.load(Acquire);
        if patient != seen_patient {
            seen_patient = patient;
            if let Some(p) = unpack_patient(patient) {
                // Refused (out of range): the engine keeps what it had; the statistics show
                // what it holds.
                let _ = engine.set_patient(p);
                shared
                    .patient_held
                    .store(engine.patient().map_or(0, pack_patient), Release);
            }
        }
        if let (true, Some(e)) = (followed, engine.epoch()) {
            engine.offer_heartbeat(e, t_loop);
        }
        if let Some(e) = other {
            engine.offer_heartbeat(e, t_loop);
        }
        // The setpoints applied this period, with when each was queued: the newest
        // [`RECEIPTS_PER_PERIOD`] (a setpoint superseded within the period is used by the same
        // sample as the one after it; beyond that many, the older ones get no receipt).
        let mut taken: [Option<(Setpoint, u64)>; RECEIPTS_PER_PERIOD] = [None; RECEIPTS_PER_PERIOD];
        let mut n_taken = 0usize;
        while let Some(m) = shared.commands.pop().or_else(|| shared.inbox.pop()) {
            match m {
                Inbound::Setpoint(sp, queued_ns) => {
                    if engine.offer_setpoint(sp) {
                        taken[n_taken % RECEIPTS_PER_PERIOD] = Some((sp, queued_ns));
                        n_taken += 1;
                    }
                }
                Inbound::Reset(epoch) => {
                    engine.reset_faults(epoch);
                }
                Inbound::ResetKeepingFall(epoch) => {
                    // Refused without a fall held or from a foreign epoch: the samples show
                    // what is latched.
                    let _ = engine.reset_keeping_fall(epoch);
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
        if n_taken > 0 {
            let used_ns = rt::monotonic_ns();
            // Oldest first, so the receipts leave in sequence order.
            let first = n_taken.saturating_sub(RECEIPTS_PER_PERIOD);
            for k in first..n_taken {
                if let Some((sp, queued_ns)) = taken[k % RECEIPTS_PER_PERIOD] {
                    t.setpoint_queue_to_use
                        .record(used_ns.saturating_sub(queued_ns));
                    shared.receipts.force_push(SetpointReceipt {
                        epoch: sp.epoch,
                        seq: sp.seq,
                        queued_ns,
                        used_ns,
                        sample_seq: sample.seq,
                    });
                }
            }
        }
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
        let (accepted, ignored, foreign) = engine.counts();
        shared.setpoints_accepted.store(accepted, Relaxed);
        shared.setpoints_ignored.store(ignored, Relaxed);
        shared.epoch.store(engine.epoch().unwrap_or(0), Relaxed);
        shared.foreign.store(foreign, Relaxed);
        shared.periods.fetch_add(1, Relaxed);
        shared.running.store(true, Release);
        t.step_cpu.record(rt::thread_cpu_ns().saturating_sub(cpu0));
        // Faults and switches of this period (one getrusage, after the step's work).
        let end = rt::monotonic_ns();
        let usage = rt::ThreadUsage::now();
        let d = usage.since(&usage_prev);
        usage_prev = usage;
        t.minor_faults.fetch_add(d.minor_faults, Relaxed);
        t.major_faults.fetch_add(d.major_faults, Relaxed);
        t.involuntary_switches
            .fetch_add(d.involuntary_switches, Relaxed);
        prev = PrevStep {
            wall_ns: end.saturating_sub(wake),
            usage: d,
        };
        if stopping {
            return;
        }
        k += 1;
        deadline += period_ns;
        if wake < deadline && deadline <= end {
            // Woke in time for the next deadline, and the step itself ran past it.
            report_late(
                shared,
                LateEvent {
                    t_s: (k + 1) as f64 * dt_s,
                    lateness_us: (end - deadline) as f64 / 1000.0,
                    cause: attribute_step(&d),
                    prev_step_us: prev.wall_ns as f64 / 1000.0,
                    minor_faults: d.minor_faults,
                    major_faults: d.major_faults,
                    involuntary_switches: d.involuntary_switches,
                    voluntary_switches: d.voluntary_switches,
                    publishing: shared.publishing.load(Relaxed),
                },
            );
        }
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
    use bws_control::{Discretization, PidParams};
    use bws_hardware::Reading;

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
        engine_on(Constant, dt)
    }

    /// A P controller on `hw` at period `dt`.
    fn engine_on<H: Hardware>(hw: H, dt: f64) -> LoopEngine<H> {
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
        LoopEngine::new(hw, ctl, ControllerKind::Pid, cfg)
    }

    /// No real-time requests (tests run unprivileged and in parallel).
    fn no_rt() -> RtRequest {
        RtRequest {
            fifo_priority: 0,
            cpu: None,
            memory_locked: None,
            cpu_dma_latency_us: None,
            refused: vec![],
        }
    }

    #[test]
    fn a_full_queue_drops_and_counts_without_blocking() {
        let shared = Arc::new(Shared::new(64));
        let req = no_rt();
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
    fn the_patient_packs_into_one_word_and_back() {
        for (m, l) in [(75.0, 0.07), (10.0, 0.05), (300.0, 0.3), (82.345, 0.12345)] {
            let p = PatientSettings {
                mass_kg: m,
                fall_limit_m: l,
            };
            let back = unpack_patient(pack_patient(p)).expect("some");
            assert!((back.mass_kg - m).abs() <= 5e-4 && (back.fall_limit_m - l).abs() <= 5e-6);
        }
        assert_eq!(unpack_patient(0), None);
        // A limit of 0 is the therapist's "off" (allow_sit): it packs, and comes back as 0.
        let off = PatientSettings {
            mass_kg: 75.0,
            fall_limit_m: 0.0,
        };
        assert_eq!(unpack_patient(pack_patient(off)), Some(off));
        for (m, l) in [(f64::NAN, 0.07), (75.0, -1.0), (1e12, 0.07), (0.0, 0.07)] {
            let p = PatientSettings {
                mass_kg: m,
                fall_limit_m: l,
            };
            assert_eq!(pack_patient(p), 0, "{p:?} packs as none");
        }
        // A foreign epoch's patient is not taken.
        let shared = Shared::new(4);
        shared.epoch.store(5, Release);
        let p = PatientSettings {
            mass_kg: 75.0,
            fall_limit_m: 0.07,
        };
        shared.heartbeat(7, Some(p));
        assert_eq!(shared.patient_in.load(Acquire), 0);
        shared.heartbeat(5, Some(p));
        assert_eq!(unpack_patient(shared.patient_in.load(Acquire)), Some(p));
    }

    #[test]
    fn a_setpoint_flood_crowds_out_no_heartbeat_and_no_reset() {
        let shared = Shared::new(64);
        // Nobody drains: the setpoint queue is full, as under a rogue peer's flood.
        let foreign = |seq| {
            Inbound::Setpoint(
                Setpoint {
                    version: 1,
                    epoch: 9,
                    seq,
                    force_n: 0.0,
                },
                0,
            )
        };
        for seq in 0..(INBOX_CAPACITY as u64 + 100) {
            shared.deliver(foreign(seq));
        }
        assert_eq!(shared.setpoints_overflow.load(Acquire), 100);
        let mut seen = 0;
        // A supervisor's first heartbeat (no epoch followed yet) still arrives...
        shared.heartbeat(5, None);
        assert_eq!(shared.take_heartbeats(&mut seen), (false, Some(5)));
        // ...and, once its epoch is followed, every one is counted, whatever else arrives.
        shared.epoch.store(5, Release);
        shared.heartbeat(5, None);
        shared.heartbeat(7, None); // another epoch's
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
    fn every_setpoint_applied_in_a_period_gets_a_receipt_in_order() {
        // Six setpoints delivered back to back, most of them into one period: each applied one
        // gets a receipt (the command-latency bench times each by its own), oldest first, at
        // most RECEIPTS_PER_PERIOD of one period (the newest).
        let shared = Arc::new(Shared::new(4096));
        let h = spawn(engine(1e-3), shared.clone(), 1000.0, no_rt()).expect("spawn");
        while shared.periods.load(Acquire) < 1 {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        shared.heartbeat(5, None);
        for seq in 1..=6 {
            shared.deliver(Inbound::Setpoint(
                Setpoint {
                    version: 1,
                    epoch: 5,
                    seq,
                    force_n: 10.0 + seq as f64,
                },
                rt::monotonic_ns(),
            ));
        }
        while shared.setpoints_accepted.load(Acquire) < 6 {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        shared.stop.store(true, Release);
        h.join().expect("join");
        let r: Vec<SetpointReceipt> = std::iter::from_fn(|| shared.receipts.pop()).collect();
        let seqs: Vec<u64> = r.iter().map(|x| x.seq).collect();
        assert!(seqs.windows(2).all(|w| w[0] < w[1]), "{seqs:?}");
        assert_eq!(seqs.last(), Some(&6));
        let mut per_sample = std::collections::BTreeMap::new();
        for x in &r {
            *per_sample.entry(x.sample_seq).or_insert(0usize) += 1;
            assert!(x.used_ns >= x.queued_ns);
        }
        assert!(per_sample.values().all(|&n| n <= RECEIPTS_PER_PERIOD));
        // All six but those beyond RECEIPTS_PER_PERIOD of one period (one per period: 1 or 2).
        assert!(r.len() >= RECEIPTS_PER_PERIOD, "{seqs:?}");
    }

    #[test]
    fn setpoints_cross_to_the_loop_and_stop_is_final() {
        let shared = Arc::new(Shared::new(4096));
        let req = no_rt();
        let h = spawn(engine(1e-3), shared.clone(), 1000.0, req).expect("spawn");
        // A setpoint before the loop's first reading is not taken: wait for a period.
        while shared.periods.load(Acquire) < 1 {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        shared.heartbeat(5, None);
        while shared.epoch.load(Acquire) != 5 {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        // The followed supervisor's heartbeat carries the patient: without it the loop would
        // take no setpoint above the pretension (20 N).
        let p = PatientSettings {
            mass_kg: 82.5,
            fall_limit_m: 0.09,
        };
        shared.heartbeat(5, Some(p));
        while shared.patient_held.load(Acquire) == 0 {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        assert_eq!(unpack_patient(shared.patient_held.load(Acquire)), Some(p));
        shared.deliver(Inbound::Setpoint(
            Setpoint {
                version: 1,
                epoch: 5,
                seq: 1,
                force_n: 42.0,
            },
            rt::monotonic_ns(),
        ));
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
        // Its receipt: queued, then used by a sample of this run, after it was queued.
        let r = shared
            .receipts
            .pop()
            .expect("a receipt for the accepted setpoint");
        assert_eq!((r.epoch, r.seq), (5, 1));
        assert!(r.used_ns >= r.queued_ns && r.sample_seq <= last.seq);
        assert_eq!(shared.timing.setpoint_queue_to_use.count(), 1);
    }

    /// Hardware whose read misbehaves in period `at` and every 10th after it, five times:
    /// sleeps, spins or touches fresh memory for about 5 ms. (Five, because a step that
    /// starts from a late wake-up is reported as that wake-up: on a loaded machine one
    /// misbehaving step alone may be.)
    struct Misbehaves {
        period: u64,
        at: u64,
        how: &'static str,
    }

    impl Hardware for Misbehaves {
        fn read(&mut self, _t: f64) -> Reading {
            self.period += 1;
            if (self.at..self.at + 50).contains(&self.period) && (self.period - self.at) % 10 == 0 {
                let t0 = std::time::Instant::now();
                match self.how {
                    "sleep" => std::thread::sleep(std::time::Duration::from_millis(5)),
                    "spin" => while t0.elapsed() < std::time::Duration::from_millis(5) {},
                    _ => {
                        // 64 MiB never touched before: thousands of page faults.
                        let mut v = vec![0u8; 64 << 20];
                        for i in (0..v.len()).step_by(4096) {
                            v[i] = 1;
                        }
                        std::hint::black_box(&v);
                    }
                }
            }
            Reading {
                force_n: 1.0,
                ..Reading::default()
            }
        }
        fn write(&mut self, _u: f64) {}
        fn name(&self) -> &'static str {
            "misbehaves"
        }
    }

    #[test]
    fn a_step_that_runs_over_is_attributed_to_what_it_did() {
        for (how, want) in [
            ("sleep", LateCause::Blocked),
            ("faults", LateCause::PageFaults),
        ] {
            let hw = Misbehaves {
                period: 0,
                at: 50,
                how,
            };
            let shared = Arc::new(Shared::new(4096));
            let h = spawn(engine_on(hw, 1e-3), shared.clone(), 1000.0, no_rt()).expect("spawn");
            while shared.periods.load(Acquire) < 150 {
                std::thread::sleep(std::time::Duration::from_millis(5));
            }
            shared.stop.store(true, Release);
            h.join().expect("join");
            let events: Vec<LateEvent> = std::iter::from_fn(|| shared.late_events.pop()).collect();
            // The misbehaving step (the longest: a loaded machine may add late wake-ups and
            // preempted steps of its own, reported as such) is reported for what it did.
            let e = events
                .iter()
                .filter(|e| e.cause != LateCause::LateWakeup)
                .max_by(|a, b| a.prev_step_us.total_cmp(&b.prev_step_us))
                .unwrap_or_else(|| panic!("{how}: no step overrun among {events:?}"));
            assert_eq!(e.cause, want, "{how}: {e:?}");
            assert!(e.prev_step_us >= 1000.0, "{how}: {e:?}");
            assert!(
                shared.timing.late_events.load(Acquire) >= 1
                    && shared.timing.late_by_cause[LateCause::ALL
                        .iter()
                        .position(|&c| c == want)
                        .expect("a cause")]
                    .load(Acquire)
                        >= 1
            );
            if want == LateCause::PageFaults {
                assert!(e.minor_faults > 1000, "{e:?}");
                assert!(shared.timing.minor_faults.load(Acquire) >= e.minor_faults);
            }
        }
        // and the classification itself
        let u = |minor, inv, vol| rt::ThreadUsage {
            minor_faults: minor,
            major_faults: 0,
            voluntary_switches: vol,
            involuntary_switches: inv,
        };
        assert_eq!(attribute_step(&u(0, 0, 1)), LateCause::LongStep);
        assert_eq!(attribute_step(&u(0, 1, 1)), LateCause::Preempted);
        assert_eq!(attribute_step(&u(0, 0, 3)), LateCause::Blocked);
        assert_eq!(attribute_step(&u(0, 2, 3)), LateCause::Blocked);
        assert_eq!(attribute_step(&u(2, 1, 3)), LateCause::PageFaults);
    }
}
