//! # bws-messages: the wire protocol between bws services
//!
//! Plain serde structs, encoded as JSON so that any Zenoh client in any language can read and
//! write them, each carrying [`PROTOCOL_VERSION`]. No library types (nalgebra, zenoh) appear
//! here. All keys start with `bws/<unit>/`.
//!
//! Key expressions are built by [`keys`]; every key, its direction and its payload is listed
//! once, in `docs/protocol.md` ("Zenoh key expressions and payloads"), which a test here keeps
//! complete. The payloads are grouped by the direction of their traffic: [`telemetry`] (control
//! loop → everyone), [`control`] (supervisor → control loop), [`session`] (supervisor →
//! everyone), [`world`] (anyone → the simulated world), [`command`] (therapist → supervisor)
//! and [`io`] (the I/O node's binary frames, node ↔ loop); their types are re-exported here.
//!
//! Setpoints, heartbeats and the loop's reset carry the supervisor's session `epoch` (a number
//! each supervisor draws at start). The loop follows one epoch at a time: it takes a new one
//! only from a heartbeat, and only once the followed epoch's heartbeats have stopped for
//! `loop.heartbeat_timeout_ms`; setpoints and resets of any other epoch are ignored and
//! counted. Within the epoch a setpoint's `seq` must be newer than the last one and at most
//! [`MAX_SEQ_STEP`] ahead of it, so no sequence number, however large, locks anyone out.
//! An emergency stop is honoured from anyone: holding the cable is the safe reaction.

pub mod command;
pub mod control;
pub mod flags;
pub mod io;
pub mod keys;
pub mod session;
pub mod telemetry;
pub mod world;

pub use control::*;
pub use session::*;
pub use telemetry::*;
pub use world::*;

use serde::{Deserialize, Serialize};

/// Version of every payload in this crate; receivers reject other versions.
pub const PROTOCOL_VERSION: u32 = 1;

/// Which controller runs: the paper's 2-DOF controller or the PID baseline. Written `"twodof"`
/// (also accepted: `"2dof"`) or `"pid"` on the wire, in configuration and on command lines; the
/// one type for it everywhere.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ControllerKind {
    /// The paper's 2-DOF controller.
    #[default]
    #[serde(alias = "2dof")]
    TwoDof,
    /// The PID baseline.
    Pid,
}

impl ControllerKind {
    /// Both, in the order reports list them.
    pub const ALL: [ControllerKind; 2] = [ControllerKind::TwoDof, ControllerKind::Pid];

    /// The wire name.
    pub fn name(self) -> &'static str {
        match self {
            ControllerKind::TwoDof => "twodof",
            ControllerKind::Pid => "pid",
        }
    }
}

impl std::fmt::Display for ControllerKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for ControllerKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "twodof" | "2dof" => Ok(ControllerKind::TwoDof),
            "pid" => Ok(ControllerKind::Pid),
            _ => Err(format!("{s:?}: must be \"twodof\" or \"pid\"")),
        }
    }
}

/// Largest step of a setpoint's `seq` over the last accepted one that the loop accepts
/// (20 s of setpoints at 500 Hz); a larger one is ignored and does not move the window.
pub const MAX_SEQ_STEP: u64 = 10_000;

/// Decodes a JSON payload and checks its version.
pub fn decode<T: for<'de> Deserialize<'de> + Versioned>(bytes: &[u8]) -> Result<T, String> {
    let v: T = serde_json::from_slice(bytes).map_err(|e| format!("malformed payload: {e}"))?;
    if v.version() != PROTOCOL_VERSION {
        return Err(format!(
            "protocol version {} is not the supported {PROTOCOL_VERSION}",
            v.version()
        ));
    }
    Ok(v)
}

/// Encodes a payload as JSON.
pub fn encode<T: Serialize>(v: &T) -> Vec<u8> {
    serde_json::to_vec(v).unwrap_or_default()
}

/// What a lifecycle line says.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Lifecycle {
    /// The service is up: its subscriptions and signal handlers are in place.
    Ready,
    /// The service has stopped cleanly (its closing report).
    Stopped,
}

/// The one JSON line a service prints on stdout when it is up (`ready`, which launchers and
/// tests wait for) and, for some, when it stops (`stopped`, with a closing report): the event,
/// the service, its unit and process id, and what is particular to it (`details`, flattened:
/// the control loop's `rate_hz`, `rt` grant and `state`, the supervisor's `epoch`, the
/// viewer's `recording` ...).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ServiceLine {
    /// Ready or stopped.
    pub event: Lifecycle,
    /// `control-loop`, `supervisor`, `viewer`, `router`, `bws-up`.
    pub service: String,
    /// The unit served, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub unit: Option<String>,
    /// The process id.
    pub pid: u32,
    /// The rest of the line.
    #[serde(flatten)]
    pub details: serde_json::Map<String, serde_json::Value>,
}

impl ServiceLine {
    /// A line of this process for `service`; `details` must be a JSON object (anything else is
    /// left out).
    pub fn new(
        event: Lifecycle,
        service: &str,
        unit: Option<&str>,
        details: serde_json::Value,
    ) -> Self {
        ServiceLine {
            event,
            service: service.to_string(),
            unit: unit.map(str::to_string),
            pid: std::process::id(),
            details: match details {
                serde_json::Value::Object(m) => m,
                _ => serde_json::Map::new(),
            },
        }
    }
}

/// Payloads with a protocol version.
pub trait Versioned {
    /// The payload's version field.
    fn version(&self) -> u32;
}

macro_rules! versioned {
    ($($t:ty),*) => { $(impl Versioned for $t { fn version(&self) -> u32 { self.version } })* };
}
versioned!(
    SampleBatch,
    LoopStats,
    Setpoint,
    Heartbeat,
    ControllerRequest,
    ControllerReply,
    PatientCommand,
    LoopCommand,
    LowerCommand,
    SimFault,
    Status,
    CommandReply,
    AuditEvent
);

#[cfg(test)]
mod tests {
    use super::*;

    /// The key table lives in one place, docs/protocol.md: it must name every key this crate
    /// builds (a key added here and not there fails this test).
    #[test]
    fn the_documented_key_table_lists_every_key() {
        let doc = include_str!("../../../docs/protocol.md");
        let u = "<unit>";
        let every = [
            keys::samples(u),
            keys::stats(u),
            keys::setpoint(u),
            keys::heartbeat(u),
            keys::controller(u),
            keys::patient(u),
            keys::sim_fault(u),
            keys::sim_truth(u),
            keys::loop_reset(u),
            keys::loop_estop(u),
            keys::loop_lower(u),
            keys::command(u),
            keys::status(u),
            keys::events(u),
            io::reading_key(u),
            io::command_key(u),
        ];
        for k in every {
            assert!(
                doc.contains(&format!("`{k}`")),
                "docs/protocol.md does not list {k}"
            );
        }
    }

    #[test]
    fn a_reason_is_its_snake_case_name_and_an_unknown_one_is_other() {
        for r in [
            Reason::Malformed,
            Reason::LimitExceeded,
            Reason::RequestIdReused,
            Reason::Busy,
        ] {
            let text = serde_json::to_string(&r).expect("json");
            assert_eq!(text, format!("\"{}\"", r.as_str()));
            assert_eq!(serde_json::from_str::<Reason>(&text).expect("back"), r);
        }
        assert_eq!(
            serde_json::from_str::<Reason>("\"overheated\"").expect("other"),
            Reason::Other
        );
    }

    #[test]
    fn a_controller_kind_has_one_spelling_out_and_two_in() {
        for k in ControllerKind::ALL {
            let text = serde_json::to_string(&k).expect("json");
            assert_eq!(text, format!("\"{}\"", k.name()));
            assert_eq!(
                serde_json::from_str::<ControllerKind>(&text).expect("back"),
                k
            );
            assert_eq!(k.name().parse::<ControllerKind>(), Ok(k));
        }
        assert_eq!(
            serde_json::from_str::<ControllerKind>("\"2dof\"").ok(),
            Some(ControllerKind::TwoDof)
        );
        assert_eq!("2dof".parse::<ControllerKind>(), Ok(ControllerKind::TwoDof));
        let e = "lqr".parse::<ControllerKind>().expect_err("lqr");
        assert!(
            e.contains("lqr") && e.contains("twodof") && e.contains("pid"),
            "{e}"
        );
        assert!(serde_json::from_str::<ControllerKind>("\"PID\"").is_err());
    }

    #[test]
    fn round_trip_and_version_check() {
        let s = Setpoint {
            version: PROTOCOL_VERSION,
            epoch: 9,
            seq: 3,
            force_n: 220.5,
        };
        let back: Setpoint = decode(&encode(&s)).expect("decode");
        assert_eq!(back, s);
        let old = br#"{"version":0,"seq":1,"force_n":1.0}"#;
        assert!(decode::<Setpoint>(old)
            .expect_err("version")
            .contains("version"));
        assert!(decode::<Setpoint>(b"{")
            .expect_err("malformed")
            .contains("malformed"));
        assert_eq!(keys::samples("u1"), "bws/u1/loop/samples");
        assert_eq!(
            flags::names(flags::SENSOR_FAULT | flags::SATURATED),
            vec!["sensor_fault", "saturated"]
        );
        // A caught patient's own flags do not stop the arrest; a sensor fault and an e-stop do.
        assert_eq!(flags::stopping_arrest(flags::FALL_HELD), None);
        assert_eq!(
            flags::stopping_arrest(flags::FALL_HELD | flags::SENSOR_FAULT | flags::ESTOP)
                .as_deref(),
            Some("sensor_fault, estop")
        );
        let json = serde_json::to_string(&LoopState::MotorStopped).expect("json");
        assert_eq!(json, "\"motor_stopped\"");
    }
}
