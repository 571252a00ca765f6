//! The workflows behind the `appj` subcommands `gen-data`, `train`, `evaluate`, `study` and
//! `bench-nn`, as library functions so that they can be tested and reused; the binary only
//! parses arguments, shows progress and prints. Training and the study ([`training`]) need
//! the `train` feature (on by default), which brings in candle.

#[cfg(feature = "train")]
mod training;
#[cfg(feature = "train")]
pub use training::{
    member_seed, study, study_markdown, train_and_save, train_model, MemberSummary, StudyRow,
    TrainRequest, TrainSummary, MEMBER_SEED_STRIDE,
};

use crate::data::{generate, Dataset, GenerateSettings, TimeSeries, TimeSeriesError};
use crate::nn::ensemble::{load_members, member_dirs};
use crate::nn::metrics::{self, Metrics};
use crate::nn::{JacobianWrt, Model, ModelError};
use crate::plant::PlantError;
#[cfg(feature = "train")]
use crate::train::TrainError;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Why a workflow failed.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// Reading, writing or preparing the time series failed.
    #[error(transparent)]
    Data(#[from] TimeSeriesError),
    /// The simulation failed while generating data.
    #[error("data generation: {0}")]
    Plant(#[from] PlantError),
    /// Training failed.
    #[cfg(feature = "train")]
    #[error(transparent)]
    Train(#[from] TrainError),
    /// Reading or writing a model failed.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The model to fine-tune from does not fit the request.
    #[error("cannot start from that model: {0}")]
    Init(String),
    /// The model's data cannot be regenerated (not simulated, or settings missing).
    #[error("cannot regenerate the model's data: {0}")]
    Provenance(String),
}

/// Loads `path` if given, otherwise runs the open-loop experiment with `gen`.
pub fn load_or_generate(
    path: Option<&Path>,
    gen: &GenerateSettings,
) -> Result<TimeSeries, PipelineError> {
    match path {
        Some(p) => Ok(TimeSeries::load(p)?),
        None => Ok(generate(gen)?),
    }
}

/// The generator settings recorded in a model's provenance, if its data were simulated.
pub fn recorded_generator(model: &Model) -> Result<GenerateSettings, PipelineError> {
    let g = &model.meta.data.timeseries.generator;
    serde_json::from_value(g["settings"].clone()).map_err(|e| {
        PipelineError::Provenance(format!(
            "no generator settings in model.json ({e}); pass --data"
        ))
    })
}

/// `appj evaluate`: the metrics of the model in `dir`, on the data in `data` or, if `None`, on
/// data regenerated from the seed recorded in `model.json`.
pub fn evaluate_model(dir: &Path, data: Option<&Path>) -> Result<Metrics, PipelineError> {
    let model = Model::load(dir)?;
    let ts = match data {
        Some(p) => TimeSeries::load(p)?,
        None => generate(&recorded_generator(&model)?)?,
    };
    evaluate_on(&model, &ts)
}

/// `appj evaluate` of a model or an ensemble (`crate::nn::ensemble`): each member's directory
/// and metrics, on `data` or on the data regenerated from the members' recorded seed, which is
/// simulated once for all the members that share it.
pub fn evaluate_members(
    dir: &Path,
    data: Option<&Path>,
) -> Result<Vec<(PathBuf, Metrics)>, PipelineError> {
    let dirs = member_dirs(dir)?;
    let models = load_members(dir)?;
    let mut regenerated: Option<(GenerateSettings, TimeSeries)> = None;
    let loaded = data.map(TimeSeries::load).transpose()?;
    let mut out = Vec::with_capacity(models.len());
    for (d, model) in dirs.into_iter().zip(&models) {
        let ts = match &loaded {
            Some(ts) => ts,
            None => {
                let gen = recorded_generator(model)?;
                if regenerated.as_ref().is_none_or(|(g, _)| *g != gen) {
                    let ts = generate(&gen)?;
                    regenerated = Some((gen, ts));
                }
                &regenerated.as_ref().expect("just generated").1
            }
        };
        out.push((d, evaluate_on(model, ts)?));
    }
    Ok(out)
}

/// The metrics of `model` on `ts`, scaled with the model's own scalers: its weights work in
/// them. (On its own data they are also the ones a fit would find; on another jet's recording
/// a fit would find others.)
fn evaluate_on(model: &Model, ts: &TimeSeries) -> Result<Metrics, PipelineError> {
    let dataset = Dataset::with_scalers(
        ts,
        model.meta.architecture.horizons,
        model.meta.data.split,
        model.meta.scalers,
    )?;
    Ok(metrics::evaluate(model, &dataset))
}

/// Timing of one predictor call, µs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    /// Mean, µs.
    pub mean_us: f64,
    /// Minimum, µs.
    pub min_us: f64,
}

/// Timings of the hot-path calls of a [`crate::nn::Network`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PredictorTimings {
    /// `set_context` (the hypernetwork), once per control step.
    pub set_context: Timing,
    /// `evaluate`: forward pass for one column.
    pub forward: Timing,
    /// `evaluate_with_jacobian(Future)`: forward + Jacobians w.r.t. the future inputs.
    pub forward_jacobian_future: Timing,
    /// `evaluate_with_jacobian(Full)`: forward + Jacobians w.r.t. the whole `u_NN`.
    pub forward_jacobian_full: Timing,
}

fn time_it(reps: usize, mut f: impl FnMut(usize)) -> Timing {
    for i in 0..reps / 10 + 1 {
        f(i); // warm-up
    }
    let mut min = f64::INFINITY;
    let mut total = 0.0;
    for i in 0..reps {
        let t = Instant::now();
        f(i);
        let dt = t.elapsed().as_secs_f64() * 1e6;
        min = min.min(dt);
        total += dt;
    }
    Timing {
        mean_us: total / reps as f64,
        min_us: min,
    }
}

/// Times the predictor of `model` on `reps` pseudo-random columns (deterministic).
pub fn bench_predictor(model: &Model, reps: usize) -> PredictorTimings {
    let mut pred = model.network();
    let h = model.meta.architecture.dims();
    let cols: Vec<(Vec<f64>, Vec<f64>)> = (0..64)
        .map(|j| {
            let x = (0..h.input_dim())
                .map(|i| ((i * 7 + j * 13) % 61) as f64 / 10.0 - 3.0)
                .collect();
            let p = (0..h.context_dim())
                .map(|i| ((i * 3 + j * 5) % 7) as f64 - 3.0)
                .collect();
            (x, p)
        })
        .collect();
    pred.set_context(&cols[0].1);
    let set_context = time_it(reps, |i| pred.set_context(&cols[i % 64].1));
    let forward = time_it(reps, |i| pred.evaluate(&cols[i % 64].0));
    let forward_jacobian_future = time_it(reps, |i| {
        pred.evaluate_with_jacobian(&cols[i % 64].0, JacobianWrt::Future)
    });
    let forward_jacobian_full = time_it(reps, |i| {
        pred.evaluate_with_jacobian(&cols[i % 64].0, JacobianWrt::Full)
    });
    PredictorTimings {
        set_context,
        forward,
        forward_jacobian_future,
        forward_jacobian_full,
    }
}
