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
    /// A command-line flag is invalid.
    #[error("{0}")]
    Flag(String),
    /// The session did not open (e.g. the listen port is in use).
    #[error("cannot open zenoh session: {0}")]
    Open(String),
}

/// The flags every service shares (zenoh's `CommonArgs` habit): they override the unit and the
/// configured Zenoh topology for one process.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct CommonArgs {
    /// Unit name (overrides loop.unit).
    #[arg(long)]
    pub unit: Option<String>,
    /// Zenoh endpoint to listen on (repeatable; with --connect, replaces the configured topology).
    #[arg(long)]
    pub listen: Vec<String>,
    /// Zenoh endpoint to connect to (repeatable; with --listen, replaces the configured topology).
    #[arg(long)]
    pub connect: Vec<String>,
    /// Zenoh mode: peer or client (overrides zenoh.mode).
    #[arg(long)]
    pub mode: Option<String>,
}

impl CommonArgs {
    /// Applies the flags to `cfg` and returns service `me`'s session settings.
    pub fn apply(
        &self,
        cfg: &mut bws_config::Config,
        me: bws_config::Service,
    ) -> Result<ZenohConfig, BusError> {
        self.apply_with(cfg, |z| z.session(me))
    }

    /// Applies the flags to `cfg` and returns a client's (tool's) session settings
    /// ([`bws_config::ZenohSettings::client`]).
    pub fn apply_client(&self, cfg: &mut bws_config::Config) -> Result<ZenohConfig, BusError> {
        self.apply_with(cfg, bws_config::ZenohSettings::client)
    }

    fn apply_with(
        &self,
        cfg: &mut bws_config::Config,
        pick: impl Fn(&bws_config::ZenohSettings) -> ZenohConfig,
    ) -> Result<ZenohConfig, BusError> {
        if let Some(u) = &self.unit {
            cfg.loop_.unit = u.clone();
        }
        if let Some(m) = &self.mode {
            if m != "peer" && m != "client" {
                return Err(BusError::Flag(format!(
                    "--mode {m}: must be peer or client"
                )));
            }
            cfg.zenoh.mode = m.clone();
        }
        let mut z = pick(&cfg.zenoh);
        if !self.listen.is_empty() || !self.connect.is_empty() {
            z.listen = self.listen.clone();
            z.connect = self.connect.clone();
        }
        for ep in z.listen.iter().chain(&z.connect) {
            bws_config::service::check_endpoint("--listen/--connect", ep)
                .map_err(|e| BusError::Flag(e.to_string()))?;
        }
        Ok(z)
    }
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
