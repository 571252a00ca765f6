//! What a jet is to the nodes beyond its physics: the outputs it measures and its limits,
//! read from a jet file.
//!
//! A jet file is any TOML file with an `outputs` key and a `[limits]` table, both optional;
//! a plant variant (`configs/plants/*.toml`) holds them beside its constants, so that one file
//! describes a simulated jet whole, and a lab writes one for its real jet:
//!
//! ```toml
//! outputs = ["ts_c"]          # what the jet measures, Ts first (default: ["ts_c", "tg_c"])
//!
//! [limits]                    # each key optional; the others keep Table I's values
//! power_w = [1.5, 5.0]        # hard input bounds, W
//! flow_slm = [1.0, 6.0]       # slm
//! ts_c = [25.0, 42.5]         # soft output bounds, °C
//! tg_c = [20.0, 80.0]         # (applies only where the jet or a model has Tg)
//! ```
//!
//! Other keys are left to their readers (the plant constants to `PlantModel`); an unknown key
//! inside `[limits]`, a value of the wrong type, an output set that does not start with Ts and
//! a bound that is empty or not finite are refused with the file's and the key's name.

use crate::limits::{Interval, JetLimits};
use crate::signals::OutputSet;
use serde::Deserialize;
use std::path::Path;

/// The keys of a jet file that are the jet's, not its physics'.
pub const JET_KEYS: [&str; 2] = ["outputs", "limits"];

/// The outputs and limits of one jet.
#[derive(Debug, Clone, PartialEq)]
pub struct JetSpec {
    /// What the jet measures, in stacking order (Ts first).
    pub outputs: OutputSet,
    /// Its input and output bounds.
    pub limits: JetLimits,
}

impl Default for JetSpec {
    /// The paper's simulated jet: Ts and Tg, Table I.
    fn default() -> Self {
        Self::paper()
    }
}

/// Why a jet file was refused.
#[derive(Debug, thiserror::Error)]
pub enum JetFileError {
    /// The file could not be read.
    #[error("jet file {path}: {error}")]
    Io {
        /// The file.
        path: String,
        /// The underlying error.
        error: std::io::Error,
    },
    /// Not TOML, or a jet key of the wrong form (the message names it).
    #[error("jet file {path}: {reason}")]
    Invalid {
        /// The file.
        path: String,
        /// What is wrong.
        reason: String,
    },
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct LimitsTable {
    power_w: Option<[f64; 2]>,
    flow_slm: Option<[f64; 2]>,
    ts_c: Option<[f64; 2]>,
    tg_c: Option<[f64; 2]>,
}

#[derive(Debug, Default, Deserialize)]
struct JetTable {
    outputs: Option<OutputSet>,
    #[serde(default)]
    limits: LimitsTable,
}

impl JetSpec {
    /// The paper's simulated jet: Ts and Tg, Table I.
    pub fn paper() -> Self {
        Self {
            outputs: OutputSet::ts_tg(),
            limits: JetLimits::paper(),
        }
    }

    /// Reads the jet keys of a TOML file (see the module documentation); a plant file's
    /// `base` is resolved ([`crate::plant::read_plant_file`]).
    pub fn load(path: &Path) -> Result<Self, JetFileError> {
        use crate::plant::PlantFileError;
        let origin = path.display().to_string();
        let text = crate::plant::read_plant_file(path).map_err(|e| match e {
            PlantFileError::Io { path, error } => JetFileError::Io { path, error },
            other => JetFileError::Invalid {
                path: origin.clone(),
                reason: other.to_string(),
            },
        })?;
        Self::from_toml(&text, &origin)
    }

    /// Reads the jet keys of TOML text; `origin` names it in errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, JetFileError> {
        let invalid = |reason: String| JetFileError::Invalid {
            path: origin.to_owned(),
            reason,
        };
        let mut all: toml::Table = toml::from_str(text).map_err(|e| invalid(e.to_string()))?;
        all.retain(|k, _| JET_KEYS.contains(&k));
        let table: JetTable = all.try_into().map_err(|e| invalid(e.to_string()))?;
        let mut limits = JetLimits::paper();
        let set = |slot: &mut Interval, given: Option<[f64; 2]>| {
            if let Some([min, max]) = given {
                *slot = Interval { min, max };
            }
        };
        set(&mut limits.inputs.power_w, table.limits.power_w);
        set(&mut limits.inputs.flow_slm, table.limits.flow_slm);
        set(&mut limits.outputs.ts_c, table.limits.ts_c);
        set(&mut limits.outputs.tg_c, table.limits.tg_c);
        limits
            .validate()
            .map_err(|e| invalid(format!("[limits] {e}")))?;
        Ok(Self {
            outputs: table.outputs.unwrap_or_default(),
            limits,
        })
    }

    /// One line for logs: `outputs ts_c; P 1.5–5 W, q 1–6 slm, Ts 25–42.5 °C`.
    pub fn describe(&self) -> String {
        let l = &self.limits;
        let mut line = format!(
            "outputs {}; P {}–{} W, q {}–{} slm, Ts {}–{} °C",
            self.outputs.describe(),
            l.inputs.power_w.min,
            l.inputs.power_w.max,
            l.inputs.flow_slm.min,
            l.inputs.flow_slm.max,
            l.outputs.ts_c.min,
            l.outputs.ts_c.max
        );
        if self.outputs.has(crate::signals::OutputSignal::Tg) {
            line += &format!(", Tg {}–{} °C", l.outputs.tg_c.min, l.outputs.tg_c.max);
        }
        line
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_without_jet_keys_is_the_papers_jet() {
        let spec = JetSpec::from_toml("k_s = 1.0\n", "x.toml").unwrap();
        assert_eq!(spec, JetSpec::paper());
    }

    #[test]
    fn outputs_and_limits_are_read_and_the_rest_kept_from_table_one() {
        let text = "Mw = 0.001\noutputs = [\"ts_c\"]\n[limits]\npower_w = [1.5, 5.0]\n";
        let spec = JetSpec::from_toml(text, "real.toml").unwrap();
        assert_eq!(spec.outputs, OutputSet::ts_only());
        assert_eq!(spec.limits.inputs.power_w, Interval { min: 1.5, max: 5.0 });
        assert_eq!(
            spec.limits.inputs.flow_slm,
            JetLimits::paper().inputs.flow_slm
        );
        assert_eq!(spec.limits.outputs, JetLimits::paper().outputs);
        assert!(spec.describe().starts_with("outputs ts_c; P 1.5–5 W"));
        assert!(!spec.describe().contains("Tg"));
    }

    #[test]
    fn bad_jet_keys_are_refused_by_name() {
        let cases = [
            ("[limits]\npower = [1.5, 5.0]\n", "power"),
            ("[limits]\npower_w = [5.0, 1.5]\n", "power_w"),
            ("[limits]\nts_c = [25.0]\n", "ts_c"),
            ("outputs = [\"tg_c\"]\n", "ts_c"),
            ("outputs = [\"ts_c\", \"humidity\"]\n", "humidity"),
        ];
        for (text, name) in cases {
            let e = JetSpec::from_toml(text, "bad.toml")
                .unwrap_err()
                .to_string();
            assert!(e.contains("bad.toml") && e.contains(name), "{text:?}: {e}");
        }
    }
}
