//! `bws-viewer`: the command line; the service is [`bws_viewer::service`].

use clap::Parser;

#[derive(Debug, Parser)]
#[command(
    name = "bws-viewer",
    version,
    about = "Stream bws telemetry to Rerun (headless .rrd or live)"
)]
struct Cli {
    #[command(flatten)]
    args: bws_viewer::service::Args,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let log = cli.args.service.log.clone();
    bws_service::main("bws-viewer", log, || bws_viewer::service::run(cli.args))
}
