//! # bws-bus: one Zenoh session per process, configured from `[zenoh]`
//!
//! Every service opens its session here so that mode, endpoints and scouting are set the same
//! way everywhere: peer mode on loopback by default, multicast scouting off, listen and connect
//! endpoints explicit (client mode goes through a router for multi-host deployments), and
//! [`subscribe`] turns samples into decoded messages. [`Topology`] derives each process's
//! session settings ([`ZenohConfig`]) from the deployment's `[zenoh]` section.

use bws_config::{Service, ZenohSettings};
use std::path::Path;
use thiserror::Error;

/// The Zenoh priority of the messages that command the loop (setpoints, heartbeats, e-stop and
/// hold). Zenoh keeps one transmission queue per priority, so a flood of telemetry (samples at
/// the default `Data` priority, published with `CongestionControl::Block` so that recordings are
/// complete) never delays or drops them. Setpoints and heartbeats stay on
/// `CongestionControl::Drop`: a sender is never stalled by a slow receiver, and a lost one is
/// covered by the next (sequence numbers, the heartbeat timeout). The one-shot commands use
/// [`COMMAND_CONGESTION`].
pub const CONTROL_PRIORITY: zenoh::qos::Priority = zenoh::qos::Priority::RealTime;

/// Batches in each link's `RealTime` transmission queue (Zenoh's default is 2). Every express
/// message is a batch of its own, and a supervisor turn can send a setpoint, a heartbeat and a
/// reset together: with 2 batches and Zenoh's 1 ms `wait_before_drop`, a transmission task
/// descheduled for a millisecond on a loaded machine dropped the reset (found under the
/// parallel test suite: the loop never saw it and the session stayed in fault). 16 is Zenoh's
/// maximum; batches are allocated lazily, so an idle queue costs nothing.
pub const CONTROL_QUEUE_BATCHES: u32 = 16;

/// The congestion control of the one-shot commands to the loop (reset, lower, e-stop): a sender
/// waits for a free batch rather than drop them, since nothing repeats a reset or a lower. Zenoh
/// closes a link that stays full for `wait_before_close` (5 s), which the heartbeat timeout and
/// the telemetry timeout on either side then see. Setpoints and heartbeats keep `Drop`.
pub const COMMAND_CONGESTION: zenoh::qos::CongestionControl = zenoh::qos::CongestionControl::Block;

/// Who a session is, for TLS and authentication: files `<certs_dir>/<name>.pem`,
/// `<name>-key.pem`, `<name>.password` and `ca.pem`.
#[derive(Debug, Clone, PartialEq)]
pub struct Identity {
    /// Role name.
    pub name: String,
    /// Mutual TLS with `<name>.pem`.
    pub tls: bool,
    /// Log in as `name` with `<name>.password`.
    pub auth: bool,
    /// Where the files are.
    pub certs_dir: std::path::PathBuf,
}

impl Identity {
    /// A file of this identity's (or the CA's) in the certificates folder.
    pub fn file(&self, suffix: &str) -> std::path::PathBuf {
        self.certs_dir.join(format!("{}{suffix}", self.name))
    }
}

/// One process's Zenoh session settings.
#[derive(Debug, Clone, PartialEq)]
pub struct ZenohConfig {
    /// "peer" or "client".
    pub mode: String,
    /// Endpoints to listen on.
    pub listen: Vec<String>,
    /// Endpoints to connect to.
    pub connect: Vec<String>,
    /// Multicast scouting on or off.
    pub multicast_scouting: bool,
    /// TLS and login identity (None = plain, anonymous).
    pub identity: Option<Identity>,
}

/// The deployment's topology (`[zenoh]`) as each process's session settings.
pub trait Topology {
    /// The session of one service: in peer mode it listens on its own endpoint and connects to
    /// the other services'; in client mode it connects to the routers.
    fn session(&self, me: Service) -> ZenohConfig;
    /// The session of a therapist client or any other tool (`bws ctl`, `bws demo`, tests): in
    /// peer mode it listens nowhere and connects to the three services; in client mode it
    /// connects to the routers.
    fn client(&self) -> ZenohConfig;
    /// This deployment's identity `name` (None when security is off).
    fn identity(&self, name: &str) -> Option<Identity>;
    /// Where the router listens: `router_listen`, else the `routers` endpoints.
    fn router_endpoints(&self) -> Vec<String>;
}

impl Topology for ZenohSettings {
    fn session(&self, me: Service) -> ZenohConfig {
        session_as(self, me, me.name())
    }

    fn client(&self) -> ZenohConfig {
        let mut z = session_as(self, Service::Viewer, &self.security.client_user);
        if self.mode != "client" {
            z.listen.clear();
            z.connect.push(self.viewer_listen.clone());
        }
        z
    }

    fn identity(&self, name: &str) -> Option<Identity> {
        let s = &self.security;
        (s.tls || s.auth).then(|| Identity {
            name: name.to_string(),
            tls: s.tls,
            auth: s.auth,
            certs_dir: s.certs_dir.clone(),
        })
    }

    fn router_endpoints(&self) -> Vec<String> {
        if self.router_listen.is_empty() {
            self.routers.clone()
        } else {
            self.router_listen.clone()
        }
    }
}

fn session_as(z: &ZenohSettings, me: Service, name: &str) -> ZenohConfig {
    if z.mode == "client" {
        return ZenohConfig {
            mode: z.mode.clone(),
            listen: vec![],
            connect: z.routers.clone(),
            multicast_scouting: z.multicast_scouting,
            identity: z.identity(name),
        };
    }
    let others = [
        Service::ControlLoop,
        Service::Supervisor,
        Service::Viewer,
        Service::IoNode,
    ]
    .into_iter()
    .filter(|&s| s != me && (s != Service::IoNode || z.io_node))
    .map(|s| z.listen_of(s).to_string())
    .collect();
    ZenohConfig {
        mode: z.mode.clone(),
        listen: vec![z.listen_of(me).to_string()],
        connect: others,
        multicast_scouting: z.multicast_scouting,
        identity: z.identity(name),
    }
}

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
    /// A certificate, key, password or access-control file is missing or invalid.
    #[error("zenoh security: {0}")]
    Security(String),
    /// A subscriber could not be declared.
    #[error("subscribing to {key}: {message}")]
    Subscribe {
        /// Key expression.
        key: String,
        /// Zenoh's message.
        message: String,
    },
}

/// Subscribes to `key`: every payload is decoded as `T` (JSON, protocol version checked) and
/// handed to `f`, as the payload or the reason it was not one. The one place where the
/// services turn Zenoh samples into messages.
pub async fn subscribe<T, F>(
    session: &zenoh::Session,
    key: String,
    f: F,
) -> Result<zenoh::pubsub::Subscriber<()>, BusError>
where
    T: serde::de::DeserializeOwned + bws_messages::Versioned,
    F: Fn(Result<T, String>) + Send + Sync + 'static,
{
    session
        .declare_subscriber(key.clone())
        .callback(move |s| f(bws_messages::decode::<T>(&s.payload().to_bytes())))
        .await
        .map_err(|e| BusError::Subscribe {
            key,
            message: e.to_string(),
        })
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
        let mut z = self.apply_with(cfg, |z| z.session(me))?;
        // A fleet's per-unit logins: supervisor@bws-1, ...
        if let Some(id) = &mut z.identity {
            id.name = cfg.login_of(me.name());
        }
        Ok(z)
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

fn set(c: &mut zenoh::Config, key: &'static str, value: String) -> Result<(), BusError> {
    c.insert_json5(key, &value).map_err(|e| BusError::Config {
        key,
        value,
        message: e.to_string(),
    })
}

/// A JSON string literal for a path, after checking that the file is there (so a missing
/// certificate or password is named here, not as a TLS handshake failure later).
fn existing(key: &'static str, p: &Path) -> Result<String, BusError> {
    if !p.is_file() {
        return Err(BusError::Security(format!(
            "{key}: {} is missing (make the deployment's certificates with \
             config/zenoh/make-certs.sh, see zenoh.security.certs_dir)",
            p.display()
        )));
    }
    Ok(serde_json::Value::from(p.display().to_string()).to_string())
}

fn password(p: &Path) -> Result<String, BusError> {
    existing("password", p)?;
    let text = std::fs::read_to_string(p)
        .map_err(|e| BusError::Security(format!("reading {}: {e}", p.display())))?;
    let pw = text.trim();
    if pw.is_empty() {
        return Err(BusError::Security(format!("{} is empty", p.display())));
    }
    Ok(serde_json::Value::from(pw).to_string())
}

/// Adds TLS (this identity's certificate, the deployment's CA, mutual authentication) and the
/// user/password login of `id`.
fn apply_identity(c: &mut zenoh::Config, id: &Identity, listening: bool) -> Result<(), BusError> {
    if id.tls {
        let ca = id.certs_dir.join("ca.pem");
        set(
            c,
            "transport/link/tls/root_ca_certificate",
            existing("ca", &ca)?,
        )?;
        set(c, "transport/link/tls/enable_mtls", "true".into())?;
        let (cert, key) = (id.file(".pem"), id.file("-key.pem"));
        let (kc, kk) = if listening {
            (
                "transport/link/tls/listen_certificate",
                "transport/link/tls/listen_private_key",
            )
        } else {
            (
                "transport/link/tls/connect_certificate",
                "transport/link/tls/connect_private_key",
            )
        };
        set(c, kc, existing("certificate", &cert)?)?;
        set(c, kk, existing("private key", &key)?)?;
    }
    if id.auth && !listening {
        set(
            c,
            "transport/auth/usrpwd/user",
            serde_json::Value::from(id.name.clone()).to_string(),
        )?;
        set(
            c,
            "transport/auth/usrpwd/password",
            password(&id.file(".password"))?,
        )?;
    }
    Ok(())
}

/// The zenoh configuration for `z`.
pub fn zenoh_config(z: &ZenohConfig) -> Result<zenoh::Config, BusError> {
    let mut c = zenoh::Config::default();
    set(&mut c, "mode", format!("\"{}\"", z.mode))?;
    set(&mut c, "listen/endpoints", json_list(&z.listen))?;
    set(&mut c, "connect/endpoints", json_list(&z.connect))?;
    set(
        &mut c,
        "scouting/multicast/enabled",
        z.multicast_scouting.to_string(),
    )?;
    if let Some(id) = &z.identity {
        apply_identity(&mut c, id, false)?;
    }
    control_queue(&mut c)?;
    Ok(c)
}

/// Sizes the `RealTime` transmission queue ([`CONTROL_QUEUE_BATCHES`]).
fn control_queue(c: &mut zenoh::Config) -> Result<(), BusError> {
    set(
        c,
        "transport/link/tx/queue/size/real_time",
        CONTROL_QUEUE_BATCHES.to_string(),
    )
}

/// The configuration of the deployment's router (`bws router`): router mode on
/// `listen`, and with security on its certificate (`router.pem`), the login dictionary
/// (`credentials.txt`) and the access-control rules of `zenoh.security.acl_file`.
pub fn router_config(
    z: &bws_config::ZenohSettings,
    listen: &[String],
) -> Result<zenoh::Config, BusError> {
    let mut c = zenoh::Config::default();
    set(&mut c, "mode", "\"router\"".into())?;
    set(&mut c, "listen/endpoints", json_list(listen))?;
    // Router-to-router: the routers it dials (each dialled router sees this one's login).
    set(&mut c, "connect/endpoints", json_list(&z.router_connect))?;
    set(
        &mut c,
        "scouting/multicast/enabled",
        z.multicast_scouting.to_string(),
    )?;
    let sec = &z.security;
    if let Some(id) = z.identity("router") {
        apply_identity(&mut c, &id, true)?;
        if !z.router_connect.is_empty() {
            // Its side of the mutual TLS and its login when it dials another router.
            apply_identity(&mut c, &id, false)?;
        }
        if sec.auth {
            let dict = sec.certs_dir.join("credentials.txt");
            set(
                &mut c,
                "transport/auth/usrpwd/dictionary_file",
                existing("credentials", &dict)?,
            )?;
        }
    }
    if let Some(acl) = &sec.acl_file {
        let text = std::fs::read_to_string(acl).map_err(|e| {
            BusError::Security(format!("zenoh.security.acl_file {}: {e}", acl.display()))
        })?;
        c.insert_json5("access_control", &text).map_err(|e| {
            BusError::Security(format!("zenoh.security.acl_file {}: {e}", acl.display()))
        })?;
    }
    // The last status of every unit, kept by the router's storage manager (`bws router` runs
    // it as a static plugin): a station that joins late, or a unit that died, still has one.
    // The storage needs timestamps; the router stamps what arrives without one.
    set(&mut c, "timestamping/enabled", "true".into())?;
    set(
        &mut c,
        "plugins/storage_manager",
        format!(
            "{{storages: {{unit_status: {{key_expr: \"{}\", volume: \"memory\"}}}}}}",
            bws_messages::keys::status("*")
        ),
    )?;
    control_queue(&mut c)?;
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
    fn a_client_connects_to_every_service_or_to_the_routers() {
        let c = bws_config::default_config().expect("default");
        let z = c.zenoh.client();
        assert!(z.listen.is_empty());
        assert_eq!(
            z.connect,
            [
                "tcp/127.0.0.1:7447",
                "tcp/127.0.0.1:7448",
                "tcp/127.0.0.1:7449"
            ]
        );
        let mut zs = c.zenoh.clone();
        zs.routers = vec!["tcp/10.0.0.2:7447".into()];
        zs.mode = "client".into();
        assert_eq!(zs.client().connect, ["tcp/10.0.0.2:7447"]);
    }

    #[test]
    fn the_secure_file_is_the_default_with_security_on() {
        let d = bws_config::default_config().expect("default");
        let mut s = bws_config::parse(bws_config::SECURE_TOML, "secure").expect("secure");
        s.resolve_paths(Path::new(bws_config::BUILT_IN_FOLDER));
        assert_eq!(s.zenoh.mode, "client");
        assert_eq!(s.zenoh.routers, ["quic/localhost:7447"]);
        assert!(s.zenoh.launch_router && s.zenoh.security.tls && s.zenoh.security.auth);
        let id = s
            .zenoh
            .session(bws_config::Service::Supervisor)
            .identity
            .expect("identity");
        assert_eq!(id.name, "supervisor");
        assert_eq!(
            id.file(".pem"),
            std::path::Path::new("out/certs/supervisor.pem")
        );
        assert_eq!(s.zenoh.client().identity.expect("id").name, "therapist");
        assert_eq!(s.zenoh.router_endpoints(), ["quic/localhost:7447"]);
        // Everything else is the default.
        s.zenoh = d.zenoh.clone();
        assert_eq!(s, d);
        assert!(d
            .zenoh
            .session(bws_config::Service::Viewer)
            .identity
            .is_none());
    }

    #[test]
    fn builds_a_loopback_peer_config() {
        let z = ZenohConfig {
            mode: "peer".into(),
            listen: vec!["tcp/127.0.0.1:0".into()],
            connect: vec![],
            multicast_scouting: false,
            identity: None,
        };
        let c = zenoh_config(&z).expect("config");
        assert_eq!(
            c.get_json("transport/link/tx/queue/size/real_time")
                .expect("key"),
            CONTROL_QUEUE_BATCHES.to_string()
        );
        let bad = ZenohConfig {
            mode: "sideways".into(),
            ..z
        };
        assert!(zenoh_config(&bad).is_err());
    }
}
