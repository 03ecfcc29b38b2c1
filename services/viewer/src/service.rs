//! `bws-viewer`: streams bws telemetry from Zenoh to Rerun, as a headless `.rrd` recording
//! (default), live to a running Rerun viewer over gRPC, or both.
//!
//! Loop samples are logged in columns (one `send_columns` per batch) on the `loop_time`
//! timeline, the control loop's own sample time, so a recording replays the session as it
//! happened, not as it arrived. Gaps in the loop's sequence numbers are counted and logged.
//! SIGINT/SIGTERM flush and close the recording; after SIGKILL the file holds everything up to
//! the last flush (the file sink writes as chunks arrive) and still opens.

use anyhow::{anyhow, bail, Context, Result};
use bws_messages::{decode, keys, AuditEvent, LoopStats, SampleBatch, Status};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{SystemTime, UNIX_EPOCH};

/// The service's command line: the common service flags and its own.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// `--config` and logging.
    #[command(flatten)]
    pub service: bws_service::ServiceArgs,
    /// The Zenoh flags (`--unit`, `--listen`, `--connect`, ...).
    #[command(flatten)]
    pub common: bws_bus::CommonArgs,
    /// Write the recording to this file (default: <recordings dir>/<unit>-<UTC time>.rrd).
    #[arg(long)]
    pub save: Option<PathBuf>,
    /// Folder for recordings named by unit and start time (overrides viewer.recordings_dir).
    #[arg(long)]
    pub recordings_dir: Option<PathBuf>,
    /// Also stream live to a Rerun viewer at this URL, e.g. rerun+http://127.0.0.1:9876/proxy
    /// (overrides viewer.mode and viewer.live_url).
    #[arg(long)]
    pub live: Option<String>,
    /// Do not save a file (needs live streaming).
    #[arg(long)]
    pub no_save: bool,
    /// Write the dashboard (Rerun blueprint) to FILE.rbl and exit; `dashboards/bws.rbl` is made this way.
    #[arg(long, value_name = "FILE")]
    pub write_dashboard: Option<PathBuf>,
}

/// The dashboard, defined once here: force tracking and command on top; error, loop timing and
/// the event log below. Sent into every recording (so it opens laid out) and shipped as
/// `dashboards/bws.rbl` for the stock viewer.
fn dashboard() -> rerun::blueprint::Blueprint {
    use rerun::blueprint::{Blueprint, Horizontal, TextLogView, TimeSeriesView, Vertical};
    Blueprint::new(Vertical::new([
        Horizontal::new([
            TimeSeriesView::new("Force tracking (N)")
                .with_origin("/force")
                .into(),
            TimeSeriesView::new("Command (V)")
                .with_origin("/command")
                .into(),
        ])
        .into(),
        Horizontal::new([
            TimeSeriesView::new("Tracking error (N)")
                .with_origin("/error")
                .into(),
            TimeSeriesView::new("Loop timing")
                .with_origin("/timing")
                .into(),
            TextLogView::new("Events").with_origin("/events").into(),
        ])
        .into(),
        Horizontal::new([TimeSeriesView::new("Patient height (m)")
            .with_origin("/patient")
            .into()])
        .into(),
    ]))
}

fn write_dashboard(path: &std::path::Path) -> Result<()> {
    let rec = rerun::RecordingStreamBuilder::new("bws")
        .save(path)
        .with_context(|| format!("creating {}", path.display()))?;
    dashboard().send(
        &rec,
        rerun::blueprint::BlueprintActivation {
            make_active: true,
            make_default: true,
        },
    )?;
    rec.flush_blocking().map_err(|e| anyhow!("{e}"))?;
    Ok(())
}

/// `YYYYmmddTHHMMSSZ` for a Unix time (civil-from-days, no calendar crate needed).
fn utc_stamp(secs: u64) -> String {
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = if m <= 2 { y + 1 } else { y };
    format!(
        "{y:04}{m:02}{d:02}T{:02}{:02}{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

/// Sample batches the logging thread may lag behind by (at the default 10 ms batches, 40 s).
const BATCH_QUEUE: usize = 4096;

/// What the viewer has seen, for the closing report.
#[derive(Default, Clone)]
struct Counters {
    samples: u64,
    batches: u64,
    missing: u64,
    last_seq: Option<u64>,
    last_t_s: f64,
}

/// Runs the service until a signal: the ready line once it is up, the stopped line at the end.
pub fn run(cli: Args) -> Result<()> {
    if let Some(p) = &cli.write_dashboard {
        return write_dashboard(p);
    }
    let (cfg, z) = bws_service::configure(
        cli.service.config.as_deref(),
        &cli.common,
        bws_config::Service::Viewer,
    )?;
    let save = cfg.viewer.save && !cli.no_save;
    let live = cli
        .live
        .clone()
        .or_else(|| cfg.viewer.live.then(|| cfg.viewer.live_url.clone()));
    if !save && live.is_none() {
        bail!(
            "nothing to do: no recording (--no-save or viewer.mode = \"live\") and no live \
         viewer (--live URL or viewer.mode)"
        );
    }
    let recordings_dir = cli
        .recordings_dir
        .clone()
        .unwrap_or_else(|| PathBuf::from(&cfg.viewer.recordings_dir));
    let unit = cfg.loop_.unit.clone();
    let rec = rerun::RecordingStreamBuilder::new("bws")
        .recording_id(format!("{unit}-{}", std::process::id()))
        .buffered()?;
    let mut sinks: Vec<Box<dyn rerun::sink::LogSink>> = Vec::new();
    let mut path_out = None;
    if save {
        let path = match &cli.save {
            Some(p) => p.clone(),
            None => {
                let secs = SystemTime::now()
                    .duration_since(UNIX_EPOCH)
                    .map(|d| d.as_secs())
                    .unwrap_or(0);
                recordings_dir.join(format!("{unit}-{}.rrd", utc_stamp(secs)))
            }
        };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        sinks.push(Box::new(
            rerun::sink::FileSink::new(&path).map_err(|e| anyhow!("{e}"))?,
        ));
        path_out = Some(path);
    }
    if let Some(url) = &live {
        sinks.push(Box::new(rerun::sink::GrpcSink::new(
            url.parse().map_err(|e| anyhow!("--live {url}: {e}"))?,
        )));
    }
    rec.set_sinks(sinks);
    dashboard().send(
        &rec,
        rerun::blueprint::BlueprintActivation {
            make_active: true,
            make_default: true,
        },
    )?;
    let rt = bws_service::runtime(2)?;
    let limits = (cfg.supervisor.max_support_n, cfg.limits.max_force_n);
    rt.block_on(serve(rec, z, unit, path_out, limits))
}

async fn serve(
    rec: rerun::RecordingStream,
    z: bws_bus::ZenohConfig,
    unit: String,
    path: Option<PathBuf>,
    (max_support_n, max_force_n): (f64, f64),
) -> Result<()> {
    let session = bws_bus::open(&z).await?;
    let counters = Arc::new(Mutex::new(Counters::default()));
    // Sample batches are handed to a worker thread through a bounded queue: Zenoh's receive
    // path never waits on Rerun, so a slow moment in logging cannot back up the network (a
    // router would drop what it cannot deliver). A full queue is counted, never waited on.
    let (batch_tx, batch_rx) = std::sync::mpsc::sync_channel::<Vec<u8>>(BATCH_QUEUE);
    let overflow = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let done = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let (r, c, d) = (rec.clone(), counters.clone(), done.clone());
    let worker = std::thread::Builder::new()
        .name("bws-viewer-log".into())
        .spawn(move || loop {
            use std::sync::mpsc::RecvTimeoutError;
            match batch_rx.recv_timeout(std::time::Duration::from_millis(50)) {
                Ok(raw) => match decode::<SampleBatch>(&raw) {
                    Ok(b) => log_batch(&r, &c, &b),
                    Err(e) => tracing::warn!("bws-viewer: ignored batch: {e}"),
                },
                Err(RecvTimeoutError::Timeout) if d.load(std::sync::atomic::Ordering::Acquire) => {
                    break
                }
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => break,
            }
        })?;
    let of = overflow.clone();
    let _samples = session
        .declare_subscriber(keys::samples(&unit))
        .callback(move |s| {
            if batch_tx.try_send(s.payload().to_bytes().to_vec()).is_err() {
                of.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            }
        })
        .await
        .map_err(|e| anyhow!("{e}"))?;
    let r = rec.clone();
    let _stats = bws_bus::subscribe(
        &session,
        keys::stats(&unit),
        move |m: Result<LoopStats, _>| {
            if let Ok(st) = m {
                log_stats(&r, &st);
            }
        },
    )
    .await?;
    let (r, c) = (rec.clone(), counters.clone());
    let _status = bws_bus::subscribe(
        &session,
        keys::status(&unit),
        move |m: Result<Status, _>| {
            if let Ok(st) = m {
                at_last_sample(&r, &c);
                let _ = r.log("force/target", &rerun::Scalars::new([st.target_n]));
                let _ = r.log("supervisor/setpoint", &rerun::Scalars::new([st.setpoint_n]));
                // The limits the supervisor and the loop enforce, beside the force they bound.
                let _ = r.log(
                    "force/limit_max_support",
                    &rerun::Scalars::new([max_support_n]),
                );
                let _ = r.log("force/limit_max_force", &rerun::Scalars::new([max_force_n]));
            }
        },
    )
    .await?;
    let (r, c) = (rec.clone(), counters.clone());
    let _events = bws_bus::subscribe(
        &session,
        keys::events(&unit),
        move |m: Result<AuditEvent, _>| {
            if let Ok(ev) = m {
                at_last_sample(&r, &c);
                let level = if ev.kind == "fault" {
                    rerun::TextLogLevel::ERROR
                } else if ev.accepted == Some(false) {
                    rerun::TextLogLevel::WARN
                } else {
                    rerun::TextLogLevel::INFO
                };
                let text = format!(
                    "{:?} -> {:?}: {} {}",
                    ev.from,
                    ev.to,
                    ev.message,
                    ev.command.unwrap_or_default()
                );
                let _ = r.log("events", &rerun::TextLog::new(text).with_level(level));
            }
        },
    )
    .await?;
    // Signal handlers first: a SIGTERM right after the ready line must still stop cleanly.
    let mut signals = bws_service::Signals::install()?;
    bws_service::announce(&bws_messages::ServiceLine::new(
        bws_messages::Lifecycle::Ready,
        "viewer",
        Some(&unit),
        serde_json::json!({"recording": path}),
    ));
    let sig = signals.recv().await;
    tracing::info!("bws-viewer: {sig}, flushing the recording");
    // After undeclaring, the worker drains what is queued and ends at the first quiet 50 ms.
    drop((_samples, _stats, _status, _events));
    done.store(true, std::sync::atomic::Ordering::Release);
    if worker.join().is_err() {
        tracing::warn!("bws-viewer: the logging thread panicked");
    }
    let overflowed = overflow.load(std::sync::atomic::Ordering::Relaxed);
    if overflowed > 0 {
        tracing::warn!(
            "bws-viewer: {overflowed} batches dropped: the logging queue \
         ({BATCH_QUEUE} batches) was full"
        );
    }
    // A copy, so that no lock is held across the awaits below.
    let c = counters.lock().map_err(|_| anyhow!("poisoned"))?.clone();
    rec.flush_blocking()
        .map_err(|e| anyhow!("flushing the recording: {e}"))?;
    tracing::info!(
        "bws-viewer: recorded {} samples in {} batches, {} missing from the sequence",
        c.samples,
        c.batches,
        c.missing
    );
    bws_service::announce(&bws_messages::ServiceLine::new(
        bws_messages::Lifecycle::Stopped,
        "viewer",
        Some(&unit),
        serde_json::json!({"recording": path, "samples": c.samples, "batches": c.batches,
            "missing": c.missing, "batches_overflowed": overflowed}),
    ));
    session.close().await.map_err(|e| anyhow!("{e}"))?;
    Ok(())
}

/// One number of a sample, for a series.
/// Puts `rec`'s `loop_time` at the newest loop sample's time, so that a supervisor message is
/// logged where it belongs on the loop's timeline.
fn at_last_sample(rec: &rerun::RecordingStream, counters: &Mutex<Counters>) {
    let t = counters.lock().map(|c| c.last_t_s).unwrap_or(0.0);
    rec.set_duration_secs("loop_time", t);
}

type SampleField = fn(&bws_messages::Sample) -> f64;

fn log_batch(rec: &rerun::RecordingStream, counters: &Mutex<Counters>, b: &SampleBatch) {
    if b.samples.is_empty() {
        return;
    }
    if let Ok(mut c) = counters.lock() {
        for s in &b.samples {
            if let Some(l) = c.last_seq {
                if s.seq > l + 1 {
                    c.missing += s.seq - l - 1;
                }
            }
            c.last_seq = Some(s.seq);
        }
        c.samples += b.samples.len() as u64;
        c.batches += 1;
        c.last_t_s = b.samples[b.samples.len() - 1].t_s;
    }
    let times = rerun::TimeColumn::new_duration_secs("loop_time", b.samples.iter().map(|s| s.t_s));
    let seqs = rerun::TimeColumn::new_sequence("loop_seq", b.samples.iter().map(|s| s.seq as i64));
    let series: [(&str, SampleField); 5] = [
        ("force/reference", |s| s.reference_n),
        ("force/measured", |s| s.force_n),
        ("command/u", |s| s.command_v),
        ("error/force", |s| s.error_n),
        ("status/flags", |s| s.flags as f64),
    ];
    for (path, f) in series {
        let values: Vec<f64> = b.samples.iter().map(f).collect();
        send_series(rec, path, [times.clone(), seqs.clone()], values);
    }
    // Channels not every hardware has: logged for the samples that carry them.
    let optional: [(&str, OptionalField); 4] = [
        ("force/true", |s| s.true_force_n),
        ("force/drive", |s| s.drive_force_n),
        ("patient/height", |s| s.harness_m),
        ("patient/height_estimate", |s| s.harness_est_m),
    ];
    for (path, f) in optional {
        let some: Vec<(&bws_messages::Sample, f64)> = b
            .samples
            .iter()
            .filter_map(|s| f(s).map(|v| (s, v)))
            .collect();
        if some.is_empty() {
            continue;
        }
        let t = rerun::TimeColumn::new_duration_secs("loop_time", some.iter().map(|(s, _)| s.t_s));
        let q = rerun::TimeColumn::new_sequence("loop_seq", some.iter().map(|(s, _)| s.seq as i64));
        send_series(rec, path, [t, q], some.iter().map(|(_, v)| *v).collect());
    }
}

type OptionalField = fn(&bws_messages::Sample) -> Option<f64>;

fn send_series(
    rec: &rerun::RecordingStream,
    path: &str,
    times: [rerun::TimeColumn; 2],
    values: Vec<f64>,
) {
    match rerun::Scalars::new(values).columns_of_unit_batches() {
        Ok(cols) => {
            if let Err(e) = rec.send_columns(path, times, cols) {
                tracing::info!("bws-viewer: {path}: {e}");
            }
        }
        Err(e) => tracing::info!("bws-viewer: {path}: {e}"),
    }
}

fn log_stats(rec: &rerun::RecordingStream, st: &LoopStats) {
    rec.set_duration_secs("loop_time", st.t_s);
    let _ = rec.log(
        "timing/period_error_p99_us",
        &rerun::Scalars::new([st.period_error_p99_us]),
    );
    let _ = rec.log(
        "timing/period_error_max_us",
        &rerun::Scalars::new([st.period_error_max_us]),
    );
    let _ = rec.log(
        "timing/overruns",
        &rerun::Scalars::new([st.overruns as f64]),
    );
    let _ = rec.log(
        "timing/dropped_samples",
        &rerun::Scalars::new([st.dropped_samples as f64]),
    );
}

#[cfg(test)]
mod tests {
    #[test]
    fn utc_stamp_by_hand() {
        assert_eq!(super::utc_stamp(0), "19700101T000000Z");
        // 2026-12-14 20:01:20 UTC
        assert_eq!(super::utc_stamp(1_797_278_480), "20261214T200120Z");
        assert_eq!(super::utc_stamp(951_782_400), "20000229T000000Z");
    }
}
