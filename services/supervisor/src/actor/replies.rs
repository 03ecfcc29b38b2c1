//! What the actor answers with beside the session's logic: the reply cache (a retransmitted
//! request gets its first answer, a reused id with another command is refused), the audit
//! record of a command, and the `busy` reply.

use crate::api::{Rejection, Request, SessionCommand};
use bws_messages::{encode, AuditEvent, CommandReply, SessionState, Status, PROTOCOL_VERSION};
use std::collections::VecDeque;

/// What the reply cache says of a request.
pub(super) enum Cached {
    /// Not seen: execute it.
    Miss,
    /// The same request again (a retransmission): the first answer, nothing executed twice.
    Hit(Vec<u8>),
    /// The id was used for a different command: rejected, nothing executed.
    Conflict,
}

/// The last replies by (client, request_id) with the command they answered, so a client that
/// lost a reply can ask again without the command running twice.
#[derive(Default)]
pub(super) struct ReplyCache {
    entries: VecDeque<(String, SessionCommand, Vec<u8>)>,
}

impl ReplyCache {
    /// Requests remembered.
    const CAPACITY: usize = 256;

    pub(super) fn key(req: &Request) -> Option<String> {
        let id = req.request_id.as_ref()?;
        Some(format!("{}\u{0}{id}", req.client.as_deref().unwrap_or("")))
    }

    pub(super) fn get(&self, key: &str, cmd: &SessionCommand) -> Cached {
        match self.entries.iter().find(|(k, _, _)| k == key) {
            None => Cached::Miss,
            Some((_, c, reply)) if c == cmd => Cached::Hit(reply.clone()),
            Some(_) => Cached::Conflict,
        }
    }

    pub(super) fn put(&mut self, key: String, cmd: SessionCommand, reply: Vec<u8>) {
        if self.entries.len() == Self::CAPACITY {
            self.entries.pop_front();
        }
        self.entries.push_back((key, cmd, reply));
    }
}

/// Accepted, the reason if not, and the message of a command's outcome.
pub(super) fn split(r: &Result<String, Rejection>) -> (bool, Option<bws_messages::Reason>, String) {
    match r {
        Ok(m) => (true, None, m.clone()),
        Err(e) => (false, Some(e.reason), e.message.clone()),
    }
}

/// Wall-clock time for audit records, s since the Unix epoch.
pub fn now_unix() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// The audit record of a command and its outcome.
pub(super) fn audit_event(
    r: &Result<String, Rejection>,
    client: Option<String>,
    raw: Option<String>,
    from: SessionState,
    to: SessionState,
) -> AuditEvent {
    let (accepted, reason, message) = split(r);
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

/// The reply when the actor's queue is full: rejected (`busy`), nothing applied, with the
/// status last published.
pub fn busy_reply(status: Status) -> Vec<u8> {
    encode(&CommandReply {
        version: PROTOCOL_VERSION,
        accepted: false,
        reason: Some(bws_messages::Reason::Busy),
        message: "the supervisor is overloaded; the command was not applied, retry".into(),
        status,
    })
}
