//! The supervisor's actor: everything the service does between its inputs (therapist commands,
//! loop telemetry, the clock) and its outputs (setpoint, heartbeat, loop commands, status,
//! events, replies), with no Zenoh in it and time passed in, so that it is tested as it runs.
//!
//! The service ([`crate::service`]) is wiring only: the command callback calls [`Actor::handle_command`]
//! (and publishes the setpoints it leaves at once), one task calls [`Actor::handle_telemetry`],
//! [`Actor::estop_repeat`] and [`Actor::tick`], and performs the [`Output`]s left in
//! [`Actor::outputs`] in order, handling each publishing error. The reply handle `R` is the transport's (a `oneshot` sender
//! in the service, anything in tests).
//!
//! Rules kept here: the new setpoint goes out before the reply to the command that caused it;
//! an emergency stop is repeated every [`ESTOP_REPEAT_S`] until a loop sample shows `ESTOP`
//! and answered only then (or, after `supervisor.estop_confirm_ms`, with `loop_unavailable`),
//! never from the reply cache; a cached reply is returned only for the same command under the
//! same `(client, request_id)`, and another command under a used id is refused.

use crate::api::{self, Rejection, Request, SessionCommand};
use crate::session::{Effect, Session};
use bws_config::SupervisorConfig;
use bws_messages::{
    encode, flags, AuditEvent, CommandReply, ControllerReply, ControllerRequest, Heartbeat,
    LoopCommand, LoopStats, LowerCommand, SampleBatch, SessionState, Setpoint, Status,
    PROTOCOL_VERSION,
};
mod replies;

use replies::{audit_event, split, Cached, ReplyCache};
pub use replies::{busy_reply, now_unix};

/// The repeat period of an unconfirmed emergency stop, s.
pub const ESTOP_REPEAT_S: f64 = 0.005;

/// Status is published at least this often, s (and on every change).
pub const STATUS_PERIOD_S: f64 = 0.1;

/// Control-loop telemetry.
pub enum Telemetry {
    /// A batch of loop samples.
    Batch(SampleBatch),
    /// The loop's timing statistics.
    Stats(Box<LoopStats>),
}

/// What the actor asks its wiring to do, in order.
pub enum Output<R> {
    /// Publish this setpoint to the loop (`Drop` congestion: the next one covers a loss).
    Setpoint(Setpoint),
    /// Publish this heartbeat.
    Heartbeat(Heartbeat),
    /// Tell the loop to stop the motor (repeated until confirmed).
    EStop(LoopCommand),
    /// Tell the loop to clear its latched faults.
    Reset(LoopCommand),
    /// Tell the loop to lower a caught patient.
    Lower(LowerCommand),
    /// Forward a controller change to the loop; hand its answer back with
    /// [`Actor::controller_done`].
    ForwardController {
        /// The change.
        request: ControllerRequest,
        /// The command as received, for the audit.
        raw: String,
        /// Who asked.
        client: Option<String>,
        /// Where the answer goes.
        reply: R,
    },
    /// Answer a command with these bytes (a [`CommandReply`]).
    Reply(R, Vec<u8>),
    /// Publish the status.
    Status(Box<Status>),
    /// Write this to the audit file and publish it on the event stream.
    Event(Box<AuditEvent>),
    /// A fault or failure an operator should see in the service log.
    Warn(String),
}

/// An emergency stop waiting for the loop to show it.
struct PendingEstop<R> {
    reply: R,
    raw: String,
    client: Option<String>,
    from: SessionState,
    since_s: f64,
}

/// The supervisor service's state and logic.
pub struct Actor<R> {
    sup: Session,
    epoch: u64,
    sp_seq: u64,
    hb_seq: u64,
    last_tick_s: Option<f64>,
    next_hb_s: Option<f64>,
    last_status_s: f64,
    last_flags: Option<u32>,
    heartbeat_period_s: f64,
    estop_confirm_s: f64,
    replies: ReplyCache,
    pending_estops: Vec<PendingEstop<R>>,
    estop_deadline_s: Option<f64>,
    status_due: bool,
    /// Where setpoints go the moment they are computed, if set ([`Actor::publish_setpoints`]);
    /// else they are queued as [`Output::Setpoint`].
    setpoint_sink: Option<SetpointSink>,
    /// What to do, in order; the wiring drains it after every call.
    pub outputs: Vec<Output<R>>,
}

/// A function that publishes one setpoint without waiting.
pub type SetpointSink = Box<dyn FnMut(&Setpoint) + Send>;

impl<R> Actor<R> {
    /// A supervisor of `unit` with session `epoch` (stamped on everything it sends the loop).
    pub fn new(
        cfg: SupervisorConfig,
        unit: &str,
        patient_mass_kg: Option<f64>,
        epoch: u64,
    ) -> Self {
        let heartbeat_period_s = 1.0 / cfg.heartbeat_hz;
        let estop_confirm_s = cfg.estop_confirm_s;
        let mut sup = Session::new(cfg, unit, patient_mass_kg);
        sup.set_epoch(epoch);
        Self {
            sup,
            epoch,
            sp_seq: 0,
            hb_seq: 0,
            last_tick_s: None,
            next_hb_s: None,
            last_status_s: 0.0,
            last_flags: None,
            heartbeat_period_s,
            estop_confirm_s,
            replies: ReplyCache::default(),
            pending_estops: Vec::new(),
            estop_deadline_s: None,
            status_due: true,
            setpoint_sink: None,
            outputs: Vec::new(),
        }
    }

    /// From now on every setpoint is handed to `sink` the moment it is computed, inside the
    /// call that computes it, ahead of the reply, audit and status work of that call (the
    /// wiring publishes it from there: nothing between a command and what the patient feels
    /// but the state machine). `sink` must not wait: setpoints use `Drop` congestion.
    pub fn publish_setpoints(&mut self, sink: SetpointSink) {
        self.setpoint_sink = Some(sink);
    }

    /// The state machine (read-only).
    pub fn supervisor(&self) -> &Session {
        &self.sup
    }

    /// Whether an emergency stop waits for the loop's confirmation (the wiring then calls
    /// [`Actor::estop_repeat`] every [`ESTOP_REPEAT_S`]).
    pub fn estop_pending(&self) -> bool {
        !self.pending_estops.is_empty()
    }

    fn loop_command(&self, reason: &str) -> LoopCommand {
        LoopCommand {
            version: PROTOCOL_VERSION,
            epoch: self.epoch,
            reason: reason.into(),
            keep_fall: false,
        }
    }

    fn estop_message(&self) -> LoopCommand {
        self.loop_command("therapist emergency stop")
    }

    /// Advances the shaper and emits the setpoint (nothing before the first sample: the loop
    /// holds at 0 V until then, and the supervisor takes over at the force it measures).
    fn setpoint(&mut self, now_s: f64) {
        if !self.sup.has_telemetry() {
            return;
        }
        let dt = self.last_tick_s.map_or(0.0, |t| (now_s - t).max(0.0));
        let force_n = self.sup.tick(now_s, dt);
        self.last_tick_s = Some(now_s);
        self.sp_seq += 1;
        let sp = Setpoint {
            version: PROTOCOL_VERSION,
            epoch: self.epoch,
            seq: self.sp_seq,
            force_n,
        };
        match &mut self.setpoint_sink {
            Some(sink) => sink(&sp),
            None => self.outputs.push(Output::Setpoint(sp)),
        }
    }

    fn reply_bytes(&self, r: &Result<String, Rejection>) -> Vec<u8> {
        let (accepted, reason, message) = split(r);
        encode(&CommandReply {
            version: PROTOCOL_VERSION,
            accepted,
            reason,
            message,
            status: self.sup.status(),
        })
    }

    fn event(&mut self, ev: AuditEvent) {
        self.outputs.push(Output::Event(Box::new(ev)));
        self.status_due = true;
    }

    /// One therapist command: `raw` as received, `parsed` by [`api::parse`], `reply` where its
    /// answer goes (at once, or for an emergency stop once the loop shows it).
    pub fn handle_command(
        &mut self,
        raw: &[u8],
        parsed: Result<Request, Rejection>,
        reply: R,
        now_s: f64,
    ) {
        self.status_due = true;
        let from = self.sup.state();
        let raw_text =
            String::from_utf8_lossy(&raw[..raw.len().min(api::MAX_REQUEST_BYTES)]).into_owned();
        let retry_key = parsed.as_ref().ok().and_then(ReplyCache::key);
        let mut conflict = None;
        if let (Some(k), Ok(req)) = (&retry_key, &parsed) {
            // An emergency stop always runs: never an old answer for it.
            if req.command != SessionCommand::EStop {
                match self.replies.get(k, &req.command) {
                    Cached::Hit(cached) => {
                        self.outputs.push(Output::Reply(reply, cached));
                        return;
                    }
                    Cached::Conflict => {
                        conflict = Some(api::reject(
                            bws_messages::Reason::RequestIdReused,
                            format!(
                                "request_id {:?} was already used by this client for another \
                                 command; nothing was done: send it with a new request_id",
                                req.request_id.as_deref().unwrap_or("")
                            ),
                        ));
                    }
                    Cached::Miss => {}
                }
            }
        }
        let (client, cmd, result, effect) = match (parsed, conflict) {
            (Err(rej), _) => (None, None, Err(rej), Effect::None),
            (Ok(req), Some(rej)) => (req.client, None, Err(rej), Effect::None),
            (Ok(req), None) => {
                let (r, e) = self.sup.command(&req.command, now_s);
                (req.client, Some(req.command), r, e)
            }
        };
        match effect {
            Effect::EStop => {
                self.outputs.push(Output::EStop(self.estop_message()));
                self.estop_deadline_s
                    .get_or_insert(now_s + self.estop_confirm_s);
                self.pending_estops.push(PendingEstop {
                    reply,
                    raw: raw_text,
                    client,
                    from,
                    since_s: now_s,
                });
                // The transition to emergency_stop is audited now; the command itself once
                // the loop has answered.
                self.transitions();
                return;
            }
            Effect::Reset => {
                let m = self.loop_command("therapist reset");
                self.outputs.push(Output::Reset(m));
            }
            Effect::ResetKeepingFall => {
                let m = LoopCommand {
                    keep_fall: true,
                    ..self.loop_command("therapist reset, the fall held")
                };
                self.outputs.push(Output::Reset(m));
            }
            Effect::Lower(rate_m_per_s) => {
                self.outputs.push(Output::Lower(LowerCommand {
                    version: PROTOCOL_VERSION,
                    epoch: self.epoch,
                    rate_m_per_s,
                }));
            }
            Effect::Controller(request) => {
                self.outputs.push(Output::ForwardController {
                    request,
                    raw: raw_text,
                    client,
                    reply,
                });
                return;
            }
            Effect::None => {}
        }
        // The new setpoint goes out first: it is what the patient feels.
        if result.is_ok() {
            self.setpoint(now_s);
        }
        let out = self.reply_bytes(&result);
        if let (Some(k), Some(c)) = (retry_key, cmd) {
            self.replies.put(k, c, out.clone());
        }
        self.outputs.push(Output::Reply(reply, out));
        let to = self.sup.state();
        self.event(audit_event(&result, client, Some(raw_text), from, to));
        self.transitions();
        self.publish_status(now_s);
    }

    /// The loop's answer to a forwarded controller change (`Err`: it did not answer).
    pub fn controller_done(
        &mut self,
        raw: String,
        client: Option<String>,
        answer: Result<ControllerReply, String>,
        reply: R,
        now_s: f64,
    ) {
        let result: Result<String, Rejection> = match answer {
            Ok(r) if r.accepted => Ok(r.message),
            Ok(r) => Err(api::reject(
                bws_messages::Reason::LoopRefused,
                format!("{} ({})", r.message, r.reason.unwrap_or_default()),
            )),
            Err(e) => Err(api::reject(bws_messages::Reason::LoopUnavailable, e)),
        };
        let out = self.reply_bytes(&result);
        self.outputs.push(Output::Reply(reply, out));
        let s = self.sup.state();
        self.event(audit_event(&result, client, Some(raw), s, s));
        self.publish_status(now_s);
    }

    /// Loop telemetry: feeds the monitors; an `ESTOP` sample confirms pending emergency stops.
    pub fn handle_telemetry(&mut self, m: Telemetry, now_s: f64) {
        match m {
            Telemetry::Batch(b) => {
                let mut stopped = false;
                for s in &b.samples {
                    self.sup.on_sample(s, now_s);
                    stopped |= s.flags & flags::ESTOP != 0;
                    self.last_flags = Some(s.flags);
                }
                if stopped && self.estop_pending() {
                    self.answer_estops(true, now_s);
                }
            }
            Telemetry::Stats(st) => self.sup.on_stats(&st, now_s),
        }
        self.transitions();
        self.publish_status(now_s);
    }

    /// Every [`ESTOP_REPEAT_S`] while an emergency stop is pending: repeats it to the loop, or
    /// past the confirmation window answers `loop_unavailable`.
    pub fn estop_repeat(&mut self, now_s: f64) {
        if !self.estop_pending() {
            return;
        }
        if self.estop_deadline_s.is_some_and(|d| now_s >= d) {
            self.answer_estops(false, now_s);
            self.publish_status(now_s);
        } else {
            self.outputs.push(Output::EStop(self.estop_message()));
        }
    }

    /// Every `supervisor.tick_hz`: the shaped setpoint, the transitions' events, the heartbeat
    /// (at `supervisor.heartbeat_hz`) and the status (on a change, else every
    /// [`STATUS_PERIOD_S`]).
    pub fn tick(&mut self, now_s: f64) {
        self.setpoint(now_s);
        self.transitions();
        self.heartbeat(now_s);
        self.publish_status(now_s);
    }

    /// The heartbeat, when it is due: on a schedule (period after period, a nanosecond's grace
    /// for the clock's rounding, from now on after a stall), so the rate is heartbeat_hz
    /// whatever calls it. [`Actor::tick`] does; the wiring also calls it after every turn, so
    /// that no run of other inputs (a telemetry backlog, a command flood) delays it.
    pub fn heartbeat(&mut self, now_s: f64) {
        if self.next_hb_s.is_some_and(|t| now_s < t - 1e-9) {
            return;
        }
        let next = self.next_hb_s.unwrap_or(now_s) + self.heartbeat_period_s;
        self.next_hb_s = Some(if next > now_s {
            next
        } else {
            now_s + self.heartbeat_period_s
        });
        self.hb_seq += 1;
        self.outputs.push(Output::Heartbeat(Heartbeat {
            version: PROTOCOL_VERSION,
            epoch: self.epoch,
            seq: self.hb_seq,
            patient: self.sup.patient(),
        }));
    }

    /// The status, if anything changed (a command or an event: every state change is a
    /// transition event) or it is due.
    fn publish_status(&mut self, now_s: f64) {
        if self.status_due || now_s - self.last_status_s >= STATUS_PERIOD_S {
            self.status_due = false;
            self.last_status_s = now_s;
            self.outputs
                .push(Output::Status(Box::new(self.sup.status())));
        }
    }

    /// The state machine's transitions as events (faults also as warnings).
    fn transitions(&mut self) {
        for tr in self.sup.drain_transitions() {
            if tr.fault {
                self.outputs
                    .push(Output::Warn(format!("FAULT: {}", tr.why)));
            }
            self.event(AuditEvent {
                version: PROTOCOL_VERSION,
                time_unix_s: now_unix(),
                kind: if tr.fault { "fault" } else { "transition" }.into(),
                client: None,
                command: None,
                accepted: None,
                reason: None,
                message: tr.why,
                from: tr.from,
                to: tr.to,
            });
        }
    }

    /// Answers the pending emergency stops: confirmed by a loop sample, or not in time.
    fn answer_estops(&mut self, confirmed: bool, now_s: f64) {
        self.estop_deadline_s = None;
        for p in std::mem::take(&mut self.pending_estops) {
            let ms = (now_s - p.since_s) * 1000.0;
            let result: Result<String, Rejection> = if confirmed {
                Ok(format!(
                    "emergency stop: the control loop confirmed it after {ms:.0} ms: motor \
                     stopped (0 V), the winch holds the cable; reset to resume"
                ))
            } else {
                let seen = match self.last_flags {
                    Some(f) => format!("last sample flags: [{}]", flags::names(f).join(", ")),
                    None => "no telemetry".into(),
                };
                Err(api::reject(
                    bws_messages::Reason::LoopUnavailable,
                    format!(
                        "emergency stop sent for {ms:.0} ms (supervisor.estop_confirm_ms) but no \
                         control-loop sample showed it ({seen}): the supervisor is in \
                         emergency_stop with the setpoint frozen; check the unit and its loop"
                    ),
                ))
            };
            let out = self.reply_bytes(&result);
            self.outputs.push(Output::Reply(p.reply, out));
            let to = self.sup.state();
            self.event(audit_event(&result, p.client, Some(p.raw), p.from, to));
        }
    }

    /// At shutdown: answers emergency stops still waiting (not confirmed).
    pub fn shutdown(&mut self, now_s: f64) {
        if self.estop_pending() {
            self.answer_estops(false, now_s);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bws_messages::Sample;

    /// Replies are tagged with the test's own number.
    type A = Actor<u32>;

    fn actor() -> A {
        let cfg = bws_config::default_config().expect("config");
        Actor::new(cfg.supervisor, "t", Some(75.0), 42)
    }

    fn batch(t: f64, force: f64, fl: u32) -> Telemetry {
        Telemetry::Batch(SampleBatch {
            version: PROTOCOL_VERSION,
            unit: "t".into(),
            dropped_total: 0,
            samples: vec![Sample {
                flags: fl,
                ..Sample::tracking(0, t, force, force)
            }],
            setpoints: vec![],
        })
    }

    fn send(a: &mut A, json: &str, tag: u32, now: f64) {
        a.handle_command(json.as_bytes(), api::parse(json.as_bytes()), tag, now);
    }

    fn take(a: &mut A) -> Vec<Output<u32>> {
        std::mem::take(&mut a.outputs)
    }

    fn reply_of(out: &[Output<u32>], tag: u32) -> Option<CommandReply> {
        out.iter().find_map(|o| match o {
            Output::Reply(t, b) if *t == tag => Some(serde_json::from_slice(b).expect("reply")),
            _ => None,
        })
    }

    fn count(out: &[Output<u32>], f: impl Fn(&Output<u32>) -> bool) -> usize {
        out.iter().filter(|o| f(o)).count()
    }

    #[test]
    fn no_setpoint_before_telemetry_then_every_tick_with_the_epoch() {
        let mut a = actor();
        a.tick(0.0);
        let out = take(&mut a);
        assert_eq!(count(&out, |o| matches!(o, Output::Setpoint(_))), 0);
        assert_eq!(count(&out, |o| matches!(o, Output::Heartbeat(_))), 1);
        a.handle_telemetry(batch(0.0, 0.0, 0), 0.001);
        take(&mut a);
        a.tick(0.002);
        a.tick(0.004);
        let seqs: Vec<(u64, u64)> = take(&mut a)
            .iter()
            .filter_map(|o| match o {
                Output::Setpoint(s) => Some((s.epoch, s.seq)),
                _ => None,
            })
            .collect();
        assert_eq!(seqs, vec![(42, 1), (42, 2)]);
    }

    #[test]
    fn heartbeats_at_their_rate_not_the_tick_rate() {
        let mut a = actor();
        // 1 s of 500 Hz ticks: 50 heartbeats (heartbeat_hz = 50), numbered from 1.
        let mut hb = Vec::new();
        for k in 0..500 {
            a.tick(k as f64 * 0.002);
            for o in take(&mut a) {
                if let Output::Heartbeat(h) = o {
                    hb.push(h.seq);
                }
            }
        }
        assert_eq!(hb, (1..=50).collect::<Vec<_>>());
    }

    #[test]
    fn with_a_sink_every_setpoint_is_handed_over_at_once_in_order_and_never_queued() {
        let mut a = actor();
        let got: std::sync::Arc<std::sync::Mutex<Vec<u64>>> = Default::default();
        let g = got.clone();
        a.publish_setpoints(Box::new(move |sp| g.lock().expect("g").push(sp.seq)));
        a.handle_telemetry(batch(0.0, 0.0, 0), 0.0);
        take(&mut a);
        a.tick(0.002);
        send(&mut a, r#"{"version":1,"command":"start"}"#, 7, 0.003);
        // handed over inside the command's call, before its reply was even queued
        assert_eq!(*got.lock().expect("g"), vec![1, 2]);
        a.tick(0.004);
        let out = take(&mut a);
        assert_eq!(count(&out, |o| matches!(o, Output::Setpoint(_))), 0);
        assert!(reply_of(&out, 7).is_some_and(|r| r.accepted));
        assert_eq!(*got.lock().expect("g"), vec![1, 2, 3]);
    }

    #[test]
    fn the_setpoint_goes_out_before_the_reply_that_caused_it() {
        let mut a = actor();
        a.handle_telemetry(batch(0.0, 0.0, 0), 0.0);
        take(&mut a);
        send(&mut a, r#"{"version":1,"command":"start"}"#, 7, 0.01);
        let out = take(&mut a);
        let sp = out.iter().position(|o| matches!(o, Output::Setpoint(_)));
        let rep = out.iter().position(|o| matches!(o, Output::Reply(7, _)));
        assert!(
            sp.is_some() && rep.is_some() && sp < rep,
            "setpoint {sp:?}, reply {rep:?}"
        );
        assert!(reply_of(&out, 7).expect("reply").accepted);
        // The command and the transition it caused are events for the audit.
        assert!(count(&out, |o| matches!(o, Output::Event(_))) >= 2);
        assert!(count(&out, |o| matches!(o, Output::Status(_))) == 1);
    }

    #[test]
    fn an_estop_is_repeated_until_a_sample_shows_it_then_answered() {
        let mut a = actor();
        a.handle_telemetry(batch(0.0, 0.0, 0), 0.0);
        take(&mut a);
        send(&mut a, r#"{"version":1,"command":"estop"}"#, 1, 0.010);
        let out = take(&mut a);
        assert!(
            reply_of(&out, 1).is_none(),
            "answered before the loop showed it"
        );
        let stop = out.iter().find_map(|o| match o {
            Output::EStop(m) => Some(m.epoch),
            _ => None,
        });
        assert_eq!(stop, Some(42));
        assert!(a.estop_pending());
        a.estop_repeat(0.015);
        assert_eq!(count(&take(&mut a), |o| matches!(o, Output::EStop(_))), 1);
        // A sample without the flag confirms nothing; one with it does.
        a.handle_telemetry(batch(0.016, 0.0, 0), 0.016);
        assert!(reply_of(&take(&mut a), 1).is_none());
        a.handle_telemetry(batch(0.02, 0.0, flags::ESTOP), 0.02);
        let r = reply_of(&take(&mut a), 1).expect("answered");
        assert!(
            r.accepted && r.message.contains("confirmed it after 10 ms"),
            "{r:?}"
        );
        assert_eq!(r.status.state, SessionState::EmergencyStop);
        assert!(!a.estop_pending());
        a.estop_repeat(0.025);
        assert!(take(&mut a).is_empty(), "nothing repeats once confirmed");
    }

    #[test]
    fn an_unconfirmed_estop_is_answered_loop_unavailable_at_its_deadline() {
        let mut a = actor();
        send(&mut a, r#"{"version":1,"command":"estop"}"#, 1, 0.0);
        take(&mut a);
        let confirm = bws_config::default_config()
            .expect("c")
            .supervisor
            .estop_confirm_s;
        a.estop_repeat(confirm - 0.001);
        assert!(reply_of(&take(&mut a), 1).is_none());
        a.estop_repeat(confirm);
        let r = reply_of(&take(&mut a), 1).expect("answered");
        assert!(!r.accepted);
        assert_eq!(r.reason, Some(bws_messages::Reason::LoopUnavailable));
        assert!(r.message.contains("no telemetry"), "{}", r.message);
        assert_eq!(r.status.state, SessionState::EmergencyStop);
    }

    #[test]
    fn a_reused_request_id_never_hides_an_estop_nor_runs_another_command() {
        let mut a = actor();
        a.handle_telemetry(batch(0.0, 0.0, 0), 0.0);
        take(&mut a);
        let status = r#"{"version":1,"client":"c","request_id":"r1","command":"status"}"#;
        send(&mut a, status, 1, 0.01);
        let first = take(&mut a)
            .into_iter()
            .find_map(|o| match o {
                Output::Reply(1, b) => Some(b),
                _ => None,
            })
            .expect("reply");
        // The same request again: the first answer, byte for byte.
        send(&mut a, status, 2, 0.02);
        let out = take(&mut a);
        assert_eq!(out.len(), 1);
        assert!(matches!(&out[0], Output::Reply(2, b) if *b == first));
        // Another command under the same id: refused, nothing done.
        send(
            &mut a,
            r#"{"version":1,"client":"c","request_id":"r1","command":"start"}"#,
            3,
            0.03,
        );
        let out = take(&mut a);
        let r = reply_of(&out, 3).expect("reply");
        assert_eq!(r.reason, Some(bws_messages::Reason::RequestIdReused));
        assert_eq!(r.status.state, SessionState::Idle);
        // An e-stop under the same id runs.
        send(
            &mut a,
            r#"{"version":1,"client":"c","request_id":"r1","command":"estop"}"#,
            4,
            0.04,
        );
        let out = take(&mut a);
        assert_eq!(count(&out, |o| matches!(o, Output::EStop(_))), 1);
        assert_eq!(a.supervisor().state(), SessionState::EmergencyStop);
    }

    #[test]
    fn reset_tells_the_loop_with_the_epoch() {
        let mut a = actor();
        a.handle_telemetry(batch(0.0, 0.0, 0), 0.0);
        send(&mut a, r#"{"version":1,"command":"estop"}"#, 1, 0.01);
        a.handle_telemetry(batch(0.02, 0.0, flags::ESTOP), 0.02);
        take(&mut a);
        send(&mut a, r#"{"version":1,"command":"reset"}"#, 2, 0.03);
        let out = take(&mut a);
        let reset = out.iter().find_map(|o| match o {
            Output::Reset(m) => Some(m.epoch),
            _ => None,
        });
        assert_eq!(reset, Some(42));
        assert!(reply_of(&out, 2).expect("reply").accepted);
    }

    #[test]
    fn a_refused_loop_controller_change_is_relayed_with_its_reason() {
        let mut a = actor();
        let json = r#"{"version":1,"client":"c","command":"set_controller","kind":"pid","kp":0.08,"ki":0.000005,"kd":0.0091}"#;
        send(&mut a, json, 1, 0.0);
        let out = take(&mut a);
        assert!(reply_of(&out, 1).is_none(), "answered before the loop");
        let (raw, client) = out
            .into_iter()
            .find_map(|o| match o {
                Output::ForwardController {
                    raw,
                    client,
                    reply: 1,
                    ..
                } => Some((raw, client)),
                _ => None,
            })
            .expect("forwarded");
        let answer = ControllerReply {
            version: PROTOCOL_VERSION,
            accepted: false,
            reason: Some("unstable".into()),
            message: "closed loop unstable".into(),
        };
        a.controller_done(raw, client, Ok(answer), 1, 0.1);
        let r = reply_of(&take(&mut a), 1).expect("reply");
        assert!(!r.accepted);
        assert_eq!(r.reason, Some(bws_messages::Reason::LoopRefused));
        assert!(
            r.message.contains("closed loop unstable (unstable)"),
            "{}",
            r.message
        );
    }

    #[test]
    fn a_busy_reply_is_a_reply_clients_can_read() {
        let a = actor();
        let r: CommandReply =
            serde_json::from_slice(&busy_reply(a.supervisor().status())).expect("a reply");
        assert!(!r.accepted);
        assert_eq!(r.reason, Some(bws_messages::Reason::Busy));
        assert_eq!(r.status.unit, "t");
    }

    #[test]
    fn a_silent_loop_is_a_fault_event_and_a_warning() {
        let mut a = actor();
        a.handle_telemetry(batch(0.0, 0.0, 0), 0.0);
        take(&mut a);
        a.tick(1.0);
        let out = take(&mut a);
        assert!(out
            .iter()
            .any(|o| matches!(o, Output::Warn(w) if w.contains("telemetry silent"))));
        assert!(out
            .iter()
            .any(|o| matches!(o, Output::Event(e) if e.kind == "fault")));
        assert_eq!(a.supervisor().state(), SessionState::Fault);
    }
}
