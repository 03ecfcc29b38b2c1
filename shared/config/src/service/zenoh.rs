//! `[zenoh]` and `[zenoh.security]`: the topology, endpoints, TLS, logins and access control.

use super::*;
use crate::{invalid, ConfigError};
use serde::Deserialize;

/// `[zenoh]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct RawZenoh {
    pub mode: String,
    pub multicast_scouting: bool,
    pub control_loop_listen: String,
    pub supervisor_listen: String,
    pub viewer_listen: String,
    pub routers: Vec<String>,
    #[serde(default)]
    pub router_listen: Vec<String>,
    #[serde(default)]
    pub router_connect: Vec<String>,
    #[serde(default)]
    pub launch_router: bool,
    /// Peer mode: where the I/O node listens (with `hardware.kind = "io_node"`).
    #[serde(default = "default_io_node_listen")]
    pub io_node_listen: String,
    #[serde(default)]
    pub security: RawSecurity,
}

fn default_io_node_listen() -> String {
    "tcp/127.0.0.1:7450".into()
}

/// `[zenoh.security]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct RawSecurity {
    #[serde(default)]
    pub tls: bool,
    #[serde(default)]
    pub auth: bool,
    #[serde(default)]
    pub certs_dir: String,
    #[serde(default)]
    pub acl_file: String,
    #[serde(default)]
    pub unit_logins: bool,
    #[serde(default = "default_client_user")]
    pub client_user: String,
}

fn default_client_user() -> String {
    "therapist".into()
}

impl Default for RawSecurity {
    fn default() -> Self {
        RawSecurity {
            tls: false,
            auth: false,
            certs_dir: String::new(),
            acl_file: String::new(),
            unit_logins: false,
            client_user: default_client_user(),
        }
    }
}

/// Validated `[zenoh.security]`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Security {
    /// Mutual TLS on every link.
    pub tls: bool,
    /// User/password authentication.
    pub auth: bool,
    /// Certificates and passwords (config/zenoh/make-certs.sh).
    pub certs_dir: std::path::PathBuf,
    /// The router's access-control rules (None = no access control).
    pub acl_file: Option<std::path::PathBuf>,
    /// The services log in as `<role>@<loop.unit>` (a fleet's per-unit logins, `bws fleet
    /// acl`), not as their role.
    pub unit_logins: bool,
    /// The login of the client tools (`bws ctl`, `bws demo`, `bws fleet status`): a
    /// therapist's or a station's own name in a fleet.
    pub client_user: String,
}

/// Validated `[zenoh]`: the deployment's topology.
#[derive(Debug, Clone, PartialEq)]
pub struct ZenohSettings {
    /// "peer" or "client".
    pub mode: String,
    /// Multicast scouting on or off.
    pub multicast_scouting: bool,
    /// Listen endpoint of each service in peer mode.
    pub control_loop_listen: String,
    /// Supervisor's listen endpoint.
    pub supervisor_listen: String,
    /// Viewer's listen endpoint.
    pub viewer_listen: String,
    /// Routers for client mode.
    pub routers: Vec<String>,
    /// Where `bws router` listens.
    pub router_listen: Vec<String>,
    /// Other routers `bws router` connects to (router-to-router).
    pub router_connect: Vec<String>,
    /// `bws up` starts a router first.
    pub launch_router: bool,
    /// The I/O node's listen endpoint in peer mode.
    pub io_node_listen: String,
    /// The deployment has an I/O node (`hardware.kind = "io_node"`): peers connect to it.
    pub io_node: bool,
    /// TLS, authentication, access control.
    pub security: Security,
}

impl ZenohSettings {
    /// The listen endpoint of service `s` in peer mode.
    pub fn listen_of(&self, s: Service) -> &str {
        match s {
            Service::ControlLoop => &self.control_loop_listen,
            Service::Supervisor => &self.supervisor_listen,
            Service::Viewer => &self.viewer_listen,
            Service::IoNode => &self.io_node_listen,
        }
    }
}

pub(crate) fn validate_zenoh(z: &RawZenoh) -> Result<ZenohSettings, ConfigError> {
    if z.mode != "peer" && z.mode != "client" {
        return Err(invalid(
            "zenoh.mode",
            &z.mode,
            "must be \"peer\" or \"client\"",
        ));
    }
    check_endpoint("zenoh.control_loop_listen", &z.control_loop_listen)?;
    check_endpoint("zenoh.supervisor_listen", &z.supervisor_listen)?;
    check_endpoint("zenoh.viewer_listen", &z.viewer_listen)?;
    check_endpoint("zenoh.io_node_listen", &z.io_node_listen)?;
    for ep in &z.routers {
        check_endpoint("zenoh.routers", ep)?;
    }
    for ep in &z.router_listen {
        check_endpoint("zenoh.router_listen", ep)?;
    }
    for ep in &z.router_connect {
        check_endpoint("zenoh.router_connect", ep)?;
    }
    if z.mode == "client" && z.routers.is_empty() {
        return Err(invalid(
            "zenoh.routers",
            "[]",
            "client mode needs at least one router endpoint",
        ));
    }
    if z.launch_router && z.mode != "client" {
        return Err(invalid(
            "zenoh.launch_router",
            "true",
            "needs zenoh.mode = \"client\" (in peer mode there is no router to start)",
        ));
    }
    let sec = &z.security;
    if z.mode == "client" && !sec.acl_file.is_empty() && !sec.auth {
        // The rules are by role, and the role is the login: without logins the router matches
        // no rule and denies every message, silently (a session just never gets an answer).
        return Err(invalid(
            "zenoh.security.acl_file",
            &sec.acl_file,
            "needs zenoh.security.auth = true in client mode (its rules name login roles; \
             without logins the router denies everything); set acl_file = \"\" to run without access control",
        ));
    }
    for (key, on) in [
        ("zenoh.security.tls", sec.tls),
        ("zenoh.security.auth", sec.auth),
    ] {
        if on && z.mode != "client" {
            return Err(invalid(
                key,
                "true",
                "needs zenoh.mode = \"client\": the services then reach each other only through \
                 the router, which enforces it",
            ));
        }
        if on && sec.certs_dir.is_empty() {
            return Err(invalid(
                "zenoh.security.certs_dir",
                "\"\"",
                "must name the folder made by config/zenoh/make-certs.sh",
            ));
        }
    }
    if sec.tls {
        for (key, list) in [
            ("zenoh.routers", &z.routers),
            ("zenoh.router_listen", &z.router_listen),
            ("zenoh.router_connect", &z.router_connect),
        ] {
            if let Some(ep) = list
                .iter()
                .find(|e| !e.starts_with("quic/") && !e.starts_with("tls/"))
            {
                return Err(invalid(
                    key,
                    ep,
                    "must be a quic/ (or tls/) endpoint when zenoh.security.tls = true",
                ));
            }
        }
    }
    let user = &sec.client_user;
    if user.is_empty()
        || !user
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_' || c == '@')
    {
        return Err(invalid(
            "zenoh.security.client_user",
            user,
            "must be a login name of letters, digits, '-', '_' or '@' (its files are \
             <certs_dir>/<name>.pem, -key.pem and .password)",
        ));
    }
    Ok(ZenohSettings {
        mode: z.mode.clone(),
        multicast_scouting: z.multicast_scouting,
        control_loop_listen: z.control_loop_listen.clone(),
        supervisor_listen: z.supervisor_listen.clone(),
        viewer_listen: z.viewer_listen.clone(),
        routers: z.routers.clone(),
        router_listen: z.router_listen.clone(),
        router_connect: z.router_connect.clone(),
        launch_router: z.launch_router,
        io_node_listen: z.io_node_listen.clone(),
        io_node: false,
        security: Security {
            tls: sec.tls,
            auth: sec.auth,
            certs_dir: std::path::PathBuf::from(&sec.certs_dir),
            acl_file: (!sec.acl_file.is_empty()).then(|| std::path::PathBuf::from(&sec.acl_file)),
            unit_logins: sec.unit_logins,
            client_user: sec.client_user.clone(),
        },
    })
}
