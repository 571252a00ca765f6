//! The calibrated plant (`appj calibrate`) as a predictor: the plant variant fitted to the
//! training part by its free-run error simulates each segment from the first measured Ts on
//! the recorded inputs; a prediction made at sample k is that simulation corrected by the
//! error it had at the last measurement (an output bias, the offset-free correction of a
//! model without a filter of its own).

use super::{PredictBenchError, RecordingPredictor, SegmentRun, WARM_UP};
use crate::calibrate::{calibrate, simulate, CalibrationSettings};
use crate::data::TimeSeries;
use crate::plant::PlantModel;
use std::ops::Range;

/// A plant variant calibrated to a recording.
#[derive(Debug, Clone)]
pub struct CalibratedPlantPredictor {
    model: PlantModel,
}

impl CalibratedPlantPredictor {
    /// Calibrates a variant on `ts` (all of it but the last 10 %, which `appj calibrate` holds
    /// out of every fit).
    pub fn fit(ts: &TimeSeries) -> Result<Self, PredictBenchError> {
        let settings = CalibrationSettings {
            held_out: 0.1,
            ..CalibrationSettings::default()
        };
        let cal = calibrate(ts, &settings).map_err(|e| PredictBenchError::Fit {
            model: "calibrated-plant".into(),
            reason: e.to_string(),
        })?;
        Ok(Self { model: cal.model })
    }
}

impl RecordingPredictor for CalibratedPlantPredictor {
    fn name(&self) -> String {
        "calibrated-plant".into()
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
        let ahead = (first..=seg.end - horizon)
            .map(|k| {
                let bias = y[k - 1] - at(k - 1);
                (k..k + horizon).map(|j| at(j) + bias).collect()
            })
            .collect();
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
        let plant = CalibratedPlantPredictor::fit(&train).unwrap();
        let (rmse, bfr, _) = score(&plant, &test).unwrap();
        // Ts spans degrees here; a misaligned sample or a wrong correction costs that much.
        assert!(rmse["1"] < 0.05 && rmse["10"] < 0.3, "{rmse:?}");
        assert!(bfr > 80.0, "{bfr}");
    }
}
