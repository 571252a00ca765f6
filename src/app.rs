//! The `appj` program: the command-line tools of the project (dataset generation, HyperDNN
//! training, evaluation, the network study, the experiments and benchmarks, and watching a
//! running jet). It parses arguments and calls the rest of the library; `src/main.rs` only calls
//! [`main`].
//!
//! Why here and not in `main.rs`: a binary crate compiled with optimisation instantiates again
//! every generic function of the library that it calls (stable rustc shares instantiations only
//! between crates at opt-level 0 or 1), and that made the `appj` binary 55 s of a fresh build's
//! single-core tail; in the library they are compiled once. The module is left out of the
//! library's unit-test build (`cfg(not(test))` in `lib.rs`): it has no unit tests, the program is
//! tested through its binary (`tests/`), and compiling it there would lengthen every test build
//! (docs/results.md, "Build time").

use crate::data::GenerateSettings;
#[cfg(feature = "train")]
use crate::data::{Horizons, Split};
use crate::nn::Preset;
use crate::node::net::{NodeArgs, Role};
use crate::pipeline;
#[cfg(feature = "train")]
use crate::pipeline::TrainRequest;
#[cfg(feature = "train")]
use crate::train::EpochReport;
use crate::train::TrainSettings;
use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::process::ExitCode;
#[cfg(feature = "train")]
use std::sync::{
    atomic::{AtomicBool, Ordering},
    Arc,
};

#[derive(Parser)]
#[command(
    name = "appj",
    version,
    about = "NPV-DeePC for an atmospheric pressure plasma jet"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    #[command(flatten)]
    lab: LabArgs,
}

/// How lab CSV files (`*.csv` wherever a recording is read) become time series; over the
/// defaults, which read the recordings of `shared/real-appj/`, and over a `FILE.lab.toml`
/// beside a file (`appj::data::lab`).
#[derive(Args)]
struct LabArgs {
    /// A TOML map of the lab files' columns, sampling and row convention (instead of any
    /// FILE.lab.toml beside them).
    #[arg(long, global = true, value_name = "FILE")]
    lab_map: Option<PathBuf>,
    /// Resample lab files to this period, s (inputs held, outputs interpolated linearly);
    /// needed for irregular sampling.
    #[arg(long, global = true, value_name = "S")]
    resample: Option<f64>,
    /// The tip-to-surface distance of lab files without a distance column, mm.
    #[arg(long, global = true, value_name = "MM")]
    distance_mm: Option<f64>,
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
    /// Serve a live web page of a jet (or of every jet): Ts, Tg, P, q, d and the step latency
    /// with the bounds and the reference, the nodes alive, the counters; the reference can be
    /// changed and a CSV recording started and stopped from the page.
    Dashboard(DashboardArgs),
    /// Draw a CSV trace (an `appj monitor --record` file or an experiment trace) as an SVG.
    Plot(PlotArgs),
    /// Print the figures of an `appj monitor --record` file (latency, statuses, RMSE) as JSON.
    Summary {
        /// The recording.
        file: PathBuf,
    },
    /// Run an experiment of the paper in lock-step simulation and write its results.
    Experiment(ExperimentArgs),
    /// The best any controller could do on a scenario's runs (the plant known exactly, the
    /// reference in advance, every bound kept: an optimal control problem over the whole run,
    /// `src/experiment/oracle.rs`), beside each controller's RMSE, the gap, Ts and Tg max and
    /// the time its power spent above the jet's saturation (`tracking` and `distance-sweep`;
    /// with --noise the noisy runs too, against the noise-free oracle). The plant's jet file,
    /// if any, gives the bounds and the outputs whose bounds count.
    Oracle(ExperimentArgs),
    /// For several NPV-DeePC models, every experiment against the baselines: a table with one
    /// row per model and NPV-DeePC's rank in each column (markdown, and JSON with --json).
    Robustness(RobustnessArgs),
    /// The report of a soak (`launch-scripts/soak.sh`): memory of each node, latency per tenth,
    /// statuses, fallbacks, deadline misses and the verdict; fails if a target is not met.
    SoakReport {
        /// The nodes' resident memory samples (CSV: t_s, plant_kib, controller_kib, monitor_kib).
        #[arg(long)]
        rss: PathBuf,
        /// The monitor's recording of the run.
        #[arg(long)]
        recording: PathBuf,
        /// The machine's stops over the run, as `appj stall-watch` wrote them.
        #[arg(long)]
        stalls: Option<PathBuf>,
    },
    /// Record the stops of the whole machine (a paused virtual machine, a stalled kernel) while
    /// something else runs: a thread sleeps 1 ms at a time, and every gap between its wake-ups
    /// of at least --min-ms is appended to --out (CSV: t_s, gap_ms), flushed as it is found.
    /// `soak.sh` runs it beside the loop
    StallWatch {
        /// The CSV file to write.
        #[arg(long)]
        out: PathBuf,
        /// The shortest gap recorded, ms.
        #[arg(long, default_value_t = 10.0)]
        min_ms: f64,
        /// Stop after this many seconds (default: run until stopped).
        #[arg(long)]
        seconds: Option<f64>,
    },
    /// Fuzz every decoder with mutated valid inputs and print a table (panics, invalid inputs
    /// accepted); fails if any decoder panicked or accepted an invalid input.
    Fuzz {
        /// Cases per binary decoder (measurement, setpoint, reference change).
        #[arg(long, default_value_t = 1_000_000)]
        cases: u64,
        /// Cases per text decoder (JSON lines and records; a tenth for the TOML files).
        #[arg(long, default_value_t = 100_000)]
        text_cases: u64,
        /// Seed of the mutations.
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// Learn a jet through its topics: drive it with a random excitation under a safety
    /// supervisor and record what it does (JSON lines, appended sample by sample; `appj train
    /// --data` reads it).
    Identify(IdentifyArgs),
    /// Time one control step of each controller over closed-loop runs and print a table: the
    /// shipped models on the paper's jet, or with `--plant`, `--model`, `--data`, `--reference`
    /// and `--distance` any jet and models, as `appj experiment` takes them.
    Bench(BenchStepArgs),
    /// How many jets one controller process on one core sustains at a period: for each fleet
    /// size, one `controller-node` for all its jets pinned to one CPU, the plants played here
    /// on another, and the latency from measurement to setpoint; prints a table.
    Capacity(CapacityArgs),
    /// The tracking floor of each plant: how close to its first reference the jet can get in
    /// one sample within Ts ≤ 42.5 °C and Tg ≤ 80 °C, and the RMSE that leaves every controller
    /// in `tracking` and each `distance-sweep` run (a lower bound; markdown).
    Floor {
        /// Plant files [default: the built-in model and every configs/plants/*.toml].
        files: Vec<PathBuf>,
        /// Also print the floors as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Fit a plant variant to a recording by the free-run simulation error of its Ts (the
    /// model's constants that shape Ts, the substrate's slow bulk and holder modes, the dead
    /// time, a power saturation and an offset), report the fit on the held-out end of the recording and on other
    /// recordings, and write the variant (TOML) and a figure of measured against simulated Ts.
    Calibrate(CalibrateArgs),
    /// Run the fleet's Zenoh router: the plant, controller and monitor nodes of every jet, on
    /// any host, connect to it as clients (configs/zenoh/client.json5).
    Router(RouterArgs),
    /// Every predictor class fitted on the first part of each recording and scored on the
    /// held-out rest and on the other recordings: RMSE of Ts at 1, 5, 10 and 20 steps ahead
    /// and the free-run best fit rate (markdown; a JSON array with --json).
    PredictBench {
        /// The recordings (lab CSV files, or the project's time series).
        #[arg(long = "data", required = true, num_args = 1..)]
        files: Vec<PathBuf>,
        /// The fraction at the end of each file that is held out.
        #[arg(long, default_value_t = 0.3)]
        held_out: f64,
        /// Print the scores as a JSON array instead of the table.
        #[arg(long)]
        json: bool,
        /// The predictor classes, comma-separated: arx3-sat, subspace-lti, calibrated-plant
        /// (`appj calibrate` on the training part, about 30 s per file; corrected by its last
        /// error), calibrated-plant-ekf (the same, its state estimated by a Kalman filter),
        /// hyperdnn-c3 and dnn-c3 (trained from scratch, about 15 s each per file),
        /// hyperdnn-c1-skip and dnn-c1-skip (C1 with the linear path, `train --linear-skip`), or
        /// all.
        #[arg(long, value_delimiter = ',', default_values_t = crate::predict_bench::DEFAULT_CLASSES.map(String::from))]
        classes: Vec<String>,
    },
    /// The horizons a jet's controller needs, from open-loop recordings of its steps: the
    /// median step response of Ts (the fraction of each step's change after 1, 2, 5, 10, 20
    /// and 40 samples), its dead time, and the T_ini and N of the rule in `src/horizons.rs`
    /// for a model trained on --training-samples, to pass to `appj train --t-ini --horizon`
    /// (markdown; JSON with --json).
    Horizons {
        /// The recordings (lab CSV files, or the project's time series).
        #[arg(long = "data", required = true, num_args = 1..)]
        files: Vec<PathBuf>,
        /// Each step's change is measured over this long a hold after it, s (the holds of
        /// the recording must be at least as long).
        #[arg(long, default_value_t = 28.0)]
        window_s: f64,
        /// The controller's sample time, s: the horizons are counted in its samples, so a
        /// recording of another period is refused (resample it with --resample).
        #[arg(long, default_value_t = 0.5)]
        period: f64,
        /// The samples the model will be trained on (the README's identification records
        /// 2,000): the rule lengthens a slow jet's horizons only from 25,000, where longer
        /// horizons measured better.
        #[arg(long, default_value_t = 2000)]
        training_samples: usize,
        /// Also print the responses and the horizons as JSON.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Args)]
struct CapacityArgs {
    /// The fleet sizes to measure, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "10,25,50,100,150,200")]
    jets: Vec<usize>,
    /// Wall-clock seconds per fleet size (at least 20 samples per jet).
    #[arg(long, default_value_t = 30.0)]
    seconds: f64,
    /// Seconds per sample.
    #[arg(long, default_value_t = 0.5)]
    period: f64,
    /// The CPU the controller process is pinned to (this process takes another).
    #[arg(long, default_value_t = 1)]
    cpu: usize,
    /// Also print the rows as JSON.
    #[arg(long)]
    json: bool,
}

fn predict_bench(files: &[PathBuf], held_out: f64, json: bool, classes: &[String]) -> Result<()> {
    use crate::predict_bench as pb;
    let series = files
        .iter()
        .map(|f| {
            let name = f.file_name().map_or_else(
                || f.display().to_string(),
                |n| n.to_string_lossy().into_owned(),
            );
            Ok((name, crate::data::TimeSeries::load(f)?))
        })
        .collect::<Result<Vec<_>>>()?;
    let start = std::time::Instant::now();
    let scores = pb::run(&series, &pb::classes(classes)?, held_out)?;
    crate::note!(
        "fitted and scored {} predictors in {:.1} s",
        scores.len(),
        start.elapsed().as_secs_f64()
    );
    if json {
        crate::outln!("{}", serde_json::to_string_pretty(&scores)?)?;
    } else {
        crate::out!("{}", pb::markdown(&scores))?;
    }
    Ok(())
}

fn horizons(
    files: &[PathBuf],
    window_s: f64,
    period: f64,
    training_samples: usize,
    json: bool,
) -> Result<()> {
    use crate::horizons::{recommend, table, Row, StepResponse};
    let mut rows = Vec::new();
    for f in files {
        let ts = crate::data::TimeSeries::load(f)?;
        ts.meta
            .require_sample_time(period, "the controller (--period)")
            .with_context(|| format!("{}", f.display()))?;
        let dt = ts.meta.sample_time_s;
        if !(window_s.is_finite() && window_s >= dt) {
            anyhow::bail!("--window-s {window_s} must be at least the sample time, {dt} s");
        }
        let window = (window_s / dt).round() as usize;
        let response =
            StepResponse::measure(&ts, window).with_context(|| format!("{}", f.display()))?;
        let name = f.file_name().map_or_else(
            || f.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        );
        rows.push(Row {
            recording: name,
            horizons: recommend(&response, training_samples),
            response,
        });
    }
    crate::out!("{}", table(&rows))?;
    if json {
        crate::outln!("{}", serde_json::to_string_pretty(&rows)?)?;
    }
    Ok(())
}

fn floor(files: &[PathBuf], json: bool) -> Result<()> {
    use crate::plant::PlantModel;
    let mut plants = Vec::new();
    let files = if files.is_empty() {
        plants.push(("built-in".to_owned(), PlantModel::default()));
        let dir = std::path::Path::new(crate::plant::SHIPPED_PLANTS_DIR);
        crate::plant::plant_files_in(dir)
            .with_context(|| {
                format!(
                    "listing {} (run from the repository, or name the plant files)",
                    dir.display()
                )
            })?
            .into_iter()
            .filter(|p| p.file_stem().is_some_and(|s| s != "default"))
            .collect()
    } else {
        files.to_vec()
    };
    for f in &files {
        let name = f.file_stem().map_or_else(
            || f.display().to_string(),
            |s| s.to_string_lossy().into_owned(),
        );
        plants.push((name, PlantModel::load(f)?));
    }
    let mut rows = Vec::new();
    for (name, model) in plants {
        crate::note!("floor: {name} ...");
        rows.push((name, crate::experiment::floor::tracking_floors(&model)?));
    }
    crate::out!("{}", crate::experiment::floor::table(&rows))?;
    if json {
        crate::outln!("{}", serde_json::to_string_pretty(&rows)?)?;
    }
    Ok(())
}

fn capacity(a: CapacityArgs) -> Result<()> {
    use crate::node::capacity::{controller_node_beside, measure, table, CapacitySettings};
    let period = std::time::Duration::try_from_secs_f64(a.period)
        .ok()
        .filter(|p| !p.is_zero())
        .with_context(|| format!("--period must be > 0 s, got {}", a.period))?;
    let samples = (a.seconds / a.period).floor();
    anyhow::ensure!(
        samples >= 20.0,
        "--seconds {} at --period {} gives {samples} samples per jet: give at least 20",
        a.seconds,
        a.period
    );
    anyhow::ensure!(
        a.jets.iter().all(|&n| n > 0),
        "--jets: every size must be at least 1"
    );
    let controller_node = controller_node_beside(&std::env::current_exe()?);
    anyhow::ensure!(
        controller_node.exists(),
        "{} is missing: build the workspace first (cargo build --workspace --bins)",
        controller_node.display()
    );
    // This process (the plants) on another CPU than the controller's.
    let own_cpu = if a.cpu == 0 { 1 } else { 0 };
    let pinned = std::process::Command::new("taskset")
        .args([
            "-a",
            "-p",
            "-c",
            &own_cpu.to_string(),
            &std::process::id().to_string(),
        ])
        .stdout(std::process::Stdio::null())
        .status()
        .context("running taskset (util-linux) to pin the processes")?;
    anyhow::ensure!(
        pinned.success(),
        "taskset could not pin this process to CPU {own_cpu}"
    );
    let mut rows = Vec::new();
    for &n in &a.jets {
        let port = std::net::TcpListener::bind("127.0.0.1:0")?
            .local_addr()?
            .port();
        let settings = CapacitySettings {
            controller_node: controller_node.clone(),
            cpu: a.cpu,
            period,
            samples: samples as u64,
            warm_up: 10,
            port,
        };
        crate::note!("capacity: {n} jets for {} s ...", a.seconds);
        let row = crate::node::runtime()?.block_on(measure(&settings, n))?;
        crate::note!(
            "capacity: {n} jets: p99 {:.2} ms, {} deadline misses",
            row.latency_p99_ms,
            row.deadline_misses
        );
        rows.push(row);
    }
    crate::out!("{}", table(&rows))?;
    match rows.iter().filter(|r| r.sustained()).map(|r| r.jets).max() {
        Some(n) => crate::outln!(
            "\nsustained (p99 < 10 ms, no deadline miss) up to {n} jets of those measured, on CPU {}",
            a.cpu
        )?,
        None => crate::outln!("\nno fleet size measured was sustained")?,
    }
    if a.json {
        crate::outln!("{}", serde_json::to_string_pretty(&rows)?)?;
    }
    Ok(())
}

#[derive(Args)]
struct RouterArgs {
    /// The router's Zenoh configuration (JSON5; its mode must be `router`).
    #[arg(
        long,
        default_value = "configs/zenoh/router.json5",
        value_name = "FILE"
    )]
    config: PathBuf,
    /// Endpoint to listen on, such as tcp/10.0.0.1:7447 (repeatable; replaces the file's).
    #[arg(long, value_name = "ENDPOINT")]
    listen: Vec<String>,
}

fn router(a: RouterArgs) -> Result<()> {
    let mut config = zenoh::Config::from_file(&a.config)
        .map_err(crate::node::zenoh_error)
        .with_context(|| format!("reading the router configuration {}", a.config.display()))?;
    if !a.listen.is_empty() {
        let endpoints = serde_json::to_string(&a.listen)?;
        config
            .insert_json5("listen/endpoints", &endpoints)
            .map_err(|e| anyhow::anyhow!("{e}"))
            .context("setting the listen endpoints")?;
    }
    // The signal handlers are installed inside the runtime (they need its reactor).
    crate::node::runtime()?.block_on(async {
        crate::node::router::run_router(config, crate::node::shutdown_signal()).await
    })
}

#[derive(Args)]
struct BenchStepArgs {
    /// `npv`, `neural`, `deepc`, `mpc`, a comma-separated list, or `all`.
    #[arg(long, default_value = "all")]
    controller: String,
    /// Timed closed-loop runs (240 steps each) per controller, of the `tracking` scenario and of
    /// the same with step references.
    #[arg(long, default_value_t = 3)]
    runs: usize,
    /// Controller configuration (TOML; default `configs/control.toml`).
    #[arg(long, default_value = "configs/control.toml")]
    config: PathBuf,
    #[command(flatten)]
    run: RunArgs,
}

#[derive(Args)]
struct ExperimentArgs {
    /// `tracking`, `distance-sweep` or `dose`.
    scenario: crate::experiment::ScenarioKind,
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
    #[command(flatten)]
    run: RunArgs,
}

/// The jet a closed-loop run simulates, what it tracks there, and the models and data its
/// controllers are built from (the experiments, the oracle and the step benchmark alike).
#[derive(Args)]
struct RunArgs {
    /// Directory holding `models/` (default: the current directory).
    #[arg(long, default_value = ".")]
    root: PathBuf,
    /// NPV-DeePC's HyperDNN model directory or ensemble, to compare another model with the
    /// shipped one [default: ROOT/models/npv-c3].
    #[arg(long, value_name = "DIR")]
    model: Option<PathBuf>,
    /// Neural DeePC's plain DNN model directory [default: ROOT/models/neural-dnn].
    #[arg(long, value_name = "DIR")]
    dnn_model: Option<PathBuf>,
    /// A recording (or any time series) whose training part DeePC and MPC are built from,
    /// instead of the simulator's regenerated training data.
    #[arg(long, value_name = "FILE")]
    data: Option<PathBuf>,
    /// Track this Ts reference instead of the scenario's (`tracking` and `distance-sweep`):
    /// a constant °C or steps `start_s:ts_c,…` such as `0:38,25:40.5,55:37` [default for
    /// `tracking`: the plant file's `tracking_reference`, if it has one].
    #[arg(long, value_name = "REF")]
    reference: Option<crate::scenario::Reference>,
    /// Hold this distance profile instead of the scenario's (`tracking`): a constant in mm
    /// (`4`) or steps `start_s:d_mm,…`. A calibrated variant was fitted at the one distance
    /// of its recording (4 mm), and a model identified there has seen no other [default: the
    /// plant file's `tracking_distance`, if it has one].
    #[arg(long, value_name = "PROFILE")]
    distance: Option<crate::plant::DistanceProfile>,
    #[command(flatten)]
    plant: PlantArg,
}

impl RunArgs {
    /// The shipped models under `--root`, each replaced by its option if given.
    fn sources(&self) -> crate::control::factory::ControllerSources {
        let mut sources = crate::control::factory::ControllerSources::shipped(&self.root);
        if let Some(m) = &self.model {
            sources.npv_model = m.clone();
        }
        if let Some(m) = &self.dnn_model {
            sources.neural_model = m.clone();
        }
        if let Some(d) = &self.data {
            sources.data = crate::control::factory::TrainingSource::Recorded(d.clone());
        }
        sources
    }
}

/// Which jet to simulate.
#[derive(Args, Clone)]
struct PlantArg {
    /// A plant variant (TOML, such as configs/plants/warm-lab.toml) to simulate instead of the
    /// built-in model.
    #[arg(long, value_name = "FILE")]
    plant: Option<PathBuf>,
}

impl PlantArg {
    /// The jet's outputs and limits from the plant file's jet keys; the paper's jet without one.
    fn jet(&self) -> Result<crate::jet::JetSpec> {
        Ok(match &self.plant {
            Some(path) => crate::jet::JetSpec::load(path)?,
            None => crate::jet::JetSpec::paper(),
        })
    }

    fn model(&self) -> Result<crate::plant::PlantModel> {
        Ok(match &self.plant {
            Some(path) => crate::plant::PlantModel::load(path)?,
            None => crate::plant::PlantModel::default(),
        })
    }
}

#[derive(Args)]
struct RobustnessArgs {
    /// NPV-DeePC's model directories or ensembles [default: models/seeds/c3-seed1 … c3-seed5].
    models: Vec<PathBuf>,
    /// The baselines to rank against: a comma-separated list of neural, deepc, mpc.
    #[arg(long, default_value = "neural,deepc,mpc")]
    baselines: String,
    /// Controller configuration (TOML) [default: configs/control.toml].
    #[arg(long, default_value = "configs/control.toml")]
    config: PathBuf,
    /// A recording whose training part DeePC and MPC are built from.
    #[arg(long, value_name = "FILE")]
    data: Option<PathBuf>,
    /// Also write the table as JSON to this file.
    #[arg(long)]
    json: Option<PathBuf>,
    #[command(flatten)]
    plant: PlantArg,
}

fn robustness(a: RobustnessArgs) -> Result<()> {
    use crate::control::factory::{ControllerKind, ControllerSources, TrainingSource};
    let others = ControllerKind::parse_list(&a.baselines).map_err(anyhow::Error::msg)?;
    anyhow::ensure!(
        !others.contains(&ControllerKind::Npv),
        "--baselines ranks NPV-DeePC against neural, deepc and mpc; npv is what the models are for"
    );
    let models = if a.models.is_empty() {
        (1..=5)
            .map(|s| PathBuf::from(format!("models/seeds/c3-seed{s}")))
            .collect()
    } else {
        a.models.clone()
    };
    let config = crate::control::ControlConfig::load(&a.config)?;
    let mut sources = ControllerSources::shipped(".".as_ref());
    if let Some(d) = &a.data {
        sources.data = TrainingSource::Recorded(d.clone());
    }
    let table = crate::experiment::robustness::robustness(
        &models,
        &others,
        &config,
        &sources,
        &a.plant.model()?,
    )?;
    crate::outln!("{}", table.markdown())?;
    if let Some(p) = &a.json {
        std::fs::write(p, serde_json::to_string_pretty(&table)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}

#[derive(Args)]
struct IdentifyArgs {
    #[command(flatten)]
    node: NodeArgs,
    /// Samples to record (0.5 s each: 2000 is about 17 minutes of jet time).
    #[arg(long, default_value_t = 2000)]
    samples: usize,
    /// The recording to write (JSON lines; any earlier file there is replaced).
    #[arg(long)]
    out: PathBuf,
    /// Seed of the excitation.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Shortest and longest hold of each random input, samples, as `MIN:MAX` [default: 1:20].
    #[arg(long, value_parser = crate::cli::parse_hold)]
    input_hold: Option<(usize, usize)>,
    /// The power is lowered when the measured Ts, or the level it is heading for, comes within
    /// this of its bound (the jet's; Table I's 42.5 °C by default), °C.
    #[arg(long, default_value_t = crate::identify::SupervisorSettings::default().ts_margin_c)]
    ts_margin: f64,
    /// The power is lowered when the measured Tg comes within this of its bound (the jet's;
    /// Table I's 80 °C by default), °C; unused for a jet that measures Ts only.
    #[arg(long, default_value_t = crate::identify::SupervisorSettings::default().tg_margin_c)]
    tg_margin: f64,
    /// How long to wait for the jet's plant node or bridge to be alive, s.
    #[arg(long, default_value_t = 5.0)]
    wait_for_plant: f64,
    /// The jet's file (its `outputs` and `[limits]`, src/jet.rs; a plant variant holds them):
    /// what the recording holds (Ts only for the lab's jets), the excitation's input ranges and
    /// the supervisor's bounds. Without it, the paper's jet: Ts and Tg, Table I.
    #[arg(long, value_name = "FILE")]
    jet_file: Option<PathBuf>,
    /// A plant variant of this jet (its calibrated variant, such as
    /// configs/plants/calibrated/mesbah-2020.toml): the supervisor predicts where Ts is heading
    /// with it (the larger of its steady state of each input and its next 12 s from its state
    /// now, raised by what the jet measures above it), as a jet with modes of tens of seconds
    /// needs. Without it, the --jet-file if that is a plant variant (it sets constants of
    /// the model), else the two-sample estimate made for the paper's jet, which settles in
    /// 1–2 s.
    #[arg(long, value_name = "FILE")]
    supervisor_plant: Option<PathBuf>,
}

impl IdentifyArgs {
    /// The plant variant the supervisor predicts with: --supervisor-plant, else the jet
    /// file when it is a variant (a jet file of outputs and limits alone is not).
    fn supervisor_plant(&self) -> Result<Option<(PathBuf, crate::plant::PlantModel)>> {
        if let Some(path) = &self.supervisor_plant {
            let model = crate::plant::PlantModel::load(path)
                .with_context(|| format!("--supervisor-plant {}", path.display()))?;
            return Ok(Some((path.clone(), model)));
        }
        Ok(self.jet_file.as_ref().and_then(|path| {
            crate::plant::PlantModel::load(path)
                .ok()
                .filter(|model| !model.is_default())
                .map(|model| (path.clone(), model))
        }))
    }
}

fn identify(a: IdentifyArgs) -> Result<()> {
    use crate::data::TimeSeriesMeta;
    use crate::identify::{run_identify, IdentifyCore, IdentifySettings, SupervisorSettings};
    let spec = match &a.jet_file {
        Some(path) => crate::jet::JetSpec::load(path)?,
        None => crate::jet::JetSpec::paper(),
    };
    crate::note!("identifying jet {}: {}", a.node.jet, spec.describe());
    let supervisor_plant = a.supervisor_plant()?;
    match &supervisor_plant {
        Some((path, _)) => crate::note!(
            "the supervisor predicts Ts with the plant variant {}",
            path.display()
        ),
        None => crate::note!(
            "the supervisor extrapolates Ts over two samples (no plant variant of this jet given)"
        ),
    }
    let settings = IdentifySettings {
        jet: a.node.jet.clone(),
        samples: a.samples,
        seed: a.seed,
        input_hold: a
            .input_hold
            .unwrap_or(IdentifySettings::default().input_hold),
        supervisor: SupervisorSettings {
            ts_margin_c: a.ts_margin,
            tg_margin_c: a.tg_margin,
            ..SupervisorSettings::default()
        },
        outputs: spec.outputs.clone(),
        limits: spec.limits,
        supervisor_model: supervisor_plant.as_ref().map(|(_, model)| *model),
    };
    anyhow::ensure!(a.samples > 0, "--samples must be at least 1");
    let wait = std::time::Duration::try_from_secs_f64(a.wait_for_plant)
        .map_err(|_| anyhow::anyhow!("--wait-for-plant must be a number of seconds >= 0"))?;
    let core = IdentifyCore::new(settings.clone(), crate::scenario::INITIAL_INPUT)
        .map_err(anyhow::Error::msg)?;
    let meta = TimeSeriesMeta {
        sample_time_s: crate::plant::SAMPLE_TIME_S,
        outputs: spec.outputs.clone(),
        source: format!("appj identify on jet {}", a.node.jet),
        generator: serde_json::json!({
            "kind": "appj identify",
            "settings": settings,
            "started_unix_s": crate::node::unix_now_ns() / 1_000_000_000,
            "input_distribution": "gen-data's: uniform levels in the jet's input bounds (settings.limits) held for uniform holds, then the safety supervisor",
            "supervisor_plant": supervisor_plant.as_ref().map(|(p, _)| p.display().to_string()),
        }),
    };
    crate::node::runtime()?.block_on(async {
        let session = a.node.net.open(Role::Connector).await?;
        let outcome = async {
            let pb = ProgressBar::new(a.samples as u64);
            pb.set_style(
                ProgressStyle::with_template(
                    "identify [{elapsed_precise}] {bar:30} {pos}/{len} samples, {eta} left · {msg}",
                )
                .expect("valid template"),
            );
            let report = run_identify(
                &session,
                core,
                &a.out,
                &meta,
                wait,
                |p| {
                    let c = p.counters;
                    let tg = p.tg_c.map_or_else(String::new, |tg| format!(" Tg {tg:.1} °C"));
                    let msg = format!(
                        "Ts {:.2} °C{tg} · power lowered {} · moves limited {} · gaps {}",
                        p.ts_c, c.lowered, c.limited, c.gaps
                    );
                    if pb.is_hidden() && c.recorded % 100 == 0 && c.recorded > 0 {
                        crate::note!("{}/{} samples [{:.0} s] {msg}", c.recorded, p.target, p.elapsed.as_secs_f64());
                    }
                    pb.set_position(c.recorded);
                    pb.set_message(msg);
                },
                crate::node::shutdown_signal(),
            )
            .await;
            pb.finish_and_clear();
            report
        }
        .await;
        session.close().await.map_err(crate::node::zenoh_error)?;
        let report = outcome?;
        let c = report.counters;
        let max_tg = report
            .max_tg_c
            .map_or_else(|| " (no Tg measured)".to_owned(), |tg| format!(", Tg {tg:.1} °C"));
        crate::note!(
            "{} {} samples to {} in {:.0} s: {} gaps, {} invalid measurements, power lowered {} times, {} heating moves limited; highest Ts {:.2} °C{max_tg}",
            if report.complete { "recorded" } else { "stopped after" },
            c.recorded,
            a.out.display(),
            report.elapsed_s,
            c.gaps,
            c.invalid,
            c.lowered,
            c.limited,
            report.max_ts_c,
        );
        crate::outln!("{}", serde_json::to_string_pretty(&report)?)?;
        Ok(())
    })
}

#[derive(Args)]
struct MonitorArgs {
    #[command(flatten)]
    node: NodeArgs,
    /// Stop after this many measurements (run until Ctrl-C otherwise).
    #[arg(long)]
    count: Option<u64>,
    /// Also write every row to this CSV file (flushed row by row; `appj plot` draws it).
    #[arg(long, value_name = "FILE", conflicts_with = "all")]
    record: Option<PathBuf>,
    /// The fleet view: one line per jet on the network (plant alive, its controllers with the
    /// active one first, last Ts and reference, status, latency p99, deadline misses),
    /// refreshed live; `--count` is then the number of refreshes.
    #[arg(long)]
    all: bool,
    /// Seconds between refreshes of the fleet view.
    #[arg(long, default_value_t = 1.0, requires = "all")]
    refresh: f64,
}

#[derive(Args)]
struct DashboardArgs {
    /// The address the page is served on (port 0: a free port, printed at start).
    #[arg(long, default_value = "127.0.0.1:8080")]
    listen: std::net::SocketAddr,
    /// The jet shown.
    #[arg(long, default_value = appj_msgs::DEFAULT_JET)]
    jet: appj_msgs::JetId,
    /// Show every jet that publishes (appj/*/…), with a table to choose the one plotted.
    #[arg(long)]
    all: bool,
    /// Where the page's CSV recordings are written (the format of `appj monitor --record`).
    #[arg(long, default_value = "runs/dashboard", value_name = "DIR")]
    record_dir: PathBuf,
    /// The jet's outputs and limits (a jet file or plant variant, src/jet.rs): the bounds the
    /// page draws and the references it accepts; the paper's jet if absent.
    #[arg(long, value_name = "FILE")]
    jet_file: Option<PathBuf>,
    /// A Zenoh configuration file (JSON5) to start from instead of the loopback-only default.
    #[arg(long, value_name = "FILE")]
    zenoh_config: Option<PathBuf>,
    /// Zenoh endpoint to connect to, such as tcp/127.0.0.1:7447 (repeatable; replaces the
    /// default).
    #[arg(long, value_name = "ENDPOINT")]
    connect: Vec<String>,
    /// The Zenoh user to authenticate as: `operator` under the shipped access control, which
    /// may publish references.
    #[arg(long, value_name = "USER", requires = "zenoh_password_file")]
    zenoh_user: Option<String>,
    /// The file holding that user's password (a line `USER:PASSWORD`, or just the password).
    #[arg(long, value_name = "FILE", requires = "zenoh_user")]
    zenoh_password_file: Option<PathBuf>,
}

fn dashboard(a: DashboardArgs) -> Result<()> {
    use crate::node::dashboard::{feed::Jets, run_dashboard};
    let net = crate::node::net::NetArgs {
        zenoh_config: a.zenoh_config,
        listen: Vec::new(),
        connect: a.connect,
        zenoh_user: a.zenoh_user,
        zenoh_password_file: a.zenoh_password_file,
    };
    let jets = if a.all { Jets::All } else { Jets::One(a.jet) };
    let spec = match &a.jet_file {
        Some(path) => crate::jet::JetSpec::load(path)?,
        None => crate::jet::JetSpec::paper(),
    };
    crate::node::runtime()?.block_on(async {
        let listener = tokio::net::TcpListener::bind(a.listen)
            .await
            .with_context(|| format!("listening on {} (is the port in use?)", a.listen))?;
        let session = net.open(Role::Connector).await?;
        let shown = match &jets {
            Jets::One(jet) => format!("jet {jet}"),
            Jets::All => "every jet".into(),
        };
        crate::note!("dashboard of {shown} at http://{}/", listener.local_addr()?);
        let result = run_dashboard(
            &session,
            listener,
            jets,
            spec,
            a.record_dir,
            crate::node::shutdown_signal(),
        )
        .await;
        session.close().await.map_err(crate::node::zenoh_error)?;
        result
    })
}

#[derive(Args)]
struct CalibrateArgs {
    /// The recording to fit (a time series as `appj identify` or `appj gen-data` write it).
    #[arg(long)]
    data: PathBuf,
    /// Write the calibrated variant here (TOML, with a comment on its source and fit);
    /// nothing is written when the calibration fails.
    #[arg(long)]
    out: Option<PathBuf>,
    /// The fraction at the end of the recording held out of the fit and scored.
    #[arg(long, default_value_t = 0.3)]
    held_out: f64,
    /// Draw measured against simulated Ts (and the inputs) over the whole recording (SVG).
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Other recordings to score the calibrated variant on (the whole of each).
    #[arg(long, num_args = 1..)]
    also: Vec<PathBuf>,
    /// Samples left out at the start of the recording (before the jet was lit, say).
    #[arg(long, default_value_t = 0)]
    skip: usize,
    /// Also print the calibration and the scores as JSON.
    #[arg(long)]
    json: bool,
}

fn calibrate(a: CalibrateArgs) -> Result<()> {
    use crate::calibrate::{self as cal, CalibrationSettings};
    use crate::data::TimeSeries;
    let ts = TimeSeries::load(&a.data)?;
    // Every file is read before the fit, so that a bad one fails before anything is written.
    let others = a
        .also
        .iter()
        .map(|p| Ok((p, TimeSeries::load(p)?)))
        .collect::<Result<Vec<_>>>()?;
    let settings = CalibrationSettings {
        held_out: a.held_out,
        skip: a.skip,
        ..CalibrationSettings::default()
    };
    crate::note!(
        "calibrate: fitting {} ({} samples at {} s) ...",
        a.data.display(),
        ts.len(),
        ts.meta.sample_time_s
    );
    let c = cal::calibrate(&ts, &settings)?;
    let mut rows = vec![
        ("fit part".to_owned(), c.fit),
        (
            "held-out, continued from the fit part".to_owned(),
            c.held_out,
        ),
        ("held-out, started afresh".to_owned(), c.held_out_restarted),
    ];
    for (path, other) in &others {
        let sim = cal::simulate(&c.model, other, 0..other.len())?;
        rows.push((path.display().to_string(), sim.score(other, 0..other.len())));
    }
    crate::outln!(
        "{}: fit part samples {}-{}, held-out {}-{}, dead time {} sample(s); {} simulations in {:.1} s",
        a.data.display(),
        c.fit_range.start,
        c.fit_range.end - 1,
        c.held_out_range.start,
        c.held_out_range.end - 1,
        c.dead_samples,
        c.simulations,
        c.seconds
    )?;
    crate::outln!(
        "| free run | samples | RMSE °C | BFR % |
|---|---|---|---|"
    )?;
    for (name, s) in &rows {
        crate::outln!(
            "| {name} | {} | {:.3} | {:.1} |",
            s.samples,
            s.rmse_c,
            s.bfr_percent
        )?;
    }
    let fitted: Vec<String> = c
        .fitted
        .iter()
        .map(|(k, v)| format!("{k} = {v:.6}"))
        .collect();
    crate::outln!("fitted: {}", fitted.join(", "))?;
    let trials: Vec<String> = c
        .dead_time_trials
        .iter()
        .map(|(n, r)| format!("{n}: {r:.3} °C"))
        .collect();
    crate::outln!(
        "fit part RMSE by dead time (samples): {}",
        trials.join(", ")
    )?;
    if a.json {
        let json = serde_json::json!({
            "calibration": &c,
            "scores": rows.iter().map(|(n, s)| serde_json::json!({"on": n, "score": s})).collect::<Vec<_>>(),
        });
        crate::outln!("{}", serde_json::to_string_pretty(&json)?)?;
    }
    if let Some(out) = &a.out {
        let mut header = vec![
            format!(
                "Calibrated by `appj calibrate --data {}{}` to that recording ({}, {} samples at {} s).",
                a.data.display(),
                if a.skip > 0 { format!(" --skip {}", a.skip) } else { String::new() },
                ts.meta.source,
                ts.len(),
                ts.meta.sample_time_s
            ),
        ];
        for (name, s) in rows.iter().skip(3) {
            header.push(format!(
                "On {name}: free-run RMSE {:.3} °C, BFR {:.1} % ({} samples).",
                s.rmse_c, s.bfr_percent, s.samples
            ));
        }
        if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        std::fs::write(out, cal::variant_toml(&c, &header, &ts))
            .with_context(|| format!("writing {}", out.display()))?;
        crate::note!("wrote {}", out.display());
    }
    if let Some(path) = &a.plot {
        let sim = cal::simulate(&c.model, &ts, c.fit_range.start..ts.len())?;
        let title = format!(
            "{}: fit to {:.0} s, held out after (BFR {:.1} % / {:.1} %)",
            a.data.display(),
            c.fit_range.end as f64 * ts.meta.sample_time_s,
            c.fit.bfr_percent,
            c.held_out.bfr_percent
        );
        cal::plot(path, &title, &ts, &sim)?;
        crate::note!("drew {}", path.display());
    }
    Ok(())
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
    let rows = crate::plot::read_csv(&a.file)?;
    let out = a.out.unwrap_or_else(|| a.file.with_extension("svg"));
    let label = a
        .file
        .file_stem()
        .map_or("run".into(), |s| s.to_string_lossy());
    let series = [crate::plot::Series {
        label: &label,
        rows: &rows,
    }];
    crate::plot::draw(&out, &a.file.display().to_string(), &series, a.dose)?;
    crate::note!("{} samples drawn to {}", rows.len(), out.display());
    Ok(())
}

/// The configuration an experiment's controllers run with: `--config`, else
/// `ROOT/configs/control.toml`, else the defaults.
fn experiment_config(a: &ExperimentArgs) -> Result<crate::control::ControlConfig> {
    use crate::control::ControlConfig;
    let default_config = a.run.root.join("configs/control.toml");
    Ok(match &a.config {
        Some(path) => ControlConfig::load(path)?,
        None if default_config.exists() => ControlConfig::load(&default_config)?,
        None => ControlConfig::default(),
    })
}

/// The runs of an experiment: the scenario's, on `--plant` within its jet file's bounds
/// (Table I for a plant file without `[limits]`), with `--reference` if given.
fn experiment_specs(a: &ExperimentArgs, noise: bool) -> Result<Vec<crate::experiment::RunSpec>> {
    run_specs_of(&a.run, a.scenario, noise)
}

/// The runs of `scenario` on `a`'s jet, reference and distance.
fn run_specs_of(
    a: &RunArgs,
    scenario: crate::experiment::ScenarioKind,
    noise: bool,
) -> Result<Vec<crate::experiment::RunSpec>> {
    let plant = a.plant.model()?;
    let jet = a.plant.jet()?;
    // The plant file's own tracking run, where the command line does not give one.
    let own = match &a.plant.plant {
        Some(path) if scenario == crate::experiment::ScenarioKind::Tracking => {
            crate::scenario::PlantScenario::load(path).map_err(anyhow::Error::msg)?
        }
        _ => crate::scenario::PlantScenario::default(),
    };
    let reference = a.reference.clone().or(own.reference);
    let distance = a.distance.clone().or(own.distance);
    anyhow::ensure!(
        a.reference.is_none() || scenario != crate::experiment::ScenarioKind::Dose,
        "--reference: the dose experiment tracks a dose, not a Ts reference"
    );
    anyhow::ensure!(
        a.distance.is_none() || scenario == crate::experiment::ScenarioKind::Tracking,
        "--distance: only `tracking` takes another distance profile (`distance-sweep` is one run per distance, `dose` has its own)"
    );
    if let Some(reference) = &reference {
        reference
            .check_within(jet.limits.outputs.ts_c)
            .map_err(|e| anyhow::anyhow!("the reference: {e}"))?;
    }
    let mut specs = crate::experiment::RunSpec::for_scenario(scenario, noise, 7);
    for spec in &mut specs {
        spec.plant = plant;
        spec.limits = jet.limits;
        spec.outputs = jet.outputs.clone();
        if let Some(reference) = &reference {
            spec.reference = reference.clone();
        }
        if let Some(distance) = &distance {
            spec.distance = distance.clone();
        }
    }
    Ok(specs)
}

fn experiment(a: ExperimentArgs) -> Result<()> {
    use crate::control::factory::ControllerKind;
    use crate::experiment::suite::run_specs;
    let kinds = ControllerKind::parse_list(&a.controller).map_err(anyhow::Error::msg)?;
    let config = experiment_config(&a)?;
    let scenario_name = serde_json::to_value(a.scenario)?
        .as_str()
        .unwrap_or("experiment")
        .to_owned();
    let sources = a.run.sources();
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/experiment-{scenario_name}")));
    let specs = experiment_specs(&a, a.noise)?;
    let (traces, metrics) = run_specs(&specs, &kinds, &config, &sources)?;
    crate::experiment::report::write_all(&out, &traces, &metrics)?;
    crate::outln!("{}", crate::experiment::report::markdown_table(&metrics))?;
    crate::note!("results, traces and figures in {}", out.display());
    Ok(())
}

fn oracle(a: ExperimentArgs) -> Result<()> {
    use crate::control::factory::ControllerKind;
    use crate::experiment::oracle::{OracleProblem, OracleSettings};
    use crate::experiment::suite::run_specs;
    anyhow::ensure!(
        a.scenario != crate::experiment::ScenarioKind::Dose,
        "the oracle minimises a tracking cost: `tracking` or `distance-sweep`, not the dose"
    );
    let kinds = ControllerKind::parse_list(&a.controller).map_err(anyhow::Error::msg)?;
    let config = experiment_config(&a)?;
    // The runs carry the jet's bounds: the controllers plan within them, as the oracle does.
    // A noisy run is measured against the oracle of its noise-free twin: no controller sees
    // the true Ts, and the oracle is the best over the true one.
    let specs = experiment_specs(&a, a.noise)?;
    let (_, metrics) = run_specs(&specs, &kinds, &config, &a.run.sources())?;
    let mut table = String::from(
        "| run | oracle RMSE °C | worst violation °C | iterations | KKT decrease °C² | controller | RMSE °C | gap °C | gap | Ts max °C | Tg max °C | power above the saturation | bounds kept |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let mut solved: Vec<(OracleProblem, crate::experiment::oracle::OracleSolution)> = Vec::new();
    let mut rows = Vec::new();
    for spec in &specs {
        let problem = OracleProblem::for_run(spec);
        let sol = match solved.iter().find(|(p, _)| *p == problem) {
            Some((_, sol)) => sol.clone(),
            None => {
                crate::note!("oracle: {} …", spec.variant);
                let started = std::time::Instant::now();
                let sol = problem.solve(&OracleSettings::default())?;
                crate::note!(
                    "oracle: {} in {:.1} s",
                    spec.variant,
                    started.elapsed().as_secs_f64()
                );
                solved.push((problem, sol.clone()));
                sol
            }
        };
        for m in metrics.iter().filter(|m| m.variant == spec.variant) {
            let gap = m.rmse_c - sol.rmse_c;
            let relative = if sol.rmse_c > 0.0 {
                format!("{:+.0} %", 100.0 * gap / sol.rmse_c)
            } else {
                "–".to_owned()
            };
            let tg_max = crate::experiment::report::tg_max_cell(m);
            let saturated = m
                .saturated_share
                .map_or("– (no saturation)".to_owned(), |s| {
                    format!("{:.0} %", 100.0 * s)
                });
            // Issue #30's rule: a run that breaks a bound beats nobody.
            let kept = if m.breaks_a_bound { "no" } else { "yes" };
            table += &format!(
                "| {} | {:.4} | {:.3} | {} | {:.1e} | {} | {:.4} | {gap:+.4} | {relative} | {:.2} | {tg_max} | {saturated} | {kept} |\n",
                spec.variant,
                sol.rmse_c,
                sol.worst_violation_c,
                sol.iterations,
                sol.kkt_decrease,
                m.controller,
                m.rmse_c,
                m.ts_max_c,
            );
        }
        rows.push(serde_json::json!({
            "run": spec.variant,
            "oracle": sol,
            "controllers": metrics
                .iter()
                .filter(|m| m.variant == spec.variant)
                .map(|m| serde_json::json!({
                    "controller": m.controller,
                    "rmse_c": m.rmse_c,
                    "ts_max_c": m.ts_max_c,
                    "tg_max_c": m.tg_max_c,
                    "saturated_share": m.saturated_share,
                    "violations": m.violations,
                    "measured_ts_over_run": m.measured_ts_over_run,
                    "breaks_a_bound": m.breaks_a_bound,
                }))
                .collect::<Vec<_>>(),
        }));
    }
    crate::out!("{table}")?;
    if let Some(out) = &a.out {
        std::fs::create_dir_all(out)?;
        let path = out.join("oracle.json");
        std::fs::write(&path, serde_json::to_string_pretty(&rows)?)?;
        crate::note!("oracle's inputs and outputs in {}", path.display());
    }
    Ok(())
}

fn monitor(a: MonitorArgs) -> Result<()> {
    use crate::node::monitor::{run_monitor, MonitorSinks};
    if a.all {
        anyhow::ensure!(
            a.refresh.is_finite() && a.refresh > 0.0,
            "--refresh {} s: give a positive number of seconds",
            a.refresh
        );
        let mut stdout = std::io::stdout();
        let clear = std::io::IsTerminal::is_terminal(&stdout);
        return crate::node::runtime()?.block_on(async {
            let session = a.node.net.open(Role::Connector).await?;
            let result = crate::node::fleet::run_fleet_monitor(
                &session,
                std::time::Duration::from_secs_f64(a.refresh),
                a.count,
                clear,
                &mut stdout,
                crate::node::shutdown_signal(),
            )
            .await;
            session.close().await.map_err(crate::node::zenoh_error)?;
            result
                .map(|_| ())
                .map_err(crate::cli::closed_stdout_is_quiet)
        });
    }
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
    crate::node::runtime()?.block_on(async {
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
            crate::node::shutdown_signal(),
        )
        .await;
        session.close().await.map_err(crate::node::zenoh_error)?;
        result
            .map(|_| ())
            .map_err(crate::cli::closed_stdout_is_quiet)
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
    #[arg(long, value_parser = crate::cli::parse_hold)]
    input_hold: Option<(usize, usize)>,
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
    #[command(flatten)]
    plant: PlantArg,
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

#[cfg(feature = "train")]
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
    /// With --init-from: keep the model's network as it is and refit only its least-squares
    /// output layer (θ_LS and M) on the data, in seconds. On a recording of another jet this
    /// is the robust choice (docs/results.md, "A jet the models never saw").
    #[arg(long, requires = "init_from")]
    refit: bool,
    /// Give the output layer a linear path from the input window beside the network's
    /// features (`θ` over `[φ_HL; u_NN; 1]`), trained with the network from zero and refitted
    /// with it; with --init-from --refit it adds the path to a trained model without training
    /// it. From 2,000 samples of the lab's Ts-only jets it tracked best (with
    /// configs/control-lab-jet.toml); on jets with Tg it broke the Tg bound (docs/real-jet.md,
    /// "A linear path beside the network").
    #[arg(long)]
    linear_skip: bool,
    /// Train an ensemble of this many networks, which the controller averages: member j
    /// (1-based) from seed SEED + 1000 (j − 1), in OUT/member-j, listed in OUT/ensemble.json.
    /// With --init-from an ensemble, each of its members is fine-tuned or refitted.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=16))]
    members: u32,
    /// The model's past window T_ini, samples: the controller that loads it must use the same
    /// (`[horizons] t_ini` of its configuration). A jet with dead time or slow modes needs a
    /// longer past to tell its state (docs/real-jet.md, "Horizons for a slow jet").
    #[arg(long, default_value_t = crate::data::Horizons::default().t_ini, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=200))]
    t_ini: usize,
    /// The model's prediction horizon N, samples: the longest the controller can plan over
    /// (`[horizons] n` and `n_dose` at most this).
    #[arg(long, default_value_t = crate::data::Horizons::default().n, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=400))]
    horizon: usize,
    #[command(flatten)]
    gen: DataGenArgs,
    #[command(flatten)]
    training: TrainingArgs,
}

#[derive(Args)]
struct EvaluateArgs {
    /// Model directory (an ensemble: each member's metrics).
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
    /// Model directory (of an ensemble, its first member is timed).
    #[arg(long, default_value = "models/npv-c3")]
    model: PathBuf,
    /// Timed repetitions per call.
    #[arg(long, default_value_t = 20_000)]
    reps: usize,
}

#[cfg(feature = "train")]
fn stop_flag() -> Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    ctrlc::set_handler(move || {
        crate::note!("\ninterrupted: finishing with the best weights so far");
        s.store(true, Ordering::Relaxed);
    })
    .context("installing the Ctrl-C handler")?;
    Ok(stop)
}

#[cfg(feature = "train")]
fn progress(epochs: usize, prefix: &str) -> ProgressBar {
    let pb = ProgressBar::new(epochs as u64);
    pb.set_style(
        ProgressStyle::with_template("{prefix} [{elapsed_precise}] {bar:30} {pos}/{len} {msg}")
            .expect("valid template"),
    );
    pb.set_prefix(prefix.to_string());
    pb
}

#[cfg(feature = "train")]
fn report(pb: &ProgressBar, r: &EpochReport) {
    let msg = format!(
        "train {:.3e} val {:.3e} (mse {:.3e}, κ {:.2}) lr {:.1e} best {}",
        r.train_loss, r.val_loss, r.val_mse, r.val_kappa, r.lr, r.best_epoch
    );
    if pb.is_hidden() && r.epoch % 10 == 0 {
        // No terminal (e.g. a log file): a plain line every 10 epochs instead of the bar.
        crate::note!("epoch {} [{:.0} s] {msg}", r.epoch, r.elapsed_s);
    }
    pb.set_position(r.epoch as u64);
    pb.set_message(msg);
}

/// One progress bar per run of a sequence of trainings (the study's configurations, an
/// ensemble's members): a new bar when the run's key changes, the last one finished on drop.
#[cfg(feature = "train")]
struct RunBars<K: PartialEq> {
    epochs: usize,
    current: Option<(K, ProgressBar)>,
}

#[cfg(feature = "train")]
impl<K: PartialEq> RunBars<K> {
    fn new(epochs: usize) -> Self {
        Self {
            epochs,
            current: None,
        }
    }

    /// Reports epoch `r` of the run `key`, named `name` on its bar.
    fn report(&mut self, key: K, name: impl FnOnce() -> String, r: &EpochReport) {
        if self.current.as_ref().is_none_or(|(k, _)| *k != key) {
            if let Some((_, b)) = self.current.take() {
                b.finish();
            }
            self.current = Some((key, progress(self.epochs, &name())));
        }
        if let Some((_, b)) = &self.current {
            report(b, r);
        }
    }
}

#[cfg(feature = "train")]
impl<K: PartialEq> Drop for RunBars<K> {
    fn drop(&mut self) {
        if let Some((_, b)) = self.current.take() {
            b.finish();
        }
    }
}

#[cfg(feature = "train")]
fn train_command(a: TrainArgs) -> Result<()> {
    let ts = pipeline::load_or_generate(a.data.as_deref(), &a.gen.settings())?;
    let mut settings = a.training.settings();
    if a.refit {
        settings.epochs = 0;
    }
    let req = TrainRequest {
        arch: crate::nn::Architecture {
            linear_skip: a.linear_skip,
            ..a.config.architecture(
                Horizons {
                    t_ini: a.t_ini,
                    n: a.horizon,
                },
                !a.no_hyper,
            )
        },
        settings,
        split: Split::default(),
        init_from: a.init_from.clone(),
    };
    let stop = stop_flag()?;
    let mut bars = RunBars::new(req.settings.epochs);
    let done = pipeline::train_and_save(
        &ts,
        &req,
        a.members as usize,
        &a.out,
        &stop,
        &mut |member, r| {
            let name = || format!("{} #{}", a.config.name(), member + 1);
            bars.report(member, name, r);
        },
    )?;
    drop(bars);
    for m in &done {
        crate::note!("saved {} (seed {})", m.dir.display(), m.seed);
    }
    if let [one] = done.as_slice() {
        crate::outln!("{}", serde_json::to_string_pretty(&one.summary)?)?;
    } else {
        crate::note!("saved the ensemble {}", a.out.display());
        crate::outln!("{}", serde_json::to_string_pretty(&done)?)?;
    }
    Ok(())
}

#[cfg(feature = "train")]
fn study_command(a: StudyArgs) -> Result<()> {
    let ts = pipeline::load_or_generate(a.data.as_deref(), &a.gen.settings())?;
    let settings = a.training.settings();
    let stop = stop_flag()?;
    let mut bars = RunBars::new(settings.epochs);
    let rows = pipeline::study(
        &ts,
        Horizons::default(),
        &settings,
        Split::default(),
        &stop,
        &mut |p, r| bars.report(p, || p.name().to_owned(), r),
    )?;
    drop(bars);
    crate::outln!("{}", pipeline::study_markdown(&rows))?;
    let json = serde_json::to_string_pretty(&rows)?;
    crate::outln!("{json}")?;
    if let Some(p) = a.json {
        std::fs::write(&p, json).with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}

/// Without the `train` feature (`--no-default-features`) there is no training stack: say how
/// to get one.
#[cfg(not(feature = "train"))]
fn without_training(command: &str) -> Result<()> {
    anyhow::bail!(
        "this appj was built without the `train` feature (--no-default-features); \
         `cargo run -p appj --release -- {command} …` builds it with training"
    )
}

#[cfg(not(feature = "train"))]
fn train_command(_: TrainArgs) -> Result<()> {
    without_training("train")
}

#[cfg(not(feature = "train"))]
fn study_command(_: StudyArgs) -> Result<()> {
    without_training("study")
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::GenData(a) => {
            let jet = a.plant.jet()?;
            let settings = GenerateSettings {
                plant: a.plant.model()?,
                inputs: jet.limits.inputs,
                outputs: jet.outputs,
                ..a.gen.settings()
            };
            let ts = crate::data::generate(&settings)?;
            ts.save(&a.out)?;
            crate::note!("wrote {} samples to {}", ts.len(), a.out.display());
        }
        Command::Train(a) => train_command(a)?,
        Command::Evaluate(a) => {
            let members = pipeline::evaluate_members(&a.model, a.data.as_deref())?;
            if let [(_, one)] = members.as_slice() {
                crate::outln!("{}", serde_json::to_string_pretty(one)?)?;
            } else {
                // An ensemble: each member's metrics (the controller averages the networks).
                let mut by_member = serde_json::Map::new();
                for (d, m) in &members {
                    by_member.insert(d.display().to_string(), serde_json::to_value(m)?);
                }
                crate::outln!("{}", serde_json::to_string_pretty(&by_member)?)?;
            }
        }
        Command::Study(a) => study_command(a)?,
        Command::Monitor(a) => monitor(a)?,
        Command::Router(a) => router(a)?,
        Command::Capacity(a) => capacity(a)?,
        Command::Floor { files, json } => floor(&files, json)?,
        Command::PredictBench {
            files,
            held_out,
            json,
            classes,
        } => predict_bench(&files, held_out, json, &classes)?,
        Command::Horizons {
            files,
            window_s,
            period,
            training_samples,
            json,
        } => horizons(&files, window_s, period, training_samples, json)?,
        Command::Dashboard(a) => dashboard(a)?,
        Command::Plot(a) => plot(a)?,
        Command::Calibrate(a) => calibrate(a)?,
        Command::Summary { file } => {
            let summary = crate::node::monitor::summarize(&file)?;
            crate::outln!("{}", serde_json::to_string_pretty(&summary)?)?;
        }
        Command::Experiment(a) => experiment(a)?,
        Command::Oracle(a) => oracle(a)?,
        Command::Identify(a) => identify(a)?,
        Command::Robustness(a) => robustness(a)?,
        Command::SoakReport {
            rss,
            recording,
            stalls,
        } => {
            let stalls = stalls.map(|p| crate::soak::read_stalls(&p)).transpose()?;
            let report = crate::soak::report(&crate::soak::read_rss(&rss)?, &recording, stalls)?;
            crate::outln!("{}", report.markdown())?;
            anyhow::ensure!(report.verdict().passed(), "the soak missed a target");
        }
        Command::StallWatch {
            out,
            min_ms,
            seconds,
        } => {
            anyhow::ensure!(
                min_ms.is_finite() && min_ms >= 0.0,
                "--min-ms must be a non-negative number of ms, not {min_ms}"
            );
            let seconds = seconds
                .map(|s| {
                    anyhow::ensure!(
                        s.is_finite() && s > 0.0,
                        "--seconds must be positive, not {s}"
                    );
                    Ok(std::time::Duration::from_secs_f64(s))
                })
                .transpose()?;
            crate::soak::watch_stalls(
                &out,
                std::time::Duration::from_secs_f64(min_ms / 1e3),
                seconds,
            )?;
        }
        Command::Fuzz {
            cases,
            text_cases,
            seed,
        } => {
            let started = std::time::Instant::now();
            let reports = crate::fuzz::fuzz(cases, text_cases, seed);
            crate::outln!("{}", crate::fuzz::markdown(&reports))?;
            crate::note!("{:.0} s", started.elapsed().as_secs_f64());
            let failed: Vec<_> = reports
                .iter()
                .filter(|r| r.panics > 0 || r.invalid_accepted > 0)
                .collect();
            for r in &failed {
                crate::note!(
                    "{}: first failing input {}",
                    r.decoder,
                    r.first_failure.as_deref().unwrap_or("?")
                );
            }
            anyhow::ensure!(failed.is_empty(), "{} decoders failed", failed.len());
        }
        Command::Bench(a) => {
            use crate::control::factory::ControllerKind;
            use crate::experiment::suite::bench_steps;
            let kinds = ControllerKind::parse_list(&a.controller).map_err(anyhow::Error::msg)?;
            let config = crate::control::ControlConfig::load(&a.config)?;
            let tracking =
                run_specs_of(&a.run, crate::experiment::ScenarioKind::Tracking, false)?.remove(0);
            let rows = bench_steps(&kinds, a.runs, &config, &a.run.sources(), &tracking)?;
            crate::outln!("| controller | mode | run | steps | mean ms | p50 ms | p90 ms | p99 ms | max ms | SQP iterations | most iterations | not converged | RMSE °C |")?;
            crate::outln!("|---|---|---|---|---|---|---|---|---|---|---|---|---|")?;
            for r in &rows {
                crate::outln!(
                    "| {} | {} | {} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {} | {} | {:.3} |",
                    r.controller,
                    r.mode,
                    r.run,
                    r.steps,
                    r.mean_ms,
                    r.p50_ms,
                    r.p90_ms,
                    r.p99_ms,
                    r.max_ms,
                    r.iterations_mean,
                    r.iterations_max,
                    r.not_converged,
                    r.rmse_c
                )?;
            }
        }
        Command::BenchNn(a) => {
            let mut members = crate::nn::ensemble::load_members(&a.model)?;
            if members.len() > 1 {
                crate::note!(
                    "{} is an ensemble of {}: timing its first member (a step evaluates each)",
                    a.model.display(),
                    members.len()
                );
            }
            let t = pipeline::bench_predictor(&members.swap_remove(0), a.reps);
            crate::outln!("| call | mean µs | min µs |\n|---|---|---|")?;
            for (name, x) in [
                ("set_context (hypernetwork)", t.set_context),
                ("evaluate (forward)", t.forward),
                ("evaluate_with_jacobian(Future)", t.forward_jacobian_future),
                ("evaluate_with_jacobian(Full)", t.forward_jacobian_full),
            ] {
                crate::outln!("| {name} | {:.2} | {:.2} |", x.mean_us, x.min_us)?;
            }
        }
    }
    Ok(())
}

/// Runs the `appj` program on the process's arguments: the exit code is success, or failure
/// after the error has been printed (a reader that closed standard output early is success).
pub fn main() -> ExitCode {
    crate::node::init_logging();
    let cli = Cli::parse();
    crate::data::lab::set_command_line_options(crate::data::lab::CommandLineOptions {
        map: cli.lab.lab_map.clone(),
        resample_s: cli.lab.resample,
        distance_mm: cli.lab.distance_mm,
    });
    crate::cli::exit_code("appj", run(cli))
}
