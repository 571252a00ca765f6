//! `appj`: the command-line tools of the project (dataset generation, HyperDNN training,
//! evaluation, the network study, the inference benchmark, and watching a running jet). `main`
//! only parses arguments and calls the library.

use anyhow::{Context, Result};
use appj::data::{GenerateSettings, Horizons, Split};
use appj::nn::{Model, Preset};
use appj::node::net::{NodeArgs, Role};
use appj::pipeline::{self, TrainRequest};
use appj::train::{EpochReport, TrainSettings};
use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

#[derive(Parser)]
#[command(
    name = "appj",
    version,
    about = "NPV-DeePC for an atmospheric pressure plasma jet"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the open-loop experiment on the simulated jet and write the time series (JSON).
    GenData(GenDataArgs),
    /// Train a HyperDNN (or with --no-hyper a plain DNN) and write the model directory.
    Train(TrainArgs),
    /// Print the metrics of a model (JSON), on data regenerated from its recorded seed.
    Evaluate(EvaluateArgs),
    /// Train C1–C5 with identical settings and print the paper's table (markdown and JSON).
    Study(StudyArgs),
    /// Time the predictor's hot path (forward pass and Jacobians) and print a table.
    BenchNn(BenchArgs),
    /// Print a live line per control step of a jet (Ts, Tg, d, P, q, reference, step time),
    /// optionally recording it as CSV.
    Monitor(MonitorArgs),
    /// Draw a CSV trace (an `appj monitor --record` file or an experiment trace) as an SVG.
    Plot(PlotArgs),
    /// Print the figures of an `appj monitor --record` file (latency, statuses, RMSE) as JSON.
    Summary {
        /// The recording.
        file: PathBuf,
    },
    /// Run an experiment of the paper in lock-step simulation and write its results.
    Experiment(ExperimentArgs),
    /// Time one control step of each controller over closed-loop runs and print a table.
    Bench(BenchStepArgs),
}

#[derive(Args)]
struct BenchStepArgs {
    /// `npv`, `neural`, `deepc`, `mpc`, a comma-separated list, or `all`.
    #[arg(long, default_value = "all")]
    controller: String,
    /// Timed closed-loop runs of the `tracking` scenario (240 steps each) per controller.
    #[arg(long, default_value_t = 3)]
    runs: usize,
    /// Controller configuration (TOML; default `configs/control.toml`).
    #[arg(long, default_value = "configs/control.toml")]
    config: PathBuf,
}

#[derive(Args)]
struct ExperimentArgs {
    /// `tracking`, `distance-sweep` or `dose`.
    scenario: appj::experiment::ScenarioKind,
    /// `npv`, `neural`, `deepc`, `mpc`, a comma-separated list, or `all`.
    #[arg(long, default_value = "all")]
    controller: String,
    /// Also run the noisy variant (σ = 0.2 °C on Ts and Tg).
    #[arg(long)]
    noise: bool,
    /// Output directory (default `runs/experiment-SCENARIO`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Controller configuration (TOML; default `configs/control.toml`, else the built-in
    /// defaults).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Directory holding `models/` (default: the current directory).
    #[arg(long, default_value = ".")]
    root: PathBuf,
    /// NPV-DeePC's HyperDNN model directory, to compare another model with the shipped one
    /// [default: ROOT/models/npv-c3].
    #[arg(long, value_name = "DIR")]
    model: Option<PathBuf>,
    /// Neural DeePC's plain DNN model directory [default: ROOT/models/neural-dnn].
    #[arg(long, value_name = "DIR")]
    dnn_model: Option<PathBuf>,
}

impl ExperimentArgs {
    /// The shipped models under `--root`, each replaced by its option if given.
    fn sources(&self) -> appj::experiment::suite::SuiteSources {
        let mut sources = appj::experiment::suite::SuiteSources::shipped(&self.root);
        if let Some(m) = &self.model {
            sources.npv_model = m.clone();
        }
        if let Some(m) = &self.dnn_model {
            sources.neural_model = m.clone();
        }
        sources
    }
}

#[derive(Args)]
struct MonitorArgs {
    #[command(flatten)]
    node: NodeArgs,
    /// Stop after this many measurements (run until Ctrl-C otherwise).
    #[arg(long)]
    count: Option<u64>,
    /// Also write every row to this CSV file (flushed row by row; `appj plot` draws it).
    #[arg(long, value_name = "FILE")]
    record: Option<PathBuf>,
}

#[derive(Args)]
struct PlotArgs {
    /// The CSV trace.
    file: PathBuf,
    /// The SVG to write (default: the trace's path with `.svg`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Add the thermal-dose panel (needs a `cem_min` column).
    #[arg(long)]
    dose: bool,
}

fn plot(a: PlotArgs) -> Result<()> {
    let rows = appj::plot::read_csv(&a.file)?;
    let out = a.out.unwrap_or_else(|| a.file.with_extension("svg"));
    let label = a
        .file
        .file_stem()
        .map_or("run".into(), |s| s.to_string_lossy());
    let series = [appj::plot::Series {
        label: &label,
        rows: &rows,
    }];
    appj::plot::draw(&out, &a.file.display().to_string(), &series, a.dose)?;
    eprintln!("{} samples drawn to {}", rows.len(), out.display());
    Ok(())
}

fn experiment(a: ExperimentArgs) -> Result<()> {
    use appj::control::ControlConfig;
    use appj::experiment::suite::{run_scenario, ControllerKind};
    let kinds = ControllerKind::parse_list(&a.controller).map_err(anyhow::Error::msg)?;
    let default_config = a.root.join("configs/control.toml");
    let config = match &a.config {
        Some(path) => ControlConfig::load(path)?,
        None if default_config.exists() => ControlConfig::load(&default_config)?,
        None => ControlConfig::default(),
    };
    let scenario_name = serde_json::to_value(a.scenario)?
        .as_str()
        .unwrap_or("experiment")
        .to_owned();
    let sources = a.sources();
    let out = a
        .out
        .unwrap_or_else(|| PathBuf::from(format!("runs/experiment-{scenario_name}")));
    let (traces, metrics) = run_scenario(a.scenario, &kinds, a.noise, &config, &sources)?;
    appj::experiment::report::write_all(&out, &traces, &metrics)?;
    println!("{}", appj::experiment::report::markdown_table(&metrics));
    eprintln!("results, traces and figures in {}", out.display());
    Ok(())
}

fn monitor(a: MonitorArgs) -> Result<()> {
    use appj::node::monitor::{run_monitor, MonitorSinks};
    // Created before the session opens, so a bad path fails at once.
    let mut record = a
        .record
        .as_ref()
        .map(|p| {
            std::fs::File::create(p)
                .map(std::io::BufWriter::new)
                .with_context(|| format!("creating the recording {}", p.display()))
        })
        .transpose()?;
    let mut stdout = std::io::stdout();
    appj::node::runtime()?.block_on(async {
        let session = a.node.net.open(Role::Connector).await?;
        let sinks = MonitorSinks {
            table: &mut stdout,
            record: record
                .as_mut()
                .map(|r| r as &mut (dyn std::io::Write + Send)),
        };
        let result = run_monitor(
            &session,
            &a.node.jet,
            a.count,
            sinks,
            appj::node::shutdown_signal(),
        )
        .await;
        session.close().await.map_err(appj::node::zenoh_error)?;
        result.map(|_| ())
    })
}

#[derive(Args)]
struct DataGenArgs {
    /// Samples of the open-loop experiment when data are generated.
    #[arg(long, default_value_t = GenerateSettings::default().samples)]
    samples: usize,
    /// Seed of the open-loop experiment when data are generated.
    #[arg(long, default_value_t = GenerateSettings::default().seed)]
    data_seed: u64,
    /// Shortest and longest hold of each random input when data are generated, samples, as
    /// `MIN:MAX` [default: 1:20].
    #[arg(long, value_parser = parse_hold)]
    input_hold: Option<(usize, usize)>,
}

fn parse_hold(s: &str) -> Result<(usize, usize), String> {
    let (lo, hi) = s
        .split_once(':')
        .ok_or_else(|| format!("expected MIN:MAX samples, got {s:?}"))?;
    let parse = |v: &str| {
        v.trim()
            .parse::<usize>()
            .map_err(|e| format!("{v:?} is not a number of samples: {e}"))
    };
    let (lo, hi) = (parse(lo)?, parse(hi)?);
    if lo == 0 || hi < lo {
        return Err(format!("need 1 ≤ MIN ≤ MAX, got {lo}:{hi}"));
    }
    Ok((lo, hi))
}

impl DataGenArgs {
    fn settings(&self) -> GenerateSettings {
        GenerateSettings {
            samples: self.samples,
            seed: self.data_seed,
            input_hold: self
                .input_hold
                .unwrap_or(GenerateSettings::default().input_hold),
            ..GenerateSettings::default()
        }
    }
}

#[derive(Args)]
struct GenDataArgs {
    /// Output file (JSON time series).
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    gen: DataGenArgs,
}

#[derive(Args)]
struct TrainingArgs {
    /// Maximum number of epochs.
    #[arg(long, default_value_t = TrainSettings::default().epochs)]
    epochs: usize,
    /// Seed of initialisation and shuffling.
    #[arg(long, default_value_t = TrainSettings::default().seed)]
    seed: u64,
    /// Weight of the condition-number penalty.
    #[arg(long, default_value_t = TrainSettings::default().lambda_kappa)]
    lambda_kappa: f64,
    /// Decay of a moving average of the weights that is validated and saved (0: off).
    #[arg(long, default_value_t = TrainSettings::default().weight_ema)]
    weight_ema: f64,
    /// Initial learning rate of Adam.
    #[arg(long, default_value_t = TrainSettings::default().learning_rate)]
    lr: f64,
    /// Mini-batch size.
    #[arg(long, default_value_t = TrainSettings::default().batch_size)]
    batch_size: usize,
    /// Early-stopping patience, epochs.
    #[arg(long, default_value_t = TrainSettings::default().patience)]
    patience: usize,
    /// Epochs without improvement before the learning rate is halved.
    #[arg(long, default_value_t = TrainSettings::default().lr_patience)]
    lr_patience: usize,
}

impl TrainingArgs {
    fn settings(&self) -> TrainSettings {
        TrainSettings {
            epochs: self.epochs,
            seed: self.seed,
            lambda_kappa: self.lambda_kappa,
            weight_ema: self.weight_ema,
            learning_rate: self.lr,
            batch_size: self.batch_size,
            patience: self.patience,
            lr_patience: self.lr_patience,
            ..TrainSettings::default()
        }
    }
}

#[derive(Args)]
struct TrainArgs {
    /// Network configuration (scenarios.md, network-study).
    #[arg(long, value_enum, default_value = "c3")]
    config: Preset,
    /// Drop the hypernetwork: the plain DNN of the Neural DeePC baseline.
    #[arg(long)]
    no_hyper: bool,
    /// Time series to train on (JSON); generated with the default seed if absent.
    #[arg(long)]
    data: Option<PathBuf>,
    /// Output model directory.
    #[arg(long)]
    out: PathBuf,
    /// Fine-tune this trained model (same configuration) instead of starting from random
    /// weights: its least-squares output layer is the starting output layer and its scalers
    /// are kept.
    #[arg(long, value_name = "MODEL_DIR")]
    init_from: Option<PathBuf>,
    #[command(flatten)]
    gen: DataGenArgs,
    #[command(flatten)]
    training: TrainingArgs,
}

#[derive(Args)]
struct EvaluateArgs {
    /// Model directory.
    #[arg(long)]
    model: PathBuf,
    /// Time series to evaluate on instead of regenerating the recorded one.
    #[arg(long)]
    data: Option<PathBuf>,
}

#[derive(Args)]
struct StudyArgs {
    /// Time series to train on (JSON); generated with the default seed if absent.
    #[arg(long)]
    data: Option<PathBuf>,
    /// Also write the study as JSON to this file.
    #[arg(long)]
    json: Option<PathBuf>,
    #[command(flatten)]
    gen: DataGenArgs,
    #[command(flatten)]
    training: TrainingArgs,
}

#[derive(Args)]
struct BenchArgs {
    /// Model directory.
    #[arg(long, default_value = "models/npv-c3")]
    model: PathBuf,
    /// Timed repetitions per call.
    #[arg(long, default_value_t = 20_000)]
    reps: usize,
}

fn stop_flag() -> Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    ctrlc::set_handler(move || {
        eprintln!("\ninterrupted: finishing with the best weights so far");
        s.store(true, Ordering::Relaxed);
    })
    .context("installing the Ctrl-C handler")?;
    Ok(stop)
}

fn progress(epochs: usize, prefix: &str) -> ProgressBar {
    let pb = ProgressBar::new(epochs as u64);
    pb.set_style(
        ProgressStyle::with_template("{prefix} [{elapsed_precise}] {bar:30} {pos}/{len} {msg}")
            .expect("valid template"),
    );
    pb.set_prefix(prefix.to_string());
    pb
}

fn report(pb: &ProgressBar, r: &EpochReport) {
    let msg = format!(
        "train {:.3e} val {:.3e} (mse {:.3e}, κ {:.2}) lr {:.1e} best {}",
        r.train_loss, r.val_loss, r.val_mse, r.val_kappa, r.lr, r.best_epoch
    );
    if pb.is_hidden() && r.epoch % 10 == 0 {
        // No terminal (e.g. a log file): a plain line every 10 epochs instead of the bar.
        eprintln!("epoch {} [{:.0} s] {msg}", r.epoch, r.elapsed_s);
    }
    pb.set_position(r.epoch as u64);
    pb.set_message(msg);
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::GenData(a) => {
            let ts = appj::data::generate(&a.gen.settings())?;
            ts.save(&a.out)?;
            eprintln!("wrote {} samples to {}", ts.len(), a.out.display());
        }
        Command::Train(a) => {
            let ts = pipeline::load_or_generate(a.data.as_deref(), &a.gen.settings())?;
            let req = TrainRequest {
                arch: a.config.architecture(Horizons::default(), !a.no_hyper),
                settings: a.training.settings(),
                split: Split::default(),
                init_from: a.init_from.clone(),
            };
            let stop = stop_flag()?;
            let pb = progress(req.settings.epochs, a.config.name());
            let (model, summary) =
                pipeline::train_model(&ts, &req, &stop, &mut |r| report(&pb, r))?;
            pb.finish();
            model.save(&a.out)?;
            eprintln!("saved {}", a.out.display());
            println!("{}", serde_json::to_string_pretty(&summary)?);
        }
        Command::Evaluate(a) => {
            let m = pipeline::evaluate_model(&a.model, a.data.as_deref())?;
            println!("{}", serde_json::to_string_pretty(&m)?);
        }
        Command::Study(a) => {
            let ts = pipeline::load_or_generate(a.data.as_deref(), &a.gen.settings())?;
            let settings = a.training.settings();
            let stop = stop_flag()?;
            let mut bar: Option<(Preset, ProgressBar)> = None;
            let rows = pipeline::study(
                &ts,
                Horizons::default(),
                &settings,
                Split::default(),
                &stop,
                &mut |p, r| {
                    if bar.as_ref().is_none_or(|(q, _)| *q != p) {
                        if let Some((_, b)) = bar.take() {
                            b.finish();
                        }
                        bar = Some((p, progress(settings.epochs, p.name())));
                    }
                    if let Some((_, b)) = &bar {
                        report(b, r);
                    }
                },
            )?;
            if let Some((_, b)) = bar {
                b.finish();
            }
            println!("{}", pipeline::study_markdown(&rows));
            let json = serde_json::to_string_pretty(&rows)?;
            println!("{json}");
            if let Some(p) = a.json {
                std::fs::write(&p, json).with_context(|| format!("writing {}", p.display()))?;
            }
        }
        Command::Monitor(a) => monitor(a)?,
        Command::Plot(a) => plot(a)?,
        Command::Summary { file } => {
            let summary = appj::node::monitor::summarize(&file)?;
            println!("{}", serde_json::to_string_pretty(&summary)?);
        }
        Command::Experiment(a) => experiment(a)?,
        Command::Bench(a) => {
            use appj::experiment::suite::{bench_steps, ControllerKind, SuiteSources};
            let kinds = ControllerKind::parse_list(&a.controller).map_err(anyhow::Error::msg)?;
            let config = appj::control::ControlConfig::load(&a.config)?;
            let rows = bench_steps(
                &kinds,
                a.runs,
                &config,
                &SuiteSources::shipped(".".as_ref()),
            )?;
            println!("| controller | steps | mean ms | p50 ms | p90 ms | p99 ms | max ms | SQP iterations | not converged |");
            println!("|---|---|---|---|---|---|---|---|---|");
            for r in &rows {
                println!(
                    "| {} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {} |",
                    r.controller,
                    r.steps,
                    r.mean_ms,
                    r.p50_ms,
                    r.p90_ms,
                    r.p99_ms,
                    r.max_ms,
                    r.iterations_mean,
                    r.not_converged
                );
            }
        }
        Command::BenchNn(a) => {
            let model = Model::load(&a.model)?;
            let t = pipeline::bench_predictor(&model, a.reps);
            println!("| call | mean µs | min µs |\n|---|---|---|");
            for (name, x) in [
                ("set_context (hypernetwork)", t.set_context),
                ("evaluate (forward)", t.forward),
                ("evaluate_with_jacobian(Future)", t.forward_jacobian_future),
                ("evaluate_with_jacobian(Full)", t.forward_jacobian_full),
            ] {
                println!("| {name} | {:.2} | {:.2} |", x.mean_us, x.min_us);
            }
        }
    }
    Ok(())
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

#[cfg(test)]
mod tests {
    use super::{parse_hold, Cli, Command};
    use clap::Parser;
    use std::path::Path;

    #[test]
    fn experiment_models_default_to_the_root_and_can_be_replaced() {
        let sources = |args: &[&str]| {
            let cli =
                Cli::try_parse_from(["appj", "experiment", "tracking"].iter().chain(args)).unwrap();
            let Command::Experiment(a) = cli.command else {
                panic!("not an experiment");
            };
            a.sources()
        };
        let shipped = sources(&["--root", "/r"]);
        assert_eq!(shipped.npv_model, Path::new("/r/models/npv-c3"));
        assert_eq!(shipped.neural_model, Path::new("/r/models/neural-dnn"));
        let other = sources(&["--root", "/r", "--model", "/m/c3k", "--dnn-model", "/m/dnn"]);
        assert_eq!(other.npv_model, Path::new("/m/c3k"));
        assert_eq!(other.neural_model, Path::new("/m/dnn"));
        assert_eq!(other.data, shipped.data);
    }

    #[test]
    fn input_hold_parses_min_max_and_refuses_the_rest() {
        assert_eq!(parse_hold("1:40"), Ok((1, 40)));
        assert_eq!(parse_hold(" 5 : 5 "), Ok((5, 5)));
        for bad in ["40", "0:10", "10:5", "a:3", "1:"] {
            assert!(parse_hold(bad).is_err(), "{bad:?} accepted");
        }
    }
}
