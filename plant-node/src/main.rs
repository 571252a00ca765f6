//! `plant-node`: the simulated plasma jet on Zenoh, and the plant model's command-line tools.

mod simulate;
mod variants;

use anyhow::Context;
use appj::jet::JetSpec;
use appj::node::net::{NodeArgs, Role};
use appj::node::plant::{run_plant, PlantSettings};
use appj::plant::{DistanceProfile, Inputs, MeasurementNoise, PlantModel};
use clap::{Parser, Subcommand};
use std::process::ExitCode;
use std::time::Duration;

/// The APPJ plant simulator node.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the plant daemon: publish measurements every period and apply setpoints.
    Run(RunArgs),
    /// Run a lab program in the plant's place: its stdout lines are published as measurements,
    /// setpoints are written to its stdin (JSON lines; see `msgs/README.md`).
    Bridge(BridgeArgs),
    /// Run the lab's jet (Mesbah-APPJ's Arduino on a serial port, Ts from a camera program or
    /// a file) in the plant's place: telemetry and Ts are published as measurements, setpoints
    /// are sent as the board's `w`/`q` commands within the jet file's limits.
    Serial(SerialArgs),
    /// Measure the serial bridge against a simulated board on a pseudo-terminal (1 % damaged
    /// telemetry lines, 0.1 % lost bytes, a restart half way, the controller stopped at the
    /// end): what reached the board and when, what was published. Exits non-zero when a
    /// target is missed.
    SerialSoak(SerialSoakArgs),
    /// Print the steady state for constant inputs as one JSON object.
    SteadyState {
        #[command(flatten)]
        plant: PlantArg,
        /// Power, W.
        #[arg(long)]
        power: f64,
        /// Helium flow, slm.
        #[arg(long)]
        flow: f64,
        /// Tip-to-surface distance, mm.
        #[arg(long)]
        distance: f64,
    },
    /// Compare plant variants with the built-in model: a markdown table of steady-state Ts at
    /// a few operating points, and of the time Ts takes to 63 % of a power step.
    Variants {
        /// Plant files [default: every configs/plants/*.toml].
        files: Vec<std::path::PathBuf>,
    },
    /// Simulate CSV rows `power_w,flow_slm,distance_mm` (one per 0.5 s sample) from stdin and
    /// write rows of the outputs the jet measures to stdout: `ts_c,tg_c` for the paper's jet,
    /// `ts_c` for a plant file with `outputs = ["ts_c"]`.
    Simulate {
        #[command(flatten)]
        plant: PlantArg,
        /// Standard deviation of Gaussian measurement noise, °C (none by default).
        #[arg(long, default_value_t = 0.0)]
        noise_std: f64,
        /// Seed of the noise.
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
}

/// Which jet to simulate.
#[derive(Debug, Clone, clap::Args)]
struct PlantArg {
    /// A plant variant (TOML, such as configs/plants/warm-lab.toml) instead of the built-in
    /// model of shared/docs/plant-model.md; its `outputs` and `[limits]` (src/jet.rs) are the
    /// jet's, the paper's jet (Ts and Tg, Table I) when it has none or without a file.
    #[arg(long, value_name = "FILE")]
    plant: Option<std::path::PathBuf>,
}

impl PlantArg {
    fn model(&self) -> anyhow::Result<PlantModel> {
        Ok(match &self.plant {
            Some(path) => PlantModel::load(path)?,
            None => PlantModel::default(),
        })
    }

    /// The jet's outputs and limits, from the plant file's jet keys.
    fn jet_spec(&self) -> anyhow::Result<JetSpec> {
        Ok(match &self.plant {
            Some(path) => JetSpec::load(path)?,
            None => JetSpec::paper(),
        })
    }
}

#[derive(Debug, clap::Args)]
struct RunArgs {
    #[command(flatten)]
    node: NodeArgs,
    #[command(flatten)]
    plant: PlantArg,
    /// Wall-clock seconds between measurements (the model always advances 0.5 s per sample, so
    /// a shorter period plays the experiment faster).
    #[arg(long, default_value_t = 0.5)]
    period: f64,
    /// Distance profile: a constant in mm (`4`), steps `start_s:d_mm,…` (`0:4,15:2.5`), or a
    /// scenario name (`tracking`, `dose`).
    #[arg(long, default_value = "4")]
    distance: DistanceProfile,
    /// Standard deviation of the measurement noise on Ts and Tg, °C.
    #[arg(long, default_value_t = 0.0)]
    noise_std: f64,
    /// Seed of the measurement noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Seconds without a valid setpoint after which the plant applies minimum power.
    #[arg(long, default_value_t = 2.0)]
    watchdog: f64,
    /// Initial power, W (the plant starts at the steady state of the initial input) [default:
    /// 3 W, within the jet's bounds: the start of the experiments].
    #[arg(long)]
    initial_power: Option<f64>,
    /// Initial flow, slm [default: 3 slm, within the jet's bounds (3.5 slm for a jet whose
    /// flow starts there)].
    #[arg(long)]
    initial_flow: Option<f64>,
    /// Stop after this many measurements (run until Ctrl-C otherwise).
    #[arg(long)]
    samples: Option<u64>,
    /// Before the first measurement, wait up to this many seconds for a subscriber (a
    /// controller or monitor), so that it sees the run from sequence number 0.
    #[arg(long, value_name = "SECONDS")]
    wait_for_subscriber: Option<f64>,
    /// Before the first measurement, wait up to this many seconds for the controller node's
    /// liveliness token, so that the controller acts from the first sample.
    #[arg(long, value_name = "SECONDS")]
    wait_for_controller: Option<f64>,
}

#[derive(Debug, clap::Args)]
struct BridgeArgs {
    #[command(flatten)]
    node: NodeArgs,
    /// Seconds without a valid setpoint after which the program is sent the safe input
    /// (minimum power).
    #[arg(long, default_value_t = 2.0)]
    watchdog: f64,
    /// The real jet's file (its `outputs` and `[limits]`, src/jet.rs): whether the program's
    /// lines carry `tg_c`, and the input bounds setpoints are clamped into. Without it, the
    /// paper's jet: Ts and Tg, Table I.
    #[arg(long, value_name = "FILE")]
    jet_file: Option<std::path::PathBuf>,
    /// The lab program and its arguments, after `--`.
    #[arg(last = true, required = true, value_name = "COMMAND")]
    command: Vec<String>,
}

#[derive(Debug, clap::Args)]
#[command(group(clap::ArgGroup::new("ts_source").required(true).args(["ts_command", "ts_file"])))]
struct SerialArgs {
    #[command(flatten)]
    node: NodeArgs,
    /// The board's serial port (`/dev/ttyACM0`, say).
    #[arg(long, value_name = "PATH")]
    device: std::path::PathBuf,
    /// The port's rate, baud (the firmware's is 38400).
    #[arg(long, default_value_t = appj::node::serial::protocol::BAUD)]
    baud: u32,
    /// The jet's file (src/jet.rs): `outputs = ["ts_c"]` (a file with Tg is refused: the board
    /// measures none) and the `[limits]` setpoints are clamped into, such as
    /// configs/plants/calibrated/mesbah-2020.toml.
    #[arg(long, value_name = "FILE")]
    jet_file: std::path::PathBuf,
    /// A program that prints one Ts (°C) per line, flushed, once per camera frame (split on
    /// whitespace: `--ts-command "python3 lepton_ts.py"`).
    #[arg(long, value_name = "CMD")]
    ts_command: Option<String>,
    /// A file (followed as it grows) or FIFO with one Ts (°C) per line.
    #[arg(long, value_name = "PATH")]
    ts_file: Option<std::path::PathBuf>,
    /// Seconds the Ts source may take to give its first reading before the start is refused.
    #[arg(long, default_value_t = 5.0)]
    ts_timeout: f64,
    /// Seconds without a Ts reading after which the source is reported as stopped (and no
    /// measurement is published).
    #[arg(long, default_value_t = 2.0)]
    ts_max_silence: f64,
    /// The fastest plausible change of Ts, °C/s: a faster one is reported as a jump.
    #[arg(long, default_value_t = 20.0)]
    ts_max_rate: f64,
    /// Seconds between measurements (the controller's period).
    #[arg(long, default_value_t = 0.5)]
    period: f64,
    /// Seconds without a valid setpoint after which the board is sent minimum power.
    #[arg(long, default_value_t = 2.0)]
    watchdog: f64,
    /// A fixed tip-to-surface distance, mm, for a board without a Z stepper (the telemetry's
    /// Z position otherwise).
    #[arg(long, value_name = "MM")]
    distance_mm: Option<f64>,
    /// Seconds to wait for the board's first valid telemetry line.
    #[arg(long, default_value_t = 5.0)]
    first_line_timeout: f64,
    /// Seconds without a valid telemetry line after which the port is opened again (a board
    /// that was reset or unplugged).
    #[arg(long, default_value_t = 2.0)]
    reopen_after: f64,
    /// The duty cycle set once the board answers (and again after a reset), %: the firmware
    /// delivers `power × duty / 100`, and a board at its default duty of 0 does not ignite.
    #[arg(long, default_value_t = 100.0)]
    duty: f64,
    /// Seconds between the power and the flow command. 0 writes both at once: the firmware
    /// runs one command per loop and keeps the next in its receive buffer. The lab's own
    /// scripts wait 0.05 s.
    #[arg(long, default_value_t = 0.0)]
    command_pause: f64,
}

/// The serial bridge's targets against a simulated board (`appj::node::serial::soak`).
#[derive(Debug, clap::Args)]
struct SerialSoakArgs {
    /// The jet behind the fake board and its jet file (a Ts-only plant variant).
    #[arg(
        long,
        value_name = "FILE",
        default_value = "configs/plants/calibrated/mesbah-2020.toml"
    )]
    plant: std::path::PathBuf,
    /// Samples before the controller stops.
    #[arg(long, default_value_t = 10_000)]
    samples: u64,
    /// Milliseconds between samples (the jet behind the board advances 0.5 s per sample).
    #[arg(long, default_value_t = 5.0)]
    period_ms: f64,
    /// Fraction of telemetry lines with one byte changed.
    #[arg(long, default_value_t = 0.01)]
    corrupt: f64,
    /// Fraction of telemetry bytes lost.
    #[arg(long, default_value_t = 0.001)]
    lost_bytes: f64,
    /// The seed of the damage.
    #[arg(long, default_value_t = 31)]
    seed: u64,
    /// Do not restart the board half way.
    #[arg(long)]
    no_reset: bool,
    /// Report the latency without judging it (a debug build on a busy machine).
    #[arg(long)]
    no_latency_target: bool,
    /// Print the report as JSON instead of a table.
    #[arg(long)]
    json: bool,
}

async fn serial(args: SerialArgs) -> anyhow::Result<()> {
    use appj::node::serial::bridge::{run_serial_bridge, SerialBridgeSettings};
    use appj::node::serial::ts_source::{TsChecks, TsSourceSpec};
    let jet_spec = JetSpec::load(&args.jet_file)?;
    let ts = match (args.ts_command, args.ts_file) {
        (Some(cmd), None) => {
            let argv: Vec<String> = cmd.split_whitespace().map(str::to_owned).collect();
            anyhow::ensure!(!argv.is_empty(), "--ts-command is empty");
            TsSourceSpec::Command(argv)
        }
        (None, Some(path)) => TsSourceSpec::File(path),
        _ => anyhow::bail!("give one of --ts-command and --ts-file"),
    };
    anyhow::ensure!(
        args.ts_max_rate.is_finite() && args.ts_max_rate > 0.0,
        "--ts-max-rate must be a positive number of °C/s, got {}",
        args.ts_max_rate
    );
    let mut settings = SerialBridgeSettings::new(&args.device, jet_spec, ts);
    settings.jet = args.node.jet;
    settings.serial.baud = args.baud;
    settings.serial.first_line_timeout = seconds(args.first_line_timeout, "first-line-timeout")?;
    settings.ts_first_timeout = seconds(args.ts_timeout, "ts-timeout")?;
    settings.ts_checks = TsChecks {
        max_silence: seconds(args.ts_max_silence, "ts-max-silence")?,
        max_rate_c_per_s: args.ts_max_rate,
    };
    settings.period = seconds(args.period, "period")?;
    settings.watchdog = seconds(args.watchdog, "watchdog")?;
    settings.distance_mm = args.distance_mm;
    settings.reopen_after = seconds(args.reopen_after, "reopen-after")?;
    settings.duty_pct = args.duty;
    settings.serial.command_pause = seconds(args.command_pause, "command-pause")?;
    // Refuse what needs no device or network first.
    appj::node::serial::bridge::check_settings(&settings)
        .with_context(|| format!("jet file {}", args.jet_file.display()))?;
    let session = args.node.net.open(Role::Listener).await?;
    let result = run_serial_bridge(&session, settings, appj::node::shutdown_signal()).await;
    session.close().await.map_err(appj::node::zenoh_error)?;
    result.map(|_| ())
}

async fn serial_soak(args: SerialSoakArgs) -> anyhow::Result<()> {
    use appj::node::serial::soak::{run, SoakConfig};
    let model = PlantModel::load(&args.plant)?;
    let jet_spec = JetSpec::load(&args.plant)?;
    let mut config = SoakConfig::new(model, jet_spec);
    config.samples = args.samples;
    config.period = seconds(args.period_ms / 1e3, "period-ms")?;
    config.corrupt_fraction = args.corrupt;
    config.lost_byte_fraction = args.lost_bytes;
    config.seed = args.seed;
    config.reset_at = (!args.no_reset).then_some(args.samples / 2);
    let report = run(config).await?;
    let judge_speed = !args.no_latency_target;
    if args.json {
        appj::outln!("{}", serde_json::to_string_pretty(&report)?)?;
    } else {
        let mut out = Vec::new();
        report.write_markdown(&mut out, judge_speed)?;
        appj::out!("{}", String::from_utf8_lossy(&out))?;
    }
    anyhow::ensure!(
        report.passed(judge_speed),
        "a target of the serial soak was missed"
    );
    Ok(())
}

async fn bridge(args: BridgeArgs) -> anyhow::Result<()> {
    use appj::node::bridge::{run_bridge, BridgeSettings};
    let jet_spec = match &args.jet_file {
        Some(path) => JetSpec::load(path)?,
        None => JetSpec::paper(),
    };
    let settings = BridgeSettings {
        jet: args.node.jet,
        jet_spec,
        command: args.command,
        watchdog: seconds(args.watchdog, "watchdog")?,
        ..BridgeSettings::default()
    };
    let session = args.node.net.open(Role::Listener).await?;
    let result = run_bridge(&session, settings, appj::node::shutdown_signal()).await;
    session.close().await.map_err(appj::node::zenoh_error)?;
    result.map(|_| ())
}

fn seconds(s: f64, what: &str) -> anyhow::Result<Duration> {
    Duration::try_from_secs_f64(s)
        .with_context(|| format!("--{what} must be a positive number of seconds, got {s}"))
}

async fn run(args: RunArgs) -> anyhow::Result<()> {
    let period = seconds(args.period, "period")?;
    anyhow::ensure!(!period.is_zero(), "--period must be > 0");
    let jet_spec = args.plant.jet_spec()?;
    // The experiments' start, within this jet's bounds (as `appj experiment` starts it).
    let start = jet_spec.limits.inputs.clamp(appj::scenario::INITIAL_INPUT);
    let settings = PlantSettings {
        jet: args.node.jet,
        model: args.plant.model()?,
        jet_spec,
        period,
        distance: args.distance,
        noise_std_c: args.noise_std,
        noise_seed: args.seed,
        initial_input: Inputs {
            power_w: args.initial_power.unwrap_or(start.power_w),
            flow_slm: args.initial_flow.unwrap_or(start.flow_slm),
        },
        watchdog: seconds(args.watchdog, "watchdog")?,
        max_samples: args.samples,
        wait_for_subscriber: args
            .wait_for_subscriber
            .map(|s| seconds(s, "wait-for-subscriber"))
            .transpose()?,
        wait_for_controller: args
            .wait_for_controller
            .map(|s| seconds(s, "wait-for-controller"))
            .transpose()?,
        ..PlantSettings::default()
    };
    let session = args.node.net.open(Role::Listener).await?;
    let result = run_plant(&session, settings, appj::node::shutdown_signal()).await;
    session.close().await.map_err(appj::node::zenoh_error)?;
    result.map(|_| ())
}

fn main() -> ExitCode {
    appj::node::init_logging();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Run(args) => appj::node::runtime().and_then(|rt| rt.block_on(run(args))),
        Command::Bridge(args) => appj::node::runtime().and_then(|rt| rt.block_on(bridge(args))),
        Command::Serial(args) => appj::node::runtime().and_then(|rt| rt.block_on(serial(args))),
        Command::SerialSoak(args) => {
            appj::node::runtime().and_then(|rt| rt.block_on(serial_soak(args)))
        }
        Command::SteadyState {
            plant,
            power,
            flow,
            distance,
        } => plant
            .model()
            .and_then(|model| {
                let u = Inputs {
                    power_w: power,
                    flow_slm: flow,
                };
                Ok(model.steady_state(u, distance)?)
            })
            .and_then(|y| {
                let json = serde_json::json!({
                    "power_w": power, "flow_slm": flow, "distance_mm": distance,
                    "ts_c": y.ts_c, "tg_c": y.tg_c,
                });
                appj::outln!("{json}")
            }),
        Command::Variants { files } => variants::print_table(&files),
        Command::Simulate {
            plant,
            noise_std,
            seed,
        } => (|| {
            let model = plant.model()?;
            let spec = plant.jet_spec()?;
            let noise = MeasurementNoise::new(noise_std, seed)
                .with_context(|| format!("--noise-std must be finite and >= 0, got {noise_std}"))?;
            let rows = simulate::read_rows(std::io::stdin().lock())?;
            simulate::simulate(
                &model,
                &spec.outputs,
                &rows,
                noise,
                std::io::stdout().lock(),
            )
            .map_err(appj::cli::closed_stdout_is_quiet)
        })(),
    };
    appj::cli::exit_code("plant-node", result)
}
