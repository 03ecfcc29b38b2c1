//! The soak's hands on the unit: the therapist's commands (each reply timed, each accepted
//! or refused as expected), the patient's moves and the injected faults, and the waits that
//! check each outcome as it happens (a state reached in time, a force held within 5 %, the
//! patient at rest before a hold is judged), with the resets a therapist makes when a
//! lowering stops.

use super::{host, Soak};
use anyhow::{anyhow, bail, Result};
use bws_messages::command::Command;
use bws_messages::{
    encode, flags, keys, CommandReply, LoopState, PatientCommand, Sample, SessionState, SimFault,
    Status, PROTOCOL_VERSION,
};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// A unit that came up in a fault: the supervisor's cause, and how it was judged (in the
/// report: `cause` and one of `host_stall`, `not_the_host`).
#[derive(Debug, Clone, serde::Serialize)]
pub(super) struct StartUpFault {
    pub cause: String,
    #[serde(flatten)]
    pub judged: StartUpJudged,
}

/// Whether the machine's stalls explain a start-up fault.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub(super) enum StartUpJudged {
    /// They do (the stalls that do): answered as a host stall.
    HostStall(String),
    /// They do not (why): an unexpected fault.
    NotTheHost(String),
}

/// The harness height's largest range over a second for a patient at rest, m.
const STILL_HARNESS_M: f64 = 0.001;

/// How long the soak's therapist takes to answer a stopped lowering with a reset.
const THERAPIST_REACTION: Duration = Duration::from_secs(1);

/// Resets (the fall held) one lowering may need after faults that stopped it.
const MAX_LOWERING_RESETS: u64 = 3;

/// The largest |F − f0| the patient felt over a run of samples: of the world's true cable
/// force wherever a sample carries it, and of the measured force only if none does (real
/// hardware). A sample whose truth arrived too late to be paired with it (the truth frame
/// follows its reading on the bus; 9 of the last 30 000 of the I/O-node run of 21:43) is left out
/// rather than judged on its reading, which under an injected sensor fault is by design not
/// what the patient feels.
#[derive(Debug, Default)]
pub(super) struct Excursion {
    truth: Option<f64>,
    measured: f64,
}

impl Excursion {
    pub(super) fn add(&mut self, s: &Sample, f0: f64) {
        match s.true_force_n {
            Some(f) => self.truth = Some(self.truth.unwrap_or(0.0).max((f - f0).abs())),
            None => self.measured = self.measured.max((s.force_n - f0).abs()),
        }
    }

    pub(super) fn worst(&self) -> f64 {
        self.truth.unwrap_or(self.measured)
    }
}

/// Why an episode may not end in the unit's state of `status` (`None`: it may): a fault, an
/// e-stop or a held fall needs a therapist's answer that no episode's end gives.
fn fault_at_end(status: Option<&Status>) -> Option<String> {
    use SessionState::*;
    let s = status?;
    matches!(s.state, Fault | EmergencyStop | FallArrested).then(|| {
        format!(
            "the unit is in {:?} at the episode's end: {}",
            s.state,
            s.fault.as_deref().unwrap_or("no fault named")
        )
    })
}

/// What is still moving in `last` (a second of samples, newest first), or `None` when the
/// patient is at rest at `target`: the true cable force within 1 % of it (at least 1 N) and
/// the true harness height (where the hardware reports it) within [`STILL_HARNESS_M`].
fn unrest<'s>(last: impl Iterator<Item = &'s Sample>, target: f64) -> Option<String> {
    let range = |(lo, hi): (f64, f64), x: f64| (lo.min(x), hi.max(x));
    let empty = (f64::INFINITY, f64::NEG_INFINITY);
    // As a hold is judged ([`Excursion`]): on the truth where any sample has it (a sample
    // whose truth did not arrive is left out, not judged on a reading a fault may bend), on
    // the readings where none has.
    let (mut truth, mut measured, mut harness, mut n) = (None, empty, empty, 0usize);
    for s in last {
        match s.true_force_n {
            Some(f) => truth = Some(range(truth.unwrap_or(empty), f)),
            None => measured = range(measured, s.force_n),
        }
        if let Some(z) = s.harness_m {
            harness = range(harness, z);
        }
        n += 1;
    }
    let force = truth.unwrap_or(measured);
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

/// What a lowering's samples (each looked at once, from the accepted `lower` on) show: the
/// patient held again, either after the loop was seen lowering (on the floor, or on their own
/// legs) or with the cable already below `fall.lowered_force_n` (a patient who stood before
/// the lowering: the loop ends it in its first period, and no sample says `lowering`); or the
/// faults that stopped the motor.
#[derive(Debug, Clone, Copy)]
pub(super) struct LoweringWatch {
    lowered_force_n: f64,
    pub(super) lowering: bool,
    pub(super) held: bool,
    pub(super) stopped: u32,
}

impl LoweringWatch {
    pub(super) fn new(lowered_force_n: f64) -> Self {
        LoweringWatch {
            lowered_force_n,
            lowering: false,
            held: false,
            stopped: 0,
        }
    }

    pub(super) fn see(&mut self, s: &Sample) {
        match s.state {
            LoopState::Lowering => self.lowering = true,
            LoopState::Arrested if self.lowering || s.force_n < self.lowered_force_n => {
                self.held = true
            }
            LoopState::MotorStopped if s.flags & flags::FALL != 0 => {
                self.stopped |= s.flags & flags::STOPS_ARREST
            }
            _ => {}
        }
    }
}

/// What a therapist enters for a session (`plan::Episode::Session`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct SessionSetup {
    pub mass_kg: f64,
    pub ramp_n_per_s: f64,
    pub support_pct: f64,
}

impl Soak<'_> {
    /// The running services' process ids, for the watcher.
    pub(super) fn note_pids(&self) {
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

    pub(super) fn status(&self) -> Option<Status> {
        self.seen.lock().ok().and_then(|s| s.status.clone())
    }

    /// The supervisor's latest status is a fault or an e-stop.
    pub(super) fn in_fault(&self) -> bool {
        self.status()
            .is_some_and(|s| matches!(s.state, SessionState::Fault | SessionState::EmergencyStop))
    }

    /// An episode's last check: the unit is not in a fault, an e-stop or a held fall once it
    /// ends (judged on a status published after the episode's own checks). Without it a
    /// fault during an episode's last moments passed unseen: the I/O-node hour of
    /// 2026-12-21 faulted on a stale link 1 s before a walk ended (the walk's checks had
    /// ended, its settling looks only at the force, which a held cable keeps), and the
    /// next episode, a supervisor's kill, cleared it; only the audit saw it, at the end.
    pub(super) async fn clear_at_end(&self) -> Result<()> {
        let seen = |me: &Self| me.seen.lock().map_or(0, |g| g.statuses);
        let from = seen(self);
        // Three statuses (0.3 s apart at the supervisor's rate) so that the one judged was
        // made after the episode's last command took effect.
        self.until(
            2.0,
            |me| Ok(seen(me) >= from + 3),
            |_| "no status from the supervisor in 2 s at the episode's end".to_string(),
        )
        .await?;
        match fault_at_end(self.status().as_ref()) {
            Some(why) => bail!("{why}"),
            None => Ok(()),
        }
    }

    pub(super) async fn send(&mut self, cmd: Command) -> Result<CommandReply> {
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
    pub(super) async fn support_limit(&mut self) -> Result<f64> {
        let r = self.send(Command::Status {}).await?;
        r.status
            .support_limit_n
            .ok_or_else(|| anyhow!("the supervisor's status has no support_limit_n"))
    }

    pub(super) async fn accept(&mut self, cmd: Command) -> Result<CommandReply> {
        let name = cmd.name();
        let r = self.send(cmd).await?;
        if !r.accepted {
            bail!("{name} refused: {:?} {}", r.reason, r.message);
        }
        Ok(r)
    }

    pub(super) async fn wait_state(&self, want: &[SessionState], secs: f64) -> Result<Status> {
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
    pub(super) async fn until(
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
    pub(super) fn each_since(&self, cursor: &mut u64, mut f: impl FnMut(&Sample)) -> Result<()> {
        let g = self.seen.lock().map_err(|_| anyhow!("poisoned"))?;
        let n = (g.samples.saturating_sub(*cursor) as usize).min(g.last.len());
        for s in g.last.iter().skip(g.last.len() - n) {
            f(s);
        }
        *cursor = g.samples;
        Ok(())
    }

    pub(super) fn received(&self) -> u64 {
        self.seen.lock().map(|s| s.samples).unwrap_or(0)
    }

    /// The force the cable carries (the simulated truth where there is one: a faulty sensor
    /// reads wrong, the patient still feels the true force) stays within 5 % of `f0` for
    /// `secs`.
    pub(super) async fn holds(&self, f0: f64, secs: f64, what: &str) -> Result<()> {
        let mut cursor = self.received();
        tokio::time::sleep(Duration::from_secs_f64(secs)).await;
        let mut moved = Excursion::default();
        self.each_since(&mut cursor, |s| moved.add(s, f0))?;
        let worst = moved.worst();
        if worst > 0.05 * f0.abs().max(20.0) {
            bail!("{what}: the force moved {worst:.1} N from {f0:.1} N (limit 5 %)");
        }
        Ok(())
    }

    /// Waits until the patient is still: over the last second the true cable force varies
    /// by at most 1 % of `target` and the harness height by at most [`STILL_HARNESS_M`].
    /// The force alone does not tell: the force loop holds it within 1 % under a walking
    /// patient, and a hold (0 V) under a patient still moving is the patient's doing.
    pub(super) async fn settle(&self, target: f64, what: &str) -> Result<()> {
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
    pub(super) async fn settle_before_hold(&self, what: &str) -> Result<()> {
        let target = self.status().map_or_else(|| self.force(), |s| s.target_n);
        self.settle(target, what).await
    }

    pub(super) async fn patient(&self, mode: &str) -> Result<()> {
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

    pub(super) async fn fault(&self, kind: &str, magnitude: f64, duration_s: f64) -> Result<()> {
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

    pub(super) fn force(&self) -> f64 {
        self.seen
            .lock()
            .ok()
            .and_then(|s| {
                // The newest true force (a sample or two may lack it), else the newest measured.
                s.last
                    .iter()
                    .rev()
                    .take(10)
                    .find_map(|x| x.true_force_n)
                    .or_else(|| s.last.back().map(|x| x.force_n))
            })
            .unwrap_or(0.0)
    }

    /// The supervisor's first status (within 10 s): when it is a fault, the unit is brought
    /// to `idle` before the first session, as a therapist would, and the fault is judged as an
    /// episode's is ([`Soak::answer_host_stall`]): on the loop's first statistics report, whose
    /// stale periods are the link's whole life (`Seen::start_up_outage`), against the
    /// machine's stalls since the soak's start (the probes run from before the services).
    /// `None`: it came up without one.
    pub(super) async fn reset_if_up_in_fault(
        &mut self,
        stalls: &Mutex<Vec<host::HostStall>>,
    ) -> Result<Option<StartUpFault>> {
        use SessionState::*;
        let first = self.wait_state(&[Idle, Fault, EmergencyStop], 10.0).await?;
        if first.state == Idle {
            return Ok(None);
        }
        let cause = first
            .fault
            .clone()
            .unwrap_or_else(|| format!("{:?}", first.state));
        eprintln!(
            "bws soak: the unit came up in a fault ({cause}): reset before the first session"
        );
        // The loop's first report: what its link counted before the soak listened.
        self.until(
            5.0,
            |me| Ok(me.seen.lock().map_or(true, |g| g.stats_reports > 0)),
            |_| "no statistics report from the loop within 5 s".into(),
        )
        .await?;
        if let Ok(mut g) = self.seen.lock() {
            if let Some(o) = g.start_up_outage.clone() {
                g.link_outages.push(o);
            }
        }
        let judged = self.answer_host_stall(0.0, stalls, false).await?;
        if judged.is_err() {
            // Not the host's: reset all the same; the fault stays among the unexpected.
            if self.in_fault() {
                self.accept(Command::Reset {}).await?;
            }
            self.wait_state(&[Idle], 10.0).await?;
        }
        Ok(Some(StartUpFault {
            cause,
            judged: match judged {
                Ok(stalls) => StartUpJudged::HostStall(stalls),
                Err(why) => StartUpJudged::NotTheHost(why),
            },
        }))
    }

    /// A session's set-up, between sessions: the patient entered, the ramp, the support. The
    /// last session's target may exceed this patient's share of weight: a therapist then lowers
    /// the target first (to the pretension) and enters them.
    pub(super) async fn set_up(&mut self, setup: SessionSetup) -> Result<()> {
        let SessionSetup {
            mass_kg,
            ramp_n_per_s,
            support_pct,
        } = setup;
        let r = self.send(Command::SetPatient { mass_kg }).await?;
        if !r.accepted {
            if r.reason != Some(bws_messages::Reason::LimitExceeded) {
                bail!("set_patient refused: {:?} {}", r.reason, r.message);
            }
            self.accept(Command::SetSupport {
                force_n: Some(self.pretension_n),
                percent_bw: None,
            })
            .await?;
            self.accept(Command::SetPatient { mass_kg }).await?;
        }
        self.mass_kg = mass_kg;
        self.accept(Command::SetRamp {
            rate_n_per_s: ramp_n_per_s,
        })
        .await?;
        self.set_support(support_pct).await?;
        Ok(())
    }

    /// Reset, then supporting again: ramping back from the measured force, or (a reset that
    /// leaves the supervisor idle) a new start with the same patient and support. A session
    /// whose set-up the fault interrupted (the host stalled as its patient was entered: the
    /// I/O-node hour of 2026-12-21 at 0.1 min, `set_patient` refused in `fault`, then `start`
    /// refused `no_patient`) is set up again first.
    pub(super) async fn reset_to_supporting(&mut self) -> Result<()> {
        use SessionState::*;
        self.accept(Command::Reset {}).await?;
        let s = self
            .wait_state(&[Supporting, Ramping, Pretensioning, Idle], 10.0)
            .await?;
        if s.state == Idle {
            if let Some(setup) = self.session.filter(|_| s.patient_mass_kg.is_none()) {
                self.set_up(setup).await?;
            }
            self.accept(Command::Start {}).await?;
        }
        self.wait_state(&[Supporting], 60.0).await?;
        Ok(())
    }

    /// Sets the support to `pct` % of the entered body weight. A therapist may ask for more
    /// than the unit's limits allow (a heavy patient at a high share is more than the spring
    /// carries): then the refusal must name the limit (`limit_exceeded`), nothing changes, and
    /// the support is set to the most the unit allows. Returns the target, N.
    pub(super) async fn set_support(&mut self, pct: f64) -> Result<f64> {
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
    /// holds them again ([`LoweringWatch`]). A sensor, link or drive fault that stops the
    /// motor on the way (a stalled host's stale I/O link) is what a therapist would answer: a
    /// reset that keeps the fall, then the lowering again (SAFETY row 56), at most
    /// [`MAX_LOWERING_RESETS`] times. Only samples after the `lower` was accepted are looked
    /// at: `lower` may itself have reset a fault first, and the stopped samples before that
    /// reset are not a new stop (taken for one, the next reset was refused: "no fault stops
    /// its motor").
    pub(super) async fn lower_until_held(&mut self) -> Result<()> {
        let mut resets = 0;
        self.lower(&mut resets).await?;
        let mut cursor = self.received();
        let t = Instant::now();
        let mut watch = LoweringWatch::new(self.lowered_force_n);
        loop {
            self.each_since(&mut cursor, |s| watch.see(s))?;
            if watch.held {
                return Ok(());
            }
            if watch.stopped != 0 {
                let stopped = flags::names(watch.stopped).join(", ");
                if resets == MAX_LOWERING_RESETS {
                    bail!("lowering: stopped by {stopped} again after {resets} resets");
                }
                let why = format!("the lowering stopped on {stopped}");
                self.reset_for(&mut resets, &why).await?;
                self.lower(&mut resets).await?;
                cursor = self.received();
                watch = LoweringWatch::new(self.lowered_force_n);
            }
            let allowed = 60 + 30 * resets;
            if t.elapsed() > Duration::from_secs(allowed) {
                bail!(
                    "lowering: not held again after {allowed} s ({resets} resets; lowering \
                     seen: {})",
                    watch.lowering
                );
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    /// `lower` at 10 cm/s. Refused because a sensor, link or drive fault stopped the arrest's
    /// motor before it (the supervisor says "reset first"), it is what a therapist does: a
    /// reset that keeps the fall, then `lower` again, counted in `resets` (at most
    /// [`MAX_LOWERING_RESETS`] in all).
    pub(super) async fn lower(&mut self, resets: &mut u64) -> Result<()> {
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
    pub(super) async fn reset_for(&mut self, resets: &mut u64, why: &str) -> Result<()> {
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
    pub(super) async fn reset_keeping_fall(&mut self) -> Result<()> {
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
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_hold_is_judged_on_the_truth_and_a_sample_without_it_is_left_out() {
        let at = |force_n: f64, truth: Option<f64>| Sample {
            true_force_n: truth,
            ..Sample::tracking(0, 0.0, 188.4, force_n)
        };
        // An injected +15 N sensor jump under a held cable: the readings say 203 N, the world
        // 188.2 N; one sample's truth did not arrive.
        let mut e = Excursion::default();
        for s in [
            at(203.2, Some(188.2)),
            at(203.1, None),
            at(203.2, Some(188.1)),
        ] {
            e.add(&s, 188.4);
        }
        assert!((e.worst() - 0.3).abs() < 1e-9, "{}", e.worst());
        // Where no sample has the truth (real hardware), the measured force is judged.
        let mut m = Excursion::default();
        m.add(&at(203.1, None), 188.4);
        assert!((m.worst() - 14.7).abs() < 1e-9);
        // A truth that moved is not hidden by the samples without it.
        let mut t = Excursion::default();
        t.add(&at(188.0, None), 188.4);
        t.add(&at(170.0, Some(170.0)), 188.4);
        assert!((t.worst() - 18.4).abs() < 1e-9);
    }

    #[test]
    fn an_episode_may_not_end_in_a_fault_an_e_stop_or_a_held_fall() {
        use crate::soak::seen::tests::status;
        for ok in [
            "supporting",
            "idle",
            "ramping",
            "unloading",
            "pretensioning",
        ] {
            assert_eq!(fault_at_end(Some(&status(ok, None))), None, "{ok}");
        }
        assert_eq!(fault_at_end(None), None);
        assert_eq!(
            fault_at_end(Some(&status(
                "fault",
                Some("control loop reports sensor_fault")
            ))),
            Some(
                "the unit is in Fault at the episode's end: control loop reports sensor_fault"
                    .into()
            )
        );
        for bad in ["emergency_stop", "fall_arrested"] {
            assert!(fault_at_end(Some(&status(bad, None))).is_some(), "{bad}");
        }
    }

    #[test]
    fn a_start_up_fault_is_reported_with_one_judgement() {
        let f = |judged| {
            serde_json::to_value(StartUpFault {
                cause: "control loop reports sensor_fault".into(),
                judged,
            })
            .expect("json")
        };
        assert_eq!(
            f(StartUpJudged::HostStall("413 ms on CPU 1".into())),
            serde_json::json!({"cause": "control loop reports sensor_fault", "host_stall": "413 ms on CPU 1"})
        );
        assert_eq!(
            f(StartUpJudged::NotTheHost("no stall".into())),
            serde_json::json!({"cause": "control loop reports sensor_fault", "not_the_host": "no stall"})
        );
    }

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
    fn a_lowering_ends_held_or_stopped_and_an_arrest_before_it_is_not_its_end() {
        let at = |state: LoopState, force: f64, fl: u32| Sample {
            state,
            flags: fl,
            ..Sample::tracking(0, 0.0, force, force)
        };
        let fall = flags::FALL;
        // Hanging in the harness, held: not yet; then lowered, then held on the floor.
        let mut w = LoweringWatch::new(15.0);
        w.see(&at(LoopState::Arrested, 180.0, fall));
        assert!(!w.held, "the arrest before the lowering is not its end");
        w.see(&at(LoopState::Lowering, 150.0, fall));
        w.see(&at(LoopState::Arrested, 14.0, fall));
        assert!(w.held && w.lowering && w.stopped == 0);
        // A patient who stood before the lowering: the loop ended it at once, at 14.8 N (the
        // I/O-node soak's hour, episode 129: 60 s without a lowering sample).
        let mut w = LoweringWatch::new(15.0);
        w.see(&at(LoopState::Arrested, 14.8, fall));
        assert!(w.held && !w.lowering);
        // A link fault stopped the motor on the way.
        let mut w = LoweringWatch::new(15.0);
        w.see(&at(LoopState::Lowering, 150.0, fall));
        w.see(&at(
            LoopState::MotorStopped,
            150.0,
            fall | flags::SENSOR_FAULT,
        ));
        assert_eq!((w.held, w.stopped), (false, flags::SENSOR_FAULT));
        // Stopped without a fall is not the lowering's.
        let mut w = LoweringWatch::new(15.0);
        w.see(&at(LoopState::MotorStopped, 150.0, flags::SENSOR_FAULT));
        assert_eq!(w.stopped, 0);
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
        // A sample whose truth did not arrive is not judged on its reading (an injected
        // +15 N jump), as a hold is not; where none has the truth, the readings are judged.
        let mut late = second(flat, |_| None);
        late[500].true_force_n = None;
        late[500].force_n = 240.0;
        assert_eq!(unrest(late.iter(), 225.0), None);
        let readings: Vec<Sample> = late
            .iter()
            .map(|s| Sample {
                true_force_n: None,
                ..*s
            })
            .collect();
        assert!(unrest(readings.iter(), 225.0)
            .expect("a jump in the readings")
            .starts_with("force range 15.5 N"));
    }
}
