//! The HyperDNN (and the plain DNN of Neural DeePC) trained from scratch on a recording's
//! training part, with the outputs it measures (Ts only for the lab's jets), and predicting as
//! the neural controllers do: from the last T_ini samples and the coming inputs, with the
//! loop's offset-free correction (`[disturbance]` of `configs/control.toml`: an output bias
//! filtered from each one-step error with gain 0.075). Predictions beyond the network's
//! horizon N chain blocks of N, the predicted outputs becoming the next block's past.
//!
//! The shipped models cannot be refitted on such a recording: their inputs hold Tg, which these
//! jets do not measure, and nothing may invent it.

use super::{PredictBenchError, RecordingPredictor, SegmentRun, WARM_UP};
use crate::data::{Split, TimeSeries};
use crate::nn::{Model, Preset};
use crate::pipeline::{train_model, TrainRequest};
use crate::train::TrainSettings;
use std::ops::Range;
use std::sync::atomic::AtomicBool;

/// The gain of the loop's output-disturbance filter (`configs/control.toml`, `[disturbance]`).
pub const DISTURBANCE_GAIN: f64 = 0.075;

/// Which network a neural class trains: its size, whether it is the HyperDNN (or the plain
/// DNN of Neural DeePC), and whether its output layer has the linear path beside the features
/// (`appj train --linear-skip`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NetworkRecipe {
    /// The class's name in tables.
    pub name: &'static str,
    /// The network size.
    pub preset: Preset,
    /// The HyperDNN (true) or the plain DNN.
    pub hyper: bool,
    /// The output layer's linear path from the input window.
    pub linear_skip: bool,
}

impl NetworkRecipe {
    /// The paper's C3 HyperDNN.
    pub const HYPERDNN_C3: Self = Self {
        name: "hyperdnn-c3",
        preset: Preset::C3,
        hyper: true,
        linear_skip: false,
    };
    /// The paper's C3 plain DNN.
    pub const DNN_C3: Self = Self {
        name: "dnn-c3",
        preset: Preset::C3,
        hyper: false,
        linear_skip: false,
    };
    /// The C1 HyperDNN with the linear path, what the lab's jets are controlled with
    /// (docs/real-jet.md).
    pub const HYPERDNN_C1_SKIP: Self = Self {
        name: "hyperdnn-c1-skip",
        preset: Preset::C1,
        hyper: true,
        linear_skip: true,
    };
    /// The C1 plain DNN with the linear path.
    pub const DNN_C1_SKIP: Self = Self {
        name: "dnn-c1-skip",
        preset: Preset::C1,
        hyper: false,
        linear_skip: true,
    };
}

/// A network trained on a recording.
pub struct NeuralRecordingPredictor {
    name: &'static str,
    model: Model,
}

impl NeuralRecordingPredictor {
    /// Trains the network of `recipe` on `ts` with the project's training settings; its own
    /// validation part (the last 20 % of `ts`, 5 % kept as the test part its metrics need)
    /// stops training early.
    pub fn fit(
        ts: &TimeSeries,
        recipe: NetworkRecipe,
        settings: &TrainSettings,
    ) -> Result<Self, PredictBenchError> {
        let name = recipe.name;
        let mut arch = recipe.preset.architecture(Default::default(), recipe.hyper);
        arch.linear_skip = recipe.linear_skip;
        let req = TrainRequest {
            arch,
            settings: settings.clone(),
            split: Split {
                train: 0.75,
                val: 0.2,
            },
            init_from: None,
        };
        let (model, _) =
            train_model(ts, &req, &AtomicBool::new(false), &mut |_| {}).map_err(|e| {
                PredictBenchError::Fit {
                    model: name.into(),
                    reason: e.to_string(),
                }
            })?;
        Ok(Self { name, model })
    }
}

impl RecordingPredictor for NeuralRecordingPredictor {
    fn name(&self) -> String {
        self.name.into()
    }

    fn run(&self, ts: &TimeSeries, seg: Range<usize>, horizon: usize) -> SegmentRun {
        let mut net = self.model.network();
        let dims = net.architecture().dims();
        let (t_ini, n, ny) = (dims.t_ini, dims.n, dims.ny);
        let first = seg.start + WARM_UP;
        let mut u_nn = vec![0.0; dims.input_dim()];
        let mut p_buf = vec![0.0; t_ini];
        let mut out = vec![0.0; dims.output_dim()];
        // Outputs, measured or predicted, by sample: the chained blocks read their past here.
        let mut y: Vec<Vec<f64>> = ts.y.clone();
        let mut predict_from = |net: &mut crate::nn::Network,
                                y: &mut Vec<Vec<f64>>,
                                k: usize,
                                steps: usize|
         -> Vec<f64> {
            let mut ts_pred = Vec::with_capacity(steps);
            let mut start = k;
            while ts_pred.len() < steps {
                let u_ini: Vec<f64> = ts.u[start - t_ini..start]
                    .iter()
                    .flatten()
                    .copied()
                    .collect();
                let y_ini: Vec<f64> = y[start - t_ini..start].iter().flatten().copied().collect();
                // The inputs after the segment's end are never scored; hold the last one.
                let u_f: Vec<f64> = (0..n)
                    .flat_map(|i| ts.u[(start + i).min(seg.end - 1)])
                    .collect();
                let d: Vec<f64> = (0..t_ini)
                    .map(|i| ts.d[(start + 1 - t_ini + i).min(seg.end - 1)])
                    .collect();
                net.set_context_physical(&d, &mut p_buf);
                net.scalers()
                    .scale_u_nn_into(&u_ini, &y_ini, &u_f, &mut u_nn);
                net.evaluate(&u_nn);
                net.y_hat_physical_into(&mut out);
                for i in 0..n {
                    if start + i < y.len() {
                        y[start + i].copy_from_slice(&out[ny * i..ny * (i + 1)]);
                    }
                    ts_pred.push(out[ny * i]);
                }
                start += n;
            }
            ts_pred.truncate(steps);
            ts_pred
        };
        let measured = ts.ts_c();
        let mut ahead = Vec::new();
        let mut bias = 0.0;
        let mut expected: Option<f64> = None;
        for k in seg.start + t_ini..=seg.end - horizon {
            if let Some(e) = expected {
                bias += DISTURBANCE_GAIN * (measured[k - 1] - e - bias);
            }
            let raw = predict_from(&mut net, &mut y, k, horizon);
            // Restore the measurements the chained blocks overwrote.
            let touched = k..(k + horizon + n).min(seg.end);
            y[touched.clone()].clone_from_slice(&ts.y[touched]);
            expected = Some(raw[0]);
            if k >= first {
                ahead.push(raw.iter().map(|v| v + bias).collect());
            }
        }
        let free = predict_from(&mut net, &mut y, first, seg.end - first);
        SegmentRun { ahead, free }
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::two_mode_series;
    use super::super::{score, split};
    use super::*;

    /// The C3 HyperDNN and the C1 DNN with the linear path, each as its recipe says.
    #[test]
    fn a_ts_only_network_learns_a_known_jet() {
        let ts = two_mode_series(1600, 0.02);
        let (train, test) = split(&ts, 0.3);
        let settings = TrainSettings {
            epochs: 40,
            ..TrainSettings::default()
        };
        for recipe in [NetworkRecipe::HYPERDNN_C3, NetworkRecipe::DNN_C1_SKIP] {
            let nn = NeuralRecordingPredictor::fit(&train, recipe, &settings).unwrap();
            let arch = &nn.model.meta.architecture;
            assert_eq!(arch.outputs.len(), 1);
            assert_eq!(arch.linear_skip, recipe.linear_skip);
            assert_eq!(arch.hyper_hidden.is_some(), recipe.hyper);
            assert_eq!(nn.name(), recipe.name);
            let (rmse, bfr, n) = score(&nn, &test).unwrap();
            assert_eq!(n, test.len() - WARM_UP - 20 + 1);
            // Ts spans about 8 °C here; a network that learned nothing would be off by degrees.
            assert!(
                rmse["1"] < 0.5 && rmse["10"] < 1.5,
                "{}: {rmse:?}",
                recipe.name
            );
            assert!(bfr > 0.0, "{}: {bfr}", recipe.name);
        }
    }
}
