//! Parsing therapist commands: JSON in, a typed [`SessionCommand`] out, or a [`Rejection`] that says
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
use bws_messages::{ControllerRequest, Reason, PROTOCOL_VERSION};

/// A validated-in-form command (limits are checked by the state machine, which knows them).
#[derive(Debug, Clone, PartialEq)]
pub enum SessionCommand {
    /// Support target as force, N.
    SetSupportN(f64),
    /// Support target as % of the patient's body weight.
    SetSupportPct(f64),
    /// Setpoint rate, N/s.
    SetRamp(f64),
    /// Patient mass, kg.
    SetPatient(f64),
    /// The fall limit, m below the standing height.
    SetFallLimit(f64),
    /// Let the patient sit: the fall limit off until the next `set_fall_limit` or session.
    AllowSit,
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

impl SessionCommand {
    /// The command's wire name.
    pub fn name(&self) -> &'static str {
        match self {
            SessionCommand::SetSupportN(_) | SessionCommand::SetSupportPct(_) => "set_support",
            SessionCommand::SetRamp(_) => "set_ramp",
            SessionCommand::SetPatient(_) => "set_patient",
            SessionCommand::SetFallLimit(_) => "set_fall_limit",
            SessionCommand::AllowSit => "allow_sit",
            SessionCommand::Start => "start",
            SessionCommand::Stop => "stop",
            SessionCommand::EStop => "estop",
            SessionCommand::Reset => "reset",
            SessionCommand::SetController(_) => "set_controller",
            SessionCommand::Status => "status",
            SessionCommand::StartProfile(_) => "start_profile",
            SessionCommand::StopProfile => "stop_profile",
            SessionCommand::Lower(_) => "lower",
            SessionCommand::Resume => "resume",
        }
    }
}

/// Why a command was refused: the protocol's reason and a sentence naming the field or limit
/// (the same type the protocol's parser refuses with).
pub use bws_messages::command::ParseError as Rejection;

/// Rejection helper.
pub fn reject(reason: Reason, message: impl Into<String>) -> Rejection {
    Rejection {
        reason,
        message: message.into(),
    }
}

/// A parsed request: the command and the client's self-declared name.
#[derive(Debug, Clone, PartialEq)]
pub struct Request {
    /// The command.
    pub command: SessionCommand,
    /// `client` field, if given.
    pub client: Option<String>,
    /// `request_id` field, if given: a retransmission with the same client and id is answered
    /// with the first reply and not executed again (at-most-once commands over a lossy path).
    pub request_id: Option<String>,
}

/// Largest accepted request, bytes.
pub const MAX_REQUEST_BYTES: usize = bws_messages::command::MAX_REQUEST_BYTES;

/// The fields of a profile that its shape does not take.
fn not_for(shape: &str, fields: &[(&str, Option<f64>)]) -> Result<(), Rejection> {
    match fields.iter().find(|(_, v)| v.is_some()) {
        Some((k, _)) => Err(reject(
            Reason::Malformed,
            format!("unknown field \"{k}\" for a {shape} profile"),
        )),
        None => Ok(()),
    }
}

fn required(key: &str, v: Option<f64>) -> Result<f64, Rejection> {
    v.ok_or_else(|| reject(Reason::Malformed, format!("missing field \"{key}\"")))
}

/// Parses one request: its structure with the typed protocol of `bws_messages::command`, then
/// what the types do not say (exactly one support field, a valid profile, a controller kind).
/// Numbers need no finiteness check: JSON has no NaN or infinity, and serde_json refuses a
/// number out of `f64`'s range (`1e400`) as invalid JSON.
pub fn parse(bytes: &[u8]) -> Result<Request, Rejection> {
    use bws_messages::command::{Command as Wire, ProfileShape, Request as WireRequest};
    let r = WireRequest::parse(bytes)?;
    let command = match r.command {
        Wire::SetSupport {
            force_n,
            percent_bw,
        } => match (force_n, percent_bw) {
            (Some(f), None) => SessionCommand::SetSupportN(f),
            (None, Some(p)) => SessionCommand::SetSupportPct(p),
            _ => {
                return Err(reject(
                    Reason::Malformed,
                    "set_support needs exactly one of \"force_n\" or \"percent_bw\"",
                ))
            }
        },
        Wire::SetRamp { rate_n_per_s } => SessionCommand::SetRamp(rate_n_per_s),
        Wire::SetPatient { mass_kg } => SessionCommand::SetPatient(mass_kg),
        Wire::SetFallLimit { limit_m } => SessionCommand::SetFallLimit(limit_m),
        Wire::AllowSit {} => SessionCommand::AllowSit,
        Wire::Start {} => SessionCommand::Start,
        Wire::Stop {} => SessionCommand::Stop,
        Wire::Estop {} => SessionCommand::EStop,
        Wire::Reset {} => SessionCommand::Reset,
        Wire::Status {} => SessionCommand::Status,
        Wire::StopProfile {} => SessionCommand::StopProfile,
        Wire::Resume {} => SessionCommand::Resume,
        Wire::Lower { rate_m_per_s } => SessionCommand::Lower(rate_m_per_s),
        Wire::StartProfile {
            shape,
            amplitude_n,
            duration_s,
            taper_s,
            frequency_hz,
            f0_hz,
            f1_hz,
        } => {
            let shape = match shape {
                ProfileShape::Sine => {
                    not_for("sine", &[("f0_hz", f0_hz), ("f1_hz", f1_hz)])?;
                    Shape::Sine {
                        hz: required("frequency_hz", frequency_hz)?,
                    }
                }
                ProfileShape::Chirp => {
                    not_for("chirp", &[("frequency_hz", frequency_hz)])?;
                    Shape::Chirp {
                        f0_hz: required("f0_hz", f0_hz)?,
                        f1_hz: required("f1_hz", f1_hz)?,
                    }
                }
                ProfileShape::Multisine => {
                    not_for("multisine", &[("frequency_hz", frequency_hz)])?;
                    Shape::Multisine {
                        f0_hz: required("f0_hz", f0_hz)?,
                        f1_hz: required("f1_hz", f1_hz)?,
                    }
                }
            };
            let taper = taper_s.unwrap_or((duration_s / 4.0).min(1.0));
            let p = Profile::new(shape, amplitude_n, duration_s, taper)
                .map_err(|m| reject(Reason::Malformed, m))?;
            SessionCommand::StartProfile(p)
        }
        Wire::SetController {
            kind,
            rho,
            lambda,
            kappa,
            kp,
            ki,
            kd,
            n_rad_s,
        } => SessionCommand::SetController(ControllerRequest {
            version: PROTOCOL_VERSION,
            kind,
            rho,
            lambda,
            kappa,
            kp,
            ki,
            kd,
            n_rad_s,
        }),
    };
    Ok(Request {
        command,
        client: r.client,
        request_id: r.request_id,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(s: &str) -> Result<SessionCommand, Rejection> {
        parse(s.as_bytes()).map(|r| r.command)
    }

    #[test]
    fn good_commands() {
        assert_eq!(
            p(r#"{"version":1,"command":"set_support","force_n":250}"#),
            Ok(SessionCommand::SetSupportN(250.0))
        );
        assert_eq!(
            p(r#"{"version":1,"command":"set_support","percent_bw":30.5}"#),
            Ok(SessionCommand::SetSupportPct(30.5))
        );
        assert_eq!(
            p(r#"{"version":1,"command":"start","client":"ui"}"#),
            Ok(SessionCommand::Start)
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
                r#"{"version":1,"command":"start_profile","shape":"multisine","amplitude_n":3,"f0_hz":0.1,"f1_hz":8,"duration_s":40}"#
            ),
            Ok(SessionCommand::StartProfile(
                Profile::new(
                    Shape::Multisine {
                        f0_hz: 0.1,
                        f1_hz: 8.0
                    },
                    3.0,
                    40.0,
                    1.0
                )
                .expect("ok")
            ))
        );
        let e = p(
            r#"{"version":1,"command":"start_profile","shape":"multisine","amplitude_n":3,"f0_hz":0.1,"f1_hz":8,"frequency_hz":1,"duration_s":40}"#,
        )
        .expect_err("no frequency_hz for a multisine");
        assert!(e.message.contains("frequency_hz"), "{e:?}");
        assert_eq!(
            p(
                r#"{"version":1,"command":"start_profile","shape":"chirp","amplitude_n":2,"f0_hz":0,"f1_hz":2,"duration_s":10}"#
            ),
            Ok(SessionCommand::StartProfile(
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
            Ok(SessionCommand::StopProfile)
        );
        assert!(matches!(
            p(r#"{"version":1,"command":"set_controller","kind":"pid","kp":0.1}"#),
            Ok(SessionCommand::SetController(_))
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
            assert_eq!(e.reason.as_str(), reason, "{s}: {e:?}");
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
            assert_eq!(e.reason.as_str(), "malformed", "{s}");
            assert!(e.message.contains(needle), "{s}: {e:?}");
        }
    }
}
