//! `plant-node serial-soak`: the serial bridge's targets (issue #31) measured against the fake
//! board, in one process over in-process Zenoh: [`super::bridge`] on the board's
//! pseudo-terminal, a controller node whose every setpoint is a distinct pair of values, a
//! thermal camera writing the simulated Ts to a file, and an observer of both topics.
//!
//! The board damages a fraction of its telemetry lines (one byte changed) and loses a fraction
//! of its bytes (a line's `\n` among them), records every command line it receives with the
//! time its last byte was read, and half way through hangs until its watchdog restarts it (the
//! bridge closes and opens its port again). At the end the controller stops and the bridge's
//! watchdog must leave the jet at its minimum power. What is judged ([`SoakReport::verdicts`]):
//!
//! - no published measurement carries a value the board did not send intact: Tg absent, the
//!   distance the stepper's (it never moves here), Ts one the camera wrote;
//! - every command the board received is one the bridge was meant to send: the duty cycle, a
//!   setpoint the observer saw (power and flow as the two-decimal text the bridge writes), or
//!   the watchdog's minimum power with the flow kept;
//! - each setpoint reaches the board (its flow line, the second of the two) within 5 ms of the
//!   observer's receipt of it (the same session's delivery as the bridge's);
//! - the watchdog's safe input within its time, the loop back in charge after the restart, and
//!   the damaged lines counted and skipped.
//!
//! Damaged lines that pass the CRC-8 and the layout checks (a lost byte keeps the layout in
//! most lines and the CRC in one of 256) are counted by parsing each damaged line as the
//! bridge does; the bridge uses a line's Z only when the line before agrees with it.

use super::bridge::{
    run_serial_bridge, LatencySummary, SerialBridgeCounters, SerialBridgeSettings,
};
use super::fake_device::{FakeConfig, FakeDevice, Received};
use super::protocol::{parse_line, Command};
use super::ts_source::{TsChecks, TsSourceSpec};
use crate::control::{ControlError, Controller, StepOutcome, StepRequest, StepStatus};
use crate::jet::JetSpec;
use crate::node::bridge::WATCHDOG_CHECK;
use crate::node::controller::{run_controller, ControllerCore, ControllerSettings};
use crate::plant::{Inputs, PlantModel};
use crate::signals::OutputSet;
use anyhow::Context;
use appj_msgs::{decode, topic_key, JetId, Measurement, Setpoint, Topic};
use serde::Serialize;
use std::collections::HashSet;
use std::io::Write;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The latency target from a setpoint's arrival to its commands at the board.
pub const LATENCY_TARGET: Duration = Duration::from_millis(5);

/// What the watchdog may take beyond its time, its check and two lines of the board: the
/// write, and the tasks' wake-ups.
const SLACK: Duration = Duration::from_millis(10);

/// The board's loop (one telemetry line each) at five per sample: the firmware runs one
/// command per loop, and the lab's board loops many times per 0.5 s sample, so that the two
/// commands of a setpoint never wait for each other's loop to pass.
fn line_period(period: Duration) -> Duration {
    period / 5
}

/// What to run.
#[derive(Debug, Clone)]
pub struct SoakConfig {
    /// Samples the bridge numbers before the controller stops.
    pub samples: u64,
    /// The bridge's and the controller's period (the board writes five lines per period, and
    /// the jet behind it advances 0.5 s per period).
    pub period: Duration,
    /// Fraction of telemetry lines with one byte changed.
    pub corrupt_fraction: f64,
    /// Fraction of telemetry bytes lost.
    pub lost_byte_fraction: f64,
    /// The seed of the damage.
    pub seed: u64,
    /// The jet behind the board.
    pub model: PlantModel,
    /// The jet file: a Ts-only jet and its limits.
    pub jet_spec: JetSpec,
    /// Hang the board until its watchdog restarts it at this sample; `None`: never.
    pub reset_at: Option<u64>,
}

impl SoakConfig {
    /// The run: 10,000 samples every 5 ms, 1 % damaged lines, 0.1 % lost bytes, a
    /// restart half way.
    pub fn new(model: PlantModel, jet_spec: JetSpec) -> Self {
        Self {
            samples: 10_000,
            period: Duration::from_millis(5),
            corrupt_fraction: 0.01,
            lost_byte_fraction: 0.001,
            seed: 31,
            model,
            jet_spec,
            reset_at: Some(5_000),
        }
    }
}

/// The board's restart half way.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct ResetFigures {
    /// The sample at which the board hung.
    pub at_sample: u64,
    /// Restarts of the board (its watchdog's).
    pub restarts: u64,
    /// Times the bridge opened the port again.
    pub reopens: u64,
    /// From the hang to the first setpoint of the controller's that reached the restarted
    /// board, ms (`None`: none did).
    pub back_in_charge_ms: Option<f64>,
    /// Measurements published after the restart.
    pub measurements_after: u64,
}

/// What the run measured.
#[derive(Debug, Clone, Serialize)]
pub struct SoakReport {
    /// Samples asked for.
    pub samples: u64,
    /// The period, ms.
    pub period_ms: f64,
    /// Measurements the observer received.
    pub measurements: u64,
    /// Of them, with a value the board or the camera did not send intact (target 0).
    pub bad_measurements: u64,
    /// Telemetry lines the board wrote.
    pub lines: u64,
    /// Of them with a byte changed.
    pub corrupted_lines: u64,
    /// Of them with any damage (a byte changed or lost).
    pub damaged_lines: u64,
    /// Bytes the board lost on the line.
    pub lost_bytes: u64,
    /// Lines the bridge refused (bad CRC, bad layout).
    pub refused_lines: u64,
    /// Lines the bridge took as valid.
    pub valid_lines: u64,
    /// Damaged lines that pass the CRC and layout checks all the same: any (a line that lost
    /// only its `\r` is intact) ...
    pub damaged_valid: u64,
    /// ... and those with a value changed.
    pub damaged_passing_checks: u64,
    /// Valid lines whose Z the bridge did not use (it disagreed with the line before).
    pub z_disagreed: u64,
    /// Setpoints the observer saw.
    pub setpoints_seen: u64,
    /// Setpoints the bridge accepted.
    pub setpoints_accepted: u64,
    /// Setpoints found on the line to the board, matched to their arrival.
    pub setpoints_at_board: u64,
    /// Command lines on the line to the board that the bridge was not meant to send
    /// (target 0).
    pub foreign_commands: u64,
    /// Command bytes the board lost because its 64-byte receive buffer was full: those the
    /// bridge wrote while the board hung, and any while the fake board's thread waited for
    /// a busy machine (not the bridge's doing; reported, not judged).
    pub board_rx_overflow: u64,
    /// From a setpoint's arrival (the observer's) to its flow line at the board; those that
    /// came while the board hung (until its restart's duty-cycle line) are not counted.
    pub board_latency: LatencySummary,
    /// Of them, later than [`LATENCY_TARGET`].
    pub later_than_target: u64,
    /// The bridge's own measure, arrival to write.
    pub bridge_latency: LatencySummary,
    /// From the controller's stop to the minimum power at the board, ms.
    pub watchdog_ms: Option<f64>,
    /// What the watchdog may take: its time, its check, two lines of the board, 10 ms, ms.
    pub watchdog_allowed_ms: f64,
    /// The restart half way, if any.
    pub reset: Option<ResetFigures>,
    /// The bridge's counters.
    pub bridge: SerialBridgeCounters,
}

/// One target and whether it is met.
#[derive(Debug, Clone, Serialize)]
pub struct Verdict {
    /// What is asked.
    pub target: String,
    /// What was measured.
    pub measured: String,
    /// Met.
    pub met: bool,
    /// A speed target (judged in a release build only).
    pub speed: bool,
}

impl SoakReport {
    /// The targets against what was measured.
    pub fn verdicts(&self) -> Vec<Verdict> {
        let v = |target: &str, measured: String, met: bool, speed: bool| Verdict {
            target: target.into(),
            measured,
            met,
            speed,
        };
        let mut out = vec![
            v(
                "no damaged value published",
                format!(
                    "{} of {} measurements",
                    self.bad_measurements, self.measurements
                ),
                self.bad_measurements == 0 && self.measurements > 0,
                false,
            ),
            v(
                "damaged lines counted and skipped",
                format!(
                    "{} damaged lines ({} with a byte changed, {} bytes lost) of {}; {} refused, \
                     {} valid",
                    self.damaged_lines,
                    self.corrupted_lines,
                    self.lost_bytes,
                    self.lines,
                    self.refused_lines,
                    self.valid_lines
                ),
                // No damaged line taken as valid but those that pass every check.
                self.refused_lines > 0
                    && self.valid_lines + self.damaged_lines <= self.lines + self.damaged_valid,
                false,
            ),
            v(
                "only the bridge's commands on the line",
                format!(
                    "{} foreign command lines (the board's full receive buffer lost {} bytes)",
                    self.foreign_commands, self.board_rx_overflow
                ),
                self.foreign_commands == 0,
                false,
            ),
            v(
                "every accepted setpoint sent to the board",
                format!(
                    "{} of {} accepted",
                    self.setpoints_at_board, self.setpoints_accepted
                ),
                self.setpoints_at_board > 0
                    && self.setpoints_at_board + 3 * self.bridge.reopens >= self.setpoints_accepted,
                false,
            ),
            v(
                "each setpoint at the board within 5 ms of its arrival",
                format!(
                    "p50 {} µs, p99 {} µs, max {} µs; {} later",
                    self.board_latency.p50_us,
                    self.board_latency.p99_us,
                    self.board_latency.max_us,
                    self.later_than_target
                ),
                self.board_latency.count > 0 && self.later_than_target == 0,
                true,
            ),
            v(
                "the watchdog's safe input within its time",
                match self.watchdog_ms {
                    Some(ms) => format!("{ms:.0} ms (allowed {:.0})", self.watchdog_allowed_ms),
                    None => "never".into(),
                },
                self.watchdog_ms
                    .is_some_and(|ms| ms <= self.watchdog_allowed_ms),
                false,
            ),
        ];
        if let Some(r) = &self.reset {
            out.push(v(
                "the loop back in charge after a restart",
                format!(
                    "{} restart, {} reopen, controller's setpoint at the board after {}, {} measurements after",
                    r.restarts,
                    r.reopens,
                    r.back_in_charge_ms
                        .map_or("never".into(), |ms| format!("{ms:.0} ms")),
                    r.measurements_after
                ),
                r.restarts >= 1
                    && r.reopens >= 1
                    && r.back_in_charge_ms.is_some()
                    && r.measurements_after > 0,
                false,
            ));
        }
        out
    }

    /// The report as a Markdown table, the figures above it.
    pub fn write_markdown(&self, out: &mut impl Write, judge_speed: bool) -> std::io::Result<()> {
        writeln!(
            out,
            "serial soak: {} samples every {} ms, {} measurements, {} telemetry lines, \
             {} damaged lines passed the CRC and layout checks with a value changed, {} Z readings \
             not used",
            self.samples,
            self.period_ms,
            self.measurements,
            self.lines,
            self.damaged_passing_checks,
            self.z_disagreed
        )?;
        writeln!(
            out,
            "the bridge's own measure, arrival to write: p50 {} µs, p99 {} µs, max {} µs over {} inputs",
            self.bridge_latency.p50_us,
            self.bridge_latency.p99_us,
            self.bridge_latency.max_us,
            self.bridge_latency.count
        )?;
        writeln!(out)?;
        writeln!(out, "| target | measured | met |")?;
        writeln!(out, "|---|---|---|")?;
        for v in self.verdicts() {
            let met = match (v.met, v.speed && !judge_speed) {
                (_, true) => "not judged",
                (true, false) => "yes",
                (false, false) => "NO",
            };
            writeln!(out, "| {} | {} | {met} |", v.target, v.measured)?;
        }
        Ok(())
    }

    /// Whether every target is met (the speed target only when `judge_speed`).
    pub fn passed(&self, judge_speed: bool) -> bool {
        self.verdicts()
            .iter()
            .all(|v| v.met || (v.speed && !judge_speed))
    }
}

/// Each setpoint a distinct pair over 600 steps, inside 1.6–4.59 W and 0.01 slm steps from the
/// jet's least flow, so that the board's command lines tell which setpoint they carry.
struct DistinctPairs {
    k: u64,
    flow_min: f64,
}

impl DistinctPairs {
    fn input(&self) -> Inputs {
        Inputs {
            power_w: 1.6 + 0.01 * (self.k % 300) as f64,
            flow_slm: self.flow_min + 0.5 + 0.01 * (self.k % 200) as f64,
        }
    }
}

impl Controller for DistinctPairs {
    fn name(&self) -> &'static str {
        "distinct-pairs"
    }
    fn outputs(&self) -> &OutputSet {
        static TS: std::sync::LazyLock<OutputSet> = std::sync::LazyLock::new(OutputSet::ts_only);
        &TS
    }
    fn t_ini(&self) -> usize {
        1
    }
    fn horizon(&self) -> usize {
        1
    }
    fn step(&mut self, _request: &StepRequest) -> Result<StepOutcome, ControlError> {
        let input = self.input();
        self.k += 1;
        Ok(StepOutcome {
            input,
            status: StepStatus::Converged,
            iterations: 1,
            solve_time: Duration::ZERO,
            fallbacks: 0,
        })
    }
    fn reset(&mut self) {}
}

/// The text the bridge writes for a value (the protocol's two decimals).
fn text(x: f64) -> String {
    format!("{x:.2}")
}

/// What the observer saw of the setpoints, in order of arrival.
type Seen = Vec<(Instant, String, String)>;

/// Runs the soak; the error says which part could not start.
pub async fn run(config: SoakConfig) -> anyhow::Result<SoakReport> {
    anyhow::ensure!(config.samples >= 10, "at least 10 samples");
    anyhow::ensure!(!config.period.is_zero(), "the period must be > 0");
    let line_period = line_period(config.period);
    let board_watchdog = Duration::from_millis(100);
    let device = Arc::new(
        FakeDevice::start(FakeConfig {
            period: line_period,
            time_scale: 0.5 / config.period.as_secs_f64(),
            model: config.model,
            corrupt_fraction: config.corrupt_fraction,
            lost_byte_fraction: config.lost_byte_fraction,
            seed: config.seed,
            record: true,
            watchdog: board_watchdog,
            ..FakeConfig::default()
        })
        .context("starting the fake board on a pseudo-terminal")?,
    );
    let stop = Arc::new(AtomicBool::new(false));
    let dir = std::env::temp_dir().join(format!("appj-serial-soak-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let ts_file = dir.join("ts.txt");
    let written = camera(device.clone(), &ts_file, line_period, stop.clone())?;

    let mut zconfig = crate::node::net::loopback_config(&[], &[])?;
    zconfig
        .insert_json5("listen/endpoints", "[]")
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let session = zenoh::open(zconfig)
        .await
        .map_err(crate::node::zenoh_error)?;
    let result = soak(
        &session,
        &config,
        device.clone(),
        &ts_file,
        &written,
        board_watchdog,
    )
    .await;
    stop.store(true, Ordering::Relaxed);
    session.close().await.map_err(crate::node::zenoh_error)?;
    let _ = std::fs::remove_dir_all(&dir);
    result
}

/// Writes the board's surface temperature to `path` every `every` until `stop`, and keeps
/// every value written (as the bridge will read it back).
fn camera(
    device: Arc<FakeDevice>,
    path: &Path,
    every: Duration,
    stop: Arc<AtomicBool>,
) -> anyhow::Result<Arc<Mutex<HashSet<u64>>>> {
    let mut file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let written = Arc::new(Mutex::new(HashSet::new()));
    let keep = written.clone();
    std::thread::Builder::new()
        .name("soak-camera".into())
        .spawn(move || {
            while !stop.load(Ordering::Relaxed) {
                let line = format!("{:.3}", device.surface_temperature_c());
                if let Ok(v) = line.parse::<f64>() {
                    keep.lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .insert(v.to_bits());
                }
                if writeln!(file, "{line}")
                    .and_then(|()| file.flush())
                    .is_err()
                {
                    return;
                }
                std::thread::sleep(every);
            }
        })?;
    Ok(written)
}

async fn soak(
    session: &zenoh::Session,
    config: &SoakConfig,
    device: Arc<FakeDevice>,
    ts_file: &Path,
    written: &Mutex<HashSet<u64>>,
    board_watchdog: Duration,
) -> anyhow::Result<SoakReport> {
    let jet = JetId::new("serial-soak").expect("a valid jet id");
    let zerr = crate::node::zenoh_error;
    let measurements = session
        .declare_subscriber(topic_key(&jet, Topic::Measurement))
        .await
        .map_err(zerr)?;
    let seen: Arc<Mutex<Seen>> = Arc::default();
    let record = seen.clone();
    let setpoints = session
        .declare_subscriber(topic_key(&jet, Topic::Setpoint))
        .callback(move |sample| {
            let at = Instant::now();
            if let Ok(sp) = decode::<Setpoint>(&sample.payload().to_bytes()) {
                record.lock().unwrap_or_else(|e| e.into_inner()).push((
                    at,
                    text(sp.power_w),
                    text(sp.flow_slm),
                ));
            }
        })
        .await
        .map_err(zerr)?;

    let limits = config.jet_spec.limits;
    let watchdog = Duration::from_millis(200);
    let mut settings = SerialBridgeSettings::new(
        device.path(),
        config.jet_spec.clone(),
        TsSourceSpec::File(ts_file.to_path_buf()),
    );
    settings.jet = jet.clone();
    settings.period = config.period;
    settings.watchdog = watchdog;
    settings.reopen_after = Duration::from_millis(50);
    // The jet runs 0.5 s per period, and a file is read in batches: at this pace the rate
    // check would flag every change, and it is not what is measured here.
    settings.ts_checks = TsChecks {
        max_rate_c_per_s: 1e12,
        ..TsChecks::default()
    };
    let (stop_bridge, bridge_stopped) = tokio::sync::oneshot::channel::<()>();
    let s = session.clone();
    let bridge = tokio::spawn(async move {
        run_serial_bridge(&s, settings, async {
            let _ = bridge_stopped.await;
        })
        .await
    });
    let hold = limits.inputs.clamp(Inputs {
        power_w: 2.0,
        flow_slm: limits.inputs.flow_slm.min + 0.5,
    });
    let core = ControllerCore::new(
        ControllerSettings {
            jet: jet.clone(),
            period: config.period,
            max_age: Duration::from_millis(500),
            hold_input: hold,
            limits,
            ..ControllerSettings::default()
        },
        Box::new(DistinctPairs {
            k: 0,
            flow_min: limits.inputs.flow_slm.min,
        }),
    );
    let (stop_controller, controller_stopped) = tokio::sync::oneshot::channel::<()>();
    let s = session.clone();
    let controller = tokio::spawn(async move {
        run_controller(&s, core, async {
            let _ = controller_stopped.await;
        })
        .await
    });

    // Observe until the bridge has numbered the samples (or it falls silent).
    let ts_bits = |m: &Measurement| {
        written
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .contains(&m.ts_c.to_bits())
    };
    let mut count = 0u64;
    let mut bad = 0u64;
    let mut last_seq: Option<u64> = None;
    let mut hung_at: Option<(u64, Instant)> = None;
    let mut after_reset = 0u64;
    let silence = Duration::from_secs(5).max(20 * config.period);
    loop {
        let sample = match tokio::time::timeout(silence, measurements.recv_async()).await {
            Ok(Ok(sample)) => sample,
            Ok(Err(_)) => anyhow::bail!("the measurement subscriber closed"),
            Err(_) => anyhow::bail!(
                "no measurement for {silence:?} after {count} (the bridge: {:?})",
                bridge.is_finished()
            ),
        };
        let m: Measurement = match decode(&sample.payload().to_bytes()) {
            Ok(m) => m,
            Err(_) => {
                bad += 1;
                continue;
            }
        };
        count += 1;
        let ok = m.tg_c.is_none()
            && m.distance_mm == 4.0
            && ts_bits(&m)
            && last_seq.is_none_or(|s| m.seq > s);
        bad += u64::from(!ok);
        if !ok {
            tracing::warn!(?m, "a measurement with a value not sent intact");
        }
        last_seq = Some(m.seq);
        if hung_at.is_some() {
            after_reset += 1;
        }
        if hung_at.is_none() && config.reset_at.is_some_and(|at| m.seq >= at) {
            device.hang(board_watchdog + Duration::from_millis(50));
            hung_at = Some((m.seq, Instant::now()));
            after_reset = 0;
        }
        if m.seq + 1 >= config.samples {
            break;
        }
    }

    // The controller stops: the bridge's watchdog must take the board to the minimum power.
    let min_power = limits.inputs.power_w.min;
    stop_controller
        .send(())
        .map_err(|()| anyhow::anyhow!("the controller stopped early"))?;
    let stopped = Instant::now();
    controller
        .await
        .context("the controller's task")?
        .context("the controller")?;
    let allowed = watchdog + WATCHDOG_CHECK + 2 * line_period(config.period) + SLACK;
    let until = stopped + 4 * allowed;
    let mut watchdog_ms = None;
    while Instant::now() < until {
        if device.setpoints().power_w == min_power {
            watchdog_ms = Some(stopped.elapsed().as_secs_f64() * 1e3);
            break;
        }
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    stop_bridge
        .send(())
        .map_err(|()| anyhow::anyhow!("the bridge stopped early"))?;
    let counters = tokio::time::timeout(Duration::from_secs(10), bridge)
        .await
        .context("the bridge did not stop within 10 s")?
        .context("the bridge's task")?
        .context("the bridge")?;
    setpoints.undeclare().await.map_err(zerr)?;

    let received = device.received();
    let seen = seen.lock().unwrap_or_else(|e| e.into_inner()).clone();
    let matched = match_commands(&received, &seen, &text(min_power));
    let fake = device.counters();
    // A damaged line that the checks pass changed a value, or lost only its `\r`.
    let (mut damaged_valid, mut damaged_passing) = (0, 0);
    for l in device.damaged_lines() {
        if let Ok(t) = parse_line(&l.written) {
            damaged_valid += 1;
            damaged_passing += u64::from(parse_line(&l.intact) != Ok(t));
        }
    }
    // A setpoint that came while the board hung waits in the terminal until the board reads
    // again: from the target's time before the hang to the bridge's duty-cycle line after the
    // restart, the board's receipt times say nothing of the bridge's.
    let hung = hung_at.map(|(_, at)| {
        let back = received
            .iter()
            .find(|r| r.at > at && r.line.starts_with("p,"))
            .map_or(Instant::now(), |r| r.at);
        (at.checked_sub(LATENCY_TARGET).unwrap_or(at), back)
    });
    let timed: Vec<Duration> = matched
        .latencies
        .iter()
        .filter(|(arrived, _)| hung.is_none_or(|(from, to)| !(from..=to).contains(arrived)))
        .map(|&(_, d)| d)
        .collect();
    let mut latency =
        hdrhistogram::Histogram::<u64>::new_with_bounds(1, 60_000_000, 3).expect("valid bounds");
    for d in &timed {
        let _ = latency.record((d.as_micros() as u64).max(1));
    }
    let later = timed.iter().filter(|&&d| d > LATENCY_TARGET).count() as u64;
    for (arrived, d) in matched
        .latencies
        .iter()
        .filter(|(_, d)| *d > LATENCY_TARGET)
    {
        tracing::debug!(
            latency_us = d.as_micros() as u64,
            since_hang_ms =
                hung.map(|(h, _)| arrived.saturating_duration_since(h).as_secs_f64() * 1e3),
            before_hang_ms =
                hung.map(|(h, _)| h.saturating_duration_since(*arrived).as_secs_f64() * 1e3),
            "a setpoint late at the board"
        );
    }
    let reset = hung_at.map(|(seq, at)| ResetFigures {
        at_sample: seq,
        restarts: fake.restarts,
        reopens: counters.reopens,
        back_in_charge_ms: matched
            .first_after(at, &received)
            .map(|t| t.duration_since(at).as_secs_f64() * 1e3),
        measurements_after: after_reset,
    });
    Ok(SoakReport {
        samples: config.samples,
        period_ms: config.period.as_secs_f64() * 1e3,
        measurements: count,
        bad_measurements: bad,
        lines: fake.lines,
        corrupted_lines: fake.corrupted,
        damaged_lines: fake.damaged,
        lost_bytes: fake.lost_bytes,
        refused_lines: counters.serial.bad_crc + counters.serial.malformed,
        valid_lines: counters.serial.valid,
        damaged_valid,
        damaged_passing_checks: damaged_passing,
        z_disagreed: counters.serial.z_disagreed,
        setpoints_seen: seen.len() as u64,
        setpoints_accepted: counters.setpoints.accepted,
        setpoints_at_board: matched.latencies.len() as u64,
        foreign_commands: matched.foreign,
        board_rx_overflow: fake.rx_overflow,
        board_latency: LatencySummary::of(&latency),
        later_than_target: later,
        bridge_latency: counters.command_latency,
        watchdog_ms,
        watchdog_allowed_ms: allowed.as_secs_f64() * 1e3,
        reset,
        bridge: counters,
    })
}

/// The board's command lines matched to the setpoints the observer saw.
#[derive(Debug, Default)]
struct Matched {
    /// For each setpoint found at the board: its arrival, and its flow line's time minus it.
    latencies: Vec<(Instant, Duration)>,
    /// Indices into the received lines of the matched flow lines.
    matched_at: Vec<usize>,
    /// Lines the bridge was not meant to send.
    foreign: u64,
}

impl Matched {
    /// When the first setpoint matched to the controller's (not the bridge's resend of its
    /// newest after a restart, which is not matched) reached the board after `after`.
    fn first_after(&self, after: Instant, received: &[Received]) -> Option<Instant> {
        self.matched_at
            .iter()
            .map(|&i| received[i].at)
            .find(|&t| t > after)
    }
}

/// Pairs each `w` line followed by a `q` line with the newest setpoint seen before it with the
/// same texts. A pair right after a duty-cycle line that carries a setpoint older than that
/// line is the bridge's resend of its newest input (after a restart), and a pair at the
/// minimum power the watchdog's: neither is matched nor foreign. Anything else is foreign: an unknown line, a lone `w` or `q`, a pair
/// no setpoint carries.
fn match_commands(received: &[Received], seen: &Seen, min_power: &str) -> Matched {
    let mut out = Matched::default();
    let mut used = vec![false; seen.len()];
    let mut i = 0;
    // The duty-cycle line just before, if the previous line was one.
    let mut after_duty: Option<Instant> = None;
    while i < received.len() {
        let line = &received[i].line;
        let parsed = parse_command(line);
        match parsed {
            Some(('p', _)) => {
                after_duty = Some(received[i].at);
                i += 1;
                continue;
            }
            Some(('w', power)) => {
                let next = received.get(i + 1).and_then(|r| parse_command(&r.line));
                let Some(('q', flow)) = next else {
                    // The bridge's stop sends the minimum power alone.
                    out.foreign += u64::from(power != min_power);
                    i += 1;
                    continue;
                };
                let at = received[i + 1].at;
                // The newest unused setpoint with these texts that came before: the pairs
                // repeat only after 600 setpoints.
                let end = seen.partition_point(|(t, _, _)| *t <= at);
                let found = seen[..end]
                    .iter()
                    .enumerate()
                    .rev()
                    .take(600)
                    .find(|(k, (_, p, q))| !used[*k] && *p == power && *q == flow);
                // Right after a duty-cycle line, a setpoint that came before it is the resend.
                let resend = |t: Instant| after_duty.is_some_and(|duty| t < duty);
                match found {
                    Some((k, (t, _, _))) if !resend(*t) => {
                        used[k] = true;
                        out.latencies.push((*t, at.duration_since(*t)));
                        out.matched_at.push(i + 1);
                    }
                    Some(_) => {}
                    None if power == min_power || after_duty.is_some() => {}
                    None => out.foreign += 1,
                }
                after_duty = None;
                i += 2;
            }
            _ => {
                out.foreign += 1;
                i += 1;
            }
        }
    }
    out
}

/// A command line's letter and its value's text, when it is one of the bridge's: a known
/// letter, a comma, a number with two decimals.
fn parse_command(line: &str) -> Option<(char, String)> {
    let (letter, value) = line.split_once(',')?;
    let letter = letter.chars().next().filter(|_| letter.len() == 1)?;
    let value: f64 = value.parse().ok()?;
    let known = Command::from_letter(letter, value)?;
    let canonical = known.to_line().ok()?;
    (canonical.trim_end() == line).then(|| (letter, text(value)))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(base: Instant, ms: u64) -> Instant {
        base + Duration::from_millis(ms)
    }

    #[test]
    fn commands_are_matched_to_their_setpoints_and_strays_are_foreign() {
        let t0 = Instant::now();
        let r = |ms, line: &str| Received {
            at: at(t0, ms),
            line: line.into(),
        };
        let seen: Seen = vec![
            (at(t0, 1), "2.00".into(), "3.00".into()),
            (at(t0, 10), "2.01".into(), "3.01".into()),
        ];
        let received = vec![
            r(0, "p,100.00"),
            r(3, "w,2.00"),
            r(4, "q,3.00"),
            r(12, "w,2.01"),
            r(13, "q,3.01"),
            // The watchdog's minimum power with the flow kept, then the stop's power alone.
            r(300, "w,1.50"),
            r(301, "q,3.01"),
            r(400, "w,1.50"),
            // Strays: a pair nobody published, a garbled line, a lone flow.
            r(500, "w,4.44"),
            r(501, "q,3.00"),
            r(502, "x,1"),
            r(503, "q,3.00"),
        ];
        let m = match_commands(&received, &seen, "1.50");
        assert_eq!(
            m.latencies,
            vec![
                (at(t0, 1), Duration::from_millis(3)),
                (at(t0, 10), Duration::from_millis(3))
            ]
        );
        assert_eq!(m.foreign, 3);
        assert_eq!(m.first_after(at(t0, 5), &received), Some(at(t0, 13)));
    }

    #[test]
    fn a_resend_after_a_restart_is_neither_matched_nor_foreign() {
        let t0 = Instant::now();
        let seen: Seen = vec![(at(t0, 1), "2.00".into(), "3.00".into())];
        let received = vec![
            Received {
                at: at(t0, 2),
                line: "w,2.00".into(),
            },
            Received {
                at: at(t0, 2),
                line: "q,3.00".into(),
            },
            Received {
                at: at(t0, 90),
                line: "p,100.00".into(),
            },
            Received {
                at: at(t0, 90),
                line: "w,2.00".into(),
            },
            Received {
                at: at(t0, 90),
                line: "q,3.00".into(),
            },
        ];
        let m = match_commands(&received, &seen, "1.50");
        assert_eq!((m.latencies.len(), m.foreign), (1, 0));
    }

    #[test]
    fn the_distinct_pairs_repeat_only_after_600_steps() {
        let mut c = DistinctPairs {
            k: 0,
            flow_min: 1.5,
        };
        let mut pairs = HashSet::new();
        for _ in 0..600 {
            let u = c.input();
            assert!((1.6..=4.6).contains(&u.power_w) && (2.0..=4.0).contains(&u.flow_slm));
            assert!(pairs.insert((text(u.power_w), text(u.flow_slm))), "{u:?}");
            c.k += 1;
        }
        assert!(!pairs.insert((text(c.input().power_w), text(c.input().flow_slm))));
    }

    #[test]
    fn only_the_bridges_own_command_lines_parse() {
        assert_eq!(parse_command("w,2.50"), Some(('w', "2.50".into())));
        assert_eq!(parse_command("p,100.00"), Some(('p', "100.00".into())));
        for stray in ["w,2.5", "w2.50", "k,1.00", "w,2.50x", "", "ww,2.50"] {
            assert_eq!(parse_command(stray), None, "{stray}");
        }
    }
}
