//! `appj monitor`: subscribes to a jet's topics and prints one line per control step (the
//! measurement joined with the setpoint and the statistics record that answer it, by sequence
//! number), optionally recording the same rows as CSV.

use crate::plant::SAMPLE_TIME_S;
use appj_msgs::{decode, topic_key, ControllerStats, JetId, Measurement, Setpoint, Topic};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::future::Future;
use std::io::Write;
use std::time::Duration;

/// What the monitor saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MonitorCounts {
    /// Rows written (one per measurement).
    pub rows: u64,
    /// Setpoints received.
    pub setpoints: u64,
    /// Statistics records received.
    pub stats: u64,
    /// Payloads that did not decode.
    pub malformed: u64,
}

impl MonitorCounts {
    /// The decoded message, or `None` for a payload that did not decode, counted and logged
    /// as malformed `what`.
    fn decoded<T, E: std::fmt::Display>(&mut self, r: Result<T, E>, what: &str) -> Option<T> {
        r.map_err(|e| {
            self.malformed += 1;
            tracing::warn!(error = %e, "malformed {what}");
        })
        .ok()
    }
}

/// The header of the monitor's table.
pub const HEADER: &str =
    "    seq    Ts °C    Tg °C   d mm     P W   q slm  ref °C  step ms  status";

/// The header of the CSV recording; `appj plot` reads these columns by name.
pub const CSV_HEADER: &str =
    "seq,t_s,t_wall_s,ts_c,tg_c,distance_mm,power_w,flow_slm,ts_ref_c,step_ms,solve_ms,iterations,status";

/// One control step as the monitor saw it: a measurement, and what answered it if anything did.
#[derive(Debug, Clone, PartialEq)]
pub struct StepRow {
    /// The measurement.
    pub measurement: Measurement,
    /// Model time, s: 0.5 s per sample from the first measurement seen.
    pub t_s: f64,
    /// Wall time since the first measurement seen (from the times of validity), s.
    pub t_wall_s: f64,
    /// The setpoint answering it.
    pub setpoint: Option<Setpoint>,
    /// The controller's statistics record of the step.
    pub stats: Option<ControllerStats>,
}

impl StepRow {
    /// The row as a line of the monitor's table (see [`HEADER`]).
    pub fn table_line(&self) -> String {
        let m = &self.measurement;
        let opt = |v: Option<f64>, width: usize, digits: usize| {
            v.map_or_else(
                || format!("{:>width$}", "-"),
                |x| format!("{x:>width$.digits$}"),
            )
        };
        let mut line = format!(
            "{:>7} {:>8.3} {:>8.3} {:>6.2} {} {} {} {}",
            m.seq,
            m.ts_c,
            m.tg_c,
            m.distance_mm,
            opt(self.setpoint.as_ref().map(|s| s.power_w), 7, 3),
            opt(self.setpoint.as_ref().map(|s| s.flow_slm), 7, 3),
            opt(self.stats.as_ref().map(|s| s.ts_ref_c), 7, 2),
            opt(self.stats.as_ref().map(|s| s.latency_us as f64 / 1e3), 8, 2),
        );
        let _ = write!(
            line,
            "  {}",
            self.stats.as_ref().map_or("-", |s| s.status.as_str())
        );
        line
    }

    /// The row as a CSV record (see [`CSV_HEADER`]); what did not arrive is left empty.
    pub fn csv_line(&self) -> String {
        let m = &self.measurement;
        let sp = self.setpoint.as_ref();
        let st = self.stats.as_ref();
        let opt = |v: Option<String>| v.unwrap_or_default();
        format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{}",
            m.seq,
            self.t_s,
            format_args!("{:.6}", self.t_wall_s),
            m.ts_c,
            m.tg_c,
            m.distance_mm,
            opt(sp.map(|s| s.power_w.to_string())),
            opt(sp.map(|s| s.flow_slm.to_string())),
            opt(st.map(|s| s.ts_ref_c.to_string())),
            opt(st.map(|s| (s.latency_us as f64 / 1e3).to_string())),
            opt(st.map(|s| (s.solve_us as f64 / 1e3).to_string())),
            opt(st.map(|s| s.iterations.to_string())),
            opt(st.map(|s| s.status.clone())),
        )
    }
}

/// Joins measurements, setpoints and statistics by sequence number.
///
/// A row is complete when both its setpoint and its statistics record have arrived; a row is
/// also released, incomplete, when the measurement after the next one arrives (the controller
/// did not answer it within a period, or is not running). Answers that arrive before their
/// measurement (they travel on other keys) wait for it.
#[derive(Debug, Default)]
pub struct StepJoiner {
    pending: BTreeMap<u64, StepRow>,
    /// Answers that overtook their measurement (they travel on other keys), by its `seq`.
    early: BTreeMap<u64, (Option<Setpoint>, Option<ControllerStats>)>,
    /// Rows below this sequence number have been released: answers to them are late.
    released_below: u64,
    first: Option<(u64, u64)>,
}

impl StepJoiner {
    /// Adds a measurement; returns the rows it completes or releases, oldest first.
    pub fn measurement(&mut self, m: Measurement) -> Vec<StepRow> {
        let (seq0, t0) = *self.first.get_or_insert((m.seq, m.t_valid_ns));
        let seq = m.seq;
        let mut out = self.release_before(seq.saturating_sub(1));
        let (setpoint, stats) = self.early.remove(&seq).unwrap_or_default();
        let row = StepRow {
            t_s: seq.saturating_sub(seq0) as f64 * SAMPLE_TIME_S,
            t_wall_s: m.t_valid_ns.saturating_sub(t0) as f64 * 1e-9,
            measurement: m,
            setpoint,
            stats,
        };
        self.pending.insert(seq, row);
        out.extend(self.take_if_complete(seq));
        out
    }

    /// Adds a setpoint; returns the row it completes (with any older rows), oldest first.
    pub fn setpoint(&mut self, s: Setpoint) -> Vec<StepRow> {
        self.answer(s.answers_seq, |setpoint, _| *setpoint = Some(s))
    }

    /// Adds a statistics record; returns the row it completes (with any older rows), oldest
    /// first.
    pub fn stats(&mut self, s: ControllerStats) -> Vec<StepRow> {
        self.answer(s.seq, |_, stats| *stats = Some(s))
    }

    /// Files an answer to measurement `seq` with its row, or with the early answers if the
    /// measurement has not arrived yet; drops it if that row is already out.
    fn answer(
        &mut self,
        seq: u64,
        file: impl FnOnce(&mut Option<Setpoint>, &mut Option<ControllerStats>),
    ) -> Vec<StepRow> {
        if let Some(row) = self.pending.get_mut(&seq) {
            file(&mut row.setpoint, &mut row.stats);
        } else if seq >= self.released_below {
            let (setpoint, stats) = self.early.entry(seq).or_default();
            file(setpoint, stats);
        } else {
            return Vec::new();
        }
        self.take_if_complete(seq)
    }

    /// Every row still waiting, oldest first.
    pub fn drain(&mut self) -> Vec<StepRow> {
        std::mem::take(&mut self.pending).into_values().collect()
    }

    fn release_before(&mut self, seq: u64) -> Vec<StepRow> {
        self.released_below = self.released_below.max(seq);
        // Answers to measurements that never came are dropped with the rows of their time.
        self.early = self.early.split_off(&self.released_below);
        let later = self.pending.split_off(&seq);
        std::mem::replace(&mut self.pending, later)
            .into_values()
            .collect()
    }

    fn take_if_complete(&mut self, seq: u64) -> Vec<StepRow> {
        let complete = self
            .pending
            .get(&seq)
            .is_some_and(|row| row.setpoint.is_some() && row.stats.is_some());
        if !complete {
            return Vec::new();
        }
        // Rows are written in order, so older incomplete ones go out first, as they are.
        let mut out = self.release_before(seq);
        self.released_below = self.released_below.max(seq + 1);
        out.extend(self.pending.remove(&seq));
        out
    }
}

/// Where the monitor writes: the live table, and optionally a CSV recording.
pub struct MonitorSinks<'a> {
    /// The live table (stdout for `appj monitor`).
    pub table: &'a mut (dyn Write + Send),
    /// The CSV recording, flushed after every row so that nothing is lost when stopped.
    pub record: Option<&'a mut (dyn Write + Send)>,
}

impl MonitorSinks<'_> {
    fn header(&mut self) -> std::io::Result<()> {
        writeln!(self.table, "{HEADER}")?;
        if let Some(r) = self.record.as_mut() {
            writeln!(r, "{CSV_HEADER}")?;
            r.flush()?;
        }
        Ok(())
    }

    fn row(&mut self, row: &StepRow) -> std::io::Result<()> {
        writeln!(self.table, "{}", row.table_line())?;
        self.table.flush()?;
        if let Some(r) = self.record.as_mut() {
            writeln!(r, "{}", row.csv_line())?;
            r.flush()?;
        }
        Ok(())
    }
}

/// How long the monitor waits, after its last counted measurement, for the answer to it.
const LAST_ROW_GRACE: Duration = Duration::from_secs(1);

/// Completes at `deadline`, or never without one.
async fn until(deadline: Option<tokio::time::Instant>) {
    match deadline {
        Some(t) => tokio::time::sleep_until(t).await,
        None => std::future::pending().await,
    }
}

/// Writes a row per measurement of `jet` until `shutdown` completes or `count` rows have been
/// written.
pub async fn run_monitor(
    session: &zenoh::Session,
    jet: &JetId,
    count: Option<u64>,
    mut sinks: MonitorSinks<'_>,
    shutdown: impl Future<Output = ()>,
) -> anyhow::Result<MonitorCounts> {
    let zerr = super::zenoh_error;
    // Answers first: whatever measurement the monitor sees, it also sees what answered it.
    let setpoints = session
        .declare_subscriber(topic_key(jet, Topic::Setpoint))
        .await
        .map_err(zerr)?;
    let stats = session
        .declare_subscriber(topic_key(jet, Topic::Stats))
        .await
        .map_err(zerr)?;
    let measurements = session
        .declare_subscriber(topic_key(jet, Topic::Measurement))
        .await
        .map_err(zerr)?;
    let mut counts = MonitorCounts::default();
    let mut joiner = StepJoiner::default();
    let mut measured = 0u64;
    let write = |rows: Vec<StepRow>, counts: &mut MonitorCounts, sinks: &mut MonitorSinks| {
        for row in rows {
            if count.is_some_and(|n| counts.rows >= n) {
                break;
            }
            sinks.row(&row)?;
            counts.rows += 1;
        }
        std::io::Result::Ok(())
    };
    sinks.header()?;
    // Set once the last counted measurement is in: the time left for its answer.
    let mut grace_end: Option<tokio::time::Instant> = None;
    tokio::pin!(shutdown);
    loop {
        if count.is_some_and(|n| counts.rows >= n) {
            break;
        }
        // Biased towards the answers: when the monitor falls behind, the answer to a
        // measurement is taken before the next measurement, which would release its row.
        tokio::select! {
            biased;
            _ = &mut shutdown => break,
            _ = until(grace_end) => break,
            Ok(sample) = setpoints.recv_async() => {
                let decoded = decode::<Setpoint>(&sample.payload().to_bytes());
                if let Some(s) = counts.decoded(decoded, "setpoint") {
                    counts.setpoints += 1;
                    write(joiner.setpoint(s), &mut counts, &mut sinks)?;
                }
            }
            Ok(sample) = stats.recv_async() => {
                let decoded = ControllerStats::from_json(&sample.payload().to_bytes());
                if let Some(s) = counts.decoded(decoded, "statistics record") {
                    counts.stats += 1;
                    write(joiner.stats(s), &mut counts, &mut sinks)?;
                }
            }
            Ok(sample) = measurements.recv_async() => {
                let decoded = decode::<Measurement>(&sample.payload().to_bytes());
                if let Some(m) = counts.decoded(decoded, "measurement") {
                    measured += 1;
                    write(joiner.measurement(m), &mut counts, &mut sinks)?;
                    if count.is_some_and(|n| measured >= n) {
                        grace_end = Some(tokio::time::Instant::now() + LAST_ROW_GRACE);
                    }
                }
            }
        }
    }
    write(joiner.drain(), &mut counts, &mut sinks)?;
    Ok(counts)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn m(seq: u64) -> Measurement {
        Measurement {
            jet: "j".into(),
            seq,
            t_valid_ns: 1_000_000_000 + seq * 500_000_000,
            ts_c: 30.0 + seq as f64,
            tg_c: 50.0,
            distance_mm: 4.0,
        }
    }

    fn sp(seq: u64) -> Setpoint {
        Setpoint {
            seq: seq + 100,
            answers_seq: seq,
            power_w: 3.0,
            flow_slm: 2.0,
        }
    }

    fn st(seq: u64) -> ControllerStats {
        ControllerStats {
            version: appj_msgs::STATS_SCHEMA_VERSION,
            jet: "j".into(),
            seq,
            latency_us: 1500,
            solve_us: 1200,
            ts_ref_c: 39.0,
            iterations: 3,
            status: "converged".into(),
            fallbacks: 0,
            deadline_misses: 0,
            step_p50_us: 1,
            step_p99_us: 1,
            step_max_us: 1,
        }
    }

    #[test]
    fn rows_join_by_sequence_number() {
        let mut j = StepJoiner::default();
        assert!(j.measurement(m(4)).is_empty());
        assert!(j.setpoint(sp(4)).is_empty());
        let row = j.stats(st(4)).pop().expect("complete row");
        assert_eq!((row.measurement.seq, row.t_s, row.t_wall_s), (4, 0.0, 0.0));
        assert_eq!(row.setpoint.unwrap().answers_seq, 4);
        // An answer may come up to a period late; an unanswered measurement is released by
        // the one after next. Answers to unknown measurements are ignored.
        assert!(j.measurement(m(5)).is_empty());
        assert!(j.setpoint(sp(99)).is_empty());
        assert!(j.measurement(m(6)).is_empty());
        let released = j.measurement(m(7));
        assert_eq!(released.len(), 1);
        assert_eq!(released[0].measurement.seq, 5);
        assert!(released[0].setpoint.is_none() && released[0].stats.is_none());
        let rest = j.drain();
        assert_eq!(rest.len(), 2);
        assert!((rest[0].t_s - 1.0).abs() < 1e-12 && (rest[0].t_wall_s - 1.0).abs() < 1e-9);
    }

    #[test]
    fn answers_that_overtake_their_measurement_are_kept() {
        let mut j = StepJoiner::default();
        assert!(j.setpoint(sp(3)).is_empty());
        assert!(j.stats(st(3)).is_empty());
        let rows = j.measurement(m(3));
        assert_eq!(rows.len(), 1);
        assert!(rows[0].setpoint.is_some() && rows[0].stats.is_some());
        // Late answers to released rows, and early ones whose measurement never comes, go.
        assert!(j.setpoint(sp(2)).is_empty());
        j.setpoint(sp(4));
        j.measurement(m(6));
        assert!(j.early.is_empty(), "{:?}", j.early);
    }

    #[test]
    fn csv_lines_have_one_field_per_header_column() {
        let mut j = StepJoiner::default();
        j.measurement(m(0));
        j.setpoint(sp(0));
        let full = j.stats(st(0)).pop().unwrap();
        j.measurement(m(1));
        let empty = j.drain().pop().unwrap();
        let columns = CSV_HEADER.split(',').count();
        for row in [&full, &empty] {
            assert_eq!(
                row.csv_line().split(',').count(),
                columns,
                "{}",
                row.csv_line()
            );
        }
        assert!(
            full.csv_line().ends_with(",39,1.5,1.2,3,converged"),
            "{}",
            full.csv_line()
        );
        assert!(full.table_line().contains("39.00") && full.table_line().contains("converged"));
        assert!(
            empty.table_line().ends_with("-  -"),
            "{}",
            empty.table_line()
        );
    }
}

/// Figures of a recording (`appj monitor --record`), as `appj summary` prints them.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RecordingSummary {
    /// Rows recorded.
    pub rows: usize,
    /// Rows that no setpoint answered.
    pub unanswered: usize,
    /// Rows per controller status (`converged`, `waiting`, …).
    pub statuses: BTreeMap<String, usize>,
    /// Median receive-to-publish latency, ms.
    pub latency_p50_ms: f64,
    /// 99th percentile of the latency, ms.
    pub latency_p99_ms: f64,
    /// Largest latency, ms.
    pub latency_max_ms: f64,
    /// RMSE of the measured Ts against the reference it was steered to, °C: Ts at sample k
    /// against the reference that the step at k − 1 planned for k, over every k whose previous
    /// step was a solve (not `waiting`, `invalid`, `stale`).
    pub rmse_measured_c: f64,
}

#[derive(Debug, serde::Deserialize)]
struct RecordedRow {
    seq: u64,
    ts_c: f64,
    ts_ref_c: Option<f64>,
    step_ms: Option<f64>,
    status: Option<String>,
    power_w: Option<f64>,
}

/// Reads a recording and computes its [`RecordingSummary`].
pub fn summarize(path: &std::path::Path) -> anyhow::Result<RecordingSummary> {
    let rows: Vec<RecordedRow> = crate::records::read(path, "the recording")?;
    let mut statuses = BTreeMap::new();
    for r in &rows {
        *statuses
            .entry(r.status.clone().unwrap_or_else(|| "-".into()))
            .or_insert(0) += 1;
    }
    let mut latency: Vec<f64> = rows.iter().filter_map(|r| r.step_ms).collect();
    latency.sort_by(f64::total_cmp);
    let quantile = |p: f64| {
        if latency.is_empty() {
            return f64::NAN;
        }
        let i = ((p * latency.len() as f64).ceil() as usize).clamp(1, latency.len()) - 1;
        latency[i]
    };
    let solved = |r: &RecordedRow| {
        r.status
            .as_deref()
            .is_some_and(|s| !matches!(s, "waiting" | "invalid" | "stale"))
    };
    let errors: Vec<f64> = rows
        .windows(2)
        .filter(|w| w[1].seq == w[0].seq + 1 && solved(&w[0]))
        .filter_map(|w| w[0].ts_ref_c.map(|r| w[1].ts_c - r))
        .collect();
    let rmse = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
    Ok(RecordingSummary {
        rows: rows.len(),
        unanswered: rows.iter().filter(|r| r.power_w.is_none()).count(),
        statuses,
        latency_p50_ms: quantile(0.5),
        latency_p99_ms: quantile(0.99),
        latency_max_ms: latency.last().copied().unwrap_or(f64::NAN),
        rmse_measured_c: rmse,
    })
}

#[cfg(test)]
mod summary_tests {
    use super::*;

    #[test]
    fn summary_aligns_each_sample_with_the_reference_planned_for_it() {
        let path = std::env::temp_dir().join(format!("appj-summary-{}.csv", std::process::id()));
        let body = [
            CSV_HEADER,
            "0,0,0,30,50,4,3,3,38,1,0,0,waiting",
            "1,0.5,0.5,37,50,4,3,3,38,2,1,3,converged",
            "2,1,1,38.5,50,4,3,3,40,3,2,3,converged",
            "3,1.5,1.5,39,50,4,,,,,,,",
        ]
        .join("\n");
        std::fs::write(&path, body).unwrap();
        let s = summarize(&path).unwrap();
        std::fs::remove_file(&path).unwrap();
        assert_eq!((s.rows, s.unanswered), (4, 1));
        assert_eq!(s.statuses["converged"], 2);
        assert_eq!((s.latency_p50_ms, s.latency_max_ms), (2.0, 3.0));
        // Errors: Ts(2) − 38 = 0.5 and Ts(3) − 40 = −1 (the waiting step's sample is skipped).
        assert!((s.rmse_measured_c - (1.25f64 / 2.0).sqrt()).abs() < 1e-12);
    }
}
