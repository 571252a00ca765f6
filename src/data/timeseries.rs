//! The recorded time series `{u, y, d}` every dataset starts from, and its file format.
//!
//! Sample convention (the same for simulation and for a lab recording): during the sample
//! interval `[k·δt, (k+1)·δt)` the inputs `u(k)` are held at the distance `d(k)`, and `y(k)` is the
//! output measured at the *end* of that interval, `t = (k+1)·δt`. So `y(k)` already responds to
//! `u(k)`, and at control time `k·δt` the latest measurement is `y(k−1)`.
//!
//! A series may have gaps (a measurement lost on the network, a plant that restarted): `breaks`
//! lists the samples that do not follow the one before. Every window built from a series (a
//! Hankel column, a training window, a DeePC column) lies between two breaks.
//!
//! The outputs a series holds are named by `meta.outputs` (an [`OutputSet`]: Ts and Tg for the
//! simulator, Ts only for the lab's real jets); each row of `y` stacks them in that order. Files
//! written before output sets existed hold Ts and Tg.
//!
//! Three file formats, all read by [`TimeSeries::load`] (see `docs/model-format.md`):
//! - one JSON object `{"meta": TimeSeriesMeta, "u": [[P W, q slm], …], "y": [[Ts °C, Tg °C], …],
//!   "d": [d mm, …], "breaks": [k, …]}` (`breaks` optional), as `appj gen-data` writes;
//! - a recording in JSON lines, as `appj identify` writes it sample by sample (see
//!   [`super::recording`]);
//! - a lab's CSV file (`*.csv`), read with the default column map of [`super::lab`] (the names
//!   of the lab recordings in `shared/real-appj/`); other maps through [`super::lab::read`].

use crate::signals::{OutputSet, OutputSignal};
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
    /// The outputs each row of `y` holds, in order (absent from files written before output
    /// sets existed, which hold Ts and Tg).
    #[serde(default)]
    pub outputs: OutputSet,
}

impl TimeSeriesMeta {
    /// Refuses a series whose sample time is not `period_s` (the controller's, or the model's):
    /// a model or a Hankel matrix of one sample time predicts wrongly at another, silently.
    pub fn require_sample_time(&self, period_s: f64, user: &str) -> Result<(), TimeSeriesError> {
        if (self.sample_time_s - period_s).abs() > 1e-9 * period_s.abs().max(1.0) {
            return Err(TimeSeriesError::Invalid(format!(
                "{user} runs at a sample time of {period_s} s, but the data are sampled every {} s \
                 ({}); resample the recording to {period_s} s (a lab CSV file: --resample {period_s})",
                self.sample_time_s, self.source
            )));
        }
        Ok(())
    }
}

/// A time series of inputs, outputs and distances, sampled every `meta.sample_time_s`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TimeSeries {
    /// Provenance and sample time.
    pub meta: TimeSeriesMeta,
    /// Inputs `[P W, q slm]` held over each sample interval.
    pub u: Vec<[f64; 2]>,
    /// Outputs at the end of each sample interval, one row per sample holding the signals of
    /// `meta.outputs` in order (`[Ts °C, Tg °C]` for the simulator, `[Ts °C]` for a real jet).
    pub y: Vec<Vec<f64>>,
    /// Tip-to-surface distance over each sample interval, mm.
    pub d: Vec<f64>,
    /// Samples that do not follow the one before (a gap before them), increasing, each in
    /// `1..len`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub breaks: Vec<usize>,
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
        let ny = self.meta.outputs.len();
        if let Some(k) = self.y.iter().position(|row| row.len() != ny) {
            return Err(TimeSeriesError::Invalid(format!(
                "sample {k} holds {} outputs, but the series measures {} ({})",
                self.y[k].len(),
                ny,
                self.meta.outputs
            )));
        }
        let finite = self
            .u
            .iter()
            .flatten()
            .chain(self.y.iter().flatten())
            .chain(&self.d);
        if let Some(x) = finite.into_iter().find(|x| !x.is_finite()) {
            return Err(TimeSeriesError::Invalid(format!("non-finite value {x}")));
        }
        let inside = self.breaks.iter().all(|&b| b >= 1 && b < self.len());
        if !inside || self.breaks.windows(2).any(|w| w[0] >= w[1]) {
            return Err(TimeSeriesError::Invalid(format!(
                "breaks {:?} must increase and lie in 1..{}",
                self.breaks,
                self.len()
            )));
        }
        Ok(())
    }

    /// Number of outputs per sample, `n_y`.
    pub fn ny(&self) -> usize {
        self.meta.outputs.len()
    }

    /// Refuses a series that lacks an output `user` needs, naming both: a model of Ts and Tg
    /// cannot be built from a jet that measures Ts only, and nothing may invent the missing Tg.
    pub fn require_outputs(&self, needed: &OutputSet, user: &str) -> Result<(), TimeSeriesError> {
        let missing: Vec<&str> = needed
            .signals()
            .iter()
            .filter(|s| !self.meta.outputs.has(**s))
            .map(|s| s.name())
            .collect();
        if missing.is_empty() && self.meta.outputs == *needed {
            return Ok(());
        }
        Err(TimeSeriesError::Invalid(format!(
            "{user} needs the outputs {needed}, but the series ({}) measures {}{}",
            self.meta.source,
            self.meta.outputs,
            if missing.is_empty() {
                String::new()
            } else {
                format!(" (no {})", missing.join(", "))
            }
        )))
    }

    /// The surface temperature of every sample, °C (every output set has it, first).
    pub fn ts_c(&self) -> Vec<f64> {
        let i = self.meta.outputs.index_of(OutputSignal::Ts).unwrap_or(0);
        self.y.iter().map(|row| row[i]).collect()
    }

    /// Samples `start..end` as a new series with the same metadata (and the breaks inside).
    pub fn slice(&self, start: usize, end: usize) -> TimeSeries {
        TimeSeries {
            meta: self.meta.clone(),
            u: self.u[start..end].to_vec(),
            y: self.y[start..end].to_vec(),
            d: self.d[start..end].to_vec(),
            breaks: self
                .breaks
                .iter()
                .filter(|&&b| b > start && b < end)
                .map(|&b| b - start)
                .collect(),
        }
    }

    /// The runs of consecutive samples between breaks, in order.
    pub fn segments(&self) -> Vec<std::ops::Range<usize>> {
        let mut edges = vec![0];
        edges.extend(&self.breaks);
        edges.push(self.len());
        edges
            .windows(2)
            .map(|w| w[0]..w[1])
            .filter(|r| !r.is_empty())
            .collect()
    }

    /// The first samples of every window of `depth` consecutive samples that crosses no break,
    /// in order.
    pub fn window_starts(&self, depth: usize) -> Vec<usize> {
        self.segments()
            .into_iter()
            .flat_map(|r| {
                let last = r.end.checked_sub(depth).map(|l| l + 1);
                r.start..last.unwrap_or(r.start).max(r.start)
            })
            .collect()
    }

    /// The longest run of consecutive samples, as a series (for methods that need one
    /// unbroken record, such as subspace identification).
    pub fn longest_segment(&self) -> TimeSeries {
        let r = self
            .segments()
            .into_iter()
            .max_by_key(|r| r.len())
            .unwrap_or(0..0);
        self.slice(r.start, r.end)
    }

    /// Reads and validates a time series: a JSON document, a recording in JSON lines (its
    /// first line holds only `meta`), or a lab CSV file (a name ending in `.csv`, read with
    /// [`super::lab::LabCsvOptions::for_file`]: the command line's options, a `.lab.toml`
    /// beside it, or the defaults).
    pub fn load(path: &Path) -> Result<Self, TimeSeriesError> {
        if path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("csv"))
        {
            return super::lab::read(path, &super::lab::LabCsvOptions::for_file(path)?);
        }
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|error| TimeSeriesError::Io {
            path: p.clone(),
            error,
        })?;
        let ts = if super::recording::is_recording(&text) {
            let (ts, dropped) = super::recording::parse(&text, &p)?;
            if let Some(line) = dropped {
                tracing::warn!(
                    line,
                    "{p}: last line cut short (an interrupted write): dropped"
                );
            }
            ts
        } else {
            serde_json::from_str(&text)
                .map_err(|error| TimeSeriesError::Parse { path: p, error })?
        };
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
                outputs: OutputSet::ts_tg(),
            },
            u: vec![[1.0, 2.0], [3.0, 4.0]],
            y: vec![vec![30.0, 40.0], vec![31.0, 41.0]],
            d: vec![4.0, 5.0],
            breaks: vec![],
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
        for breaks in [vec![0], vec![2], vec![1, 1]] {
            let mut ts = tiny();
            ts.breaks = breaks;
            assert!(ts.validate().is_err(), "{:?} accepted", ts.breaks);
        }
    }

    #[test]
    fn rows_hold_the_declared_outputs() {
        let mut ts = tiny();
        ts.meta.outputs = OutputSet::ts_only();
        assert!(ts.validate().is_err(), "rows of two under a set of one");
        ts.y = vec![vec![30.0], vec![31.0]];
        ts.validate().unwrap();
        assert_eq!(ts.ny(), 1);
        assert_eq!(ts.ts_c(), vec![30.0, 31.0]);
        let err = ts
            .require_outputs(&OutputSet::ts_tg(), "DeePC")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("DeePC needs the outputs ts_c,tg_c") && err.contains("no tg_c"),
            "{err}"
        );
        assert!(tiny().require_outputs(&OutputSet::ts_tg(), "x").is_ok());
    }

    #[test]
    fn old_files_hold_ts_and_tg_and_sample_times_are_checked() {
        let text = r#"{"meta":{"sample_time_s":1.0,"source":"old"},"u":[[1,2],[3,4]],"y":[[30,40],[31,41]],"d":[4,4]}"#;
        let ts: TimeSeries = serde_json::from_str(text).unwrap();
        assert_eq!(ts.meta.outputs, OutputSet::ts_tg());
        ts.validate().unwrap();
        let err = ts
            .meta
            .require_sample_time(0.5, "the controller")
            .unwrap_err();
        assert!(err.to_string().contains("every 1 s"), "{err}");
        ts.meta.require_sample_time(1.0, "the controller").unwrap();
    }

    #[test]
    fn windows_never_cross_a_break() {
        let n = 20;
        let ts = TimeSeries {
            u: vec![[3.0, 3.0]; n],
            y: vec![vec![30.0, 50.0]; n],
            d: vec![4.0; n],
            breaks: vec![6, 8, 15],
            ..tiny()
        };
        assert_eq!(ts.segments(), vec![0..6, 6..8, 8..15, 15..20]);
        // Windows of 4: three in 0..6, none in 6..8, four in 8..15, two in 15..20.
        assert_eq!(ts.window_starts(4), vec![0, 1, 2, 8, 9, 10, 11, 15, 16]);
        assert_eq!(ts.longest_segment().len(), 7);
        let part = ts.slice(5, 16);
        assert_eq!(part.breaks, vec![1, 3, 10]);
        part.validate().unwrap();
    }
}
