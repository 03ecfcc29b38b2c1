//! `bws-control-loop`: the control-loop service binary.
//!
//! `bws-control-loop [run]` starts the real-time loop and its Zenoh side and runs until
//! SIGINT/SIGTERM (or `--duration-s`); on a signal it holds (0 V, the winch holds the cable),
//! publishes a final sample and statistics, and exits 0. When it is up it prints one JSON line
//! `{"event":"ready",...}` on stdout, which launchers and tests wait for.
//! `bench` runs the service for a while with a subscriber attached and reports timing, CPU and
//! memory; `walking-report` runs the walking-disturbance scenario offline, `fall-report` the
//! falls, stumbles, sitting and long walks of the dynamic patient with and without the arrest.
//!
//! This file is the command line only: the service is [`bws_control_loop::service`], the
//! benchmark [`bws_control_loop::bench`], the reports [`bws_control_loop::reports`].

use anyhow::Result;
use bws_control_loop::bench::{self, BenchArgs};
#[cfg(feature = "sim")]
use bws_control_loop::reports::print::{self, FallArgs, WalkingArgs};
use bws_control_loop::service::{self, RunArgs};
use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(
    name = "bws-control-loop",
    version,
    about = "The bws control-loop service: real-time force control over Zenoh"
)]
struct Cli {
    #[command(flatten)]
    service: bws_service::ServiceArgs,
    #[command(subcommand)]
    command: Option<Cmd>,
    #[command(flatten)]
    run: RunArgs,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Run the service (the default).
    Run(RunArgs),
    /// Run the service with a telemetry subscriber attached and report timing, CPU and memory.
    Bench(BenchArgs),
    /// Walking-disturbance figures for the 2-DOF controller and the PID (offline).
    #[cfg(feature = "sim")]
    WalkingReport(WalkingArgs),
    /// Fall-arrest figures of the dynamic patient (offline, simulated time).
    #[cfg(feature = "sim")]
    FallReport(FallArgs),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    bws_service::main("bws-control-loop", cli.service.log.clone(), || {
        real_main(cli)
    })
}

fn real_main(cli: Cli) -> Result<()> {
    match cli.command {
        #[cfg(feature = "sim")]
        Some(Cmd::WalkingReport(w)) => print::walking_report(
            &service::load(cli.service.config.as_deref(), &RunArgs::default())?.0,
            &w,
        ),
        #[cfg(feature = "sim")]
        Some(Cmd::FallReport(f)) => print::fall_report(
            &service::load(cli.service.config.as_deref(), &RunArgs::default())?.0,
            &f,
        ),
        Some(Cmd::Bench(b)) => {
            let (cfg, z) = service::load(cli.service.config.as_deref(), &b.run)?;
            bench::run(cfg, z, &b, cli.service.config.as_deref())
        }
        Some(Cmd::Run(a)) => {
            let (cfg, z) = service::load(cli.service.config.as_deref(), &a)?;
            service::run(cfg, z, a.duration_s, None)
        }
        None => {
            let (cfg, z) = service::load(cli.service.config.as_deref(), &cli.run)?;
            service::run(cfg, z, cli.run.duration_s, None)
        }
    }
}
