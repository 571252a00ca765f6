//! Prediction quality and neural-space conditioning of a model (paper, Section IV.B).
//!
//! - `test_mse`: mean over the test split of the squared error of `ŷ = θ_o^LS [φ; 1]`, in
//!   physical units (°C²), averaged over both outputs and all `N` horizon steps;
//!   `test_mse_scaled` is the same in scaled units (the training loss's units).
//! - BFR per output channel `c ∈ {Ts, Tg}` (Ts alone for a model of a jet without Tg): over
//!   all test columns and horizon steps, in °C, `BFR_c = max(1 − ‖y_c − ŷ_c‖ / ‖y_c − ȳ_c‖, 0)
//!   · 100 %` with `ȳ_c` the mean of the true values; `test_bfr_percent` is the mean over the
//!   channels.
//! - `val_mse`, `val_bfr_percent`: the same on the validation split, for choosing settings
//!   (λ_κ, epochs) without looking at the test split.
//! - `kappa = ς_max/ς_min` and `sigma_min` of `col(Φ_HL, 1ᵀ)` on the training Hankel, singular
//!   values divided by `√K` (so they do not scale with the data length; κ is unaffected).

use crate::data::{Dataset, HankelData};
use crate::nn::{lifted, Model};
use serde::{Deserialize, Serialize};

/// The metrics of `appj evaluate` and of the network study.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// Test MSE, °C² (both outputs, all horizon steps).
    pub test_mse: f64,
    /// Test MSE in scaled units.
    pub test_mse_scaled: f64,
    /// Mean of the per-channel BFRs, %.
    pub test_bfr_percent: f64,
    /// BFR of Ts, %.
    pub test_bfr_ts_percent: f64,
    /// BFR of Tg, %, for a model that predicts it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub test_bfr_tg_percent: Option<f64>,
    /// Validation MSE, °C²: what settings are chosen by, so that the test split stays unseen.
    pub val_mse: f64,
    /// Mean of the per-channel BFRs on the validation split, %.
    pub val_bfr_percent: f64,
    /// Condition number of `col(Φ_HL, 1ᵀ)` on the training Hankel.
    pub kappa: f64,
    /// Smallest singular value of `col(Φ_HL, 1ᵀ)` / √K on the training Hankel.
    pub sigma_min: f64,
    /// Largest singular value of `col(Φ_HL, 1ᵀ)` / √K on the training Hankel.
    pub sigma_max: f64,
    /// Number of training columns K.
    pub train_columns: usize,
    /// Number of test columns.
    pub test_columns: usize,
}

/// Best fit rate of `pred` against `truth`, % (0 for a prediction no better than the mean of
/// `truth`, or for a constant `truth`): the metrics of the paper, which clip it at 0.
pub fn bfr_percent(truth: &[f64], pred: &[f64]) -> f64 {
    fit_rate_percent(truth, pred).max(0.0)
}

/// `100 (1 − ‖truth − pred‖ / ‖truth − mean(truth)‖)`, %, not clipped: a free run worse than
/// the mean is negative, and by how much is worth reporting (0 for a constant `truth`).
pub fn fit_rate_percent(truth: &[f64], pred: &[f64]) -> f64 {
    let mean = truth.iter().sum::<f64>() / truth.len().max(1) as f64;
    let err: f64 = truth.iter().zip(pred).map(|(y, p)| (y - p).powi(2)).sum();
    let var: f64 = truth.iter().map(|y| (y - mean).powi(2)).sum();
    if var == 0.0 {
        return 0.0;
    }
    (1.0 - (err / var).sqrt()) * 100.0
}

/// Prediction metrics on `data` (scaled) with `model`'s `θ_o^LS`: `(mse °C², mse scaled,
/// BFR % of each output in stacking order)`.
pub fn prediction_metrics(model: &Model, data: &HankelData) -> (f64, f64, Vec<f64>) {
    let mut pred = model.network();
    let (_, y_hat) = pred.predict_batch(data);
    let scalers = model.meta.scalers;
    let mse_scaled = (&y_hat - &data.y_f).map(|e| e * e).mean();
    let mut truth = data.y_f.clone();
    let mut est = y_hat;
    for j in 0..truth.ncols() {
        scalers.unscale_outputs_in_place(truth.column_mut(j).as_mut_slice());
        scalers.unscale_outputs_in_place(est.column_mut(j).as_mut_slice());
    }
    let mse = (&est - &truth).map(|e| e * e).mean();
    let ny = scalers.ny();
    let mut bfr = vec![0.0; ny];
    for (c, b) in bfr.iter_mut().enumerate() {
        let pick = |m: &nalgebra::DMatrix<f64>| -> Vec<f64> {
            m.row_iter()
                .enumerate()
                .filter(|(r, _)| r % ny == c)
                .flat_map(|(_, row)| row.iter().copied().collect::<Vec<_>>())
                .collect()
        };
        *b = bfr_percent(&pick(&truth), &pick(&est));
    }
    (mse, mse_scaled, bfr)
}

fn mean(xs: &[f64]) -> f64 {
    xs.iter().sum::<f64>() / xs.len() as f64
}

/// All metrics of `model` on `dataset` (computed afresh).
pub fn evaluate(model: &Model, dataset: &Dataset) -> Metrics {
    let mut pred = model.network();
    let (phi, _) = pred.predict_batch(&dataset.train);
    // κ is the network's own (what training regularises), without a linear skip's rows.
    let n_l = model.meta.architecture.n_l();
    let sv = lifted::normalized_singular_values(&phi.rows(0, n_l).into_owned());
    let (smax, smin) = (sv[0], sv[sv.len() - 1]);
    let (mse, mse_scaled, bfr) = prediction_metrics(model, &dataset.test);
    let (val_mse, _, val_bfr) = prediction_metrics(model, &dataset.val);
    Metrics {
        test_mse: mse,
        test_mse_scaled: mse_scaled,
        test_bfr_percent: mean(&bfr),
        test_bfr_ts_percent: bfr[0],
        test_bfr_tg_percent: bfr.get(1).copied(),
        val_mse,
        val_bfr_percent: mean(&val_bfr),
        kappa: smax / smin,
        sigma_min: smin,
        sigma_max: smax,
        train_columns: dataset.train.len(),
        test_columns: dataset.test.len(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bfr_is_100_for_a_perfect_fit_and_0_for_the_mean() {
        let y = [1.0, 2.0, 4.0, 3.0];
        assert_eq!(bfr_percent(&y, &y), 100.0);
        assert_eq!(bfr_percent(&y, &[2.5; 4]), 0.0);
        let b = bfr_percent(&y, &[1.1, 2.0, 3.9, 3.0]);
        assert!(b > 90.0 && b < 100.0);
    }
}
