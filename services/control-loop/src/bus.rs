//! The async side of the control-loop service: Zenoh publishers, subscribers and the
//! controller and history queryables, exchanging data with the real-time thread through
//! [`Shared`].
//!
//! The drain task takes samples from the lock-free queue every `drain_period_ms` and publishes
//! them in batches, keeping the last `loop.history_s` of them for `bws/<unit>/loop/history`
//! ([`crate::history`]); statistics go out about once a second. Malformed or wrong-version messages
//! are counted as ignored and logged, never applied.

use crate::engine::{ControllerKind, SwapRefusal};
use crate::runner::{state_from_u8, Inbound, Shared, Swap};
use anyhow::{anyhow, Result};
use bws_config::Config;
use bws_messages::{
    decode, encode, keys, ControllerReply, ControllerRequest, Heartbeat, LoopCommand, LoopStats,
    LowerCommand, SampleBatch, Setpoint, PROTOCOL_VERSION,
};
use std::sync::atomic::Ordering::*;
use std::sync::Arc;
use std::time::Duration;

/// Maps the request to validated parameters and a controller.
fn controller_from_request(
    cfg: &Config,
    r: &ControllerRequest,
) -> Result<(bws_control::DiscreteController, ControllerKind)> {
    let kind = r.kind;
    let w = cfg.controller.twodof.weights;
    let twodof = bws_config::TwoDofConfig {
        weights: bws_config::validate_weights(
            "controller",
            r.rho.unwrap_or(w.rho),
            r.lambda.unwrap_or(w.lambda),
            r.kappa.unwrap_or(w.kappa),
        )
        .map_err(|e| anyhow!("{e}"))?,
        anti_windup: cfg.controller.twodof.anti_windup,
    };
    let p = cfg.controller.pid;
    let pid = bws_config::validate_pid(
        "controller",
        r.kp.unwrap_or(p.kp),
        r.ki.unwrap_or(p.ki),
        r.kd.unwrap_or(p.kd),
        r.n_rad_s.unwrap_or(p.n_rad_s),
        p.tracking_time_s,
    )
    .map_err(|e| anyhow!("{e}"))?;
    Ok((crate::assemble::controller(cfg, kind, &twodof, &pid)?, kind))
}

fn reply(accepted: bool, reason: Option<&str>, message: String) -> Vec<u8> {
    encode(&ControllerReply {
        version: PROTOCOL_VERSION,
        accepted,
        reason: reason.map(String::from),
        message,
    })
}

/// Loop statistics now.
pub fn stats(shared: &Shared, cfg: &Config, recent: &mut crate::timing::WindowCursor) -> LoopStats {
    let t = &shared.timing;
    let late_recent = t.lateness.quantiles_since_us(recent, &[0.5, 0.99]);
    let held = crate::runner::unpack_patient(shared.patient_held.load(Relaxed));
    LoopStats {
        version: PROTOCOL_VERSION,
        unit: cfg.loop_.unit.clone(),
        t_s: shared.now_ns() as f64 * 1e-9,
        rate_hz: cfg.loop_.rate_hz,
        periods: shared.periods.load(Relaxed),
        startup_ms: shared.startup_ns.load(Relaxed) as f64 * 1e-6,
        period_mean_us: t.period_mean_us(),
        period_error_p50_us: t.period_error.quantile_us(0.5),
        period_error_p99_us: t.period_error.quantile_us(0.99),
        period_error_max_us: t.period_error.max_ns() as f64 / 1000.0,
        lateness_p50_us: t.lateness.quantile_us(0.5),
        lateness_p99_us: t.lateness.quantile_us(0.99),
        lateness_max_us: t.lateness.max_ns() as f64 / 1000.0,
        lateness_recent_p50_us: late_recent[0],
        lateness_recent_p99_us: late_recent[1],
        overruns: t.overruns.load(Relaxed),
        dropped_samples: shared.dropped.load(Relaxed),
        step_cpu_mean_ns: t.step_cpu.mean_ns(),
        step_cpu_max_ns: t.step_cpu.max_ns() as f64,
        setpoints_accepted: shared.setpoints_accepted.load(Relaxed),
        setpoints_ignored: shared.setpoints_ignored.load(Relaxed)
            + shared.setpoints_overflow.load(Relaxed),
        rt: shared.grant.get().cloned().unwrap_or_default(),
        flags: shared.flags.load(Relaxed),
        state: state_from_u8(shared.state.load(Relaxed)),
        controller: if shared.controller.load(Relaxed) == 1 {
            ControllerKind::Pid
        } else {
            ControllerKind::TwoDof
        },
        epoch: shared.epoch.load(Relaxed),
        foreign_messages: shared.foreign.load(Relaxed),
        patient_mass_kg: held.map(|p| p.mass_kg),
        fall_limit_m: held.map(|p| p.fall_limit_m),
        io: shared.io.get().map(|l| l.stats()),
        late: late_stats(shared),
        setpoint_path: bws_messages::SetpointPathStats {
            count: t.setpoint_queue_to_use.count(),
            queue_to_use_p50_us: t.setpoint_queue_to_use.quantile_us(0.5),
            queue_to_use_p99_us: t.setpoint_queue_to_use.quantile_us(0.99),
            queue_to_use_max_us: t.setpoint_queue_to_use.max_ns() as f64 / 1000.0,
        },
    }
}

/// The late periods so far: counts, and the latest events (each also logged once).
fn late_stats(shared: &Shared) -> bws_messages::LateStats {
    let t = &shared.timing;
    let mut recent = shared.recent_late.lock().unwrap_or_else(|e| e.into_inner());
    while let Some(e) = shared.late_events.pop() {
        tracing::debug!(
            "control-loop: period at {:.3} s started {:.0} µs late: {} (step before {:.0} µs, \
             {} minor/{} major faults, {} preempted, {} voluntary switches, publisher {})",
            e.t_s,
            e.lateness_us,
            e.cause.name(),
            e.prev_step_us,
            e.minor_faults,
            e.major_faults,
            e.involuntary_switches,
            e.voluntary_switches,
            if e.publishing { "busy" } else { "idle" }
        );
        if recent.len() == bws_messages::LateStats::RECENT {
            recent.pop_front();
        }
        recent.push_back(e);
    }
    bws_messages::LateStats {
        events: t.late_events.load(Relaxed),
        by_cause: std::array::from_fn(|i| t.late_by_cause[i].load(Relaxed)),
        minor_faults: t.minor_faults.load(Relaxed),
        major_faults: t.major_faults.load(Relaxed),
        involuntary_switches: t.involuntary_switches.load(Relaxed),
        recent: recent.iter().copied().collect(),
    }
}

/// Declares everything and runs until `shared.stop` is set and the loop thread has finished
/// (`loop_done` resolves), then publishes the remaining samples and final statistics.
pub async fn serve(
    session: zenoh::Session,
    cfg: Arc<Config>,
    shared: Arc<Shared>,
    mut loop_done: tokio::sync::oneshot::Receiver<()>,
    ready: tokio::sync::oneshot::Sender<()>,
) -> Result<()> {
    let unit = cfg.loop_.unit.clone();
    let samples_pub = session
        .declare_publisher(keys::samples(&unit))
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await
        .map_err(|e| anyhow!("{e}"))?;
    let stats_pub = session
        .declare_publisher(keys::stats(&unit))
        .await
        .map_err(|e| anyhow!("{e}"))?;

    let sh = shared.clone();
    let _sp_sub = bws_bus::subscribe(
        &session,
        keys::setpoint(&unit),
        move |m: Result<Setpoint, _>| match m {
            Ok(sp) => sh.deliver(Inbound::Setpoint(sp, bws_hardware::rt::monotonic_ns())),
            Err(e) => {
                sh.setpoints_overflow.fetch_add(1, Relaxed);
                tracing::warn!("control-loop: ignored setpoint: {e}");
            }
        },
    )
    .await?;
    let sh = shared.clone();
    let _hb_sub = bws_bus::subscribe(
        &session,
        keys::heartbeat(&unit),
        move |m: Result<Heartbeat, _>| {
            if let Ok(hb) = m {
                sh.heartbeat(hb.epoch, hb.patient);
            }
        },
    )
    .await?;
    let sh = shared.clone();
    let _lower_sub = bws_bus::subscribe(
        &session,
        keys::loop_lower(&unit),
        move |m: Result<LowerCommand, _>| match m {
            Ok(c) => {
                tracing::info!(
                    "control-loop: lower at {} m/s from epoch {}",
                    c.rate_m_per_s,
                    c.epoch
                );
                sh.deliver(Inbound::Lower(c.epoch, c.rate_m_per_s))
            }
            Err(e) => tracing::warn!("control-loop: ignored lower command: {e}"),
        },
    )
    .await?;
    let sh = shared.clone();
    let _reset_sub = bws_bus::subscribe(
        &session,
        keys::loop_reset(&unit),
        move |m: Result<LoopCommand, _>| match m {
            Ok(c) => {
                // Applied only if the epoch is the followed supervisor's (the thread checks).
                tracing::info!(
                    "control-loop: fault reset{} from epoch {} ({})",
                    if c.keep_fall { ", the fall held" } else { "" },
                    c.epoch,
                    c.reason
                );
                sh.deliver(if c.keep_fall {
                    Inbound::ResetKeepingFall(c.epoch)
                } else {
                    Inbound::Reset(c.epoch)
                })
            }
            Err(e) => tracing::warn!("control-loop: ignored reset: {e}"),
        },
    )
    .await?;
    let sh = shared.clone();
    let _estop_sub = bws_bus::subscribe(
        &session,
        keys::loop_estop(&unit),
        move |m: Result<LoopCommand, _>| {
            // An emergency stop is honoured even if its payload is malformed.
            let why = m.map(|c| c.reason).unwrap_or_else(|e| e);
            tracing::warn!("control-loop: EMERGENCY STOP ({why})");
            sh.estop.store(true, Release)
        },
    )
    .await?;
    let queryable = session
        .declare_queryable(keys::controller(&unit))
        .await
        .map_err(|e| anyhow!("{e}"))?;
    let (qcfg, qshared) = (cfg.clone(), shared.clone());
    let qkey = keys::controller(&unit);
    tokio::spawn(async move {
        let mut next_id = 1u64;
        while let Ok(q) = queryable.recv_async().await {
            let body = q
                .payload()
                .map(|p| p.to_bytes().to_vec())
                .unwrap_or_default();
            let answer = controller_change(&qcfg, &qshared, &body, next_id).await;
            next_id += 1;
            if let Err(e) = q.reply(qkey.clone(), answer).await {
                tracing::warn!("control-loop: controller reply failed: {e}");
            }
        }
    });
    // The recent past, for a viewer that starts (or restarts) while the loop runs.
    let history = Arc::new(std::sync::Mutex::new(crate::history::History::new(
        cfg.loop_.history_s,
        cfg.loop_.rate_hz,
    )));
    let history_q = session
        .declare_queryable(keys::history(&unit))
        .await
        .map_err(|e| anyhow!("{e}"))?;
    let (h, hshared, hunit) = (history.clone(), shared.clone(), unit.clone());
    tokio::spawn(async move {
        let key = keys::history(&hunit);
        while let Ok(q) = history_q.recv_async().await {
            // Batch by batch, each copied out under the lock, encoded and sent without it,
            // up to the newest sample of when the query came.
            let Some(mut reply) = h.lock().ok().and_then(|g| g.cursor()) else {
                continue;
            };
            loop {
                let dropped = hshared.dropped.load(Relaxed);
                let Some(b) = h.lock().ok().and_then(|g| reply.next(&g, &hunit, dropped)) else {
                    break;
                };
                if let Err(e) = q.reply(key.clone(), encode(&b)).await {
                    tracing::warn!("control-loop: history reply failed: {e}");
                    break;
                }
            }
        }
    });
    let _ = ready.send(());

    let drain = Duration::from_millis(cfg.loop_.drain_period_ms);
    let max = cfg.loop_.batch_max_samples;
    let mut last_stats = tokio::time::Instant::now();
    let mut late_window = crate::timing::WindowCursor::default();
    let mut batch = Vec::with_capacity(max);
    let mut finished = false;
    loop {
        if !finished {
            tokio::select! {
                _ = tokio::time::sleep(drain) => {}
                _ = &mut loop_done => { finished = true; }
            }
        }
        shared.publishing.store(true, Relaxed);
        while let Some(s) = shared.samples.pop() {
            batch.push(s);
            if batch.len() == max {
                publish_batch(&samples_pub, &unit, &shared, &history, &mut batch).await;
            }
        }
        if !batch.is_empty() {
            publish_batch(&samples_pub, &unit, &shared, &history, &mut batch).await;
        }
        if finished || last_stats.elapsed() >= Duration::from_secs(1) {
            last_stats = tokio::time::Instant::now();
            if let Err(e) = stats_pub
                .put(encode(&stats(&shared, &cfg, &mut late_window)))
                .await
            {
                tracing::warn!("control-loop: stats publish failed: {e}");
            }
        }
        shared.publishing.store(false, Relaxed);
        if finished {
            break;
        }
    }
    Ok(())
}

async fn publish_batch(
    p: &zenoh::pubsub::Publisher<'_>,
    unit: &str,
    shared: &Shared,
    history: &std::sync::Mutex<crate::history::History>,
    batch: &mut Vec<bws_messages::Sample>,
) {
    if let Ok(mut h) = history.lock() {
        h.push(batch);
    }
    let msg = SampleBatch {
        version: PROTOCOL_VERSION,
        unit: unit.to_string(),
        dropped_total: shared.dropped.load(Relaxed),
        samples: std::mem::take(batch),
        setpoints: std::iter::from_fn(|| shared.receipts.pop()).collect(),
    };
    if let Err(e) = p.put(encode(&msg)).await {
        tracing::warn!("control-loop: sample publish failed: {e}");
    }
}

/// One controller-change request: designed here, handed to the real-time thread, which swaps
/// it in only while unloaded; its answer (waited for up to 500 ms) as the reply's bytes.
async fn controller_change(cfg: &Config, shared: &Shared, body: &[u8], id: u64) -> Vec<u8> {
    let req = match decode::<ControllerRequest>(body) {
        Err(e) => return reply(false, Some("malformed_request"), e),
        Ok(req) => req,
    };
    let (controller, kind) = match controller_from_request(cfg, &req) {
        Err(e) => return reply(false, Some("invalid_parameters"), format!("{e:#}")),
        Ok(c) => c,
    };
    let swap = Swap {
        id,
        controller,
        kind,
    };
    if shared.swaps.push(swap).is_err() {
        let why = "another controller change is in progress";
        return reply(false, Some("busy"), why.into());
    }
    let mut result = None;
    for _ in 0..500 {
        if let Some((rid, r)) = shared.swap_results.pop() {
            if rid == id {
                result = Some(r);
                break;
            }
        }
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    match result {
        Some(Ok(())) => reply(true, None, format!("now running {}", kind.name())),
        Some(Err(SwapRefusal::SupportingPatient)) => reply(
            false,
            Some("supporting_patient"),
            format!(
                "the unit is supporting a patient (setpoint or force above \
                 loop.unloaded_threshold_n = {} N): unload first",
                cfg.loop_.unloaded_threshold_n
            ),
        ),
        Some(Err(SwapRefusal::WrongSampleTime)) => reply(
            false,
            Some("wrong_sample_time"),
            "controller sample time differs from the loop's".into(),
        ),
        None => reply(
            false,
            Some("loop_not_answering"),
            "the real-time loop did not answer within 500 ms".into(),
        ),
    }
}
