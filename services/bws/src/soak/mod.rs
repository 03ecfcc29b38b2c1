//! `bws soak`: the whole system (`bws up`: loop, supervisor, viewer; the I/O node with
//! `hardware.kind = "io_node"`) run through a seeded random schedule ([`plan`]) of what a
//! therapist and a patient do, with injected faults and process kills, each episode's outcome
//! checked as it happens. Across the run it samples every process's memory and open files
//! (every 10 s), the loop's lateness and overruns per minute, and the supervisor's reply time.
//! A failed check stops the run with the seed, the episode and the last 30 s of samples saved.

pub mod checks;
pub mod host;
pub mod plan;
pub mod report;
pub mod watch;

use crate::client::Client;
use crate::launch::{self, UpArgs};
use anyhow::{anyhow, bail, Context, Result};
use bws_messages::command::{Command, ProfileShape};
use bws_messages::{
    encode, flags, keys, CommandReply, LoopState, LoopStats, PatientCommand, Sample, SampleBatch,
    SessionState, SimFault, Status, PROTOCOL_VERSION,
};
use clap::Args;
use plan::Episode;
use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// `bws soak` options.
#[derive(Debug, Clone, Args)]
pub struct SoakArgs {
    #[command(flatten)]
    pub up: UpArgs,
    /// Length of the schedule, minutes.
    #[arg(long, default_value_t = 3.0)]
    pub minutes: f64,
    /// The schedule's seed (the same seed, the same schedule).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Where the report (and, on a failure, the last 30 s of samples) goes.
    #[arg(long, default_value = "out/soak")]
    pub out: PathBuf,
    /// Print the schedule (one JSON line per episode: three times the minutes' worth by the
    /// episodes' estimated durations; a run takes it from the start until the minutes have
    /// passed, then ends the session) and exit.
    #[arg(long)]
    pub plan: bool,
}

/// Samples kept for a failure report (30 s at 1 kHz).
const KEEP: usize = 30_000;

/// What the soak's subscriptions saw.
#[derive(Default)]
pub struct Seen {
    status: Option<Status>,
    /// The supervisor's states in the order seen (each change once).
    states: Vec<SessionState>,
    last: VecDeque<Sample>,
    samples: u64,
    seq_gaps: u64,
    next_seq: Option<u64>,
    stats: Option<LoopStats>,
    /// The longest interval between two of the I/O node's readings the loop's reports told
    /// since the watcher last looked, µs (each report's own interval: none is missed).
    io_arrival_gap_us: f64,
    /// The I/O link's stale periods in the last report (a restarted loop counts again), and
    /// every report that had new ones.
    io_stale: Option<u64>,
    link_outages: Vec<host::LinkOutage>,
    /// The loop's overruns in the last report (a restarted loop counts again), and every
    /// report that had new ones.
    overruns: Option<u64>,
    loop_overruns: Vec<host::LoopOverruns>,
    /// Soak time the supervisor's status first named its overrun monitor's trip (the last
    /// such trip).
    overrun_trip_s: Option<f64>,
    /// Statistics reports received.
    stats_reports: u64,
    /// The episode running (its name), and the force error of each kind of episode.
    phase: &'static str,
    errors: std::collections::BTreeMap<&'static str, report::ForceError>,
}

/// What a loop's counter (`now`) gained since the last report (`last`, then set to `now`): 0
/// for the first report (its count may be the loop's start-up) and for a restarted loop's
/// (a count that went down; a stale link at its start is the kill's).
fn new_since(last: &mut Option<u64>, now: u64) -> u64 {
    let new = match *last {
        Some(before) if before <= now => now - before,
        _ => 0,
    };
    *last = Some(now);
    new
}

/// How the supervisor's overrun monitor names its trip (`session::monitors`).
const OVERRUN_TRIP: &str = "loop overruns rising";

/// The harness height's largest range over a second for a patient at rest, m.
const STILL_HARNESS_M: f64 = 0.001;

/// How long the soak's therapist takes to answer a stopped lowering with a reset.
const THERAPIST_REACTION: Duration = Duration::from_secs(1);

/// Resets (the fall held) one lowering may need after faults that stopped it.
const MAX_LOWERING_RESETS: u64 = 3;

/// What is still moving in `last` (a second of samples, newest first), or `None` when the
/// patient is at rest at `target`: the true cable force within 1 % of it (at least 1 N) and
/// the true harness height (where the hardware reports it) within [`STILL_HARNESS_M`].
fn unrest<'s>(last: impl Iterator<Item = &'s Sample>, target: f64) -> Option<String> {
    let range = |(lo, hi): (f64, f64), x: f64| (lo.min(x), hi.max(x));
    let empty = (f64::INFINITY, f64::NEG_INFINITY);
    let (mut force, mut harness, mut n) = (empty, empty, 0usize);
    for s in last {
        force = range(force, s.true_force_n.unwrap_or(s.force_n));
        if let Some(z) = s.harness_m {
            harness = range(harness, z);
        }
        n += 1;
    }
    let (f, z) = (force.1 - force.0, harness.1 - harness.0);
    if n == 0 {
        Some("no samples".into())
    } else if f > (0.01 * target).max(1.0) {
        Some(format!("force range {f:.1} N over 1 s"))
    } else if z > STILL_HARNESS_M {
        Some(format!("harness range {:.1} mm over 1 s", z * 1e3))
    } else {
        None
    }
}

/// One episode as it ran (the report's `schedule`).
#[derive(Debug, Clone, serde::Serialize)]
struct EpisodeRun {
    episode: &'static str,
    /// Since the soak's start, s.
    start_s: f64,
    seconds: f64,
    passed: bool,
    /// The host stalled under it (its check failed on a stale I/O link, or on the overrun
    /// monitor's fault, the host caused; the loop's answer checked): what was measured, and the
    /// check that failed.
    #[serde(skip_serializing_if = "Option::is_none")]
    host_stall: Option<String>,
}

struct Soak<'a> {
    client: &'a Client,
    stack: &'a mut launch::Stack,
    seen: Arc<Mutex<Seen>>,
    /// (soak time s, reply ms) of every command, shared with the watcher.
    replies_ms: Arc<Mutex<Vec<(f64, f64)>>>,
    /// Every command sent but status queries: (name, accepted), for the audit.
    sent: Vec<(String, bool)>,
    /// The stack's (service, pid), shared with the watcher.
    pids: Arc<Mutex<Vec<(String, u32)>>>,
    /// Each viewer life: its first recording file, and whether it was killed.
    viewers: Vec<(Option<PathBuf>, bool)>,
    t0: Instant,
    fall_limit_m: f64,
    /// The mass the therapist entered last, kg.
    mass_kg: f64,
    /// `supervisor.pretension_n`.
    pretension_n: f64,
}

impl Soak<'_> {
    /// The running services' process ids, for the watcher.
    fn note_pids(&self) {
        let now: Vec<(String, u32)> = self
            .stack
            .procs
            .iter()
            .filter_map(|p| p.pid().map(|pid| (p.name.to_string(), pid)))
            .collect();
        if let Ok(mut g) = self.pids.lock() {
            *g = now;
        }
    }

    fn status(&self) -> Option<Status> {
        self.seen.lock().ok().and_then(|s| s.status.clone())
    }

    async fn send(&mut self, cmd: Command) -> Result<CommandReply> {
        let t = Instant::now();
        let name = cmd.name();
        let r = self
            .client
            .send(cmd)
            .await
            .map_err(|e| anyhow!("{name}: {e}"))?;
        if let Ok(mut g) = self.replies_ms.lock() {
            g.push((
                self.t0.elapsed().as_secs_f64(),
                t.elapsed().as_secs_f64() * 1e3,
            ));
        }
        if name != "status" {
            self.sent.push((name.to_string(), r.accepted));
        }
        Ok(r)
    }

    /// The most support a command may set now, as the supervisor says (its status).
    async fn support_limit(&mut self) -> Result<f64> {
        let r = self.send(Command::Status {}).await?;
        r.status
            .support_limit_n
            .ok_or_else(|| anyhow!("the supervisor's status has no support_limit_n"))
    }

    async fn accept(&mut self, cmd: Command) -> Result<CommandReply> {
        let name = cmd.name();
        let r = self.send(cmd).await?;
        if !r.accepted {
            bail!("{name} refused: {:?} {}", r.reason, r.message);
        }
        Ok(r)
    }

    async fn wait_state(&self, want: &[SessionState], secs: f64) -> Result<Status> {
        let mut reached = None;
        self.until(
            secs,
            |me| {
                reached = me.status().filter(|s| want.contains(&s.state));
                Ok(reached.is_some())
            },
            |me| {
                format!(
                    "not {want:?} within {secs:.0} s (status: {:?})",
                    me.status()
                )
            },
        )
        .await?;
        reached.ok_or_else(|| anyhow!("no status"))
    }

    /// Polls `done` every 20 ms until it holds; after `secs` fails saying `what` (asked then,
    /// so that it can tell the last status).
    async fn until(
        &self,
        secs: f64,
        mut done: impl FnMut(&Self) -> Result<bool>,
        what: impl Fn(&Self) -> String,
    ) -> Result<()> {
        let t = Instant::now();
        loop {
            if done(self)? {
                return Ok(());
            }
            if t.elapsed().as_secs_f64() > secs {
                bail!("{}", what(self));
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    /// The samples received since `cursor` (a count of samples received), oldest first, the
    /// cursor moved past them: each sample is seen once, however often the caller polls.
    fn each_since(&self, cursor: &mut u64, mut f: impl FnMut(&Sample)) -> Result<()> {
        let g = self.seen.lock().map_err(|_| anyhow!("poisoned"))?;
        let n = (g.samples.saturating_sub(*cursor) as usize).min(g.last.len());
        for s in g.last.iter().skip(g.last.len() - n) {
            f(s);
        }
        *cursor = g.samples;
        Ok(())
    }

    fn received(&self) -> u64 {
        self.seen.lock().map(|s| s.samples).unwrap_or(0)
    }

    /// The force the cable carries (the simulated truth where there is one: a faulty sensor
    /// reads wrong, the patient still feels the true force) stays within 5 % of `f0` for
    /// `secs`.
    async fn holds(&self, f0: f64, secs: f64, what: &str) -> Result<()> {
        let mut cursor = self.received();
        tokio::time::sleep(Duration::from_secs_f64(secs)).await;
        let mut worst = 0.0f64;
        self.each_since(&mut cursor, |s| {
            worst = worst.max((s.true_force_n.unwrap_or(s.force_n) - f0).abs())
        })?;
        if worst > 0.05 * f0.abs().max(20.0) {
            bail!("{what}: the force moved {worst:.1} N from {f0:.1} N (limit 5 %)");
        }
        Ok(())
    }

    /// Waits until the patient is still: over the last second the true cable force varies
    /// by at most 1 % of `target` and the harness height by at most [`STILL_HARNESS_M`].
    /// The force alone does not tell: the force loop holds it within 1 % under a walking
    /// patient, and a hold (0 V) under a patient still moving is the patient's doing.
    async fn settle(&self, target: f64, what: &str) -> Result<()> {
        let t = Instant::now();
        loop {
            tokio::time::sleep(Duration::from_millis(250)).await;
            let unrest = {
                let g = self.seen.lock().map_err(|_| anyhow!("poisoned"))?;
                unrest(g.last.iter().rev().take(1000), target)
            };
            let Some(unrest) = unrest else {
                return Ok(());
            };
            if t.elapsed() > Duration::from_secs(60) {
                bail!("{what}: the patient did not come to rest in 60 s ({unrest})");
            }
        }
    }

    /// [`Soak::settle`] at the session's target, before a check that the cable is held
    /// (0 V) within 5 %: a held cable under a patient still moving, or still settling on
    /// their legs after a change of support, moves the force with them over the spring.
    async fn settle_before_hold(&self, what: &str) -> Result<()> {
        let target = self.status().map_or_else(|| self.force(), |s| s.target_n);
        self.settle(target, what).await
    }

    async fn patient(&self, mode: &str) -> Result<()> {
        let m = PatientCommand {
            version: PROTOCOL_VERSION,
            mode: mode.into(),
            duration_s: 0.0,
        };
        self.client
            .session()
            .put(keys::patient(&self.stack.unit), encode(&m))
            .await
            .map_err(|e| anyhow!("patient {mode}: {e}"))
    }

    async fn fault(&self, kind: &str, magnitude: f64, duration_s: f64) -> Result<()> {
        let m = SimFault {
            version: PROTOCOL_VERSION,
            kind: kind.into(),
            magnitude,
            delay_s: 0.0,
            duration_s,
        };
        self.client
            .session()
            .put(keys::sim_fault(&self.stack.unit), encode(&m))
            .await
            .map_err(|e| anyhow!("fault {kind}: {e}"))
    }

    fn force(&self) -> f64 {
        self.seen
            .lock()
            .ok()
            .and_then(|s| s.last.back().map(|x| x.true_force_n.unwrap_or(x.force_n)))
            .unwrap_or(0.0)
    }

    /// Reset, then supporting again: ramping back from the measured force, or (a reset that
    /// leaves the supervisor idle) a new start with the same patient and support.
    async fn reset_to_supporting(&mut self) -> Result<()> {
        use SessionState::*;
        self.accept(Command::Reset {}).await?;
        let s = self
            .wait_state(&[Supporting, Ramping, Pretensioning, Idle], 10.0)
            .await?;
        if s.state == Idle {
            self.accept(Command::Start {}).await?;
        }
        self.wait_state(&[Supporting], 60.0).await?;
        Ok(())
    }

    /// Sets the support to `pct` % of the entered body weight. A therapist may ask for more
    /// than the unit's limits allow (a heavy patient at a high share is more than the spring
    /// carries): then the refusal must name the limit (`limit_exceeded`), nothing changes, and
    /// the support is set to the most the unit allows. Returns the target, N.
    async fn set_support(&mut self, pct: f64) -> Result<f64> {
        let want = pct / 100.0 * self.mass_kg * bws_config::G;
        let cmd = Command::SetSupport {
            force_n: None,
            percent_bw: Some(pct),
        };
        let limit = self.support_limit().await?;
        if want <= limit {
            return Ok(self.accept(cmd).await?.status.target_n);
        }
        let before = self.status().map(|s| s.target_n);
        let r = self.send(cmd).await?;
        if r.accepted || r.reason != Some(bws_messages::Reason::LimitExceeded) {
            bail!(
                "set_support {pct} % ({want:.0} N, over the unit's limits) was not refused \
                 as limit_exceeded: {:?} {:?} {}",
                r.accepted,
                r.reason,
                r.message
            );
        }
        if before.is_some() && r.status.target_n.to_bits() != before.unwrap_or(0.0).to_bits() {
            bail!(
                "a refused set_support moved the target to {} N",
                r.status.target_n
            );
        }
        let most = limit.floor();
        Ok(self
            .accept(Command::SetSupport {
                force_n: Some(most),
                percent_bw: None,
            })
            .await?
            .status
            .target_n)
    }

    /// Lowers the caught patient (`bws ctl lower --rate 10cm/s`) and waits until the loop
    /// holds them again: on the floor, or standing on their own legs (lowering, then
    /// arrested: each sample looked at once, so the arrest before the lowering is not taken
    /// for its end). A sensor, link or drive fault that stops the motor on the way (a stalled
    /// host's stale I/O link) is what a therapist would answer: a reset that keeps the fall,
    /// then the lowering again (SAFETY row 56), at most [`MAX_LOWERING_RESETS`] times.
    async fn lower_until_held(&mut self) -> Result<()> {
        let mut cursor = self.received();
        let mut resets = 0;
        self.lower(&mut resets).await?;
        let t = Instant::now();
        let mut lowering = false;
        let mut held = false;
        let mut stopped = 0u32;
        loop {
            self.each_since(&mut cursor, |s| match s.state {
                LoopState::Lowering => lowering = true,
                LoopState::Arrested if lowering => held = true,
                LoopState::MotorStopped if s.flags & flags::FALL != 0 => {
                    stopped |= s.flags & flags::STOPS_ARREST
                }
                _ => {}
            })?;
            if held {
                return Ok(());
            }
            if stopped != 0 {
                if resets == MAX_LOWERING_RESETS {
                    bail!(
                        "lowering: stopped by {} again after {resets} resets",
                        flags::names(stopped).join(", ")
                    );
                }
                let why = format!(
                    "the lowering stopped on {}",
                    flags::names(stopped).join(", ")
                );
                self.reset_for(&mut resets, &why).await?;
                cursor = self.received();
                self.lower(&mut resets).await?;
                (lowering, stopped) = (false, 0);
            }
            let allowed = 60 + 30 * resets;
            if t.elapsed() > Duration::from_secs(allowed) {
                bail!(
                    "lowering: not held again after {allowed} s ({resets} resets; lowering \
                     seen: {lowering})"
                );
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    /// `lower` at 10 cm/s. Refused because a sensor, link or drive fault stopped the arrest's
    /// motor before it (the supervisor says "reset first"), it is what a therapist does: a
    /// reset that keeps the fall, then `lower` again, counted in `resets` (at most
    /// [`MAX_LOWERING_RESETS`] in all).
    async fn lower(&mut self, resets: &mut u64) -> Result<()> {
        let r = self.send(Command::Lower { rate_m_per_s: 0.1 }).await?;
        if r.accepted {
            return Ok(());
        }
        let stopping = flags::stopping_arrest(r.status.loop_flags);
        match stopping {
            Some(f)
                if r.reason == Some(bws_messages::Reason::InvalidState)
                    && *resets < MAX_LOWERING_RESETS =>
            {
                let why = format!("lower refused while {f} stops the motor");
                self.reset_for(resets, &why).await?;
                self.accept(Command::Lower { rate_m_per_s: 0.1 }).await?;
                Ok(())
            }
            _ => bail!("lower refused: {:?} {}", r.reason, r.message),
        }
    }

    /// What a therapist does first when a fault stopped the arrest's motor (`why`): a reset
    /// that keeps the fall (then `lower` again), counted in `resets`.
    async fn reset_for(&mut self, resets: &mut u64, why: &str) -> Result<()> {
        *resets += 1;
        eprintln!("[soak] {why}: reset (the fall held), lowering again");
        // A therapist reads the screen before pressing reset: a burst of stalls of the host
        // (16 ms of both CPUs every 100 ms for a second, measured) does not use up a
        // lowering's resets in 0.3 s.
        tokio::time::sleep(THERAPIST_REACTION).await;
        self.reset_keeping_fall().await
    }

    /// A reset with the fall held: accepted once the supervisor has seen what stopped the
    /// motor, the state staying `fall_arrested`; then the loop holds with only the fall (and
    /// its companions) latched.
    async fn reset_keeping_fall(&mut self) -> Result<()> {
        let t = Instant::now();
        loop {
            let r = self.send(Command::Reset {}).await?;
            if r.accepted {
                if r.status.state != SessionState::FallArrested {
                    bail!("a reset while the fall was held left {:?}", r.status.state);
                }
                break;
            }
            // The supervisor's last sample may not show the fault yet: the reset is refused
            // as "no fault stops its motor" until it does.
            if t.elapsed() > Duration::from_secs(5) {
                bail!(
                    "reset with the fall held refused for 5 s: {:?} {}",
                    r.reason,
                    r.message
                );
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
        let mut cursor = self.received();
        let own = flags::FALL_HELD;
        let mut again = false;
        self.until(
            10.0,
            |me| {
                me.each_since(&mut cursor, |s| {
                    again |= s.state == LoopState::Arrested && s.flags & flags::LATCHED & !own == 0
                })?;
                Ok(again)
            },
            |_| "the loop did not hold the fall again within 10 s of the reset".into(),
        )
        .await
    }

    async fn episode(&mut self, e: &Episode) -> Result<()> {
        use SessionState::*;
        match e {
            Episode::Session {
                mass_kg,
                ramp_n_per_s,
                support_pct,
            } => {
                let r = self.send(Command::SetPatient { mass_kg: *mass_kg }).await?;
                if !r.accepted {
                    // The last session's target may exceed this patient's share of weight: a
                    // therapist lowers the target first (to the pretension), then enters them.
                    if r.reason != Some(bws_messages::Reason::LimitExceeded) {
                        bail!("set_patient refused: {:?} {}", r.reason, r.message);
                    }
                    self.accept(Command::SetSupport {
                        force_n: Some(self.pretension_n),
                        percent_bw: None,
                    })
                    .await?;
                    self.accept(Command::SetPatient { mass_kg: *mass_kg })
                        .await?;
                }
                self.mass_kg = *mass_kg;
                self.accept(Command::SetRamp {
                    rate_n_per_s: *ramp_n_per_s,
                })
                .await?;
                self.set_support(*support_pct).await?;
                self.accept(Command::Start {}).await?;
                let s = self
                    .wait_state(&[Supporting], e.expected_s() + 20.0)
                    .await?;
                self.holds(s.target_n, 1.0, "supporting").await?;
            }
            Episode::ChangeSupport { support_pct } => {
                let target = self.set_support(*support_pct).await?;
                self.until(
                    30.0,
                    |me| Ok((me.force() - target).abs() <= 0.05 * target),
                    |_| format!("the support never reached {target:.0} N"),
                )
                .await?;
                self.wait_state(&[Supporting], 20.0).await?;
                self.holds(target, 1.0, "new support").await?;
            }
            Episode::Walk { seconds } => {
                let target = self.status().map_or(0.0, |s| s.target_n);
                self.patient("walking").await?;
                self.holds(target, *seconds, "walking").await?;
                self.patient("standing").await?;
                self.wait_state(&[Supporting], 5.0).await?;
                self.settle(target, "after walking").await?;
            }
            Episode::Sine {
                amplitude_n,
                frequency_hz,
                seconds,
            } => {
                let target = self.status().map_or(0.0, |s| s.target_n);
                let sine = Command::StartProfile {
                    shape: ProfileShape::Sine,
                    amplitude_n: *amplitude_n,
                    duration_s: *seconds,
                    taper_s: None,
                    frequency_hz: Some(*frequency_hz),
                    f0_hz: None,
                    f1_hz: None,
                };
                let most = self.support_limit().await?;
                if target + amplitude_n > most {
                    // Its peak would pass the unit's limits: refused by name, nothing changes.
                    let r = self.send(sine).await?;
                    if r.accepted || r.reason != Some(bws_messages::Reason::LimitExceeded) {
                        bail!(
                            "a sine peaking at {:.1} N (limit {most:.1} N) was not refused as \
                             limit_exceeded: {:?} {:?} {}",
                            target + amplitude_n,
                            r.accepted,
                            r.reason,
                            r.message
                        );
                    }
                    self.holds(target, 1.0, "a refused sine").await?;
                    return Ok(());
                }
                self.accept(sine).await?;
                tokio::time::sleep(Duration::from_secs_f64(seconds + 1.0)).await;
                let s = self.wait_state(&[Supporting], 10.0).await?;
                if s.profile.is_some() {
                    bail!("the sine is still running after its {seconds} s");
                }
                self.holds(target, 1.0, "after the sine").await?;
            }
            Episode::SitAndStand => {
                self.accept(Command::AllowSit {}).await?;
                self.patient("sit").await?;
                tokio::time::sleep(Duration::from_secs(5)).await;
                self.wait_state(&[Supporting], 1.0).await?;
                self.patient("stand").await?;
                tokio::time::sleep(Duration::from_secs(5)).await;
                self.accept(Command::SetFallLimit {
                    limit_m: self.fall_limit_m,
                })
                .await?;
                let st = self.wait_state(&[Supporting], 5.0).await?;
                self.settle(st.target_n, "after standing up").await?;
            }
            Episode::Stumble => {
                self.patient("stumble").await?;
                tokio::time::sleep(Duration::from_secs(3)).await;
                // A stumble deep enough is a fall: caught, then handled as one.
                if self.status().is_some_and(|s| s.state == FallArrested) {
                    self.recover_from_fall().await?;
                }
                let st = self.wait_state(&[Supporting], 10.0).await?;
                self.settle(st.target_n, "after the stumble").await?;
            }
            Episode::FallLowered => {
                self.patient("fall").await?;
                self.wait_state(&[FallArrested], 5.0).await?;
                self.lower_until_held().await?;
                // On the floor the cable may still settle for a moment above the pretension.
                let mut refused = None;
                for _ in 0..10 {
                    let r = self.send(Command::Stop {}).await?;
                    if r.accepted {
                        refused = None;
                        break;
                    }
                    refused = Some(format!("{:?}: {}", r.reason, r.message));
                    tokio::time::sleep(Duration::from_millis(500)).await;
                }
                if let Some(why) = refused {
                    bail!("stop refused for 5 s after the patient was lowered: {why}");
                }
                self.wait_state(&[Idle], 10.0).await?;
                self.patient("stand").await?;
                tokio::time::sleep(Duration::from_secs(4)).await;
            }
            Episode::FallResumed => {
                self.patient("fall").await?;
                self.wait_state(&[FallArrested], 5.0).await?;
                self.recover_from_fall().await?;
            }
            Episode::SensorFault { kind } => {
                self.settle_before_hold("before the fault").await?;
                let f0 = self.force();
                // As the safety drills inject them (tests/safety.rs).
                let (magnitude, duration_s) = match kind.as_str() {
                    "jump" => (15.0, 0.0),
                    "dropout" => (0.0, 0.2),
                    _ => (0.0, 0.3),
                };
                self.fault(kind, magnitude, duration_s).await?;
                self.wait_state(&[Fault], 3.0).await?;
                self.holds(f0, 2.0, "a fault").await?;
                self.fault("clear", 0.0, 0.0).await?;
                tokio::time::sleep(Duration::from_millis(300)).await;
                self.reset_to_supporting().await?;
            }
            Episode::Estop => {
                self.settle_before_hold("before the e-stop").await?;
                let f0 = self.force();
                self.accept(Command::Estop {}).await?;
                self.wait_state(&[EmergencyStop], 2.0).await?;
                self.holds(f0, 2.0, "the e-stop").await?;
                self.reset_to_supporting().await?;
            }
            Episode::KillSupervisor => {
                let f0 = self.force();
                self.stack.kill("supervisor");
                self.holds(f0, 2.0, "the supervisor dead").await?;
                // The dead one's last status is not the new one's: wait for the new one's.
                if let Ok(mut g) = self.seen.lock() {
                    g.status = None;
                }
                self.stack.respawn("supervisor")?;
                self.note_pids();
                let s = self.wait_state(&[Supporting, Fault, Ramping], 20.0).await?;
                if s.state == Fault {
                    // The new supervisor takes the patient from the loop's statistics (once a
                    // second) and refuses a reset until then (SAFETY row 55).
                    let m = self.mass_kg;
                    self.until(
                        5.0,
                        |me| Ok(me.status().and_then(|s| s.patient_mass_kg) == Some(m)),
                        |me| {
                            format!(
                                "the new supervisor did not take the {m} kg patient from the \
                                 loop in 5 s: {:?}",
                                me.status()
                            )
                        },
                    )
                    .await?;
                    self.reset_to_supporting().await?;
                }
                self.wait_state(&[Supporting], 30.0).await?;
            }
            Episode::KillViewer => {
                self.stack.kill("viewer");
                if let Some(v) = self.viewers.last_mut() {
                    v.1 = true;
                }
                self.stack.respawn("viewer")?;
                self.viewers
                    .push((self.stack.recording().map(PathBuf::from), false));
                self.note_pids();
            }
            Episode::KillLoop => {
                // The I/O node holds the cable while no loop runs (seed 1, episode 38: a
                // 55 kg patient still settling after a new support moved the held force 3.4 N).
                self.settle_before_hold("before the loop's kill").await?;
                let f0 = self.force();
                self.stack.kill("control-loop");
                // The supervisor sees the loop's telemetry stop (telemetry_timeout_ms) and holds
                // the session in fault: wait for that, not the status from before the kill.
                self.wait_state(&[Fault], 5.0).await?;
                let mut cursor = self.received();
                self.stack.respawn("control-loop")?;
                self.note_pids();
                // The new loop's first second: the I/O node held the cable while no loop ran,
                // and the new loop holds it until the supervisor adopts it.
                self.until(
                    20.0,
                    |me| Ok(me.received() >= cursor + 1000),
                    |_| "the restarted loop published no 1000 samples in 20 s".into(),
                )
                .await?;
                let mut worst = 0.0f64;
                self.each_since(&mut cursor, |s| {
                    worst = worst.max((s.true_force_n.unwrap_or(s.force_n) - f0).abs())
                })?;
                if worst > 0.05 * f0.abs().max(20.0) {
                    bail!(
                        "after the loop's restart the force moved {worst:.1} N from {f0:.1} N \
                         (limit 5 %)"
                    );
                }
                self.reset_to_supporting().await?;
            }
            Episode::Stop => {
                self.accept(Command::Stop {}).await?;
                self.wait_state(&[Idle], 60.0).await?;
            }
            Episode::Rest { seconds } => {
                tokio::time::sleep(Duration::from_secs_f64(*seconds)).await;
            }
        }
        if let Some(f) = self.stack.failed() {
            bail!("{f}");
        }
        Ok(())
    }

    /// An episode that started at soak time `from_s` failed: was it the machine's doing? It was
    /// when every stale period of the I/O link in it lies where the CPU probes measured the
    /// machine stalled (`stalls`, [`host::attribute`]), or, when the supervisor's overrun
    /// monitor tripped, when the stalls cover the loop's missed periods before the trip
    /// ([`host::attribute_overruns`]). Then the loop's answer is checked (on a stale link:
    /// every sample under the latched sensor fault commanded 0 V, the cable held; under the
    /// overrun fault: the force held within 5 % of the frozen setpoint), and the soak answers
    /// as a therapist would: the patient stands, a reset (the fall held, if one was caught),
    /// and the session is where the schedule has it after this episode (`supporting`).
    /// `Ok(Err(why))`: not the host's.
    async fn answer_host_stall(
        &mut self,
        from_s: f64,
        stalls: &Mutex<Vec<host::HostStall>>,
        supporting: bool,
    ) -> Result<std::result::Result<String, String>> {
        use SessionState::*;
        // The loop reports its link and its overruns once a second, for the second before:
        // a check that failed at once (three resets of a lowering in 0.3 s) comes before the
        // report of what stopped it. Two reports more hold it.
        let reports = self.seen.lock().map(|g| g.stats_reports).unwrap_or(0);
        let t = Instant::now();
        while t.elapsed() < Duration::from_secs(5)
            && self.seen.lock().map(|g| g.stats_reports).unwrap_or(0) < reports + 2
        {
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        let measured = stalls.lock().map(|g| g.clone()).unwrap_or_default();
        let list = |covering: &[host::HostStall]| {
            let mut longest = covering.to_vec();
            longest.sort_by(|a, b| b.ms.total_cmp(&a.ms));
            let mut l = longest
                .iter()
                .take(5)
                .map(|c| {
                    format!(
                        "{:.0} ms on CPU {} at {:.1} s ({:.0} ms of steal)",
                        c.ms, c.cpu, c.to_s, c.steal_ms
                    )
                })
                .collect::<Vec<_>>()
                .join(", ");
            if covering.len() > 5 {
                l.push_str(&format!(" and {} shorter", covering.len() - 5));
            }
            l
        };
        let tripped = {
            let g = self.seen.lock().map_err(|_| anyhow!("poisoned"))?;
            // The trip in effect (it may have come at the end of the episode before, which
            // passed before the status said it).
            let in_effect = g
                .status
                .as_ref()
                .and_then(|st| st.fault.as_deref())
                .is_some_and(|f| f.starts_with(OVERRUN_TRIP));
            g.overrun_trip_s.filter(|_| in_effect).map(|t| {
                let period_ms = g.stats.as_ref().map_or(1.0, |st| 1e3 / st.rate_hz);
                let reports = g.loop_overruns.clone();
                // The force the frozen setpoint holds, over the last 2 s of samples (after
                // the trip: the episode's check waited longer than that for its state).
                let unheld = g
                    .last
                    .iter()
                    .rev()
                    .take((2e3 / period_ms) as usize)
                    .filter(|x| x.state == LoopState::Tracking)
                    .filter_map(|x| x.true_force_n.map(|f| (x.seq, f, x.reference_n)))
                    .find(|(_, f, r)| (f - r).abs() > 0.05 * r.abs().max(20.0));
                (t, period_ms, reports, unheld)
            })
        };
        let what = if let Some((trip_s, period_ms, reports, unheld)) = tripped {
            let covering = match host::attribute_overruns(&reports, &measured, period_ms, trip_s) {
                Ok(c) => c,
                Err(why) => return Ok(Err(why)),
            };
            if let Some((seq, f, r)) = unheld {
                bail!("sample {seq}: the force {f:.1} N under the overrun fault, {r:.1} N held");
            }
            format!(
                "the supervisor's overrun monitor tripped at {trip_s:.1} s on missed periods \
                 under host stalls of {}",
                list(&covering)
            )
        } else {
            let (outages, driven) = {
                let g = self.seen.lock().map_err(|_| anyhow!("poisoned"))?;
                let outages: Vec<host::LinkOutage> = g
                    .link_outages
                    .iter()
                    .filter(|o| o.at_s >= from_s)
                    .cloned()
                    .collect();
                let driven = g
                    .last
                    .iter()
                    .filter(|x| x.flags & flags::SENSOR_FAULT != 0 && x.command_v != 0.0)
                    .map(|x| (x.seq, x.command_v))
                    .next();
                (outages, driven)
            };
            let covering = match host::attribute(&outages, &measured) {
                Ok(c) => c,
                Err(why) => return Ok(Err(why)),
            };
            if let Some((seq, v)) = driven {
                bail!(
                    "sample {seq} commanded {v} V under the stale link's sensor fault (must be 0 V)"
                );
            }
            format!(
                "{} stale periods of the I/O link (readings up to {:.0} ms apart) under host \
                 stalls of {}",
                outages.iter().map(|o| o.stale_periods).sum::<u64>(),
                outages.iter().map(|o| o.gap_ms).fold(0.0, f64::max),
                list(&covering)
            )
        };
        eprintln!("[soak] the host stalled: {what}; the loop held; answering");
        self.patient("stand").await?;
        tokio::time::sleep(Duration::from_secs(4)).await;
        let state = self.status().map(|s| s.state);
        if state == Some(FallArrested) {
            // A fault that stopped the arrest's motor is answered by the lowering itself
            // (`lower`: reset with the fall held, then lower).
            self.recover_from_fall().await?;
        } else if matches!(state, Some(Fault | EmergencyStop)) && supporting {
            self.reset_to_supporting().await?;
        } else if matches!(state, Some(Fault | EmergencyStop)) {
            self.accept(Command::Reset {}).await?;
            self.wait_state(&[Supporting, Ramping, Pretensioning, Idle], 10.0)
                .await?;
        }
        if supporting {
            let st = self.wait_state(&[Supporting], 60.0).await?;
            self.settle(st.target_n, "after the host's stall").await?;
            // The fall limit as the schedule keeps it (a sit may have been under way), armed
            // with the patient standing still.
            self.accept(Command::SetFallLimit {
                limit_m: self.fall_limit_m,
            })
            .await?;
        } else {
            if self.status().is_some_and(|s| s.state != Idle) {
                self.accept(Command::Stop {}).await?;
            }
            self.wait_state(&[Idle], 30.0).await?;
        }
        Ok(Ok(what))
    }

    /// The patient caught and held: they stand again, the harness is lowered until they carry
    /// themselves, and the session resumes.
    async fn recover_from_fall(&mut self) -> Result<()> {
        self.patient("stand").await?;
        tokio::time::sleep(Duration::from_secs(4)).await;
        self.lower_until_held().await?;
        let mut last = None;
        for _ in 0..5 {
            let r = self.send(Command::Resume {}).await?;
            if r.accepted {
                let st = self.wait_state(&[SessionState::Supporting], 30.0).await?;
                self.settle(st.target_n, "after the resume").await?;
                return Ok(());
            }
            last = Some(r);
            tokio::time::sleep(Duration::from_millis(500)).await;
        }
        bail!("resume refused five times: {last:?}")
    }
}

/// Runs `bws soak`; returns the exit code (1: a check failed).
pub async fn run(cfg: bws_config::Config, config: Option<PathBuf>, a: &SoakArgs) -> Result<i32> {
    if !(a.minutes > 0.0 && a.minutes.is_finite()) {
        bail!("--minutes {}: must be > 0", a.minutes);
    }
    let io_node = cfg.hardware.kind == bws_config::HardwareKind::IoNode;
    // The episodes' durations are estimates: the schedule holds three times the minutes'
    // worth, and the run takes it from the start until the minutes have passed.
    let schedule = plan::plan(a.seed, 3.0 * a.minutes, io_node);
    if a.plan {
        for e in &schedule {
            println!("{}", serde_json::to_string(e)?);
        }
        return Ok(0);
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    // The audit file's length before the supervisor starts: the soak's records follow it.
    let audit_path = cfg.supervisor.audit_path.clone().map(PathBuf::from);
    let audit_from = audit_path
        .as_ref()
        .and_then(|p| std::fs::metadata(p).ok())
        .map_or(0, |m| m.len());
    let started = std::time::SystemTime::now();
    let (mut stack, client) = launch::bring_up(&cfg, config, &a.up, "soak").await?;
    let unit = stack.unit.clone();
    let t0 = Instant::now();
    let t0_unix = std::time::SystemTime::now();
    // The machine's stalls, measured beside the run from its start (a probe on each CPU).
    let stalls: Arc<Mutex<Vec<host::HostStall>>> = Arc::default();
    let probes = host::Probes::spawn(t0, stalls.clone()).context("starting the CPU probes")?;
    if !probes.refused.is_empty() {
        // Probes that are not real-time stall behind the unit's own threads: no outage is
        // put down to the machine.
        eprintln!(
            "bws soak: the CPU probes are not real-time ({}): a stale link is never put down to \
             the machine",
            probes.refused.join("; ")
        );
        drop(probes);
        if let Ok(mut g) = stalls.lock() {
            g.clear();
        }
    }
    let seen: Arc<Mutex<Seen>> = Arc::default();
    let s1 = seen.clone();
    let _status = bws_bus::subscribe(
        client.session(),
        keys::status(&unit),
        move |m: Result<Status, _>| {
            if let (Ok(st), Ok(mut g)) = (m, s1.lock()) {
                if g.states.last() != Some(&st.state) {
                    g.states.push(st.state);
                }
                let overrun_trip = |s: &Status| {
                    s.fault
                        .as_deref()
                        .is_some_and(|f| f.starts_with(OVERRUN_TRIP))
                };
                if overrun_trip(&st) && !g.status.as_ref().is_some_and(overrun_trip) {
                    g.overrun_trip_s = Some(t0.elapsed().as_secs_f64());
                }
                g.status = Some(st);
            }
        },
    )
    .await?;
    let s2 = seen.clone();
    let _samples = bws_bus::subscribe(
        client.session(),
        keys::samples(&unit),
        move |m: Result<SampleBatch, _>| {
            if let (Ok(b), Ok(mut g)) = (m, s2.lock()) {
                for s in b.samples {
                    if let Some(n) = g.next_seq {
                        if s.seq > n {
                            g.seq_gaps += s.seq - n;
                        }
                    }
                    g.next_seq = Some(s.seq + 1);
                    g.samples += 1;
                    if g.last.len() == KEEP {
                        g.last.pop_front();
                    }
                    if let (LoopState::Tracking, Some(f)) = (s.state, s.true_force_n) {
                        let phase = g.phase;
                        g.errors.entry(phase).or_default().add(f - s.reference_n);
                    }
                    g.last.push_back(s);
                }
            }
        },
    )
    .await?;
    let s3 = seen.clone();
    let _stats = bws_bus::subscribe(
        client.session(),
        keys::stats(&unit),
        move |m: Result<LoopStats, _>| {
            if let (Ok(st), Ok(mut g)) = (m, s3.lock()) {
                if let Some(io) = &st.io {
                    g.io_arrival_gap_us = g.io_arrival_gap_us.max(io.arrival_gap_recent_max_us);
                    let new = new_since(&mut g.io_stale, io.stale_periods);
                    if new > 0 {
                        g.link_outages.push(host::LinkOutage {
                            at_s: t0.elapsed().as_secs_f64(),
                            stale_periods: new,
                            gap_ms: io.arrival_gap_recent_max_us / 1e3,
                        });
                    }
                }
                let new = new_since(&mut g.overruns, st.overruns);
                if new > 0 {
                    g.loop_overruns.push(host::LoopOverruns {
                        at_s: t0.elapsed().as_secs_f64(),
                        overruns: new,
                    });
                }
                g.stats = Some(st);
                g.stats_reports += 1;
            }
        },
    )
    .await?;
    let fall_limit_m = cfg.fall.default_limit_m;
    let first_recording = stack.recording().map(PathBuf::from);
    let mut soak = Soak {
        client: &client,
        stack: &mut stack,
        seen: seen.clone(),
        replies_ms: Arc::default(),
        sent: Vec::new(),
        pids: Arc::default(),
        viewers: vec![(first_recording.clone(), false)],
        t0,
        fall_limit_m,
        mass_kg: cfg.patient.mass_kg,
        pretension_n: cfg.supervisor.pretension_n,
    };
    soak.note_pids();
    let watched: Arc<Mutex<watch::Watched>> = Arc::default();
    let watcher = watch::spawn(
        watch::Inputs {
            seen: seen.clone(),
            replies: soak.replies_ms.clone(),
            pids: soak.pids.clone(),
            t0,
        },
        watched.clone(),
    );
    // SIGINT or SIGTERM ends the run where it is, with its report.
    let mut signals = bws_service::Signals::install()?;
    let mut interrupted_by: Option<&'static str> = None;
    let mut failure = None;
    let mut done = 0usize;
    let mut episodes: Vec<EpisodeRun> = Vec::new();
    let mut supporting = false;
    let end = Episode::Stop;
    for (i, e) in schedule.iter().enumerate() {
        let e = if t0.elapsed().as_secs_f64() < 60.0 * a.minutes {
            e
        } else if supporting {
            // Time is up: the session ends as a therapist ends it.
            &end
        } else {
            break;
        };
        supporting = e.ends_supporting(supporting);
        eprintln!(
            "[soak {} at {:.1} min] {}",
            i + 1,
            t0.elapsed().as_secs_f64() / 60.0,
            serde_json::to_string(e)?
        );
        if let Ok(mut g) = seen.lock() {
            g.phase = e.name();
        }
        let at = t0.elapsed().as_secs_f64();
        let r = tokio::select! {
            r = soak.episode(e) => r,
            sig = signals.recv() => {
                // Stopped by hand: the report is written as for a failure, nothing answered.
                interrupted_by = Some(sig);
                Err(anyhow!("{sig}: the soak was stopped by hand during this episode"))
            }
        };
        soak.note_pids();
        let mut host_stall = None;
        let r = match r {
            Err(err) if interrupted_by.is_some() => Err(err),
            Err(err) => match soak.answer_host_stall(at, &stalls, supporting).await {
                Ok(Ok(what)) => {
                    host_stall = Some(format!("{what} (the episode's check: {err:#})"));
                    Ok(())
                }
                Ok(Err(not_host)) => Err(anyhow!("{err:#} (not the host's: {not_host})")),
                Err(answer) => Err(anyhow!(
                    "{err:#}; the host had stalled, and answering it failed: {answer:#}"
                )),
            },
            ok => ok,
        };
        episodes.push(EpisodeRun {
            episode: e.name(),
            start_s: at,
            seconds: t0.elapsed().as_secs_f64() - at,
            passed: r.is_ok() && host_stall.is_none(),
            host_stall,
        });
        match r {
            Ok(()) => done += 1,
            Err(err) => {
                failure = Some((i, e.clone(), format!("{err:#}")));
                break;
            }
        }
    }
    if let Ok(mut g) = seen.lock() {
        g.phase = "end";
    }
    drop(watcher);
    let replies = soak
        .replies_ms
        .lock()
        .map(|r| r.clone())
        .unwrap_or_default();
    let sent = std::mem::take(&mut soak.sent);
    let viewers = std::mem::take(&mut soak.viewers);
    let (samples, gaps, states, errors, last) = seen
        .lock()
        .map(|g| {
            (
                g.samples,
                g.seq_gaps,
                g.states.clone(),
                g.errors.clone(),
                g.last.clone(),
            )
        })
        .map_err(|_| anyhow!("poisoned"))?;
    let dropped: u64;
    let (memory, minutes) = {
        let mut w = watched.lock().map_err(|_| anyhow!("poisoned"))?;
        w.finish(&replies);
        dropped = w.minutes.iter().map(|m| m.dropped_samples).sum();
        (w.memory.clone(), w.minutes.clone())
    };
    let csv = a.out.join(format!("soak-{}-last-30s.csv", a.seed));
    if failure.is_some() {
        write_csv(&csv, &last)?;
    }
    // The services stop (the viewer closes its file) before the files are read.
    let stops = stack.stop();
    // What each service's last life said as it stopped (the node: its physics thread's worst
    // wake-up and publication, readings sent, watchdog trips).
    let stopped_lines: serde_json::Map<String, serde_json::Value> = stack
        .procs
        .iter()
        .filter_map(|p| {
            let line = p.events().into_iter().find(|e| e["event"] == "stopped")?;
            Some((p.name.to_string(), line))
        })
        .collect();
    let growth = watch::growth(&memory);
    let records = match &audit_path {
        Some(p) => Some(checks::read_audit(p, audit_from)?),
        None => None,
    };
    let audit = records
        .as_ref()
        .map(|r| checks::check_audit(r, "soak", &sent, &states));
    let unix0 = t0_unix
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64());
    let spans: Vec<(String, f64, f64)> = episodes
        .iter()
        .map(|e| {
            let a = unix0 + e.start_s;
            // An episode the host interrupted: its faults are the stale link's.
            let name = if e.host_stall.is_some() {
                checks::HOST_STALL
            } else {
                e.episode
            };
            (name.to_string(), a, a + e.seconds)
        })
        .collect();
    let measured_stalls = stalls.lock().map(|g| g.clone()).unwrap_or_default();
    let interrupted = episodes.iter().filter(|e| e.host_stall.is_some()).count();
    let (faults, unexpected) = records
        .as_ref()
        .map(|r| checks::unexpected_faults(r, &spans))
        .unwrap_or_default();
    let recordings = recordings_of(first_recording.as_deref(), started, &viewers)?;
    let rec_report = checks::check_recordings(&recordings);
    let mut problems: Vec<String> = Vec::new();
    if gaps > 0 {
        problems.push(format!(
            "{gaps} samples missing from what the soak received"
        ));
    }
    if dropped > 0 {
        problems.push(format!("the loop's publisher dropped {dropped} samples"));
    }
    if let Some(au) = &audit {
        problems.extend(au.problems.iter().map(|p| format!("audit: {p}")));
    }
    problems.extend(
        rec_report
            .problems
            .iter()
            .map(|p| format!("recordings: {p}")),
    );
    problems.extend(unexpected.iter().cloned());
    problems.extend(watch::growth_problems(&growth));
    let report = serde_json::json!({
        "seed": a.seed,
        "minutes": a.minutes,
        "ran_minutes": t0.elapsed().as_secs_f64() / 60.0,
        "hardware": if io_node { "io_node" } else { "simulated" },
        "episodes": episodes.len(),
        "passed": done,
        "failure": failure.as_ref().map(|(i, e, m)| serde_json::json!({"index": i, "episode": e, "error": m, "last_30s": csv})),
        "problems": problems,
        "samples_received": samples,
        "samples_missing": gaps,
        "samples_dropped_by_loop": dropped,
        "recordings": rec_report,
        "audit": audit,
        "faults": faults,
        "unexpected_faults": unexpected,
        "memory_growth_after_first_minute": growth,
        "memory_not_judged": watch::unjudged(&growth),
        "force_error_by_episode": errors,
        "per_minute": minutes,
        "schedule": episodes,
        // Every stall over STALL_MS; of the shorter ones, their number and time.
        "host_stalls": measured_stalls.iter().filter(|s| s.ms > host::STALL_MS).collect::<Vec<_>>(),
        "host_short_stalls": {
            "over_ms": host::RECORD_MS,
            "up_to_ms": host::STALL_MS,
            "count": measured_stalls.iter().filter(|s| s.ms <= host::STALL_MS).count(),
            "total_ms": measured_stalls.iter().filter(|s| s.ms <= host::STALL_MS).map(|s| s.ms).sum::<f64>(),
        },
        "stopped_lines": stopped_lines,
        "interrupted_by_host": interrupted,
        "stopped_by_signal": interrupted_by,
    });
    let path = a.out.join(format!("soak-{}.json", a.seed));
    std::fs::write(&path, serde_json::to_string_pretty(&report)?)?;
    let png = a.out.join(format!("soak-{}.png", a.seed));
    let rrd = a.out.join(format!("soak-{}.rrd", a.seed));
    let figures = report::Figures {
        memory: &memory,
        minutes: &minutes,
        errors: &errors,
    };
    if let Err(e) = report::png(&png, &cfg.font_path, a.seed, &figures) {
        problems.push(format!("the plot: {e:#}"));
    }
    if let Err(e) = report::rrd(&rrd, a.seed, &figures) {
        problems.push(format!("the Rerun report: {e:#}"));
    }
    eprintln!("{}", report::table(&figures, &growth));
    if let Some(n) = stopped_lines.get("sea-node") {
        eprintln!(
            "sea-node (last life): {} readings sent, {} watchdog trips; its physics thread woke \
             a period or more late {} times, at worst {} ms, and published in at worst {} ms",
            n["readings_sent"],
            n["watchdog_trips"],
            n["late_wakes"],
            n["worst_late_ms"],
            n["worst_publish_ms"]
        );
    }
    let mut longest = measured_stalls.clone();
    longest.sort_by(|a, b| b.ms.total_cmp(&a.ms));
    eprintln!(
        "machine stalls (a CPU that ran no probe for over {} ms): {}, {} of them over {} ms{}",
        host::RECORD_MS,
        measured_stalls.len(),
        measured_stalls
            .iter()
            .filter(|s| s.ms > host::STALL_MS)
            .count(),
        host::STALL_MS,
        if longest.is_empty() {
            ""
        } else {
            "; the longest:"
        }
    );
    for st in longest.iter().take(10) {
        eprintln!(
            "  CPU {} for {:.1} ms at {:.2} s ({:.0} ms of steal around it)",
            st.cpu, st.ms, st.from_s, st.steal_ms
        );
    }
    for e in episodes.iter().filter(|e| e.host_stall.is_some()) {
        eprintln!(
            "interrupted by the host at {:.1} s ({}): {}",
            e.start_s,
            e.episode,
            e.host_stall.as_deref().unwrap_or_default()
        );
    }
    if let Some((i, e, m)) = &failure {
        eprintln!(
            "bws soak: FAILED at episode {} ({}): {m}\n  replay: bws soak --seed {} --minutes {}\n  last 30 s of samples {}",
            i + 1,
            e.name(),
            a.seed,
            a.minutes,
            csv.display()
        );
    }
    for p in &problems {
        eprintln!("bws soak: {p}");
    }
    for u in watch::unjudged(&growth) {
        eprintln!("bws soak: memory not judged (lives too short or too few): {u}");
    }
    eprintln!(
        "bws soak: {done}/{} episodes passed ({interrupted} of them interrupted by a stall of the host, {} measured, and answered); {samples} samples, {gaps} missing; {} recorded in {} files ({} not recorded during viewer restarts); report {}, plots {} and {}; stopped: {stops}",
        episodes.len(),
        measured_stalls.len(),
        rec_report.recorded,
        rec_report.files.len(),
        rec_report.not_recorded_during_restarts,
        path.display(),
        png.display(),
        rrd.display()
    );
    println!("{report}");
    Ok(if failure.is_some() || !problems.is_empty() {
        1
    } else {
        0
    })
}

/// The recording files of this soak, oldest first (by when each was last written: a file
/// ends before the next one's samples begin), read back; which start a viewer's life and
/// which a killed viewer wrote last.
fn recordings_of(
    first: Option<&std::path::Path>,
    started: std::time::SystemTime,
    viewers: &[(Option<PathBuf>, bool)],
) -> Result<Vec<checks::Recording>> {
    let Some(first) = first else {
        return Ok(Default::default());
    };
    let dir = first.parent().unwrap_or(std::path::Path::new("."));
    let prefix = first
        .file_name()
        .and_then(|n| n.to_str())
        .and_then(|n| n.split('-').next())
        .unwrap_or("")
        .to_string();
    let mut files: Vec<(std::time::SystemTime, PathBuf)> = std::fs::read_dir(dir)
        .with_context(|| format!("listing {}", dir.display()))?
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let p = e.path();
            let name = p.file_name()?.to_str()?.to_string();
            let m = e.metadata().ok()?.modified().ok()?;
            (name.starts_with(&format!("{prefix}-")) && name.ends_with(".rrd") && m >= started)
                .then_some((m, p))
        })
        .collect();
    files.sort();
    let firsts: Vec<&PathBuf> = viewers.iter().filter_map(|v| v.0.as_ref()).collect();
    let starts: Vec<bool> = files.iter().map(|(_, p)| firsts.contains(&p)).collect();
    // A killed viewer's last file is the one before the next viewer's first.
    let mut killed = vec![false; files.len()];
    for (k, v) in viewers.iter().enumerate() {
        if !v.1 {
            continue;
        }
        if let Some(next) = viewers.get(k + 1).and_then(|n| n.0.as_ref()) {
            if let Some(j) = files.iter().position(|(_, p)| p == next) {
                if j > 0 {
                    killed[j - 1] = true;
                }
            }
        }
    }
    let mut out = Vec::new();
    for (i, (_, p)) in files.into_iter().enumerate() {
        out.push(checks::Recording {
            samples: crate::rrd::recorded_samples(&p)?,
            path: p,
            starts_viewer: starts[i],
            killed: killed[i],
        });
    }
    Ok(out)
}

/// The last samples as CSV.
fn write_csv(path: &std::path::Path, last: &VecDeque<Sample>) -> Result<()> {
    let mut text = String::from("seq,t_s,reference_n,force_n,true_force_n,command_v,state,flags\n");
    for s in last {
        text.push_str(&format!(
            "{},{},{},{},{},{},{:?},{}\n",
            s.seq,
            s.t_s,
            s.reference_n,
            s.force_n,
            s.true_force_n.map_or(String::new(), |v| v.to_string()),
            s.command_v,
            s.state,
            s.flags
        ));
    }
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn second(force: impl Fn(f64) -> f64, harness: impl Fn(f64) -> Option<f64>) -> Vec<Sample> {
        (0..1000)
            .map(|i| {
                let t = i as f64 * 1e-3;
                Sample {
                    true_force_n: Some(force(t)),
                    harness_m: harness(t),
                    ..Sample::tracking(i, t, 225.0, force(t))
                }
            })
            .collect()
    }

    #[test]
    fn a_counter_counts_what_is_new_and_nothing_across_a_restart() {
        let mut last = None;
        assert_eq!(new_since(&mut last, 40), 0, "the first report: start-up");
        assert_eq!(new_since(&mut last, 45), 5);
        assert_eq!(new_since(&mut last, 45), 0);
        assert_eq!(new_since(&mut last, 3), 0, "a restarted loop counts again");
        assert_eq!(new_since(&mut last, 10), 7);
    }

    #[test]
    fn a_walking_patient_under_force_control_is_not_at_rest() {
        // The force loop holds 225 N within 0.5 N while the harness walks +-10 mm at 1.8 Hz
        // (the soak's drive fault at 225.7 N: the cable held at the top of a step, the
        // patient's standing height 10 mm lower met the spring's end stop, 330 N).
        let walk = |t: f64| Some(0.01 * (std::f64::consts::TAU * 1.8 * t).sin());
        let flat = |t: f64| 225.0 + 0.5 * (std::f64::consts::TAU * 1.8 * t).sin();
        let got = unrest(second(flat, walk).iter().rev(), 225.0).expect("walking");
        assert!(got.starts_with("harness range 20.0 mm"), "{got}");
        // Standing still: at rest, with or without the hardware's truth.
        assert_eq!(unrest(second(flat, |_| Some(-0.002)).iter(), 225.0), None);
        assert_eq!(unrest(second(flat, |_| None).iter(), 225.0), None);
        // A force swinging more than 1 %, and nothing at all, are not.
        let swing = |t: f64| 225.0 + 3.0 * (std::f64::consts::TAU * t).sin();
        assert!(unrest(second(swing, |_| None).iter(), 225.0)
            .expect("swinging")
            .starts_with("force range 6.0 N"));
        assert_eq!(unrest([].iter(), 225.0).as_deref(), Some("no samples"));
    }
}
