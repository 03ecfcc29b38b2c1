//! `bws demo`: `bws up`, then a scripted therapist session against the simulated SEA, a
//! summary table, and a clean stop.
//!
//! The script is what a therapist does with a new patient, plus the paper's test signals:
//! pretension, ramp to a share of body weight, standing, walking, a 0.5 Hz sine and a 0-2 Hz
//! chirp on the setpoint (run by the supervisor, inside its rate and acceleration limits), an
//! out-of-limit request that must be refused while the force stays put, and unloading. Every
//! command goes through the supervisor like any other client's. Errors per phase are the
//! loop's own tracking errors (reference − measured force) from its published samples.

mod phases;

use phases::{figures, Phase};

use crate::client::Client;
use crate::launch::{self, UpArgs};
use anyhow::{anyhow, bail, Result};
use bws_messages::command::{Command, ProfileShape};
use bws_messages::{encode, keys, LoopStats, PatientCommand, SampleBatch, SessionState};
use bws_messages::{Status, PROTOCOL_VERSION};
use clap::Args;
use serde_json::json;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// `bws demo` options.
#[derive(Debug, Clone, Args)]
pub struct DemoArgs {
    #[command(flatten)]
    pub up: UpArgs,
    /// Patient body mass, kg.
    #[arg(long, default_value_t = 75.0)]
    pub mass_kg: f64,
    /// Support, % of body weight.
    #[arg(long, default_value_t = 30.0)]
    pub support_pct: f64,
    /// Ramp rate to the support, N/s.
    #[arg(long, default_value_t = 50.0)]
    pub ramp_n_per_s: f64,
    /// Standing phase, s.
    #[arg(long, default_value_t = 5.0)]
    pub standing_s: f64,
    /// Walking phase, s.
    #[arg(long, default_value_t = 10.0)]
    pub walking_s: f64,
    /// Sine phase (0.5 Hz), s.
    #[arg(long, default_value_t = 10.0)]
    pub sine_s: f64,
    /// Sine amplitude, N (30 % of 75 kg is 220.6 N: +4 N stays under the default
    /// supervisor.max_support_n = 225 N, which the paper's 230 N sensor range sets).
    #[arg(long, default_value_t = 4.0)]
    pub sine_amplitude_n: f64,
    /// Chirp phase (0-2 Hz), s.
    #[arg(long, default_value_t = 10.0)]
    pub chirp_s: f64,
    /// Chirp amplitude, N (default: 80 % of what supervisor.accel_n_per_s2 allows at 2 Hz).
    #[arg(long)]
    pub chirp_amplitude_n: Option<f64>,
    /// The refused request, N (must break a limit).
    #[arg(long, default_value_t = 900.0)]
    pub refused_n: f64,
}

/// One loop sample, as kept for the summary.
#[derive(Debug, Clone, Copy)]
struct Point {
    t: f64,
    err: f64,
    force: f64,
}

#[derive(Default)]
struct Seen {
    points: Vec<Point>,
    stats: Option<LoopStats>,
    status: Option<Status>,
    faults: Vec<String>,
}

/// The session script, with what it has seen.
struct Script<'a> {
    client: &'a Client,
    stack: &'a mut launch::Stack,
    seen: Arc<Mutex<Seen>>,
    phases: Vec<Phase>,
    total: usize,
    tty: bool,
}

impl Script<'_> {
    fn last_t(&self) -> f64 {
        self.seen
            .lock()
            .ok()
            .and_then(|s| s.points.last().map(|p| p.t))
            .unwrap_or(0.0)
    }

    fn status(&self) -> Option<Status> {
        self.seen.lock().ok().and_then(|s| s.status.clone())
    }

    fn begin(&mut self, name: &'static str, target_n: f64) {
        let start_t = self.last_t();
        self.phases.push(Phase {
            name,
            start_t,
            target_n,
        });
        let k = self.phases.len();
        eprintln!("[demo {k}/{}] {name}", self.total);
    }

    /// Fails if a service died or the supervisor faulted.
    fn check(&mut self) -> Result<()> {
        if let Some(f) = self.stack.failed() {
            bail!("{f}");
        }
        let faults = self
            .seen
            .lock()
            .map(|s| s.faults.clone())
            .unwrap_or_default();
        if let Some(f) = faults.first() {
            bail!("the supervisor faulted: {f}");
        }
        Ok(())
    }

    async fn cmd(&mut self, c: Command) -> Result<bws_messages::CommandReply> {
        let name = c.name();
        let r = self.client.send(c).await?;
        if r.accepted {
            eprintln!("  {name} -> {}", r.message);
        }
        Ok(r)
    }

    async fn must(&mut self, c: Command) -> Result<()> {
        let shown = serde_json::to_value(&c)
            .map(|v| v.to_string())
            .unwrap_or_default();
        let r = self.cmd(c).await?;
        if !r.accepted {
            bail!("{shown} was refused: {}", r.message);
        }
        Ok(())
    }

    /// Waits `secs`, showing the time left.
    async fn hold(&mut self, secs: f64) -> Result<()> {
        let end = Instant::now() + Duration::from_secs_f64(secs);
        let name = self.phases.last().map_or("", |p| p.name);
        let mut shown = u64::MAX;
        while Instant::now() < end {
            self.check()?;
            let left = end.saturating_duration_since(Instant::now()).as_secs();
            if left != shown {
                let first = shown == u64::MAX;
                shown = left;
                if self.tty {
                    eprint!("\r  {name}: {left:>3} s left ");
                } else if left % 5 == 0 || first {
                    eprintln!("  {name}: {left} s left");
                }
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        if self.tty {
            eprintln!("\r  {name}: done        ");
        }
        Ok(())
    }

    /// Waits until `pred` holds for the status, up to `secs`.
    async fn until(&mut self, what: &str, secs: f64, pred: impl Fn(&Status) -> bool) -> Result<()> {
        let end = Instant::now() + Duration::from_secs_f64(secs);
        loop {
            self.check()?;
            if self.status().is_some_and(|s| pred(&s)) {
                return Ok(());
            }
            if Instant::now() > end {
                bail!(
                    "{what} did not happen within {secs:.0} s (status: {})",
                    self.status()
                        .map(|s| crate::client::status_line(&s))
                        .unwrap_or_else(|| "none".into())
                );
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    fn mean_force_since(&self, t0: f64) -> Option<f64> {
        let s = self.seen.lock().ok()?;
        let v: Vec<f64> = s
            .points
            .iter()
            .filter(|p| p.t > t0)
            .map(|p| p.force)
            .collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    }
}

/// The chirp amplitude that fits the acceleration limit at `f1_hz` with a 20 % margin, at most 10 N.
pub fn auto_chirp_amplitude(accel_n_per_s2: f64, f1_hz: f64) -> f64 {
    let w = 2.0 * std::f64::consts::PI * f1_hz;
    (0.8 * accel_n_per_s2 / (w * w)).min(10.0)
}

fn check_args(a: &DemoArgs) -> Result<()> {
    for (name, v) in [
        ("--standing-s", a.standing_s),
        ("--walking-s", a.walking_s),
        ("--sine-s", a.sine_s),
        ("--chirp-s", a.chirp_s),
        ("--mass-kg", a.mass_kg),
        ("--support-pct", a.support_pct),
        ("--ramp-n-per-s", a.ramp_n_per_s),
        ("--sine-amplitude-n", a.sine_amplitude_n),
    ] {
        if !(v > 0.0 && v.is_finite()) {
            bail!("{name} {v}: must be > 0");
        }
    }
    Ok(())
}

/// Runs `bws demo`; returns the exit code.
pub async fn run(cfg: bws_config::Config, config: Option<PathBuf>, a: &DemoArgs) -> Result<i32> {
    check_args(a)?;
    let started = Instant::now();
    let (mut stack, client) = launch::bring_up(&cfg, config, &a.up, "bws-demo").await?;
    let seen = Arc::new(Mutex::new(Seen::default()));
    let unit = stack.unit.clone();
    let _samples = client
        .subscribe(
            keys::samples(&unit),
            seen.clone(),
            |b: SampleBatch, g: &mut Seen| {
                g.points.extend(b.samples.iter().map(|x| Point {
                    t: x.t_s,
                    err: x.reference_n - x.force_n,
                    force: x.force_n,
                }));
            },
        )
        .await?;
    let _stats = client
        .subscribe(
            keys::stats(&unit),
            seen.clone(),
            |st: LoopStats, g: &mut Seen| g.stats = Some(st),
        )
        .await?;
    let _status = client
        .subscribe(
            keys::status(&unit),
            seen.clone(),
            |st: Status, g: &mut Seen| {
                if let (SessionState::Fault, Some(f)) = (st.state, &st.fault) {
                    if !g.faults.contains(f) {
                        g.faults.push(f.clone());
                    }
                }
                g.status = Some(st);
            },
        )
        .await?;

    let mut script = Script {
        client: &client,
        stack: &mut stack,
        seen: seen.clone(),
        phases: Vec::new(),
        total: 8,
        tty: std::io::stderr().is_terminal(),
    };
    let outcome = session(&mut script, &cfg, a).await;
    let phases = script.phases.clone();
    let end_t = script.last_t();
    if outcome.is_err() {
        // Whatever went wrong, lower the patient before the services stop.
        let wait = Duration::from_secs_f64(cfg.supervisor.max_support_n / a.ramp_n_per_s + 10.0);
        if let Ok(mut int) =
            tokio::signal::unix::signal(tokio::signal::unix::SignalKind::interrupt())
        {
            let _ = launch::unload(&client, wait, &mut int).await;
        }
    }
    drop((_samples, _stats, _status));
    let _ = client.session().close().await;
    let (stop_report, viewer) = tokio::task::spawn_blocking(move || {
        let r = stack.stop();
        (r, launch::viewer_report(&stack))
    })
    .await
    .map_err(|e| anyhow!("{e}"))?;
    eprintln!("bws demo: {stop_report}");

    let g = seen.lock().map_err(|_| anyhow!("poisoned"))?;
    let pts: Vec<(f64, f64)> = g.points.iter().map(|p| (p.t, p.err)).collect();
    let table = figures(&pts, &phases, end_t);
    println!();
    println!(
        "{:<12} {:>8} {:>8} {:>12} {:>12} {:>10}",
        "phase", "time s", "samples", "RMS error N", "peak error N", "RMS % tgt"
    );
    for f in &table {
        println!(
            "{:<12} {:>8.1} {:>8} {:>12.3} {:>12.3} {:>10.2}",
            f.phase, f.seconds, f.samples, f.rms_error_n, f.peak_error_n, f.rms_error_pct
        );
    }
    if let Some(st) = &g.stats {
        println!(
            "\nloop: {} periods at {} Hz · period error p50 {:.0} µs, p99 {:.0} µs, max {:.0} \
             µs · {} overruns · {} samples dropped · step {:.1} µs · SCHED_FIFO {}",
            st.periods,
            st.rate_hz,
            st.period_error_p50_us,
            st.period_error_p99_us,
            st.period_error_max_us,
            st.overruns,
            st.dropped_samples,
            st.step_cpu_mean_ns / 1000.0,
            st.rt.fifo_priority
        );
    }
    println!("samples received by the demo: {}", g.points.len());
    if let Some(v) = &viewer {
        println!(
            "recording: {} · {} samples · {} missing from the sequence",
            v["recording"].as_str().unwrap_or("?"),
            v["samples"],
            v["missing"]
        );
    }
    println!("wall time: {:.1} s", started.elapsed().as_secs_f64());
    let summary = json!({
        "event": "summary",
        "ok": outcome.is_ok(),
        "error": outcome.as_ref().err().map(|e| format!("{e:#}")),
        "phases": table,
        "loop": g.stats,
        "samples_received": g.points.len(),
        "recording": viewer,
        "faults": g.faults,
    });
    println!("{summary}");
    match outcome {
        Ok(()) => Ok(0),
        Err(e) => {
            eprintln!("bws demo: FAILED: {e:#}");
            Ok(1)
        }
    }
}

async fn session(s: &mut Script<'_>, cfg: &bws_config::Config, a: &DemoArgs) -> Result<()> {
    let sup = &cfg.supervisor;
    let target = a.support_pct / 100.0 * a.mass_kg * 9.806_65;
    s.until("first telemetry at the supervisor", 30.0, |st| {
        st.force_n.is_some()
    })
    .await?;
    s.must(Command::SetPatient { mass_kg: a.mass_kg }).await?;
    s.must(Command::SetRamp {
        rate_n_per_s: a.ramp_n_per_s,
    })
    .await?;
    s.must(Command::SetSupport {
        force_n: None,
        percent_bw: Some(a.support_pct),
    })
    .await?;

    s.begin("pretension", sup.pretension_n);
    s.must(Command::Start {}).await?;
    let ramp_s = target / a.ramp_n_per_s + 10.0;
    s.until("pretension", ramp_s, |st| {
        st.state != SessionState::Pretensioning
    })
    .await?;

    s.begin("ramp", target);
    s.until("support reached", ramp_s, |st| {
        st.state == SessionState::Supporting
    })
    .await?;

    s.begin("standing", target);
    s.hold(a.standing_s).await?;

    let patient = |mode: &str| {
        encode(&PatientCommand {
            version: PROTOCOL_VERSION,
            mode: mode.into(),
            duration_s: 0.0,
        })
    };
    s.begin("walking", target);
    s.client
        .session()
        .put(keys::patient(&s.stack.unit), patient("walking"))
        .await
        .map_err(|e| anyhow!("{e}"))?;
    s.hold(a.walking_s).await?;
    s.client
        .session()
        .put(keys::patient(&s.stack.unit), patient("standing"))
        .await
        .map_err(|e| anyhow!("{e}"))?;

    s.begin("sine", target);
    s.must(Command::SetRamp {
        rate_n_per_s: sup.max_rate_n_per_s,
    })
    .await?;
    s.must(Command::StartProfile {
        shape: ProfileShape::Sine,
        amplitude_n: a.sine_amplitude_n,
        duration_s: a.sine_s,
        taper_s: Some((a.sine_s / 2.0).min(1.0)),
        frequency_hz: Some(0.5),
        f0_hz: None,
        f1_hz: None,
    })
    .await?;
    s.hold(a.sine_s).await?;
    s.until("sine finished", 5.0, |st| st.profile.is_none())
        .await?;

    let amp = a
        .chirp_amplitude_n
        .unwrap_or_else(|| auto_chirp_amplitude(sup.accel_n_per_s2, 2.0));
    s.begin("chirp", target);
    s.must(Command::StartProfile {
        shape: ProfileShape::Chirp,
        amplitude_n: amp,
        duration_s: a.chirp_s,
        taper_s: None,
        frequency_hz: None,
        f0_hz: Some(0.0),
        f1_hz: Some(2.0),
    })
    .await?;
    s.hold(a.chirp_s).await?;
    s.until("chirp finished", 5.0, |st| st.profile.is_none())
        .await?;

    s.begin("refusal", target);
    let before_t = s.last_t();
    let r = s
        .cmd(Command::SetSupport {
            force_n: Some(a.refused_n),
            percent_bw: None,
        })
        .await?;
    if r.accepted {
        bail!("{} N was accepted: it should break a limit", a.refused_n);
    }
    eprintln!(
        "  set_support {} N refused as it must be: {}",
        a.refused_n, r.message
    );
    s.hold(1.0).await?;
    let after = s
        .mean_force_since(before_t)
        .ok_or_else(|| anyhow!("no samples after the refused request"))?;
    if (after - target).abs() > 5.0 {
        bail!("the force moved to {after:.1} N after a refused request (target {target:.1} N)");
    }
    eprintln!("  force stayed at {after:.1} N");

    s.begin("unloading", sup.pretension_n);
    s.must(Command::SetRamp {
        rate_n_per_s: a.ramp_n_per_s,
    })
    .await?;
    s.must(Command::Stop {}).await?;
    s.until("unloaded", target / a.ramp_n_per_s + 15.0, |st| {
        st.state == SessionState::Idle
    })
    .await?;
    s.check()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phase_figures_by_hand() {
        // Two phases: errors 1, -1 (RMS 1, peak 1) then 3, 4 (RMS sqrt(12.5), peak 4).
        let pts = [(0.1, 1.0), (0.2, -1.0), (0.3, 3.0), (0.4, 4.0)];
        let phases = [
            Phase {
                name: "a",
                start_t: 0.0,
                target_n: 100.0,
            },
            Phase {
                name: "b",
                start_t: 0.2,
                target_n: 0.0,
            },
        ];
        let f = figures(&pts, &phases, 0.4);
        assert_eq!(f[0].samples, 2);
        assert!((f[0].rms_error_n - 1.0).abs() < 1e-12);
        assert!((f[0].rms_error_pct - 1.0).abs() < 1e-12);
        assert_eq!(f[1].samples, 2);
        assert!((f[1].rms_error_n - 12.5f64.sqrt()).abs() < 1e-12);
        assert_eq!(f[1].peak_error_n, 4.0);
        assert_eq!(f[1].rms_error_pct, 0.0);
        assert!((f[1].seconds - 0.2).abs() < 1e-12);
    }

    #[test]
    fn chirp_amplitude_fits_the_acceleration_limit() {
        // 400 N/s² at 2 Hz: A (4π)² <= 400 → A <= 2.533 N; 80 % of it is 2.026 N.
        let a = auto_chirp_amplitude(400.0, 2.0);
        assert!((a - 0.8 * 400.0 / (4.0 * std::f64::consts::PI).powi(2)).abs() < 1e-12);
        assert!((a - 2.026).abs() < 1e-3);
        assert_eq!(auto_chirp_amplitude(1e6, 2.0), 10.0);
    }
}
