//! The recorded time series `{u, y, d}` every dataset starts from, and its file format.
//!
//! Sample convention (the same for simulation and for a lab recording): during the sample
//! interval `[k·δt, (k+1)·δt)` the inputs `u(k)` are held at the distance `d(k)`, and `y(k)` is the
//! output measured at the *end* of that interval, `t = (k+1)·δt`. So `y(k)` already responds to
//! `u(k)`, and at control time `k·δt` the latest measurement is `y(k−1)`.
//!
//! File format: one JSON object `{"meta": TimeSeriesMeta, "u": [[P W, q slm], …],
//! "y": [[Ts °C, Tg °C], …], "d": [d mm, …]}` (see `docs/model-format.md`).

use serde::{Deserialize, Serialize};
use std::path::Path;

/// Why a time series could not be read, written or used.
#[derive(Debug, thiserror::Error)]
pub enum TimeSeriesError {
    /// The file could not be read or written.
    #[error("time series file {path}: {error}")]
    Io {
        /// The file.
        path: String,
        /// The underlying error (in the message, so not also a `source()` that would print it
        /// twice in an error chain).
        error: std::io::Error,
    },
    /// The file is not a valid time-series JSON document.
    #[error("time series file {path} is not valid JSON: {error}")]
    Parse {
        /// The file.
        path: String,
        /// The underlying error (in the message).
        error: serde_json::Error,
    },
    /// The contents are inconsistent (lengths, non-finite values, too short, constant signal).
    #[error("invalid time series: {0}")]
    Invalid(String),
}

/// Where a time series came from and how it was produced (free-form for lab recordings).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TimeSeriesMeta {
    /// Sample time δt, s.
    pub sample_time_s: f64,
    /// Who produced it, e.g. `"simulation"` or `"lab"`.
    pub source: String,
    /// Generator settings (for simulated data: seed, hold lengths, bounds), or anything the lab
    /// wants to record.
    #[serde(default)]
    pub generator: serde_json::Value,
}

/// A time series of inputs, outputs and distances, sampled every `meta.sample_time_s`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TimeSeries {
    /// Provenance and sample time.
    pub meta: TimeSeriesMeta,
    /// Inputs `[P W, q slm]` held over each sample interval.
    pub u: Vec<[f64; 2]>,
    /// Outputs `[Ts °C, Tg °C]` at the end of each sample interval.
    pub y: Vec<[f64; 2]>,
    /// Tip-to-surface distance over each sample interval, mm.
    pub d: Vec<f64>,
}

impl TimeSeries {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.u.len()
    }

    /// Whether the series has no samples.
    pub fn is_empty(&self) -> bool {
        self.u.is_empty()
    }

    /// Checks that all signals have the same length and finite values.
    pub fn validate(&self) -> Result<(), TimeSeriesError> {
        if self.y.len() != self.u.len() || self.d.len() != self.u.len() {
            return Err(TimeSeriesError::Invalid(format!(
                "lengths differ: u {}, y {}, d {}",
                self.u.len(),
                self.y.len(),
                self.d.len()
            )));
        }
        if !(self.meta.sample_time_s.is_finite() && self.meta.sample_time_s > 0.0) {
            return Err(TimeSeriesError::Invalid(format!(
                "sample time {} s is not positive",
                self.meta.sample_time_s
            )));
        }
        let finite = self.u.iter().chain(&self.y).flatten().chain(&self.d);
        if let Some(x) = finite.into_iter().find(|x| !x.is_finite()) {
            return Err(TimeSeriesError::Invalid(format!("non-finite value {x}")));
        }
        Ok(())
    }

    /// Samples `start..end` as a new series with the same metadata.
    pub fn slice(&self, start: usize, end: usize) -> TimeSeries {
        TimeSeries {
            meta: self.meta.clone(),
            u: self.u[start..end].to_vec(),
            y: self.y[start..end].to_vec(),
            d: self.d[start..end].to_vec(),
        }
    }

    /// Reads and validates a time series from a JSON file.
    pub fn load(path: &Path) -> Result<Self, TimeSeriesError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|error| TimeSeriesError::Io {
            path: p.clone(),
            error,
        })?;
        let ts: TimeSeries = serde_json::from_str(&text)
            .map_err(|error| TimeSeriesError::Parse { path: p, error })?;
        ts.validate()?;
        Ok(ts)
    }

    /// Writes the series as JSON (creating parent directories).
    pub fn save(&self, path: &Path) -> Result<(), TimeSeriesError> {
        let p = path.display().to_string();
        let io = |error| TimeSeriesError::Io {
            path: p.clone(),
            error,
        };
        if let Some(parent) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(io)?;
        }
        let text =
            serde_json::to_string(self).map_err(|e| TimeSeriesError::Invalid(e.to_string()))?;
        std::fs::write(path, text).map_err(io)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> TimeSeries {
        TimeSeries {
            meta: TimeSeriesMeta {
                sample_time_s: 0.5,
                source: "test".into(),
                generator: serde_json::Value::Null,
            },
            u: vec![[1.0, 2.0], [3.0, 4.0]],
            y: vec![[30.0, 40.0], [31.0, 41.0]],
            d: vec![4.0, 5.0],
        }
    }

    #[test]
    fn round_trip_through_a_file() {
        let dir = std::env::temp_dir().join(format!("appj-ts-{}", std::process::id()));
        let path = dir.join("ts.json");
        let ts = tiny();
        ts.save(&path).unwrap();
        assert_eq!(TimeSeries::load(&path).unwrap(), ts);
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn rejects_inconsistent_series() {
        let mut ts = tiny();
        ts.d.pop();
        assert!(matches!(ts.validate(), Err(TimeSeriesError::Invalid(_))));
        let mut ts = tiny();
        ts.y[1][0] = f64::NAN;
        assert!(matches!(ts.validate(), Err(TimeSeriesError::Invalid(_))));
    }
}
