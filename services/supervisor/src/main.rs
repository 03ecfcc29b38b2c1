//! `bws-supervisor`: the supervisor service binary.
//!
//! One actor task owns the [`Supervisor`] state machine; Zenoh callbacks and the command
//! queryable send it messages. Every tick (`supervisor.tick_hz`) it advances the shaped
//! setpoint and publishes it to the control loop (the only writer of that key); it sends the
//! heartbeat at `supervisor.heartbeat_hz`, publishes status at 10 Hz and on every change, and
//! writes every command, transition and fault to the event stream and the audit file.
//! Prints `{"event":"ready",...}` on stdout when up; SIGINT/SIGTERM stop it (the loop then
//! holds the last setpoint and flags the supervisor as lost).

use anyhow::{anyhow, Context, Result};
use bws_messages::{
    decode, encode, keys, AuditEvent, CommandReply, ControllerReply, Heartbeat, LoopCommand,
    LoopStats, SampleBatch, SessionState, Setpoint, PROTOCOL_VERSION,
};
use bws_supervisor::api::{self, Rejection};
use bws_supervisor::audit::AuditLog;
use bws_supervisor::machine::{Effect, Supervisor};
use clap::Parser;
use std::io::Write;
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
}

enum Msg {
    Command {
        raw: Vec<u8>,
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
    Stats(LoopStats),
}

/// The last replies by (client, request_id), so a client that lost a reply can ask again
/// without the command running twice.
#[derive(Default)]
struct ReplyCache {
    entries: std::collections::VecDeque<(String, Vec<u8>)>,
}

impl ReplyCache {
    /// Requests remembered.
    const CAPACITY: usize = 256;

    fn key(req: &api::Request) -> Option<String> {
        let id = req.request_id.as_ref()?;
        Some(format!("{}\u{0}{id}", req.client.as_deref().unwrap_or("")))
    }

    fn get(&self, key: &str) -> Option<Vec<u8>> {
        self.entries
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.clone())
    }

    fn put(&mut self, key: String, reply: Vec<u8>) {
        if self.entries.len() == Self::CAPACITY {
            self.entries.pop_front();
        }
        self.entries.push_back((key, reply));
    }
}

fn now_unix() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

fn main() {
    let cli = Cli::parse();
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

async fn serve(
    cfg: bws_config::Config,
    z: bws_config::ZenohConfig,
    mut audit: AuditLog,
) -> Result<()> {
    let unit = cfg.loop_.unit.clone();
    let session = bws_bus::open(&z).await?;
    // Telemetry and commands have separate queues, and telemetry is served first: a flood of
    // commands must never starve the monitors (a dropped batch would look like a silent loop).
    let (tx, mut rx) = mpsc::channel::<Msg>(256);
    let (tel_tx, mut tel_rx) = mpsc::channel::<Telemetry>(4096);

    let t = tel_tx.clone();
    let _samples = bws_bus::subscribe(&session, keys::samples(&unit), move |m| {
        if let Ok(b) = m {
            let _ = t.try_send(Telemetry::Batch(b));
        }
    })
    .await?;
    let t = tel_tx.clone();
    let _stats = bws_bus::subscribe(&session, keys::stats(&unit), move |m| {
        if let Ok(st) = m {
            let _ = t.try_send(Telemetry::Stats(st));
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
            let queued = t.try_send(Msg::Command { raw, reply: rtx }).is_ok();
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
                    eprintln!("bws-supervisor: reply failed: {e}");
                }
            });
        })
        .await
        .map_err(|e| anyhow!("{e}"))?;
    let setpoint_pub = session
        .declare_publisher(keys::setpoint(&unit))
        .await
        .map_err(|e| anyhow!("{e}"))?;
    let heartbeat_pub = session
        .declare_publisher(keys::heartbeat(&unit))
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
    let epoch = Instant::now();
    let now = || epoch.elapsed().as_secs_f64();
    let tick_dt = 1.0 / scfg.tick_hz;
    let mut tick = tokio::time::interval(Duration::from_secs_f64(tick_dt));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let hb_every = Duration::from_secs_f64(1.0 / scfg.heartbeat_hz);
    let mut last_hb = Instant::now() - hb_every;
    let mut last_status = Instant::now();
    let mut last_tick_s = now();
    // Sequence numbers start at the wall-clock time in microseconds: a restarted supervisor's
    // setpoints are newer than its predecessor's (which advanced at most tick_hz per second),
    // so the loop, which ignores anything not newer than the last, accepts them.
    let seed = (now_unix() * 1e6) as u64;
    let (mut sp_seq, mut hb_seq) = (seed, seed);
    // Signal streams made once: a `ctrl_c()` future made anew each turn of the loop misses a
    // signal that arrives between two turns.
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
    let mut int = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::interrupt())?;

    println!(
        "{}",
        serde_json::json!({"event": "ready", "service": "supervisor", "unit": unit, "listen": z.listen, "pid": std::process::id(),
            "audit": scfg.audit_path})
    );
    let _ = std::io::stdout().flush();

    let mut last_state = sup.state();
    let mut replies = ReplyCache::default();
    loop {
        let mut changed = false;
        let mut publish_now = false;
        tokio::select! {
            biased;
            _ = int.recv() => break,
            _ = term.recv() => break,
            m = tel_rx.recv() => {
                let t = now();
                match m {
                    Some(Telemetry::Batch(b)) => {
                        for s in &b.samples {
                            sup.on_sample(s, t);
                        }
                    }
                    Some(Telemetry::Stats(st)) => sup.on_stats(&st, t),
                    _ => {}
                }
            }
            _ = tick.tick() => { publish_now = true; }
            m = rx.recv() => {
                let Some(m) = m else { break };
                match m {
                    Msg::Command { raw, reply } => {
                        let from = sup.state();
                        let raw_text: String = String::from_utf8_lossy(&raw[..raw.len().min(api::MAX_REQUEST_BYTES)]).into_owned();
                        let parsed = api::parse(&raw);
                        let retry_key = parsed.as_ref().ok().and_then(ReplyCache::key);
                        if let Some(cached) = retry_key.as_ref().and_then(|k| replies.get(k)) {
                            // A retransmission: the first answer again, nothing executed twice.
                            let _ = reply.send(cached);
                            continue;
                        }
                        let (client, result, effect) = match parsed {
                            Err(rej) => (None, Err(rej), Effect::None),
                            Ok(req) => {
                                let (r, e) = sup.command(&req.command, now());
                                (req.client, r, e)
                            }
                        };
                        match effect {
                            Effect::EStop => {
                                let _ = session.put(keys::loop_estop(&unit), encode(&LoopCommand { version: PROTOCOL_VERSION, reason: "therapist emergency stop".into() })).await;
                            }
                            Effect::Reset => {
                                let _ = session.put(keys::loop_reset(&unit), encode(&LoopCommand { version: PROTOCOL_VERSION, reason: "therapist reset".into() })).await;
                            }
                            Effect::Controller(req) => {
                                let (s2, t2, key) = (session.clone(), tx.clone(), keys::controller(&unit));
                                tokio::spawn(async move {
                                    let answer = forward_controller(&s2, &key, &req).await;
                                    let _ = t2.send(Msg::ControllerDone { raw: raw_text, client, answer, reply }).await;
                                });
                                continue;
                            }
                            Effect::None => {}
                        }
                        // The new setpoint goes out first: it is what the patient feels.
                        if result.is_ok() && sup.has_telemetry() {
                            let t = now();
                            let sp = sup.tick(t, (t - last_tick_s).max(0.0));
                            last_tick_s = t;
                            sp_seq += 1;
                            let _ = setpoint_pub.put(encode(&Setpoint { version: PROTOCOL_VERSION, seq: sp_seq, force_n: sp })).await;
                        }
                        let out = reply_bytes(&sup, &result);
                        if let Some(k) = retry_key {
                            replies.put(k, out.clone());
                        }
                        let _ = reply.send(out);
                        let ev = audit_event(&result, client, Some(raw_text), from, sup.state());
                        audit.write(&ev);
                        let _ = events_pub.put(encode(&ev)).await;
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
                        audit.write(&ev);
                        let _ = events_pub.put(encode(&ev)).await;
                    }
                }
            }
        }
        if publish_now && sup.has_telemetry() {
            let t = now();
            let sp = sup.tick(t, (t - last_tick_s).max(0.0));
            last_tick_s = t;
            sp_seq += 1;
            if let Err(e) = setpoint_pub
                .put(encode(&Setpoint {
                    version: PROTOCOL_VERSION,
                    seq: sp_seq,
                    force_n: sp,
                }))
                .await
            {
                eprintln!("bws-supervisor: setpoint publish failed: {e}");
            }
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
                eprintln!("bws-supervisor: FAULT: {}", tr.why);
            }
            audit.write(&ev);
            let _ = events_pub.put(encode(&ev)).await;
            changed = true;
        }
        if last_hb.elapsed() >= hb_every {
            last_hb = Instant::now();
            hb_seq += 1;
            let _ = heartbeat_pub
                .put(encode(&Heartbeat {
                    version: PROTOCOL_VERSION,
                    seq: hb_seq,
                }))
                .await;
        }
        if changed
            || sup.state() != last_state
            || last_status.elapsed() >= Duration::from_millis(100)
        {
            last_state = sup.state();
            last_status = Instant::now();
            let _ = status_pub.put(encode(&sup.status())).await;
        }
    }
    eprintln!(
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
