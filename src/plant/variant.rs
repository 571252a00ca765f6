//! Plant variants: every constant of the model, the two coefficients of the η law, an
//! optional first-order actuator lag, and what a real jet has that the paper's model lacks (a
//! slow bulk mode of the substrate and a slower one of its holder, an input dead time, a smooth power saturation and an offset
//! of the measured Ts; each off by default), read from a TOML file, so that the controllers can
//! be tried on jets that did not produce their training data (`configs/plants/`) and a plant
//! can be calibrated to a recording (`appj calibrate`).
//!
//! A file names any subset of the keys of [`PlantModel`]'s table (the symbols of
//! `shared/docs/plant-model.md`); the others keep the built-in values. An unknown key, a value
//! that is not a number, and a non-physical value are refused with the key's name. A file may
//! build on another with `base = "other.toml"` and name only what differs ([`read_plant_file`]).
//!
//! A variant may also drift while it warms up after switch-on ([`WarmupDrift`]): the plant
//! counts its time from when it is made and folds the drift into its constants as it goes
//! ([`PlantModel::warmed_for`]); everything else about a model (its steady states, its
//! calibration) is the warm jet's.

use super::model::{Constants, PowerSaturation, SlowMode};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Where the shipped plant variants live, relative to the repository.
pub const SHIPPED_PLANTS_DIR: &str = "configs/plants";

/// The plant files (`*.toml`) in `dir`, sorted by name: the plants a command takes when none
/// is named.
pub fn plant_files_in(dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    files.sort();
    Ok(files)
}

/// The key of a plant file that names the file it builds on (see [`read_plant_file`]).
pub const BASE_KEY: &str = "base";

/// How many files a chain of `base` keys may hold: deeper is a file that names itself.
const MAX_BASE_CHAIN: usize = 8;

/// The text of the plant file at `path` with its `base` resolved, for every reader of a plant
/// file (the constants, the jet's keys, the scenario's). A file with `base = "other.toml"` (a
/// path relative to the file's own directory) holds every key of that file with its own on top,
/// a table such as `[limits]` merged key by key: a variant of a variant (a shipped jet before
/// its warm-up) names only what differs. A file without `base` is returned as it is, so that
/// errors point at its own lines.
pub fn read_plant_file(path: &Path) -> Result<String, PlantFileError> {
    let text = read_text(path)?;
    let table = parse_table(&text, path)?;
    if !table.contains_key(BASE_KEY) {
        return Ok(text);
    }
    let merged = resolved_table(path, table, 0)?;
    Ok(toml::to_string(&merged).expect("a TOML table serialises"))
}

fn read_text(path: &Path) -> Result<String, PlantFileError> {
    std::fs::read_to_string(path).map_err(|error| PlantFileError::Io {
        path: path.display().to_string(),
        error,
    })
}

fn parse_table(text: &str, path: &Path) -> Result<toml::Table, PlantFileError> {
    toml::from_str(text).map_err(|e: toml::de::Error| PlantFileError::Syntax {
        path: path.display().to_string(),
        reason: e.to_string(),
    })
}

/// `table` (the file at `path`, `depth` bases below the first) over the files its `base`
/// chain names.
fn resolved_table(
    path: &Path,
    mut table: toml::Table,
    depth: usize,
) -> Result<toml::Table, PlantFileError> {
    let syntax = |reason: String| PlantFileError::Syntax {
        path: path.display().to_string(),
        reason,
    };
    let Some(base) = table.remove(BASE_KEY) else {
        return Ok(table);
    };
    let toml::Value::String(base) = base else {
        return Err(syntax(format!(
            "{BASE_KEY} must be the path of a plant file, such as \"../mesbah-2022.toml\", not {base}"
        )));
    };
    if depth + 1 >= MAX_BASE_CHAIN {
        return Err(syntax(format!(
            "{BASE_KEY} = {base:?}: a chain of more than {MAX_BASE_CHAIN} files (does one name itself?)"
        )));
    }
    let base_path = path.parent().unwrap_or(Path::new(".")).join(&base);
    let base_table = parse_table(&read_text(&base_path)?, &base_path)?;
    let mut merged = resolved_table(&base_path, base_table, depth + 1)?;
    for (key, value) in table {
        match (merged.get_mut(&key), value) {
            (Some(toml::Value::Table(under)), toml::Value::Table(over)) => under.extend(over),
            (_, value) => {
                merged.insert(key, value);
            }
        }
    }
    Ok(merged)
}

/// The constants of one jet and its actuators. Serialised as the flat table of a plant file.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(into = "PlantTable", try_from = "PlantTable")]
pub struct PlantModel {
    /// The model's physical constants and the η law.
    pub constants: Constants,
    /// Time constant of a first-order lag between the commanded and the delivered inputs (both
    /// P and q), s; 0 (the default) delivers the command at once, as plant-model.md allows.
    pub actuator_lag_s: f64,
    /// The slow bulk mode of the substrate (off by default; keys `bulk_tau_s`, `bulk_k_per_w`,
    /// `bulk_flow_exponent`).
    pub bulk: SlowMode,
    /// The slower mode of the substrate's holder (off by default, needs the bulk mode; keys
    /// `holder_tau_s`, `holder_k_per_w`, `holder_flow_exponent`).
    pub holder: SlowMode,
    /// Input dead time, s: a command reaches the actuators this long after it is sent (a whole
    /// number of samples in practice; 0, the default, is none). It delays P and q alike, before
    /// the saturation and the actuator lag.
    pub dead_time_s: f64,
    /// The smooth saturation of the delivered power (off by default; keys `power_sat_w`,
    /// `power_sat_slope_w_per_slm`, `power_sat_width_w`).
    pub power_saturation: PowerSaturation,
    /// Offset added to the Ts the jet reports, °C (0 by default): a camera's calibration, or a
    /// day's difference the constants do not explain. It changes the measurement, not the
    /// state: the plant's heat balance is that of Ts without it.
    pub ts_offset_c: f64,
    /// How the jet drifts after it is switched on, before it is warm (off by default; keys
    /// `warmup_tau_s`, `warmup_ts_offset_c`, `warmup_slow_gain`).
    pub warmup: WarmupDrift,
}

/// A warm-up drift: a jet switched on after a rest reports Ts with an extra offset and its slow
/// modes (bulk and holder) have another gain, both relaxing to the warm jet's as `e^(−t/τ)`,
/// `t` the time since the plant was made (switched on). The lab runs its jet 15 minutes at
/// nominal settings before it records because it drifts until then; this is that drift as two
/// numbers and a time constant, so that a controller can be tried through it (the recordings
/// start after the warm-up and show none: docs/real-jet.md, "A warm-up drift").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WarmupDrift {
    /// Time constant of the drift, s (0: no drift).
    pub tau_s: f64,
    /// The extra offset of the reported Ts at switch-on, °C.
    pub ts_offset_c: f64,
    /// The factor on both slow modes' gains (`bulk_k_per_w`, `holder_k_per_w`) at switch-on
    /// (dimensionless; 1: the warm jet's).
    pub slow_gain: f64,
}

impl Default for WarmupDrift {
    /// No drift.
    fn default() -> Self {
        Self {
            tau_s: 0.0,
            ts_offset_c: 0.0,
            slow_gain: 1.0,
        }
    }
}

impl WarmupDrift {
    /// Whether the jet drifts at all.
    pub fn is_on(&self) -> bool {
        self.tau_s > 0.0
    }

    /// The share of the switch-on difference left `elapsed_s` seconds after switch-on, in
    /// [0, 1] (0 without a drift).
    pub fn remaining(&self, elapsed_s: f64) -> f64 {
        if self.is_on() {
            (-elapsed_s.max(0.0) / self.tau_s).exp()
        } else {
            0.0
        }
    }
}

/// Why a plant file was refused.
#[derive(Debug, thiserror::Error)]
pub enum PlantFileError {
    /// The file could not be read.
    #[error("plant file {path}: {error}")]
    Io {
        /// The file.
        path: String,
        /// The underlying error.
        error: std::io::Error,
    },
    /// Not TOML, an unknown key, or a value of the wrong type (the message names the key).
    #[error("plant file {path}: {reason}")]
    Syntax {
        /// The file.
        path: String,
        /// What the TOML reader reported.
        reason: String,
    },
    /// A value outside its physical range.
    #[error("plant file {path}: {key} = {value} is not physical: {rule}")]
    NonPhysical {
        /// The file.
        path: String,
        /// The key.
        key: &'static str,
        /// The value given.
        value: f64,
        /// What the value must satisfy.
        rule: &'static str,
    },
}

/// The file's table: one key per constant, all optional.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[allow(non_snake_case)]
struct PlantTable {
    cp: f64,
    Mw: f64,
    rho_s: f64,
    cp_s: f64,
    k_s: f64,
    d_s: f64,
    r: f64,
    T_inf: f64,
    R: f64,
    P_atm: f64,
    e1: f64,
    H_I: f64,
    L_p: f64,
    eta_base: f64,
    eta_gain: f64,
    actuator_lag_s: f64,
    bulk_tau_s: f64,
    bulk_k_per_w: f64,
    bulk_flow_exponent: f64,
    holder_tau_s: f64,
    holder_k_per_w: f64,
    holder_flow_exponent: f64,
    dead_time_s: f64,
    power_sat_w: f64,
    power_sat_slope_w_per_slm: f64,
    power_sat_width_w: f64,
    ts_offset_c: f64,
    warmup_tau_s: f64,
    warmup_ts_offset_c: f64,
    warmup_slow_gain: f64,
}

impl Default for PlantTable {
    fn default() -> Self {
        PlantModel::default().table()
    }
}

impl From<PlantModel> for PlantTable {
    fn from(m: PlantModel) -> Self {
        m.table()
    }
}

impl TryFrom<PlantTable> for PlantModel {
    type Error = String;
    fn try_from(t: PlantTable) -> Result<Self, String> {
        let model = Self::from_table(&t);
        model
            .validate()
            .map_err(|(key, value, rule)| format!("{key} = {value} is not physical: {rule}"))?;
        Ok(model)
    }
}

/// The distances the model is used at, mm (the operating region's 2–7 mm): η must stay a
/// fraction over them.
const DISTANCE_SPAN_MM: (f64, f64) = (2.0, 7.0);

/// The highest flow a jet is run at, slm (Table I's 6, the lab's 7.5, with a margin): the
/// saturation power must stay positive up to it.
const FLOW_SPAN_SLM: f64 = 10.0;

impl PlantModel {
    /// Reads a plant file (see the module documentation), its `base` resolved
    /// ([`read_plant_file`]).
    pub fn load(path: &Path) -> Result<Self, PlantFileError> {
        Self::from_toml(&read_plant_file(path)?, &path.display().to_string())
    }

    /// Reads the TOML text of a plant file; `origin` names it in errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, PlantFileError> {
        let syntax = |e: toml::de::Error| PlantFileError::Syntax {
            path: origin.to_owned(),
            reason: e.to_string(),
        };
        // The jet's own keys (its outputs and limits) are `JetSpec`'s to read.
        let mut all: toml::Table = toml::from_str(text).map_err(syntax)?;
        if all.contains_key(BASE_KEY) {
            return Err(PlantFileError::Syntax {
                path: origin.to_owned(),
                reason: format!(
                    "{BASE_KEY} names a file relative to this one: read it with PlantModel::load"
                ),
            });
        }
        all.retain(|k, _| {
            !crate::jet::JET_KEYS.contains(&k) && !crate::scenario::SCENARIO_KEYS.contains(&k)
        });
        let table: PlantTable = all.try_into().map_err(syntax)?;
        let model = Self::from_table(&table);
        model
            .validate()
            .map_err(|(key, value, rule)| PlantFileError::NonPhysical {
                path: origin.to_owned(),
                key,
                value,
                rule,
            })?;
        Ok(model)
    }

    /// The model as the flat table of a plant file, for metadata and for writing one out.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::to_value(self).expect("plain numbers serialise")
    }

    /// Whether this is the built-in model.
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }

    fn table(&self) -> PlantTable {
        let c = &self.constants;
        PlantTable {
            cp: c.cp,
            Mw: c.Mw,
            rho_s: c.rho_s,
            cp_s: c.cp_s,
            k_s: c.k_s,
            d_s: c.d_s,
            r: c.r,
            T_inf: c.T_inf,
            R: c.R,
            P_atm: c.P_atm,
            e1: c.e1,
            H_I: c.H_I,
            L_p: c.L_p,
            eta_base: c.eta_base,
            eta_gain: c.eta_gain,
            actuator_lag_s: self.actuator_lag_s,
            bulk_tau_s: self.bulk.tau_s,
            bulk_k_per_w: self.bulk.k_per_w,
            bulk_flow_exponent: self.bulk.flow_exponent,
            holder_tau_s: self.holder.tau_s,
            holder_k_per_w: self.holder.k_per_w,
            holder_flow_exponent: self.holder.flow_exponent,
            dead_time_s: self.dead_time_s,
            power_sat_w: self.power_saturation.power_w,
            power_sat_slope_w_per_slm: self.power_saturation.slope_w_per_slm,
            power_sat_width_w: self.power_saturation.width_w,
            ts_offset_c: self.ts_offset_c,
            warmup_tau_s: self.warmup.tau_s,
            warmup_ts_offset_c: self.warmup.ts_offset_c,
            warmup_slow_gain: self.warmup.slow_gain,
        }
    }

    fn from_table(t: &PlantTable) -> Self {
        Self {
            constants: Constants {
                cp: t.cp,
                Mw: t.Mw,
                rho_s: t.rho_s,
                cp_s: t.cp_s,
                k_s: t.k_s,
                d_s: t.d_s,
                r: t.r,
                T_inf: t.T_inf,
                R: t.R,
                P_atm: t.P_atm,
                e1: t.e1,
                H_I: t.H_I,
                L_p: t.L_p,
                eta_base: t.eta_base,
                eta_gain: t.eta_gain,
            },
            actuator_lag_s: t.actuator_lag_s,
            bulk: SlowMode {
                tau_s: t.bulk_tau_s,
                k_per_w: t.bulk_k_per_w,
                flow_exponent: t.bulk_flow_exponent,
            },
            holder: SlowMode {
                tau_s: t.holder_tau_s,
                k_per_w: t.holder_k_per_w,
                flow_exponent: t.holder_flow_exponent,
            },
            dead_time_s: t.dead_time_s,
            power_saturation: PowerSaturation {
                power_w: t.power_sat_w,
                slope_w_per_slm: t.power_sat_slope_w_per_slm,
                width_w: t.power_sat_width_w,
            },
            ts_offset_c: t.ts_offset_c,
            warmup: WarmupDrift {
                tau_s: t.warmup_tau_s,
                ts_offset_c: t.warmup_ts_offset_c,
                slow_gain: t.warmup_slow_gain,
            },
        }
    }

    /// The jet as it is `elapsed_s` seconds after switch-on: this model with what is left of
    /// the warm-up drift folded into its Ts offset and its slow gains, and no drift of its own.
    /// Without a drift, this model.
    pub fn warmed_for(&self, elapsed_s: f64) -> Self {
        let w = self.warmup;
        if !w.is_on() {
            return *self;
        }
        let left = w.remaining(elapsed_s);
        let gain = 1.0 + (w.slow_gain - 1.0) * left;
        let mut now = *self;
        now.bulk.k_per_w *= gain;
        now.holder.k_per_w *= gain;
        now.ts_offset_c += w.ts_offset_c * left;
        now.warmup = WarmupDrift::default();
        now
    }

    /// Checks every value against its physical range; the error is (key, value, rule).
    pub fn validate(&self) -> Result<(), (&'static str, f64, &'static str)> {
        let c = &self.constants;
        let positive = [
            ("cp", c.cp),
            ("Mw", c.Mw),
            ("rho_s", c.rho_s),
            ("cp_s", c.cp_s),
            ("k_s", c.k_s),
            ("d_s", c.d_s),
            ("r", c.r),
            ("R", c.R),
            ("P_atm", c.P_atm),
            ("H_I", c.H_I),
            ("L_p", c.L_p),
            ("eta_base", c.eta_base),
        ];
        for (key, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err((key, v, "must be a finite number > 0"));
            }
        }
        // Ambient between −50 and 100 °C: a room, not a furnace or a cryostat.
        if !(c.T_inf.is_finite() && (223.0..=373.0).contains(&c.T_inf)) {
            return Err((
                "T_inf",
                c.T_inf,
                "must be an ambient temperature, 223–373 K",
            ));
        }
        if !(c.e1.is_finite() && c.e1 > 0.0 && c.e1 <= 1.0) {
            return Err(("e1", c.e1, "must be in (0, 1]"));
        }
        if !(c.eta_gain.is_finite() && c.eta_gain >= 0.0) {
            return Err(("eta_gain", c.eta_gain, "must be a finite number >= 0"));
        }
        let eta_far = c.eta_base + c.eta_gain * DISTANCE_SPAN_MM.1 / 4.0;
        if eta_far > 1.0 {
            return Err((
                "eta_gain",
                c.eta_gain,
                "with eta_base, the efficiency at 7 mm must not exceed 1",
            ));
        }
        let lag = self.actuator_lag_s;
        if !(lag.is_finite() && (0.0..=60.0).contains(&lag)) {
            return Err(("actuator_lag_s", lag, "must be in [0, 60] s"));
        }
        let slow = [
            (
                &self.bulk,
                ["bulk_tau_s", "bulk_k_per_w", "bulk_flow_exponent"],
            ),
            (
                &self.holder,
                ["holder_tau_s", "holder_k_per_w", "holder_flow_exponent"],
            ),
        ];
        for (m, [tau, k, e]) in slow {
            if !(m.tau_s.is_finite() && (0.0..=36_000.0).contains(&m.tau_s)) {
                return Err((tau, m.tau_s, "must be in [0, 36000] s (0: no such mode)"));
            }
            if !(m.k_per_w.is_finite() && (0.0..=100.0).contains(&m.k_per_w)) {
                return Err((k, m.k_per_w, "must be in [0, 100] K/W"));
            }
            if !(m.flow_exponent.is_finite() && m.flow_exponent.abs() <= 3.0) {
                return Err((e, m.flow_exponent, "must be in [-3, 3]"));
            }
        }
        if self.holder.is_on() && !self.bulk.is_on() {
            return Err((
                "holder_tau_s",
                self.holder.tau_s,
                "a holder mode needs the bulk mode (bulk_tau_s > 0)",
            ));
        }
        let dead = self.dead_time_s;
        if !(dead.is_finite() && (dead == 0.0 || (1e-3..=10.0).contains(&dead))) {
            return Err(("dead_time_s", dead, "must be 0 or in [0.001, 10] s"));
        }
        let s = &self.power_saturation;
        if !(s.power_w.is_finite() && (0.0..=100.0).contains(&s.power_w)) {
            return Err((
                "power_sat_w",
                s.power_w,
                "must be in [0, 100] W (0: no saturation)",
            ));
        }
        if !(s.width_w.is_finite() && s.width_w > 0.0 && s.width_w <= 10.0) {
            return Err(("power_sat_width_w", s.width_w, "must be in (0, 10] W"));
        }
        let slope = s.slope_w_per_slm;
        let limits_positive = [0.0, FLOW_SPAN_SLM].iter().all(|&q| s.limit_w(q) > 0.0);
        if !(slope.is_finite() && (!s.is_on() || limits_positive)) {
            return Err((
                "power_sat_slope_w_per_slm",
                slope,
                "with power_sat_w, the saturation power must stay > 0 over 0-10 slm",
            ));
        }
        if !(self.ts_offset_c.is_finite() && self.ts_offset_c.abs() <= 50.0) {
            return Err(("ts_offset_c", self.ts_offset_c, "must be in [-50, 50] °C"));
        }
        let w = &self.warmup;
        if !(w.tau_s.is_finite() && (0.0..=36_000.0).contains(&w.tau_s)) {
            return Err((
                "warmup_tau_s",
                w.tau_s,
                "must be in [0, 36000] s (0: no warm-up drift)",
            ));
        }
        if !(w.ts_offset_c.is_finite() && w.ts_offset_c.abs() <= 50.0) {
            return Err((
                "warmup_ts_offset_c",
                w.ts_offset_c,
                "must be in [-50, 50] °C",
            ));
        }
        if !(w.slow_gain.is_finite() && w.slow_gain > 0.0 && w.slow_gain <= 10.0) {
            return Err(("warmup_slow_gain", w.slow_gain, "must be in (0, 10]"));
        }
        if !w.is_on() && (w.ts_offset_c != 0.0 || w.slow_gain != 1.0) {
            return Err((
                "warmup_tau_s",
                w.tau_s,
                "a warm-up offset or slow gain needs its time constant (warmup_tau_s > 0)",
            ));
        }
        if w.slow_gain != 1.0 && !self.bulk.is_on() {
            return Err((
                "warmup_slow_gain",
                w.slow_gain,
                "a warm-up slow gain needs the bulk mode (bulk_tau_s > 0)",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::{Inputs, Plant, SAMPLE_TIME_S};

    fn shipped(name: &str) -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("configs/plants")
            .join(name)
    }

    #[test]
    fn the_defaults_file_is_the_built_in_model() {
        let model = PlantModel::load(&shipped("default.toml")).unwrap();
        assert_eq!(model, PlantModel::default());
        // And it spells out every key: a file of the table written back reads the same.
        let text = std::fs::read_to_string(shipped("default.toml")).unwrap();
        for key in PlantModel::default().to_json().as_object().unwrap().keys() {
            assert!(
                text.lines().any(|l| l.starts_with(&format!("{key} "))),
                "default.toml lacks {key}"
            );
        }
        // A plant built from the file steps exactly as the built-in one.
        let u = Inputs {
            power_w: 5.0,
            flow_slm: 2.0,
        };
        let mut a = Plant::at_steady_state(u, 4.0).unwrap();
        let mut b = Plant::new(&model, u, 4.0).unwrap();
        let step = Inputs {
            power_w: 7.0,
            flow_slm: 1.5,
        };
        assert_eq!(
            a.advance(step, 5.0, SAMPLE_TIME_S).unwrap(),
            b.advance(step, 5.0, SAMPLE_TIME_S).unwrap()
        );
    }

    #[test]
    fn unknown_keys_and_non_physical_values_are_refused_by_name() {
        let cases = [
            ("T_inf = 300.0\nbogus = 1.0\n", "bogus"),
            ("k_s = -1.43\n", "k_s"),
            ("d_s = 0.0\n", "d_s"),
            ("e1 = 1.5\n", "e1"),
            ("T_inf = 20.0\n", "T_inf"),
            ("eta_base = 0.9\neta_gain = 0.2\n", "eta_gain"),
            ("actuator_lag_s = -0.1\n", "actuator_lag_s"),
            ("bulk_tau_s = -1.0\n", "bulk_tau_s"),
            ("bulk_k_per_w = -2.0\n", "bulk_k_per_w"),
            ("bulk_flow_exponent = 9.0\n", "bulk_flow_exponent"),
            ("holder_tau_s = 300.0\n", "holder_tau_s"),
            ("bulk_tau_s = 9.0\nholder_k_per_w = nan\n", "holder_k_per_w"),
            ("dead_time_s = -0.5\n", "dead_time_s"),
            ("power_sat_w = -3.0\n", "power_sat_w"),
            ("power_sat_width_w = 0.0\n", "power_sat_width_w"),
            (
                "power_sat_w = 2.8\npower_sat_slope_w_per_slm = 1.0\n",
                "power_sat_slope_w_per_slm",
            ),
            ("ts_offset_c = inf\n", "ts_offset_c"),
            ("warmup_tau_s = -60.0\n", "warmup_tau_s"),
            (
                "warmup_tau_s = 60.0\nwarmup_ts_offset_c = nan\n",
                "warmup_ts_offset_c",
            ),
            (
                "bulk_tau_s = 9.0\nwarmup_tau_s = 60.0\nwarmup_slow_gain = 0.0\n",
                "warmup_slow_gain",
            ),
            ("warmup_ts_offset_c = -2.0\n", "warmup_tau_s"),
            ("warmup_tau_s = 60.0\nwarmup_slow_gain = 0.8\n", "bulk mode"),
            ("base = \"other.toml\"\n", "PlantModel::load"),
            ("cp = \"hot\"\n", "cp"),
            ("cp = nan\n", "cp"),
            ("not toml [", "plant"),
        ];
        for (text, key) in cases {
            let err = PlantModel::from_toml(text, "test plant")
                .unwrap_err()
                .to_string();
            assert!(err.contains(key), "{text:?}: {err}");
        }
        assert!(PlantModel::load(Path::new("no/such/plant.toml")).is_err());
    }

    /// A jet with a drift in its offset only: the state is the warm jet's, so the reported Ts
    /// is the undrifted plant's plus the closed form `offset·e^(−t/τ)` at every sample; with a
    /// slow gain too, it starts at the steady state of the jet at switch-on and ends, after
    /// ten time constants at the same input, at the warm jet's.
    #[test]
    fn a_warm_up_drift_relaxes_to_the_warm_jet() {
        let warm = PlantModel::load(&shipped("calibrated/mesbah-2022.toml")).unwrap();
        let u = Inputs {
            power_w: 2.5,
            flow_slm: 4.0,
        };
        let mut offset_only = warm;
        offset_only.warmup = WarmupDrift {
            tau_s: 30.0,
            ts_offset_c: -2.0,
            slow_gain: 1.0,
        };
        let (mut drifting, mut steady) = (
            Plant::new(&offset_only, u, 4.0).unwrap(),
            Plant::new(&warm, u, 4.0).unwrap(),
        );
        let step = Inputs {
            power_w: 3.5,
            flow_slm: 5.0,
        };
        for k in 1..=120 {
            let a = drifting.advance(step, 4.0, SAMPLE_TIME_S).unwrap();
            let b = steady.advance(step, 4.0, SAMPLE_TIME_S).unwrap();
            let t = k as f64 * SAMPLE_TIME_S;
            let expected = -2.0 * (-t / 30.0).exp();
            assert!(
                ((a.ts_c - b.ts_c) - expected).abs() < 1e-9,
                "t {t}: {a:?} {b:?}"
            );
            assert_eq!(a.tg_c, b.tg_c);
            assert_eq!(drifting.elapsed_s(), t);
        }

        let mut cold = offset_only;
        cold.warmup.slow_gain = 0.7;
        let at_switch_on = cold.warmed_for(0.0);
        assert_eq!(at_switch_on.warmup, WarmupDrift::default());
        assert_eq!(at_switch_on.bulk.k_per_w, 0.7 * warm.bulk.k_per_w);
        assert_eq!(at_switch_on.holder.k_per_w, 0.7 * warm.holder.k_per_w);
        assert_eq!(at_switch_on.ts_offset_c, warm.ts_offset_c - 2.0);
        let mut plant = Plant::new(&cold, u, 4.0).unwrap();
        let start = at_switch_on.steady_state(u, 4.0).unwrap().ts_c;
        assert!((plant.outputs().ts_c - start).abs() < 1e-9);
        let warm_ts = warm.steady_state(u, 4.0).unwrap().ts_c;
        assert!(
            warm_ts - start > 2.5,
            "a colder start: {start} against {warm_ts}"
        );
        // Ten drift constants and more than ten of the holder's (197 s).
        for _ in 0..(2_400.0 / SAMPLE_TIME_S) as usize {
            plant.advance(u, 4.0, SAMPLE_TIME_S).unwrap();
        }
        let end = plant.outputs().ts_c;
        assert!((end - warm_ts).abs() < 0.01, "{end} against {warm_ts}");
    }

    /// `base` merges a file over another, a table key by key, for the constants and the jet's
    /// keys alike; a chain that loops, a base that is missing and a base that is not a path
    /// are refused by name.
    #[test]
    fn a_plant_file_builds_on_its_base() {
        let dir = std::env::temp_dir().join(format!("appj-plant-base-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("sub")).unwrap();
        let write = |name: &str, text: &str| std::fs::write(dir.join(name), text).unwrap();
        write(
            "base.toml",
            "k_s = 1.2\nMw = 0.0003\noutputs = [\"ts_c\"]\n[limits]\npower_w = [1.5, 5.0]\n",
        );
        write(
            "sub/child.toml",
            "base = \"../base.toml\"\nMw = 0.0004\n[limits]\nts_c = [25.0, 60.0]\n",
        );
        let child = dir.join("sub/child.toml");
        let model = PlantModel::load(&child).unwrap();
        assert_eq!(model.constants.k_s, 1.2);
        assert_eq!(model.constants.Mw, 0.0004);
        let jet = crate::jet::JetSpec::load(&child).unwrap();
        assert_eq!(jet.outputs, crate::signals::OutputSet::ts_only());
        assert_eq!(jet.limits.inputs.power_w.max, 5.0);
        assert_eq!(jet.limits.outputs.ts_c.max, 60.0);
        // A file without a base reads as it is.
        let text = std::fs::read_to_string(dir.join("base.toml")).unwrap();
        assert_eq!(read_plant_file(&dir.join("base.toml")).unwrap(), text);

        write("a.toml", "base = \"b.toml\"\n");
        write("b.toml", "base = \"a.toml\"\n");
        let err = PlantModel::load(&dir.join("a.toml"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("chain"), "{err}");
        write("lost.toml", "base = \"nowhere.toml\"\n");
        let err = PlantModel::load(&dir.join("lost.toml"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("nowhere.toml"), "{err}");
        write("number.toml", "base = 3\n");
        let err = crate::jet::JetSpec::load(&dir.join("number.toml"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("base must be the path"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// The jets before their warm-up are their calibrated bases with a drift: the same
    /// constants, outputs, limits and tracking distance (the reference may be the cold jet's).
    #[test]
    fn the_shipped_warm_up_jets_are_their_bases_with_a_drift() {
        let dir = shipped("calibrated/warm-up");
        let files = plant_files_in(&dir).unwrap();
        assert!(files.len() >= 2, "{files:?}");
        for f in files {
            let base = shipped("calibrated").join(f.file_name().unwrap());
            let (cold, warm) = (
                PlantModel::load(&f).unwrap(),
                PlantModel::load(&base).unwrap(),
            );
            assert!(cold.warmup.is_on(), "{f:?}");
            assert_eq!(
                PlantModel {
                    warmup: WarmupDrift::default(),
                    ..cold
                },
                warm
            );
            let spec = |p: &Path| crate::jet::JetSpec::load(p).unwrap();
            assert_eq!(spec(&f), spec(&base));
            let scenario = |p: &Path| crate::scenario::PlantScenario::load(p).unwrap();
            assert_eq!(scenario(&f).distance, scenario(&base).distance);
        }
    }

    #[test]
    fn every_shipped_variant_reads() {
        for entry in std::fs::read_dir(shipped("")).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "toml") {
                PlantModel::load(&path).unwrap_or_else(|e| panic!("{e}"));
            }
        }
    }
}
