//! The controllers, built the same way for the daemon, the experiments and the benchmark:
//! NPV-DeePC and Neural DeePC from their models, DeePC from the first L samples of the training
//! data, MPC from a model identified on the training part (its longest unbroken run, for a
//! recording with gaps). The training data are the simulator's, regenerated from their seed,
//! or a recording of a jet (`--data`).
//!
//! Every controller runs at the plant's sample time ([`SAMPLE_TIME_S`]): data and models of
//! another sample time are refused here, since a Hankel matrix or a network of one sample time
//! predicts wrongly at another without any other sign.

use super::config::{ControlConfig, ObjectiveKind};
use super::deepc::DeepcPredictor;
use super::ensemble::EnsemblePredictor;
use super::mpc::MpcPredictor;
use super::neural::NeuralPredictor;
use super::sqp::SqpController;
use super::{ControlError, Controller};
use crate::data::{generate, GenerateSettings, Split, TimeSeries};
use crate::nn::ensemble::load_members;
use crate::plant::SAMPLE_TIME_S;
use crate::sysid::SubspaceSettings;
use std::path::{Path, PathBuf};

/// Which controller (on a command line: `npv`, `neural`, `deepc`, `mpc`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, clap::ValueEnum)]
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
// The settings carry a whole plant variant; a source is made once per run, so its size does
// not matter and a box would only be noise.
#[allow(clippy::large_enum_variant)]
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
pub struct ControllerSources {
    /// The HyperDNN model directory (or an ensemble of them).
    pub npv_model: PathBuf,
    /// The plain DNN model directory (or an ensemble of them).
    pub neural_model: PathBuf,
    /// The time series whose training part feeds DeePC and the identification.
    pub data: TrainingSource,
}

impl ControllerSources {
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
    ts.meta
        .require_sample_time(SAMPLE_TIME_S, "the controller")
        .map_err(|e| ControlError::Setup(format!("training data: {e}")))?;
    let end = (ts.len() as f64 * Split::default().train).round() as usize;
    Ok(ts.slice(0, end))
}

/// Builds one controller for an objective. DeePC and MPC need the training data (`train`); the
/// neural controllers need only their models.
pub fn build(
    kind: ControllerKind,
    objective: ObjectiveKind,
    config: &ControlConfig,
    sources: &ControllerSources,
    train: Option<&TimeSeries>,
) -> Result<Box<dyn Controller>, ControlError> {
    let data = || {
        train.ok_or_else(|| ControlError::Setup(format!("{} needs the training data", kind.name())))
    };
    let t_ini = config.horizons.t_ini;
    let n = config.horizon(objective);
    // A model directory or an ensemble of them (`crate::nn::ensemble`); one network keeps
    // the single predictor, which does no averaging.
    let neural = |dir: &Path| -> Result<Box<dyn Controller>, ControlError> {
        let models = load_members(dir)
            .map_err(|e| ControlError::Setup(format!("model {}: {e}", dir.display())))?;
        for m in &models {
            m.meta
                .data
                .timeseries
                .require_sample_time(SAMPLE_TIME_S, "the controller")
                .map_err(|e| ControlError::Setup(format!("model {}: {e}", dir.display())))?;
        }
        Ok(if let [model] = models.as_slice() {
            let p = NeuralPredictor::new(model, t_ini, n, &config.neural)?;
            Box::new(SqpController::new(kind.name(), p, config, objective)?)
        } else {
            let p = EnsemblePredictor::new(&models, t_ini, n, &config.neural)?;
            Box::new(SqpController::new(kind.name(), p, config, objective)?)
        })
    };
    Ok(match kind {
        ControllerKind::Npv => neural(&sources.npv_model)?,
        ControllerKind::Neural => neural(&sources.neural_model)?,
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
            let outputs = run.meta.outputs.clone();
            let settings = SubspaceSettings::default();
            let p = MpcPredictor::new(&run.u, &run.y, outputs, t_ini, n, &settings)?;
            tracing::info!(
                order = p.identified().order,
                "MPC: identified LTI model (PO-MOESP)"
            );
            Box::new(SqpController::new(kind.name(), p, config, objective)?)
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::TimeSeriesMeta;

    #[test]
    fn data_of_another_sample_time_are_refused() {
        let dir = std::env::temp_dir().join(format!("appj-factory-{}", std::process::id()));
        let path = dir.join("one-second.json");
        let ts = TimeSeries {
            meta: TimeSeriesMeta {
                sample_time_s: 1.0,
                source: "a lab recording at 1 s".into(),
                generator: serde_json::Value::Null,
                outputs: Default::default(),
            },
            u: vec![[3.0, 3.0]; 10],
            y: vec![vec![35.0, 60.0]; 10],
            d: vec![4.0; 10],
            breaks: vec![],
        };
        ts.save(&path).unwrap();
        let err = training_data(&TrainingSource::Recorded(path.clone())).unwrap_err();
        assert!(
            err.to_string().contains("sample time of 0.5 s")
                && err.to_string().contains("every 1 s"),
            "{err}"
        );
        let mut ok = ts;
        ok.meta.sample_time_s = SAMPLE_TIME_S;
        ok.save(&path).unwrap();
        assert_eq!(
            training_data(&TrainingSource::Recorded(path))
                .unwrap()
                .len(),
            6
        );
        std::fs::remove_dir_all(dir).unwrap();
    }
}
