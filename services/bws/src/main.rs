//! `bws`: the command-line front end of the bws body-weight-support software.
//!
//! Thin layer over the control core (`bws-control`) and the configuration (`bws-config`):
//! arguments are parsed by clap, merged over the configuration file, validated, and handed to
//! the library; errors are reported once, here, with `anyhow` context.
//!
//! Subcommands: `design` (the five-step 2-DOF design and its analysis), `simulate` (one
//! closed-loop run with figures, CSV and plot), `reproduce` (the paper's simulations against
//! its printed tables), `tune` (choose rho for step-response targets), `identify` (the motor
//! model from a recorded excitation run), `up` (start the three
//! services), `demo` (`up` plus a scripted session and its summary), `ctl` (the therapist
//! client) and `router` (a Zenoh router for client mode, where security is enforced).
//!
//! Exit codes: 0 success, 1 a command was rejected or the demo failed, 2 an error (bad
//! arguments or configuration), 3 no supervisor answered (`ctl`).

mod args;
// The therapist client, shared with anyone who builds one (`bws-client`).
use bws_client as client;
mod console;
mod ctl;
mod demo;
mod design;
mod fleet;
mod identify;
mod launch;
mod plot;
mod record;
mod report;
mod reproduce;
mod router;
mod rrd;
mod simulate;
mod soak;
mod tune;

use anyhow::{Context, Result};
use clap::Parser;

fn main() {
    let cli = args::Cli::parse();
    match run(cli) {
        Ok(code) => std::process::exit(code),
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::exit(2);
        }
    }
}

fn run(cli: args::Cli) -> Result<i32> {
    let config = load_config(cli.config.as_deref())?;
    let async_rt = || bws_service::runtime(2).context("starting the async runtime");
    // The services get the same configuration file: the flag, else $BWS_CONFIG (inherited).
    let file = cli.config.clone();
    match cli.command {
        args::Subcmd::Design(a) => design::run(&config, &a).map(|()| 0),
        args::Subcmd::Simulate(a) => simulate::run(&config, &a).map(|()| 0),
        args::Subcmd::Reproduce(a) => reproduce::run(&config, &a).map(|()| 0),
        args::Subcmd::Tune(a) => tune::run(&config, &a).map(|()| 0),
        args::Subcmd::Identify(a) => identify::run(&config, file.as_deref(), &a).map(|()| 0),
        args::Subcmd::Up(a) => async_rt()?.block_on(launch::up(config, file, &a)),
        args::Subcmd::Demo(a) => async_rt()?.block_on(demo::run(config, file, &a)),
        args::Subcmd::Soak(a) => async_rt()?.block_on(soak::run(config, file, &a)),
        args::Subcmd::Ctl(a) => async_rt()?.block_on(ctl::run(config, &a)),
        args::Subcmd::Router(a) => async_rt()?.block_on(router::run(config, &a)),
        args::Subcmd::Console(a) => async_rt()?.block_on(console::run(config, &a)),
        args::Subcmd::Fleet(a) => async_rt()?.block_on(fleet::run(config, &a)),
    }
}

/// `--config FILE`, else `$BWS_CONFIG`, else the built-in `config/default.toml`.
fn load_config(flag: Option<&std::path::Path>) -> Result<bws_config::Config> {
    bws_config::load(flag).context("loading the configuration")
}
