//! `bws`: the command-line front end of the bws body-weight-support software.
//!
//! Thin layer over the control core (`bws-control`) and the configuration (`bws-config`):
//! arguments are parsed by clap, merged over the configuration file, validated, and handed to
//! the library; errors are reported once, here, with `anyhow` context.
//!
//! Subcommands: `design` (the five-step 2-DOF design and its analysis), `simulate` (one
//! closed-loop run with figures, CSV and plot), `reproduce` (the paper's simulations against
//! its printed tables) and `tune` (choose rho for step-response targets).

mod args;
mod design;
mod plot;
mod report;
mod reproduce;
mod simulate;
mod tune;

use anyhow::{Context, Result};
use clap::Parser;

fn main() {
    let cli = args::Cli::parse();
    if let Err(e) = run(cli) {
        eprintln!("error: {e:#}");
        std::process::exit(2);
    }
}

fn run(cli: args::Cli) -> Result<()> {
    let config = load_config(cli.config.as_deref())?;
    match cli.command {
        args::Command::Design(a) => design::run(&config, &a),
        args::Command::Simulate(a) => simulate::run(&config, &a),
        args::Command::Reproduce(a) => reproduce::run(&config, &a),
        args::Command::Tune(a) => tune::run(&config, &a),
    }
}

/// `--config FILE`, else `$BWS_CONFIG`, else the built-in `config/default.toml`.
fn load_config(flag: Option<&std::path::Path>) -> Result<bws_config::Config> {
    bws_config::load(flag).context("loading the configuration")
}
