//! `appj`: the offline and monitoring tools of the APPJ NPV-DeePC project.

use anyhow::Context;
use appj::node::net::{NetArgs, Role};
use appj_msgs::JetId;
use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// Tools for the plasma-jet NPV-DeePC project.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Print a live line per measurement of a jet (Ts, Tg, d, and the latest P, q).
    Monitor {
        /// Jet id.
        #[arg(long, default_value = appj_msgs::DEFAULT_JET)]
        jet: JetId,
        /// Stop after this many measurements (run until Ctrl-C otherwise).
        #[arg(long)]
        count: Option<u64>,
        #[command(flatten)]
        net: NetArgs,
    },
}

fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Monitor { jet, count, net } => runtime()?.block_on(async {
            let session = net.open(Role::Connector).await?;
            let result = appj::node::monitor::run_monitor(
                &session,
                &jet,
                count,
                std::io::stdout().lock(),
                appj::node::shutdown_signal(),
            )
            .await;
            session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
            result.map(|_| ())
        }),
    }
}

fn main() -> ExitCode {
    appj::node::init_logging();
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("appj: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
