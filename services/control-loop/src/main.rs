//! `bws-control-loop`: the control-loop service binary.
//!
//! `bws-control-loop [run]` starts the real-time loop and its Zenoh side and runs until
//! SIGINT/SIGTERM (or `--duration-s`); on a signal it holds (0 V, the winch holds the cable),
//! publishes a final sample and statistics, and exits 0. When it is up it prints one JSON line
//! `{"event":"ready",...}` on stdout, which launchers and tests wait for.
//! `bench` runs the service for a while with a subscriber attached and reports timing, CPU and
//! memory; `walking-report` runs the walking-disturbance scenario offline, `fall-report` the
//! falls, stumbles, sitting and long walks of the dynamic patient with and without the arrest.

use anyhow::{anyhow, bail, Context, Result};
use bws_config::Config;
use bws_control_loop::runner::{self, RtRequest, Shared};
use bws_control_loop::{build, bus, fall, io_node, rt, walking};
use clap::{Args, Parser, Subcommand};
use std::io::Write;
use std::path::PathBuf;
use std::sync::atomic::Ordering::*;
use std::sync::Arc;
use std::time::Duration;

#[derive(Debug, Parser)]
#[command(
    name = "bws-control-loop",
    version,
    about = "The bws control-loop service: real-time force control over Zenoh"
)]
struct Cli {
    /// Configuration file (default: $BWS_CONFIG, else the built-in config/default.toml).
    #[arg(long, global = true)]
    config: Option<PathBuf>,
    #[command(subcommand)]
    command: Option<Cmd>,
    #[command(flatten)]
    run: RunArgs,
    #[command(flatten)]
    log: bws_service::LogArgs,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Run the service (the default).
    Run(RunArgs),
    /// Run the service with a telemetry subscriber attached and report timing, CPU and memory.
    Bench(BenchArgs),
    /// Walking-disturbance figures for the 2-DOF controller and the PID (offline).
    WalkingReport(WalkingArgs),
    /// Fall-arrest figures of the dynamic patient (offline, simulated time).
    FallReport(FallArgs),
}

#[derive(Debug, Clone, Args)]
struct FallArgs {
    /// Length of each of the two long walks (false-arrest check), minutes.
    #[arg(long, default_value_t = 10.0)]
    walk_minutes: f64,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Debug, Clone, Args, Default)]
struct RunArgs {
    #[command(flatten)]
    common: bws_bus::CommonArgs,
    /// Loop rate, Hz (overrides loop.rate_hz).
    #[arg(long)]
    rate_hz: Option<f64>,
    /// Controller: twodof or pid (overrides controller.kind).
    #[arg(long)]
    controller: Option<bws_messages::ControllerKind>,
    /// Ask for no real-time scheduling or memory locking (overrides loop.sched_fifo_priority
    /// and loop.lock_memory).
    #[arg(long)]
    no_rt: bool,
    /// Stop by itself after this many seconds.
    #[arg(long)]
    duration_s: Option<f64>,
}

/// The hardware a benchmark runs against.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum BenchHardware {
    /// The in-process simulated SEA.
    Simulated,
    /// `bws-sea-node` in its own process, over the I/O node protocol.
    IoNode,
    /// Both, one after the other, side by side.
    Both,
}

#[derive(Debug, Clone, Args)]
struct BenchArgs {
    #[command(flatten)]
    run: RunArgs,
    /// Length of the measurement, s.
    #[arg(long, default_value_t = 60.0)]
    seconds: f64,
    /// Rounds the measurement is split into, each a bare loop then the service (the host's
    /// noise comes and goes: interleaved, both see the same host).
    #[arg(long, default_value_t = 4)]
    rounds: u32,
    /// Hardware (default: `[hardware] kind`); `io-node` starts `bws-sea-node` (beside this
    /// binary) on `zenoh.io_node_listen`.
    #[arg(long, value_enum)]
    hardware: Option<BenchHardware>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Debug, Clone, Args)]
struct WalkingArgs {
    /// Support as a fraction of body weight.
    #[arg(long, default_value_t = 0.3)]
    support: f64,
    /// Walking time, s.
    #[arg(long, default_value_t = 20.0)]
    seconds: f64,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    bws_service::main("bws-control-loop", cli.log.clone(), || real_main(cli))
}

/// The configuration, with command-line overrides, and this process's Zenoh session settings.
fn load(path: Option<&std::path::Path>, a: &RunArgs) -> Result<(Config, bws_bus::ZenohConfig)> {
    let (mut cfg, z) = bws_service::configure(path, &a.common, bws_config::Service::ControlLoop)?;
    if let Some(r) = a.rate_hz {
        if !(100.0..=20_000.0).contains(&r) {
            bail!("--rate-hz {r}: must be within 100..=20000");
        }
        cfg.loop_.rate_hz = r;
    }
    if let Some(c) = a.controller {
        cfg.controller.kind = c;
    }
    if a.no_rt {
        cfg.loop_.sched_fifo_priority = 0;
        cfg.loop_.lock_memory = false;
    }
    Ok((cfg, z))
}

fn real_main(cli: Cli) -> Result<()> {
    match cli.command {
        Some(Cmd::WalkingReport(w)) => {
            walking_report(&load(cli.config.as_deref(), &RunArgs::default())?.0, &w)
        }
        Some(Cmd::FallReport(f)) => {
            fall_report(&load(cli.config.as_deref(), &RunArgs::default())?.0, &f)
        }
        Some(Cmd::Bench(b)) => {
            let (cfg, z) = load(cli.config.as_deref(), &b.run)?;
            bench_all(cfg, z, &b, cli.config.as_deref())
        }
        Some(Cmd::Run(a)) => {
            let (cfg, z) = load(cli.config.as_deref(), &a)?;
            serve(cfg, z, a.duration_s, None)
        }
        None => {
            let (cfg, z) = load(cli.config.as_deref(), &cli.run)?;
            serve(cfg, z, cli.run.duration_s, None)
        }
    }
}

fn walking_report(cfg: &Config, w: &WalkingArgs) -> Result<()> {
    let two = walking::run(
        cfg,
        bws_config::ControllerKind::TwoDof,
        w.support,
        w.seconds,
    )?;
    let pid = walking::run(cfg, bws_config::ControllerKind::Pid, w.support, w.seconds)?;
    if w.json {
        let f = |x: &walking::WalkingFigures| {
            serde_json::json!({
                "setpoint_n": x.setpoint_n,
                "rms_error_pct": x.rms_error_pct,
                "peak_error_pct": x.peak_error_pct,
                "standing_rms_error_pct": x.standing_rms_error_pct,
                "max_command_v": x.max_command_v,
                "saturated_samples": x.saturated_samples,
            })
        };
        println!(
            "{}",
            serde_json::to_string_pretty(
                &serde_json::json!({ "twodof": f(&two), "pid": f(&pid) })
            )?
        );
    } else {
        println!(
            "walking at {:.0} % of {} kg ({:.1} N), cadence {} steps/s, amplitude {} m, {} s at \
             {} Hz",
            w.support * 100.0,
            cfg.patient.mass_kg,
            two.setpoint_n,
            cfg.patient.cadence_steps_per_s,
            cfg.patient.amplitude_m,
            w.seconds,
            cfg.loop_.rate_hz
        );
        println!(
            "{:<10}{:>14}{:>14}{:>16}{:>14}",
            "", "RMS error %", "peak error %", "standing RMS %", "max |u| V"
        );
        for (n, x) in [("2-DOF", &two), ("PID", &pid)] {
            println!(
                "{n:<10}{:>14.3}{:>14.3}{:>16.3}{:>14.3}",
                x.rms_error_pct, x.peak_error_pct, x.standing_rms_error_pct, x.max_command_v
            );
        }
        println!(
            "reference commercial system: 2.2 % RMS, 7.2 % peak; aim: below 1 % RMS and 3 % peak"
        );
    }
    Ok(())
}

fn fall_json(f: &fall::FallFigures) -> serde_json::Value {
    serde_json::json!({
        "support_n": f.support_n, "weight_n": f.weight_n, "detected_s": f.detected_s,
        "drop_at_detection_m": f.drop_at_detection_m, "max_drop_m": f.max_drop_m,
        "peak_force_n": f.peak_force_n, "peak_over_bw": f.peak_over_bw(),
        "final_drop_m": f.final_drop_m, "final_force_n": f.final_force_n,
        "other_faults": bws_messages::flags::names(f.other_faults),
        "final_state": f.final_state, "lowered_after_s": f.lowered_after_s,
        "lowering_peak_force_n": f.lowering_peak_force_n,
    })
}

fn fall_report(cfg: &Config, a: &FallArgs) -> Result<()> {
    if !(a.walk_minutes > 0.0 && a.walk_minutes.is_finite()) {
        bail!("--walk-minutes = {} must be > 0", a.walk_minutes);
    }
    let r = fall::report(cfg, a.walk_minutes * 60.0)?;
    let p = fall::physics(cfg, 0.3);
    if a.json {
        let falls: Vec<_> = r
            .falls
            .iter()
            .map(|(sf, off, on)| {
                serde_json::json!({
                    "support_fraction": sf,
                    "without_arrest": fall_json(off),
                    "with_arrest": fall_json(on),
                })
            })
            .collect();
        let tradeoff: Vec<_> = r
            .tradeoff
            .iter()
            .map(|(share, f)| {
                serde_json::json!({"catch_payout_share": share, "figures": fall_json(f)})
            })
            .collect();
        let walks: Vec<_> = r
            .walks
            .iter()
            .map(|(c, amp, f)| {
                serde_json::json!({
                    "cadence_steps_per_s": c,
                    "amplitude_m": amp,
                    "minutes": a.walk_minutes,
                    "false_arrest": f.detected_s.is_some(),
                    "figures": fall_json(f),
                })
            })
            .collect();
        let j = serde_json::json!({
            "falls": falls,
            "tradeoff": tradeoff,
            "stumble": fall_json(&r.stumble),
            "sit_and_stand": fall_json(&r.sit),
            "walks": walks,
            "lowered": fall_json(&r.lowered),
            "physics_at_30_pct": {"stretch_m": p.stretch_m, "travel_m": p.travel_m,
                "spring_max_n": p.spring_max_n, "end_stop_sag_m": p.end_stop_sag_m,
                "step_peak_n": p.step_peak_n},
        });
        println!("{}", serde_json::to_string_pretty(&j)?);
        return Ok(());
    }
    let w = cfg.patient.weight_n();
    println!(
        "falls of a {} kg patient ({w:.0} N), legs giving way over {} s, at {} Hz; true force \
         and height",
        cfg.patient.mass_kg, cfg.patient.fall_time_s, cfg.loop_.rate_hz
    );
    let det = |f: &fall::FallFigures| match (f.detected_s, f.drop_at_detection_m) {
        (Some(t), Some(d)) => format!("{:.0} ms, {:.1} cm", (t - 0.5) * 1000.0, d * 100.0),
        _ => "not detected".into(),
    };
    println!(
        "{:<8}{:<16}{:>22}{:>12}{:>18}{:>14}",
        "support", "", "detected after", "max drop", "peak force", "final drop"
    );
    for (sf, off, on) in &r.falls {
        for (name, f) in [("as before", off), ("arrest", on)] {
            println!(
                "{:<8}{:<16}{:>22}{:>9.1} cm{:>11.0} N {:.2} W{:>11.1} cm",
                format!("{:.0} %", sf * 100.0),
                name,
                det(f),
                f.max_drop_m * 100.0,
                f.peak_force_n,
                f.peak_over_bw(),
                f.final_drop_m * 100.0
            );
        }
    }
    println!(
        "catch trade-off at 30 % (fall.catch_payout_share: how much of the body's speed \
     the winch pays out while catching):"
    );
    for (share, f) in &r.tradeoff {
        println!(
            "  share {share:.1}: max drop {:.1} cm, peak {:.0} N = {:.2} × body weight",
            f.max_drop_m * 100.0,
            f.peak_force_n,
            f.peak_over_bw()
        );
    }
    println!(
        "why not 10 cm and 1.3 × body weight here: at 30 % the spring is stretched {:.3} m of \
         its {:.3} m travel ({:.0} N at the end), so {:.0} N of the weight lands on the end \
         stop ({:.0} N/m, {:.1} cm of sag); a held cable loaded that way peaks at {:.0} N = \
         {:.2} × body weight (undamped step load) even with no speed at contact, and the winch \
         (about 35 ms to change speed) cannot pay out fast enough on a stop that stiff to \
         soften it",
        p.stretch_m,
        p.travel_m,
        p.spring_max_n,
        w - p.spring_max_n,
        cfg.sea.end_stop_n_per_m,
        p.end_stop_sag_m * 100.0,
        p.step_peak_n,
        p.step_peak_n / w
    );
    println!(
        "stumble ({} s without leg force): {}; max drop {:.1} cm, peak {:.0} N",
        cfg.patient.stumble_time_s,
        det(&r.stumble),
        r.stumble.max_drop_m * 100.0,
        r.stumble.peak_force_n
    );
    println!(
        "sit down {} m over {} s and stand up: {}; other faults {:?}",
        cfg.patient.sit_depth_m,
        cfg.patient.sit_time_s,
        if r.sit.detected_s.is_some() {
            "FALSE ARREST"
        } else {
            "no arrest"
        },
        bws_messages::flags::names(r.sit.other_faults)
    );
    for (c, amp, f) in &r.walks {
        println!(
            "walking {} min at {c} steps/s, {amp} m: {}; other faults {:?}",
            a.walk_minutes,
            if f.detected_s.is_some() {
                "FALSE ARREST"
            } else {
                "no arrest"
            },
            bws_messages::flags::names(f.other_faults)
        );
    }
    let l = &r.lowered;
    println!(
        "lowering at 5 cm/s after the arrest: on the floor after {}, peak force while lowering \
         {:.0} N, final force {:.0} N",
        l.lowered_after_s
            .map(|t| format!("{t:.1} s"))
            .unwrap_or_else(|| "never".into()),
        l.lowering_peak_force_n,
        l.final_force_n
    );
    Ok(())
}

/// Runs the service. `probe` (bench) gets the session to attach a subscriber.
fn serve(
    cfg: Config,
    zenoh: bws_bus::ZenohConfig,
    duration_s: Option<f64>,
    probe: Option<tokio::sync::oneshot::Sender<Arc<Shared>>>,
) -> Result<()> {
    let cfg = Arc::new(cfg);
    // Under `bench` the report is the output (`--json`: JSON alone on stdout); the service's
    // lifecycle lines are for the processes that start it.
    let announce = probe.is_none();
    // mlockall is process-wide: ask before threads and buffers exist.
    let memory_locked = if cfg.loop_.lock_memory {
        Some(rt::lock_memory())
    } else {
        None
    };
    // With the loop pinned, every other thread of the process (tokio, Zenoh, the I/O sender,
    // the publisher) is kept off its CPU: they are created after this and inherit the mask.
    let mut refused_early = vec![];
    if let Some(c) = cfg.loop_.cpu_affinity {
        if let Err(e) = rt::avoid_cpu(c) {
            refused_early.push(e);
        }
    }
    let (hw, sim, link) = build::hardware(&cfg).context("opening the hardware")?;
    let hardware_name = hw.name();
    let engine =
        build::engine(&cfg, cfg.controller.kind, hw).context("designing the controller")?;
    let engine_kind = engine.kind();
    let shared = Arc::new(Shared::new(cfg.loop_.queue_capacity));
    if let Some(l) = &link {
        let _ = shared.io.set(l.clone());
    }

    bws_service::runtime(2)?.block_on(async move {
        let session = bws_bus::open(&zenoh).await?;
        let (done_tx, done_rx) = tokio::sync::oneshot::channel();
        let (ready_tx, ready_rx) = tokio::sync::oneshot::channel();
        // PM QoS: held (the file open) for as long as the loop runs.
        let (dma, dma_refused) = match cfg.loop_.cpu_dma_latency_us {
            Some(us) => match rt::request_cpu_dma_latency(us) {
                Ok(f) => (Some((f, us)), refused_early),
                Err(e) => (None, [refused_early, vec![e]].concat()),
            },
            None => (None, refused_early),
        };
        let req = RtRequest {
            fifo_priority: cfg.loop_.sched_fifo_priority,
            cpu: cfg.loop_.cpu_affinity,
            memory_locked,
            cpu_dma_latency_us: dma.as_ref().map(|(_, us)| *us),
            refused: dma_refused,
        };
        let server = tokio::spawn(bus::serve(
            session.clone(),
            cfg.clone(),
            shared.clone(),
            sim,
            done_rx,
            ready_tx,
        ));
        ready_rx
            .await
            .map_err(|_| anyhow!("the Zenoh side failed before it was ready"))?;
        // An I/O node is open once its first reading arrived (before the epoch).
        let io_side = match &link {
            Some(l) => Some(io_node::connect(&session, &cfg, l.clone()).await?),
            None => None,
        };
        let handle = runner::spawn(engine, shared.clone(), cfg.loop_.rate_hz, req)?;
        while !shared.running.load(Acquire) {
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
        let grant = shared.grant.get().cloned().unwrap_or_default();
        for r in &grant.refused {
            tracing::warn!("bws-control-loop: real-time request refused: {r}");
        }
        let ready = bws_messages::ServiceLine::new(
            bws_messages::Lifecycle::Ready,
            "control-loop",
            Some(&cfg.loop_.unit),
            serde_json::json!({
                "rate_hz": cfg.loop_.rate_hz, "listen": zenoh.listen,
                "controller": engine_kind.name(), "rt": grant, "hardware": hardware_name,
                "io_session": link.as_ref().map(|l| l.session),
                "state": runner::state_from_u8(shared.state.load(Acquire)),
            }),
        );
        // Signal handlers before the ready line: a SIGTERM right after it still holds the
        // cable and publishes the final sample.
        let mut signals = bws_service::Signals::install()?;
        if announce {
            bws_service::announce(&ready);
            let _ = std::io::stdout().flush();
        }
        if let Some(p) = probe {
            let _ = p.send(shared.clone());
        }
        let limit = async {
            match duration_s {
                Some(s) => tokio::time::sleep(Duration::from_secs_f64(s)).await,
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            sig = signals.recv() => tracing::info!("bws-control-loop: {sig}, holding and stopping"),
            _ = limit => {}
        }
        shared.stop.store(true, Release);
        tokio::task::spawn_blocking(move || handle.join())
            .await?
            .map_err(|_| anyhow!("the real-time thread panicked"))?;
        drop(dma);
        if let Some(side) = io_side {
            side.close();
        }
        let _ = done_tx.send(());
        server.await??;
        session.close().await.map_err(|e| anyhow!("{e}"))?;
        if announce {
            bws_service::announce(&bws_messages::ServiceLine::new(
                bws_messages::Lifecycle::Stopped,
                "control-loop",
                Some(&cfg.loop_.unit),
                serde_json::json!({
                    "periods": shared.periods.load(Acquire),
                    "dropped": shared.dropped.load(Acquire),
                    "overruns": shared.timing.overruns.load(Acquire),
                    "state": runner::state_from_u8(shared.state.load(Acquire)),
                }),
            ));
        }
        Ok::<_, anyhow::Error>(())
    })
}

/// `bws-sea-node` started for a benchmark, stopped (killed) when dropped.
struct BenchNode(std::process::Child);

impl Drop for BenchNode {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Starts `bws-sea-node` beside this binary on `listen` and waits for its ready line.
fn start_node(config: Option<&std::path::Path>, unit: &str, listen: &str) -> Result<BenchNode> {
    use std::io::BufRead;
    let exe = std::env::current_exe()?
        .parent()
        .map(|d| d.join("bws-sea-node"))
        .ok_or_else(|| anyhow!("this binary has no folder"))?;
    let mut cmd = std::process::Command::new(&exe);
    if let Some(c) = config {
        cmd.arg("--config").arg(c);
    }
    let mut child = cmd
        .args(["--unit", unit, "--listen", listen, "--log-level", "warn"])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .with_context(|| format!("starting {} (build every binary first)", exe.display()))?;
    let out = child.stdout.take().ok_or_else(|| anyhow!("no stdout"))?;
    let node = BenchNode(child);
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(out).lines().map_while(Result::ok) {
            if line.contains("\"event\":\"ready\"") {
                let _ = tx.send(());
            }
        }
    });
    rx.recv_timeout(Duration::from_secs(30))
        .map_err(|_| anyhow!("bws-sea-node was not ready within 30 s"))?;
    Ok(node)
}

/// The machine's own floor, measured in the same run: a bare loop on the same clock (absolute
/// `CLOCK_MONOTONIC` sleeps), at the same SCHED_FIFO priority, on the same CPU, under the same PM
/// QoS request, with nothing else in the period (cyclictest's measurement, without rt-tests),
/// for `seconds`; its wake-up lateness.
fn bare_loop(cfg: &Config, seconds: f64) -> Result<bws_control_loop::timing::Histogram> {
    let rate = cfg.loop_.rate_hz;
    let (prio, cpu) = (cfg.loop_.sched_fifo_priority, cfg.loop_.cpu_affinity);
    let dma = cfg
        .loop_
        .cpu_dma_latency_us
        .and_then(|us| rt::request_cpu_dma_latency(us).ok());
    let t = std::thread::Builder::new()
        .name("bws-bare-loop".into())
        .spawn(move || {
            let _ = rt::apply_to_current_thread(prio, cpu, None);
            rt::prefault_stack::<{ 256 * 1024 }>();
            let h = bws_control_loop::timing::Histogram::default();
            let period_ns = (1e9 / rate).round() as u64;
            let n = (seconds * rate).round() as u64;
            let mut deadline = rt::monotonic_ns() + period_ns;
            for _ in 0..n {
                rt::sleep_until(deadline);
                let wake = rt::monotonic_ns();
                h.record(wake.saturating_sub(deadline));
                deadline += period_ns;
                if deadline < wake {
                    deadline = wake + period_ns;
                }
            }
            h
        })?;
    let h = t.join().map_err(|_| anyhow!("the bare loop panicked"))?;
    drop(dma);
    Ok(h)
}

/// Hypervisor steal since `from` (`rt::steal_ns_per_cpu`), ms per CPU.
fn steal_since(from: &[u64]) -> Vec<f64> {
    rt::steal_ns_per_cpu()
        .iter()
        .zip(from)
        .map(|(a, b)| a.saturating_sub(*b) as f64 * 1e-6)
        .collect()
}

/// Service figures over the bare loop's (NaN where the bare loop's is 0).
#[derive(Debug, Clone, Copy, serde::Serialize)]
struct Ratios {
    p50: f64,
    p99: f64,
    p999: f64,
    max: f64,
    late_per_s: f64,
}

impl Ratios {
    fn of(w: &bws_control_loop::timing::Wakeups, base: &bws_control_loop::timing::Wakeups) -> Self {
        let ratio = |x: f64, base: f64| if base > 0.0 { x / base } else { f64::NAN };
        Ratios {
            p50: ratio(w.p50_us, base.p50_us),
            p99: ratio(w.p99_us, base.p99_us),
            p999: ratio(w.p999_us, base.p999_us),
            max: ratio(w.max_us, base.max_us),
            late_per_s: ratio(w.late_per_s, base.late_per_s),
        }
    }

    /// Each figure's median over `rounds` (NaNs left out; NaN if none is left).
    fn median(rounds: &[Ratios]) -> Self {
        let m = |f: fn(&Ratios) -> f64| {
            let mut v: Vec<f64> = rounds.iter().map(f).filter(|x| !x.is_nan()).collect();
            v.sort_by(f64::total_cmp);
            match v.len() {
                0 => f64::NAN,
                n if n % 2 == 1 => v[n / 2],
                n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
            }
        };
        Ratios {
            p50: m(|r| r.p50),
            p99: m(|r| r.p99),
            p999: m(|r| r.p999),
            max: m(|r| r.max),
            late_per_s: m(|r| r.late_per_s),
        }
    }

    /// Issue 15's goal on this machine: ≤ 1.2× at p50 and p99, ≤ 1.5× late periods/s.
    fn meets_goal(&self) -> bool {
        self.p50 <= 1.2 && self.p99 <= 1.2 && self.late_per_s <= 1.5
    }
}

/// Steal per CPU as "a / b" ms.
fn per_cpu_ms(ms: &[f64]) -> String {
    ms.iter()
        .map(|m| format!("{m:.0}"))
        .collect::<Vec<_>>()
        .join(" / ")
}

/// One hardware kind's runs in `bench`: its pooled lateness, each round's figures, the last
/// round's report.
struct KindRuns {
    kind: bws_config::HardwareKind,
    pooled: bws_control_loop::timing::Histogram,
    rounds: Vec<serde_json::Value>,
    ratios: Vec<Ratios>,
    last: serde_json::Value,
}

/// `bench`: `--rounds` rounds, each a bare loop then the service on each hardware kind, for
/// `--seconds / --rounds` each. The host's noise (steal, other tenants) comes and goes over
/// seconds; interleaved, the bare loop and the service see the same host, where one long bare
/// run followed by one long service run compared two different minutes (ratios of 0.7× and 13×
/// in two runs of one build, with 60 and 730 ms of steal). Reported: the pooled figures of all
/// rounds and their ratios, and the median over rounds of each round's ratios.
fn bench_all(
    cfg: Config,
    zcfg: bws_bus::ZenohConfig,
    b: &BenchArgs,
    config: Option<&std::path::Path>,
) -> Result<()> {
    use bws_config::HardwareKind;
    use bws_control_loop::timing::Histogram;
    if !(b.rounds >= 1 && b.seconds / b.rounds as f64 >= 1.0) {
        bail!(
            "--rounds {}: must be at least 1, with rounds of at least 1 s (--seconds {})",
            b.rounds,
            b.seconds
        );
    }
    let block = b.seconds / b.rounds as f64;
    let period_us = (1e6 / cfg.loop_.rate_hz).round() as u64;
    let kinds = match b.hardware {
        Some(BenchHardware::Simulated) => vec![HardwareKind::Simulated],
        Some(BenchHardware::IoNode) => vec![HardwareKind::IoNode],
        Some(BenchHardware::Both) => vec![HardwareKind::Simulated, HardwareKind::IoNode],
        None => vec![cfg.hardware.kind],
    };
    let bare = Histogram::default();
    let mut runs: Vec<KindRuns> = kinds
        .iter()
        .map(|&kind| KindRuns {
            kind,
            pooled: Histogram::default(),
            rounds: Vec::new(),
            ratios: Vec::new(),
            last: serde_json::Value::Null,
        })
        .collect();
    for r in 0..b.rounds {
        let steal0 = rt::steal_ns_per_cpu();
        let h = bare_loop(&cfg, block)?;
        let bare_steal = steal_since(&steal0);
        let bw = h.wakeups(block, period_us);
        bare.add(&h);
        if !b.json {
            println!(
                "round {}/{}: bare loop (the machine's floor, same clock, priority, CPU and PM \
                 QoS, {block} s): wake-up late p50 {:.0} µs, p99 {:.0} µs, p99.9 {:.0} µs, max \
                 {:.0} µs, {:.2} late periods/s; steal {} ms per CPU",
                r + 1,
                b.rounds,
                bw.p50_us,
                bw.p99_us,
                bw.p999_us,
                bw.max_us,
                bw.late_per_s,
                per_cpu_ms(&bare_steal)
            );
        }
        for k in runs.iter_mut() {
            let mut c = cfg.clone();
            let mut z = zcfg.clone();
            c.hardware.kind = k.kind;
            let _node = match k.kind {
                HardwareKind::IoNode => {
                    let ep = c.zenoh.io_node_listen.clone();
                    if !z.connect.contains(&ep) {
                        z.connect.push(ep.clone());
                    }
                    Some(start_node(config, &c.loop_.unit, &ep)?)
                }
                HardwareKind::Simulated => None,
            };
            let (v, h) = bench(c, z, b, block)?;
            k.pooled.add(&h);
            let w = h.wakeups(block, period_us);
            let rr = Ratios::of(&w, &bw);
            if !b.json {
                println!(
                    "round {}/{}: {} vs this round's bare loop: p50 {:.2}×, p99 {:.2}×, late \
                     periods/s {:.2} vs {:.2}",
                    r + 1,
                    b.rounds,
                    k.kind.name(),
                    rr.p50,
                    rr.p99,
                    w.late_per_s,
                    bw.late_per_s
                );
            }
            k.rounds.push(serde_json::json!({
                "bare_loop": bw,
                "bare_steal_ms_per_cpu": bare_steal,
                "service": {
                    "wakeups": w,
                    "vs_bare_loop": rr,
                    "steal_ms_per_cpu": v["hypervisor_steal_ms_per_cpu"],
                },
            }));
            k.ratios.push(rr);
            k.last = v;
        }
    }
    let seconds = block * b.rounds as f64;
    let baseline = bare.wakeups(seconds, period_us);
    if !b.json {
        println!(
            "\nall {} rounds ({seconds} s of each): bare loop wake-up late p50 {:.0} µs, p99 {:.0} µs, \
             p99.9 {:.0} µs, max {:.0} µs, {:.2} late periods/s",
            b.rounds,
            baseline.p50_us,
            baseline.p99_us,
            baseline.p999_us,
            baseline.max_us,
            baseline.late_per_s
        );
    }
    let met = |yes: bool| if yes { "met" } else { "not met" };
    let mut results = Vec::new();
    for k in runs {
        let w = k.pooled.wakeups(seconds, period_us);
        let r = Ratios::of(&w, &baseline);
        let med = Ratios::median(&k.ratios);
        if !b.json {
            println!(
                "{}: wake-up late p50 {:.0} µs, p99 {:.0} µs, p99.9 {:.0} µs, max {:.0} µs, {:.2} \
                 late periods/s\n  vs the bare loop, pooled: p50 {:.2}×, p99 {:.2}×, p99.9 {:.2}×, \
                 max {:.2}×, late periods/s {:.2}×\n  median of the rounds' ratios: p50 {:.2}×, \
                 p99 {:.2}×, late periods/s {:.2}×\n  goal (≤ 1.2× p50 and p99, ≤ 1.5× late \
                 periods/s): pooled {}, median {}",
                k.kind.name(),
                w.p50_us,
                w.p99_us,
                w.p999_us,
                w.max_us,
                w.late_per_s,
                r.p50,
                r.p99,
                r.p999,
                r.max,
                r.late_per_s,
                med.p50,
                med.p99,
                med.late_per_s,
                met(r.meets_goal()),
                met(med.meets_goal()),
            );
        }
        let mut v = k.last;
        v["rounds"] = serde_json::json!(b.rounds);
        v["round_seconds"] = serde_json::json!(block);
        v["wakeups_all_rounds"] = serde_json::to_value(w)?;
        v["vs_bare_loop"] = serde_json::to_value(r)?;
        v["vs_bare_loop_median_of_rounds"] = serde_json::to_value(med)?;
        v["goal_met"] =
            serde_json::json!({"pooled": r.meets_goal(), "median_of_rounds": med.meets_goal()});
        v["bare_loop"] = serde_json::to_value(baseline)?;
        v["per_round"] = serde_json::Value::Array(k.rounds);
        results.push(v);
    }
    let f = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    if results.len() == 2 {
        let (a, n) = (&results[0], &results[1]);
        if b.json {
            println!(
                "{}",
                serde_json::to_string_pretty(&serde_json::json!({
                    "simulated": a, "io_node": n,
                }))?
            );
        } else {
            println!("\nside by side (the last round, {block} s each)");
            println!(
                "{:<28}{:>14}{:>14}{:>10}",
                "", "in-process", "io node", "ratio"
            );
            for k in [
                "lateness_p50_us",
                "lateness_p99_us",
                "period_error_p99_us",
                "step_cpu_mean_ns",
                "process_cpu_share_of_one_core",
            ] {
                println!(
                    "{k:<28}{:>14.2}{:>14.2}{:>10.2}",
                    f(a, k),
                    f(n, k),
                    f(n, k) / f(a, k)
                );
            }
            let io = &n["io"];
            println!(
                "io node: reading age p50 {} µs p99 {} µs max {} µs; round trip (reading out → \
                 command in, the node's clock) p50 {} µs p99 {} µs max {} µs, jitter {} µs; \
                 {} readings, {} missed",
                io["reading_age_p50_us"],
                io["reading_age_p99_us"],
                io["reading_age_max_us"],
                io["round_trip_p50_us"],
                io["round_trip_p99_us"],
                io["round_trip_max_us"],
                io["round_trip_jitter_us"],
                io["readings"],
                io["missed"]
            );
        }
    } else if let Some(v) = results.first() {
        if b.json {
            println!("{}", serde_json::to_string_pretty(v)?);
        }
    }
    Ok(())
}

/// The late periods of a run by cause, the worst of the latest, and the hypervisor's steal.
fn print_late(late: &bws_messages::LateStats, steal_ms: &[f64]) {
    let causes: Vec<String> = bws_messages::LateCause::ALL
        .iter()
        .map(|&c| format!("{} {}", c.name(), late.count(c)))
        .filter(|s| !s.ends_with(" 0"))
        .collect();
    println!(
        "late periods (≥ 1 period): {}{}; loop thread: {} minor / {} major page faults, {} \
         times preempted",
        late.events,
        if causes.is_empty() {
            String::new()
        } else {
            format!(" ({})", causes.join(", "))
        },
        late.minor_faults,
        late.major_faults,
        late.involuntary_switches
    );
    let mut worst = late.recent.clone();
    worst.sort_by(|a, b| b.lateness_us.total_cmp(&a.lateness_us));
    for e in worst.iter().take(5) {
        println!(
            "  at {:.3} s: {:.0} µs late, {} (step before {:.0} µs, {} faults, {} preempted, \
             publisher {})",
            e.t_s,
            e.lateness_us,
            e.cause.name(),
            e.prev_step_us,
            e.minor_faults + e.major_faults,
            e.involuntary_switches,
            if e.publishing { "busy" } else { "idle" }
        );
    }
    if !steal_ms.is_empty() {
        println!(
            "hypervisor steal during the run: {} ms per CPU (time the machine's CPUs did not run)",
            per_cpu_ms(steal_ms)
        );
    }
}

/// One benchmark run; prints its text report unless `--json`, returns the figures.
fn bench(
    cfg: Config,
    zcfg: bws_bus::ZenohConfig,
    b: &BenchArgs,
    seconds: f64,
) -> Result<(serde_json::Value, bws_control_loop::timing::Histogram)> {
    let hardware = cfg.hardware.kind;
    let unit = cfg.loop_.unit.clone();
    let rate = cfg.loop_.rate_hz;
    let (tx, rx) = tokio::sync::oneshot::channel();
    let listen = zcfg.listen.clone();
    // The subscriber's threads, like the service's, off a pinned loop's CPU.
    if let Some(c) = cfg.loop_.cpu_affinity {
        if let Err(e) = rt::avoid_cpu(c) {
            tracing::warn!("bws-control-loop bench: {e}");
        }
    }
    let service = std::thread::spawn(move || serve(cfg, zcfg, Some(seconds), Some(tx)));
    // A subscriber in its own session, connected over loopback TCP like a viewer would be.
    // Zenoh needs the multi-thread scheduler; one worker is enough for the subscriber.
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    let (received, shared) = rt.block_on(async move {
        let shared = rx.await.map_err(|_| anyhow!("service failed to start"))?;
        let sub_cfg = bws_bus::ZenohConfig {
            mode: "peer".into(),
            listen: vec![],
            connect: listen,
            multicast_scouting: false,
            identity: None,
        };
        let session = bws_bus::open(&sub_cfg).await?;
        let count = Arc::new(std::sync::atomic::AtomicU64::new(0));
        let c = count.clone();
        let _sub = session
            .declare_subscriber(bws_messages::keys::samples(&unit))
            .callback(move |s| {
                if let Ok(batch) =
                    bws_messages::decode::<bws_messages::SampleBatch>(&s.payload().to_bytes())
                {
                    c.fetch_add(batch.samples.len() as u64, Relaxed);
                }
            })
            .await
            .map_err(|e| anyhow!("{e}"))?;
        let cpu0 = rt::process_cpu_ns();
        let steal0 = rt::steal_ns_per_cpu();
        let t0 = std::time::Instant::now();
        let mut rss_max = 0;
        while !shared.stop.load(Acquire) {
            rss_max = rss_max.max(rt::rss_bytes());
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
        let cpu = (rt::process_cpu_ns() - cpu0) as f64 / t0.elapsed().as_nanos() as f64;
        let steal = steal_since(&steal0);
        tokio::time::sleep(Duration::from_millis(300)).await;
        Ok::<_, anyhow::Error>(((count.load(Relaxed), cpu, rss_max, steal), shared))
    })?;
    service
        .join()
        .map_err(|_| anyhow!("service thread panicked"))??;
    let (received, cpu_share, rss, steal_ms) = received;
    let cfg2 = bws_config::default_config()?;
    let mut st = bus::stats(&shared, &cfg2);
    st.rate_hz = rate;
    let wakeups = shared
        .timing
        .lateness
        .wakeups(seconds, (1e6 / rate).round() as u64);
    let lateness = bws_control_loop::timing::Histogram::default();
    lateness.add(&shared.timing.lateness);
    let out = serde_json::json!({
        "rate_hz": rate,
        "seconds": seconds,
        "periods": st.periods,
        "period_error_p50_us": st.period_error_p50_us,
        "period_error_p99_us": st.period_error_p99_us,
        "period_error_max_us": st.period_error_max_us,
        "lateness_p50_us": st.lateness_p50_us,
        "lateness_p99_us": st.lateness_p99_us,
        "lateness_max_us": st.lateness_max_us,
        "overruns": st.overruns,
        "dropped_samples": st.dropped_samples,
        "samples_received_by_subscriber": received,
        "step_cpu_mean_ns": st.step_cpu_mean_ns,
        "step_cpu_max_ns": st.step_cpu_max_ns,
        "process_cpu_share_of_one_core": cpu_share,
        "rss_max_bytes": rss,
        "rt": st.rt,
        "hardware": hardware.name(),
        "io": st.io,
        "wakeups": wakeups,
        "late": st.late,
        "hypervisor_steal_ms_per_cpu": steal_ms,
    });
    if !b.json {
        println!(
            "{} periods at {rate} Hz in {} s ({})",
            st.periods,
            seconds,
            hardware.name()
        );
        println!(
            "period error  p50 {:.1} µs  p99 {:.1} µs  max {:.1} µs",
            st.period_error_p50_us, st.period_error_p99_us, st.period_error_max_us
        );
        println!(
            "wake-up late  p50 {:.1} µs  p99 {:.1} µs  max {:.1} µs",
            st.lateness_p50_us, st.lateness_p99_us, st.lateness_max_us
        );
        println!(
            "overruns {}  dropped {}  received by the subscriber {received}",
            st.overruns, st.dropped_samples
        );
        println!(
            "step CPU mean {:.0} ns max {:.0} ns; process CPU {:.1} % of one core; RSS max \
             {:.1} MiB",
            st.step_cpu_mean_ns,
            st.step_cpu_max_ns,
            100.0 * cpu_share,
            rss as f64 / (1024.0 * 1024.0)
        );
        println!("real-time grant: {}", serde_json::to_string(&st.rt)?);
        print_late(&st.late, &steal_ms);
        if let Some(io) = &st.io {
            println!("io link: {}", serde_json::to_string(io)?);
        }
    }
    Ok((out, lateness))
}
