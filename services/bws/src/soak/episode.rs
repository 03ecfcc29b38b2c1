//! One episode of the schedule ([`super::plan::Episode`]) played on the unit and checked as
//! it happens; when its check fails, whether the machine (not the unit) did it
//! ([`super::host`]); and the therapist's answer to a caught fall.

use super::plan::Episode;
use super::{host, Soak};
use anyhow::{anyhow, bail, Result};
use bws_messages::command::{Command, ProfileShape};
use bws_messages::{flags, LoopState, SessionState, Status};
use std::path::PathBuf;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Why a sine of `amplitude_n` at `frequency_hz` on `target_n` must be refused, if it must: its
/// peak passes the unit's support limit `most_n`, or its peak rate (`A·2πf`) the session's
/// setpoint rate `rate_n_per_s` (the supervisor's own check scans the tapered profile; the
/// schedule's sines are never within 0.4 % of a rate, where the two could differ).
fn sine_beyond(
    target_n: f64,
    amplitude_n: f64,
    frequency_hz: f64,
    most_n: f64,
    rate_n_per_s: f64,
) -> Option<String> {
    let peak_rate = amplitude_n * std::f64::consts::TAU * frequency_hz;
    if target_n + amplitude_n > most_n {
        Some(format!(
            "peaking at {:.1} N (limit {most_n:.1} N)",
            target_n + amplitude_n
        ))
    } else if peak_rate > rate_n_per_s {
        Some(format!(
            "of peak rate {peak_rate:.2} N/s (the session's rate {rate_n_per_s} N/s)"
        ))
    } else {
        None
    }
}

impl Soak<'_> {
    pub(super) async fn episode(&mut self, e: &Episode) -> Result<()> {
        use SessionState::*;
        match e {
            Episode::Session {
                mass_kg,
                ramp_n_per_s,
                support_pct,
            } => {
                let setup = super::drive::SessionSetup {
                    mass_kg: *mass_kg,
                    ramp_n_per_s: *ramp_n_per_s,
                    support_pct: *support_pct,
                };
                self.session = Some(setup);
                self.set_up(setup).await?;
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
                let rate = self.status().map_or(f64::INFINITY, |s| s.rate_n_per_s);
                if let Some(why) = sine_beyond(target, *amplitude_n, *frequency_hz, most, rate) {
                    // Its peak or its rate would pass the unit's limits: refused by name,
                    // nothing changes.
                    let r = self.send(sine).await?;
                    if r.accepted || r.reason != Some(bws_messages::Reason::LimitExceeded) {
                        bail!(
                            "a sine {why} was not refused as limit_exceeded: {:?} {:?} {}",
                            r.accepted,
                            r.reason,
                            r.message
                        );
                    }
                    self.holds(target, 1.0, "a refused sine").await?;
                    return self.clear_at_end().await;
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
                let mut moved = super::drive::Excursion::default();
                self.each_since(&mut cursor, |s| moved.add(s, f0))?;
                let worst = moved.worst();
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
        self.clear_at_end().await
    }

    /// An episode failed: was it the machine's doing? It was when every stale period of the
    /// I/O link reported since soak time `since_s` (the episode's start less
    /// [`host::OUTAGE_LOOKBACK_S`]; a second answer in one storm, the first answer's start:
    /// what that one answered is not counted again) lies where the CPU probes measured the machine stalled (`stalls`,
    /// [`host::attribute`]), or, when the supervisor's overrun
    /// monitor tripped, when the stalls cover the loop's missed periods before the trip
    /// ([`host::attribute_overruns`]). Then the loop's answer is checked (on a stale link:
    /// every sample under the latched sensor fault commanded 0 V, the cable held; under the
    /// overrun fault: the force held within 5 % of the frozen setpoint), and the soak answers
    /// as a therapist would: the patient stands, a reset (the fall held, if one was caught;
    /// after an overrun trip, once the loop keeps time again, [`host::overruns_quiet`]),
    /// and the session is where the schedule has it after this episode (`supporting`).
    /// `Ok(Err(why))`: not the host's.
    pub(super) async fn answer_host_stall(
        &mut self,
        since_s: f64,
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
            let in_effect = g.status.as_ref().is_some_and(Status::fault_is_overrun_trip);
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
        let tripped_on_overruns = tripped.is_some();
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
                    .filter(|o| o.at_s >= since_s)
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
                "{} stale periods of the I/O link (the longest: {}) under host stalls of {}",
                outages.iter().map(|o| o.stale_periods).sum::<u64>(),
                outages
                    .iter()
                    .max_by(|a, b| a.gap_ms.total_cmp(&b.gap_ms))
                    .map_or_else(String::new, host::LinkOutage::gap_said),
                list(&covering)
            )
        };
        eprintln!("[soak] the host stalled: {what}; the loop held; answering");
        if tripped_on_overruns {
            // A therapist waits for the loop to keep time before a reset (at most 60 s).
            let t = Instant::now();
            while t.elapsed() < Duration::from_secs(60) {
                let quiet = self.seen.lock().map_or(true, |g| {
                    host::overruns_quiet(
                        &g.loop_overruns,
                        self.t0.elapsed().as_secs_f64(),
                        self.max_overruns_per_s,
                    )
                });
                if quiet {
                    break;
                }
                tokio::time::sleep(Duration::from_millis(250)).await;
            }
        }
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
    pub(super) async fn recover_from_fall(&mut self) -> Result<()> {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sine_too_high_or_too_fast_is_expected_refused() {
        // 4 N at 1 Hz: 25.13 N/s, over a 25 N/s session (as seed 1's episode 231 of the
        // I/O-node hour: the supervisor refused it, "profile peak rate 25.1 N/s").
        let why = sine_beyond(100.0, 4.0, 1.0, 225.0, 25.0).expect("too fast");
        assert!(
            why.contains("25.13 N/s") && why.contains("rate 25 N/s"),
            "{why}"
        );
        assert_eq!(
            sine_beyond(100.0, 3.0, 1.0, 225.0, 25.0),
            None,
            "18.8 N/s fits"
        );
        assert_eq!(sine_beyond(100.0, 4.0, 1.0, 225.0, 50.0), None);
        let why = sine_beyond(222.0, 4.0, 0.25, 225.0, 100.0).expect("too high");
        assert!(why.contains("226.0 N"), "{why}");
    }

    #[test]
    fn no_scheduled_sine_is_near_a_sessions_rate() {
        // Where A·2πf is within 0.4 % of the rate, the supervisor's scan of the tapered
        // profile and this expectation could differ: the schedule has no such sine.
        let rates = [25.0, 50.0, 100.0];
        for seed in 0..20 {
            for e in super::super::plan::plan(seed, 60.0, true) {
                if let Episode::Sine {
                    amplitude_n,
                    frequency_hz,
                    ..
                } = e
                {
                    let peak = amplitude_n * std::f64::consts::TAU * frequency_hz;
                    for r in rates {
                        assert!(
                            (peak / r - 1.0).abs() > 0.004,
                            "seed {seed}: {amplitude_n} N at {frequency_hz} Hz is {peak} N/s"
                        );
                    }
                }
            }
        }
    }
}
