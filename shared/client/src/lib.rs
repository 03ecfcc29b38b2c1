//! # bws-client: the therapist client
//!
//! One Zenoh session that sends typed commands ([`bws_messages::command::Command`]) to the
//! supervisor's queryable (`bws/<unit>/supervisor/command`) and decodes its replies: every
//! command goes out with the client's name and a fresh `request_id`, and is sent again with the
//! same id when its reply is lost, so the supervisor executes it at most once. Subscriptions to
//! the status and the loop's telemetry decode their payloads. Also the parsing of the
//! quantities people type (`250N`, `30%`, `50N/s`, `75kg`) and the one-line rendering of a
//! status. `bws ctl`, `bws demo` and the launcher are built on it; any Zenoh client in any
//! language can do the same (docs/protocol.md: "Therapist commands").
//!
//! ```no_run
//! # async fn run() -> Result<(), bws_client::ClientError> {
//! use bws_bus::Topology;
//! use bws_messages::command::Command;
//! let cfg = bws_config::default_config().expect("defaults");
//! let client = bws_client::Client::connect(
//!     &cfg.zenoh.client(),
//!     "bws1",
//!     "ward-3-tablet",
//!     std::time::Duration::from_secs(3),
//! )
//! .await?;
//! let reply = client
//!     .send(Command::SetSupport { force_n: None, percent_bw: Some(30.0) })
//!     .await?;
//! println!("{}: {}", if reply.accepted { "accepted" } else { "rejected" }, reply.message);
//! println!("{}", bws_client::status_line(&reply.status));
//! # Ok(()) }
//! ```

use bws_messages::command::{Command, Request};
use bws_messages::{decode, keys, CommandReply, Status};

use std::time::{Duration, Instant};

/// Why a command got no answer.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// No supervisor answered within the timeout.
    #[error(
        "no supervisor answered on {key} within {:.1} s (looked at {}): is bws-supervisor \
         running for this unit and reachable? (With access control on, the router also drops \
         what this login may not send: may it command this unit?)",
        waited.as_secs_f64(),
        if endpoints.is_empty() { "no endpoints".to_string() } else { endpoints.join(", ") }
    )]
    Unreachable {
        /// The key queried.
        key: String,
        /// How long we tried.
        waited: Duration,
        /// Where we looked.
        endpoints: Vec<String>,
    },
    /// The answer was not a reply of this protocol.
    #[error("the supervisor's reply is not understood: {0}")]
    BadReply(String),
    /// The session could not be opened or a query not sent.
    #[error("{0}")]
    Bus(String),
}

/// A connected therapist client.
pub struct Client {
    session: zenoh::Session,
    unit: String,
    name: String,
    timeout: Duration,
    endpoints: Vec<String>,
    reached: std::sync::atomic::AtomicBool,
    /// Distinguishes this client's request ids from an earlier run's with the same name.
    nonce: String,
    sent: std::sync::atomic::AtomicU64,
}

/// Wait for one attempt's reply before sending the same request again.
const ATTEMPT: Duration = Duration::from_millis(1000);

impl Client {
    /// Opens the session. `name` goes into every command's `client` field (the audit log's
    /// record of who did what); `timeout` bounds every command.
    pub async fn connect(
        z: &bws_bus::ZenohConfig,
        unit: &str,
        name: &str,
        timeout: Duration,
    ) -> Result<Client, ClientError> {
        let session = tokio::time::timeout(timeout.max(Duration::from_secs(5)), bws_bus::open(z))
            .await
            .map_err(|_| ClientError::Bus("opening the zenoh session timed out".into()))?
            .map_err(|e| ClientError::Bus(e.to_string()))?;
        let mut c = Client::new(session, unit, name, timeout);
        c.endpoints = z.connect.clone();
        Ok(c)
    }

    /// A client on a session the caller already has and has seen the supervisor on (a tool or a
    /// test that also subscribes and publishes on it): no status probe before the first
    /// command, which is still sent again under its id until `timeout` if a reply is lost.
    pub fn on_session(
        session: zenoh::Session,
        unit: &str,
        name: &str,
        timeout: Duration,
    ) -> Client {
        let c = Client::new(session, unit, name, timeout);
        c.reached.store(true, std::sync::atomic::Ordering::Relaxed);
        c
    }

    fn new(session: zenoh::Session, unit: &str, name: &str, timeout: Duration) -> Client {
        Client {
            session,
            unit: unit.to_string(),
            name: name.to_string(),
            timeout,
            endpoints: Vec::new(),
            reached: std::sync::atomic::AtomicBool::new(false),
            nonce: format!(
                "{:x}{:x}",
                std::process::id(),
                std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map(|d| d.subsec_nanos())
                    .unwrap_or(0)
            ),
            sent: std::sync::atomic::AtomicU64::new(0),
        }
    }

    /// The Zenoh session (for subscriptions next to the commands).
    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// The unit this client talks to.
    pub fn unit(&self) -> &str {
        &self.unit
    }

    /// One query; `None` when nobody answered within `wait`.
    async fn query(
        &self,
        body: String,
        wait: Duration,
    ) -> Result<Option<CommandReply>, ClientError> {
        let replies = self
            .session
            .get(keys::command(&self.unit))
            .payload(body)
            // A therapist command is control traffic: never batched, never behind telemetry.
            .priority(bws_bus::CONTROL_PRIORITY)
            .express(true)
            .congestion_control(bws_bus::COMMAND_CONGESTION)
            .timeout(wait)
            .await
            .map_err(|e| ClientError::Bus(format!("sending the command: {e}")))?;
        match tokio::time::timeout(wait + Duration::from_millis(200), replies.recv_async()).await {
            Ok(Ok(r)) => match r.result() {
                Ok(sample) => decode::<CommandReply>(&sample.payload().to_bytes())
                    .map(Some)
                    .map_err(ClientError::BadReply),
                // Zenoh answers a query nobody replied to in time with an error reply
                // "Timeout": no answer, not a bad one.
                Err(e) if e.payload().to_bytes().as_ref() == b"Timeout" => Ok(None),
                Err(e) => Err(ClientError::BadReply(format!(
                    "error reply: {}",
                    String::from_utf8_lossy(&e.payload().to_bytes())
                ))),
            },
            _ => Ok(None),
        }
    }

    fn body(&self, cmd: Command) -> String {
        let n = self.sent.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        Request::new(cmd)
            .from_client(self.name.clone())
            .with_id(format!("{}-{n}", self.nonce))
            .to_json()
            .to_string()
    }

    /// Sends `cmd` (version, client and a fresh request id are added) and returns the
    /// supervisor's reply, accepted or not.
    ///
    /// The first call waits, with status queries (which change nothing), until the supervisor
    /// answers: a fresh session may still be connecting. The command is executed at most once:
    /// a lost reply is asked for again under the same `request_id`.
    pub async fn send(&self, cmd: Command) -> Result<CommandReply, ClientError> {
        let deadline = Instant::now() + self.timeout;
        if !self.reached.load(std::sync::atomic::Ordering::Relaxed) {
            let probe = self.body(Command::Status {});
            loop {
                let left = deadline.saturating_duration_since(Instant::now());
                if left.is_zero() {
                    return Err(self.unreachable());
                }
                if let Some(r) = self
                    .query(probe.clone(), left.min(Duration::from_millis(500)))
                    .await?
                {
                    self.reached
                        .store(true, std::sync::atomic::Ordering::Relaxed);
                    if matches!(cmd, Command::Status {}) {
                        return Ok(r);
                    }
                    break;
                }
            }
        }
        // The command goes out with a request id; if its reply is lost on the way it is sent
        // again with the same id, and the supervisor answers from its cache instead of
        // executing it twice.
        // An emergency stop is answered once the loop shows it (up to the supervisor's
        // estop_confirm_ms): it gets the whole timeout for one attempt.
        let patient = matches!(cmd, Command::Estop {});
        let body = self.body(cmd);
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let wait = if patient {
                left.max(Duration::from_millis(200))
            } else {
                left.clamp(Duration::from_millis(200), ATTEMPT)
            };
            if let Some(r) = self.query(body.clone(), wait).await? {
                return Ok(r);
            }
            if Instant::now() >= deadline {
                return Err(self.unreachable());
            }
        }
    }

    /// Subscribes to `key`, decoding each payload as `T` and handing it with `state` locked to
    /// `f`; undecodable payloads are skipped. Drop the subscriber to stop.
    pub async fn subscribe<T, S>(
        &self,
        key: String,
        state: std::sync::Arc<std::sync::Mutex<S>>,
        f: impl Fn(T, &mut S) + Send + Sync + 'static,
    ) -> Result<zenoh::pubsub::Subscriber<()>, ClientError>
    where
        T: serde::de::DeserializeOwned + bws_messages::Versioned,
        S: Send + 'static,
    {
        bws_bus::subscribe(&self.session, key, move |m: Result<T, String>| {
            if let (Ok(v), Ok(mut g)) = (m, state.lock()) {
                f(v, &mut g);
            }
        })
        .await
        .map_err(|e| ClientError::Bus(e.to_string()))
    }

    fn unreachable(&self) -> ClientError {
        ClientError::Unreachable {
            key: keys::command(&self.unit),
            waited: self.timeout,
            endpoints: self.endpoints.clone(),
        }
    }
}

/// A support target as typed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Support {
    /// Newtons.
    Newtons(f64),
    /// Percent of the patient's body weight.
    Percent(f64),
}

fn number_with_unit(text: &str, units: &[&str]) -> Option<(f64, usize)> {
    let t = text.trim();
    for (i, u) in units.iter().enumerate() {
        let head = if u.is_empty() {
            Some(t)
        } else {
            t.strip_suffix(u)
                .or_else(|| t.strip_suffix(&u.to_lowercase()))
        };
        if let Some(h) = head {
            if let Ok(x) = h.trim().parse::<f64>() {
                if x.is_finite() {
                    return Some((x, i));
                }
            }
        }
    }
    None
}

/// `250N`, `250 N`, `250` (newtons) or `30%` (of body weight).
pub fn parse_support(text: &str) -> Result<Support, String> {
    match number_with_unit(text, &["N", "%", ""]) {
        Some((x, 1)) => Ok(Support::Percent(x)),
        Some((x, _)) => Ok(Support::Newtons(x)),
        None => Err(format!(
            "support \"{text}\": expected a force like 250N or a share of body weight like 30%"
        )),
    }
}

/// `50N/s` or `50`.
pub fn parse_rate(text: &str) -> Result<f64, String> {
    number_with_unit(text, &["N/s", ""])
        .map(|(x, _)| x)
        .ok_or_else(|| format!("rate \"{text}\": expected a setpoint rate like 50N/s"))
}

/// `75kg` or `75`.
pub fn parse_mass(text: &str) -> Result<f64, String> {
    number_with_unit(text, &["kg", ""])
        .map(|(x, _)| x)
        .ok_or_else(|| format!("mass \"{text}\": expected a body mass like 75kg"))
}

/// `20N` or `20` (a profile amplitude).
pub fn parse_force(text: &str) -> Result<f64, String> {
    number_with_unit(text, &["N", ""])
        .map(|(x, _)| x)
        .ok_or_else(|| format!("force \"{text}\": expected a force like 20N"))
}

/// The `set_support` command of a support.
pub fn support_command(s: Support) -> Command {
    match s {
        Support::Newtons(f) => Command::SetSupport {
            force_n: Some(f),
            percent_bw: None,
        },
        Support::Percent(p) => Command::SetSupport {
            force_n: None,
            percent_bw: Some(p),
        },
    }
}

/// A status on one line.
pub fn status_line(st: &Status) -> String {
    let state = serde_json::to_value(st.state)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default();
    let force = st
        .force_n
        .map(|f| format!("{f:.1} N"))
        .unwrap_or_else(|| "no telemetry".into());
    let patient = st
        .patient_mass_kg
        .map(|m| format!("{m} kg"))
        .unwrap_or_else(|| "not entered".into());
    let mut s = format!(
        "state {state} · target {:.1} N · setpoint {:.1} N · force {force} · rate {} N/s · \
         patient {patient} · fall limit {:.1} cm",
        st.target_n,
        st.setpoint_n,
        st.rate_n_per_s,
        st.fall_limit_m * 100.0
    );
    if !st.fall_limit_armed {
        s.push_str(" (off: sit allowed)");
    } else if let Some(f) = st.fall_fraction {
        s.push_str(&format!(" ({:.0} % of it)", f * 100.0));
    }
    s.push_str(&format!(" · falls arrested {}", st.falls_arrested));
    if let Some(c) = &st.controller {
        s.push_str(&format!(" · controller {c}"));
    }
    if let Some(p) = &st.profile {
        s.push_str(&format!(" · profile {p}"));
    }
    let fl = bws_messages::flags::names(st.loop_flags);
    if !fl.is_empty() {
        s.push_str(&format!(" · loop flags {}", fl.join(",")));
    }
    if let Some(f) = &st.fault {
        s.push_str(&format!(" · FAULT: {f}"));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A session that talks to nobody but itself (peer, no endpoints, no scouting).
    async fn alone() -> zenoh::Session {
        let z = bws_bus::ZenohConfig {
            mode: "peer".into(),
            listen: vec![],
            connect: vec![],
            multicast_scouting: false,
            identity: None,
        };
        bws_bus::open(&z).await.expect("session")
    }

    fn reply_json() -> Vec<u8> {
        serde_json::to_vec(&serde_json::json!({
            "version": 1, "accepted": true, "reason": null, "message": "ramp 40 N/s",
            "status": {"version": 1, "unit": "late", "state": "idle", "target_n": 0.0,
                "setpoint_n": 0.0, "force_n": null, "rate_n_per_s": 40.0,
                "patient_mass_kg": 75.0, "fault": null, "controller": "twodof",
                "loop_flags": 0}
        }))
        .expect("json")
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_silent_supervisor_is_unreachable_not_a_bad_reply() {
        let s = alone().await;
        // Keeps every query open and never answers: Zenoh times each one out.
        let held = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let h = held.clone();
        let q = s
            .declare_queryable(keys::command("lonely"))
            .callback(move |q| h.lock().expect("lock").push(q))
            .await
            .expect("queryable");
        let c = Client::on_session(s.clone(), "lonely", "t", Duration::from_millis(1500));
        let e = c.send(Command::Start {}).await.expect_err("no answer");
        assert!(matches!(e, ClientError::Unreachable { .. }), "{e}");
        assert!(
            held.lock().expect("lock").len() >= 2,
            "sent again after a timeout"
        );
        drop(q);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_late_reply_is_asked_for_again_under_the_same_id() {
        let s = alone().await;
        let ids = std::sync::Arc::new(std::sync::Mutex::new(Vec::<String>::new()));
        let seen = ids.clone();
        let q = s
            .declare_queryable(keys::command("late"))
            .callback(move |q| {
                let body: serde_json::Value = q
                    .payload()
                    .and_then(|p| serde_json::from_slice(&p.to_bytes()).ok())
                    .unwrap_or_default();
                let mut ids = seen.lock().expect("lock");
                ids.push(body["request_id"].as_str().unwrap_or("").to_string());
                // The first attempt's reply is lost; the second is answered.
                if ids.len() >= 2 {
                    let key = q.key_expr().clone().into_owned();
                    tokio::spawn(async move {
                        let _ = q.reply(key, reply_json()).await;
                    });
                }
            })
            .await
            .expect("queryable");
        let c = Client::on_session(s.clone(), "late", "t", Duration::from_secs(5));
        let r = c
            .send(Command::SetRamp { rate_n_per_s: 40.0 })
            .await
            .expect("answered");
        assert!(r.accepted && r.message == "ramp 40 N/s", "{r:?}");
        let ids = ids.lock().expect("lock").clone();
        assert_eq!(ids.len(), 2, "{ids:?}");
        assert!(
            !ids[0].is_empty() && ids[0] == ids[1],
            "one id for both attempts: {ids:?}"
        );
        drop(q);
    }

    #[test]
    fn quantities_as_typed() {
        assert_eq!(parse_support("250N"), Ok(Support::Newtons(250.0)));
        assert_eq!(parse_support(" 250 n"), Ok(Support::Newtons(250.0)));
        assert_eq!(parse_support("250"), Ok(Support::Newtons(250.0)));
        assert_eq!(parse_support("30%"), Ok(Support::Percent(30.0)));
        assert_eq!(parse_support("12.5 %"), Ok(Support::Percent(12.5)));
        for bad in ["250kg", "N", "", "30%%", "nan", "inf%"] {
            let e = parse_support(bad).expect_err(bad);
            assert!(e.contains("250N"), "{e}");
        }
        assert_eq!(parse_rate("50N/s"), Ok(50.0));
        assert_eq!(parse_rate("50"), Ok(50.0));
        assert!(parse_rate("50N").is_err());
        assert_eq!(parse_mass("75kg"), Ok(75.0));
        assert!(parse_mass("75lb").is_err());
        assert_eq!(parse_force("20N"), Ok(20.0));
    }

    #[test]
    fn support_commands_in_newtons_or_percent() {
        assert_eq!(
            serde_json::to_value(support_command(Support::Percent(30.0))).expect("json"),
            serde_json::json!({"command": "set_support", "percent_bw": 30.0})
        );
    }
}
