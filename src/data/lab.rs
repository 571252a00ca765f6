//! A lab's CSV recording as a [`TimeSeries`]: a column map, the sampling read from a time
//! column or declared, irregular sampling refused or resampled, the source's row convention,
//! time gaps kept as breaks.
//!
//! The defaults read the recordings of the lab's real jet (`shared/real-appj/`): columns
//! `t_s`, `power_w`, `flow_slm`, `ts_c`, and `distance_mm` and `tg_c` where present; row k's
//! outputs are measured, then row k's inputs are sent, so they act from row k+1 on
//! ([`RowConvention::NextRow`]).
//!
//! **Conversion.** The rows are read as samples of continuous signals: under
//! [`RowConvention::NextRow`] the inputs of row k are held from row k's time to row k+1's
//! (under [`RowConvention::SameRow`], from row k−1's time to row k's), the outputs are measured
//! at the row's time, the distance is held like the inputs. Sample j of the series then holds
//! the inputs and distance in force at grid time τ_j and the outputs measured at τ_{j+1}, the
//! convention of [`TimeSeries`]. Without resampling the grid is the rows themselves, so nothing
//! is interpolated: sample j is row j's inputs and row j+1's outputs. With
//! [`LabCsvOptions::resample_s`] the grid is every `resample_s` seconds from each segment's
//! first row; the inputs and distance are those in force at τ_j (zero-order hold: the last row
//! at or before it) and the outputs are interpolated linearly between the two rows around
//! τ_{j+1}.
//!
//! **Checks.** A missing column, an empty or non-numeric cell, a non-finite value, and a time
//! that goes backwards or stands still are refused with the file's line number. Intervals that
//! differ from the sample time by more than [`LabCsvOptions::jitter`] (relative) are irregular
//! sampling: refused, naming the first rows, unless the file is resampled. An interval longer
//! than [`LabCsvOptions::gap_factor`] sample times is a gap: the series breaks there (no
//! window of any model spans it). Reading returns the whole series or an error, never part.
//!
//! Options come from a small TOML file (`appj … --lab-map FILE`, or `FILE.lab.toml` beside
//! `FILE.csv`; see [`LabCsvOptions::for_file`]); every key is optional:
//!
//! ```toml
//! sample_time_s = 1.0        # declared; otherwise read from the time column
//! resample_s = 0.5           # resample to this period (irregular files)
//! distance_mm = 4.0          # when the file has no distance column
//! inputs_act = "next_row"    # or "same_row"
//! outputs = ["ts_c"]         # otherwise Ts, and Tg where the file has its column with a
//!                            # value in it (`appj monitor --record` of a Ts-only jet leaves
//!                            # every tg_c cell empty: Ts only)
//! start_s = 30.0             # rows before this time are left out (e.g. before ignition)
//! [columns]
//! time = "t_s"
//! power = "power_w"
//! ```

use super::{TimeSeries, TimeSeriesError, TimeSeriesMeta};
use crate::signals::{OutputSet, OutputSignal};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// When the inputs of a row act.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RowConvention {
    /// Row k's outputs are measured, then row k's inputs are sent: they act from row k+1 on
    /// (the lab's loggers, and `shared/real-appj/`).
    #[default]
    NextRow,
    /// Row k's outputs are measured at the end of the interval over which row k's inputs acted
    /// (a simulator's convention).
    SameRow,
}

/// The names of a lab file's columns.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ColumnMap {
    /// Time, s (optional when the sample time is declared).
    pub time: String,
    /// Power setpoint, W.
    pub power: String,
    /// Helium flow, slm.
    pub flow: String,
    /// Surface temperature, °C.
    pub ts: String,
    /// Gas temperature, °C (read where the output set has Tg).
    pub tg: String,
    /// Emission intensity, a.u. (read where the output set has it).
    pub intensity: String,
    /// Tip-to-surface distance, mm (optional when declared).
    pub distance: String,
}

impl Default for ColumnMap {
    /// The names of `shared/real-appj/`.
    fn default() -> Self {
        Self {
            time: "t_s".into(),
            power: "power_w".into(),
            flow: "flow_slm".into(),
            ts: "ts_c".into(),
            tg: "tg_c".into(),
            intensity: "intensity_au".into(),
            distance: "distance_mm".into(),
        }
    }
}

impl ColumnMap {
    fn output(&self, s: OutputSignal) -> &str {
        match s {
            OutputSignal::Ts => &self.ts,
            OutputSignal::Tg => &self.tg,
            OutputSignal::Intensity => &self.intensity,
        }
    }
}

/// How a lab CSV file becomes a time series. Every field has a default that reads
/// `shared/real-appj/` (but the distance, which only the 2019 file records).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LabCsvOptions {
    /// The column names.
    pub columns: ColumnMap,
    /// The sample time, s; `None` reads it from the time column (the median interval).
    pub sample_time_s: Option<f64>,
    /// Resample every segment to this period, s; `None` refuses irregular sampling.
    pub resample_s: Option<f64>,
    /// When a row's inputs act.
    pub inputs_act: RowConvention,
    /// The distance of the whole recording, mm, for a file without a distance column.
    pub distance_mm: Option<f64>,
    /// The outputs to read; `None` reads Ts, and Tg where the file has its column.
    pub outputs: Option<OutputSet>,
    /// Largest relative deviation of an interval from the sample time that is still regular.
    pub jitter: f64,
    /// An interval longer than this many sample times is a gap (a break of the series).
    pub gap_factor: f64,
    /// Rows before this time, s, are left out.
    pub start_s: Option<f64>,
    /// Rows after this time, s, are left out.
    pub end_s: Option<f64>,
}

impl Default for LabCsvOptions {
    fn default() -> Self {
        Self {
            columns: ColumnMap::default(),
            sample_time_s: None,
            resample_s: None,
            inputs_act: RowConvention::NextRow,
            distance_mm: None,
            outputs: None,
            jitter: 0.05,
            gap_factor: 3.0,
            start_s: None,
            end_s: None,
        }
    }
}

/// Options given on a command line (`appj --lab-map FILE --resample S --distance-mm D`), which
/// take precedence over a file's `.lab.toml`. Set once per process: they are the user's word for
/// every lab file the command reads, wherever in the code that happens.
static COMMAND_LINE: OnceLock<CommandLineOptions> = OnceLock::new();

/// The lab-file options of a command line; each `None` leaves the file's or the default value.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CommandLineOptions {
    /// A TOML file of [`LabCsvOptions`], in place of any `.lab.toml` beside the data.
    pub map: Option<PathBuf>,
    /// [`LabCsvOptions::resample_s`].
    pub resample_s: Option<f64>,
    /// [`LabCsvOptions::distance_mm`].
    pub distance_mm: Option<f64>,
}

/// Sets the command line's lab-file options for the rest of the process; a second call is
/// refused (returns `false`), so that no file is read with one set and another with a second.
pub fn set_command_line_options(o: CommandLineOptions) -> bool {
    COMMAND_LINE.set(o).is_ok()
}

impl LabCsvOptions {
    /// Reads options from a TOML file; unknown keys are refused with their name.
    pub fn from_toml_file(path: &Path) -> Result<Self, TimeSeriesError> {
        let text = std::fs::read_to_string(path).map_err(|error| TimeSeriesError::Io {
            path: path.display().to_string(),
            error,
        })?;
        let o: Self = toml::from_str(&text).map_err(|e| {
            TimeSeriesError::Invalid(format!("lab map {}: {}", path.display(), e.message()))
        })?;
        o.validate()
            .map_err(|e| TimeSeriesError::Invalid(format!("lab map {}: {e}", path.display())))?;
        Ok(o)
    }

    /// The options for the lab file `csv`: the command line's map, else `csv` with `.lab.toml`
    /// appended to its stem (`rec.csv` → `rec.lab.toml`) if it exists, else the defaults; then
    /// the command line's `--resample` and `--distance-mm` over them.
    pub fn for_file(csv: &Path) -> Result<Self, TimeSeriesError> {
        let cli = COMMAND_LINE.get().cloned().unwrap_or_default();
        let sidecar = csv.with_extension("lab.toml");
        let mut o = match (&cli.map, sidecar.is_file()) {
            (Some(map), _) => Self::from_toml_file(map)?,
            (None, true) => Self::from_toml_file(&sidecar)?,
            (None, false) => Self::default(),
        };
        if cli.resample_s.is_some() {
            o.resample_s = cli.resample_s;
        }
        if cli.distance_mm.is_some() {
            o.distance_mm = cli.distance_mm;
        }
        o.validate().map_err(TimeSeriesError::Invalid)?;
        Ok(o)
    }

    fn validate(&self) -> Result<(), String> {
        let positive = |name: &str, x: Option<f64>| match x {
            Some(v) if !(v.is_finite() && v > 0.0) => Err(format!("{name} = {v} must be > 0")),
            _ => Ok(()),
        };
        positive("sample_time_s", self.sample_time_s)?;
        positive("resample_s", self.resample_s)?;
        positive("distance_mm", self.distance_mm)?;
        if !(self.jitter.is_finite() && self.jitter >= 0.0 && self.jitter < 0.5) {
            return Err(format!("jitter = {} must lie in [0, 0.5)", self.jitter));
        }
        if !(self.gap_factor.is_finite() && self.gap_factor > 1.0 + self.jitter) {
            return Err(format!(
                "gap_factor = {} must exceed 1 + jitter",
                self.gap_factor
            ));
        }
        Ok(())
    }
}

/// Reads the lab CSV file `path` with `options` (see the module's documentation).
pub fn read(path: &Path, options: &LabCsvOptions) -> Result<TimeSeries, TimeSeriesError> {
    let p = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|error| TimeSeriesError::Io {
        path: p.clone(),
        error,
    })?;
    parse(&text, &p, options)
}

/// The rows of a file: time, inputs, outputs and distance, each with its line number.
struct Rows {
    line: Vec<u64>,
    t: Vec<f64>,
    u: Vec<[f64; 2]>,
    y: Vec<Vec<f64>>,
    d: Vec<f64>,
}

/// Parses the text of a lab CSV file; `origin` names it in errors.
pub fn parse(
    text: &str,
    origin: &str,
    options: &LabCsvOptions,
) -> Result<TimeSeries, TimeSeriesError> {
    options
        .validate()
        .map_err(|e| TimeSeriesError::Invalid(format!("{origin}: {e}")))?;
    let invalid = |msg: String| TimeSeriesError::Invalid(format!("{origin}: {msg}"));
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_reader(text.as_bytes());
    let header = reader
        .headers()
        .map_err(|e| invalid(format!("no header row ({e})")))?
        .clone();
    let find = |name: &str| header.iter().position(|h| h == name);
    let c = &options.columns;
    let require = |what: &str, name: &str| {
        find(name).ok_or_else(|| {
            invalid(format!(
                "no {what} column \"{name}\" (the header has: {})",
                header.iter().collect::<Vec<_>>().join(", ")
            ))
        })
    };
    let records = reader
        .records()
        .enumerate()
        .map(|(k, r)| r.map_err(|e| invalid(format!("line {}: {e}", k + 2))))
        .collect::<Result<Vec<_>, _>>()?;
    // A Tg column with no value in any row (a monitor's recording of a Ts-only jet) is no Tg.
    let tg_column = find(&c.tg).filter(|&i| {
        records
            .iter()
            .any(|r| r.get(i).is_some_and(|cell| !cell.is_empty()))
    });
    let outputs = match &options.outputs {
        Some(set) => set.clone(),
        None if tg_column.is_some() => OutputSet::ts_tg(),
        None => OutputSet::ts_only(),
    };
    let mixed_hint = |name: &str, s: &str| {
        if options.outputs.is_none() && name == c.tg && s.is_empty() {
            " (the file mixes rows with and without Tg: a recording of one jet has Tg in every row or in none)"
        } else {
            ""
        }
    };
    let power = require("power", &c.power)?;
    let flow = require("flow", &c.flow)?;
    let output_cols = outputs
        .signals()
        .iter()
        .map(|&s| require(s.symbol(), c.output(s)))
        .collect::<Result<Vec<_>, _>>()?;
    let time = match (find(&c.time), options.sample_time_s) {
        (Some(i), _) => Some(i),
        (None, Some(_)) => None,
        (None, None) => {
            return Err(invalid(format!(
                "no time column \"{}\" and no declared sample time (sample_time_s in a lab map)",
                c.time
            )))
        }
    };
    let distance = match (find(&c.distance), options.distance_mm) {
        (Some(i), _) => Some(i),
        (None, Some(_)) => None,
        (None, None) => {
            return Err(invalid(format!(
                "no distance column \"{}\": declare the recording's distance (distance_mm in a \
                 lab map beside the file, or --distance-mm)",
                c.distance
            )))
        }
    };

    let mut rows = Rows {
        line: Vec::new(),
        t: Vec::new(),
        u: Vec::new(),
        y: Vec::new(),
        d: Vec::new(),
    };
    for (k, record) in records.iter().enumerate() {
        let line = record.position().map_or(k as u64 + 2, |p| p.line());
        let cell = |i: usize, name: &str| -> Result<f64, TimeSeriesError> {
            let s = record.get(i).unwrap_or("");
            match s.parse::<f64>() {
                Ok(x) if x.is_finite() => Ok(x),
                _ => Err(invalid(format!(
                    "line {line}, column {name}: \"{s}\" is not a finite number{}",
                    mixed_hint(name, s)
                ))),
            }
        };
        let t = match time {
            Some(i) => cell(i, &c.time)?,
            None => k as f64 * options.sample_time_s.expect("declared when no time column"),
        };
        if options.start_s.is_some_and(|s| t < s) || options.end_s.is_some_and(|e| t > e) {
            continue;
        }
        if let Some(&prev) = rows.t.last() {
            if t <= prev {
                return Err(invalid(format!(
                    "line {line}: time {t} s does not come after the row before ({prev} s)"
                )));
            }
        }
        let y = outputs
            .signals()
            .iter()
            .zip(&output_cols)
            .map(|(&s, &i)| cell(i, c.output(s)))
            .collect::<Result<Vec<_>, _>>()?;
        rows.line.push(line);
        rows.t.push(t);
        rows.u.push([cell(power, &c.power)?, cell(flow, &c.flow)?]);
        rows.y.push(y);
        rows.d.push(match distance {
            Some(i) => cell(i, &c.distance)?,
            None => options.distance_mm.expect("declared when no column"),
        });
    }
    if rows.t.len() < 2 {
        return Err(invalid(format!(
            "{} rows (after start_s / end_s): a series needs two at least",
            rows.t.len()
        )));
    }
    if options.inputs_act == RowConvention::SameRow {
        // Row k's inputs acted over the interval that ended at row k: shift them one row
        // earlier so that every row holds the inputs that act after it.
        rows.u.remove(0);
        rows.u.push(*rows.u.last().expect("two rows at least"));
        rows.d.remove(0);
        rows.d.push(*rows.d.last().expect("two rows at least"));
    }
    convert(rows, origin, options, outputs)
}

/// The median of the intervals, s.
fn median_interval(t: &[f64]) -> f64 {
    let mut dt: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
    dt.sort_by(f64::total_cmp);
    dt[dt.len() / 2]
}

fn convert(
    rows: Rows,
    origin: &str,
    options: &LabCsvOptions,
    outputs: OutputSet,
) -> Result<TimeSeries, TimeSeriesError> {
    let invalid = |msg: String| TimeSeriesError::Invalid(format!("{origin}: {msg}"));
    let native = options
        .sample_time_s
        .unwrap_or_else(|| median_interval(&rows.t));
    // Segments between gaps; irregular intervals inside them.
    let mut segments: Vec<std::ops::Range<usize>> = Vec::new();
    segments.push(0..0);
    let mut irregular = Vec::new();
    for k in 1..rows.t.len() {
        let dt = rows.t[k] - rows.t[k - 1];
        if dt > options.gap_factor * native {
            segments.last_mut().expect("one at least").end = k;
            segments.push(k..k);
        } else if (dt - native).abs() > options.jitter * native {
            irregular.push(k);
        }
    }
    segments.last_mut().expect("one at least").end = rows.t.len();
    if !irregular.is_empty() && options.resample_s.is_none() {
        let shown: Vec<String> = irregular
            .iter()
            .take(5)
            .map(|&k| {
                format!(
                    "line {} ({} s after line {})",
                    rows.line[k],
                    rows.t[k] - rows.t[k - 1],
                    rows.line[k - 1]
                )
            })
            .collect();
        return Err(invalid(format!(
            "irregular sampling: {} of {} intervals differ from {native} s by more than {} %, \
             first at {}; resample it (--resample S, or resample_s in a lab map)",
            irregular.len(),
            rows.t.len() - 1,
            options.jitter * 100.0,
            shown.join(", ")
        )));
    }
    let sample_time_s = options.resample_s.unwrap_or(native);
    let mut ts = TimeSeries {
        meta: TimeSeriesMeta {
            sample_time_s,
            source: format!("lab CSV {origin}"),
            generator: serde_json::json!({
                "lab_csv": {
                    "file": origin,
                    "rows": rows.t.len(),
                    "native_sample_time_s": native,
                    "resampled": options.resample_s.is_some(),
                    "options": options,
                }
            }),
            outputs,
        },
        u: Vec::new(),
        y: Vec::new(),
        d: Vec::new(),
        breaks: Vec::new(),
    };
    for seg in segments {
        let start = ts.len();
        match options.resample_s {
            None => {
                for k in seg.start..seg.end.saturating_sub(1) {
                    ts.u.push(rows.u[k]);
                    ts.y.push(rows.y[k + 1].clone());
                    ts.d.push(rows.d[k]);
                }
            }
            Some(h) => resample_segment(&rows, seg, h, &mut ts),
        }
        if ts.len() > start && start > 0 {
            ts.breaks.push(start);
        }
    }
    if ts.len() < 2 {
        return Err(invalid(format!(
            "{} samples after conversion: too short",
            ts.len()
        )));
    }
    ts.validate()?;
    Ok(ts)
}

/// Appends the samples of rows `seg` on a grid of period `h` from the segment's first row.
fn resample_segment(rows: &Rows, seg: std::ops::Range<usize>, h: f64, ts: &mut TimeSeries) {
    if seg.len() < 2 {
        return;
    }
    let t0 = rows.t[seg.start];
    let t_end = rows.t[seg.end - 1];
    // The row in force at time t (the last at or before it), searched from `from` on.
    let mut held = seg.start;
    let mut around = seg.start;
    for j in 0.. {
        let tau = t0 + j as f64 * h;
        let tau_next = t0 + (j + 1) as f64 * h;
        // A little slack, so that rounding does not drop the last grid point on a row.
        if tau_next > t_end + 1e-9 * h {
            break;
        }
        while held + 1 < seg.end && rows.t[held + 1] <= tau + 1e-9 * h {
            held += 1;
        }
        while around + 2 < seg.end && rows.t[around + 1] < tau_next {
            around += 1;
        }
        let (ta, tb) = (rows.t[around], rows.t[around + 1]);
        let w = ((tau_next - ta) / (tb - ta)).clamp(0.0, 1.0);
        let y = rows.y[around]
            .iter()
            .zip(&rows.y[around + 1])
            .map(|(a, b)| a + w * (b - a))
            .collect();
        ts.u.push(rows.u[held]);
        ts.y.push(y);
        ts.d.push(rows.d[held]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn opts() -> LabCsvOptions {
        LabCsvOptions {
            distance_mm: Some(4.0),
            ..LabCsvOptions::default()
        }
    }

    const REGULAR: &str = "t_s,power_w,flow_slm,ts_c,intensity_au\n\
        0.0,2.0,3.0,30.0,1\n\
        0.5,2.5,3.0,30.5,1\n\
        1.0,3.0,4.0,31.0,1\n\
        1.5,3.0,4.0,31.5,1\n";

    #[test]
    fn next_row_inputs_act_on_the_following_outputs() {
        let ts = parse(REGULAR, "r.csv", &opts()).unwrap();
        assert_eq!(ts.meta.sample_time_s, 0.5);
        assert_eq!(ts.meta.outputs, OutputSet::ts_only());
        assert_eq!(ts.len(), 3);
        assert_eq!(ts.u, vec![[2.0, 3.0], [2.5, 3.0], [3.0, 4.0]]);
        assert_eq!(ts.y, vec![vec![30.5], vec![31.0], vec![31.5]]);
        assert_eq!(ts.d, vec![4.0; 3]);
        let same = LabCsvOptions {
            inputs_act: RowConvention::SameRow,
            ..opts()
        };
        let ts = parse(REGULAR, "r.csv", &same).unwrap();
        assert_eq!(ts.u, vec![[2.5, 3.0], [3.0, 4.0], [3.0, 4.0]]);
        assert_eq!(ts.y, vec![vec![30.5], vec![31.0], vec![31.5]]);
    }

    #[test]
    fn tg_is_read_where_the_file_has_it_and_never_invented() {
        let text = "t_s,power_w,flow_slm,ts_c,tg_c\n0,2,3,30,50\n1,2,3,31,51\n2,2,3,32,52\n";
        let ts = parse(text, "g.csv", &opts()).unwrap();
        assert_eq!(ts.meta.outputs, OutputSet::ts_tg());
        assert_eq!(ts.y[0], vec![31.0, 51.0]);
        let only_ts = LabCsvOptions {
            outputs: Some(OutputSet::ts_tg()),
            ..opts()
        };
        let err = parse(REGULAR, "r.csv", &only_ts).unwrap_err().to_string();
        assert!(err.contains("no Tg column \"tg_c\""), "{err}");
    }

    #[test]
    fn bad_files_are_refused_with_the_line() {
        let cases = [
            (
                "t_s,power_w,ts_c\n0,1,2\n1,1,2\n",
                "no flow column \"flow_slm\"",
            ),
            (
                "t_s,power_w,flow_slm,ts_c\n0,1,2,30\n0.5,1,x,30\n",
                "line 3, column flow_slm: \"x\"",
            ),
            (
                "t_s,power_w,flow_slm,ts_c\n0,1,2,30\n0.5,1,2,\n",
                "line 3, column ts_c: \"\"",
            ),
            (
                "t_s,power_w,flow_slm,ts_c\n0,1,2,30\n0.5,1,2,NaN\n",
                "line 3, column ts_c",
            ),
            (
                "t_s,power_w,flow_slm,ts_c\n0,1,2,30\n0.5,1,2,30\n0.4,1,2,30\n",
                "line 4: time 0.4 s does not come after",
            ),
            ("t_s,power_w,flow_slm,ts_c\n0,1,2,30\n", "1 rows"),
        ];
        for (text, expected) in cases {
            let err = parse(text, "bad.csv", &opts()).unwrap_err().to_string();
            assert!(err.contains(expected), "{expected:?} not in {err:?}");
        }
        let no_distance = parse(REGULAR, "r.csv", &LabCsvOptions::default()).unwrap_err();
        assert!(no_distance
            .to_string()
            .contains("declare the recording's distance"));
    }

    #[test]
    fn irregular_sampling_is_refused_by_row_or_resampled() {
        let text = "t_s,power_w,flow_slm,ts_c\n0,2,3,30\n1,2,3,31\n3,4,3,33\n4,4,3,34\n5,4,3,35\n";
        let err = parse(text, "j.csv", &opts()).unwrap_err().to_string();
        assert!(
            err.contains("irregular sampling: 1 of 4") && err.contains("line 4 (2 s after line 3)"),
            "{err}"
        );
        let resampled = LabCsvOptions {
            resample_s: Some(0.5),
            ..opts()
        };
        let ts = parse(text, "j.csv", &resampled).unwrap();
        assert_eq!(ts.meta.sample_time_s, 0.5);
        // Grid 0, 0.5, …, 4.5 (the last sample's output at 5.0 s).
        assert_eq!(ts.len(), 10);
        // Inputs held from the row at or before τ_j: 2 W until 3 s, 4 W from then on.
        let p: Vec<f64> = ts.u.iter().map(|u| u[0]).collect();
        assert_eq!(p, vec![2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 4.0, 4.0, 4.0, 4.0]);
        // Outputs interpolated at τ_{j+1}: 30.5 at 0.5 s, 32 at 2 s (between 31 at 1 s and 33 at 3 s).
        assert!((ts.y[0][0] - 30.5).abs() < 1e-12 && (ts.y[3][0] - 32.0).abs() < 1e-12);
        assert!((ts.y[9][0] - 35.0).abs() < 1e-12);
    }

    #[test]
    fn gaps_are_breaks() {
        let text = "t_s,power_w,flow_slm,ts_c\n0,2,3,30\n1,2,3,31\n2,2,3,32\n10,2,3,40\n11,2,3,41\n12,2,3,42\n";
        let ts = parse(text, "gap.csv", &opts()).unwrap();
        assert_eq!(ts.meta.sample_time_s, 1.0);
        assert_eq!(ts.len(), 4);
        assert_eq!(ts.breaks, vec![2]);
        assert_eq!(ts.y, vec![vec![31.0], vec![32.0], vec![41.0], vec![42.0]]);
    }

    #[test]
    fn declared_sampling_and_window() {
        let text = "power_w,flow_slm,ts_c,distance_mm\n2,3,30,3\n2,3,31,3\n2,3,32,5\n2,3,33,5\n";
        let o = LabCsvOptions {
            sample_time_s: Some(1.0),
            start_s: Some(1.0),
            ..LabCsvOptions::default()
        };
        let ts = parse(text, "n.csv", &o).unwrap();
        assert_eq!(ts.len(), 2);
        assert_eq!(ts.d, vec![3.0, 5.0]);
        assert_eq!(ts.y, vec![vec![32.0], vec![33.0]]);
        let err = LabCsvOptions::from_toml_file(Path::new("/nonexistent.lab.toml")).unwrap_err();
        assert!(err.to_string().contains("/nonexistent.lab.toml"));
        let bad: Result<LabCsvOptions, _> = toml::from_str("resample = 0.5");
        assert!(bad.unwrap_err().to_string().contains("resample"));
    }

    #[test]
    fn a_map_beside_the_file_is_read_wherever_a_recording_is() {
        let dir = std::env::temp_dir().join(format!("appj-lab-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let csv = dir.join("rec.csv");
        std::fs::write(&csv, REGULAR).unwrap();
        // Without a map: no distance column, none declared.
        let err = TimeSeries::load(&csv).unwrap_err().to_string();
        assert!(err.contains("declare the recording's distance"), "{err}");
        std::fs::write(
            dir.join("rec.lab.toml"),
            "distance_mm = 3.0\n[columns]\nts = \"ts_c\"\n",
        )
        .unwrap();
        let ts = TimeSeries::load(&csv).unwrap();
        assert_eq!(ts.d, vec![3.0; 3]);
        assert_eq!(ts.meta.outputs, OutputSet::ts_only());
        std::fs::write(dir.join("rec.lab.toml"), "distance = 3.0\n").unwrap();
        let err = TimeSeries::load(&csv).unwrap_err().to_string();
        assert!(
            err.contains("rec.lab.toml") && err.contains("distance"),
            "{err}"
        );
        std::fs::remove_dir_all(dir).unwrap();
    }
}
