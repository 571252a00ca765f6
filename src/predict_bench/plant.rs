//! The calibrated plant (`appj calibrate`) as a predictor, in two classes that differ in how a
//! prediction uses the measurements:
//! - `calibrated-plant`: the variant fitted to the training part by its free-run error
//!   simulates each segment from the first measured Ts on the recorded inputs; a prediction
//!   made at sample k is that simulation corrected by the error it had at the last measurement
//!   (an output bias, the offset-free correction of a model without a filter of its own);
//! - `calibrated-plant-ekf`: the same variant, its state (slow modes included) and a Ts bias
//!   estimated by an extended Kalman filter ([`PlantFilter`]); a prediction made at sample k
//!   runs the plant on from the estimate after the measurement at k − 1.
//!
//! The free run is the simulation from the inputs alone in both.

use super::{PredictBenchError, RecordingPredictor, SegmentRun, WARM_UP};
use crate::calibrate::{calibrate, simulate, CalibrationSettings};
use crate::data::TimeSeries;
use crate::plant::{FilterNoise, Inputs, Plant, PlantFilter, PlantModel};
use std::ops::Range;

/// How the calibrated plant's predictions use the measurements.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Correction {
    /// The free run plus its error at the last measurement.
    Bias,
    /// The plant run on from an extended Kalman filter's estimate of its state.
    Filter(FilterNoise),
}

/// A plant variant calibrated to a recording.
#[derive(Debug, Clone)]
pub struct CalibratedPlantPredictor {
    model: PlantModel,
    correction: Correction,
}

impl CalibratedPlantPredictor {
    /// Calibrates a variant on `ts` (all of it but the last 10 %, which `appj calibrate` holds
    /// out of every fit), its predictions corrected by `correction`.
    pub fn fit(ts: &TimeSeries, correction: Correction) -> Result<Self, PredictBenchError> {
        let settings = CalibrationSettings {
            held_out: 0.1,
            ..CalibrationSettings::default()
        };
        let cal = calibrate(ts, &settings).map_err(|e| PredictBenchError::Fit {
            model: "calibrated-plant".into(),
            reason: e.to_string(),
        })?;
        Ok(Self {
            model: cal.model,
            correction,
        })
    }

    /// The predictions of Ts(k), …, Ts(k + horizon − 1) for each k from `first` to
    /// `seg.end − horizon`, each from a filter's estimate after the measurement at k − 1.
    /// Where the plant refuses the recorded input (the jet off) the filter starts again at
    /// the next sample it accepts, from that sample's measured Ts, and a prediction it cannot
    /// make holds the last measurement.
    fn filtered(
        &self,
        ts: &TimeSeries,
        seg: &Range<usize>,
        first: usize,
        horizon: usize,
        noise: FilterNoise,
    ) -> Vec<Vec<f64>> {
        let y = ts.ts_c();
        let dt = ts.meta.sample_time_s;
        let input = |k: usize| Inputs {
            power_w: ts.u[k][0],
            flow_slm: ts.u[k][1],
        };
        let start = |k: usize| {
            Plant::resting_at(&self.model, input(k), ts.d[k], y[k])
                .ok()
                .map(|p| PlantFilter::new(p, noise))
        };
        let mut filter = start(seg.start);
        let mut ahead = Vec::new();
        for k in seg.start + 1..seg.end {
            if (first..=seg.end - horizon).contains(&k) {
                let forecast = filter.as_ref().and_then(|f| {
                    f.forecast((k..k + horizon).map(|j| (input(j), ts.d[j])), dt)
                        .ok()
                });
                ahead.push(forecast.unwrap_or_else(|| vec![y[k - 1]; horizon]));
            }
            filter = match filter {
                Some(mut f) => match f.predict(input(k), ts.d[k], dt) {
                    Ok(()) => {
                        f.update(y[k]);
                        Some(f)
                    }
                    Err(_) => start(k),
                },
                None => start(k),
            };
        }
        ahead
    }
}

impl RecordingPredictor for CalibratedPlantPredictor {
    fn name(&self) -> String {
        match self.correction {
            Correction::Bias => "calibrated-plant".into(),
            Correction::Filter(_) => "calibrated-plant-ekf".into(),
        }
    }

    fn run(&self, ts: &TimeSeries, seg: Range<usize>, horizon: usize) -> SegmentRun {
        let y = ts.ts_c();
        let first = seg.start + WARM_UP;
        // Samples the plant cannot simulate (the jet off) hold the last simulated value, or the
        // measurement before any.
        let sim = simulate(&self.model, ts, seg.clone()).map_or_else(
            |_| y[seg.clone()].to_vec(),
            |s| s.ts_c[seg.clone()].to_vec(),
        );
        let mut filled = Vec::with_capacity(sim.len());
        for (i, &v) in sim.iter().enumerate() {
            let last = filled.last().copied().unwrap_or(y[seg.start + i]);
            filled.push(if v.is_finite() { v } else { last });
        }
        let at = |k: usize| filled[k - seg.start];
        let ahead = match self.correction {
            Correction::Bias => (first..=seg.end - horizon)
                .map(|k| {
                    let bias = y[k - 1] - at(k - 1);
                    (k..k + horizon).map(|j| at(j) + bias).collect()
                })
                .collect(),
            Correction::Filter(noise) => self.filtered(ts, &seg, first, horizon, noise),
        };
        SegmentRun {
            ahead,
            free: (first..seg.end).map(at).collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::{score, split};
    use super::*;
    use crate::calibrate::tests::{recording, synthetic};

    #[test]
    fn the_plant_a_recording_came_from_predicts_it() {
        // Short, so that the test stays fast: the fit is close, not exact (the calibration's
        // own test recovers the constants from a longer recording).
        let ts = recording(&synthetic(), 1600, 3);
        let (train, test) = split(&ts, 0.3);
        for correction in [Correction::Bias, Correction::Filter(FilterNoise::default())] {
            let plant = CalibratedPlantPredictor::fit(&train, correction).unwrap();
            let (rmse, bfr, _) = score(&plant, &test).unwrap();
            // Ts spans degrees here; a misaligned sample or a wrong correction costs that much.
            assert!(
                rmse["1"] < 0.05 && rmse["10"] < 0.3,
                "{correction:?}: {rmse:?}"
            );
            assert!(bfr > 80.0, "{bfr}");
        }
    }
}
