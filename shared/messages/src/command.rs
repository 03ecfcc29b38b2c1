//! The therapist protocol as types: what a client sends on `bws/<unit>/supervisor/command`.
//!
//! One JSON object: `version`, optional `client` and `request_id`, and the command's own
//! fields, tagged by `"command"` ([`Command`], unknown fields denied):
//!
//! ```
//! use bws_messages::command::{Command, Request};
//! let r = Request::new(Command::SetSupport { force_n: Some(250.0), percent_bw: None })
//!     .from_client("ui-3");
//! let text = r.to_json().to_string();
//! assert_eq!(Request::parse(text.as_bytes()).expect("parses"), r);
//! ```
//!
//! [`Request::parse`] checks the structure (version, types, unknown fields, unknown command)
//! and says what is wrong in a [`ParseError`] with the protocol's reason code; limits that
//! depend on the configuration (the support range, the rates) are the supervisor's to check.

use crate::PROTOCOL_VERSION;
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

/// Largest accepted request, bytes.
pub const MAX_REQUEST_BYTES: usize = 4096;

/// The shape of a setpoint profile.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ProfileShape {
    /// A sine (`frequency_hz`).
    Sine,
    /// A linear chirp (`f0_hz` to `f1_hz`).
    Chirp,
    /// An identification excitation: equal lines at every multiple of `f0_hz` up to `f1_hz`
    /// (Schroeder phases, `amplitude_n` its peak); also in idle, at the pretension.
    Multisine,
}

/// A therapist command, tagged by `"command"`. Commands without fields are written `Start {}`
/// so that unknown fields are denied for them too (serde accepts any field on a unit variant).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "command", rename_all = "snake_case", deny_unknown_fields)]
pub enum Command {
    /// Support target: exactly one of `force_n` (N) or `percent_bw` (% of body weight).
    SetSupport {
        /// N.
        #[serde(
            default,
            deserialize_with = "number",
            skip_serializing_if = "Option::is_none"
        )]
        force_n: Option<f64>,
        /// % of the patient's body weight.
        #[serde(
            default,
            deserialize_with = "number",
            skip_serializing_if = "Option::is_none"
        )]
        percent_bw: Option<f64>,
    },
    /// Setpoint rate, N/s.
    SetRamp {
        /// N/s.
        rate_n_per_s: f64,
    },
    /// Patient mass (between sessions), kg.
    SetPatient {
        /// kg.
        mass_kg: f64,
    },
    /// The fall limit: how far below the standing height the harness may go before the
    /// loop holds it, m (within `fall.min_limit_m..=fall.max_limit_m`).
    SetFallLimit {
        /// m.
        limit_m: f64,
    },
    /// Let the patient sit down: the fall limit is off (the motion test stays on) until the
    /// next `set_fall_limit` or session.
    AllowSit {},
    /// Pretension, then ramp to the support target.
    Start {},
    /// Ramp down to the pretension (or, after a fall, end the session once lowered).
    Stop {},
    /// Emergency stop: the winch holds.
    Estop {},
    /// Clear a fault or emergency stop, resuming from the measured force.
    Reset {},
    /// The supervisor's status.
    Status {},
    /// A sine or chirp on the setpoint around the target (while supporting), or a multisine
    /// identification excitation (while supporting, or idle at the pretension).
    StartProfile {
        /// Sine or chirp.
        shape: ProfileShape,
        /// Amplitude, N.
        amplitude_n: f64,
        /// Length, s.
        duration_s: f64,
        /// Raised-cosine fade in and out, s (default min(1 s, duration / 4)).
        #[serde(
            default,
            deserialize_with = "number",
            skip_serializing_if = "Option::is_none"
        )]
        taper_s: Option<f64>,
        /// Sine frequency, Hz (sine only).
        #[serde(
            default,
            deserialize_with = "number",
            skip_serializing_if = "Option::is_none"
        )]
        frequency_hz: Option<f64>,
        /// Chirp start frequency, Hz (chirp only).
        #[serde(
            default,
            deserialize_with = "number",
            skip_serializing_if = "Option::is_none"
        )]
        f0_hz: Option<f64>,
        /// Chirp end frequency, Hz (chirp only).
        #[serde(
            default,
            deserialize_with = "number",
            skip_serializing_if = "Option::is_none"
        )]
        f1_hz: Option<f64>,
    },
    /// End the running profile.
    StopProfile {},
    /// Change the loop's controller (idle only); unset parameters keep the configured ones.
    SetController {
        /// `twodof` or `pid`.
        kind: crate::ControllerKind,
        /// 2-DOF weight ρ.
        #[serde(
            default,
            deserialize_with = "number",
            skip_serializing_if = "Option::is_none"
        )]
        rho: Option<f64>,
        /// 2-DOF weight λ.
        #[serde(
            default,
            deserialize_with = "number",
            skip_serializing_if = "Option::is_none"
        )]
        lambda: Option<f64>,
        /// 2-DOF weight κ.
        #[serde(
            default,
            deserialize_with = "number",
            skip_serializing_if = "Option::is_none"
        )]
        kappa: Option<f64>,
        /// PID proportional gain.
        #[serde(
            default,
            deserialize_with = "number",
            skip_serializing_if = "Option::is_none"
        )]
        kp: Option<f64>,
        /// PID integral gain.
        #[serde(
            default,
            deserialize_with = "number",
            skip_serializing_if = "Option::is_none"
        )]
        ki: Option<f64>,
        /// PID derivative gain.
        #[serde(
            default,
            deserialize_with = "number",
            skip_serializing_if = "Option::is_none"
        )]
        kd: Option<f64>,
        /// PID derivative filter, rad/s.
        #[serde(
            default,
            deserialize_with = "number",
            skip_serializing_if = "Option::is_none"
        )]
        n_rad_s: Option<f64>,
    },
    /// After a fall: lower the caught patient, m/s.
    Lower {
        /// m/s.
        rate_m_per_s: f64,
    },
    /// After a fall, the patient standing again: back to the support target.
    Resume {},
}

impl Command {
    /// A controller change to `kind` with the configured parameters (no override set).
    pub fn set_controller(kind: crate::ControllerKind) -> Command {
        Command::SetController {
            kind,
            rho: None,
            lambda: None,
            kappa: None,
            kp: None,
            ki: None,
            kd: None,
            n_rad_s: None,
        }
    }

    /// Every command's wire name.
    pub const NAMES: [&'static str; 15] = [
        "allow_sit",
        "set_support",
        "set_ramp",
        "set_patient",
        "set_fall_limit",
        "start",
        "stop",
        "estop",
        "reset",
        "status",
        "start_profile",
        "stop_profile",
        "set_controller",
        "lower",
        "resume",
    ];

    /// The command's wire name.
    pub fn name(&self) -> &'static str {
        match self {
            Command::SetSupport { .. } => "set_support",
            Command::SetRamp { .. } => "set_ramp",
            Command::SetPatient { .. } => "set_patient",
            Command::SetFallLimit { .. } => "set_fall_limit",
            Command::AllowSit {} => "allow_sit",
            Command::Start {} => "start",
            Command::Stop {} => "stop",
            Command::Estop {} => "estop",
            Command::Reset {} => "reset",
            Command::Status {} => "status",
            Command::StartProfile { .. } => "start_profile",
            Command::StopProfile {} => "stop_profile",
            Command::SetController { .. } => "set_controller",
            Command::Lower { .. } => "lower",
            Command::Resume {} => "resume",
        }
    }
}

/// An optional number that, when present, must be a number: `null` is not a way to leave it
/// out (an absent field is `None` through `default`).
fn number<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<f64>, D::Error> {
    f64::deserialize(d).map(Some)
}

/// A request: the command and who sends it.
#[derive(Debug, Clone, PartialEq)]
pub struct Request {
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// The client's self-declared name (what the audit records).
    pub client: Option<String>,
    /// Makes a retransmission safe: the same client and id with the same command is answered
    /// from the supervisor's reply cache, not executed again.
    pub request_id: Option<String>,
    /// The command.
    pub command: Command,
}

/// Why a request is not one (or, in the supervisor, why a command was refused), with the
/// protocol's reason code.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ParseError {
    /// `malformed`, `unsupported_version` or `unknown_command` from the parser; any
    /// [`crate::Reason`] from the supervisor.
    pub reason: crate::Reason,
    /// What is wrong, naming the field.
    pub message: String,
}

fn malformed(message: impl Into<String>) -> ParseError {
    ParseError {
        reason: crate::Reason::Malformed,
        message: message.into(),
    }
}

fn kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

/// An optional identifier field: a string of up to 64 printable ASCII characters.
fn short_text(obj: &mut Map<String, Value>, key: &str) -> Result<Option<String>, ParseError> {
    match obj.remove(key) {
        None => Ok(None),
        Some(Value::String(s)) if s.len() <= 64 && s.chars().all(|c| c.is_ascii_graphic()) => {
            Ok(Some(s))
        }
        Some(_) => Err(malformed(format!(
            "\"{key}\" must be a string of up to 64 printable ASCII characters"
        ))),
    }
}

/// serde names the field of a missing or unknown field, not of a wrong type ("invalid type:
/// string \"250\", expected f64"): the field whose removal changes the error is the one.
fn name_the_field(obj: &Map<String, Value>, message: &str) -> String {
    let message = message.replace('`', "\"");
    if message.starts_with("unknown field") || message.starts_with("missing field") {
        return message;
    }
    let culprit = obj.keys().filter(|k| k.as_str() != "command").find(|k| {
        let mut rest = obj.clone();
        rest.remove(k.as_str());
        match serde_json::from_value::<Command>(Value::Object(rest)) {
            Ok(_) => true,
            Err(e) => e.to_string().replace('`', "\"") != message,
        }
    });
    match culprit {
        Some(k) => format!("\"{k}\": {message}"),
        None => message.to_string(),
    }
}

impl Request {
    /// A request of this protocol version, anonymous, without an id.
    pub fn new(command: Command) -> Self {
        Request {
            version: PROTOCOL_VERSION,
            client: None,
            request_id: None,
            command,
        }
    }

    /// The same request from `client`.
    pub fn from_client(mut self, client: impl Into<String>) -> Self {
        self.client = Some(client.into());
        self
    }

    /// The same request with a `request_id`.
    pub fn with_id(mut self, id: impl Into<String>) -> Self {
        self.request_id = Some(id.into());
        self
    }

    /// The wire form: one JSON object.
    pub fn to_json(&self) -> Value {
        let mut v = serde_json::to_value(&self.command).unwrap_or(Value::Null);
        if let Value::Object(obj) = &mut v {
            obj.insert("version".into(), self.version.into());
            if let Some(c) = &self.client {
                obj.insert("client".into(), c.clone().into());
            }
            if let Some(id) = &self.request_id {
                obj.insert("request_id".into(), id.clone().into());
            }
        }
        v
    }

    /// Parses one request, checking its structure; the error names what is wrong.
    pub fn parse(bytes: &[u8]) -> Result<Request, ParseError> {
        if bytes.len() > MAX_REQUEST_BYTES {
            return Err(malformed(format!(
                "request of {} bytes exceeds {MAX_REQUEST_BYTES}",
                bytes.len()
            )));
        }
        let v: Value =
            serde_json::from_slice(bytes).map_err(|e| malformed(format!("not valid JSON: {e}")))?;
        let Value::Object(mut obj) = v else {
            return Err(malformed(format!(
                "a request must be a JSON object, not {}",
                kind(&v)
            )));
        };
        match obj.remove("version") {
            Some(Value::Number(n)) if n.as_u64() == Some(PROTOCOL_VERSION as u64) => {}
            Some(other) => {
                return Err(ParseError {
                    reason: crate::Reason::UnsupportedVersion,
                    message: format!("\"version\" must be {PROTOCOL_VERSION}, got {other}"),
                })
            }
            None => return Err(malformed("missing field \"version\"")),
        }
        let client = short_text(&mut obj, "client")?;
        let request_id = short_text(&mut obj, "request_id")?;
        match obj.get("command") {
            Some(Value::String(s)) if Command::NAMES.contains(&s.as_str()) => {}
            Some(Value::String(s)) => {
                return Err(ParseError {
                    reason: crate::Reason::UnknownCommand,
                    message: format!(
                        "unknown command \"{s}\"; known: {}",
                        Command::NAMES.join(", ")
                    ),
                })
            }
            Some(other) => {
                return Err(malformed(format!(
                    "\"command\" must be a string, not {}",
                    kind(other)
                )))
            }
            None => return Err(malformed("missing field \"command\"")),
        }
        let command: Command = match serde_json::from_value(Value::Object(obj.clone())) {
            Ok(c) => c,
            Err(e) => return Err(malformed(name_the_field(&obj, &e.to_string()))),
        };
        Ok(Request {
            version: PROTOCOL_VERSION,
            client,
            request_id,
            command,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<Request, ParseError> {
        Request::parse(s.as_bytes())
    }

    #[test]
    fn every_command_goes_there_and_back() {
        let all = [
            Command::SetSupport {
                force_n: Some(250.0),
                percent_bw: None,
            },
            Command::SetSupport {
                force_n: None,
                percent_bw: Some(30.0),
            },
            Command::SetRamp { rate_n_per_s: 40.0 },
            Command::SetPatient { mass_kg: 75.0 },
            Command::Start {},
            Command::Stop {},
            Command::Estop {},
            Command::Reset {},
            Command::Status {},
            Command::StartProfile {
                shape: ProfileShape::Chirp,
                amplitude_n: 2.0,
                duration_s: 10.0,
                taper_s: Some(1.0),
                frequency_hz: None,
                f0_hz: Some(0.0),
                f1_hz: Some(2.0),
            },
            Command::StopProfile {},
            Command::SetController {
                kind: crate::ControllerKind::Pid,
                rho: None,
                lambda: None,
                kappa: None,
                kp: Some(0.08),
                ki: None,
                kd: None,
                n_rad_s: None,
            },
            Command::Lower { rate_m_per_s: 0.05 },
            Command::Resume {},
        ];
        for c in all {
            let r = Request::new(c.clone()).from_client("t").with_id("1");
            let text = r.to_json().to_string();
            assert_eq!(parse(&text), Ok(r), "{text}");
            assert!(Command::NAMES.contains(&c.name()));
        }
    }

    #[test]
    fn the_readme_examples_parse() {
        for s in [
            r#"{"version": 1, "client": "ui-3", "command": "set_support", "force_n": 250}"#,
            r#"{"version": 1, "command": "start"}"#,
            r#"{"version": 1, "command": "start_profile", "shape": "sine", "amplitude_n": 20, "frequency_hz": 0.5, "duration_s": 10}"#,
            r#"{"version": 1, "command": "set_controller", "kind": "pid", "kp": 0.08, "ki": 5e-6, "kd": 0.0091}"#,
            r#"{"version": 1, "command": "lower", "rate_m_per_s": 0.05}"#,
        ] {
            parse(s).unwrap_or_else(|e| panic!("{s}: {e:?}"));
        }
    }

    #[test]
    fn bad_requests_say_what_is_wrong() {
        for (s, reason, says) in [
            (r#"{"command": "start"}"#, "malformed", "version"),
            (
                r#"{"version": 2, "command": "start"}"#,
                "unsupported_version",
                "2",
            ),
            (
                r#"{"version": 1, "command": "jump"}"#,
                "unknown_command",
                "jump",
            ),
            (r#"{"version": 1, "command": 3}"#, "malformed", "command"),
            (r#"{"version": 1}"#, "malformed", "command"),
            (
                r#"{"version": 1, "command": "start", "x": 1}"#,
                "malformed",
                "x",
            ),
            (
                r#"{"version": 1, "command": "set_ramp"}"#,
                "malformed",
                "rate_n_per_s",
            ),
            (
                r#"{"version": 1, "command": "set_ramp", "rate_n_per_s": "fast"}"#,
                "malformed",
                "string",
            ),
            (
                r#"{"version": 1, "command": "set_support", "force_nn": 3}"#,
                "malformed",
                "force_nn",
            ),
            (
                r#"{"version": 1, "client": 7, "command": "start"}"#,
                "malformed",
                "client",
            ),
            (r#"[1]"#, "malformed", "object"),
            (
                r#"{"version": 1, "command": "start_profile", "shape": "square", "amplitude_n": 1, "duration_s": 1}"#,
                "malformed",
                "square",
            ),
        ] {
            let e = parse(s).expect_err(s);
            assert_eq!(e.reason.as_str(), reason, "{s}: {e:?}");
            assert!(e.message.contains(says), "{s}: {}", e.message);
        }
        let big = format!(
            r#"{{"version": 1, "command": "status", "client": "{}"}}"#,
            "a".repeat(5000)
        );
        assert!(parse(&big).expect_err("big").message.contains("exceeds"));
    }
}
