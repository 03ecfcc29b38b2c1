//! `[console]`: the therapist's browser console (`bws console`): where it listens, who may log
//! in, how long a login lasts, how fast a browser may guess, how fine the force trace is, its
//! HTTPS certificate (`[console.tls]`) and the Zenoh user its own session logs in as.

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
    pub zenoh_user: String,
    pub tls: Option<RawConsoleTls>,
}

/// `[console.tls]` as written: both files or no section.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct RawConsoleTls {
    pub cert: String,
    pub key: String,
}

impl Default for RawConsole {
    fn default() -> Self {
        RawConsole {
            listen: "127.0.0.1:8480".into(),
            users_file: String::new(),
            session_minutes: 480.0,
            login_attempts_per_minute: 5.0,
            trace_hz: 50.0,
            zenoh_user: "console".into(),
            tls: None,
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
    /// With Zenoh security on, the user (and certificate) the console's own session logs in
    /// as: the router's access rules for that user decide what reaches the unit.
    pub zenoh_user: String,
    /// HTTPS instead of HTTP: the certificate chain and private key, PEM files.
    pub tls: Option<ConsoleTls>,
}

/// `[console.tls]`: the console serves HTTPS with this certificate chain and key.
#[derive(Debug, Clone, PartialEq)]
pub struct ConsoleTls {
    /// PEM certificate chain (the server's certificate first).
    pub cert: PathBuf,
    /// PEM private key (PKCS#8, PKCS#1 or SEC1).
    pub key: PathBuf,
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
    let user = &c.zenoh_user;
    if user.is_empty()
        || !user
            .chars()
            .all(|ch| ch.is_ascii_alphanumeric() || ch == '-' || ch == '_')
    {
        return Err(invalid(
            "console.zenoh_user",
            user,
            "must be a non-empty name of letters, digits, '-' and '_' (its files are \
             <certs_dir>/<name>.pem, -key.pem and .password)",
        ));
    }
    let tls = match &c.tls {
        None => None,
        Some(t) => {
            for (key, v) in [("console.tls.cert", &t.cert), ("console.tls.key", &t.key)] {
                if v.is_empty() {
                    return Err(invalid(
                        key,
                        v,
                        "must name a PEM file (or leave out [console.tls] for plain HTTP)",
                    ));
                }
            }
            Some(ConsoleTls {
                cert: PathBuf::from(&t.cert),
                key: PathBuf::from(&t.key),
            })
        }
    };
    Ok(ConsoleConfig {
        listen,
        users_file: (!c.users_file.is_empty()).then(|| PathBuf::from(&c.users_file)),
        session_s: minutes * 60.0,
        login_attempts_per_minute: attempts as u32,
        trace_hz: hz,
        zenoh_user: user.clone(),
        tls,
    })
}
