//! `plant-node serial`: the lab's jet on the network through its Arduino (see [`super`] for the
//! protocol), in the plant node's place, without a lab program.
//!
//! - At start, before anything is sent: the jet file must describe a Ts-only jet (this board
//!   measures no Tg, the camera gives Ts), the Ts source must give a first reading within
//!   [`SerialBridgeSettings::ts_first_timeout`], and the port must give one valid telemetry
//!   line ([`SerialBackend::open`]). Each refusal names what it refuses.
//! - Every `period` the bridge numbers a sample (0, 1, 2, …) and publishes a measurement of
//!   the newest Ts (°C, from the Ts source) and the distance (mm: the Z position of the newest
//!   valid telemetry line, or [`SerialBridgeSettings::distance_mm`] for a board without a
//!   stepper, whose Z field then means nothing), with no Tg. A sample whose telemetry is older
//!   than two periods (every line in it was bad, or the board is silent) or whose Ts is older
//!   than the Ts checks' silence keeps its number and is not published, so the controller sees
//!   a gap; it is counted in `missed_samples`.
//! - Setpoints pass the same [`BridgeCore`] as the JSON-lines bridge's (the active
//!   controller's ticket, this run, not stale, finite, clamped into the jet file's input
//!   bounds) and are sent as the documented `w,…` and `q,…` commands.
//! - The watchdog sends the safe input (minimum power, flow kept) when setpoints stop, and a
//!   clean stop (Ctrl-C, SIGTERM) leaves the jet at its minimum power before the port closes.
//! - Bad telemetry lines (CRC, layout) and the Ts source's problems are counted, logged, and
//!   never published; the counters are logged at the stop. What the telemetry carries that a
//!   measurement does not (embedded power, intensities, the board's own setpoints) is logged
//!   at debug level with each published measurement.
//! - A port that fails, or gives no valid line for [`SerialBridgeSettings::reopen_after`] (the
//!   board was reset or unplugged), is opened again until it gives a valid line; then the
//!   newest input is sent again, since a restarted board is back at its defaults (no power, no
//!   flow). Meanwhile samples keep their numbers unpublished.
//!
//! The port is read and written by one blocking thread: it reads telemetry in slices of at
//! most a few tens of ms and sends a setpoint between two slices (then pauses
//! [`SerialConfig::command_pause`] between its power and flow commands, as the lab's scripts
//! do).

use super::backend::{SerialBackend, SerialConfig, SerialCounters, SerialReading};
use super::protocol::Command;
use super::ts_source::{TsChecks, TsEvent, TsSource, TsSourceSpec};
use crate::jet::JetSpec;
use crate::node::bridge::{BridgeCore, InputLine, WATCHDOG_CHECK};
use crate::node::gate::SetpointCounters;
use crate::plant::Inputs;
use crate::signals::OutputSignal;
use anyhow::Context;
use appj_msgs::{encode, JetId, Measurement};
use serde::Serialize;
use std::future::Future;
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// Settings of the serial bridge.
#[derive(Debug, Clone)]
pub struct SerialBridgeSettings {
    /// The jet the board drives.
    pub jet: JetId,
    /// The jet's file: its outputs (Ts only: a jet file with Tg is refused) and limits (the
    /// gate's input bounds, which the port's commands are clamped into as well).
    pub jet_spec: JetSpec,
    /// The port, its rate and timeouts; its `limits` are replaced by the jet file's.
    pub serial: SerialConfig,
    /// Where Ts comes from.
    pub ts: TsSourceSpec,
    /// The checks on the Ts readings (repeats, silence, jumps); a Ts older than their
    /// silence is not published.
    pub ts_checks: TsChecks,
    /// How long the Ts source may take to give its first reading before the start is refused.
    pub ts_first_timeout: Duration,
    /// Time between measurements (the controller's period).
    pub period: Duration,
    /// With no valid setpoint for this long, the board is sent the safe input.
    pub watchdog: Duration,
    /// A fixed tip-to-surface distance, mm, for a board without a Z stepper; `None`: the
    /// telemetry's Z position.
    pub distance_mm: Option<f64>,
    /// The input the watchdog's safe input takes its flow from until the first setpoint.
    pub initial_input: Inputs,
    /// A port with no valid telemetry line for this long (the board was reset, unplugged or
    /// hangs) is closed and opened again, as is one that fails; meanwhile no measurement is
    /// published.
    pub reopen_after: Duration,
    /// The duty cycle set on the board once its first valid line has come, and again after a
    /// reset (which takes it back to 0), %: the firmware's power loop aims at `w × p / 100`,
    /// so a board left at its default duty of 0 never ignites. The lab's scripts set 100
    /// (Mesbah-APPJ `Software/run_exp.py`, `dutyCycleIn = 100`).
    pub duty_pct: f64,
}

impl SerialBridgeSettings {
    /// The bridge for `jet_spec`'s jet on `device` at the firmware's rate with Ts from `ts`:
    /// 0.5 s period, 2 s watchdog, the Ts source's default checks and 5 s for its first
    /// reading, the distance from the telemetry.
    pub fn new(device: impl Into<std::path::PathBuf>, jet_spec: JetSpec, ts: TsSourceSpec) -> Self {
        Self {
            jet: JetId::default(),
            serial: SerialConfig::new(device, jet_spec.limits),
            jet_spec,
            ts,
            ts_checks: TsChecks::default(),
            ts_first_timeout: Duration::from_secs(5),
            period: Duration::from_millis(500),
            watchdog: Duration::from_secs(2),
            distance_mm: None,
            initial_input: crate::scenario::INITIAL_INPUT,
            reopen_after: Duration::from_secs(2),
            duty_pct: 100.0,
        }
    }
}

/// The Ts source's problems, counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct TsCounters {
    /// Readings equal to the previous one (the same camera frame again).
    pub repeated: u64,
    /// Readings that changed faster than the configured rate.
    pub jumps: u64,
    /// Times the source fell silent for longer than the configured time.
    pub stopped: u64,
    /// Lines that were not a finite number.
    pub not_a_number: u64,
    /// The source ended (its command exited, its file could not be read).
    pub ended: u64,
}

impl TsCounters {
    fn count(&mut self, event: &TsEvent) {
        match event {
            TsEvent::Repeated { times } => {
                self.repeated += 1;
                tracing::debug!(times, "Ts source: the same reading again");
            }
            TsEvent::Jump {
                delta_c,
                rate_c_per_s,
            } => {
                self.jumps += 1;
                tracing::warn!(
                    delta_c,
                    rate_c_per_s,
                    "Ts source: a jump faster than allowed"
                );
            }
            TsEvent::Stopped { silent } => {
                self.stopped += 1;
                tracing::warn!(
                    silent_ms = silent.as_millis() as u64,
                    "Ts source: no reading"
                );
            }
            TsEvent::NotANumber { line } => {
                self.not_a_number += 1;
                tracing::warn!(%line, "Ts source: not a number");
            }
            TsEvent::Ended { reason } => {
                self.ended += 1;
                tracing::warn!(%reason, "Ts source ended: no more measurements will be published");
            }
        }
    }
}

/// What the serial bridge did, counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct SerialBridgeCounters {
    /// Measurements published.
    pub measurements: u64,
    /// Samples numbered but not published: no fresh valid telemetry or Ts.
    pub missed_samples: u64,
    /// Times the port failed or fell silent for
    /// [`SerialBridgeSettings::reopen_after`].
    pub port_failures: u64,
    /// Times the port was opened again after a failure and gave a valid line.
    pub reopens: u64,
    /// Inputs sent to the board (a power and a flow command each): accepted setpoints and
    /// watchdog trips; the stop's minimum power is counted in `serial.commands` only.
    pub inputs_sent: u64,
    /// The port's counts: lines, valid ones, bad CRCs, malformed lines, commands written.
    pub serial: SerialCounters,
    /// The Ts source's problems.
    pub ts: TsCounters,
    /// What happened to the setpoints.
    pub setpoints: SetpointCounters,
}

/// Checks the settings that need no device: a Ts-only jet whose limits are valid, a positive
/// period.
pub fn check_settings(settings: &SerialBridgeSettings) -> anyhow::Result<()> {
    crate::node::check_jet_for_the_wire(&settings.jet_spec)?;
    anyhow::ensure!(
        !settings.jet_spec.outputs.has(OutputSignal::Tg),
        "the jet file says the jet measures {}, but the lab's board measures no Tg (Ts comes \
         from the Ts source): use a jet file with outputs = [\"ts_c\"]",
        settings.jet_spec.outputs.describe()
    );
    anyhow::ensure!(!settings.period.is_zero(), "the period must be > 0");
    anyhow::ensure!(
        settings.duty_pct.is_finite() && (10.0..=100.0).contains(&settings.duty_pct),
        "the duty cycle must be within the firmware's 10–100 %, got {}",
        settings.duty_pct
    );
    if let Some(d) = settings.distance_mm {
        anyhow::ensure!(
            d.is_finite() && d >= 0.0,
            "the distance must be a finite number of mm >= 0, got {d}"
        );
    }
    Ok(())
}

/// Starts the Ts source and waits for its first reading; the error names the source.
fn start_ts(spec: &TsSourceSpec, checks: TsChecks, timeout: Duration) -> anyhow::Result<TsSource> {
    let name = match spec {
        TsSourceSpec::Command(argv) => format!("the Ts command {:?}", argv.join(" ")),
        TsSourceSpec::File(path) => format!("the Ts file {}", path.display()),
    };
    let mut ts = TsSource::start(spec, checks).with_context(|| format!("starting {name}"))?;
    let until = Instant::now() + timeout;
    let mut events = Vec::new();
    loop {
        let left = until.saturating_duration_since(Instant::now());
        if left.is_zero() {
            anyhow::bail!("{name} gave no reading within {timeout:?} ({events:?})");
        }
        match ts.next(left.min(Duration::from_millis(100))) {
            (Some(_), _) => return Ok(ts),
            (None, Some(TsEvent::Ended { reason })) => {
                anyhow::bail!("{name} ended before its first reading: {reason}")
            }
            (None, Some(event)) => events.push(event),
            (None, None) => {}
        }
    }
}

/// From the port's thread to the loop.
enum FromBoard {
    /// A valid telemetry line (with the newest Ts), and the port's counts so far.
    Reading(Box<SerialReading>, SerialCounters),
    /// An input was sent.
    Sent(Inputs),
    /// The port failed or fell silent (why); the thread opens it again.
    Reopening(String),
    /// The port is open again and has given a valid line.
    Reopened,
}

/// Runs the serial bridge on `session` until `shutdown` completes or the Ts source ends (a
/// port that fails is opened again); returns its counters. Refuses at start, before anything
/// is sent, a jet file with Tg, a Ts source without a first reading, a port that cannot be
/// opened or that gives no valid telemetry line.
pub async fn run_serial_bridge(
    session: &zenoh::Session,
    mut settings: SerialBridgeSettings,
    shutdown: impl Future<Output = ()>,
) -> anyhow::Result<SerialBridgeCounters> {
    check_settings(&settings)?;
    settings.serial.limits = settings.jet_spec.limits;
    let device = settings.serial.device.display().to_string();
    let backend = tokio::task::spawn_blocking({
        let (spec, checks, first) = (
            settings.ts.clone(),
            settings.ts_checks,
            settings.ts_first_timeout,
        );
        let serial = settings.serial.clone();
        move || -> anyhow::Result<SerialBackend> {
            let ts = start_ts(&spec, checks, first)?;
            let device = serial.device.display().to_string();
            SerialBackend::open(serial, Some(ts))
                .with_context(|| format!("opening the board on --device {device}"))
        }
    })
    .await
    .context("the serial port's start")??;

    let jet = settings.jet.clone();
    let zerr = crate::node::zenoh_error;
    let crate::node::plant::PlantSide {
        publisher,
        setpoints,
        controllers,
        token,
    } = crate::node::plant::PlantSide::declare(session, &jet).await?;
    let run_id = crate::node::new_run_id();
    tracing::info!(%jet, run_id, %device, baud = settings.serial.baud, jet_spec = %settings.jet_spec.describe(), "serial bridge running");

    let (to_board, board_rx) = mpsc::channel::<InputLine>();
    let (board_tx, mut from_board) = tokio::sync::mpsc::unbounded_channel::<FromBoard>();
    let port = tokio::task::spawn_blocking({
        let (reopen_after, duty) = (settings.reopen_after, settings.duty_pct);
        move || port_loop(backend, board_rx, board_tx, reopen_after, duty)
    });

    let mut core = BridgeCore::new(
        run_id,
        &settings.jet_spec.limits,
        settings.initial_input,
        settings.watchdog,
        Instant::now(),
    );
    let mut counters = SerialBridgeCounters::default();
    let mut latest: Option<SerialReading> = None;
    let max_telemetry_age = 2 * settings.period;
    let mut ticker = tokio::time::interval(settings.period);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut watchdog = tokio::time::interval(WATCHDOG_CHECK);
    watchdog.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let send = |line: InputLine| {
        tracing::debug!(?line, "input to the board");
        to_board.send(line).is_ok()
    };
    tokio::pin!(shutdown);
    let ended: anyhow::Result<()> = async {
        loop {
            tokio::select! {
                _ = &mut shutdown => return Ok(()),
                event = from_board.recv() => match event {
                    Some(FromBoard::Reading(reading, serial)) => {
                        for e in &reading.ts_events {
                            counters.ts.count(e);
                        }
                        counters.serial = serial;
                        if reading.ts_events.iter().any(|e| matches!(e, TsEvent::Ended { .. })) {
                            anyhow::bail!("the Ts source ended");
                        }
                        latest = Some(*reading);
                    }
                    Some(FromBoard::Sent(u)) => {
                        counters.inputs_sent += 1;
                        tracing::debug!(power_w = u.power_w, flow_slm = u.flow_slm, "sent to the board");
                    }
                    Some(FromBoard::Reopening(why)) => {
                        counters.port_failures += 1;
                        tracing::warn!(reason = %why, "board lost: no measurements until its port is back");
                    }
                    Some(FromBoard::Reopened) => counters.reopens += 1,
                    None => anyhow::bail!("the serial port's thread stopped"),
                },
                _ = ticker.tick() => {
                    let now = Instant::now();
                    let seq = core.number_sample();
                    let Some(m) = latest.as_ref().and_then(|r| measurement(r, &settings, &jet, run_id, seq, now, max_telemetry_age)) else {
                        counters.missed_samples += 1;
                        tracing::debug!(seq, "no fresh telemetry or Ts: sample not published");
                        continue;
                    };
                    publisher.put(encode(&m)).await.map_err(zerr)?;
                    core.published(seq);
                    counters.measurements += 1;
                    if let Some(r) = &latest {
                        let t = &r.telemetry;
                        tracing::debug!(
                            seq, ts_c = m.ts_c, distance_mm = m.distance_mm,
                            embedded_power_w = t.embedded_power_w,
                            power_setpoint_w = t.power_setpoint_w,
                            flow_slm = t.flow_slm,
                            intensity_1 = t.intensity_1, intensity_2 = t.intensity_2,
                            embedded_voltage = t.embedded_voltage,
                            embedded_current = t.embedded_current,
                            embedded_temperature_c = t.embedded_temperature_c,
                            applied_voltage = t.applied_voltage,
                            "measurement"
                        );
                    }
                }
                sample = setpoints.recv_async() => {
                    let Ok(sample) = sample else { return Ok(()) };
                    if let Some(line) = core.on_setpoint(&sample.payload().to_bytes(), Instant::now()) {
                        send(line);
                    }
                }
                sample = controllers.recv_async() => {
                    let Ok(sample) = sample else { return Ok(()) };
                    if let Some(line) = core.on_controller_sample(&sample, Instant::now()) {
                        send(line);
                    }
                }
                _ = watchdog.tick() => {
                    if let Some(line) = core.check_watchdog(Instant::now()) {
                        send(line);
                    }
                }
            }
        }
    }
    .await;

    // Leave the jet at its minimum power: the port's thread closes the backend (which sends
    // it) once the channel is closed.
    let last = core.shutdown_line();
    tracing::info!(
        power_w = last.power_w,
        "stopping: leaving the jet at its minimum power"
    );
    drop(to_board);
    let closed = port.await.context("the serial port's thread")?;
    while let Ok(event) = from_board.try_recv() {
        if let FromBoard::Sent(_) = event {
            counters.inputs_sent += 1;
        }
    }
    match closed {
        Ok(serial) => counters.serial = serial,
        Err(e) => tracing::error!(error = %e, "the jet could not be left at its minimum power"),
    }
    token.undeclare().await.map_err(zerr)?;
    counters.setpoints = core.counters();
    tracing::info!(?counters, "serial bridge stopped");
    ended?;
    Ok(counters)
}

/// The measurement `seq` from `reading` at `now`, or `None` when its telemetry is older than
/// `max_age` or it has no Ts within the Ts checks' silence. The time of validity is the Ts
/// reading's (the camera frame's arrival).
fn measurement(
    reading: &SerialReading,
    settings: &SerialBridgeSettings,
    jet: &JetId,
    run_id: appj_msgs::RunId,
    seq: u64,
    now: Instant,
    max_age: Duration,
) -> Option<Measurement> {
    if now.saturating_duration_since(reading.at) > max_age {
        return None;
    }
    let ts = reading.ts?;
    let ts_age = now.saturating_duration_since(ts.at);
    if ts_age > settings.ts_checks.max_silence {
        return None;
    }
    let distance_mm = settings
        .distance_mm
        .unwrap_or(reading.telemetry.distance_mm);
    if !(ts.ts_c.is_finite() && distance_mm.is_finite()) {
        return None;
    }
    Some(Measurement {
        jet: jet.to_string(),
        run_id,
        seq,
        t_valid_ns: crate::node::unix_now_ns().saturating_sub(ts_age.as_nanos() as u64),
        ts_c: ts.ts_c,
        tg_c: None,
        distance_mm,
    })
}

/// The port's thread: sends the inputs it is given between slices of reading telemetry, and
/// hands the readings to the loop. A port that fails, or gives no valid line for
/// `reopen_after` (the board was reset or unplugged), is opened again until it answers, and the
/// newest input is then sent again (a board that restarted is back at its defaults). When the
/// loop closes its channel, leaves the jet at its minimum power ([`SerialBackend::close`]) and
/// returns the port's counts.
fn port_loop(
    mut backend: SerialBackend,
    inputs: mpsc::Receiver<InputLine>,
    out: tokio::sync::mpsc::UnboundedSender<FromBoard>,
    reopen_after: Duration,
    duty_pct: f64,
) -> anyhow::Result<SerialCounters> {
    /// How long one read waits for a line before the thread looks at its inputs again.
    const SLICE: Duration = Duration::from_millis(5);
    /// The pause between two attempts to open the port again.
    const RETRY: Duration = Duration::from_millis(200);
    let mut last_valid = Instant::now();
    let mut newest: Option<Inputs> = None;
    // The port opened on a valid line: the duty cycle first, or no power reaches the jet.
    backend
        .send(Command::Duty(duty_pct))
        .context("setting the board's duty cycle")?;
    let apply = |backend: &mut SerialBackend, u: Inputs| match backend.apply(u) {
        Ok(sent) => {
            let _ = out.send(FromBoard::Sent(sent));
            Ok(())
        }
        Err(e) => Err(e),
    };
    loop {
        let mut failed: Option<String> = None;
        loop {
            match inputs.try_recv() {
                Ok(line) => {
                    let u = Inputs {
                        power_w: line.power_w,
                        flow_slm: line.flow_slm,
                    };
                    newest = Some(u);
                    if let Err(e) = apply(&mut backend, u) {
                        failed = Some(e.to_string());
                        break;
                    }
                }
                Err(mpsc::TryRecvError::Empty) => break,
                Err(mpsc::TryRecvError::Disconnected) => return Ok(backend.close()?),
            }
        }
        if failed.is_none() {
            match backend.next_reading(SLICE) {
                Ok(Some(reading)) => {
                    last_valid = Instant::now();
                    let _ = out.send(FromBoard::Reading(Box::new(reading), backend.counters()));
                    continue;
                }
                Ok(None) if last_valid.elapsed() <= reopen_after => continue,
                Ok(None) => failed = Some(format!("no valid telemetry line for {reopen_after:?}")),
                Err(e) => failed = Some(e.to_string()),
            }
        }
        let why = failed.unwrap_or_default();
        tracing::warn!(reason = %why, "the board's port failed: opening it again");
        let _ = out.send(FromBoard::Reopening(why));
        loop {
            // What the loop sends meanwhile waits: the newest is sent once the port is back.
            loop {
                match inputs.try_recv() {
                    Ok(line) => {
                        newest = Some(Inputs {
                            power_w: line.power_w,
                            flow_slm: line.flow_slm,
                        })
                    }
                    Err(mpsc::TryRecvError::Empty) => break,
                    Err(mpsc::TryRecvError::Disconnected) => {
                        anyhow::bail!(
                            "stopped while the board's port was down: the jet's input was not set"
                        )
                    }
                }
            }
            match backend.reopen() {
                Ok(()) => break,
                Err(e) => {
                    tracing::debug!(error = %e, "the board's port is not back yet");
                    std::thread::sleep(RETRY);
                }
            }
        }
        tracing::info!("the board's port is back");
        last_valid = Instant::now();
        let _ = out.send(FromBoard::Reopened);
        // A reset board is back at its defaults, duty 0 among them.
        if let Err(e) = backend.send(Command::Duty(duty_pct)) {
            tracing::warn!(error = %e, "the duty cycle could not be set again");
        }
        if let Some(u) = newest {
            if let Err(e) = apply(&mut backend, u) {
                tracing::warn!(error = %e, "the newest input could not be sent again");
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::signals::OutputSet;

    fn settings(spec: JetSpec) -> SerialBridgeSettings {
        SerialBridgeSettings::new("/dev/null", spec, TsSourceSpec::File("/dev/null".into()))
    }

    #[test]
    fn a_jet_file_with_tg_is_refused_and_a_ts_only_one_taken() {
        let err = check_settings(&settings(JetSpec::paper())).unwrap_err();
        assert!(format!("{err}").contains("no Tg"), "{err}");
        let ts_only = JetSpec {
            outputs: OutputSet::ts_only(),
            ..JetSpec::paper()
        };
        check_settings(&settings(ts_only.clone())).unwrap();
        let mut zero = settings(ts_only.clone());
        zero.period = Duration::ZERO;
        assert!(check_settings(&zero).is_err());
        let mut bad = settings(ts_only);
        bad.distance_mm = Some(f64::NAN);
        assert!(check_settings(&bad).is_err());
    }

    #[test]
    fn a_silent_ts_command_is_refused_naming_it() {
        let spec = TsSourceSpec::Command(vec!["sleep".into(), "5".into()]);
        let err = start_ts(&spec, TsChecks::default(), Duration::from_millis(300)).unwrap_err();
        let text = format!("{err:#}");
        assert!(
            text.contains("the Ts command \"sleep 5\"") && text.contains("no reading"),
            "{text}"
        );
        let ended = TsSourceSpec::Command(vec!["true".into()]);
        let err = start_ts(&ended, TsChecks::default(), Duration::from_secs(5)).unwrap_err();
        assert!(
            format!("{err:#}").contains("ended before its first reading"),
            "{err:#}"
        );
        let talks = TsSourceSpec::Command(vec!["echo".into(), "41.5".into()]);
        let ts = start_ts(&talks, TsChecks::default(), Duration::from_secs(5)).unwrap();
        assert_eq!(ts.last().map(|r| r.ts_c), Some(41.5));
    }
}
