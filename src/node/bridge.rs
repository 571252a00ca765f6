//! `plant-node bridge`: takes the plant node's place on the network for a lab program that
//! drives the real jet. The program runs as a child process and speaks JSON lines:
//!
//! - it writes one measurement per sample to its stdout,
//!   `{"ts_c": 37.2, "tg_c": 55.1, "distance_mm": 4.0}` (optionally with `"t_valid_ns"`, the
//!   sampling time in ns since the Unix epoch; the time the line arrives otherwise). `tg_c` is
//!   there exactly when the jet measures Tg: the bridge's jet file (`--jet-file`, the paper's jet
//!   with Ts and Tg by default) says which. A line of a Ts+Tg jet without `tg_c` (or with
//!   `null`) is not a valid measurement; a Ts-only jet's line that carries one has it ignored,
//!   with one warning for the run, and its measurement carries no Tg;
//! - it reads inputs to apply from its stdin,
//!   `{"answers_seq": 12, "power_w": 3.5, "flow_slm": 2.0, "source": "controller"}`, where
//!   `source` is `controller`, `watchdog` (the safe input after the controller went silent) or
//!   `shutdown` (the safe input as the bridge stops, just before it closes the program's stdin);
//!   `answers_seq` is left out of a watchdog or shutdown line sent before the first
//!   measurement.
//!
//! The bridge numbers the lines 0, 1, 2, … as the measurements' sequence numbers. A line that
//! is not a valid measurement keeps its number but is not published, so the controller sees
//! the gap and does not mistake the next sample for a consecutive one. Setpoints pass the same
//! [`SetpointGate`] as in the plant node: only finite inputs, clamped into the jet's input
//! bounds (its jet file's `[limits]`, Table I by default), reach the program.

use super::gate::{log_outcome, safe_input, SetpointCounters, SetpointGate, SetpointOutcome};
use crate::jet::JetSpec;
use crate::plant::Inputs;
use crate::signals::{OutputSet, OutputSignal};
use anyhow::Context;
use appj_msgs::{encode, JetId, Measurement, RunId};
use serde::{Deserialize, Serialize};
use std::future::Future;
use std::process::Stdio;
use std::time::{Duration, Instant};
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};

/// Settings of the bridge.
#[derive(Debug, Clone)]
pub struct BridgeSettings {
    /// The jet the program drives.
    pub jet: JetId,
    /// What the jet measures (whether its lines carry Tg) and its limits (the gate's bounds);
    /// the paper's jet by default.
    pub jet_spec: JetSpec,
    /// The lab program and its arguments.
    pub command: Vec<String>,
    /// With no valid setpoint for this long, the program is sent the safe input.
    pub watchdog: Duration,
    /// The input the watchdog's safe input is derived from until the first setpoint (its flow
    /// is kept).
    pub initial_input: Inputs,
    /// How long the program may take to exit after its stdin is closed before it is killed.
    pub exit_grace: Duration,
}

impl Default for BridgeSettings {
    fn default() -> Self {
        Self {
            jet: JetId::default(),
            jet_spec: JetSpec::paper(),
            command: Vec::new(),
            watchdog: Duration::from_secs(2),
            initial_input: crate::scenario::INITIAL_INPUT,
            exit_grace: Duration::from_secs(2),
        }
    }
}

/// A measurement line of the program.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeasurementLine {
    /// Surface temperature, °C.
    pub ts_c: f64,
    /// Gas temperature, °C, if the program sends one (`null` is none); required of a jet that
    /// measures Tg, ignored for one that does not.
    #[serde(default)]
    pub tg_c: Option<f64>,
    /// Tip-to-surface distance, mm.
    pub distance_mm: f64,
    /// Sampling time, ns since the Unix epoch.
    #[serde(default)]
    pub t_valid_ns: Option<u64>,
}

/// Why an input line is sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum InputSource {
    /// A setpoint of the controller, after the gate.
    Controller,
    /// The watchdog's safe input.
    Watchdog,
    /// The safe input as the bridge stops.
    Shutdown,
}

/// An input line for the program.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct InputLine {
    /// The measurement the input answers (the latest one for the watchdog and shutdown); left
    /// out of the line, never `null`, when no measurement has been taken yet.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub answers_seq: Option<u64>,
    /// Power, W.
    pub power_w: f64,
    /// Helium flow, slm.
    pub flow_slm: f64,
    /// Why the line is sent.
    pub source: InputSource,
}

impl InputLine {
    fn new(answers_seq: Option<u64>, u: Inputs, source: InputSource) -> Self {
        Self {
            answers_seq,
            power_w: u.power_w,
            flow_slm: u.flow_slm,
            source,
        }
    }
}

/// A measurement line read for a jet.
#[derive(Debug, Clone, PartialEq)]
pub struct ParsedLine {
    /// The measurement to publish.
    pub measurement: Measurement,
    /// The line carried a `tg_c` that a Ts-only jet does not measure: left out of the
    /// measurement (the bridge warns once).
    pub ignored_tg: bool,
}

/// Reads one line of the program as the measurement number `seq` of `jet`, whose outputs are
/// `outputs`, in the bridge's run `run_id`, received at `now_ns`; the error says what is wrong
/// with the line. A jet that measures Tg needs a finite `tg_c`; one that does not gets a
/// measurement without Tg whatever the line holds.
pub fn parse_measurement(
    line: &str,
    outputs: &OutputSet,
    jet: &JetId,
    run_id: RunId,
    seq: u64,
    now_ns: u64,
) -> Result<ParsedLine, String> {
    let m: MeasurementLine = serde_json::from_str(line).map_err(|e| e.to_string())?;
    let measures_tg = outputs.has(OutputSignal::Tg);
    let tg_c = match (measures_tg, m.tg_c) {
        (true, Some(tg)) => Some(tg),
        (true, None) => return Err("no tg_c, and this jet measures Tg".into()),
        (false, _) => None,
    };
    for (name, v) in [
        ("ts_c", Some(m.ts_c)),
        ("tg_c", tg_c),
        ("distance_mm", Some(m.distance_mm)),
    ] {
        if v.is_some_and(|v| !v.is_finite()) {
            return Err(format!("{name} is not a finite number"));
        }
    }
    Ok(ParsedLine {
        measurement: Measurement {
            jet: jet.to_string(),
            run_id,
            seq,
            t_valid_ns: m.t_valid_ns.unwrap_or(now_ns),
            ts_c: m.ts_c,
            tg_c,
            distance_mm: m.distance_mm,
        },
        ignored_tg: !measures_tg && m.tg_c.is_some(),
    })
}

/// What the bridge did, counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct BridgeCounters {
    /// Measurement lines published.
    pub measurements: u64,
    /// Lines of the program that were not valid measurements (not published).
    pub bad_lines: u64,
    /// Published lines of a Ts-only jet whose `tg_c` was ignored.
    pub ignored_tg: u64,
    /// Input lines written to the program.
    pub inputs_written: u64,
    /// What happened to the setpoints.
    #[serde(flatten)]
    pub setpoints: SetpointCounters,
}

/// The longest the program may take to accept an input line before the bridge gives up on it.
const WRITE_TIMEOUT: Duration = Duration::from_secs(1);

/// Runs the bridge on `session` until `shutdown` completes or the program ends; returns its
/// counters. Fails when the program cannot start, exits with an error, or stops reading its
/// stdin.
pub async fn run_bridge(
    session: &zenoh::Session,
    settings: BridgeSettings,
    shutdown: impl Future<Output = ()>,
) -> anyhow::Result<BridgeCounters> {
    let (program, args) = settings
        .command
        .split_first()
        .context("the bridge needs a command to run")?;
    let mut child = tokio::process::Command::new(program)
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .kill_on_drop(true)
        .spawn()
        .with_context(|| format!("starting the lab program {program:?}"))?;
    let mut stdin = child.stdin.take().context("the program's stdin")?;
    let mut lines = BufReader::new(child.stdout.take().context("the program's stdout")?).lines();

    super::check_jet_for_the_wire(&settings.jet_spec)?;
    let jet = settings.jet.clone();
    let outputs = settings.jet_spec.outputs.clone();
    let zerr = super::zenoh_error;
    let super::plant::PlantSide {
        publisher,
        setpoints,
        controllers,
        token,
    } = super::plant::PlantSide::declare(session, &jet).await?;
    let run_id = super::new_run_id();
    tracing::info!(%jet, run_id, ?program, jet_spec = %settings.jet_spec.describe(), "bridge running");

    let mut core = BridgeCore::new(
        run_id,
        &settings.jet_spec.limits,
        settings.initial_input,
        settings.watchdog,
        Instant::now(),
    );
    let mut counters = BridgeCounters::default();
    let mut watchdog = tokio::time::interval(WATCHDOG_CHECK);
    watchdog.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    tokio::pin!(shutdown);
    let ended: anyhow::Result<()> = async {
        loop {
            tokio::select! {
                _ = &mut shutdown => return Ok(()),
                line = lines.next_line() => {
                    let Some(line) = line.context("reading the program's stdout")? else {
                        tracing::info!("the lab program closed its stdout");
                        return Ok(());
                    };
                    let seq = core.number_sample();
                    match parse_measurement(&line, &outputs, &jet, run_id, seq, super::unix_now_ns()) {
                        Ok(ParsedLine { measurement: m, ignored_tg }) => {
                            if ignored_tg {
                                if counters.ignored_tg == 0 {
                                    tracing::warn!(seq, "the program sends tg_c, but the jet file (--jet-file) says the jet measures Ts only: ignoring it");
                                }
                                counters.ignored_tg += 1;
                            }
                            publisher.put(encode(&m)).await.map_err(zerr)?;
                            core.published(seq);
                            counters.measurements += 1;
                        }
                        Err(e) => {
                            counters.bad_lines += 1;
                            tracing::warn!(seq, error = %e, line = %line, "not a measurement: sample dropped");
                        }
                    }
                }
                sample = setpoints.recv_async() => {
                    let Ok(sample) = sample else { return Ok(()) };
                    if let Some(line) = core.on_setpoint(&sample.payload().to_bytes(), Instant::now()) {
                        write_line(&mut stdin, &line).await?;
                        counters.inputs_written += 1;
                    }
                }
                sample = controllers.recv_async() => {
                    let Ok(sample) = sample else { return Ok(()) };
                    if let Some(line) = core.on_controller_sample(&sample, Instant::now()) {
                        write_line(&mut stdin, &line).await?;
                        counters.inputs_written += 1;
                    }
                }
                _ = watchdog.tick() => {
                    if let Some(line) = core.check_watchdog(Instant::now()) {
                        write_line(&mut stdin, &line).await?;
                        counters.inputs_written += 1;
                    }
                }
            }
        }
    }
    .await;

    // Leave the jet at the safe input whatever happened, then let the program finish.
    let last = core.shutdown_line();
    if write_line(&mut stdin, &last).await.is_ok() {
        counters.inputs_written += 1;
    }
    drop(stdin);
    let status = match tokio::time::timeout(settings.exit_grace, child.wait()).await {
        Ok(status) => Some(status.context("waiting for the lab program")?),
        Err(_) => {
            tracing::warn!("the lab program did not exit after its stdin closed: killing it");
            child.kill().await.ok();
            None
        }
    };
    token.undeclare().await.map_err(zerr)?;
    counters.setpoints = core.counters();
    tracing::info!(?counters, ?status, "bridge stopped");
    ended?;
    if let Some(status) = status.filter(|s| !s.success()) {
        anyhow::bail!("the lab program {program:?} exited with {status}");
    }
    Ok(counters)
}

/// How often a bridge checks its watchdog.
pub const WATCHDOG_CHECK: Duration = Duration::from_millis(100);

/// The plant side of a bridge without its input/output, shared by the JSON-lines bridge and
/// the serial bridge (`super::serial::bridge`): it numbers the samples, passes setpoints
/// through the [`SetpointGate`] of the active controller (from the controllers' tickets), runs
/// the watchdog and gives the safe input for a stop. Time is an argument, so that it is the
/// same logic whatever drives it; what it returns is the input to apply, if any.
#[derive(Debug, Clone)]
pub struct BridgeCore {
    gate: SetpointGate,
    election: super::election::Election,
    next_seq: u64,
}

impl BridgeCore {
    /// A core for the plant run `run_id` of a jet with `limits`, whose watchdog derives its
    /// safe input from `initial` until the first setpoint and trips `watchdog` after the last
    /// valid setpoint, counting from `now`.
    pub fn new(
        run_id: RunId,
        limits: &crate::limits::JetLimits,
        initial: Inputs,
        watchdog: Duration,
        now: Instant,
    ) -> Self {
        Self {
            gate: SetpointGate::new(run_id, limits, initial, watchdog, now),
            election: super::election::Election::default(),
            next_seq: 0,
        }
    }

    /// The run whose setpoints are accepted.
    pub fn run_id(&self) -> RunId {
        self.gate.run_id()
    }

    /// Takes the next sequence number (0, 1, 2, …) for a sample, published or not: a sample
    /// that is not published keeps its number, so the controller sees the gap.
    pub fn number_sample(&mut self) -> u64 {
        let seq = self.next_seq;
        self.next_seq += 1;
        seq
    }

    /// The newest sample's number, if one has been taken.
    pub fn latest_seq(&self) -> Option<u64> {
        self.next_seq.checked_sub(1)
    }

    /// Tells the gate that the sample `seq` was published, so setpoints may answer it.
    pub fn published(&mut self, seq: u64) {
        self.gate.published(seq);
    }

    /// A setpoint payload arrived at `now`: logs what the gate did with it and returns the
    /// input to apply when it was accepted.
    pub fn on_setpoint(&mut self, payload: &[u8], now: Instant) -> Option<InputLine> {
        let outcome = self.gate.on_setpoint(payload, now);
        Self::accepted(&outcome)
    }

    /// A controller ticket came or went: updates the active controller and returns the input
    /// of a setpoint that was held back until its controller became the active one.
    pub fn on_controller_sample(
        &mut self,
        sample: &zenoh::sample::Sample,
        now: Instant,
    ) -> Option<InputLine> {
        if !self.election.observe_sample(sample) {
            return None;
        }
        tracing::info!(controller = ?self.election.active_id(), "active controller");
        let outcome = self
            .gate
            .set_active_controller(self.election.active_id(), now)?;
        Self::accepted(&outcome)
    }

    /// Checks the watchdog at `now`: the safe input (source `watchdog`) exactly when it trips.
    pub fn check_watchdog(&mut self, now: Instant) -> Option<InputLine> {
        self.gate.expire(now).then(|| {
            InputLine::new(
                self.latest_seq(),
                self.gate.commanded(),
                InputSource::Watchdog,
            )
        })
    }

    /// The safe input to leave the jet at as the bridge stops (source `shutdown`): the
    /// minimum power, the flow as commanded.
    pub fn shutdown_line(&self) -> InputLine {
        InputLine::new(
            self.latest_seq(),
            safe_input(self.gate.bounds(), self.gate.commanded()),
            InputSource::Shutdown,
        )
    }

    /// What happened to the setpoints so far.
    pub fn counters(&self) -> SetpointCounters {
        self.gate.counters()
    }

    fn accepted(outcome: &SetpointOutcome) -> Option<InputLine> {
        log_outcome(outcome);
        match outcome {
            SetpointOutcome::Accepted {
                answers_seq, input, ..
            } => Some(InputLine::new(
                Some(*answers_seq),
                *input,
                InputSource::Controller,
            )),
            _ => None,
        }
    }
}

async fn write_line(
    stdin: &mut tokio::process::ChildStdin,
    line: &InputLine,
) -> anyhow::Result<()> {
    let mut text = serde_json::to_string(line).expect("plain struct serialises");
    text.push('\n');
    tokio::time::timeout(WRITE_TIMEOUT, async {
        stdin.write_all(text.as_bytes()).await?;
        stdin.flush().await
    })
    .await
    .context("the lab program does not read its stdin")?
    .context("writing to the lab program's stdin")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(line: &str, outputs: &OutputSet, seq: u64, now: u64) -> Result<ParsedLine, String> {
        parse_measurement(line, outputs, &JetId::new("lab").unwrap(), 3, seq, now)
    }

    #[test]
    fn measurement_lines_are_checked_and_numbered() {
        let both = OutputSet::ts_tg();
        let p = parse(
            r#"{"ts_c": 37.5, "tg_c": 55, "distance_mm": 4.0}"#,
            &both,
            7,
            99,
        )
        .unwrap();
        let m = p.measurement;
        assert_eq!(
            (m.run_id, m.seq, m.t_valid_ns, m.ts_c, m.jet.as_str()),
            (3, 7, 99, 37.5, "lab")
        );
        assert_eq!((m.tg_c, p.ignored_tg), (Some(55.0), false));
        let stamped = parse(
            r#"{"ts_c": 1, "tg_c": 2, "distance_mm": 3, "t_valid_ns": 5}"#,
            &both,
            0,
            99,
        )
        .unwrap();
        assert_eq!(stamped.measurement.t_valid_ns, 5);
        for bad in [
            "",
            "37.5",
            r#"{"ts_c": 37.5, "tg_c": 55}"#,
            r#"{"ts_c": null, "tg_c": 55, "distance_mm": 4}"#,
            r#"{"ts_c": 1e999, "tg_c": 55, "distance_mm": 4}"#,
            r#"{"ts_c": 37.5, "tg_c": 55, "distance_mm": 4, "power": 3}"#,
            // A jet that measures Tg: a line without it, or with null, is no measurement.
            r#"{"ts_c": 37.5, "distance_mm": 4}"#,
            r#"{"ts_c": 37.5, "tg_c": null, "distance_mm": 4}"#,
        ] {
            assert!(parse(bad, &both, 0, 0).is_err(), "{bad:?} accepted");
        }
        let err = parse(r#"{"ts_c": 37.5, "distance_mm": 4}"#, &both, 0, 0).unwrap_err();
        assert!(err.contains("tg_c"), "{err}");
    }

    /// A Ts-only jet: `tg_c` may be absent or null; one that is sent is ignored (flagged for the
    /// warning), never published, whatever its value; the other checks still hold.
    #[test]
    fn a_ts_only_jets_lines_publish_no_tg() {
        let ts = OutputSet::ts_only();
        for (line, ignored) in [
            (r#"{"ts_c": 37.5, "distance_mm": 4.0}"#, false),
            (r#"{"ts_c": 37.5, "tg_c": null, "distance_mm": 4.0}"#, false),
            (r#"{"ts_c": 37.5, "tg_c": 55.0, "distance_mm": 4.0}"#, true),
            (
                r#"{"ts_c": 37.5, "tg_c": -1.0e6, "distance_mm": 4.0}"#,
                true,
            ),
        ] {
            let p = parse(line, &ts, 2, 9).unwrap_or_else(|e| panic!("{line}: {e}"));
            assert_eq!(p.measurement.tg_c, None, "{line}");
            assert_eq!(p.ignored_tg, ignored, "{line}");
            assert_eq!((p.measurement.ts_c, p.measurement.seq), (37.5, 2));
            let back: Measurement = appj_msgs::decode(&encode(&p.measurement)).unwrap();
            assert_eq!(back.tg_c, None);
        }
        for bad in [
            r#"{"ts_c": 37.5}"#,
            r#"{"ts_c": 1e999, "distance_mm": 4}"#,
            r#"{"ts_c": 37.5, "distance_mm": 4, "tg": 3}"#,
        ] {
            assert!(parse(bad, &ts, 0, 0).is_err(), "{bad:?} accepted");
        }
    }

    /// The shared core with injected time: numbers samples whether published or not, refuses a
    /// setpoint of no active controller, trips its watchdog once after its time with the
    /// minimum power and the flow kept, and stops at the minimum power.
    #[test]
    fn the_core_numbers_samples_gates_setpoints_and_runs_the_watchdog() {
        let t0 = Instant::now();
        let limits = crate::limits::JetLimits::paper();
        let initial = Inputs {
            power_w: 3.0,
            flow_slm: 2.5,
        };
        let mut core = BridgeCore::new(7, &limits, initial, Duration::from_secs(2), t0);
        assert_eq!(core.run_id(), 7);
        assert_eq!(core.latest_seq(), None);
        let first = core.shutdown_line();
        assert_eq!(
            (
                first.answers_seq,
                first.power_w,
                first.flow_slm,
                first.source
            ),
            (None, limits.inputs.power_w.min, 2.5, InputSource::Shutdown)
        );
        assert_eq!((core.number_sample(), core.number_sample()), (0, 1));
        core.published(1);
        let sp = appj_msgs::Setpoint {
            seq: 1,
            run_id: 7,
            answers_seq: 1,
            controller: 42,
            power_w: 4.0,
            flow_slm: 2.0,
        };
        // No controller ticket seen: no controller is active.
        assert_eq!(core.on_setpoint(&encode(&sp), t0), None);
        assert_eq!(core.counters().not_active, 1);
        assert_eq!(core.check_watchdog(t0 + Duration::from_secs(1)), None);
        let tripped = core
            .check_watchdog(t0 + Duration::from_millis(2100))
            .unwrap();
        assert_eq!(
            (
                tripped.answers_seq,
                tripped.power_w,
                tripped.flow_slm,
                tripped.source
            ),
            (
                Some(1),
                limits.inputs.power_w.min,
                2.5,
                InputSource::Watchdog
            )
        );
        assert_eq!(
            core.check_watchdog(t0 + Duration::from_secs(3)),
            None,
            "trips once"
        );
        assert_eq!(core.counters().watchdog_trips, 1);
        assert_eq!(core.shutdown_line().answers_seq, Some(1));
    }

    #[test]
    fn input_lines_are_one_json_object() {
        let line = InputLine::new(
            Some(3),
            Inputs {
                power_w: 3.5,
                flow_slm: 2.0,
            },
            InputSource::Watchdog,
        );
        assert_eq!(
            serde_json::to_string(&line).unwrap(),
            r#"{"answers_seq":3,"power_w":3.5,"flow_slm":2.0,"source":"watchdog"}"#
        );
        // Before the first measurement there is nothing to answer: the field is left out,
        // never written as null.
        let first = InputLine::new(
            None,
            Inputs {
                power_w: 1.5,
                flow_slm: 3.0,
            },
            InputSource::Shutdown,
        );
        assert_eq!(
            serde_json::to_string(&first).unwrap(),
            r#"{"power_w":1.5,"flow_slm":3.0,"source":"shutdown"}"#
        );
    }
}
