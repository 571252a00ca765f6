//! The MPC baseline's predictor on a recording: an LTI model of Ts identified by subspace
//! identification (PO-MOESP, [`crate::sysid`]) on the training part's longest unbroken run,
//! with the offset-free Kalman filter and the noise model MPC uses in the loop
//! (`crate::control::mpc`), for as many outputs as the series measures (Ts only here).

use super::{PredictBenchError, RecordingPredictor, SegmentRun, WARM_UP};
use crate::data::TimeSeries;
use crate::sysid::{
    identify, Identified, KalmanFilter, NoiseCovariances, PredictionMatrices, SubspaceSettings,
};
use nalgebra::{DMatrix, DVector};
use std::ops::Range;

/// An identified LTI model and its offset-free filter.
#[derive(Debug, Clone)]
pub struct LtiPredictor {
    identified: Identified,
    filter: KalmanFilter,
}

impl LtiPredictor {
    /// Identifies Ts from `[P, q]` on the longest run of `ts`.
    pub fn fit(ts: &TimeSeries) -> Result<Self, PredictBenchError> {
        let fail = |e: crate::sysid::SysIdError| PredictBenchError::Fit {
            model: "subspace-lti".into(),
            reason: e.to_string(),
        };
        let run = ts.longest_segment();
        let y = run.ts_c();
        let um = DMatrix::from_fn(run.len(), 2, |r, c| run.u[r][c]);
        let ym = DMatrix::from_fn(run.len(), 1, |r, _| y[r]);
        let identified = identify(&um, &ym, &SubspaceSettings::default()).map_err(fail)?;
        let order = identified.model.order();
        // MPC's noise model (crate::control::mpc): process noise on the states, the sensor's
        // measurement noise, a random-walk output disturbance for the plant–model mismatch.
        let noise = NoiseCovariances {
            process: DMatrix::identity(order, order) * 1e-2,
            measurement: DMatrix::identity(1, 1) * 0.04,
        };
        let disturbance = DMatrix::identity(1, 1) * 1e-1;
        let filter =
            KalmanFilter::offset_free(&identified.model, &noise, &disturbance).map_err(fail)?;
        Ok(Self { identified, filter })
    }

    /// The identified order.
    pub fn order(&self) -> usize {
        self.identified.order
    }
}

impl RecordingPredictor for LtiPredictor {
    fn name(&self) -> String {
        "subspace-lti".into()
    }

    fn run(&self, ts: &TimeSeries, seg: Range<usize>, horizon: usize) -> SegmentRun {
        let y = ts.ts_c();
        let first = seg.start + WARM_UP;
        let prediction =
            PredictionMatrices::new(self.filter.model(), horizon).expect("horizon ≥ 1");
        let mut filter = self.filter.clone();
        let mut ahead = Vec::new();
        let mut free = Vec::new();
        let mut u_stack = DVector::zeros(2 * horizon);
        for (k, &y_k) in y.iter().enumerate().take(seg.end).skip(seg.start) {
            if k >= first && k + horizon <= seg.end {
                for (i, u) in ts.u[k..k + horizon].iter().enumerate() {
                    u_stack[2 * i] = u[0];
                    u_stack[2 * i + 1] = u[1];
                }
                let p = prediction
                    .predict(filter.state(), &u_stack)
                    .expect("shapes fixed at construction");
                ahead.push(p.as_slice().to_vec());
            }
            if k == first {
                // The free run: from the state estimated over the warm-up, the inputs alone.
                let u = DMatrix::from_fn(seg.end - first, 2, |r, c| ts.u[first + r][c]);
                let sim = filter
                    .model()
                    .simulate(filter.state(), &u)
                    .expect("shapes fixed at construction");
                free = sim.column(0).iter().copied().collect();
            }
            // The inputs and Ts of a recording are finite (validated on reading).
            filter
                .update(&ts.u[k], &[y_k])
                .expect("finite values of the right length");
        }
        SegmentRun { ahead, free }
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::two_mode_series;
    use super::super::{score, split, ArxPredictor};
    use super::*;

    #[test]
    fn the_filter_corrects_what_the_linear_model_misses() {
        // Saturating, with a little sensor noise: no LTI model is exact; the filter keeps the
        // prediction close, and well ahead of the free run.
        let ts = two_mode_series(3000, 0.05);
        let (train, test) = split(&ts, 0.3);
        let lti = LtiPredictor::fit(&train).unwrap();
        assert!(lti.order() >= 1);
        let (rmse, bfr, _) = score(&lti, &test).unwrap();
        assert!(rmse["1"] < rmse["20"], "{rmse:?}");
        assert!(bfr > 25.0, "{bfr}");
        let arx = ArxPredictor::fit(&train).unwrap();
        let (arx_rmse, _, _) = score(&arx, &test).unwrap();
        assert!(
            arx_rmse["10"] < rmse["10"],
            "the exact ARX structure wins here"
        );
    }
}
