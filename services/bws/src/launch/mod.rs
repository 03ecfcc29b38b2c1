//! `bws up`: the control loop, the supervisor and the viewer as separate processes on the
//! configured (loopback by default) endpoints, with the simulated SEA; first a `bws router`
//! when `zenoh.launch_router` is set (client mode, security).
//!
//! Each child is started in turn and waited for until it prints its `{"event":"ready"}` line
//! (never a fixed sleep); a child that fails to start or dies later is reported with its exit
//! status and last error lines, and the others are stopped safely. Stopping order: the patient
//! is unloaded first if a session runs (Ctrl-C again skips that), then the supervisor (the loop
//! holds), the loop (holds, then 0 V and a final sample), the viewer, so the recording ends with
//! the loop's final sample, and last the router that carried all of it.

mod proc;

pub use proc::Proc;

use crate::client::Client;
use anyhow::{anyhow, bail, Context, Result};
use bws_bus::Topology;
use bws_messages::SessionState;
use clap::Args;
use serde_json::Value;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Options of `bws up` (and `bws demo`).
#[derive(Debug, Clone, Args)]
pub struct UpArgs {
    /// Unit name for every service (overrides loop.unit).
    #[arg(long)]
    pub unit: Option<String>,
    /// Recording file (default: <viewer.recordings_dir>/<unit>-<UTC time>.rrd).
    #[arg(long)]
    pub save: Option<PathBuf>,
    /// Folder for recordings (overrides viewer.recordings_dir).
    #[arg(long)]
    pub recordings_dir: Option<PathBuf>,
    /// Also stream live to a Rerun viewer at this URL.
    #[arg(long)]
    pub live: Option<String>,
    /// Where the binaries are, how long each may take, what is echoed.
    #[command(flatten)]
    pub start: StartArgs,
}

/// How services are started (`bws up`, `demo`, `soak`, `fleet up`).
#[derive(Debug, Clone, clap::Args)]
pub struct StartArgs {
    /// Where the service binaries are (default: beside this `bws`, or $BWS_BIN_DIR).
    #[arg(long)]
    pub bin_dir: Option<PathBuf>,
    /// Seconds to wait for each service to become ready.
    #[arg(long, default_value_t = 60.0)]
    pub ready_timeout_s: f64,
    /// Do not echo the services' log lines.
    #[arg(long)]
    pub quiet: bool,
}

/// The three services.
pub struct Stack {
    /// control-loop, supervisor, viewer: in start order.
    pub procs: Vec<Proc>,
    /// Unit name.
    pub unit: String,
    stopped: bool,
    /// How each was started (name, executable, arguments), for [`Stack::respawn`].
    specs: Vec<(&'static str, PathBuf, Vec<String>)>,
    timeout: Duration,
    quiet: bool,
}

/// Where the service binaries are: `--bin-dir`, `$BWS_BIN_DIR`, or beside this `bws`.
pub fn bin_dir(a: &StartArgs) -> Result<PathBuf> {
    if let Some(d) = &a.bin_dir {
        return Ok(d.clone());
    }
    if let Some(d) = std::env::var_os("BWS_BIN_DIR") {
        return Ok(PathBuf::from(d));
    }
    let exe = std::env::current_exe().context("locating the bws executable")?;
    exe.parent()
        .map(std::path::Path::to_path_buf)
        .ok_or_else(|| anyhow!("the bws executable has no folder"))
}

impl Stack {
    /// Starts the services one after the other, each waited for; on a failure the ones
    /// already started are stopped and the error names the failing one.
    pub fn start(
        config: Option<&std::path::Path>,
        unit: &str,
        a: &UpArgs,
        with_router: bool,
        io_node: bool,
    ) -> Result<Stack> {
        let start = &a.start;
        if !(start.ready_timeout_s > 0.0 && start.ready_timeout_s.is_finite()) {
            bail!("--ready-timeout-s {}: must be > 0", start.ready_timeout_s);
        }
        let dir = bin_dir(start)?;
        let mut common: Vec<String> = vec!["--unit".into(), unit.to_string()];
        if let Some(c) = config {
            common.extend(["--config".into(), c.display().to_string()]);
        }
        let mut viewer = common.clone();
        if let Some(s) = &a.save {
            viewer.extend(["--save".into(), s.display().to_string()]);
        }
        if let Some(d) = &a.recordings_dir {
            viewer.extend(["--recordings-dir".into(), d.display().to_string()]);
        }
        if let Some(l) = &a.live {
            viewer.extend(["--live".into(), l.clone()]);
        }
        let mut router: Vec<String> = config
            .map(|c| vec!["--config".into(), c.display().to_string()])
            .unwrap_or_default();
        router.push("router".into());
        let mut plan: Vec<(&'static str, &str, Vec<String>)> = vec![
            ("control-loop", "bws-control-loop", common.clone()),
            ("supervisor", "bws-supervisor", common.clone()),
            ("viewer", "bws-viewer", viewer),
        ];
        // The I/O node before the loop: the loop opens its hardware by hearing the node.
        if io_node {
            plan.insert(0, ("sea-node", "bws-sea-node", common.clone()));
        }
        if with_router {
            plan.insert(0, ("router", "bws", router));
        }
        let timeout = Duration::from_secs_f64(start.ready_timeout_s);
        let mut stack = Stack {
            procs: Vec::new(),
            unit: unit.to_string(),
            stopped: false,
            specs: Vec::new(),
            timeout,
            quiet: start.quiet,
        };
        for (name, bin, args) in plan {
            let exe = dir.join(bin);
            if !exe.exists() {
                stack.stop();
                bail!(
                    "{} not found: build every binary first (cargo build --release --bins), or \
                     point --bin-dir / BWS_BIN_DIR at them",
                    exe.display()
                );
            }
            match Proc::start(name, &exe, &args, timeout, start.quiet) {
                Ok(p) => {
                    stack.procs.push(p);
                    stack.specs.push((name, exe, args));
                }
                Err(e) => {
                    let stops = stack.stop();
                    bail!("{name} failed to start: {e:#}\n(stopped the others: {stops})");
                }
            }
        }
        Ok(stack)
    }

    /// The first service that has exited, with its report.
    pub fn failed(&mut self) -> Option<String> {
        self.procs.iter_mut().find_map(Proc::failed)
    }

    /// Kills the service named `name` (SIGKILL: a crash, no goodbye) and reaps it.
    pub fn kill(&mut self, name: &str) {
        if let Some(p) = self.procs.iter_mut().find(|p| p.name == name) {
            p.kill();
        }
    }

    /// Starts the service named `name` again as it was first started (after [`Stack::kill`]
    /// or its death), waiting for its ready line.
    pub fn respawn(&mut self, name: &str) -> Result<()> {
        let (n, exe, args) = self
            .specs
            .iter()
            .find(|s| s.0 == name)
            .cloned()
            .ok_or_else(|| anyhow!("no service {name} in this stack"))?;
        let p = Proc::start(n, &exe, &args, self.timeout, self.quiet)
            .with_context(|| format!("restarting {name}"))?;
        if let Some(old) = self.procs.iter_mut().find(|p| p.name == name) {
            *old = p;
        }
        Ok(())
    }

    /// The service named `name`.
    pub fn get(&self, name: &str) -> Option<&Proc> {
        self.procs.iter().find(|p| p.name == name)
    }

    /// Where the viewer writes (from its ready line).
    pub fn recording(&self) -> Option<String> {
        self.get("viewer")
            .and_then(|p| p.ready["recording"].as_str().map(str::to_string))
    }

    /// Stops supervisor, loop, viewer, then the I/O node (it holds the patient until the loop
    /// has stopped) and the router (each SIGTERM, SIGKILL after a grace); returns a one-line
    /// account.
    pub fn stop(&mut self) -> String {
        if self.stopped {
            return "already stopped".into();
        }
        self.stopped = true;
        let mut report = Vec::new();
        for name in ["supervisor", "control-loop", "viewer", "sea-node", "router"] {
            if let Some(p) = self.procs.iter_mut().find(|p| p.name == name) {
                let grace = if name == "viewer" {
                    // The loop's final batch is on the wire when it exits; let it arrive. The
                    // viewer then flushes the recording and closes its session (through the
                    // router in client mode): on a loaded machine that can take more than the
                    // others' 10 s, and killing it would lose the closing report.
                    std::thread::sleep(Duration::from_millis(300));
                    Duration::from_secs(30)
                } else {
                    Duration::from_secs(10)
                };
                report.push(format!("{name} {}", p.stop(grace)));
            }
        }
        if report.is_empty() {
            "nothing was running".into()
        } else {
            report.join(", ")
        }
    }
}

impl Drop for Stack {
    fn drop(&mut self) {
        self.stop();
    }
}

/// The viewer's closing report (`{"event":"stopped",...}`), once it has exited.
pub fn viewer_report(stack: &Stack) -> Option<Value> {
    stack
        .get("viewer")?
        .events()
        .into_iter()
        .find(|e| e["event"] == "stopped")
}

/// Starts the stack for `bws up`/`bws demo`, prints where things are, and connects a client.
pub async fn bring_up(
    cfg: &bws_config::Config,
    config: Option<PathBuf>,
    a: &UpArgs,
    client_name: &str,
) -> Result<(Stack, Client)> {
    let unit = a.unit.clone().unwrap_or_else(|| cfg.loop_.unit.clone());
    // Started right here, on the thread that runs `block_on` (the main thread), not on a
    // blocking-pool thread: PR_SET_PDEATHSIG fires when the *thread* that forked the child
    // exits, and pool threads retire after 10 s idle (found by the demo test).
    let stack = Stack::start(
        config.as_deref(),
        &unit,
        a,
        cfg.zenoh.launch_router,
        cfg.hardware.kind == bws_config::HardwareKind::IoNode,
    )?;
    let zc = cfg.zenoh.client();
    let z = &cfg.zenoh;
    let recording = stack.recording().unwrap_or_else(|| "(none)".into());
    bws_service::announce(&bws_messages::ServiceLine::new(
        bws_messages::Lifecycle::Ready,
        "bws-up",
        Some(&unit),
        serde_json::json!({"recording": recording, "mode": z.mode, "connect": zc.connect,
            "pids": stack.procs.iter().map(|p| (p.name.to_string(), p.ready["pid"].clone()))
                .collect::<serde_json::Map<_, _>>()}),
    ));
    let hardware = match cfg.hardware.kind {
        bws_config::HardwareKind::Simulated => "the simulated SEA in the loop's process",
        bws_config::HardwareKind::IoNode => "the I/O node bws-sea-node",
    };
    eprintln!("bws up: unit {unit}, {hardware}, all services ready");
    if z.mode == "client" {
        let sec = &z.security;
        eprintln!(
            "  through the Zenoh router(s) {} · TLS {} · logins {} · access control {}",
            z.routers.join(", "),
            if sec.tls { "on" } else { "off" },
            if sec.auth { "on" } else { "off" },
            if sec.acl_file.is_some() { "on" } else { "off" }
        );
    } else {
        eprintln!(
            "  control loop {}  ·  supervisor {}  ·  viewer {}",
            z.control_loop_listen, z.supervisor_listen, z.viewer_listen
        );
    }
    eprintln!("  recording: {recording}");
    eprintln!(
        "  therapist client: bws ctl --unit {unit} status   (set 30%, start, watch, stop, estop \
         ...)"
    );
    eprintln!(
        "  any Zenoh client: connect to {} and query bws/{unit}/supervisor/command (docs/protocol.md: \
         Therapist commands)",
        if z.mode == "client" {
            z.routers.first().cloned().unwrap_or_default()
        } else {
            z.supervisor_listen.clone()
        }
    );
    let client = Client::connect(&zc, &unit, client_name, Duration::from_secs(5)).await?;
    Ok((stack, client))
}

/// Unloads a running session before the services stop (the patient is lowered to the
/// pretension, not dropped). A signal on `interrupt` (a second Ctrl-C) skips the wait.
pub async fn unload(
    client: &Client,
    max_wait: Duration,
    interrupt: &mut tokio::signal::unix::Signal,
) -> Result<()> {
    let st = client
        .send(bws_messages::command::Command::Status {})
        .await?
        .status;
    use SessionState::*;
    let done = |st: &bws_messages::Status| {
        !matches!(st.state, Pretensioning | Ramping | Supporting | Unloading)
    };
    if done(&st) {
        if matches!(st.state, Fault | EmergencyStop) {
            eprintln!(
                "bws: stopping in state {:?} while the loop holds {:.1} N: the loop holds, then \
                 stops the motor (the winch holds the cable)",
                st.state, st.setpoint_n
            );
        }
        return Ok(());
    }
    eprintln!(
        "bws: unloading the patient from {:.1} N to the pretension before stopping (Ctrl-C \
         again to skip)",
        st.setpoint_n
    );
    if st.state != Unloading {
        let r = client.send(bws_messages::command::Command::Stop {}).await?;
        if !r.accepted {
            eprintln!("bws: stop refused: {}", r.message);
            return Ok(());
        }
    }
    let deadline = Instant::now() + max_wait;
    loop {
        tokio::select! {
            _ = interrupt.recv() => {
                eprintln!("bws: not waiting for the unloading");
                return Ok(());
            }
            _ = tokio::time::sleep(Duration::from_millis(100)) => {}
        }
        let st = client
            .send(bws_messages::command::Command::Status {})
            .await?
            .status;
        if st.state == Idle {
            eprintln!("bws: unloaded ({:.1} N)", st.setpoint_n);
            return Ok(());
        }
        if done(&st) {
            eprintln!(
                "bws: unloading interrupted: supervisor in {:?} ({}) at {:.1} N",
                st.state,
                st.fault.as_deref().unwrap_or("no fault text"),
                st.setpoint_n
            );
            return Ok(());
        }
        if Instant::now() > deadline {
            eprintln!(
                "bws: still {:?} at {:.1} N after {:.0} s; stopping anyway",
                st.state,
                st.setpoint_n,
                max_wait.as_secs_f64()
            );
            return Ok(());
        }
    }
}

/// Runs `bws up` until Ctrl-C/SIGTERM or a service fails; returns the exit code.
pub async fn up(cfg: bws_config::Config, config: Option<PathBuf>, a: &UpArgs) -> Result<i32> {
    let (mut stack, client) = bring_up(&cfg, config, a, "bws-up").await?;
    eprintln!("  Ctrl-C unloads the patient and stops everything");
    // Signal streams made once: a `ctrl_c()` future made anew each turn of the loop misses a
    // signal that arrives between two turns (a test's SIGINT was lost that way under load).
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
    let mut int = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::interrupt())?;
    let mut poll = tokio::time::interval(Duration::from_millis(100));
    let failure = loop {
        tokio::select! {
            _ = int.recv() => break None,
            _ = term.recv() => break None,
            _ = poll.tick() => {
                if let Some(f) = stack.failed() {
                    break Some(f);
                }
            }
        }
    };
    if let Some(f) = &failure {
        eprintln!("bws up: {f}");
    } else {
        let wait = Duration::from_secs_f64(
            cfg.supervisor.max_support_n / cfg.supervisor.default_rate_n_per_s + 10.0,
        );
        if let Err(e) = unload(&client, wait, &mut int).await {
            eprintln!("bws up: could not unload: {e}");
        }
    }
    let _ = client.session().close().await;
    let report = tokio::task::spawn_blocking(move || {
        let r = stack.stop();
        (r, viewer_report(&stack))
    })
    .await
    .map_err(|e| anyhow!("{e}"))?;
    eprintln!("bws up: {}", report.0);
    if let Some(v) = report.1 {
        eprintln!(
            "bws up: recording {} holds {} samples ({} missing from the sequence)",
            v["recording"].as_str().unwrap_or("?"),
            v["samples"],
            v["missing"]
        );
    }
    Ok(if failure.is_some() { 1 } else { 0 })
}
