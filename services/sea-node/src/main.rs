//! `bws-sea-node`: the command line; the service is [`bws_sea_node::service`].

use clap::Parser;

#[derive(Debug, Parser)]
#[command(
    name = "bws-sea-node",
    version,
    about = "The simulated SEA and patient as an I/O node over Zenoh (bws/<unit>/io/...)"
)]
struct Cli {
    #[command(flatten)]
    args: bws_sea_node::service::Args,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let log = cli.args.service.log.clone();
    bws_service::main("bws-sea-node", log, || bws_sea_node::service::run(cli.args))
}
