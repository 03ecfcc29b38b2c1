//! # bws-service: what every bws service binary starts with
//!
//! The skeleton of `bws-control-loop`, `bws-supervisor`, `bws-viewer` and `bws router`:
//!
//! - [`main`]: logging from the flags, then the service's body; an error ends the process
//!   with [`EXIT_FAILURE`] and one clear line, a clean stop with 0.
//! - [`configure`]: the configuration file (`--config`, else `$BWS_CONFIG`, else the built-in
//!   `config/default.toml`) with the common flags ([`bws_bus::CommonArgs`]: unit, listen,
//!   connect, mode) applied, and this service's Zenoh session settings.
//! - [`runtime`]: the Tokio runtime for the Zenoh side.
//! - [`Signals`]: SIGINT and SIGTERM, installed once and *before* the ready line, so a signal
//!   right after `ready` still stops the service cleanly (final sample, recording flushed).
//! - [`announce`]: the typed `ready` and `stopped` lines ([`bws_messages::ServiceLine`]) that
//!   launchers and tests wait for.
//! - [`procfs`]: a process's memory, open files and CPU time, for watchers and benchmarks;
//!   the allocator's arenas bounded (by [`main`], first) and its free memory returned.
//! - Structured logs through `tracing`: [`LogArgs`] (`--log-level`, `--log-format text|json`,
//!   else `RUST_LOG`) and [`init_logging`], which sends them to stderr: one line per event, in
//!   text for people (`INFO bws-supervisor: ...`) or JSON for log shippers. By default the bws
//!   crates log at `info` and everything else (Zenoh, Rerun) at `warn`.
//!
//! ```
//! use clap::Parser;
//! #[derive(Parser)]
//! struct Cli {
//!     #[command(flatten)]
//!     log: bws_service::LogArgs,
//! }
//! let cli = Cli::parse_from(["svc", "--log-level", "debug", "--log-format", "json"]);
//! assert_eq!(cli.log.filter().expect("filter").to_string(), "debug");
//! ```

use thiserror::Error;

pub mod link_threads;
pub mod procfs;
use tracing_subscriber::EnvFilter;

/// The filter when neither `--log-level` nor `RUST_LOG` says otherwise: bws at `info`, the
/// libraries at `warn`.
pub const DEFAULT_FILTER: &str = "warn,bws=info,bws_bus=info,bws_config=info,bws_control_loop=info,bws_sim=info,bws_supervisor=info,bws_viewer=info,bws_service=info";

/// How log lines look.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum LogFormat {
    /// `LEVEL message`, for people.
    #[default]
    Text,
    /// One JSON object per line (timestamp, level, target, fields), for log shippers.
    Json,
}

/// The flags every service takes: its configuration file and logging. Flattened into each
/// service's command line, beside its own flags.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ServiceArgs {
    /// Configuration file (default: $BWS_CONFIG, else the built-in config/default.toml).
    #[arg(long, global = true, value_name = "FILE")]
    pub config: Option<std::path::PathBuf>,
    /// Logging.
    #[command(flatten)]
    pub log: LogArgs,
}

/// The logging flags every service takes.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct LogArgs {
    /// Log filter: a level (error, warn, info, debug, trace) or `tracing` directives such as
    /// `info,zenoh=debug` (default: $RUST_LOG, else bws at info and libraries at warn).
    #[arg(long, global = true)]
    pub log_level: Option<String>,
    /// Log line format.
    #[arg(long, global = true, value_enum, default_value_t = LogFormat::Text)]
    pub log_format: LogFormat,
}

/// Logging could not start.
#[derive(Debug, Error)]
pub enum LogError {
    /// `--log-level` or `RUST_LOG` is not a filter.
    #[error("--log-level / RUST_LOG {value:?} is not a log filter: {message}")]
    Filter {
        /// What was given.
        value: String,
        /// Why it is not one.
        message: String,
    },
}

impl LogArgs {
    /// The filter these flags select.
    pub fn filter(&self) -> Result<EnvFilter, LogError> {
        let given = self.log_level.clone().or_else(|| {
            std::env::var("RUST_LOG")
                .ok()
                .filter(|s| !s.trim().is_empty())
        });
        let text = given.unwrap_or_else(|| DEFAULT_FILTER.to_string());
        EnvFilter::try_new(&text).map_err(|e| LogError::Filter {
            value: text,
            message: e.to_string(),
        })
    }
}

/// Installs the process's logger (stderr). A second call is a no-op.
pub fn init_logging(args: &LogArgs) -> Result<(), LogError> {
    let filter = args.filter()?;
    use std::io::IsTerminal;
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .with_target(false);
    let _ = match args.log_format {
        LogFormat::Text => builder.without_time().try_init(),
        LogFormat::Json => builder.json().try_init(),
    };
    Ok(())
}

/// The exit status of a service that could not start (configuration, ports, certificates) or
/// failed while running. A service stopped by SIGINT/SIGTERM exits with 0.
pub const EXIT_FAILURE: u8 = 2;

/// A service's `main`: bounds the allocator's arenas ([`procfs::bound_arenas`]), installs
/// logging from `log`, logs its memory every five minutes ([`procfs::report_heap`]), runs
/// `body`, and turns its error into one line on stderr (`<name>: error: <cause: cause ...>`)
/// and [`EXIT_FAILURE`].
pub fn main<E: std::fmt::Display>(
    name: &str,
    log: LogArgs,
    body: impl FnOnce() -> Result<(), E>,
) -> std::process::ExitCode {
    procfs::bound_arenas(procfs::ARENAS);
    if let Err(e) = init_logging(&log) {
        eprintln!("{name}: error: {e}");
        return std::process::ExitCode::from(EXIT_FAILURE);
    }
    procfs::report_heap(name);
    match body() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{name}: error: {e:#}");
            std::process::ExitCode::from(EXIT_FAILURE)
        }
    }
}

/// Why a service could not read its configuration.
#[derive(Debug, Error)]
pub enum StartError {
    /// The configuration file is missing or invalid (the message names the key).
    #[error("loading the configuration: {0}")]
    Config(#[from] bws_config::ConfigError),
    /// A common flag is invalid.
    #[error("{0}")]
    Flags(#[from] bws_bus::BusError),
}

/// The configuration (`path`, else `$BWS_CONFIG`, else the built-in defaults) with the common
/// flags applied, and service `me`'s Zenoh session settings.
pub fn configure(
    path: Option<&std::path::Path>,
    common: &bws_bus::CommonArgs,
    me: bws_config::Service,
) -> Result<(bws_config::Config, bws_bus::ZenohConfig), StartError> {
    let mut cfg = bws_config::load(path)?;
    let z = common.apply(&mut cfg, me)?;
    Ok((cfg, z))
}

/// The multi-thread Tokio runtime of a service's Zenoh side (Zenoh needs the multi-thread
/// scheduler), with `workers` threads.
pub fn runtime(workers: usize) -> std::io::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(workers)
        .enable_all()
        .build()
}

/// SIGINT and SIGTERM, installed once (a `ctrl_c()` future made anew each turn of a loop
/// misses a signal that arrives between two turns). Install before the ready line.
pub struct Signals {
    term: tokio::signal::unix::Signal,
    int: tokio::signal::unix::Signal,
}

impl Signals {
    /// Installs the handlers (inside a Tokio runtime).
    pub fn install() -> std::io::Result<Self> {
        use tokio::signal::unix::{signal, SignalKind};
        Ok(Self {
            term: signal(SignalKind::terminate())?,
            int: signal(SignalKind::interrupt())?,
        })
    }

    /// Waits for the next SIGINT or SIGTERM and says which.
    pub async fn recv(&mut self) -> &'static str {
        tokio::select! {
            _ = self.int.recv() => "SIGINT",
            _ = self.term.recv() => "SIGTERM",
        }
    }
}

/// Prints a lifecycle line ([`bws_messages::ServiceLine`]) on stdout and flushes it: the
/// `ready` line that launchers and tests wait for (install signal handlers before it), or the
/// `stopped` report.
pub fn announce(line: &bws_messages::ServiceLine) {
    use std::io::Write;
    let text = serde_json::to_string(line).unwrap_or_default();
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{text}");
    let _ = out.flush();
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn main_maps_errors_to_the_failure_status() {
        let log = LogArgs::default();
        assert_eq!(
            main("t", log.clone(), || Ok::<(), String>(())),
            std::process::ExitCode::SUCCESS
        );
        assert_eq!(
            main("t", log.clone(), || Err("no".to_string())),
            std::process::ExitCode::from(EXIT_FAILURE)
        );
    }

    #[test]
    fn configure_applies_the_common_flags_and_names_a_bad_one() {
        let common = bws_bus::CommonArgs {
            unit: Some("ward-7".into()),
            ..Default::default()
        };
        let (cfg, _) = configure(None, &common, bws_config::Service::Supervisor).expect("defaults");
        assert_eq!(cfg.loop_.unit, "ward-7");
        let bad = bws_bus::CommonArgs {
            mode: Some("sideways".into()),
            ..Default::default()
        };
        let e = configure(None, &bad, bws_config::Service::Supervisor)
            .expect_err("bad mode")
            .to_string();
        assert!(e.contains("--mode sideways"), "{e}");
    }

    #[tokio::test]
    async fn signals_are_received_once_installed() {
        let mut s = Signals::install().expect("install");
        let sent = std::process::Command::new("kill")
            .args(["-TERM", &std::process::id().to_string()])
            .status()
            .expect("kill");
        assert!(sent.success());
        assert_eq!(s.recv().await, "SIGTERM");
    }

    #[test]
    fn a_ready_line_is_flat_json_with_the_details() {
        let l = bws_messages::ServiceLine::new(
            bws_messages::Lifecycle::Ready,
            "supervisor",
            Some("bws1"),
            serde_json::json!({"epoch": 7, "listen": ["tcp/127.0.0.1:7448"]}),
        );
        let v = serde_json::to_value(&l).expect("json");
        assert_eq!(v["event"], "ready");
        assert_eq!(v["service"], "supervisor");
        assert_eq!(v["unit"], "bws1");
        assert_eq!(v["epoch"], 7);
        assert_eq!(v["pid"], std::process::id());
        let back: bws_messages::ServiceLine = serde_json::from_value(v).expect("back");
        assert_eq!(back, l);
    }

    #[test]
    fn the_default_filter_parses_and_a_bad_one_is_named() {
        let d = LogArgs::default();
        if std::env::var("RUST_LOG").is_err() {
            let f = d.filter().expect("default").to_string();
            for directive in DEFAULT_FILTER.split(',') {
                assert!(f.split(',').any(|d| d == directive), "{directive} in {f}");
            }
        }
        let bad = LogArgs {
            log_level: Some("info,=[".into()),
            log_format: LogFormat::Text,
        };
        let e = bad.filter().expect_err("bad").to_string();
        assert!(e.contains("--log-level") && e.contains("info,=["), "{e}");
    }
}
