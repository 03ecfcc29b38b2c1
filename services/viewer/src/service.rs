//! `bws-viewer`: streams bws telemetry from Zenoh to Rerun, as a headless `.rrd` recording
//! (default), live to a running Rerun viewer over gRPC, or both.
//!
//! Loop samples are logged in columns (one `send_columns` per series for up to 500 samples or
//! 250 ms of them) on the `loop_time` timeline, the control loop's own sample time, so a
//! recording replays the session as it happened, not as it arrived. Gaps in the loop's
//! sequence numbers are counted and logged. A recording named by time continues in a new file
//! every `viewer.rotate_minutes` (each file a whole recording; the stopped line lists them
//! all). Files end without Rerun's chunk index unless `viewer.file_index`: Rerun keeps a file's
//! index in memory until the file closes, which grew the viewer by about 56 MB an hour.
//! SIGINT/SIGTERM flush and close the recording; after SIGKILL the file holds everything up to
//! the last flush (the file sink writes as chunks arrive) and still opens.

use anyhow::{anyhow, bail, Context, Result};
use bws_messages::{decode, keys, AuditEvent, LoopStats, SampleBatch, Status};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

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

/// The dashboard as log messages, made once and sent into every file. `Blueprint::send` logs
/// the blueprint through a fresh in-memory recording stream whose storage and stream hold each
/// other (rerun 0.36.3): each call leaves that stream and its two threads behind, and sending
/// the dashboard into every rotated file grew the viewer by two threads and their buffers a
/// file (33 leaked streams after half an hour of one-minute files).
struct Dashboard {
    msgs: Vec<rerun::log::LogMsg>,
    activation: rerun::external::re_log_types::BlueprintActivationCommand,
}

impl Dashboard {
    fn new() -> Result<Dashboard> {
        let (mem, storage) = rerun::RecordingStreamBuilder::new("bws").memory()?;
        dashboard().send(
            &mem,
            rerun::blueprint::BlueprintActivation {
                make_active: true,
                make_default: true,
            },
        )?;
        let all = storage.take();
        // The memory sink holds the storage and the storage the stream: swapping the sink out
        // lets both go.
        mem.disconnect();
        drop(storage);
        let activation = all
            .iter()
            .find_map(|m| match m {
                rerun::log::LogMsg::BlueprintActivationCommand(c) => Some(c.clone()),
                _ => None,
            })
            .ok_or_else(|| anyhow!("the dashboard has no activation command"))?;
        let msgs = all
            .into_iter()
            .filter(|m| {
                m.store_id() == &activation.blueprint_id
                    && !matches!(m, rerun::log::LogMsg::BlueprintActivationCommand(_))
            })
            .collect();
        Ok(Dashboard { msgs, activation })
    }

    fn send(&self, rec: &rerun::RecordingStream) {
        rec.send_blueprint(self.msgs.clone(), self.activation.clone());
    }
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
/// Samples logged as one chunk per series: at most this many...
const COALESCE_SAMPLES: usize = 500;
/// ...or as many as arrived within this time (a SIGKILLed viewer loses at most this much
/// that it had not written; its successor records it from the loop's history).
const COALESCE: Duration = Duration::from_millis(500);

/// Empties the logged `pending` samples; true when they were more than a coalesced chunk
/// holds (the loop's history, logged at once), whose room is then given back: a cleared
/// vector keeps its capacity, and 20 000 samples of history kept 3.3 MB for the viewer's
/// whole life (the I/O-node soak of 2026-12-21: a life that took 1 043 samples used 2.3 MB of
/// heap at one minute, one that took 20 000 used 5.6 MB; RSS at equal age grew with it).
fn forget_logged(pending: &mut Vec<bws_messages::Sample>) -> bool {
    let large = pending.capacity() > 4 * COALESCE_SAMPLES;
    pending.clear();
    if large {
        pending.shrink_to(2 * COALESCE_SAMPLES);
    }
    large
}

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
    let mut files = Files {
        dir: (save && cli.save.is_none()).then(|| recordings_dir.clone()),
        unit: unit.clone(),
        live: live.clone(),
        rotate: (cfg.viewer.rotate_minutes > 0.0)
            .then(|| Duration::from_secs_f64(cfg.viewer.rotate_minutes * 60.0)),
        index: cfg.viewer.file_index,
        opened: Instant::now(),
        paths: Vec::new(),
        dashboard: Dashboard::new()?,
    };
    let first = match (&cli.save, save) {
        (Some(p), true) => Some(p.clone()),
        (None, true) => Some(files.next_path()),
        _ => None,
    };
    if let Some(dir) = first
        .as_ref()
        .and_then(|p| p.parent())
        .filter(|d| !d.as_os_str().is_empty())
    {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    rec.set_sinks(files.sinks(first.as_deref())?);
    let path_out = first;
    files.dashboard.send(&rec);
    let rt = bws_service::runtime(2)?;
    let limits = (cfg.supervisor.max_support_n, cfg.limits.max_force_n);
    rt.block_on(serve(rec, z, unit, path_out, files, limits))
}

/// Where the recording goes: a file named by its start time in a folder (continued in a new
/// file every `rotate`), or the one file of `--save`; and the live viewer, if any.
struct Files {
    /// The folder of files named by time (`None`: `--save`'s one file, or live only).
    dir: Option<PathBuf>,
    unit: String,
    live: Option<String>,
    rotate: Option<Duration>,
    /// Each file ends with Rerun's chunk index (`viewer.file_index`).
    index: bool,
    opened: Instant,
    /// Every file written, in order.
    paths: Vec<PathBuf>,
    /// Sent into each file.
    dashboard: Dashboard,
}

impl Files {
    /// `<dir>/<unit>-<UTC now>.rrd`, or with `-2`, `-3`, ... if that exists: a recording is
    /// never overwritten (a viewer restarted within the same second).
    fn next_path(&self) -> PathBuf {
        let dir = self.dir.clone().unwrap_or_default();
        let secs = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        let stem = format!("{}-{}", self.unit, utc_stamp(secs));
        let mut p = dir.join(format!("{stem}.rrd"));
        let mut n = 2;
        while p.exists() {
            p = dir.join(format!("{stem}-{n}.rrd"));
            n += 1;
        }
        p
    }

    /// The sinks for a recording into `path` (and the live viewer).
    fn sinks(&mut self, path: Option<&Path>) -> Result<Vec<Box<dyn rerun::sink::LogSink>>> {
        let mut sinks: Vec<Box<dyn rerun::sink::LogSink>> = Vec::new();
        if let Some(p) = path {
            let options = rerun::sink::FileSinkOptions {
                write_footer: self.index,
            };
            sinks.push(Box::new(
                rerun::sink::FileSink::with_options(p, options)
                    .map_err(|e| anyhow!("{}: {e}", p.display()))?,
            ));
            self.paths.push(p.to_path_buf());
            self.opened = Instant::now();
        }
        if let Some(url) = &self.live {
            sinks.push(Box::new(rerun::sink::GrpcSink::new(
                url.parse().map_err(|e| anyhow!("--live {url}: {e}"))?,
            )));
        }
        Ok(sinks)
    }

    /// Whether the file named by time has run for `rotate`.
    fn due(&self) -> bool {
        self.dir.is_some() && self.rotate.is_some_and(|r| self.opened.elapsed() >= r)
    }

    /// Continues the recording in a new file: the old one is flushed and closed (with its
    /// index, if `viewer.file_index`), the new one gets the recording's identity and the
    /// dashboard again.
    fn rotate(&mut self, rec: &rerun::RecordingStream) -> Result<PathBuf> {
        let path = self.next_path();
        rec.set_sinks(self.sinks(Some(&path))?);
        self.dashboard.send(rec);
        Ok(path)
    }
}

async fn serve(
    rec: rerun::RecordingStream,
    z: bws_bus::ZenohConfig,
    unit: String,
    path: Option<PathBuf>,
    mut files: Files,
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
    // Subscribed first, asked second: the loop's recent past (what it published while no
    // viewer ran) is recorded ahead of the live samples, each sample once (backfill.rs).
    let history = fetch_history(&session, &unit).await;
    let backfilled = history.len() as u64;
    if backfilled > 0 {
        tracing::info!("bws-viewer: the loop's history: {backfilled} samples, published before this viewer subscribed, logged first");
    }
    let mut backfill = crate::backfill::Backfill::new(history);
    let (r, c, d) = (rec.clone(), counters.clone(), done.clone());
    let worker = std::thread::Builder::new()
        .name("bws-viewer-log".into())
        .spawn(move || {
            // Samples are logged in chunks of up to COALESCE_SAMPLES or COALESCE (one Rerun
            // chunk per series each): one chunk per 10 ms batch made the file's chunk index,
            // which Rerun holds in memory until the file closes, grow by ~1 GB an hour.
            let mut pending: Vec<bws_messages::Sample> = Vec::new();
            let mut since: Option<Instant> = None;
            let started = Instant::now();
            loop {
                use std::sync::mpsc::RecvTimeoutError;
                let quit = match batch_rx.recv_timeout(Duration::from_millis(50)) {
                    Ok(raw) => {
                        match decode::<SampleBatch>(&raw) {
                            Ok(b) => {
                                let samples = backfill.merge(b.samples);
                                count(&c, &samples);
                                since.get_or_insert_with(Instant::now);
                                pending.extend(samples);
                            }
                            Err(e) => tracing::warn!("bws-viewer: ignored batch: {e}"),
                        }
                        false
                    }
                    Err(RecvTimeoutError::Timeout) => d.load(std::sync::atomic::Ordering::Acquire),
                    Err(RecvTimeoutError::Disconnected) => true,
                };
                if backfill.pending() > 0 && (quit || started.elapsed() >= Duration::from_secs(1)) {
                    // No live sample to merge with (the loop publishes nothing now).
                    let samples = backfill.flush();
                    count(&c, &samples);
                    since.get_or_insert_with(Instant::now);
                    pending.extend(samples);
                }
                if quit
                    || pending.len() >= COALESCE_SAMPLES
                    || since.is_some_and(|t| t.elapsed() >= COALESCE)
                {
                    log_samples(&r, &pending);
                    let history_logged = forget_logged(&mut pending);
                    since = None;
                    if history_logged && backfill.pending() == 0 {
                        // The history's buffers (its reply, its decoding, its one large log
                        // call, and Rerun's encoding of it, freed by Rerun's own threads once
                        // flushed) are given back: glibc would keep them in its arenas, and the
                        // viewer's resident memory would depend for its whole life on how much
                        // history it took at start. Trimmed before the flush, 7-16 MB stayed
                        // free in the I/O-node hour of 2026-12-22 against 0.6 MB in the life
                        // that took none. The live batches wait in the queue meanwhile.
                        if let Err(e) = r.flush_with_timeout(Duration::from_secs(2)) {
                            tracing::warn!("bws-viewer: flushing the history: {e}");
                        }
                        bws_service::procfs::release_free_memory();
                    }
                    if files.due() {
                        match files.rotate(&r) {
                            Ok(path) => {
                                tracing::info!(
                                    "bws-viewer: the recording continues in {}",
                                    path.display()
                                );
                                // The closed file's chunk index was freed, but glibc keeps
                                // freed memory in each thread's arena (every file has its
                                // own writer thread): without this the viewer's resident
                                // memory grew with every rotation.
                                bws_service::procfs::release_free_memory();
                            }
                            Err(e) => tracing::warn!(
                                "bws-viewer: could not start a new file ({e:#}); \
                                 the recording continues in the current one"
                            ),
                        }
                    }
                }
                if quit {
                    break;
                }
            }
            // Every file written, for the stopped line.
            files.paths
        })?;
    let r = rec.clone();
    let _stats = bws_bus::subscribe(
        &session,
        keys::stats(&unit),
        move |m: Result<LoopStats, _>| {
            if let Ok(st) = m {
                log_stats(&r, &st);
                // The limits the supervisor and the loop enforce, beside the force they bound:
                // constants, drawn as lines; once a second is enough (each log is a chunk in
                // the file's index, which the viewer holds in memory until the file closes).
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
    let _status = bws_bus::subscribe(
        &session,
        keys::status(&unit),
        move |m: Result<Status, _>| {
            if let Ok(st) = m {
                at_last_sample(&r, &c);
                let _ = r.log("force/target", &rerun::Scalars::new([st.target_n]));
                let _ = r.log("supervisor/setpoint", &rerun::Scalars::new([st.setpoint_n]));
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
    let files_written = worker.join().unwrap_or_else(|_| {
        tracing::warn!("bws-viewer: the logging thread panicked");
        Vec::new()
    });
    let overflowed = overflow.load(std::sync::atomic::Ordering::Relaxed);
    if overflowed > 0 {
        tracing::warn!(
            "bws-viewer: {overflowed} batches dropped: the logging queue \
         ({BATCH_QUEUE} batches) was full"
        );
    }
    // Copies, so that no lock is held across the awaits below.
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
        serde_json::json!({"recording": path, "recordings": files_written,
            "samples": c.samples, "batches": c.batches,
            "missing": c.missing, "backfilled": backfilled,
            "batches_overflowed": overflowed}),
    ));
    session.close().await.map_err(|e| anyhow!("{e}"))?;
    Ok(())
}

/// The loop's history (`bws/<unit>/loop/history`), every reply's samples; none if no loop
/// answers within 2 s (a loop not running, an older loop, access rules without the key).
async fn fetch_history(session: &zenoh::Session, unit: &str) -> Vec<bws_messages::Sample> {
    let wait = Duration::from_secs(2);
    let replies = match session
        .get(keys::history(unit))
        // Every reply is on the same key: none may be consolidated away.
        .consolidation(zenoh::query::ConsolidationMode::None)
        .timeout(wait)
        .await
    {
        Ok(r) => r,
        Err(e) => {
            tracing::warn!("bws-viewer: asking for the loop's history: {e}");
            return Vec::new();
        }
    };
    let mut samples = Vec::new();
    let deadline = tokio::time::Instant::now() + wait + Duration::from_millis(500);
    while let Ok(Ok(r)) = tokio::time::timeout_at(deadline, replies.recv_async()).await {
        match r.result() {
            Ok(s) => match decode::<SampleBatch>(&s.payload().to_bytes()) {
                Ok(b) => samples.extend(b.samples),
                Err(e) => tracing::warn!("bws-viewer: ignored a history reply: {e}"),
            },
            Err(e) => tracing::info!(
                "bws-viewer: no history from the loop: {}",
                String::from_utf8_lossy(&e.payload().to_bytes())
            ),
        }
    }
    samples
}

/// Puts `rec`'s `loop_time` at the newest loop sample's time, so that a supervisor message is
/// logged where it belongs on the loop's timeline.
fn at_last_sample(rec: &rerun::RecordingStream, counters: &Mutex<Counters>) {
    let t = counters.lock().map(|c| c.last_t_s).unwrap_or(0.0);
    rec.set_duration_secs("loop_time", t);
}

type SampleField = fn(&bws_messages::Sample) -> f64;

/// Counts `samples` (and gaps in their sequence) for the closing report.
fn count(counters: &Mutex<Counters>, samples: &[bws_messages::Sample]) {
    let Some(last) = samples.last() else {
        return;
    };
    if let Ok(mut c) = counters.lock() {
        for s in samples {
            if let Some(l) = c.last_seq {
                if s.seq > l + 1 {
                    c.missing += s.seq - l - 1;
                }
            }
            c.last_seq = Some(s.seq);
        }
        c.samples += samples.len() as u64;
        c.batches += 1;
        c.last_t_s = last.t_s;
    }
}

/// Logs `samples`: one chunk per series, on the `loop_time` and `loop_seq` timelines.
fn log_samples(rec: &rerun::RecordingStream, samples: &[bws_messages::Sample]) {
    if samples.is_empty() {
        return;
    }
    let times = rerun::TimeColumn::new_duration_secs("loop_time", samples.iter().map(|s| s.t_s));
    let seqs = rerun::TimeColumn::new_sequence("loop_seq", samples.iter().map(|s| s.seq as i64));
    let series: [(&str, SampleField); 5] = [
        ("force/reference", |s| s.reference_n),
        ("force/measured", |s| s.force_n),
        ("command/u", |s| s.command_v),
        ("error/force", |s| s.error_n),
        ("status/flags", |s| s.flags as f64),
    ];
    for (path, f) in series {
        let values: Vec<f64> = samples.iter().map(f).collect();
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
        let some: Vec<(&bws_messages::Sample, f64)> = samples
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
    fn a_logged_history_gives_its_room_back_and_a_chunk_keeps_its_own() {
        use bws_messages::Sample;
        let mut history: Vec<Sample> = (0..20_000)
            .map(|i| Sample::tracking(i, i as f64 * 1e-3, 120.0, 120.0))
            .collect();
        assert!(super::forget_logged(&mut history));
        assert!(history.is_empty());
        assert!(
            history.capacity() <= 2 * super::COALESCE_SAMPLES,
            "{}",
            history.capacity()
        );
        // A live chunk's room is kept for the next one (no reallocation each time).
        let mut chunk: Vec<Sample> = Vec::with_capacity(super::COALESCE_SAMPLES);
        chunk.extend(
            (0..super::COALESCE_SAMPLES as u64).map(|i| Sample::tracking(i, 0.0, 1.0, 1.0)),
        );
        assert!(!super::forget_logged(&mut chunk));
        assert!(chunk.is_empty() && chunk.capacity() >= super::COALESCE_SAMPLES);
    }

    /// Threads of this process named `RecordingStream` (one per live Rerun stream).
    fn streams() -> usize {
        std::fs::read_dir("/proc/self/task")
            .map(|d| {
                d.filter_map(|t| t.ok())
                    .filter(|t| {
                        std::fs::read_to_string(t.path().join("comm"))
                            .is_ok_and(|c| c.trim() == "RecordingStream")
                    })
                    .count()
            })
            .unwrap_or(0)
    }

    #[test]
    fn the_dashboard_goes_into_every_file_and_leaves_no_stream_behind() {
        let d = super::Dashboard::new().expect("dashboard");
        let (rec, storage) = rerun::RecordingStreamBuilder::new("t")
            .memory()
            .expect("memory");
        let before = streams();
        for _ in 0..20 {
            d.send(&rec);
        }
        // `Blueprint::send` leaves a stream (and its batcher) per call; this, none.
        assert_eq!(streams(), before);
        let msgs = storage.take();
        // Twenty times the blueprint, each with its activation (make it active and default).
        let activations = msgs
            .iter()
            .filter(|m| {
                matches!(m, rerun::log::LogMsg::BlueprintActivationCommand(c)
                if c.make_active && c.make_default && c.blueprint_id == d.activation.blueprint_id)
            })
            .count();
        assert_eq!(activations, 20);
        assert!(d.msgs.len() > 5, "{} blueprint messages", d.msgs.len());
    }

    #[test]
    fn utc_stamp_by_hand() {
        assert_eq!(super::utc_stamp(0), "19700101T000000Z");
        // 2026-12-14 20:01:20 UTC
        assert_eq!(super::utc_stamp(1_797_278_480), "20261214T200120Z");
        assert_eq!(super::utc_stamp(951_782_400), "20000229T000000Z");
    }
}
