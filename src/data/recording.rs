//! A time series recorded sample by sample (JSON lines), so that a recording interrupted at any
//! point (Ctrl-C, a crash, a power cut after the last flush) is a valid series of everything
//! measured so far. `appj identify` writes it; [`super::TimeSeries::load`] reads it.
//!
//! - Line 1: `{"meta": {"sample_time_s": 0.5, "source": …, "generator": …}}`.
//! - Then one line per sample: `{"run_id": 7, "seq": 12, "u": [P, q], "y": [Ts, Tg], "d": d}`
//!   (`"y": [Ts]` when the header's `meta.outputs` is `["ts_c"]`),
//!   optionally with `"supervisor": "…"` when the safety supervisor changed the input.
//!   `seq` is the sequence number of the measurement at the start of the sample's interval
//!   (`u` is the answer to it, `y` the next measurement); a sample whose `seq` does not follow
//!   the previous one, or whose `run_id` differs, starts a new segment (a break).
//! - A last line without its newline (the write a crash cut short) is dropped; any other bad
//!   line is an error that names it.

use super::{TimeSeries, TimeSeriesError, TimeSeriesMeta};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::Path;

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Header {
    meta: TimeSeriesMeta,
}

/// One recorded sample.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordedSample {
    /// The plant run of the measurements (absent from recordings of other tools).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub run_id: Option<u32>,
    /// Sequence number of the measurement at the start of the interval.
    pub seq: u64,
    /// Input held over the interval, `[P W, q slm]`.
    pub u: [f64; 2],
    /// Outputs measured at its end, °C, in the order of the recording's `meta.outputs`:
    /// `[Ts, Tg]`, or `[Ts]` for a jet that measures Ts only.
    pub y: Vec<f64>,
    /// Distance over the interval, mm.
    pub d: f64,
    /// What the safety supervisor did to the input, if anything.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub supervisor: Option<String>,
}

/// Whether `text` is a recording (its first line is a header object with only `meta`).
pub fn is_recording(text: &str) -> bool {
    text.lines()
        .next()
        .is_some_and(|l| serde_json::from_str::<Header>(l).is_ok())
}

/// Parses a recording; `origin` names it in errors. Also returns the number of a last line
/// that was dropped because a write cut it short.
pub fn parse(text: &str, origin: &str) -> Result<(TimeSeries, Option<usize>), TimeSeriesError> {
    let mut lines = text.split_inclusive('\n').enumerate();
    let (_, first) = lines
        .next()
        .ok_or_else(|| TimeSeriesError::Invalid(format!("{origin}: empty recording")))?;
    let header: Header = serde_json::from_str(first).map_err(|error| TimeSeriesError::Parse {
        path: origin.to_owned(),
        error,
    })?;
    let mut ts = TimeSeries {
        meta: header.meta,
        u: Vec::new(),
        y: Vec::new(),
        d: Vec::new(),
        breaks: Vec::new(),
    };
    let mut last: Option<(Option<u32>, u64)> = None;
    let mut dropped = None;
    for (i, line) in lines {
        let complete = line.ends_with('\n');
        if line.trim().is_empty() {
            continue;
        }
        let sample: RecordedSample = match serde_json::from_str(line) {
            Ok(s) => s,
            Err(_) if !complete => {
                dropped = Some(i + 1);
                break;
            }
            Err(e) => {
                return Err(TimeSeriesError::Invalid(format!(
                    "{origin}, line {}: {e}",
                    i + 1
                )))
            }
        };
        let follows = last.is_some_and(|(run, seq)| {
            run == sample.run_id && seq.checked_add(1) == Some(sample.seq)
        });
        if last.is_some() && !follows {
            if last.is_some_and(|(run, seq)| run == sample.run_id && sample.seq <= seq) {
                return Err(TimeSeriesError::Invalid(format!(
                    "{origin}, line {}: seq {} does not increase",
                    i + 1,
                    sample.seq
                )));
            }
            ts.breaks.push(ts.len());
        }
        last = Some((sample.run_id, sample.seq));
        ts.u.push(sample.u);
        ts.y.push(sample.y);
        ts.d.push(sample.d);
    }
    Ok((ts, dropped))
}

/// Writes a recording line by line, flushing each, so that what is on disk is always a valid
/// recording.
#[derive(Debug)]
pub struct RecordingWriter {
    file: std::io::BufWriter<std::fs::File>,
    samples: usize,
}

impl RecordingWriter {
    /// Creates (or truncates) `path` and writes the header.
    pub fn create(path: &Path, meta: &TimeSeriesMeta) -> Result<Self, TimeSeriesError> {
        let io = |error| TimeSeriesError::Io {
            path: path.display().to_string(),
            error,
        };
        if let Some(parent) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(io)?;
        }
        let file = std::fs::File::create(path).map_err(io)?;
        let mut w = Self {
            file: std::io::BufWriter::new(file),
            samples: 0,
        };
        let header = Header { meta: meta.clone() };
        w.line(&serde_json::to_string(&header).expect("plain data serialises"))
            .map_err(io)?;
        Ok(w)
    }

    /// Appends one sample and flushes it to the file.
    pub fn append(&mut self, sample: &RecordedSample) -> std::io::Result<()> {
        let text = serde_json::to_string(sample).expect("plain data serialises");
        self.line(&text)?;
        self.samples += 1;
        Ok(())
    }

    /// Samples written.
    pub fn samples(&self) -> usize {
        self.samples
    }

    /// Flushes and asks the operating system to put the file on disk.
    pub fn finish(mut self) -> std::io::Result<()> {
        self.file.flush()?;
        self.file.get_ref().sync_all()
    }

    fn line(&mut self, text: &str) -> std::io::Result<()> {
        self.file.write_all(text.as_bytes())?;
        self.file.write_all(b"\n")?;
        self.file.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn meta() -> TimeSeriesMeta {
        TimeSeriesMeta {
            sample_time_s: 0.5,
            source: "test".into(),
            generator: serde_json::Value::Null,
            outputs: Default::default(),
        }
    }

    fn sample(run: u32, seq: u64) -> RecordedSample {
        RecordedSample {
            run_id: Some(run),
            seq,
            u: [3.0, 3.0],
            y: vec![30.0 + seq as f64, 50.0],
            d: 4.0,
            supervisor: None,
        }
    }

    #[test]
    fn a_recording_reads_back_with_its_gaps_as_breaks() {
        let dir = std::env::temp_dir().join(format!("appj-rec-{}", std::process::id()));
        let path = dir.join("rec.jsonl");
        let mut w = RecordingWriter::create(&path, &meta()).unwrap();
        // seq 3 lost on the network; then the plant restarts (a new run, seq from 0).
        for s in [
            sample(1, 0),
            sample(1, 1),
            sample(1, 2),
            sample(1, 4),
            sample(1, 5),
        ] {
            w.append(&s).unwrap();
        }
        for seq in 0..3 {
            w.append(&sample(2, seq)).unwrap();
        }
        assert_eq!(w.samples(), 8);
        // Read while still open: everything appended is on disk.
        let ts = TimeSeries::load(&path).unwrap();
        assert_eq!(ts.len(), 8);
        assert_eq!(ts.breaks, vec![3, 5]);
        assert_eq!(ts.y[3][0], 34.0);
        w.finish().unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_line_cut_short_at_the_end_is_dropped_and_one_in_the_middle_is_an_error() {
        let head = serde_json::to_string(&Header { meta: meta() }).unwrap();
        let line = |s: &RecordedSample| serde_json::to_string(s).unwrap();
        let (a, b) = (line(&sample(1, 0)), line(&sample(1, 1)));
        let cut = format!("{head}\n{a}\n{}", &b[..b.len() / 2]);
        let (ts, dropped) = parse(&cut, "cut").unwrap();
        assert_eq!((ts.len(), dropped), (1, Some(3)));
        let broken = format!("{head}\n{}\n{b}\n", &a[..a.len() / 2]);
        let err = parse(&broken, "broken").unwrap_err().to_string();
        assert!(err.contains("line 2"), "{err}");
        let backwards = format!("{head}\n{b}\n{a}\n");
        assert!(parse(&backwards, "backwards").is_err());
        let unknown = format!("{head}\n{}\n", a.replace("\"seq\"", "\"extra\":1,\"seq\""));
        assert!(parse(&unknown, "unknown").is_err());
    }

    /// A recording of a Ts-only jet: one output per sample, read back as a Ts-only series;
    /// a sample with two outputs under a Ts-only header is refused.
    #[test]
    fn a_ts_only_recording_reads_back_with_one_output() {
        let dir = std::env::temp_dir().join(format!("appj-rec-ts-{}", std::process::id()));
        let path = dir.join("rec.jsonl");
        let ts_meta = TimeSeriesMeta {
            outputs: crate::signals::OutputSet::ts_only(),
            ..meta()
        };
        let mut w = RecordingWriter::create(&path, &ts_meta).unwrap();
        for seq in 0..3 {
            let s = RecordedSample {
                y: vec![30.0 + seq as f64],
                ..sample(1, seq)
            };
            w.append(&s).unwrap();
        }
        w.finish().unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.contains("\"outputs\":[\"ts_c\"]"), "{text}");
        assert!(text.contains("\"y\":[31.0]"), "{text}");
        let ts = TimeSeries::load(&path).unwrap();
        assert_eq!(ts.meta.outputs, crate::signals::OutputSet::ts_only());
        assert_eq!(ts.y, vec![vec![30.0], vec![31.0], vec![32.0]]);
        let mut w = RecordingWriter::create(&path, &ts_meta).unwrap();
        w.append(&sample(1, 0)).unwrap();
        w.finish().unwrap();
        let err = TimeSeries::load(&path).unwrap_err().to_string();
        assert!(err.contains("2 outputs") && err.contains("ts_c"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
