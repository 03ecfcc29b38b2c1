//! `bws-supervisor`: the supervisor service binary.
//!
//! One actor task owns the [`Supervisor`] state machine; Zenoh callbacks and the command
//! queryable send it messages. Every tick (`supervisor.tick_hz`) it advances the shaped
//! setpoint and publishes it to the control loop (the only writer of that key); it sends the
//! heartbeat at `supervisor.heartbeat_hz`, publishes status at 10 Hz and on every change, and
//! writes every command, transition and fault to the event stream and the audit file.
//! Prints `{"event":"ready",...}` on stdout when up; SIGINT/SIGTERM stop it (the loop then
//! holds the last setpoint and flags the supervisor as lost).
//!
//! Everything sent to the loop carries this supervisor's session epoch (drawn at start). An
//! emergency stop has a queue of its own ahead of other commands, is repeated to the loop every
//! 5 ms until a loop sample shows `ESTOP`, and is answered only then (or, after
//! `supervisor.estop_confirm_ms`, with `loop_unavailable` naming what was seen); it is never
//! answered from the reply cache, and a cached reply is returned only for the same command
//! under the same `request_id` (another command under a used id is refused).

use anyhow::{anyhow, Context, Result};
use bws_messages::{
    decode, encode, flags, keys, AuditEvent, CommandReply, ControllerReply, Heartbeat, LoopCommand,
    LoopStats, SampleBatch, SessionState, Setpoint, PROTOCOL_VERSION,
};
use bws_supervisor::api::{self, Command, Rejection};
use bws_supervisor::audit::AuditLog;
use bws_supervisor::machine::{Effect, Supervisor};
use clap::Parser;
use std::path::PathBuf;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use tokio::sync::{mpsc, oneshot};

#[derive(Debug, Parser)]
#[command(
    name = "bws-supervisor",
    version,
    about = "The bws supervisor: therapist commands, safety limits and the session state machine"
)]
struct Cli {
    /// Configuration file (default: $BWS_CONFIG, else the built-in config/default.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    #[command(flatten)]
    common: bws_bus::CommonArgs,
    /// Audit file (overrides supervisor.audit_path; "" for none).
    #[arg(long)]
    audit: Option<String>,
    #[command(flatten)]
    log: bws_service::LogArgs,
}

enum Msg {
    Command {
        raw: Vec<u8>,
        /// Parsed once, in the Zenoh callback (which needs it to queue an e-stop first).
        parsed: Result<api::Request, Rejection>,
        reply: oneshot::Sender<Vec<u8>>,
    },
    /// The loop answered a forwarded controller change.
    ControllerDone {
        raw: String,
        client: Option<String>,
        answer: Result<ControllerReply, String>,
        reply: oneshot::Sender<Vec<u8>>,
    },
}

/// Control-loop telemetry, on its own queue (served before commands).
enum Telemetry {
    Batch(SampleBatch),
    Stats(Box<LoopStats>),
}

/// What the reply cache says of a request.
enum Cached {
    /// Not seen: execute it.
    Miss,
    /// The same request again (a retransmission): the first answer, nothing executed twice.
    Hit(Vec<u8>),
    /// The id was used for a different command: rejected, nothing executed.
    Conflict,
}

/// The last replies by (client, request_id) with the command they answered, so a client that
/// lost a reply can ask again without the command running twice, and a reused id with another
/// command is refused instead of being answered with an old reply.
#[derive(Default)]
struct ReplyCache {
    entries: std::collections::VecDeque<(String, Command, Vec<u8>)>,
}

impl ReplyCache {
    /// Requests remembered.
    const CAPACITY: usize = 256;

    fn key(req: &api::Request) -> Option<String> {
        let id = req.request_id.as_ref()?;
        Some(format!("{}\u{0}{id}", req.client.as_deref().unwrap_or("")))
    }

    fn get(&self, key: &str, cmd: &Command) -> Cached {
        match self.entries.iter().find(|(k, _, _)| k == key) {
            None => Cached::Miss,
            Some((_, c, reply)) if c == cmd => Cached::Hit(reply.clone()),
            Some(_) => Cached::Conflict,
        }
    }

    fn put(&mut self, key: String, cmd: Command, reply: Vec<u8>) {
        if self.entries.len() == Self::CAPACITY {
            self.entries.pop_front();
        }
        self.entries.push_back((key, cmd, reply));
    }
}

/// An emergency stop waiting for the loop to show it.
struct PendingEstop {
    reply: oneshot::Sender<Vec<u8>>,
    raw: String,
    client: Option<String>,
    from: SessionState,
    since: Instant,
}

/// The repeat period of an unconfirmed emergency stop.
const ESTOP_REPEAT: Duration = Duration::from_millis(5);

fn now_unix() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// A session epoch: distinct for every supervisor start (clock and process id), never 0.
fn draw_epoch() -> u64 {
    let nanos = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0);
    (nanos ^ (u64::from(std::process::id()) << 40)).max(1)
}

fn main() {
    let cli = Cli::parse();
    if let Err(e) = bws_service::init_logging(&cli.log) {
        eprintln!("bws-supervisor: error: {e}");
        std::process::exit(2);
    }
    if let Err(e) = run(cli) {
        eprintln!("bws-supervisor: error: {e:#}");
        std::process::exit(2);
    }
}

fn run(cli: Cli) -> Result<()> {
    let mut cfg = bws_config::load(cli.config.as_deref()).context("loading the configuration")?;
    let z = cli
        .common
        .apply(&mut cfg, bws_config::Service::Supervisor)?;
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
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    rt.block_on(serve(cfg, z, audit))
}

/// The actor's outside world: the publishers it writes and the state of its conversations.
struct Shell {
    session: zenoh::Session,
    unit: String,
    setpoint_pub: zenoh::pubsub::Publisher<'static>,
    events_pub: zenoh::pubsub::Publisher<'static>,
    audit: AuditLog,
    epoch: u64,
    sp_seq: u64,
    last_tick_s: f64,
    clock: Instant,
    replies: ReplyCache,
    pending_estops: Vec<PendingEstop>,
    estop_deadline: Option<Instant>,
    estop_confirm: Duration,
    tx: mpsc::Sender<Msg>,
}

impl Shell {
    fn now(&self) -> f64 {
        self.clock.elapsed().as_secs_f64()
    }

    /// Advances the shaper and publishes the setpoint (nothing before the first sample).
    async fn publish_setpoint(&mut self, sup: &mut Supervisor) {
        if !sup.has_telemetry() {
            return;
        }
        let t = self.now();
        let sp = sup.tick(t, (t - self.last_tick_s).max(0.0));
        self.last_tick_s = t;
        self.sp_seq += 1;
        let msg = Setpoint {
            version: PROTOCOL_VERSION,
            epoch: self.epoch,
            seq: self.sp_seq,
            force_n: sp,
        };
        if let Err(e) = self.setpoint_pub.put(encode(&msg)).await {
            tracing::warn!("bws-supervisor: setpoint publish failed: {e}");
        }
    }

    async fn loop_command(&self, key: String, reason: &str) -> Result<(), String> {
        let msg = LoopCommand {
            version: PROTOCOL_VERSION,
            epoch: self.epoch,
            reason: reason.into(),
        };
        self.session
            .put(key, encode(&msg))
            .priority(bws_bus::CONTROL_PRIORITY)
            .express(true)
            .await
            .map_err(|e| e.to_string())
    }

    async fn send_estop(&self) {
        if let Err(e) = self
            .loop_command(keys::loop_estop(&self.unit), "therapist emergency stop")
            .await
        {
            tracing::warn!("bws-supervisor: emergency stop publish failed (repeating): {e}");
        }
    }

    async fn record(&mut self, ev: AuditEvent) {
        self.audit.write(&ev);
        if let Err(e) = self.events_pub.put(encode(&ev)).await {
            tracing::warn!("bws-supervisor: event publish failed: {e}");
        }
    }

    /// Handles one therapist command.
    async fn command(
        &mut self,
        sup: &mut Supervisor,
        raw: Vec<u8>,
        parsed: Result<api::Request, Rejection>,
        reply: oneshot::Sender<Vec<u8>>,
    ) {
        let from = sup.state();
        let raw_text: String =
            String::from_utf8_lossy(&raw[..raw.len().min(api::MAX_REQUEST_BYTES)]).into_owned();
        let retry_key = parsed.as_ref().ok().and_then(ReplyCache::key);
        let mut conflict = None;
        if let (Some(k), Ok(req)) = (&retry_key, &parsed) {
            // An emergency stop always runs: never an old answer for it.
            if req.command != Command::EStop {
                match self.replies.get(k, &req.command) {
                    Cached::Hit(cached) => {
                        let _ = reply.send(cached);
                        return;
                    }
                    Cached::Conflict => {
                        conflict = Some(api::reject(
                            "request_id_reused",
                            format!(
                                "request_id {:?} was already used by this client for another command; nothing was done: send it with a new request_id",
                                req.request_id.as_deref().unwrap_or("")
                            ),
                        ))
                    }
                    Cached::Miss => {}
                }
            }
        }
        let (client, cmd, result, effect) = match (parsed, conflict) {
            (Err(rej), _) => (None, None, Err(rej), Effect::None),
            (Ok(req), Some(rej)) => (req.client, None, Err(rej), Effect::None),
            (Ok(req), None) => {
                let (r, e) = sup.command(&req.command, self.now());
                (req.client, Some(req.command), r, e)
            }
        };
        match effect {
            Effect::EStop => {
                self.send_estop().await;
                let now = Instant::now();
                self.estop_deadline.get_or_insert(now + self.estop_confirm);
                self.pending_estops.push(PendingEstop {
                    reply,
                    raw: raw_text,
                    client,
                    from,
                    since: now,
                });
                return;
            }
            Effect::Reset => {
                if let Err(e) = self
                    .loop_command(keys::loop_reset(&self.unit), "therapist reset")
                    .await
                {
                    tracing::warn!("bws-supervisor: reset publish failed: {e}");
                }
            }
            Effect::Lower(rate) => {
                let msg = bws_messages::LowerCommand {
                    version: PROTOCOL_VERSION,
                    epoch: self.epoch,
                    rate_m_per_s: rate,
                };
                if let Err(e) = self
                    .session
                    .put(keys::loop_lower(&self.unit), encode(&msg))
                    .priority(bws_bus::CONTROL_PRIORITY)
                    .express(true)
                    .await
                {
                    tracing::warn!("bws-supervisor: lower publish failed: {e}");
                }
            }
            Effect::Controller(req) => {
                let (s2, t2, key) = (
                    self.session.clone(),
                    self.tx.clone(),
                    keys::controller(&self.unit),
                );
                tokio::spawn(async move {
                    let answer = forward_controller(&s2, &key, &req).await;
                    let _ = t2
                        .send(Msg::ControllerDone {
                            raw: raw_text,
                            client,
                            answer,
                            reply,
                        })
                        .await;
                });
                return;
            }
            Effect::None => {}
        }
        // The new setpoint goes out first: it is what the patient feels.
        if result.is_ok() {
            self.publish_setpoint(sup).await;
        }
        let out = reply_bytes(sup, &result);
        if let (Some(k), Some(c)) = (retry_key, cmd) {
            self.replies.put(k, c, out.clone());
        }
        let _ = reply.send(out);
        let ev = audit_event(&result, client, Some(raw_text), from, sup.state());
        self.record(ev).await;
    }

    /// Answers the pending emergency stops: confirmed by a loop sample, or not in time.
    async fn answer_estops(&mut self, sup: &Supervisor, confirmed: bool, last_flags: Option<u32>) {
        self.estop_deadline = None;
        for p in std::mem::take(&mut self.pending_estops) {
            let ms = p.since.elapsed().as_secs_f64() * 1000.0;
            let result: Result<String, Rejection> = if confirmed {
                Ok(format!(
                    "emergency stop: the control loop confirmed it after {ms:.0} ms: motor stopped (0 V), the winch holds the cable; reset to resume"
                ))
            } else {
                Err(api::reject(
                    "loop_unavailable",
                    format!(
                        "emergency stop sent for {ms:.0} ms (supervisor.estop_confirm_ms) but no control-loop sample showed it ({}): the supervisor is in emergency_stop with the setpoint frozen; check the unit and its loop",
                        match last_flags {
                            Some(f) => format!("last sample flags: [{}]", flags::names(f).join(", ")),
                            None => "no telemetry".into(),
                        }
                    ),
                ))
            };
            let _ = p.reply.send(reply_bytes(sup, &result));
            let ev = audit_event(&result, p.client, Some(p.raw), p.from, sup.state());
            self.record(ev).await;
        }
    }
}

async fn serve(cfg: bws_config::Config, z: bws_config::ZenohConfig, audit: AuditLog) -> Result<()> {
    let unit = cfg.loop_.unit.clone();
    let session = bws_bus::open(&z).await?;
    // Telemetry and commands have separate queues, and telemetry is served first: a flood of
    // commands must never starve the monitors (a dropped batch would look like a silent loop).
    // Emergency stops have a queue of their own, served before everything but signals.
    let (tx, mut rx) = mpsc::channel::<Msg>(256);
    let (estop_tx, mut estop_rx) = mpsc::channel::<Msg>(64);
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
    // Commands go straight from Zenoh's callback into the actor's queue (no task hop on the
    // way in: the setpoint they cause is what the patient feels); the reply is sent by a task.
    let t = tx.clone();
    let qkey = keys::command(&unit);
    let handle = tokio::runtime::Handle::current();
    let _queryable = session
        .declare_queryable(keys::command(&unit))
        .callback(move |q| {
            let raw = q
                .payload()
                .map(|p| p.to_bytes().to_vec())
                .unwrap_or_default();
            let (rtx, rrx) = oneshot::channel::<Vec<u8>>();
            let parsed = api::parse(&raw);
            let is_estop = parsed.as_ref().is_ok_and(|r| r.command == Command::EStop);
            let msg = Msg::Command {
                raw,
                parsed,
                reply: rtx,
            };
            let queued = if is_estop {
                // Never behind other commands; if even that queue is full, the ordinary one.
                match estop_tx.try_send(msg) {
                    Ok(()) => true,
                    Err(
                        mpsc::error::TrySendError::Full(m) | mpsc::error::TrySendError::Closed(m),
                    ) => t.try_send(m).is_ok(),
                }
            } else {
                t.try_send(msg).is_ok()
            };
            let key = qkey.clone();
            handle.spawn(async move {
                let bytes = if queued {
                    match tokio::time::timeout(Duration::from_secs(5), rrx).await {
                        Ok(Ok(b)) => b,
                        _ => return,
                    }
                } else {
                    busy_reply()
                };
                if let Err(e) = q.reply(key, bytes).await {
                    tracing::warn!("bws-supervisor: reply failed: {e}");
                }
            });
        })
        .await
        .map_err(|e| anyhow!("{e}"))?;
    let setpoint_pub = session
        .declare_publisher(keys::setpoint(&unit))
        .priority(bws_bus::CONTROL_PRIORITY)
        .express(true)
        .await
        .map_err(|e| anyhow!("{e}"))?;
    let heartbeat_pub = session
        .declare_publisher(keys::heartbeat(&unit))
        .priority(bws_bus::CONTROL_PRIORITY)
        .express(true)
        .await
        .map_err(|e| anyhow!("{e}"))?;
    let status_pub = session
        .declare_publisher(keys::status(&unit))
        .await
        .map_err(|e| anyhow!("{e}"))?;
    let events_pub = session
        .declare_publisher(keys::events(&unit))
        .await
        .map_err(|e| anyhow!("{e}"))?;

    let scfg = cfg.supervisor.clone();
    let mut sup = Supervisor::new(scfg.clone(), &unit, cfg.patient.mass_kg);
    let epoch = draw_epoch();
    sup.set_epoch(epoch);
    let tick_dt = 1.0 / scfg.tick_hz;
    let mut tick = tokio::time::interval(Duration::from_secs_f64(tick_dt));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let hb_every = Duration::from_secs_f64(1.0 / scfg.heartbeat_hz);
    let mut last_hb = Instant::now() - hb_every;
    let mut last_status = Instant::now();
    let mut hb_seq = 0u64;
    let mut shell = Shell {
        session: session.clone(),
        unit: unit.clone(),
        setpoint_pub,
        events_pub,
        audit,
        epoch,
        // Sequence numbers count within this supervisor's epoch (the loop restarts its
        // window when a new epoch takes over).
        sp_seq: 0,
        last_tick_s: 0.0,
        clock: Instant::now(),
        replies: ReplyCache::default(),
        pending_estops: Vec::new(),
        estop_deadline: None,
        estop_confirm: Duration::from_secs_f64(scfg.estop_confirm_s),
        tx: tx.clone(),
    };
    // Signal streams made once: a `ctrl_c()` future made anew each turn of the loop misses a
    // signal that arrives between two turns.
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
    let mut int = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::interrupt())?;
    let mut estop_repeat = tokio::time::interval(ESTOP_REPEAT);
    estop_repeat.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);

    bws_service::announce(&bws_messages::ServiceLine::new(
        bws_messages::Lifecycle::Ready,
        "supervisor",
        Some(&unit),
        serde_json::json!({"listen": z.listen, "audit": scfg.audit_path, "epoch": epoch}),
    ));

    let mut last_state = sup.state();
    let mut last_flags: Option<u32> = None;
    loop {
        let mut changed = false;
        let mut publish_now = false;
        let estop_pending = !shell.pending_estops.is_empty();
        tokio::select! {
            biased;
            _ = int.recv() => break,
            _ = term.recv() => break,
            m = estop_rx.recv() => {
                if let Some(Msg::Command { raw, parsed, reply }) = m {
                    shell.command(&mut sup, raw, parsed, reply).await;
                    changed = true;
                }
            }
            m = tel_rx.recv() => {
                let t = shell.now();
                match m {
                    Some(Telemetry::Batch(b)) => {
                        let mut stopped = false;
                        for s in &b.samples {
                            sup.on_sample(s, t);
                            stopped |= s.flags & flags::ESTOP != 0;
                            last_flags = Some(s.flags);
                        }
                        if stopped && !shell.pending_estops.is_empty() {
                            shell.answer_estops(&sup, true, last_flags).await;
                            changed = true;
                        }
                    }
                    Some(Telemetry::Stats(st)) => sup.on_stats(&st, t),
                    _ => {}
                }
            }
            _ = estop_repeat.tick(), if estop_pending => {
                if shell.estop_deadline.is_some_and(|d| Instant::now() >= d) {
                    shell.answer_estops(&sup, false, last_flags).await;
                    changed = true;
                } else {
                    shell.send_estop().await;
                }
            }
            _ = tick.tick() => { publish_now = true; }
            m = rx.recv() => {
                let Some(m) = m else { break };
                match m {
                    Msg::Command { raw, parsed, reply } => {
                        shell.command(&mut sup, raw, parsed, reply).await;
                        changed = true;
                    }
                    Msg::ControllerDone { raw, client, answer, reply } => {
                        let result: Result<String, Rejection> = match answer {
                            Ok(r) if r.accepted => Ok(r.message),
                            Ok(r) => Err(api::reject("loop_refused", format!("{} ({})", r.message, r.reason.unwrap_or_default()))),
                            Err(e) => Err(api::reject("loop_unavailable", e)),
                        };
                        let _ = reply.send(reply_bytes(&sup, &result));
                        let ev = audit_event(&result, client, Some(raw), sup.state(), sup.state());
                        shell.record(ev).await;
                    }
                }
            }
        }
        if publish_now {
            shell.publish_setpoint(&mut sup).await;
        }
        for tr in sup.drain_transitions() {
            let ev = AuditEvent {
                version: PROTOCOL_VERSION,
                time_unix_s: now_unix(),
                kind: if tr.fault {
                    "fault".into()
                } else {
                    "transition".into()
                },
                client: None,
                command: None,
                accepted: None,
                reason: None,
                message: tr.why.clone(),
                from: tr.from,
                to: tr.to,
            };
            if tr.fault {
                tracing::warn!("bws-supervisor: FAULT: {}", tr.why);
            }
            shell.record(ev).await;
            changed = true;
        }
        if last_hb.elapsed() >= hb_every {
            last_hb = Instant::now();
            hb_seq += 1;
            let hb = Heartbeat {
                version: PROTOCOL_VERSION,
                epoch,
                seq: hb_seq,
            };
            if let Err(e) = heartbeat_pub.put(encode(&hb)).await {
                tracing::warn!("bws-supervisor: heartbeat publish failed: {e}");
            }
        }
        if changed
            || sup.state() != last_state
            || last_status.elapsed() >= Duration::from_millis(100)
        {
            last_state = sup.state();
            last_status = Instant::now();
            if let Err(e) = status_pub.put(encode(&sup.status())).await {
                tracing::warn!("bws-supervisor: status publish failed: {e}");
            }
        }
    }
    if !shell.pending_estops.is_empty() {
        shell.answer_estops(&sup, false, last_flags).await;
    }
    tracing::info!(
        "bws-supervisor: stopping; the control loop holds the last setpoint ({:.1} N)",
        sup.setpoint_n()
    );
    session.close().await.map_err(|e| anyhow!("{e}"))?;
    Ok(())
}

/// Reply when the actor's queue is full: rejected, retry later (status unknown here).
fn busy_reply() -> Vec<u8> {
    serde_json::to_vec(&serde_json::json!({
        "version": PROTOCOL_VERSION, "accepted": false, "reason": "busy",
        "message": "the supervisor is overloaded; the command was not applied, retry", "status": null
    }))
    .unwrap_or_default()
}

fn reply_bytes(sup: &Supervisor, r: &Result<String, Rejection>) -> Vec<u8> {
    let (accepted, reason, message) = match r {
        Ok(m) => (true, None, m.clone()),
        Err(e) => (false, Some(e.reason.to_string()), e.message.clone()),
    };
    encode(&CommandReply {
        version: PROTOCOL_VERSION,
        accepted,
        reason,
        message,
        status: sup.status(),
    })
}

fn audit_event(
    r: &Result<String, Rejection>,
    client: Option<String>,
    raw: Option<String>,
    from: SessionState,
    to: SessionState,
) -> AuditEvent {
    let (accepted, reason, message) = match r {
        Ok(m) => (true, None, m.clone()),
        Err(e) => (false, Some(e.reason.to_string()), e.message.clone()),
    };
    AuditEvent {
        version: PROTOCOL_VERSION,
        time_unix_s: now_unix(),
        kind: "command".into(),
        client,
        command: raw,
        accepted: Some(accepted),
        reason,
        message,
        from,
        to,
    }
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
