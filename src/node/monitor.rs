//! `appj monitor`: subscribes to a jet's topics and prints one line per control step (the
//! measurement joined with the setpoint and the statistics record that answer it, by plant run
//! and sequence number), optionally recording the same rows as CSV.
//!
//! A jet that measures Ts only sends measurements without Tg: the table shows `-` and the CSV
//! leaves the `tg_c` cell empty (never a number). Such a recording reads as a Ts-only time
//! series (`crate::data::lab`: a `tg_c` column with every cell empty is no Tg); the monitor
//! flags a recording whose measurements mix the two forms ([`MonitorCounts::mixed_outputs`]),
//! which no time series can hold.

use crate::plant::SAMPLE_TIME_S;
use crate::signals::OutputSet;
use appj_msgs::{
    decode, topic_key, BoardTelemetry, ControllerStats, JetId, Measurement, RunId, Setpoint, Topic,
};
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
    /// Board records received (a lab board's bridge, `appj/{jet}/board`).
    pub board: u64,
    /// Payloads that did not decode.
    pub malformed: u64,
    /// Measurements that carried no Tg (a Ts-only jet).
    pub without_tg: u64,
    /// Measurements whose outputs differ from those of the first measurement seen (Tg present
    /// in one, absent in the other): the recording mixes two jets' forms.
    pub mixed_outputs: u64,
}

/// The outputs a measurement carries: Ts, and Tg when it has one.
pub fn measurement_outputs<J>(m: &Measurement<J>) -> OutputSet {
    if m.tg_c.is_some() {
        OutputSet::ts_tg()
    } else {
        OutputSet::ts_only()
    }
}

/// The outputs of a recording's measurements, as they arrive: fixed by the first, and every
/// later one that differs flagged.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct OutputsSeen {
    first: Option<OutputSet>,
    mixed: u64,
}

impl OutputsSeen {
    /// Notes a measurement; `false` if its outputs differ from the first measurement's.
    pub fn observe<J>(&mut self, m: &Measurement<J>) -> bool {
        let set = measurement_outputs(m);
        let first = self.first.get_or_insert_with(|| set.clone());
        let same = *first == set;
        self.mixed += u64::from(!same);
        same
    }

    /// The outputs of the recording: `None` before any measurement, or when it mixes them.
    pub fn outputs(&self) -> Option<&OutputSet> {
        self.first.as_ref().filter(|_| self.mixed == 0)
    }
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
    "run_id,seq,t_s,t_wall_s,ts_c,tg_c,distance_mm,power_w,flow_slm,ts_ref_c,step_ms,solve_ms,iterations,fallbacks,deadline_misses,status,embedded_power_w,intensity_1,intensity_2";

/// One control step as the monitor saw it: a measurement, and what answered it if anything did.
#[derive(Debug, Clone, PartialEq)]
pub struct StepRow {
    /// The measurement.
    pub measurement: Measurement,
    /// Model time, s: 0.5 s per sample from the first measurement seen, continued across a
    /// restart of the plant.
    pub t_s: f64,
    /// Wall time since the first measurement seen (from the times of validity), s.
    pub t_wall_s: f64,
    /// The setpoint answering it.
    pub setpoint: Option<Setpoint>,
    /// The controller's statistics record of the step.
    pub stats: Option<ControllerStats>,
    /// What a lab board reported with the measurement (`plant-node serial` only).
    pub board: Option<BoardTelemetry>,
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
            "{:>7} {:>8.3} {} {:>6.2} {} {} {} {}",
            m.seq,
            m.ts_c,
            opt(m.tg_c, 8, 3),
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

    /// The row as a CSV record (see [`CSV_HEADER`]); what did not arrive is left empty, and so
    /// is `tg_c` for a jet that does not measure Tg and the board's columns (embedded power,
    /// W; the two intensities, ADC counts) for a jet without a lab board.
    pub fn csv_line(&self) -> String {
        let m = &self.measurement;
        let sp = self.setpoint.as_ref();
        let st = self.stats.as_ref();
        let board = self.board.as_ref();
        let opt = |v: Option<String>| v.unwrap_or_default();
        format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            m.run_id,
            m.seq,
            self.t_s,
            format_args!("{:.6}", self.t_wall_s),
            m.ts_c,
            opt(m.tg_c.map(|tg| tg.to_string())),
            m.distance_mm,
            opt(sp.map(|s| s.power_w.to_string())),
            opt(sp.map(|s| s.flow_slm.to_string())),
            opt(st.map(|s| s.ts_ref_c.to_string())),
            opt(st.map(|s| (s.latency_us as f64 / 1e3).to_string())),
            opt(st.map(|s| (s.solve_us as f64 / 1e3).to_string())),
            opt(st.map(|s| s.iterations.to_string())),
            opt(st.map(|s| s.fallbacks.to_string())),
            opt(st.map(|s| s.deadline_misses.to_string())),
            opt(st.map(|s| s.status.to_string())),
            opt(board
                .and_then(|b| b.embedded_power_w)
                .map(|p| p.to_string())),
            opt(board.map(|b| b.intensity_1.to_string())),
            opt(board.map(|b| b.intensity_2.to_string())),
        )
    }
}

/// Answers that overtook their measurement, kept at most: enough for a few periods of a jet,
/// bounded against a publisher whose measurements never come.
const EARLY_ANSWERS_KEPT: usize = 64;

/// Joins measurements, setpoints and statistics by plant run and sequence number.
///
/// A row is complete when both its setpoint and its statistics record have arrived; a row is
/// also released, incomplete, when the measurement after the next one arrives (the controller
/// did not answer it within a period, or is not running), and every waiting row is released
/// when a measurement of a new plant run arrives. Answers that arrive before their measurement
/// (they travel on other keys) wait for it; answers to another run's measurements are dropped.
#[derive(Debug, Default)]
pub struct StepJoiner {
    /// The run whose rows are being joined.
    run_id: Option<RunId>,
    pending: BTreeMap<u64, StepRow>,
    /// Answers that overtook their measurement (they travel on other keys), by its run and
    /// `seq`.
    early: BTreeMap<(RunId, u64), Answers>,
    /// Whether the current run has a lab board (a board record of it has come): its rows
    /// then wait for their board record too, until the next measurement but one releases
    /// them.
    boarded: bool,
    /// Rows of the current run below this sequence number have been released: answers to them
    /// are late.
    released_below: u64,
    /// Wall time of the first measurement seen, ns since the Unix epoch.
    t0_ns: Option<u64>,
    /// The current run's first sequence number and its model time, s.
    run_start: (u64, f64),
    /// Model time of the last row, s.
    last_t_s: f64,
}

/// What answers one measurement: the controller's setpoint and statistics, and a lab board's
/// record of the same sample.
#[derive(Debug, Default)]
struct Answers {
    setpoint: Option<Setpoint>,
    stats: Option<ControllerStats>,
    board: Option<BoardTelemetry>,
}

impl StepJoiner {
    /// Adds a measurement; returns the rows it completes or releases, oldest first.
    pub fn measurement(&mut self, m: Measurement) -> Vec<StepRow> {
        let t0 = *self.t0_ns.get_or_insert(m.t_valid_ns);
        let seq = m.seq;
        let mut out = Vec::new();
        if self.run_id != Some(m.run_id) {
            out = self.drain();
            let t_start = if self.run_id.is_some() {
                self.last_t_s + SAMPLE_TIME_S
            } else {
                0.0
            };
            self.run_id = Some(m.run_id);
            self.run_start = (seq, t_start);
            self.released_below = 0;
            self.early.retain(|&(run, _), _| run == m.run_id);
            self.boarded = self.early.values().any(|a| a.board.is_some());
        }
        out.extend(self.release_before(seq.saturating_sub(1)));
        let early = self.early.remove(&(m.run_id, seq)).unwrap_or_default();
        let (seq0, t_start) = self.run_start;
        let t_s = t_start + seq.saturating_sub(seq0) as f64 * SAMPLE_TIME_S;
        self.last_t_s = self.last_t_s.max(t_s);
        let row = StepRow {
            t_s,
            t_wall_s: m.t_valid_ns.saturating_sub(t0) as f64 * 1e-9,
            measurement: m,
            setpoint: early.setpoint,
            stats: early.stats,
            board: early.board,
        };
        self.pending.insert(seq, row);
        out.extend(self.take_if_complete(seq));
        out
    }

    /// Adds a setpoint; returns the row it completes (with any older rows), oldest first.
    pub fn setpoint(&mut self, s: Setpoint) -> Vec<StepRow> {
        self.answer(s.run_id, s.answers_seq, |setpoint, _, _| {
            *setpoint = Some(s)
        })
    }

    /// Adds a statistics record; returns the row it completes (with any older rows), oldest
    /// first.
    pub fn stats(&mut self, s: ControllerStats) -> Vec<StepRow> {
        self.answer(s.run_id, s.seq, |_, stats, _| *stats = Some(s))
    }

    /// Adds a lab board's record of a sample; returns the row it completes (with any older
    /// rows), oldest first. From the first of a run on, that run's rows wait for theirs.
    pub fn board(&mut self, b: BoardTelemetry) -> Vec<StepRow> {
        if self.run_id == Some(b.run_id) {
            self.boarded = true;
        }
        self.answer(b.run_id, b.seq, |_, _, board| *board = Some(b))
    }

    /// Files an answer to measurement `seq` of run `run_id` with its row, or with the early
    /// answers if the measurement has not arrived yet; drops it if that row is already out.
    fn answer(
        &mut self,
        run_id: RunId,
        seq: u64,
        file: impl FnOnce(
            &mut Option<Setpoint>,
            &mut Option<ControllerStats>,
            &mut Option<BoardTelemetry>,
        ),
    ) -> Vec<StepRow> {
        let current = self.run_id == Some(run_id);
        if let Some(row) = self.pending.get_mut(&seq).filter(|_| current) {
            file(&mut row.setpoint, &mut row.stats, &mut row.board);
        } else if !current || seq >= self.released_below {
            // Early: its measurement (perhaps the first of a new run) has not arrived yet.
            if self.early.len() >= EARLY_ANSWERS_KEPT && !self.early.contains_key(&(run_id, seq)) {
                self.early.pop_first();
            }
            let early = self.early.entry((run_id, seq)).or_default();
            file(&mut early.setpoint, &mut early.stats, &mut early.board);
            return Vec::new();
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
        let (run, below) = (self.run_id, self.released_below);
        self.early.retain(|&(r, s), _| Some(r) != run || s >= below);
        let later = self.pending.split_off(&seq);
        std::mem::replace(&mut self.pending, later)
            .into_values()
            .collect()
    }

    fn take_if_complete(&mut self, seq: u64) -> Vec<StepRow> {
        let complete = self.pending.get(&seq).is_some_and(|row| {
            row.setpoint.is_some() && row.stats.is_some() && (row.board.is_some() || !self.boarded)
        });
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
    let boards = session
        .declare_subscriber(topic_key(jet, Topic::Board))
        .await
        .map_err(zerr)?;
    let measurements = session
        .declare_subscriber(topic_key(jet, Topic::Measurement))
        .await
        .map_err(zerr)?;
    let mut counts = MonitorCounts::default();
    let mut seen = OutputsSeen::default();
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
            Ok(sample) = boards.recv_async() => {
                let decoded = BoardTelemetry::from_json(&sample.payload().to_bytes());
                if let Some(b) = counts.decoded(decoded, "board record") {
                    counts.board += 1;
                    write(joiner.board(b), &mut counts, &mut sinks)?;
                }
            }
            Ok(sample) = measurements.recv_async() => {
                let decoded = decode::<Measurement>(&sample.payload().to_bytes());
                if let Some(m) = counts.decoded(decoded, "measurement") {
                    measured += 1;
                    counts.without_tg += u64::from(m.tg_c.is_none());
                    if !seen.observe(&m) {
                        if counts.mixed_outputs == 0 {
                            tracing::warn!(
                                seq = m.seq,
                                run_id = m.run_id,
                                outputs = %measurement_outputs(&m),
                                "measurements with and without Tg in one recording: it is no time series of one jet"
                            );
                        }
                        counts.mixed_outputs += 1;
                    }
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
            run_id: RUN,
            seq,
            t_valid_ns: 1_000_000_000 + seq * 500_000_000,
            ts_c: 30.0 + seq as f64,
            tg_c: Some(50.0),
            distance_mm: 4.0,
        }
    }

    const RUN: RunId = 5;

    fn sp(seq: u64) -> Setpoint {
        Setpoint {
            seq: seq + 100,
            run_id: RUN,
            answers_seq: seq,
            controller: 9,
            power_w: 3.0,
            flow_slm: 2.0,
        }
    }

    fn st(seq: u64) -> ControllerStats {
        ControllerStats {
            version: appj_msgs::STATS_SCHEMA_VERSION,
            jet: "j".into(),
            run_id: RUN,
            seq,
            latency_us: 1500,
            solve_us: 1200,
            ts_ref_c: 39.0,
            iterations: 3,
            status: crate::control::StepStatus::Converged,
            fallbacks: 0,
            deadline_misses: 0,
            step_p50_us: 1,
            step_p99_us: 1,
            step_max_us: 1,
        }
    }

    fn board(seq: u64) -> BoardTelemetry {
        BoardTelemetry {
            version: appj_msgs::BOARD_SCHEMA_VERSION,
            jet: "j".into(),
            run_id: RUN,
            seq,
            board_ms: Some(10.0),
            embedded_power_w: Some(2.58),
            power_setpoint_w: Some(2.6),
            flow_slm: Some(2.0),
            duty_pct: Some(100.0),
            frequency_khz: Some(20.0),
            applied_voltage: Some(5.2),
            intensity_1: 260,
            intensity_2: 234,
            embedded_voltage: None,
            embedded_current: None,
            embedded_temperature_c: None,
        }
    }

    /// A lab board's record joins its row whenever it comes: before the measurement, or
    /// after the setpoint and the statistics (the row waits for it once the run has shown a
    /// board, until the next measurement but one releases it). A jet without a board does
    /// not wait.
    #[test]
    fn a_board_record_joins_its_row_early_or_late() {
        let mut j = StepJoiner::default();
        assert!(j.board(board(0)).is_empty(), "early: kept");
        j.measurement(m(0));
        j.setpoint(sp(0));
        let row = j
            .stats(st(0))
            .pop()
            .expect("complete with its early board record");
        assert_eq!(row.board.map(|b| b.seq), Some(0));
        j.measurement(m(1));
        j.setpoint(sp(1));
        assert!(
            j.stats(st(1)).is_empty(),
            "a boarded run waits for the board record"
        );
        let late = j
            .board(board(1))
            .pop()
            .expect("the late board record completes it");
        assert_eq!(
            (late.measurement.seq, late.board.map(|b| b.seq)),
            (1, Some(1))
        );
        // A board record that never comes holds its row only until the one after next.
        j.measurement(m(2));
        j.setpoint(sp(2));
        assert!(j.stats(st(2)).is_empty());
        j.measurement(m(3));
        let released = j.measurement(m(4));
        assert_eq!(released.len(), 1);
        assert!(released[0].board.is_none() && released[0].stats.is_some());
        // Without a board, a row is complete with its setpoint and statistics.
        let mut plain = StepJoiner::default();
        plain.measurement(m(0));
        plain.setpoint(sp(0));
        assert_eq!(plain.stats(st(0)).len(), 1);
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
    fn a_new_plant_run_releases_the_old_rows_and_continues_model_time() {
        let mut j = StepJoiner::default();
        for seq in 0..3 {
            j.measurement(m(seq));
            j.setpoint(sp(seq));
            assert_eq!(j.stats(st(seq)).len(), 1);
        }
        j.measurement(m(3));
        // The restarted plant's first answer overtakes its measurement; the old run's last
        // answer comes late.
        let new_run = |mut x: Measurement| {
            x.run_id = RUN + 1;
            x
        };
        let mut early = sp(0);
        early.run_id = RUN + 1;
        assert!(j.setpoint(early).is_empty());
        let out = j.measurement(new_run(m(0)));
        assert_eq!(out.len(), 1, "the old run's waiting row is released");
        assert_eq!(
            (out[0].measurement.run_id, out[0].measurement.seq),
            (RUN, 3)
        );
        assert!(
            j.setpoint(sp(3)).is_empty(),
            "a late answer of the old run was kept"
        );
        let mut stats = st(0);
        stats.run_id = RUN + 1;
        let row = j.stats(stats).pop().expect("the new run's row completes");
        assert_eq!((row.measurement.run_id, row.measurement.seq), (RUN + 1, 0));
        assert!(row.setpoint.is_some());
        assert!((row.t_s - 2.0).abs() < 1e-12, "model time {}", row.t_s);
        // An answer of the old run never completes a new row with the same number.
        j.measurement(new_run(m(1)));
        assert!(j.setpoint(sp(1)).is_empty() && j.stats(st(1)).is_empty());
        assert!(j.drain()[0].setpoint.is_none());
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
            full.csv_line().ends_with(",39,1.5,1.2,3,0,0,converged,,,"),
            "{}",
            full.csv_line()
        );
        // A lab board's record fills the last three columns.
        let mut boarded = full.clone();
        boarded.board = Some(board(0));
        assert!(
            boarded.csv_line().ends_with(",converged,2.58,260,234"),
            "{}",
            boarded.csv_line()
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
    /// Absent from recordings made before runs were numbered.
    #[serde(default)]
    run_id: Option<RunId>,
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
    use crate::control::StepStatus;
    let solved = |r: &RecordedRow| {
        r.status.as_deref().is_some_and(|s| {
            !matches!(
                s.parse(),
                Ok(StepStatus::Waiting | StepStatus::Invalid | StepStatus::Stale)
            )
        })
    };
    let errors: Vec<f64> = rows
        .windows(2)
        .filter(|w| w[1].run_id == w[0].run_id && w[1].seq == w[0].seq + 1 && solved(&w[0]))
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
mod ts_only_tests {
    use super::*;

    fn ts_only(seq: u64) -> Measurement {
        Measurement {
            jet: "j".into(),
            run_id: 5,
            seq,
            t_valid_ns: 1_000_000_000 + seq * 500_000_000,
            ts_c: 30.0 + seq as f64,
            tg_c: None,
            distance_mm: 4.0,
        }
    }

    fn answered(m: Measurement) -> StepRow {
        StepRow {
            t_s: m.seq as f64 * 0.5,
            t_wall_s: m.seq as f64 * 0.5,
            setpoint: Some(Setpoint {
                seq: m.seq,
                run_id: m.run_id,
                answers_seq: m.seq,
                controller: 1,
                power_w: 3.0,
                flow_slm: 2.0,
            }),
            stats: None,
            board: None,
            measurement: m,
        }
    }

    /// Without Tg the CSV's `tg_c` cell is empty and the table shows `-`; the row keeps one
    /// field per column.
    #[test]
    fn a_ts_only_row_leaves_tg_empty() {
        let row = answered(ts_only(2));
        let csv = row.csv_line();
        let fields: Vec<&str> = csv.split(',').collect();
        assert_eq!(fields.len(), CSV_HEADER.split(',').count(), "{csv}");
        let tg = CSV_HEADER.split(',').position(|c| c == "tg_c").unwrap();
        let ts = CSV_HEADER.split(',').position(|c| c == "ts_c").unwrap();
        assert_eq!(fields[tg], "", "{csv}");
        assert_eq!(fields[ts], "32", "{csv}");
        let table = row.table_line();
        let cells: Vec<&str> = table.split_whitespace().collect();
        assert_eq!(&cells[..3], &["2", "32.000", "-"], "{table}");
        let with_tg = answered(Measurement {
            tg_c: Some(55.5),
            ..ts_only(2)
        });
        assert_eq!(with_tg.csv_line().split(',').nth(tg), Some("55.5"));
    }

    /// The recording's outputs are those its measurements carry; a recording that mixes them
    /// has none, and each odd one out is flagged.
    #[test]
    fn the_outputs_seen_follow_the_measurements_and_flag_a_mix() {
        let mut seen = OutputsSeen::default();
        assert_eq!(seen.outputs(), None);
        assert!(seen.observe(&ts_only(0)) && seen.observe(&ts_only(1)));
        assert_eq!(seen.outputs(), Some(&OutputSet::ts_only()));
        let with_tg = Measurement {
            tg_c: Some(50.0),
            ..ts_only(2)
        };
        assert!(!seen.observe(&with_tg));
        assert_eq!(seen.outputs(), None);
        let mut both = OutputsSeen::default();
        assert!(both.observe(&with_tg));
        assert_eq!(both.outputs(), Some(&OutputSet::ts_tg()));
    }

    /// A Ts-only recording reads as a Ts-only time series through the lab CSV reader (the
    /// empty `tg_c` column is no Tg); a recording that mixes rows with and without Tg is
    /// refused by line.
    #[test]
    fn a_ts_only_recording_reads_as_a_ts_only_series() {
        use crate::data::lab::{parse, LabCsvOptions};
        let rows: Vec<String> = (0..6).map(|k| answered(ts_only(k)).csv_line()).collect();
        let text = format!("{CSV_HEADER}\n{}\n", rows.join("\n"));
        let options = LabCsvOptions {
            inputs_act: crate::data::lab::RowConvention::NextRow,
            ..LabCsvOptions::default()
        };
        let series = parse(&text, "ts-only.csv", &options).unwrap();
        assert_eq!(series.meta.outputs, OutputSet::ts_only());
        assert!(series.y.iter().all(|y| y.len() == 1));
        assert_eq!(series.y[0], vec![31.0]);
        let mut mixed = rows.clone();
        mixed[3] = answered(Measurement {
            tg_c: Some(50.0),
            ..ts_only(3)
        })
        .csv_line();
        let text = format!("{CSV_HEADER}\n{}\n", mixed.join("\n"));
        let err = parse(&text, "mixed.csv", &options).unwrap_err().to_string();
        assert!(
            err.contains("mixed.csv") && err.contains("tg_c") && err.contains("mixes"),
            "{err}"
        );
    }
}

#[cfg(test)]
mod summary_tests {
    use super::*;

    #[test]
    fn summary_aligns_each_sample_with_the_reference_planned_for_it() {
        let path = std::env::temp_dir().join(format!("appj-summary-{}.csv", std::process::id()));
        let body = [
            CSV_HEADER,
            "9,0,0,0,30,50,4,3,3,38,1,0,0,0,0,waiting,,,",
            "9,1,0.5,0.5,37,50,4,3,3,38,2,1,3,0,0,converged,,,",
            "9,2,1,1,38.5,50,4,3,3,40,3,2,3,0,0,converged,,,",
            "9,3,1.5,1.5,39,50,4,3,3,40,3,2,3,0,0,converged,2.58,260,234",
            // A restarted plant: its sample 4 does not follow the old run's step 3.
            "10,4,2,2,20,50,4,,,,,,,,,,,,",
        ]
        .join("\n");
        std::fs::write(&path, body).unwrap();
        let s = summarize(&path).unwrap();
        std::fs::remove_file(&path).unwrap();
        assert_eq!((s.rows, s.unanswered), (5, 1));
        assert_eq!(s.statuses["converged"], 3);
        assert_eq!((s.latency_p50_ms, s.latency_max_ms), (2.0, 3.0));
        // Errors: Ts(2) − 38 = 0.5 and Ts(3) − 40 = −1 (the waiting step's sample is skipped,
        // and so is the first sample of the new run).
        assert!((s.rmse_measured_c - (1.25f64 / 2.0).sqrt()).abs() < 1e-12);
    }
}
