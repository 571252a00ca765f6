//! Datasets for the HyperDNN: a recorded time series (simulated or from a lab), split in time
//! order, scaled, and arranged into the Hankel matrices of the paper (Section IV.A).
//!
//! The dataset code needs no plant model: [`generate`] is only one producer of a
//! [`TimeSeries`]; a recording of a real jet goes through [`Dataset::from_timeseries`] the same
//! way.

pub mod generate;
pub mod hankel;
pub mod lab;
pub mod recording;
pub mod scaler;
pub mod timeseries;

pub use generate::{generate, GenerateSettings};
pub use hankel::{HankelData, Horizons};
pub use recording::{RecordedSample, RecordingWriter};
pub use scaler::{Scalers, SignalScaler, SCALED_RANGE};
pub use timeseries::{TimeSeries, TimeSeriesError, TimeSeriesMeta};

use serde::{Deserialize, Serialize};

/// The chronological split of the paper: fractions of the samples for training, validation and
/// test (the test part takes the rest).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Split {
    /// Fraction of samples in the training part (paper: 0.64).
    pub train: f64,
    /// Fraction of samples in the validation part (paper: 0.16).
    pub val: f64,
}

impl Default for Split {
    /// The paper's 64 / 16 / 20 split.
    fn default() -> Self {
        Self {
            train: 0.64,
            val: 0.16,
        }
    }
}

/// A time series made ready for training: scalers fitted on the training part and one Hankel
/// set per part, all in scaled units (see [`Scalers`]).
#[derive(Debug, Clone)]
pub struct Dataset {
    /// Past and future horizons used to build the Hankel columns.
    pub horizons: Horizons,
    /// Min-max scalers fitted on the training part only.
    pub scalers: Scalers,
    /// Training Hankel columns (also used for θ_o^LS and M).
    pub train: HankelData,
    /// Validation Hankel columns (early stopping, learning-rate schedule).
    pub val: HankelData,
    /// Test Hankel columns (reported metrics).
    pub test: HankelData,
}

impl Dataset {
    /// Splits `ts` in time order, fits the scalers on the training part, scales every part and
    /// builds Hankel columns inside each part so that no window straddles two parts.
    pub fn from_timeseries(
        ts: &TimeSeries,
        horizons: Horizons,
        split: Split,
    ) -> Result<Self, TimeSeriesError> {
        Self::build(ts, horizons, split, None)
    }

    /// As [`Dataset::from_timeseries`], but scaled with given `scalers` instead of ones fitted
    /// here: fine-tuning a model on new data must keep the scaling its weights were trained in.
    pub fn with_scalers(
        ts: &TimeSeries,
        horizons: Horizons,
        split: Split,
        scalers: Scalers,
    ) -> Result<Self, TimeSeriesError> {
        Self::build(ts, horizons, split, Some(scalers))
    }

    fn build(
        ts: &TimeSeries,
        horizons: Horizons,
        split: Split,
        scalers: Option<Scalers>,
    ) -> Result<Self, TimeSeriesError> {
        let n = ts.len();
        if !(split.train > 0.0 && split.val >= 0.0 && split.train + split.val < 1.0) {
            return Err(TimeSeriesError::Invalid(format!(
                "split fractions train {} / val {} do not leave a test part",
                split.train, split.val
            )));
        }
        let n_train = (n as f64 * split.train).round() as usize;
        let n_val = (n as f64 * split.val).round() as usize;
        let train = ts.slice(0, n_train);
        let val = ts.slice(n_train, n_train + n_val);
        let test = ts.slice(n_train + n_val, n);
        let scalers = match scalers {
            Some(s) => s,
            None => Scalers::fit(&train)?,
        };
        scalers.check_outputs(ts, "the model")?;
        let build = |part: &TimeSeries| HankelData::build(&scalers.scale_series(part), horizons);
        Ok(Self {
            horizons,
            scalers,
            train: build(&train)?,
            val: build(&val)?,
            test: build(&test)?,
        })
    }
}
