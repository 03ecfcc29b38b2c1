//! Parsing therapist commands: JSON in, a typed [`Command`] out, or a [`Rejection`] that says
//! exactly what is wrong. Every field is checked; unknown fields, wrong types, missing fields
//! and out-of-range numbers are rejected, never clamped.
//!
//! ```json
//! {"version": 1, "client": "ui-3", "command": "set_support", "force_n": 250}
//! {"version": 1, "command": "set_support", "percent_bw": 30}
//! {"version": 1, "command": "set_ramp", "rate_n_per_s": 40}
//! {"version": 1, "command": "set_patient", "mass_kg": 75}
//! {"version": 1, "command": "start"}   // also: stop, estop, reset, status, stop_profile
//! {"version": 1, "command": "start_profile", "shape": "sine", "amplitude_n": 20, "frequency_hz": 0.5, "duration_s": 10}
//! {"version": 1, "command": "start_profile", "shape": "chirp", "amplitude_n": 2, "f0_hz": 0, "f1_hz": 2, "duration_s": 10, "taper_s": 1}
//! {"version": 1, "command": "set_controller", "kind": "pid", "kp": 0.08, "ki": 5e-6, "kd": 0.0091}
//! {"version": 1, "command": "lower", "rate_m_per_s": 0.05}   // after a fall
//! {"version": 1, "command": "resume"}                        // after a fall, the patient standing
//! ```

use crate::profile::{Profile, Shape};
use bws_messages::{ControllerRequest, PROTOCOL_VERSION};
use serde_json::{Map, Value};

/// A validated-in-form command (limits are checked by the state machine, which knows them).
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    /// Support target as force, N.
    SetSupportN(f64),
    /// Support target as % of the patient's body weight.
    SetSupportPct(f64),
    /// Setpoint rate, N/s.
    SetRamp(f64),
    /// Patient mass, kg.
    SetPatient(f64),
    /// Pretension, then ramp to the support target.
    Start,
    /// Ramp down to the pretension.
    Stop,
    /// Emergency stop.
    EStop,
    /// Reset after a fault or emergency stop.
    Reset,
    /// Change the loop's controller (idle only).
    SetController(ControllerRequest),
    /// Report status.
    Status,
    /// Run a sine or chirp on the setpoint around the support target.
    StartProfile(Profile),
    /// End the running profile (the setpoint glides back to the target).
    StopProfile,
    /// After a fall: lower the caught patient at this rate, m/s.
    Lower(f64),
    /// After a fall, the patient standing again: back to force control and the support target.
    Resume,
}

impl Command {
    /// The command's wire name.
    pub fn name(&self) -> &'static str {
        match self {
            Command::SetSupportN(_) | Command::SetSupportPct(_) => "set_support",
            Command::SetRamp(_) => "set_ramp",
            Command::SetPatient(_) => "set_patient",
            Command::Start => "start",
            Command::Stop => "stop",
            Command::EStop => "estop",
            Command::Reset => "reset",
            Command::SetController(_) => "set_controller",
            Command::Status => "status",
            Command::StartProfile(_) => "start_profile",
            Command::StopProfile => "stop_profile",
            Command::Lower(_) => "lower",
            Command::Resume => "resume",
        }
    }
}

/// Why a command was refused.
#[derive(Debug, Clone, PartialEq)]
pub struct Rejection {
    /// Machine-readable reason.
    pub reason: &'static str,
    /// Human sentence naming the field or limit.
    pub message: String,
}

/// Rejection helper.
pub fn reject(reason: &'static str, message: impl Into<String>) -> Rejection {
    Rejection {
        reason,
        message: message.into(),
    }
}

/// A parsed request: the command and the client's self-declared name.
#[derive(Debug, Clone, PartialEq)]
pub struct Request {
    /// The command.
    pub command: Command,
    /// `client` field, if given.
    pub client: Option<String>,
    /// `request_id` field, if given: a retransmission with the same client and id is answered
    /// with the first reply and not executed again (at-most-once commands over a lossy path).
    pub request_id: Option<String>,
}

fn number(obj: &Map<String, Value>, key: &str) -> Result<f64, Rejection> {
    match obj.get(key) {
        None => Err(reject("malformed", format!("missing field \"{key}\""))),
        Some(Value::Number(n)) => n
            .as_f64()
            .filter(|x| x.is_finite())
            .ok_or_else(|| reject("malformed", format!("\"{key}\" must be a finite number"))),
        Some(other) => Err(reject(
            "malformed",
            format!("\"{key}\" must be a number, not {}", kind(other)),
        )),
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

fn only(obj: &Map<String, Value>, allowed: &[&str]) -> Result<(), Rejection> {
    for k in obj.keys() {
        if !["version", "command", "client", "request_id"].contains(&k.as_str())
            && !allowed.contains(&k.as_str())
        {
            return Err(reject("malformed", format!("unknown field \"{k}\"")));
        }
    }
    Ok(())
}

/// An optional identifier field: a string of up to 64 printable ASCII characters.
fn short_text(obj: &Map<String, Value>, key: &str) -> Result<Option<String>, Rejection> {
    match obj.get(key) {
        None => Ok(None),
        Some(Value::String(s)) if s.len() <= 64 && s.chars().all(|c| c.is_ascii_graphic()) => {
            Ok(Some(s.clone()))
        }
        Some(_) => Err(reject(
            "malformed",
            format!("\"{key}\" must be a string of up to 64 printable ASCII characters"),
        )),
    }
}

/// Fields every `start_profile` takes besides its shape's own.
const PROFILE_FIELDS: [&str; 4] = ["shape", "amplitude_n", "duration_s", "taper_s"];

/// Largest accepted request, bytes.
pub const MAX_REQUEST_BYTES: usize = 4096;

/// Parses one request.
pub fn parse(bytes: &[u8]) -> Result<Request, Rejection> {
    if bytes.len() > MAX_REQUEST_BYTES {
        return Err(reject(
            "malformed",
            format!(
                "request of {} bytes exceeds {MAX_REQUEST_BYTES}",
                bytes.len()
            ),
        ));
    }
    let v: Value = serde_json::from_slice(bytes)
        .map_err(|e| reject("malformed", format!("not valid JSON: {e}")))?;
    let Value::Object(obj) = v else {
        return Err(reject(
            "malformed",
            format!("a request must be a JSON object, not {}", kind(&v)),
        ));
    };
    match obj.get("version") {
        Some(Value::Number(n)) if n.as_u64() == Some(PROTOCOL_VERSION as u64) => {}
        Some(other) => {
            return Err(reject(
                "unsupported_version",
                format!("\"version\" must be {PROTOCOL_VERSION}, got {other}"),
            ));
        }
        None => return Err(reject("malformed", "missing field \"version\"")),
    }
    let client = short_text(&obj, "client")?;
    let request_id = short_text(&obj, "request_id")?;
    let name = match obj.get("command") {
        Some(Value::String(s)) => s.as_str(),
        Some(other) => {
            return Err(reject(
                "malformed",
                format!("\"command\" must be a string, not {}", kind(other)),
            ))
        }
        None => return Err(reject("malformed", "missing field \"command\"")),
    };
    let command = match name {
        "set_support" => {
            only(&obj, &["force_n", "percent_bw"])?;
            match (obj.contains_key("force_n"), obj.contains_key("percent_bw")) {
                (true, false) => Command::SetSupportN(number(&obj, "force_n")?),
                (false, true) => Command::SetSupportPct(number(&obj, "percent_bw")?),
                _ => {
                    return Err(reject(
                        "malformed",
                        "set_support needs exactly one of \"force_n\" or \"percent_bw\"",
                    ))
                }
            }
        }
        "set_ramp" => {
            only(&obj, &["rate_n_per_s"])?;
            Command::SetRamp(number(&obj, "rate_n_per_s")?)
        }
        "set_patient" => {
            only(&obj, &["mass_kg"])?;
            Command::SetPatient(number(&obj, "mass_kg")?)
        }
        "lower" => {
            only(&obj, &["rate_m_per_s"])?;
            Command::Lower(number(&obj, "rate_m_per_s")?)
        }
        "start" | "stop" | "estop" | "reset" | "status" | "stop_profile" | "resume" => {
            only(&obj, &[])?;
            match name {
                "start" => Command::Start,
                "stop" => Command::Stop,
                "estop" => Command::EStop,
                "reset" => Command::Reset,
                "resume" => Command::Resume,
                "stop_profile" => Command::StopProfile,
                _ => Command::Status,
            }
        }
        "start_profile" => {
            let shape = match obj.get("shape") {
                Some(Value::String(s)) if s == "sine" => {
                    only(&obj, &[&PROFILE_FIELDS[..], &["frequency_hz"]].concat())?;
                    Shape::Sine {
                        hz: number(&obj, "frequency_hz")?,
                    }
                }
                Some(Value::String(s)) if s == "chirp" => {
                    only(&obj, &[&PROFILE_FIELDS[..], &["f0_hz", "f1_hz"]].concat())?;
                    Shape::Chirp {
                        f0_hz: number(&obj, "f0_hz")?,
                        f1_hz: number(&obj, "f1_hz")?,
                    }
                }
                _ => {
                    return Err(reject(
                        "malformed",
                        "start_profile needs \"shape\": \"sine\" or \"chirp\"",
                    ))
                }
            };
            let duration = number(&obj, "duration_s")?;
            let taper = if obj.contains_key("taper_s") {
                number(&obj, "taper_s")?
            } else {
                (duration / 4.0).min(1.0)
            };
            let p = Profile::new(shape, number(&obj, "amplitude_n")?, duration, taper)
                .map_err(|m| reject("malformed", m))?;
            Command::StartProfile(p)
        }
        "set_controller" => {
            let keys = [
                "kind", "rho", "lambda", "kappa", "kp", "ki", "kd", "n_rad_s",
            ];
            only(&obj, &keys)?;
            let kind_s = match obj.get("kind") {
                Some(Value::String(s)) if s == "twodof" || s == "pid" => s.clone(),
                _ => {
                    return Err(reject(
                        "malformed",
                        "set_controller needs \"kind\": \"twodof\" or \"pid\"",
                    ))
                }
            };
            let opt = |k: &str| -> Result<Option<f64>, Rejection> {
                if obj.contains_key(k) {
                    number(&obj, k).map(Some)
                } else {
                    Ok(None)
                }
            };
            Command::SetController(ControllerRequest {
                version: PROTOCOL_VERSION,
                kind: kind_s,
                rho: opt("rho")?,
                lambda: opt("lambda")?,
                kappa: opt("kappa")?,
                kp: opt("kp")?,
                ki: opt("ki")?,
                kd: opt("kd")?,
                n_rad_s: opt("n_rad_s")?,
            })
        }
        other => {
            let shown: String = other.chars().take(40).collect();
            return Err(reject(
                "unknown_command",
                format!("unknown command \"{shown}\""),
            ));
        }
    };
    Ok(Request {
        command,
        client,
        request_id,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(s: &str) -> Result<Command, Rejection> {
        parse(s.as_bytes()).map(|r| r.command)
    }

    #[test]
    fn good_commands() {
        assert_eq!(
            p(r#"{"version":1,"command":"set_support","force_n":250}"#),
            Ok(Command::SetSupportN(250.0))
        );
        assert_eq!(
            p(r#"{"version":1,"command":"set_support","percent_bw":30.5}"#),
            Ok(Command::SetSupportPct(30.5))
        );
        assert_eq!(
            p(r#"{"version":1,"command":"start","client":"ui"}"#),
            Ok(Command::Start)
        );
        assert_eq!(
            parse(br#"{"version":1,"command":"status","client":"ui-7"}"#).map(|r| r.client),
            Ok(Some("ui-7".into()))
        );
        assert_eq!(
            parse(br#"{"version":1,"command":"start","request_id":"ctl-1-9f"}"#)
                .map(|r| r.request_id),
            Ok(Some("ctl-1-9f".into()))
        );
        assert!(parse(br#"{"version":1,"command":"start","request_id":7}"#).is_err());
        assert_eq!(
            p(
                r#"{"version":1,"command":"start_profile","shape":"chirp","amplitude_n":2,"f0_hz":0,"f1_hz":2,"duration_s":10}"#
            ),
            Ok(Command::StartProfile(
                Profile::new(
                    Shape::Chirp {
                        f0_hz: 0.0,
                        f1_hz: 2.0
                    },
                    2.0,
                    10.0,
                    1.0
                )
                .expect("ok")
            ))
        );
        assert_eq!(
            p(r#"{"version":1,"command":"stop_profile"}"#),
            Ok(Command::StopProfile)
        );
        assert!(matches!(
            p(r#"{"version":1,"command":"set_controller","kind":"pid","kp":0.1}"#),
            Ok(Command::SetController(_))
        ));
    }

    #[test]
    fn hostile_commands_say_what_is_wrong() {
        for (s, reason, needle) in [
            ("{", "malformed", "not valid JSON"),
            ("[]", "malformed", "JSON object"),
            (r#"{"command":"start"}"#, "malformed", "version"),
            (
                r#"{"version":2,"command":"start"}"#,
                "unsupported_version",
                "version",
            ),
            (r#"{"version":1}"#, "malformed", "command"),
            (r#"{"version":1,"command":7}"#, "malformed", "string"),
            (
                r#"{"version":1,"command":"launch"}"#,
                "unknown_command",
                "launch",
            ),
            (
                r#"{"version":1,"command":"set_support","force_n":"250"}"#,
                "malformed",
                "force_n",
            ),
            (
                r#"{"version":1,"command":"set_support","force_n":1e400}"#,
                "malformed",
                "JSON",
            ),
            (
                r#"{"version":1,"command":"set_support","force_n":250,"percent_bw":30}"#,
                "malformed",
                "exactly one",
            ),
            (
                r#"{"version":1,"command":"set_support"}"#,
                "malformed",
                "exactly one",
            ),
            (
                r#"{"version":1,"command":"start","force_n":3}"#,
                "malformed",
                "unknown field",
            ),
            (
                r#"{"version":1,"command":"set_ramp","rate_n_per_s":null}"#,
                "malformed",
                "rate_n_per_s",
            ),
            (
                r#"{"version":1,"command":"start","client":"x\u0000y"}"#,
                "malformed",
                "client",
            ),
            (
                r#"{"version":1,"command":"set_controller","kind":"lqr"}"#,
                "malformed",
                "kind",
            ),
        ] {
            let e = p(s).expect_err(s);
            assert_eq!(e.reason, reason, "{s}: {e:?}");
            assert!(e.message.contains(needle), "{s}: {e:?}");
        }
        assert!(parse(&vec![b' '; MAX_REQUEST_BYTES + 1]).is_err());
        for (s, needle) in [
            (
                r#"{"version":1,"command":"start_profile","shape":"square"}"#,
                "shape",
            ),
            (
                r#"{"version":1,"command":"start_profile","shape":"sine","amplitude_n":5,"duration_s":10}"#,
                "frequency_hz",
            ),
            (
                r#"{"version":1,"command":"start_profile","shape":"sine","amplitude_n":5,"duration_s":10,"frequency_hz":0.5,"f1_hz":2}"#,
                "f1_hz",
            ),
            (
                r#"{"version":1,"command":"start_profile","shape":"chirp","amplitude_n":-5,"duration_s":10,"f0_hz":0,"f1_hz":2}"#,
                "amplitude_n",
            ),
        ] {
            let e = p(s).expect_err(s);
            assert_eq!(e.reason, "malformed", "{s}");
            assert!(e.message.contains(needle), "{s}: {e:?}");
        }
    }
}
