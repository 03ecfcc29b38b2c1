//! `bws-supervisor`: the command line; the service is [`bws_supervisor::service`].

use clap::Parser;

#[derive(Debug, Parser)]
#[command(
    name = "bws-supervisor",
    version,
    about = "The bws supervisor: therapist commands, safety limits and the session state machine"
)]
struct Cli {
    #[command(flatten)]
    args: bws_supervisor::service::Args,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let log = cli.args.service.log.clone();
    bws_service::main("bws-supervisor", log, || {
        bws_supervisor::service::run(cli.args)
    })
}
