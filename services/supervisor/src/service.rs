//! `bws-supervisor`: the supervisor service binary, the wiring of
//! [`crate::actor::Actor`] to Zenoh.
//!
//! The actor sits behind a mutex, locked for one call at a time and never across an `await`.
//! The command queryable executes each command in Zenoh's callback and publishes the setpoint
//! it causes from there at once (no task hop between a therapist's command and what the patient
//! feels); the service's task, woken, performs the rest of what it left. That task also feeds
//! the actor telemetry (queued by the subscribers, served first) and ticks it at
//! `supervisor.tick_hz`, and this file performs the outputs it leaves: the setpoint and the
//! heartbeat (the only writer of those keys), loop commands, status, events (also written to
//! the audit file) and replies, in the order the actor left them. Every publishing
//! error is logged with what it was for; a lost e-stop is repeated by the actor until the loop
//! shows it. Prints the `ready` line once subscribed and with its signal handlers installed;
//! SIGINT/SIGTERM stop it (the loop then holds the last setpoint and flags the supervisor as
//! lost) and print `stopped`.

use crate::actor::{busy_reply, Actor, Output, Telemetry, ESTOP_REPEAT_S};
use crate::api::{self, SessionCommand};
use crate::audit::AuditLog;
use anyhow::{anyhow, Context, Result};
use bws_messages::{decode, encode, keys, ControllerReply};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use tokio::sync::{mpsc, oneshot};

/// The service's command line: the common service flags and its own.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// `--config` and logging.
    #[command(flatten)]
    pub service: bws_service::ServiceArgs,
    /// The Zenoh flags (`--unit`, `--listen`, `--connect`, ...).
    #[command(flatten)]
    pub common: bws_bus::CommonArgs,
    /// Audit file (overrides supervisor.audit_path; "" for none).
    #[arg(long)]
    pub audit: Option<String>,
}

/// A reply channel back to the queryable's task.
type Reply = oneshot::Sender<Vec<u8>>;

enum Msg {
    /// The loop answered a forwarded controller change.
    ControllerDone {
        raw: String,
        client: Option<String>,
        answer: Result<ControllerReply, String>,
        reply: Reply,
    },
}

/// Outputs waiting to be performed beyond which a new command is answered `busy` without being
/// executed (an emergency stop never is): a command flood cannot grow the backlog of replies,
/// audit records and status messages without bound.
const MAX_PENDING_OUTPUTS: usize = 1024;

/// The actor, shared by the command callback and the service's task; locked for the length of
/// one call, never across an `await`.
type SharedActor = Arc<Mutex<Actor<Reply>>>;

fn lock(a: &SharedActor) -> std::sync::MutexGuard<'_, Actor<Reply>> {
    a.lock().unwrap_or_else(|e| e.into_inner())
}

/// The audit record of the supervisor's start or stop (`kind` "start" or "stop").
fn lifecycle_event(kind: &str, message: String) -> bws_messages::AuditEvent {
    bws_messages::AuditEvent {
        version: bws_messages::PROTOCOL_VERSION,
        time_unix_s: crate::actor::now_unix(),
        kind: kind.into(),
        client: None,
        command: None,
        accepted: None,
        reason: None,
        message,
        from: bws_messages::SessionState::Idle,
        to: bws_messages::SessionState::Idle,
    }
}

/// A session epoch: distinct for every supervisor start (clock and process id), never 0.
fn draw_epoch() -> u64 {
    let nanos = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0);
    (nanos ^ (u64::from(std::process::id()) << 40)).max(1)
}

/// Runs the service until a signal: the ready line once it is up, the stopped line at the end.
pub fn run(cli: Args) -> Result<()> {
    let (mut cfg, z) = bws_service::configure(
        cli.service.config.as_deref(),
        &cli.common,
        bws_config::Service::Supervisor,
    )?;
    if let Some(a) = &cli.audit {
        cfg.supervisor.audit_path = if a.is_empty() { None } else { Some(a.clone()) };
    }
    let audit = AuditLog::open(
        cfg.supervisor
            .audit_path
            .as_deref()
            .map(std::path::Path::new),
    )
    .with_context(|| format!("opening the audit file {:?}", cfg.supervisor.audit_path))?;
    bws_service::runtime(2)?.block_on(serve(cfg, z, audit))
}

/// The publishers the actor's outputs go to.
struct Wires {
    session: zenoh::Session,
    unit: String,
    setpoint: Arc<zenoh::pubsub::Publisher<'static>>,
    heartbeat: zenoh::pubsub::Publisher<'static>,
    status: zenoh::pubsub::Publisher<'static>,
    events: zenoh::pubsub::Publisher<'static>,
    audit: AuditLog,
    tx: mpsc::Sender<Msg>,
}

impl Wires {
    /// A one-shot command to the loop: control priority, never dropped for congestion.
    async fn loop_command(&self, key: String, payload: Vec<u8>) -> Result<(), zenoh::Error> {
        self.session
            .put(key, payload)
            .priority(bws_bus::CONTROL_PRIORITY)
            .congestion_control(bws_bus::COMMAND_CONGESTION)
            .express(true)
            .await
    }

    /// Performs the actor's outputs in order; a failed publish is logged with what it was.
    async fn perform(&mut self, outputs: Vec<Output<Reply>>) {
        for o in outputs {
            let (what, r) = match o {
                Output::Setpoint(m) => ("setpoint", self.setpoint.put(encode(&m)).await),
                Output::Heartbeat(m) => ("heartbeat", self.heartbeat.put(encode(&m)).await),
                Output::EStop(m) => (
                    "emergency stop (repeated until the loop shows it)",
                    self.loop_command(keys::loop_estop(&self.unit), encode(&m))
                        .await,
                ),
                Output::Reset(m) => (
                    "reset",
                    self.loop_command(keys::loop_reset(&self.unit), encode(&m))
                        .await,
                ),
                Output::Lower(m) => (
                    "lower",
                    self.loop_command(keys::loop_lower(&self.unit), encode(&m))
                        .await,
                ),
                // Stamped with this session's clock: the router's store keeps the newest, and
                // a station ages a stored status (and measures its own lag) from it.
                Output::Status(m) => (
                    "status",
                    self.status
                        .put(encode(&*m))
                        .timestamp(self.session.new_timestamp())
                        .await,
                ),
                Output::Event(ev) => {
                    self.audit.write(&ev);
                    ("event", self.events.put(encode(&*ev)).await)
                }
                Output::Reply(reply, bytes) => {
                    // The queryable's task is gone only if the client's query timed out.
                    let _ = reply.send(bytes);
                    continue;
                }
                Output::ForwardController {
                    request,
                    raw,
                    client,
                    reply,
                } => {
                    let (s, tx, key) = (
                        self.session.clone(),
                        self.tx.clone(),
                        keys::controller(&self.unit),
                    );
                    tokio::spawn(async move {
                        let answer = forward_controller(&s, &key, &request).await;
                        let done = Msg::ControllerDone {
                            raw,
                            client,
                            answer,
                            reply,
                        };
                        if tx.send(done).await.is_err() {
                            tracing::warn!(
                                "bws-supervisor: stopping: a controller change's answer is lost"
                            );
                        }
                    });
                    continue;
                }
                Output::Warn(w) => {
                    tracing::warn!("bws-supervisor: {w}");
                    continue;
                }
            };
            if let Err(e) = r {
                tracing::warn!("bws-supervisor: {what} publish failed: {e}");
            }
        }
    }
}

async fn serve(cfg: bws_config::Config, z: bws_bus::ZenohConfig, audit: AuditLog) -> Result<()> {
    let unit = cfg.loop_.unit.clone();
    let session = bws_bus::open(&z).await?;
    // Telemetry has its own queue, served first: a flood of commands must never starve the
    // monitors (a dropped batch would look like a silent loop). Commands are executed in
    // Zenoh's callback itself (below), emergency stops included.
    let (tx, mut rx) = mpsc::channel::<Msg>(256);
    let (tel_tx, mut tel_rx) = mpsc::channel::<Telemetry>(4096);

    // A full telemetry queue (the actor stalled for 40 s of batches) drops and says so: the
    // monitors then see a silent loop and fault, which is the safe reading.
    let lost = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let queue = |t: &mpsc::Sender<Telemetry>, lost: &std::sync::atomic::AtomicU64, m| {
        if t.try_send(m).is_err() {
            let n = lost.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            if n == 1 || n % 1000 == 0 {
                tracing::warn!("bws-supervisor: telemetry queue full: {n} messages dropped");
            }
        }
    };
    let (t, l) = (tel_tx.clone(), lost.clone());
    let _samples = bws_bus::subscribe(&session, keys::samples(&unit), move |m| {
        if let Ok(b) = m {
            queue(&t, &l, Telemetry::Batch(b));
        }
    })
    .await?;
    let (t, l) = (tel_tx.clone(), lost.clone());
    let _stats = bws_bus::subscribe(&session, keys::stats(&unit), move |m| {
        if let Ok(st) = m {
            queue(&t, &l, Telemetry::Stats(Box::new(st)));
        }
    })
    .await?;
    let qkey = keys::command(&unit);
    let handle = tokio::runtime::Handle::current();
    let scfg = cfg.supervisor.clone();
    let epoch = draw_epoch();
    let actor: SharedActor = Arc::new(Mutex::new(Actor::<Reply>::new(
        scfg.clone(),
        &unit,
        // No patient until a therapist enters one: `[patient]` is the simulated world's.
        None,
        epoch,
    )));
    let publisher = |key: String, control: bool| {
        let s = session.clone();
        async move {
            let p = s.declare_publisher(key);
            let p = if control {
                p.priority(bws_bus::CONTROL_PRIORITY).express(true)
            } else {
                p
            };
            p.await.map_err(|e| anyhow!("{e}"))
        }
    };
    let setpoint = Arc::new(publisher(keys::setpoint(&unit), true).await?);
    // Every setpoint is published the moment the actor computes it, from whichever thread
    // holds the actor (a command's callback, or the task's tick): in sequence order.
    let sp = setpoint.clone();
    lock(&actor).publish_setpoints(Box::new(move |m| {
        use zenoh::Wait;
        // `Drop` congestion: this never waits.
        if let Err(e) = sp.put(encode(m)).wait() {
            tracing::warn!("bws-supervisor: setpoint publish failed: {e}");
        }
    }));
    let clock = Instant::now();
    let now = move || clock.elapsed().as_secs_f64();
    // The service's task performs what a command left (reply, audit, status) when woken.
    let wake = Arc::new(tokio::sync::Notify::new());
    // A command is executed in Zenoh's callback, under the actor's lock, and the setpoint it
    // causes is published from there at once: no task hop between the command and what the
    // patient feels. The reply and the rest follow from the service's task, in order.
    let (a, w) = (actor.clone(), wake.clone());
    let _queryable = session
        .declare_queryable(keys::command(&unit))
        .callback(move |q| {
            let raw = q
                .payload()
                .map(|p| p.to_bytes().to_vec())
                .unwrap_or_default();
            let (rtx, rrx) = oneshot::channel::<Vec<u8>>();
            let parsed = api::parse(&raw);
            let is_estop = parsed
                .as_ref()
                .is_ok_and(|r| r.command == SessionCommand::EStop);
            let busy = {
                let mut actor = lock(&a);
                if !is_estop && actor.outputs.len() >= MAX_PENDING_OUTPUTS {
                    // Refused, not executed: the backlog is full.
                    Some(busy_reply(actor.supervisor().status()))
                } else {
                    actor.handle_command(&raw, parsed, rtx, now());
                    None
                }
            };
            w.notify_one();
            let key = qkey.clone();
            handle.spawn(async move {
                let bytes = match busy {
                    Some(b) => b,
                    None => match tokio::time::timeout(Duration::from_secs(5), rrx).await {
                        Ok(Ok(b)) => b,
                        _ => return,
                    },
                };
                // Not batched; priority and congestion are the query's (the client's: control).
                if let Err(e) = q.reply(key, bytes).express(true).await {
                    tracing::warn!("bws-supervisor: reply failed: {e}");
                }
            });
        })
        .await
        .map_err(|e| anyhow!("{e}"))?;
    let mut wires = Wires {
        session: session.clone(),
        unit: unit.clone(),
        setpoint,
        heartbeat: publisher(keys::heartbeat(&unit), true).await?,
        status: publisher(keys::status(&unit), false).await?,
        events: publisher(keys::events(&unit), false).await?,
        audit,
        tx: tx.clone(),
    };
    // The audit says when this supervisor began and ended: a session's record across a restart
    // reads as two lives, not as a transition nobody made.
    wires.audit.write(&lifecycle_event(
        "start",
        format!(
            "supervisor started (epoch {epoch}, process {})",
            std::process::id()
        ),
    ));

    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / scfg.tick_hz));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut estop_repeat = tokio::time::interval(Duration::from_secs_f64(ESTOP_REPEAT_S));
    estop_repeat.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut signals = bws_service::Signals::install()?;

    bws_service::announce(&bws_messages::ServiceLine::new(
        bws_messages::Lifecycle::Ready,
        "supervisor",
        Some(&unit),
        serde_json::json!({"listen": z.listen, "audit": scfg.audit_path, "epoch": epoch}),
    ));

    loop {
        let estop_pending = lock(&actor).estop_pending();
        tokio::select! {
            biased;
            sig = signals.recv() => {
                tracing::info!("bws-supervisor: {sig}");
                break;
            }
            // What commands left, e-stops first among them (they were executed already).
            _ = wake.notified() => {}
            Some(m) = tel_rx.recv() => lock(&actor).handle_telemetry(m, now()),
            _ = estop_repeat.tick(), if estop_pending => lock(&actor).estop_repeat(now()),
            _ = tick.tick() => lock(&actor).tick(now()),
            m = rx.recv() => match m {
                None => break,
                Some(Msg::ControllerDone { raw, client, answer, reply }) => {
                    lock(&actor).controller_done(raw, client, answer, reply, now());
                }
            },
        }
        // Whatever the turn served, the heartbeat goes out when it is due.
        let outputs = {
            let mut a = lock(&actor);
            a.heartbeat(now());
            std::mem::take(&mut a.outputs)
        };
        wires.perform(outputs).await;
    }
    let outputs = {
        let mut a = lock(&actor);
        a.shutdown(now());
        std::mem::take(&mut a.outputs)
    };
    wires.perform(outputs).await;
    let held = lock(&actor).supervisor().setpoint_n();
    let state = lock(&actor).supervisor().state();
    wires.audit.write(&bws_messages::AuditEvent {
        from: state,
        to: state,
        ..lifecycle_event(
            "stop",
            format!("supervisor stopped; the control loop holds the last setpoint ({held:.1} N)"),
        )
    });
    tracing::info!(
        "bws-supervisor: stopping; the control loop holds the last setpoint ({held:.1} N)"
    );
    session.close().await.map_err(|e| anyhow!("{e}"))?;
    bws_service::announce(&bws_messages::ServiceLine::new(
        bws_messages::Lifecycle::Stopped,
        "supervisor",
        Some(&unit),
        serde_json::json!({"setpoint_n": held}),
    ));
    Ok(())
}

async fn forward_controller(
    session: &zenoh::Session,
    key: &str,
    req: &bws_messages::ControllerRequest,
) -> Result<ControllerReply, String> {
    let replies = session
        .get(key)
        .payload(encode(req))
        .timeout(Duration::from_secs(3))
        .await
        .map_err(|e| e.to_string())?;
    match tokio::time::timeout(Duration::from_secs(4), replies.recv_async()).await {
        Ok(Ok(r)) => match r.result() {
            Ok(s) => decode::<ControllerReply>(&s.payload().to_bytes()),
            Err(e) => Err(format!(
                "loop replied with an error: {:?}",
                e.payload().try_to_string()
            )),
        },
        _ => Err("the control loop did not answer the controller change".into()),
    }
}
