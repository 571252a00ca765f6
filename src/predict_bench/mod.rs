//! Every predictor class scored on recordings of a jet, side by side (`appj predict-bench`).
//!
//! Each class is fitted on the first part of a file (70 % by default) and scored on its held-out
//! rest and on the same held-out part of every other file: the root-mean-square error of Ts at
//! 1, 5, 10 and 20 steps ahead, each prediction made with the measurements before its start and
//! the inputs that were applied after it (as a controller predicts), with the correction the
//! predictor uses in the loop; and the free-run best fit rate, from the inputs alone.
//!
//! Every predictor is scored on the same samples: in every unbroken segment of the part, the
//! predictions start after [`WARM_UP`] samples (a filter's or a model state's settling, the
//! past window of a regression) and only where all 20 steps lie inside the segment.
//!
//! Ts is the only output scored: the lab's jets measure nothing else, and nothing here needs
//! another output.

mod arx;
mod lti;
#[cfg(feature = "train")]
mod neural;
mod plant;

pub use arx::ArxPredictor;
pub use lti::LtiPredictor;
#[cfg(feature = "train")]
pub use neural::{NetworkRecipe, NeuralRecordingPredictor};
pub use plant::{CalibratedPlantPredictor, Correction};

use crate::data::TimeSeries;
use crate::nn::metrics::fit_rate_percent;
use crate::plant::FilterNoise;
use serde::Serialize;
use std::collections::BTreeMap;
use std::ops::Range;

/// The horizons scored, samples ahead.
pub const HORIZONS: [usize; 4] = [1, 5, 10, 20];

/// Samples at the start of every segment that a predictor may use to settle before it is
/// scored.
pub const WARM_UP: usize = 20;

/// What a predictor did along one segment of a series.
#[derive(Debug, Clone, PartialEq)]
pub struct SegmentRun {
    /// For each start k from `seg.start + WARM_UP` to `seg.end − horizon`, the predictions of
    /// Ts(k), …, Ts(k + horizon − 1), °C.
    pub ahead: Vec<Vec<f64>>,
    /// The free run's Ts from `seg.start + WARM_UP` to `seg.end`, °C.
    pub free: Vec<f64>,
}

/// A fitted predictor of Ts from a recording's inputs.
pub trait RecordingPredictor {
    /// The class's name in tables (`arx3-sat`, `subspace-lti`, …).
    fn name(&self) -> String;

    /// Runs along the samples `seg` of `ts` (unbroken, longer than `WARM_UP + horizon`).
    fn run(&self, ts: &TimeSeries, seg: Range<usize>, horizon: usize) -> SegmentRun;
}

/// Why a predictor class could not be fitted or scored.
#[derive(Debug, thiserror::Error)]
pub enum PredictBenchError {
    /// The fit failed (too little data, a singular regression, an identification error).
    #[error("{model}: {reason}")]
    Fit {
        /// The predictor class.
        model: String,
        /// Why.
        reason: String,
    },
    /// The recordings cannot be compared (sample times differ, a part too short).
    #[error("{0}")]
    Data(String),
}

/// One row of the table: a predictor fitted on one file, scored on one part of one file.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Score {
    /// The predictor class.
    pub model: String,
    /// The file it was fitted on (its first part).
    pub train_file: String,
    /// The file it was scored on.
    pub test_file: String,
    /// `held_out` (the rest of the training file) or `other_file` (the same part of another).
    pub split: &'static str,
    /// RMSE of Ts at each horizon of [`HORIZONS`], °C, keyed by the horizon.
    pub rmse_c: BTreeMap<String, f64>,
    /// Free-run best fit rate `100 (1 − ‖y − ŷ‖ / ‖y − ȳ‖)`, %.
    pub free_run_bfr_percent: f64,
    /// Samples scored at the longest horizon.
    pub samples: usize,
}

/// The segments of `ts` long enough to score.
fn scored_segments(ts: &TimeSeries) -> Vec<Range<usize>> {
    let longest = *HORIZONS.iter().max().expect("non-empty");
    ts.segments()
        .into_iter()
        .filter(|r| r.len() > WARM_UP + longest)
        .collect()
}

/// Scores `predictor` on `part`.
pub fn score(
    predictor: &dyn RecordingPredictor,
    part: &TimeSeries,
) -> Result<(BTreeMap<String, f64>, f64, usize), PredictBenchError> {
    let horizon = *HORIZONS.iter().max().expect("non-empty");
    let segments = scored_segments(part);
    if segments.is_empty() {
        return Err(PredictBenchError::Data(format!(
            "{}: no unbroken segment longer than {} samples to score",
            part.meta.source,
            WARM_UP + horizon
        )));
    }
    let ts = part.ts_c();
    let mut sq = [0.0; HORIZONS.len()];
    let mut count = 0usize;
    let (mut measured, mut free) = (Vec::new(), Vec::new());
    for seg in segments {
        let run = predictor.run(part, seg.clone(), horizon);
        let first = seg.start + WARM_UP;
        for (i, pred) in run.ahead.iter().enumerate() {
            let k = first + i;
            for (j, &h) in HORIZONS.iter().enumerate() {
                sq[j] += (ts[k + h - 1] - pred[h - 1]).powi(2);
            }
            count += 1;
        }
        measured.extend_from_slice(&ts[first..seg.end]);
        free.extend_from_slice(&run.free);
    }
    let rmse = HORIZONS
        .iter()
        .zip(sq)
        .map(|(h, s)| (h.to_string(), (s / count as f64).sqrt()))
        .collect();
    Ok((rmse, fit_rate_percent(&measured, &free), count))
}

/// A predictor class: its name and how it is fitted on a training part.
pub struct PredictorClass {
    /// The name in tables.
    pub name: &'static str,
    /// Fits the class on a training part.
    pub fit: fn(&TimeSeries) -> Result<Box<dyn RecordingPredictor>, PredictBenchError>,
}

/// The classes this module knows, in the order of the table: the fast ones by default
/// ([`DEFAULT_CLASSES`]); the calibrated plant and the networks take seconds to minutes per
/// file.
pub fn all_classes() -> Vec<PredictorClass> {
    let mut out = vec![
        PredictorClass {
            name: "arx3-sat",
            fit: |ts| Ok(Box::new(ArxPredictor::fit(ts)?)),
        },
        PredictorClass {
            name: "subspace-lti",
            fit: |ts| Ok(Box::new(LtiPredictor::fit(ts)?)),
        },
        PredictorClass {
            name: "calibrated-plant",
            fit: |ts| {
                Ok(Box::new(CalibratedPlantPredictor::fit(
                    ts,
                    Correction::Bias,
                )?))
            },
        },
        PredictorClass {
            name: "calibrated-plant-ekf",
            fit: |ts| {
                let filter = Correction::Filter(FilterNoise::default());
                Ok(Box::new(CalibratedPlantPredictor::fit(ts, filter)?))
            },
        },
    ];
    out.extend(neural_classes());
    out
}

/// The classes `appj predict-bench` runs unless told otherwise.
pub const DEFAULT_CLASSES: [&str; 2] = ["arx3-sat", "subspace-lti"];

/// The classes named in `names` (`all` for every one), in the table's order; an unknown name
/// is refused with the list of known ones.
pub fn classes(names: &[String]) -> Result<Vec<PredictorClass>, PredictBenchError> {
    let all = all_classes();
    if names.iter().any(|n| n == "all") {
        return Ok(all);
    }
    if let Some(bad) = names
        .iter()
        .find(|n| !all.iter().any(|c| c.name == n.as_str()))
    {
        let known: Vec<&str> = all.iter().map(|c| c.name).collect();
        return Err(PredictBenchError::Data(format!(
            "no predictor class {bad}; known: {}, all",
            known.join(", ")
        )));
    }
    Ok(all
        .into_iter()
        .filter(|c| names.iter().any(|n| n == c.name))
        .collect())
}

#[cfg(feature = "train")]
fn neural_classes() -> Vec<PredictorClass> {
    fn fit(
        ts: &TimeSeries,
        recipe: NetworkRecipe,
    ) -> Result<Box<dyn RecordingPredictor>, PredictBenchError> {
        let s = crate::train::TrainSettings::default();
        Ok(Box::new(NeuralRecordingPredictor::fit(ts, recipe, &s)?))
    }
    vec![
        PredictorClass {
            name: NetworkRecipe::HYPERDNN_C3.name,
            fit: |ts| fit(ts, NetworkRecipe::HYPERDNN_C3),
        },
        PredictorClass {
            name: NetworkRecipe::DNN_C3.name,
            fit: |ts| fit(ts, NetworkRecipe::DNN_C3),
        },
        PredictorClass {
            name: NetworkRecipe::HYPERDNN_C1_SKIP.name,
            fit: |ts| fit(ts, NetworkRecipe::HYPERDNN_C1_SKIP),
        },
        PredictorClass {
            name: NetworkRecipe::DNN_C1_SKIP.name,
            fit: |ts| fit(ts, NetworkRecipe::DNN_C1_SKIP),
        },
    ]
}

/// Without the training stack, no network can be trained here.
#[cfg(not(feature = "train"))]
fn neural_classes() -> Vec<PredictorClass> {
    Vec::new()
}

/// The first `1 − held_out` of `ts` and the rest.
pub fn split(ts: &TimeSeries, held_out: f64) -> (TimeSeries, TimeSeries) {
    let cut = ((1.0 - held_out) * ts.len() as f64).round() as usize;
    (ts.slice(0, cut), ts.slice(cut, ts.len()))
}

/// Fits every class in `classes` on the first part of each file and scores it on the held-out
/// part of every file. `files` are (name, series) pairs of one sample time.
pub fn run(
    files: &[(String, TimeSeries)],
    classes: &[PredictorClass],
    held_out: f64,
) -> Result<Vec<Score>, PredictBenchError> {
    if !(held_out > 0.0 && held_out < 1.0) {
        return Err(PredictBenchError::Data(format!(
            "the held-out fraction {held_out} must lie in (0, 1)"
        )));
    }
    if let Some((first, rest)) = files.split_first() {
        for (name, ts) in rest {
            if (ts.meta.sample_time_s - first.1.meta.sample_time_s).abs() > 1e-9 {
                return Err(PredictBenchError::Data(format!(
                    "{name} is sampled every {} s but {} every {} s: resample them to one \
                     period (--resample S)",
                    ts.meta.sample_time_s, first.0, first.1.meta.sample_time_s
                )));
            }
        }
    }
    let parts: Vec<(TimeSeries, TimeSeries)> =
        files.iter().map(|(_, ts)| split(ts, held_out)).collect();
    let mut out = Vec::new();
    for (i, (train_name, _)) in files.iter().enumerate() {
        for class in classes {
            let predictor = (class.fit)(&parts[i].0)?;
            for (j, (test_name, _)) in files.iter().enumerate() {
                let (rmse_c, bfr, samples) = score(predictor.as_ref(), &parts[j].1)?;
                out.push(Score {
                    model: class.name.to_owned(),
                    train_file: train_name.clone(),
                    test_file: test_name.clone(),
                    split: if i == j { "held_out" } else { "other_file" },
                    rmse_c,
                    free_run_bfr_percent: bfr,
                    samples,
                });
            }
        }
    }
    Ok(out)
}

/// The scores as a markdown table.
pub fn markdown(scores: &[Score]) -> String {
    let mut s = String::from(
        "| model | fitted on | scored on | split | RMSE 1 °C | RMSE 5 °C | RMSE 10 °C | RMSE 20 °C | free-run BFR % |\n\
         |---|---|---|---|---|---|---|---|---|\n",
    );
    for r in scores {
        let h = |k: &str| r.rmse_c.get(k).copied().unwrap_or(f64::NAN);
        s.push_str(&format!(
            "| {} | {} | {} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.1} |\n",
            r.model,
            r.train_file,
            r.test_file,
            r.split,
            h("1"),
            h("5"),
            h("10"),
            h("20"),
            r.free_run_bfr_percent
        ));
    }
    s
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::data::TimeSeriesMeta;
    use crate::signals::OutputSet;

    /// A Ts-only series of a known two-mode linear jet with a saturating power: fast mode
    /// 0.8 / slow mode 0.98 per sample, steps of P and q held 40 samples.
    pub(crate) fn two_mode_series(n: usize, noise: f64) -> TimeSeries {
        let (mut fast, mut slow) = (0.0, 0.0);
        let mut u = Vec::with_capacity(n);
        let mut y = Vec::with_capacity(n);
        let mut state = 12345u64;
        let mut rand = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        let (mut p, mut q) = (2.0, 3.0);
        for k in 0..n {
            if k % 40 == 0 {
                p = 2.0 + 2.0 * (rand() + 0.5);
                q = 3.0 + 2.0 * (rand() + 0.5);
            }
            let drive = 3.0 * p.min(2.8) - 0.8 * q;
            fast = 0.8 * fast + 0.2 * 0.5 * drive;
            slow = 0.98 * slow + 0.02 * 0.5 * drive;
            u.push([p, q]);
            y.push(vec![30.0 + fast + slow + noise * rand()]);
        }
        TimeSeries {
            meta: TimeSeriesMeta {
                sample_time_s: 0.5,
                source: "two-mode test jet".into(),
                generator: serde_json::Value::Null,
                outputs: OutputSet::ts_only(),
            },
            u,
            y,
            d: vec![4.0; n],
            breaks: vec![],
        }
    }

    /// A predictor that knows the future: scores 0 everywhere.
    struct Oracle;
    impl RecordingPredictor for Oracle {
        fn name(&self) -> String {
            "oracle".into()
        }
        fn run(&self, ts: &TimeSeries, seg: Range<usize>, horizon: usize) -> SegmentRun {
            let y = ts.ts_c();
            let first = seg.start + WARM_UP;
            SegmentRun {
                ahead: (first..=seg.end - horizon)
                    .map(|k| y[k..k + horizon].to_vec())
                    .collect(),
                free: y[first..seg.end].to_vec(),
            }
        }
    }

    #[test]
    fn the_scores_of_a_perfect_and_of_a_constant_predictor() {
        let ts = two_mode_series(400, 0.0);
        let (rmse, bfr, n) = score(&Oracle, &ts).unwrap();
        assert_eq!(n, 400 - WARM_UP - 20 + 1);
        assert!(rmse.values().all(|&e| e == 0.0) && bfr == 100.0);
        let y = ts.ts_c();
        let mean = y.iter().sum::<f64>() / y.len() as f64;
        assert!(fit_rate_percent(&y, &vec![mean; y.len()]).abs() < 1e-12);
    }

    #[test]
    fn files_of_different_sample_times_are_not_compared() {
        let a = two_mode_series(400, 0.0);
        let mut b = a.clone();
        b.meta.sample_time_s = 1.0;
        let err = run(
            &[("a".into(), a), ("b".into(), b)],
            &classes(&["arx3-sat".into()]).unwrap(),
            0.3,
        )
        .unwrap_err();
        assert!(err.to_string().contains("resample"), "{err}");
    }
}
