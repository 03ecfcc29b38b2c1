//! # bws-config: the configuration of bws, parsed and validated
//!
//! `config/*.toml` files are read into **raw** serde structs (every field as written, unknown
//! keys rejected), then validated into the **typed** values of the control core
//! ([`bws_control::SeaParams`], [`bws_control::Weights`], ...). Every validation error names
//! the full key (`controller.twodof.rho`), so a user knows which line to fix.
//!
//! The repository's `config/default.toml` and `config/paper.toml` are embedded at compile
//! time ([`DEFAULT_TOML`], [`PAPER_TOML`]): the binaries run with the documented defaults from
//! any directory, and a file given on the command line replaces them. This crate does no I/O
//! beyond [`load_file`].

use bws_control::{
    Discretization, LinearController, PidParams, SeaParams, TransferFunction, Weights,
};
use thiserror::Error;

/// The documented default configuration (`config/default.toml`).
pub const DEFAULT_TOML: &str = include_str!("../../../config/default.toml");
/// The paper's parameters and reported results (`config/paper.toml`).
pub const PAPER_TOML: &str = include_str!("../../../config/paper.toml");
/// `config/secure.toml`: the defaults with security on (client mode through a local router).
pub const SECURE_TOML: &str = include_str!("../../../config/secure.toml");

/// A configuration that cannot be used.
#[derive(Debug, Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read {path}: {message}")]
    Read {
        /// The path given.
        path: String,
        /// The OS error.
        message: String,
    },
    /// Not valid TOML, or keys/types that do not match the schema.
    #[error("{origin}: {message}")]
    Parse {
        /// File name or "built-in default".
        origin: String,
        /// The parser's message (with line and column).
        message: String,
    },
    /// A value out of its range.
    #[error("{key} = {value}: {reason}")]
    Invalid {
        /// Full key, e.g. `controller.twodof.rho`.
        key: String,
        /// The value as written.
        value: String,
        /// What it must satisfy.
        reason: String,
    },
}

fn invalid(key: &str, value: impl std::fmt::Display, reason: impl Into<String>) -> ConfigError {
    ConfigError::Invalid {
        key: key.to_string(),
        value: value.to_string(),
        reason: reason.into(),
    }
}

fn pos(key: &str, v: f64) -> Result<f64, ConfigError> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(invalid(key, v, "must be finite and > 0"))
    }
}

fn nonneg(key: &str, v: f64) -> Result<f64, ConfigError> {
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        Err(invalid(key, v, "must be finite and >= 0"))
    }
}

/// `v` if it lies within `range` (NaN never does), else the error naming `key`: "must be within
/// lo..=hi". The one range check of the configuration.
fn within<T: PartialOrd + std::fmt::Display + Copy>(
    key: &str,
    v: T,
    range: std::ops::RangeInclusive<T>,
) -> Result<T, ConfigError> {
    if range.contains(&v) {
        Ok(v)
    } else {
        Err(invalid(
            key,
            v,
            format!("must be within {}..={}", range.start(), range.end()),
        ))
    }
}

fn fin(key: &str, v: f64) -> Result<f64, ConfigError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(invalid(key, v, "must be finite"))
    }
}

// ---------------------------------------------------------------- typed (validated)

pub use bws_messages::ControllerKind;

/// Parses `key`'s value as a controller kind (`"twodof"` or `"pid"`); the error names the key.
pub fn controller_kind(key: &str, s: &str) -> Result<ControllerKind, ConfigError> {
    s.parse()
        .map_err(|_| invalid(key, s, "must be \"twodof\" or \"pid\""))
}

/// Anti-windup choice of the 2-DOF controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AntiWindup {
    /// Observer polynomial `d_lambda_kappa`.
    DLambdaKappa,
    /// None (for comparison only).
    None,
}

/// 2-DOF settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwoDofConfig {
    /// Design weights.
    pub weights: Weights,
    /// Anti-windup polynomial.
    pub anti_windup: AntiWindup,
}

/// Validated `[controller]`.
#[derive(Debug, Clone, PartialEq)]
pub struct ControllerConfig {
    /// Which one runs.
    pub kind: ControllerKind,
    /// Sample time, s.
    pub dt_s: f64,
    /// Discretization method.
    pub discretization: Discretization,
    /// Symmetric command limit, V.
    pub u_max_v: f64,
    /// One-sample computation delay.
    pub computation_delay: bool,
    /// 2-DOF parameters.
    pub twodof: TwoDofConfig,
    /// PID parameters.
    pub pid: PidParams,
}

impl ControllerConfig {
    /// Designs the configured controller for `plant`.
    pub fn build(
        &self,
        plant: &TransferFunction,
    ) -> Result<LinearController, bws_control::ControlError> {
        build_controller(self.kind, &self.twodof, &self.pid, plant)
    }
}

/// Designs a 2-DOF or PID controller as configured.
pub fn build_controller(
    kind: ControllerKind,
    twodof: &TwoDofConfig,
    pid: &PidParams,
    plant: &TransferFunction,
) -> Result<LinearController, bws_control::ControlError> {
    match kind {
        ControllerKind::TwoDof => {
            let d = bws_control::design(plant, twodof.weights)?;
            let c = d.controller()?;
            Ok(match twodof.anti_windup {
                AntiWindup::DLambdaKappa => c,
                AntiWindup::None => LinearController {
                    anti_windup: None,
                    ..c
                },
            })
        }
        ControllerKind::Pid => pid.controller(),
    }
}

/// Validated `[simulation]`.
#[derive(Debug, Clone, Copy, PartialEq)]
#[allow(missing_docs)]
pub struct SimulationConfig {
    pub duration_s: f64,
    pub step_n: f64,
    pub sine_hz: f64,
    pub chirp_f0_hz: f64,
    pub chirp_f1_hz: f64,
    pub chirp_sweep_s: f64,
    pub sigma_d_v: f64,
    pub sigma_n_n: f64,
    pub seed: u64,
}

/// The whole validated configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    /// Plant parameters.
    pub plant: SeaParams,
    /// Controller settings.
    pub controller: ControllerConfig,
    /// Simulation defaults.
    pub simulation: SimulationConfig,
    /// Font for plots.
    pub font_path: String,
    /// Control-loop service settings.
    pub loop_: service::LoopConfig,
    /// Hard limits of the loop.
    pub limits: service::Limits,
    /// Simulated SEA.
    pub sea: service::SeaSimConfig,
    /// Simulated patient.
    pub patient: service::PatientConfig,
    /// Fall detection and arrest in the loop.
    pub fall: service::FallConfig,
    /// Supervisor settings and safety limits.
    pub supervisor: service::SupervisorConfig,
    /// Viewer outputs.
    pub viewer: service::ViewerConfig,
    /// Zenoh topology.
    pub zenoh: service::ZenohSettings,
    /// What the loop runs against.
    pub hardware: service::HardwareConfig,
    /// The I/O node link.
    pub io: service::IoConfig,
    /// The therapist's browser console.
    pub console: service::ConsoleConfig,
}

/// Parses a discretization name.
pub fn parse_discretization(
    key: &str,
    s: &str,
    prewarp_hz: Option<f64>,
) -> Result<Discretization, ConfigError> {
    match s {
        "tustin" => Ok(Discretization::Tustin {
            prewarp_rad_s: prewarp_hz.map(|f| f * std::f64::consts::TAU),
        }),
        "zoh" => {
            if prewarp_hz.is_some() {
                return Err(invalid(
                    "controller.prewarp_hz",
                    prewarp_hz.unwrap_or(0.0),
                    "applies only to discretization = \"tustin\"",
                ));
            }
            Ok(Discretization::Zoh)
        }
        _ => Err(invalid(key, s, "must be \"tustin\" or \"zoh\"")),
    }
}

/// Validates PID gains under `prefix` (e.g. `controller.pid`).
pub fn validate_pid(
    prefix: &str,
    kp: f64,
    ki: f64,
    kd: f64,
    n: f64,
    tt: Option<f64>,
) -> Result<PidParams, ConfigError> {
    let kp = nonneg(&format!("{prefix}.kp"), kp)?;
    let ki = nonneg(&format!("{prefix}.ki"), ki)?;
    let kd = nonneg(&format!("{prefix}.kd"), kd)?;
    let n = pos(&format!("{prefix}.n_rad_s"), n)?;
    let p = PidParams::parallel(kp, ki, kd, n)
        .map_err(|e| invalid(&format!("{prefix}.kp"), kp, e.to_string()))?;
    match tt {
        Some(t) => p
            .with_tracking_time(pos(&format!("{prefix}.tracking_time_s"), t)?)
            .map_err(|e| invalid(prefix, t, e.to_string())),
        None => Ok(p),
    }
}

/// Validates 2-DOF weights under `prefix`.
pub fn validate_weights(
    prefix: &str,
    rho: f64,
    lambda: f64,
    kappa: f64,
) -> Result<Weights, ConfigError> {
    Ok(Weights {
        rho: pos(&format!("{prefix}.rho"), rho)?,
        lambda: pos(&format!("{prefix}.lambda"), lambda)?,
        kappa: pos(&format!("{prefix}.kappa"), kappa)?,
    })
}

pub mod fleet;
mod load;
pub mod paper;
pub mod raw;
pub mod service;
mod validate;

pub use load::{default_config, load, load_file, parse, BUILT_IN_FOLDER};
pub use raw::*;
pub use service::{
    FallConfig, HardwareConfig, HardwareKind, IoConfig, Limits, LoopConfig, PatientConfig,
    PatientMode, PatientModel, SeaSimConfig, Security, Service, SupervisorConfig, ZenohSettings, G,
};

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn default_file_is_valid_and_matches_the_paper_plant() {
        let c = default_config().expect("default");
        assert_eq!(c.plant, SeaParams::default());
        assert_eq!(c.controller.kind, ControllerKind::TwoDof);
        assert_eq!(c.controller.dt_s, 1e-3);
        let plant = c.plant.plant().expect("plant");
        c.controller.build(&plant).expect("design");
    }

    #[test]
    fn the_secure_file_is_the_default_with_security_on() {
        let d = default_config().expect("default");
        let mut s = parse(SECURE_TOML, "secure").expect("secure");
        s.resolve_paths(Path::new(BUILT_IN_FOLDER));
        assert_eq!(s.zenoh.mode, "client");
        assert_eq!(s.zenoh.routers, ["quic/localhost:7447"]);
        assert!(s.zenoh.launch_router && s.zenoh.security.tls && s.zenoh.security.auth);
        assert_eq!(
            s.zenoh.security.certs_dir,
            std::path::Path::new("out/certs")
        );
        // Everything else is the default ([hardware] and [io] are left out of the secure file:
        // their built-in defaults are default.toml's).
        s.zenoh = d.zenoh.clone();
        assert_eq!(s, d);
        assert_eq!(d.io, IoConfig::default());
        assert_eq!(d.hardware.kind, HardwareKind::Simulated);
        let io = parse(
            &DEFAULT_TOML.replace("kind = \"simulated\"", "kind = \"io_node\""),
            "t",
        )
        .expect("io_node");
        assert!(io.zenoh.io_node && !d.zenoh.io_node);
        let bad = DEFAULT_TOML.replace("kind = \"simulated\"", "kind = \"serial\"");
        let e = parse(&bad, "t").expect_err("unknown kind").to_string();
        assert!(e.contains("serial") && e.contains("io_node"), "{e}");
    }

    #[test]
    fn security_settings_are_checked_and_named() {
        for (from, to, key) in [
            ("tls = false", "tls = true", "zenoh.security.tls"),
            ("auth = false", "auth = true", "zenoh.security.auth"),
            (
                "launch_router = false",
                "launch_router = true",
                "zenoh.launch_router",
            ),
        ] {
            let e = with(from, to).expect_err(key).to_string();
            assert!(e.contains(key) && e.contains("client"), "{e}");
        }
        let text = SECURE_TOML.replacen(
            "routers = [\"quic/localhost:7447\"]",
            "routers = [\"tcp/localhost:7447\"]",
            1,
        );
        let e = parse(&text, "t").expect_err("tcp with tls").to_string();
        assert!(e.contains("zenoh.routers") && e.contains("quic/"), "{e}");
        let text = SECURE_TOML.replacen("certs_dir = \"../out/certs\"", "certs_dir = \"\"", 1);
        let e = parse(&text, "t").expect_err("no certs").to_string();
        assert!(e.contains("zenoh.security.certs_dir"), "{e}");
        let e = parse(
            &SECURE_TOML.replacen("tls = true", "tls = true\nbogus = 1", 1),
            "t",
        )
        .expect_err("unknown key")
        .to_string();
        assert!(e.contains("bogus"), "{e}");
    }

    fn with(replace: &str, by: &str) -> Result<Config, ConfigError> {
        assert!(DEFAULT_TOML.contains(replace), "{replace}");
        parse(&DEFAULT_TOML.replacen(replace, by, 1), "test")
    }

    #[test]
    fn relative_paths_are_taken_from_the_config_files_folder() {
        let dir = std::env::temp_dir().join(format!("bws-config-paths-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("unit.toml");
        let text = DEFAULT_TOML.replacen(
            "font_path = \"/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf\"",
            "font_path = \"/fonts/x.ttf\"",
            1,
        );
        std::fs::write(&path, text).expect("write");
        let c = load_file(&path).expect("load");
        let _ = std::fs::remove_dir_all(&dir);
        let sec = &c.zenoh.security;
        let up = dir.parent().expect("parent");
        assert_eq!(sec.certs_dir, up.join("out/certs"));
        assert_eq!(
            sec.acl_file.as_deref(),
            Some(dir.join("zenoh/acl.json5").as_path())
        );
        assert_eq!(
            c.supervisor.audit_path.as_deref(),
            Some(up.join("out/audit.jsonl").display().to_string().as_str())
        );
        assert_eq!(
            c.viewer.recordings_dir,
            up.join("out/recordings").display().to_string()
        );
        assert_eq!(c.font_path, "/fonts/x.ttf", "absolute paths stay");
        // The built-in default: as if read from ./config/default.toml.
        let d = default_config().expect("default");
        assert_eq!(
            d.zenoh.security.acl_file.as_deref(),
            Some(Path::new("config/zenoh/acl.json5"))
        );
        assert_eq!(d.viewer.recordings_dir, "out/recordings");
    }

    #[test]
    fn access_rules_without_logins_are_refused_in_client_mode() {
        // Client mode through a router, the default ACL, logins off: the router would deny
        // every message without a word. Refused on load, naming both keys.
        let text = DEFAULT_TOML
            .replacen("mode = \"peer\"", "mode = \"client\"", 1)
            .replacen("routers = []", "routers = [\"tcp/127.0.0.1:7450\"]", 1);
        let e = parse(&text, "test").expect_err("acl without auth");
        let m = e.to_string();
        assert!(
            m.contains("zenoh.security.acl_file") && m.contains("zenoh.security.auth"),
            "{m}"
        );
        // Without the rules it is a valid (open) client deployment.
        let open = text.replacen("acl_file = \"zenoh/acl.json5\"", "acl_file = \"\"", 1);
        parse(&open, "test").expect("client mode without access control");
    }

    #[test]
    fn errors_name_the_key() {
        for (from, to, key) in [
            ("rho = 10.0", "rho = -1.0", "controller.twodof.rho"),
            (
                "model = \"dynamic\"",
                "model = \"ragdoll\"",
                "patient.model",
            ),
            (
                "sit_depth_m = 0.45",
                "sit_depth_m = 1.2",
                "patient.sit_depth_m",
            ),
            (
                "fall_time_s = 0.2",
                "fall_time_s = 0.0",
                "patient.fall_time_s",
            ),
            (
                "catch_force_pct_bw = 115.0",
                "catch_force_pct_bw = 140.0",
                "fall.catch_force_pct_bw",
            ),
            (
                "peak_force_pct_bw = 130.0",
                "peak_force_pct_bw = 90.0",
                "fall.peak_force_pct_bw",
            ),
            (
                "catch_payout_share = 0.0",
                "catch_payout_share = 1.5",
                "fall.catch_payout_share",
            ),
            ("filter_hz = 20.0", "filter_hz = -1.0", "fall.filter_hz"),
            (
                "lowered_force_n = 15.0",
                "lowered_force_n = 40.0",
                "fall.lowered_force_n",
            ),
            (
                "end_stop_n_per_m = 15000.0",
                "end_stop_n_per_m = 0.0",
                "sea.end_stop_n_per_m",
            ),
            (
                "max_lower_rate_m_per_s = 0.1\nresume_height_m",
                "max_lower_rate_m_per_s = 0.5\nresume_height_m",
                "supervisor.max_lower_rate_m_per_s",
            ),
            ("kappa = 0.1", "kappa = 0.0", "controller.twodof.kappa"),
            ("dt_s = 0.001", "dt_s = 0.0", "controller.dt_s"),
            ("dt_s = 0.001", "dt_s = 5.0", "controller.dt_s"),
            ("gear_ratio = 3.5", "gear_ratio = -3.5", "plant.gear_ratio"),
            ("kind = \"twodof\"", "kind = \"lqr\"", "controller.kind"),
            (
                "discretization = \"tustin\"",
                "discretization = \"euler\"",
                "controller.discretization",
            ),
            ("kp = 0.08", "kp = -0.08", "controller.pid.kp"),
            ("u_max_v = 10.0", "u_max_v = 0.0", "controller.u_max_v"),
            (
                "sigma_n_n = 0.05",
                "sigma_n_n = -1.0",
                "simulation.sigma_n_n",
            ),
            (
                "motor_den = [1.0, 39.2, 840.0]",
                "motor_den = [0.0, 39.2, 840.0]",
                "plant.motor_den",
            ),
            (
                "# prewarp_hz = 2.0",
                "prewarp_hz = 900.0",
                "controller.prewarp_hz",
            ),
            ("rate_hz = 1000", "rate_hz = 50", "loop.rate_hz"),
            ("unit = \"bws1\"", "unit = \"a/b\"", "loop.unit"),
            (
                "max_command_v = 10.0",
                "max_command_v = 24.0",
                "limits.max_command_v",
            ),
            (
                "max_setpoint_n = 226.0",
                "max_setpoint_n = 950.0",
                "limits.max_setpoint_n",
            ),
            (
                "max_force_n = 228.0",
                "max_force_n = 600.0",
                "limits.max_force_n",
            ),
            (
                "max_setpoint_rate_n_per_s = 400.0",
                "max_setpoint_rate_n_per_s = 150.0",
                "limits.max_setpoint_rate_n_per_s",
            ),
            (
                "max_force_rate_n_per_s = 5000.0",
                "max_force_rate_n_per_s = 1000.0",
                "limits.max_force_rate_n_per_s",
            ),
            (
                "slack_time_ms = 200.0",
                "slack_time_ms = 0.0",
                "limits.slack_time_ms",
            ),
            (
                "initial_force_n = 0.0",
                "initial_force_n = 500.0",
                "sea.initial_force_n",
            ),
            ("mode = \"standing\"", "mode = \"running\"", "patient.mode"),
            (
                "control_loop_listen = \"tcp/127.0.0.1:7447\"",
                "control_loop_listen = \"127.0.0.1\"",
                "zenoh.control_loop_listen",
            ),
            ("mode = \"peer\"", "mode = \"client\"", "zenoh.routers"),
            (
                "max_support_n = 225.0",
                "max_support_n = 1000.0",
                "supervisor.max_support_n",
            ),
            (
                "pretension_n = 20.0",
                "pretension_n = 5.0",
                "supervisor.min_pretension_n",
            ),
            (
                "force_band_min_n = 0.0",
                "force_band_min_n = 15.0",
                "supervisor.force_band_min_n",
            ),
            (
                "max_rate_n_per_s = 200.0",
                "max_rate_n_per_s = 20.0",
                "supervisor.default_rate_n_per_s",
            ),
            ("tick_hz = 500", "tick_hz = 5000", "supervisor.tick_hz"),
            ("tick_hz = 500", "tick_hz = 40", "supervisor.heartbeat_hz"),
            ("mode = \"save\"", "mode = \"print\"", "viewer.mode"),
            (
                "live_url = \"rerun+http://127.0.0.1:9876/proxy\"",
                "live_url = \"http://x\"",
                "viewer.live_url",
            ),
            ("history_s = 20.0", "history_s = 301.0", "loop.history_s"),
            ("history_s = 20.0", "history_s = -1.0", "loop.history_s"),
            (
                "rotate_minutes = 15.0",
                "rotate_minutes = -1.0",
                "viewer.rotate_minutes",
            ),
            (
                "sched_fifo_priority = 80",
                "sched_fifo_priority = 100",
                "loop.sched_fifo_priority",
            ),
            ("u_max_v = 10.0", "u_max_v = 12.0", "controller.u_max_v"),
            (
                "cpu_dma_latency_us = 0",
                "cpu_dma_latency_us = -5",
                "loop.cpu_dma_latency_us",
            ),
            ("watchdog_ms = 50.0", "watchdog_ms = 1.0", "io.watchdog_ms"),
            (
                "command_hold_ms = 5.0",
                "command_hold_ms = 80.0",
                "io.command_hold_ms",
            ),
            (
                "node_rate_hz = 1000.0",
                "node_rate_hz = 5.0",
                "io.node_rate_hz",
            ),
            (
                "max_reading_age_ms = 10.0",
                "max_reading_age_ms = 0.0",
                "io.max_reading_age_ms",
            ),
            (
                "max_answer_lag = 20",
                "max_answer_lag = 0",
                "io.max_answer_lag",
            ),
            (
                "link_fifo_priority = 70",
                "link_fifo_priority = 80",
                "io.link_fifo_priority",
            ),
            (
                "link_fifo_priority = 70",
                "link_fifo_priority = -1",
                "io.link_fifo_priority",
            ),
            (
                "io_node_listen = \"tcp/127.0.0.1:7450\"",
                "io_node_listen = \"127.0.0.1\"",
                "zenoh.io_node_listen",
            ),
        ] {
            let e = with(from, to).expect_err(key);
            assert!(e.to_string().starts_with(key), "{key}: {e}");
        }
    }

    #[test]
    fn a_support_the_sensor_cannot_measure_is_an_error_naming_both_keys() {
        // A 300 mm sensor on the 460 N/m spring measures 138 N: 225 N of support cannot be seen.
        let e = with("sensor_range_m = 0.5", "sensor_range_m = 0.3")
            .expect_err("range")
            .to_string();
        assert!(
            e.starts_with("supervisor.max_support_n")
                && e.contains("limits.sensor_range_m")
                && e.contains("138.0 N"),
            "{e}"
        );
        let c = default_config().expect("defaults");
        assert!(c.limits.max_force_n < c.limits.sensor_range_m * c.plant.spring_n_per_m);
    }

    #[test]
    fn unknown_keys_and_wrong_types_are_rejected() {
        let e = with("rho = 10.0", "rho = 3.0\nrhoo = 1.0").expect_err("unknown");
        assert!(e.to_string().contains("rhoo"), "{e}");
        let e = with("rho = 10.0", "rho = \"three\"").expect_err("type");
        assert!(e.to_string().contains("rho"), "{e}");
        let e = parse("[plant]\n", "x").expect_err("missing");
        assert!(e.to_string().contains("missing field"), "{e}");
    }

    #[test]
    fn the_consoles_https_files_and_zenoh_user_are_checked_and_resolved() {
        let c = default_config().expect("defaults");
        assert_eq!(c.console.zenoh_user, "console");
        assert!(
            c.console.tls.is_none(),
            "plain HTTP unless [console.tls] names files"
        );
        let tls = "zenoh_user = \"console\"\n[console.tls]\ncert = \"c.pem\"\nkey = \"/k.pem\"";
        let dir = std::env::temp_dir().join(format!("bws-config-tls-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("unit.toml");
        std::fs::write(
            &path,
            DEFAULT_TOML.replacen("zenoh_user = \"console\"", tls, 1),
        )
        .expect("write");
        let loaded = load_file(&path).expect("load");
        let _ = std::fs::remove_dir_all(&dir);
        let t = loaded.console.tls.expect("tls");
        assert_eq!(t.cert, dir.join("c.pem"), "relative to the file's folder");
        assert_eq!(t.key, std::path::PathBuf::from("/k.pem"));
        let half = "[console.tls]\ncert = \"c.pem\"";
        let e = with("zenoh_user = \"console\"", half).expect_err("no key");
        assert!(e.to_string().contains("key"), "{e}");
        let empty = "[console.tls]\ncert = \"\"\nkey = \"k.pem\"";
        let e = with("zenoh_user = \"console\"", empty).expect_err("empty cert");
        assert!(e.to_string().starts_with("console.tls.cert"), "{e}");
        for bad in ["", "../therapist", "a b"] {
            let e = with(
                "zenoh_user = \"console\"",
                &format!("zenoh_user = \"{bad}\""),
            )
            .expect_err(bad);
            assert!(
                e.to_string().starts_with("console.zenoh_user"),
                "{bad}: {e}"
            );
        }
    }
}
