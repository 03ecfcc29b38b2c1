//! # bws-service: what every bws service binary starts with
//!
//! Structured logs through `tracing`: [`LogArgs`] (`--log-level`, `--log-format text|json`,
//! else `RUST_LOG`) and [`init_logging`], which sends them to stderr: one line per event, in
//! text for people (`INFO bws-supervisor: ...`) or JSON for log shippers. By default the bws
//! crates log at `info` and everything else (Zenoh, Rerun) at `warn`.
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
use tracing_subscriber::EnvFilter;

/// The filter when neither `--log-level` nor `RUST_LOG` says otherwise: bws at `info`, the
/// libraries at `warn`.
pub const DEFAULT_FILTER: &str = "warn,bws=info,bws_bus=info,bws_config=info,bws_control_loop=info,bws_supervisor=info,bws_viewer=info,bws_service=info";

/// How log lines look.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum LogFormat {
    /// `LEVEL message`, for people.
    #[default]
    Text,
    /// One JSON object per line (timestamp, level, target, fields), for log shippers.
    Json,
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
