//! `controller-node`: the predictive controller daemon on Zenoh. `main` parses the command line
//! and calls [`appj::node::controller::run_controller`].

use anyhow::Context;
use appj::control::factory::{
    build, training_data, ControllerKind, ControllerSources, TrainingSource,
};
use appj::control::{ControlConfig, ObjectiveKind};
use appj::jet::JetSpec;
use appj::node::controller::{
    check_jet, run_controller, ControllerCore, ControllerSettings, Reference,
};
use appj::node::net::{NodeArgs, Role};
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

/// The NPV-DeePC controller node.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the controller daemon: answer every measurement with a setpoint.
    Run(RunArgs),
}

#[derive(Debug, clap::Args)]
struct RunArgs {
    #[command(flatten)]
    node: NodeArgs,
    /// Which controller.
    #[arg(long, value_enum, default_value_t = ControllerKind::Npv)]
    controller: ControllerKind,
    /// The HyperDNN model directory (NPV-DeePC), or an ensemble of them (`appj train
    /// --members`), whose networks the controller averages.
    #[arg(long, default_value = "models/npv-c3")]
    model: PathBuf,
    /// The plain DNN model directory (Neural DeePC), or an ensemble of them.
    #[arg(long, default_value = "models/neural-dnn")]
    dnn_model: PathBuf,
    /// A recording of the jet (`appj identify`) or any time series: DeePC's Hankel matrices
    /// and MPC's model come from its training part instead of the simulator's data.
    #[arg(long, value_name = "FILE")]
    data: Option<PathBuf>,
    /// Controller configuration (TOML); the built-in defaults if absent.
    #[arg(long)]
    config: Option<PathBuf>,
    /// The jet's outputs and limits: a jet file or a plant variant with `outputs` and
    /// `[limits]` (src/jet.rs). The controller plans within these input bounds and needs a
    /// model of outputs the jet measures. The paper's jet (Ts and Tg, Table I) if absent.
    #[arg(long, value_name = "FILE")]
    jet_file: Option<PathBuf>,
    /// Ts reference until a change arrives on appj/{jet}/reference: `tracking` (the
    /// experiment's schedule), a constant in °C (`39.5`), or steps `start_s:ts_c,…` in model
    /// seconds (`0:37,30:40`); every value within the jet's Ts bounds (25–42.5 °C on the
    /// paper's jet, see --jet-file).
    #[arg(long, default_value = "tracking")]
    reference: Reference,
    /// Period of the measurements, s (a step slower than this is a deadline miss).
    #[arg(long, default_value_t = 0.5)]
    period: f64,
    /// Another jet this process controls too, with a controller of its own built the same way
    /// (repeatable): one process, one Zenoh session, for many jets.
    #[arg(long, value_name = "JET")]
    also_jet: Vec<appj_msgs::JetId>,
}

async fn run(args: RunArgs) -> anyhow::Result<()> {
    let kind = args.controller;
    let mut config = match &args.config {
        Some(p) => ControlConfig::load(p)?,
        None => ControlConfig::default(),
    };
    let jet_spec = match &args.jet_file {
        Some(p) => JetSpec::load(p)?,
        None => JetSpec::paper(),
    };
    config.limits = jet_spec.limits;
    args.reference
        .check_within(jet_spec.limits.outputs.ts_c)
        .map_err(|e| anyhow::anyhow!("--reference: {e}"))?;
    let period = Duration::try_from_secs_f64(args.period)
        .ok()
        .filter(|p| !p.is_zero())
        .with_context(|| format!("--period must be > 0 s, got {}", args.period))?;
    // A solve may use at most half the period, so that the fallback still goes out in time.
    let half_period_ms = period.as_secs_f64() * 1e3 / 2.0;
    if config.sqp.max_time_ms > half_period_ms {
        tracing::info!(
            max_time_ms = half_period_ms,
            "SQP time cap lowered to half the period"
        );
        config.sqp.max_time_ms = half_period_ms;
    }
    let mut sources = ControllerSources::shipped(std::path::Path::new("."));
    sources.npv_model = args.model;
    sources.neural_model = args.dnn_model;
    if let Some(path) = args.data {
        if matches!(kind, ControllerKind::Npv | ControllerKind::Neural) {
            tracing::warn!(
                "--data is for DeePC and MPC; {} uses its model only (train it on the recording with `appj train --data`)",
                kind.name()
            );
        }
        sources.data = TrainingSource::Recorded(path);
    }
    // DeePC and MPC are built from the training data: a recording, or the simulator's,
    // regenerated (deterministically) here.
    let train = match kind {
        ControllerKind::Deepc | ControllerKind::Mpc => Some(training_data(&sources.data)?),
        ControllerKind::Npv | ControllerKind::Neural => None,
    };
    let jets: Vec<appj_msgs::JetId> = std::iter::once(args.node.jet)
        .chain(args.also_jet)
        .collect();
    if let Some(twice) = jets
        .iter()
        .enumerate()
        .find_map(|(i, j)| jets[..i].contains(j).then_some(j))
    {
        anyhow::bail!("jet {twice} is given twice");
    }
    // Every controller is built before the session opens: a bad model stops the daemon first.
    let mut cores = Vec::with_capacity(jets.len());
    for jet in jets {
        let controller = build(
            kind,
            ObjectiveKind::Tracking,
            &config,
            &sources,
            train.as_ref(),
        )?;
        let plan = check_jet(controller.as_ref(), &jet_spec).map_err(anyhow::Error::msg)?;
        tracing::info!(jet = %jet, "{plan}");
        let settings = ControllerSettings {
            jet,
            period,
            max_age: period * 2,
            reference: args.reference.clone(),
            limits: jet_spec.limits,
            ..ControllerSettings::default()
        };
        cores.push(ControllerCore::new(settings, controller));
    }
    let session = args.node.net.open(Role::Connector).await?;
    let shutdown = appj::node::shutdown_signal();
    let (stop, stopped) = tokio::sync::watch::channel(false);
    let mut loops = tokio::task::JoinSet::new();
    for core in cores {
        let (session, mut stopped) = (session.clone(), stopped.clone());
        loops.spawn(async move {
            run_controller(&session, core, async move {
                let _ = stopped.wait_for(|s| *s).await;
            })
            .await
        });
    }
    drop(stopped);
    // Until Ctrl-C, or until one jet's loop ends with an error (then every loop stops).
    let mut result = Ok(());
    tokio::select! {
        _ = shutdown => {}
        Some(ended) = loops.join_next() => {
            result = ended.map_err(anyhow::Error::from).and_then(|r| r.map(|_| ()));
        }
    }
    let _ = stop.send(true);
    while let Some(ended) = loops.join_next().await {
        let ended = ended
            .map_err(anyhow::Error::from)
            .and_then(|r| r.map(|_| ()));
        if result.is_ok() {
            result = ended;
        }
    }
    session.close().await.map_err(appj::node::zenoh_error)?;
    result
}

fn main() -> ExitCode {
    appj::node::init_logging();
    let Command::Run(args) = Cli::parse().command;
    let result = appj::node::runtime().and_then(|rt| rt.block_on(run(args)));
    appj::cli::exit_code("controller-node", result)
}
