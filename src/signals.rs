//! The measured outputs a jet has, declared once.
//!
//! The paper's simulator measures the surface temperature Ts and the gas temperature Tg; the
//! lab's real jets measure Ts only (a thermal camera), and some an emission intensity as well.
//! An [`OutputSet`] names the outputs of one jet, in the order they are stacked in every
//! output vector `y` (time series, Hankel columns, predictions). Ts always comes first: it is
//! the tracked output. Code that needs a particular output asks the set for it
//! ([`OutputSet::index_of`]) instead of assuming a position or a count.

use serde::{Deserialize, Serialize};

/// The most outputs a jet can have: one of each [`OutputSignal`].
pub const MAX_OUTPUTS: usize = 3;

/// One measured output of a jet.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum OutputSignal {
    /// Substrate surface temperature, °C (the tracked output).
    #[serde(rename = "ts_c")]
    Ts,
    /// Gas (plume) temperature, °C.
    #[serde(rename = "tg_c")]
    Tg,
    /// Total optical-emission intensity, arbitrary units.
    #[serde(rename = "intensity_au")]
    Intensity,
}

impl OutputSignal {
    /// The name used in files and on the command line (`ts_c`, `tg_c`, `intensity_au`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Ts => "ts_c",
            Self::Tg => "tg_c",
            Self::Intensity => "intensity_au",
        }
    }

    /// The short symbol used in messages and tables (`Ts`, `Tg`, `I`).
    pub fn symbol(self) -> &'static str {
        match self {
            Self::Ts => "Ts",
            Self::Tg => "Tg",
            Self::Intensity => "I",
        }
    }

    /// The range a sensor of this signal can plausibly report; a value outside is a sensor
    /// fault (°C for the temperatures, from a cold room to far above any plasma on skin; the
    /// intensity is non-negative).
    pub fn plausible_range(self) -> (f64, f64) {
        match self {
            Self::Ts => (-20.0, 200.0),
            Self::Tg => (-20.0, 400.0),
            Self::Intensity => (0.0, f64::MAX),
        }
    }

    /// The signal of a file or command-line name.
    pub fn from_name(name: &str) -> Option<Self> {
        [Self::Ts, Self::Tg, Self::Intensity]
            .into_iter()
            .find(|s| s.name() == name)
    }
}

/// The outputs one jet measures, in stacking order; Ts first.
///
/// Serialised as the list of names, `["ts_c", "tg_c"]`.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(try_from = "Vec<OutputSignal>", into = "Vec<OutputSignal>")]
pub struct OutputSet {
    signals: Vec<OutputSignal>,
}

/// Why a list of outputs is not an output set.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum OutputSetError {
    /// Ts is missing or not first.
    #[error("an output set must start with ts_c (the tracked output), got [{0}]")]
    TsNotFirst(String),
    /// A signal is named twice.
    #[error("output {0} is listed twice")]
    Repeated(&'static str),
}

impl OutputSet {
    /// Ts only: the lab's real jets (a thermal camera, no gas-temperature sensor).
    pub fn ts_only() -> Self {
        Self {
            signals: vec![OutputSignal::Ts],
        }
    }

    /// Ts and Tg: the paper's simulator, and every file written before output sets existed.
    pub fn ts_tg() -> Self {
        Self {
            signals: vec![OutputSignal::Ts, OutputSignal::Tg],
        }
    }

    /// A set of the given signals, in that order; Ts must come first and nothing twice.
    pub fn new(signals: Vec<OutputSignal>) -> Result<Self, OutputSetError> {
        if signals.first() != Some(&OutputSignal::Ts) {
            let names: Vec<&str> = signals.iter().map(|s| s.name()).collect();
            return Err(OutputSetError::TsNotFirst(names.join(", ")));
        }
        for (i, s) in signals.iter().enumerate() {
            if signals[..i].contains(s) {
                return Err(OutputSetError::Repeated(s.name()));
            }
        }
        Ok(Self { signals })
    }

    /// Number of outputs, `n_y`.
    pub fn len(&self) -> usize {
        self.signals.len()
    }

    /// Always false: a set holds Ts at least.
    pub fn is_empty(&self) -> bool {
        self.signals.is_empty()
    }

    /// The signals in stacking order.
    pub fn signals(&self) -> &[OutputSignal] {
        &self.signals
    }

    /// The position of `signal` in every output vector of this set, if measured.
    pub fn index_of(&self, signal: OutputSignal) -> Option<usize> {
        self.signals.iter().position(|&s| s == signal)
    }

    /// Whether the set measures `signal`.
    pub fn has(&self, signal: OutputSignal) -> bool {
        self.index_of(signal).is_some()
    }

    /// The names joined by commas, as in messages: `ts_c,tg_c`.
    pub fn describe(&self) -> String {
        let names: Vec<&str> = self.signals.iter().map(|s| s.name()).collect();
        names.join(",")
    }
}

impl Default for OutputSet {
    /// Ts and Tg, the set of every file written before output sets existed.
    fn default() -> Self {
        Self::ts_tg()
    }
}

impl TryFrom<Vec<OutputSignal>> for OutputSet {
    type Error = OutputSetError;
    fn try_from(signals: Vec<OutputSignal>) -> Result<Self, Self::Error> {
        Self::new(signals)
    }
}

impl From<OutputSet> for Vec<OutputSignal> {
    fn from(set: OutputSet) -> Self {
        set.signals
    }
}

impl std::fmt::Display for OutputSet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.describe())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sets_start_with_ts_and_name_nothing_twice() {
        use OutputSignal::*;
        assert!(OutputSet::new(vec![Tg, Ts]).is_err());
        assert!(OutputSet::new(vec![]).is_err());
        assert_eq!(
            OutputSet::new(vec![Ts, Tg, Tg]),
            Err(OutputSetError::Repeated("tg_c"))
        );
        let set = OutputSet::new(vec![Ts, Intensity]).unwrap();
        assert_eq!(set.len(), 2);
        assert_eq!(set.index_of(Intensity), Some(1));
        assert!(!set.has(Tg));
    }

    #[test]
    fn serialises_as_names() {
        let json = serde_json::to_string(&OutputSet::ts_tg()).unwrap();
        assert_eq!(json, r#"["ts_c","tg_c"]"#);
        let back: OutputSet = serde_json::from_str(r#"["ts_c"]"#).unwrap();
        assert_eq!(back, OutputSet::ts_only());
        assert!(serde_json::from_str::<OutputSet>(r#"["tg_c"]"#).is_err());
        assert!(serde_json::from_str::<OutputSet>(r#"["ts_c","speed"]"#).is_err());
        assert_eq!(
            OutputSignal::from_name("intensity_au"),
            Some(OutputSignal::Intensity)
        );
    }
}
