//! The control-loop service itself: [`run`] opens the hardware, designs the controller,
//! starts the real-time thread ([`crate::runner`]) and the Zenoh side ([`crate::bus`]),
//! prints the ready line, and on a signal (or `--duration-s`) holds, stops and prints the
//! stopped line. [`load`] is the configuration with the service's command-line overrides.

use crate::runner::{self, RtRequest, Shared};
use crate::{assemble, bus, io_node};
use anyhow::{anyhow, bail, Context, Result};
use bws_config::Config;
use bws_hardware::rt;
use std::io::Write;
use std::sync::atomic::Ordering::*;
use std::sync::Arc;
use std::time::Duration;

/// The service's own flags (beside `--config` and logging).
#[derive(Debug, Clone, clap::Args, Default)]
pub struct RunArgs {
    /// The Zenoh flags (`--unit`, `--listen`, `--connect`, ...).
    #[command(flatten)]
    pub common: bws_bus::CommonArgs,
    /// Loop rate, Hz (overrides loop.rate_hz).
    #[arg(long)]
    pub rate_hz: Option<f64>,
    /// Controller: twodof or pid (overrides controller.kind).
    #[arg(long)]
    pub controller: Option<bws_messages::ControllerKind>,
    /// Ask for no real-time scheduling or memory locking (overrides loop.sched_fifo_priority,
    /// io.link_fifo_priority and loop.lock_memory).
    #[arg(long)]
    pub no_rt: bool,
    /// Stop by itself after this many seconds.
    #[arg(long)]
    pub duration_s: Option<f64>,
}

/// The configuration, with command-line overrides, and this process's Zenoh session settings.
pub fn load(path: Option<&std::path::Path>, a: &RunArgs) -> Result<(Config, bws_bus::ZenohConfig)> {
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
        cfg.io.link_fifo_priority = 0;
        cfg.loop_.lock_memory = false;
    }
    Ok((cfg, z))
}

/// Runs the service until a signal or `duration_s`. `probe` (bench) gets the shared state to
/// attach a subscriber; with a probe the lifecycle lines are not printed.
pub fn run(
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
    let assemble::Opened { hw, world, link } =
        assemble::hardware(&cfg).context("opening the hardware")?;
    let hardware_name = hw.name();
    let engine =
        assemble::engine(&cfg, cfg.controller.kind, hw).context("designing the controller")?;
    let engine_kind = engine.kind();
    let shared = Arc::new(Shared::new(cfg.loop_.queue_capacity));
    if let Some(l) = &link {
        let _ = shared.io.set(l.clone());
    }

    bws_service::runtime(2)?.block_on(async move {
        let session = bws_bus::open(&zenoh).await?;
        let _world_subs = assemble::subscribe_world(&session, &cfg, world).await?;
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
