//! `[console]`: the therapist's browser console (`bws console`): where it listens, who may log
//! in, how long a login lasts, how fast a browser may guess, and how fine the force trace is.

use crate::{invalid, pos, ConfigError};
use serde::Deserialize;
use std::net::SocketAddr;
use std::path::PathBuf;

/// `[console]` as written (every key optional: a configuration without the section gets the
/// defaults, and `bws console` then refuses to start without a users file).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[allow(missing_docs)]
pub struct RawConsole {
    pub listen: String,
    pub users_file: String,
    pub session_minutes: f64,
    pub login_attempts_per_minute: f64,
    pub trace_hz: f64,
}

impl Default for RawConsole {
    fn default() -> Self {
        RawConsole {
            listen: "127.0.0.1:8480".into(),
            users_file: String::new(),
            session_minutes: 480.0,
            login_attempts_per_minute: 5.0,
            trace_hz: 50.0,
        }
    }
}

/// Validated `[console]`.
#[derive(Debug, Clone, PartialEq)]
pub struct ConsoleConfig {
    /// Address the HTTP server binds (loopback by default).
    pub listen: SocketAddr,
    /// The therapists' logins: `[[user]] name, hash` (argon2 PHC strings), if configured.
    pub users_file: Option<PathBuf>,
    /// How long a login lasts without use, s.
    pub session_s: f64,
    /// Failed logins a client address may try per minute before it waits.
    pub login_attempts_per_minute: u32,
    /// Points per second of the force trace sent to the page (each a min/max pair).
    pub trace_hz: f64,
}

pub(crate) fn validate_console(c: &RawConsole) -> Result<ConsoleConfig, ConfigError> {
    let listen: SocketAddr = c.listen.parse().map_err(|_| {
        invalid(
            "console.listen",
            &c.listen,
            "must be an address and port such as 127.0.0.1:8480",
        )
    })?;
    let minutes = pos("console.session_minutes", c.session_minutes)?;
    if minutes > 24.0 * 60.0 {
        return Err(invalid(
            "console.session_minutes",
            minutes,
            "must be at most 1440 (a day)",
        ));
    }
    let attempts = c.login_attempts_per_minute;
    if !((1.0..=100.0).contains(&attempts) && attempts.fract() == 0.0) {
        return Err(invalid(
            "console.login_attempts_per_minute",
            attempts,
            "must be a whole number within 1..=100",
        ));
    }
    let hz = c.trace_hz;
    if !(10.0..=500.0).contains(&hz) {
        return Err(invalid("console.trace_hz", hz, "must be within 10..=500"));
    }
    Ok(ConsoleConfig {
        listen,
        users_file: (!c.users_file.is_empty()).then(|| PathBuf::from(&c.users_file)),
        session_s: minutes * 60.0,
        login_attempts_per_minute: attempts as u32,
        trace_hz: hz,
    })
}
