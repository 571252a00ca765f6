//! The baseline every model of a real jet must beat: a third-order ARX model of Ts with a
//! saturated power,
//!
//! ```text
//! Ts(j) = Σ_{i=1..3} a_i Ts(j−i) + Σ_{i=0..2} (b_i min(P(j−i), P_sat) + c_i q(j−i)) + e,
//! ```
//!
//! fitted by linear least squares on one-step errors, with P_sat chosen from a grid (and "no
//! saturation") by the smallest residual. `y(j)` is measured at the end of the interval over
//! which `u(j)` is held ([`TimeSeries`]'s convention), so the regression also learns a dead time.

use super::{PredictBenchError, RecordingPredictor, SegmentRun, WARM_UP};
use crate::data::TimeSeries;
use nalgebra::{DMatrix, DVector};
use std::ops::Range;

/// Output lags (and input lags, counting the current input).
const ORDER: usize = 3;
const PARAMS: usize = 3 * ORDER + 1;

/// The saturation levels tried, W; `f64::INFINITY` is none.
const SATURATION_GRID_W: [f64; 16] = [
    2.2,
    2.3,
    2.4,
    2.5,
    2.6,
    2.7,
    2.8,
    2.9,
    3.0,
    3.1,
    3.2,
    3.4,
    3.6,
    4.0,
    5.0,
    f64::INFINITY,
];

/// A fitted third-order ARX model with a saturated power.
#[derive(Debug, Clone, PartialEq)]
pub struct ArxPredictor {
    /// `[a_1..a_3, b_0..b_2, c_0..c_2, constant]`.
    theta: [f64; PARAMS],
    /// The power above which the setpoint no longer acts, W (infinite: none).
    pub saturation_w: f64,
}

impl ArxPredictor {
    /// Fits the model on every unbroken window of `ts`.
    pub fn fit(ts: &TimeSeries) -> Result<Self, PredictBenchError> {
        let y = ts.ts_c();
        let rows: Vec<usize> = ts
            .segments()
            .into_iter()
            .flat_map(|r| r.start + ORDER..r.end)
            .collect();
        if rows.len() < 4 * PARAMS {
            return Err(PredictBenchError::Fit {
                model: "arx3-sat".into(),
                reason: format!("{} usable samples, {} needed", rows.len(), 4 * PARAMS),
            });
        }
        let mut best: Option<(f64, Self)> = None;
        for &sat in &SATURATION_GRID_W {
            let phi = DMatrix::from_fn(rows.len(), PARAMS, |r, c| {
                regressor(&ts.u, &y, rows[r], sat)[c]
            });
            let target = DVector::from_iterator(rows.len(), rows.iter().map(|&j| y[j]));
            let Ok(theta) = phi.clone().svd(true, true).solve(&target, 1e-12) else {
                continue;
            };
            let sse = (&phi * &theta - &target).norm_squared();
            if best.as_ref().is_none_or(|(b, _)| sse < *b) {
                let mut t = [0.0; PARAMS];
                t.copy_from_slice(theta.as_slice());
                best = Some((
                    sse,
                    Self {
                        theta: t,
                        saturation_w: sat,
                    },
                ));
            }
        }
        best.map(|(_, m)| m).ok_or_else(|| PredictBenchError::Fit {
            model: "arx3-sat".into(),
            reason: "the least-squares problem has no solution".into(),
        })
    }

    fn predict_one(&self, u: &[[f64; 2]], y: &[f64], j: usize) -> f64 {
        let phi = regressor(u, y, j, self.saturation_w);
        phi.iter().zip(&self.theta).map(|(a, b)| a * b).sum()
    }
}

/// The regressor of sample j: the outputs before it from `y_past`, the inputs up to it.
fn regressor(u: &[[f64; 2]], y_past: &[f64], j: usize, sat: f64) -> [f64; PARAMS] {
    let mut phi = [0.0; PARAMS];
    for i in 0..ORDER {
        phi[i] = y_past[j - 1 - i];
        phi[ORDER + i] = u[j - i][0].min(sat);
        phi[2 * ORDER + i] = u[j - i][1];
    }
    phi[PARAMS - 1] = 1.0;
    phi
}

impl RecordingPredictor for ArxPredictor {
    fn name(&self) -> String {
        "arx3-sat".into()
    }

    fn run(&self, ts: &TimeSeries, seg: Range<usize>, horizon: usize) -> SegmentRun {
        let y = ts.ts_c();
        let first = seg.start + WARM_UP;
        // A scratch copy of the outputs: measured before the start, predicted after.
        let mut work = y.clone();
        let mut ahead = Vec::new();
        for k in first..=seg.end - horizon {
            work[k - ORDER..k].copy_from_slice(&y[k - ORDER..k]);
            for j in k..k + horizon {
                work[j] = self.predict_one(&ts.u, &work, j);
            }
            ahead.push(work[k..k + horizon].to_vec());
        }
        let mut work = y.clone();
        for j in first..seg.end {
            work[j] = self.predict_one(&ts.u, &work, j);
        }
        SegmentRun {
            ahead,
            free: work[first..seg.end].to_vec(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::two_mode_series;
    use super::super::{score, split};
    use super::*;

    #[test]
    fn finds_the_saturation_and_predicts_a_known_jet() {
        let ts = two_mode_series(3000, 0.0);
        let (train, test) = split(&ts, 0.3);
        let arx = ArxPredictor::fit(&train).unwrap();
        assert!(
            (arx.saturation_w - 2.8).abs() < 0.05,
            "{}",
            arx.saturation_w
        );
        // The jet is second order: a third-order ARX is exact on noise-free data.
        let (rmse, bfr, _) = score(&arx, &test).unwrap();
        assert!(rmse["10"] < 1e-6, "{rmse:?}");
        assert!(bfr > 99.99, "{bfr}");
    }

    #[test]
    fn too_short_a_series_is_refused() {
        let ts = two_mode_series(20, 0.0);
        assert!(ArxPredictor::fit(&ts)
            .unwrap_err()
            .to_string()
            .contains("needed"));
    }
}
