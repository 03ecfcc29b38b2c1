//! `bws soak`: the whole system (`bws up`: loop, supervisor, viewer; the I/O node with
//! `hardware.kind = "io_node"`) run through a seeded random schedule ([`plan`]) of what a
//! therapist and a patient do, with injected faults and process kills, each episode's outcome
//! checked as it happens. Across the run it samples every process's memory and open files
//! (every 10 s), the loop's lateness and overruns per minute, and the supervisor's reply time.
//! A failed check stops the run with the seed, the episode and the last 30 s of samples saved.

pub mod checks;
mod drive;
mod episode;
pub mod host;
pub mod plan;
pub mod report;
mod seen;
pub mod watch;

use seen::Seen;

use crate::client::Client;
use crate::launch::{self, UpArgs};
use anyhow::{anyhow, bail, Context, Result};
use bws_messages::{keys, LoopStats, Sample, SampleBatch, Status};
use clap::Args;
use plan::Episode;
use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Instant;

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
    /// The mass the supervisor last accepted, kg: not the session's (`session`), which a
    /// set-up interrupted by a host stall never entered (the previous patient stays, and the
    /// reset resumes them: the simulated hour of 2026-12-21 18:12 at 20 minutes).
    mass_kg: f64,
    /// The session the therapist set up last (or is setting up): what a reset that leaves the
    /// supervisor idle with no patient entered sets up again.
    session: Option<drive::SessionSetup>,
    /// `supervisor.pretension_n`.
    pretension_n: f64,
    /// `fall.lowered_force_n`.
    lowered_force_n: f64,
    /// `supervisor.max_overruns_per_s`.
    max_overruns_per_s: f64,
}

/// Answers one episode may give the host's stalls (the first and those of a storm that faults
/// the unit again during an answer): a bound, so that a fault the answer itself causes ends
/// the run rather than looping.
const MAX_HOST_ANSWERS: usize = 3;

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
    // Soak time starts before the services: the machine's stalls are measured beside the run
    // from its start (a probe on each CPU), the services' start-up included (the I/O-node
    // hours of 2026-12-21 came up with a stale link 4 times in 4 starts, with no stall measured
    // because the probes started after).
    let t0 = Instant::now();
    let t0_unix = std::time::SystemTime::now();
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
    let (mut stack, client) = launch::bring_up(&cfg, config, &a.up, "soak").await?;
    let unit = stack.unit.clone();
    let seen: Arc<Mutex<Seen>> = Arc::default();
    let s1 = seen.clone();
    let _status = bws_bus::subscribe(
        client.session(),
        keys::status(&unit),
        move |m: Result<Status, _>| {
            if let (Ok(st), Ok(mut g)) = (m, s1.lock()) {
                g.on_status(st, t0.elapsed().as_secs_f64());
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
                g.on_batch(b.samples);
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
                g.on_stats(st, t0.elapsed().as_secs_f64());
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
        session: None,
        pretension_n: cfg.supervisor.pretension_n,
        lowered_force_n: cfg.fall.lowered_force_n,
        max_overruns_per_s: cfg.supervisor.max_overruns_per_s,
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
    // A unit that came up in a fault (the I/O-node hours of 2026-12-21: the node's physics
    // thread woke 8-13 ms late as the other services started, and the loop latched
    // sensor_fault before the first patient) is reset before the first session, as a
    // therapist would; the fault stays on the audit and in the report (`came_up_in_fault`).
    // It is among the unexpected faults unless the machine's stalls explain it as they would
    // an episode's.
    let came_up_in_fault = soak.reset_if_up_in_fault(&stalls).await?;
    let start_up_s = t0.elapsed().as_secs_f64();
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
            Err(err) => {
                // A storm that outlasts an answer faults the unit again during it (the
                // simulated hour, 2026-12-21, at 16.4 minutes: the reset re-tripped the
                // overrun monitor): answered again while each new fault is the host's, at
                // most MAX_HOST_ANSWERS times, each judged on what came after the one before.
                let mut since = at - host::OUTAGE_LOOKBACK_S;
                let mut answered: Vec<String> = Vec::new();
                loop {
                    let began = t0.elapsed().as_secs_f64();
                    match soak.answer_host_stall(since, &stalls, supporting).await {
                        Ok(Ok(what)) => {
                            answered.push(what);
                            host_stall = Some(format!(
                                "{} (the episode's check: {err:#})",
                                answered.join("; then ")
                            ));
                            break Ok(());
                        }
                        Ok(Err(not_host)) if answered.is_empty() => {
                            break Err(anyhow!("{err:#} (not the host's: {not_host})"))
                        }
                        Ok(Err(not_host)) => {
                            break Err(anyhow!(
                                "{err:#}; the host had stalled ({}), and the fault during the \
                                 answer was not the host's: {not_host}",
                                answered.join("; then ")
                            ))
                        }
                        Err(answer) if answered.len() + 1 < MAX_HOST_ANSWERS && soak.in_fault() => {
                            eprintln!(
                                "[soak] the unit faulted again while the host's stall was \
                                 answered ({answer:#}): judging the new fault"
                            );
                            answered.push(format!("answered, then faulted again ({answer:#})"));
                            since = began;
                        }
                        Err(answer) => {
                            break Err(anyhow!(
                                "{err:#}; the host had stalled, and answering it failed: \
                                 {answer:#}"
                            ))
                        }
                    }
                }
            }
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
    // A start-up fault the machine's stalls explain: its records are the stale link's.
    let start_up_span = came_up_in_fault
        .as_ref()
        .filter(|f| matches!(f.judged, drive::StartUpJudged::HostStall(_)))
        .map(|_| (checks::HOST_STALL.to_string(), unix0, unix0 + start_up_s));
    let spans: Vec<(String, f64, f64)> = start_up_span
        .into_iter()
        .chain(episodes.iter().map(|e| {
            let a = unix0 + e.start_s;
            // An episode the host interrupted: its faults are the stale link's, and so are
            // those of the lookback before it, where its outages were looked for.
            if e.host_stall.is_some() {
                let from = a - host::OUTAGE_LOOKBACK_S;
                (checks::HOST_STALL.to_string(), from, a + e.seconds)
            } else {
                (e.episode.to_string(), a, a + e.seconds)
            }
        }))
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
        "came_up_in_fault": came_up_in_fault,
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
