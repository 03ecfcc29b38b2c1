//! # bws-bus: one Zenoh session per process, configured from `[zenoh]`
//!
//! Every service opens its session here so that mode, endpoints and scouting are set the same
//! way everywhere: peer mode on loopback by default, multicast scouting off, listen and connect
//! endpoints explicit (client mode goes through a zenohd router for multi-host deployments).

use bws_config::ZenohConfig;
use thiserror::Error;

/// Session set-up failures.
#[derive(Debug, Error)]
pub enum BusError {
    /// A configuration value Zenoh rejected.
    #[error("zenoh config {key} = {value}: {message}")]
    Config {
        /// Zenoh config path.
        key: &'static str,
        /// Value given.
        value: String,
        /// Zenoh's message.
        message: String,
    },
    /// The session did not open (e.g. the listen port is in use).
    #[error("cannot open zenoh session: {0}")]
    Open(String),
}

fn json_list(v: &[String]) -> String {
    let items: Vec<String> = v
        .iter()
        .map(|s| format!("\"{}\"", s.replace('"', "")))
        .collect();
    format!("[{}]", items.join(","))
}

/// The zenoh configuration for `z`.
pub fn zenoh_config(z: &ZenohConfig) -> Result<zenoh::Config, BusError> {
    let mut c = zenoh::Config::default();
    let mut set = |key: &'static str, value: String| {
        c.insert_json5(key, &value).map_err(|e| BusError::Config {
            key,
            value,
            message: e.to_string(),
        })
    };
    set("mode", format!("\"{}\"", z.mode))?;
    set("listen/endpoints", json_list(&z.listen))?;
    set("connect/endpoints", json_list(&z.connect))?;
    set(
        "scouting/multicast/enabled",
        z.multicast_scouting.to_string(),
    )?;
    Ok(c)
}

/// Opens the process's session.
pub async fn open(z: &ZenohConfig) -> Result<zenoh::Session, BusError> {
    let cfg = zenoh_config(z)?;
    zenoh::open(cfg)
        .await
        .map_err(|e| BusError::Open(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builds_a_loopback_peer_config() {
        let z = ZenohConfig {
            mode: "peer".into(),
            listen: vec!["tcp/127.0.0.1:0".into()],
            connect: vec![],
            multicast_scouting: false,
        };
        assert!(zenoh_config(&z).is_ok());
        let bad = ZenohConfig {
            mode: "sideways".into(),
            ..z
        };
        assert!(zenoh_config(&bad).is_err());
    }
}
