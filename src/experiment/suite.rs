//! The four controllers of the paper, built the same way for the experiments, the benchmark and
//! the daemon: NPV-DeePC and Neural DeePC from their models, DeePC from the first L samples of
//! the training data, MPC from a model identified on the training part (its longest unbroken
//! run, for a recording with gaps). The training data are the simulator's, regenerated from
//! their seed, or a recording of a jet (`--data`).

use crate::control::config::{ControlConfig, ObjectiveKind};
use crate::control::deepc::DeepcPredictor;
use crate::control::mpc::MpcPredictor;
use crate::control::neural::NeuralPredictor;
use crate::control::sqp::SqpController;
use crate::control::{ControlError, Controller};
use crate::data::{generate, GenerateSettings, Split, TimeSeries};
use crate::nn::Model;
use crate::plant::PlantModel;
use crate::sysid::SubspaceSettings;
use std::path::{Path, PathBuf};

/// Which controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum ControllerKind {
    /// NPV-DeePC on the HyperDNN.
    Npv,
    /// Neural DeePC on the plain DNN.
    Neural,
    /// DeePC with projection regularisation.
    Deepc,
    /// MPC on the identified LTI model.
    Mpc,
}

impl ControllerKind {
    /// All four, in the paper's order.
    pub const ALL: [ControllerKind; 4] = [Self::Npv, Self::Neural, Self::Deepc, Self::Mpc];

    /// The name used in results and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Npv => "npv",
            Self::Neural => "neural",
            Self::Deepc => "deepc",
            Self::Mpc => "mpc",
        }
    }

    /// Parses `npv`, `neural`, `deepc`, `mpc` or `all`.
    pub fn parse_list(s: &str) -> Result<Vec<Self>, String> {
        if s == "all" {
            return Ok(Self::ALL.to_vec());
        }
        s.split(',')
            .map(|name| {
                Self::ALL
                    .into_iter()
                    .find(|k| k.name() == name.trim())
                    .ok_or_else(|| {
                        format!("unknown controller {name:?} (npv, neural, deepc, mpc, all)")
                    })
            })
            .collect()
    }
}

/// The data DeePC's Hankel matrices and MPC's identification come from.
#[derive(Debug, Clone, PartialEq)]
pub enum TrainingSource {
    /// The simulator's open-loop experiment, regenerated from these settings.
    Simulated(GenerateSettings),
    /// A time series on disk: a recording of a jet (`appj identify`) or `appj gen-data` output.
    Recorded(PathBuf),
}

impl Default for TrainingSource {
    /// The shipped models' training data.
    fn default() -> Self {
        Self::Simulated(GenerateSettings::default())
    }
}

/// Where the controllers' data and models come from.
#[derive(Debug, Clone, PartialEq)]
pub struct SuiteSources {
    /// The HyperDNN model directory.
    pub npv_model: PathBuf,
    /// The plain DNN model directory.
    pub neural_model: PathBuf,
    /// The time series whose training part feeds DeePC and the identification.
    pub data: TrainingSource,
}

impl SuiteSources {
    /// The shipped models under `root` (the repository) and the default training data.
    pub fn shipped(root: &Path) -> Self {
        Self {
            npv_model: root.join("models/npv-c3"),
            neural_model: root.join("models/neural-dnn"),
            data: TrainingSource::default(),
        }
    }
}

/// The training part (the first 64 %, the part a model trained on the same series learns
/// from) of the series of `source`.
pub fn training_data(source: &TrainingSource) -> Result<TimeSeries, ControlError> {
    let ts = match source {
        TrainingSource::Simulated(settings) => {
            generate(settings).map_err(|e| ControlError::Setup(format!("training data: {e}")))?
        }
        TrainingSource::Recorded(path) => TimeSeries::load(path)
            .map_err(|e| ControlError::Setup(format!("training data: {e}")))?,
    };
    let end = (ts.len() as f64 * Split::default().train).round() as usize;
    Ok(ts.slice(0, end))
}

/// Builds one controller for an objective. DeePC and MPC need the training data (`train`); the
/// neural controllers need only their models.
pub fn build(
    kind: ControllerKind,
    objective: ObjectiveKind,
    config: &ControlConfig,
    sources: &SuiteSources,
    train: Option<&TimeSeries>,
) -> Result<Box<dyn Controller>, ControlError> {
    let data = || {
        train.ok_or_else(|| ControlError::Setup(format!("{} needs the training data", kind.name())))
    };
    let t_ini = config.horizons.t_ini;
    let n = config.horizon(objective);
    let load = |dir: &Path| {
        Model::load(dir).map_err(|e| ControlError::Setup(format!("model {}: {e}", dir.display())))
    };
    Ok(match kind {
        ControllerKind::Npv => {
            let model = load(&sources.npv_model)?;
            let p = NeuralPredictor::new(&model, t_ini, n, &config.neural)?;
            Box::new(SqpController::new(kind.name(), p, config, objective)?)
        }
        ControllerKind::Neural => {
            let model = load(&sources.neural_model)?;
            let p = NeuralPredictor::new(&model, t_ini, n, &config.neural)?;
            Box::new(SqpController::new(kind.name(), p, config, objective)?)
        }
        ControllerKind::Deepc => {
            let train = data()?;
            let p = DeepcPredictor::from_series(train, t_ini, n, &config.deepc)?;
            let mut own = config.clone();
            if !config.disturbance.deepc {
                own.disturbance.gain = 0.0;
            }
            Box::new(SqpController::new(kind.name(), p, &own, objective)?)
        }
        ControllerKind::Mpc => {
            let train = data()?;
            let run = train.longest_segment();
            let p = MpcPredictor::new(&run.u, &run.y, t_ini, n, &SubspaceSettings::default())?;
            tracing::info!(
                order = p.identified().order,
                "MPC: identified LTI model (PO-MOESP)"
            );
            Box::new(SqpController::new(kind.name(), p, config, objective)?)
        }
    })
}

/// Runs every controller of `kinds` on every run of `scenario`, on the jet `plant`, and returns
/// the traces and their indices, in that order.
pub fn run_scenario(
    scenario: super::ScenarioKind,
    kinds: &[ControllerKind],
    noisy: bool,
    config: &ControlConfig,
    sources: &SuiteSources,
    plant: &PlantModel,
) -> anyhow::Result<(Vec<super::RunTrace>, Vec<super::metrics::RunMetrics>)> {
    let mut specs = super::RunSpec::for_scenario(scenario, noisy, 7);
    for spec in &mut specs {
        spec.plant = *plant;
    }
    run_specs(&specs, kinds, config, sources)
}

/// Runs every controller of `kinds` on every run of `specs` (all tracking or all dose), and
/// returns the traces and their indices, in that order.
pub fn run_specs(
    specs: &[super::RunSpec],
    kinds: &[ControllerKind],
    config: &ControlConfig,
    sources: &SuiteSources,
) -> anyhow::Result<(Vec<super::RunTrace>, Vec<super::metrics::RunMetrics>)> {
    let dose = specs.first().is_some_and(super::RunSpec::is_dose);
    anyhow::ensure!(
        specs.iter().all(|s| s.is_dose() == dose),
        "runs of the dose objective and of tracking cannot share controllers"
    );
    let objective = if dose {
        ObjectiveKind::Dose
    } else {
        ObjectiveKind::Tracking
    };
    let train = training_data(&sources.data)?;
    let mut traces = Vec::new();
    let mut metrics = Vec::new();
    for &kind in kinds {
        let mut controller = build(kind, objective, config, sources, Some(&train))?;
        for spec in specs {
            let trace = super::run_closed_loop(controller.as_mut(), spec)?;
            let m = super::metrics::metrics(&trace);
            tracing::info!(
                controller = kind.name(),
                variant = %spec.variant,
                rmse_c = m.rmse_c,
                step_ms_p99 = m.step_ms_p99,
                "run finished"
            );
            traces.push(trace);
            metrics.push(m);
        }
    }
    Ok((traces, metrics))
}

/// The step-reference run of the benchmark: the `tracking` run's distance with the reference
/// jumping 2 and 3 °C. Its steps are where the SQP iterates most (the reference enters the
/// 10-sample preview and the soft Ts bound becomes active), so they make the latency tail.
pub const BENCH_STEP_REFERENCE: &str = "0:38,25:40,50:37,75:41,100:38";

/// The distribution of one controller's step time over closed-loop runs.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct StepTimes {
    /// Controller name.
    pub controller: &'static str,
    /// The run timed: `tracking` or `steps` ([`BENCH_STEP_REFERENCE`]).
    pub run: &'static str,
    /// Steps timed.
    pub steps: usize,
    /// Mean, ms.
    pub mean_ms: f64,
    /// Median, ms.
    pub p50_ms: f64,
    /// 90th percentile, ms.
    pub p90_ms: f64,
    /// 99th percentile, ms.
    pub p99_ms: f64,
    /// Largest, ms.
    pub max_ms: f64,
    /// Mean SQP iterations.
    pub iterations_mean: f64,
    /// Most SQP iterations in one step.
    pub iterations_max: u32,
    /// Steps that did not converge (iteration or time cap, fallback).
    pub not_converged: usize,
}

/// Times every control step of `runs` noise-free runs per controller and per run kind (the
/// `tracking` scenario, and the same with [`BENCH_STEP_REFERENCE`]), after one warm-up run
/// that is not counted.
pub fn bench_steps(
    kinds: &[ControllerKind],
    runs: usize,
    config: &ControlConfig,
    sources: &SuiteSources,
) -> anyhow::Result<Vec<StepTimes>> {
    use super::metrics::quantile;
    let train = training_data(&sources.data)?;
    let tracking = super::RunSpec::for_scenario(super::ScenarioKind::Tracking, false, 7).remove(0);
    let steps = super::RunSpec {
        variant: "steps".into(),
        reference: BENCH_STEP_REFERENCE.parse().map_err(anyhow::Error::msg)?,
        ..tracking.clone()
    };
    let mut table = Vec::new();
    for &kind in kinds {
        let mut controller = build(kind, ObjectiveKind::Tracking, config, sources, Some(&train))?;
        for (run, spec) in [("tracking", &tracking), ("steps", &steps)] {
            super::run_closed_loop(controller.as_mut(), spec)?;
            let mut times = Vec::new();
            let (mut iterations, mut iterations_max, mut not_converged) = (0u64, 0, 0);
            for _ in 0..runs.max(1) {
                let trace = super::run_closed_loop(controller.as_mut(), spec)?;
                for r in &trace.rows {
                    times.push(r.step_ms);
                    iterations += u64::from(r.iterations);
                    iterations_max = iterations_max.max(r.iterations);
                    not_converged += usize::from(r.status != crate::control::StepStatus::Converged);
                }
            }
            table.push(StepTimes {
                controller: kind.name(),
                run,
                steps: times.len(),
                mean_ms: times.iter().sum::<f64>() / times.len() as f64,
                p50_ms: quantile(&times, 0.5),
                p90_ms: quantile(&times, 0.9),
                p99_ms: quantile(&times, 0.99),
                max_ms: quantile(&times, 1.0),
                iterations_mean: iterations as f64 / times.len() as f64,
                iterations_max,
                not_converged,
            });
        }
    }
    Ok(table)
}
