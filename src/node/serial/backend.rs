//! The serial side of a bridge to the lab's jet: opens the Arduino's port, sends setpoints as
//! its commands within the jet's limits, reads and checks its telemetry lines (a bad one is
//! counted and skipped, never used), and combines the latest valid telemetry with the Ts
//! source into a reading. A bridge loop calls [`SerialBackend::next_reading`],
//! [`SerialBackend::apply`] and [`SerialBackend::close`], as [`super::bridge`] does.

use super::protocol::{parse_line, Command, ProtocolError, Telemetry, BAUD, Z_TRAVEL_PER_LINE_MM};
use super::ts_source::{TsEvent, TsReading, TsSource};
use crate::limits::JetLimits;
use crate::plant::Inputs;
use std::io::{ErrorKind, Read, Write};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// How to reach the board.
#[derive(Debug, Clone)]
pub struct SerialConfig {
    /// The port (`/dev/ttyACM0` on Linux).
    pub device: PathBuf,
    /// Its rate, baud ([`BAUD`], the firmware's).
    pub baud: u32,
    /// The jet's limits: setpoints are clamped into its input bounds before they are sent.
    pub limits: JetLimits,
    /// How long [`SerialBackend::open`] waits for the first valid telemetry line.
    pub first_line_timeout: Duration,
    /// The pause between the power and the flow command. Zero (the default) writes both in
    /// one write: the firmware's `get_serial` takes one line per loop and leaves the rest in
    /// its 64-byte receive buffer, which holds the two (14 bytes) with room to spare. The lab's
    /// Python waits 0.05 s; a pause here delays the flow command by as much.
    pub command_pause: Duration,
}

impl SerialConfig {
    /// `device` at the firmware's rate, with `limits`, waiting 5 s for a first line, the power
    /// and flow commands written together.
    pub fn new(device: impl Into<PathBuf>, limits: JetLimits) -> Self {
        Self {
            device: device.into(),
            baud: BAUD,
            limits,
            first_line_timeout: Duration::from_secs(5),
            command_pause: Duration::ZERO,
        }
    }
}

/// Why the backend stopped or refused.
#[derive(Debug, thiserror::Error)]
pub enum SerialError {
    /// The port could not be opened or configured (no such device, a refused rate).
    #[error("serial port {device}: {source}")]
    Open {
        /// The port.
        device: String,
        /// What the port said.
        source: serialport::Error,
    },
    /// Reading or writing the port failed.
    #[error("serial port {device}: {source}")]
    Io {
        /// The port.
        device: String,
        /// What failed.
        source: std::io::Error,
    },
    /// No valid telemetry line within the time.
    #[error("no valid telemetry line from {device} within {waited:?} ({counters:?})")]
    NoTelemetry {
        /// The port.
        device: String,
        /// How long it waited.
        waited: Duration,
        /// What it read meanwhile.
        counters: SerialCounters,
    },
    /// A setpoint with a NaN or infinite value: nothing sent.
    #[error("non-finite setpoint {0:?}: nothing sent")]
    NonFinite(Inputs),
}

/// What the backend counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct SerialCounters {
    /// Lines read (up to a `\n`).
    pub lines: u64,
    /// Valid telemetry lines.
    pub valid: u64,
    /// Lines whose CRC did not match.
    pub bad_crc: u64,
    /// Lines of the wrong layout (short, run together, garbled, not numeric, bad CRC field).
    pub malformed: u64,
    /// Valid lines whose Z position disagreed with the valid line before them by more than
    /// the stepper travels in the lines between (a CRC-8 check misses one damaged line in
    /// 256): their Z is not used.
    pub z_disagreed: u64,
    /// Setpoints clamped into the jet's bounds before they were sent.
    pub clamped: u64,
    /// Commands written.
    pub commands: u64,
}

/// A reading: the newest valid telemetry and the newest Ts.
#[derive(Debug, Clone, PartialEq)]
pub struct SerialReading {
    /// The telemetry line.
    pub telemetry: Telemetry,
    /// The Z position (the tip-to-substrate distance), mm, once two valid lines in a row
    /// agree on it within the stepper's travel: the newest such line's, else `None` (just
    /// after the port opened, or when the newest line disagrees with the one before).
    pub distance_mm: Option<f64>,
    /// When it was read.
    pub at: Instant,
    /// The newest Ts reading, if the source has given one.
    pub ts: Option<TsReading>,
    /// What the Ts source reported since the previous reading.
    pub ts_events: Vec<TsEvent>,
}

/// The open port and what it has read.
pub struct SerialBackend {
    config: SerialConfig,
    /// `None` between the close of a port and its reopening.
    port: Option<Box<dyn serialport::SerialPort>>,
    pending: Vec<u8>,
    ts: Option<TsSource>,
    latest: Option<Telemetry>,
    z: ZConfirmation,
    counters: SerialCounters,
}

/// The Z position of the valid lines, used only when two in a row agree on it within what the
/// stepper travels over the lines between them (each line is one loop of the firmware): a
/// damaged line that passed the CRC (one in 256 of those that keep the layout does) and
/// changed Z disagrees with its neighbours, and its Z is never used; a Z that truly moves
/// agrees line by line.
#[derive(Debug, Clone, Copy, Default)]
struct ZConfirmation {
    /// The previous valid line's Z, mm, and its number among the lines read.
    previous: Option<(f64, u64)>,
    /// The newest Z two lines in a row agreed on, if the newest line did.
    confirmed: Option<f64>,
}

impl ZConfirmation {
    /// The Z, mm, of the valid line numbered `line` among the lines read; `false` when it
    /// disagrees with the previous valid line's.
    fn observe(&mut self, z: f64, line: u64) -> bool {
        let agrees = self.previous.is_none_or(|(prev, prev_line)| {
            let lines = line.saturating_sub(prev_line) as f64;
            (z - prev).abs() <= Z_TRAVEL_PER_LINE_MM * lines + 0.005
        });
        self.confirmed = (agrees && self.previous.is_some()).then_some(z);
        self.previous = Some((z, line));
        agrees
    }
}

impl std::fmt::Debug for SerialBackend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SerialBackend")
            .field("device", &self.config.device)
            .field("counters", &self.counters)
            .finish_non_exhaustive()
    }
}

/// How long one read of the port waits: a setpoint that comes while the thread reads waits at
/// most this long to be written, and an idle bridge wakes this often (a second thread
/// writing through a clone of the port would not wait, but would have to follow the port
/// through every reopen).
const READ_SLICE: Duration = Duration::from_millis(1);

impl SerialBackend {
    /// Opens the port, empties what the board sent before (its first line may be cut, as the
    /// lab's reader knows), and waits for one valid telemetry line: nothing is ever sent to the
    /// jet before then. `ts` is the surface-temperature source, if any.
    pub fn open(config: SerialConfig, ts: Option<TsSource>) -> Result<Self, SerialError> {
        let port = Self::open_port(&config)?;
        let mut backend = Self {
            config,
            port: Some(port),
            pending: Vec::new(),
            ts,
            latest: None,
            z: ZConfirmation::default(),
            counters: SerialCounters::default(),
        };
        backend.first_line()?;
        Ok(backend)
    }

    /// Opens the port again (after the board was reset or unplugged and its port came back),
    /// keeping the Ts source and the counters, and waits for one valid telemetry line as
    /// [`SerialBackend::open`] does: nothing is sent before it. The old port is closed first;
    /// on an error a later call may try again (until then reads and writes fail).
    pub fn reopen(&mut self) -> Result<(), SerialError> {
        // The old port first: the port is opened for exclusive use (TIOCEXCL), and a board
        // that restarted behind a USB chip that stayed (an Uno's) keeps the same terminal.
        self.port = None;
        self.port = Some(Self::open_port(&self.config)?);
        self.pending.clear();
        self.latest = None;
        self.z = ZConfirmation::default();
        self.first_line()
    }

    fn open_port(config: &SerialConfig) -> Result<Box<dyn serialport::SerialPort>, SerialError> {
        let device = config.device.display().to_string();
        let port = serialport::new(device.clone(), config.baud)
            .timeout(READ_SLICE)
            .open()
            .map_err(|source| SerialError::Open { device, source })?;
        let _ = port.clear(serialport::ClearBuffer::Input);
        Ok(port)
    }

    /// Skips the rest of a line cut by the clear, then waits for one valid line.
    fn first_line(&mut self) -> Result<(), SerialError> {
        // The rest of a line cut by the clear is not a line.
        self.discard_partial_line()?;
        let waited = self.config.first_line_timeout;
        match self.next_telemetry(waited)? {
            Some(_) => Ok(()),
            None => Err(SerialError::NoTelemetry {
                device: self.config.device.display().to_string(),
                waited,
                counters: self.counters,
            }),
        }
    }

    fn closed(&self) -> SerialError {
        self.io(std::io::Error::new(
            ErrorKind::NotConnected,
            "the port is closed (its reopening failed)",
        ))
    }

    fn io(&self, source: std::io::Error) -> SerialError {
        SerialError::Io {
            device: self.config.device.display().to_string(),
            source,
        }
    }

    /// Reads up to the next `\n` and throws it away.
    fn discard_partial_line(&mut self) -> Result<(), SerialError> {
        let until = Instant::now() + self.config.first_line_timeout;
        while Instant::now() < until {
            self.fill()?;
            if let Some(end) = self.pending.iter().position(|&b| b == b'\n') {
                self.pending.drain(..=end);
                return Ok(());
            }
        }
        Ok(())
    }

    /// Reads what the port has (waiting one slice at most).
    fn fill(&mut self) -> Result<(), SerialError> {
        let mut buf = [0u8; 512];
        let Some(port) = self.port.as_mut() else {
            return Err(self.closed());
        };
        match port.read(&mut buf) {
            Ok(n) => self.pending.extend_from_slice(&buf[..n]),
            Err(e) if matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::WouldBlock) => {}
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(e) => return Err(self.io(e)),
        }
        Ok(())
    }

    /// The next valid telemetry line within `timeout` (one read of the port at least, so a
    /// zero timeout takes what the port has now), skipping and counting bad ones.
    fn next_telemetry(&mut self, timeout: Duration) -> Result<Option<Telemetry>, SerialError> {
        let until = Instant::now() + timeout;
        let mut read = false;
        loop {
            while let Some(end) = self.pending.iter().position(|&b| b == b'\n') {
                let line: Vec<u8> = self.pending.drain(..=end).collect();
                self.counters.lines += 1;
                let parsed = match std::str::from_utf8(&line) {
                    Ok(text) => parse_line(text),
                    Err(e) => Err(ProtocolError::Garbled {
                        byte: line[e.valid_up_to()],
                        at: e.valid_up_to(),
                    }),
                };
                match parsed {
                    Ok(t) => {
                        self.counters.valid += 1;
                        if !self.z.observe(t.distance_mm, self.counters.lines) {
                            self.counters.z_disagreed += 1;
                        }
                        self.latest = Some(t);
                        return Ok(Some(t));
                    }
                    Err(ProtocolError::Crc { .. }) => self.counters.bad_crc += 1,
                    Err(e) => {
                        self.counters.malformed += 1;
                        tracing::debug!(error = %e, "telemetry line skipped");
                    }
                }
            }
            if read && Instant::now() >= until {
                return Ok(None);
            }
            self.fill()?;
            read = true;
        }
    }

    /// The next reading: the next valid telemetry line within `timeout` (bad ones are skipped
    /// and counted) with the newest Ts. `None` when no valid line came in time.
    pub fn next_reading(
        &mut self,
        timeout: Duration,
    ) -> Result<Option<SerialReading>, SerialError> {
        let Some(telemetry) = self.next_telemetry(timeout)? else {
            return Ok(None);
        };
        let at = Instant::now();
        let mut ts_events = Vec::new();
        if let Some(ts) = &mut self.ts {
            // What the source has now, without waiting.
            loop {
                let (reading, event) = ts.next(Duration::ZERO);
                ts_events.extend(event);
                if reading.is_none() {
                    break;
                }
            }
        }
        Ok(Some(SerialReading {
            telemetry,
            distance_mm: self.z.confirmed,
            at,
            ts: self.ts.as_ref().and_then(TsSource::last),
            ts_events,
        }))
    }

    /// Sends `u` as the power (`w`) and flow (`q`) commands, clamped into the jet's input
    /// bounds; returns what was sent. A non-finite value is refused and nothing is sent.
    pub fn apply(&mut self, u: Inputs) -> Result<Inputs, SerialError> {
        if !(u.power_w.is_finite() && u.flow_slm.is_finite()) {
            return Err(SerialError::NonFinite(u));
        }
        let sent = self.config.limits.inputs.clamp(u);
        self.counters.clamped += u64::from(sent != u);
        let (power, flow) = (Command::Power(sent.power_w), Command::Flow(sent.flow_slm));
        if self.config.command_pause.is_zero() {
            self.send_all(&[power, flow])?;
        } else {
            self.send(power)?;
            std::thread::sleep(self.config.command_pause);
            self.send(flow)?;
        }
        Ok(sent)
    }

    /// Writes one command.
    pub fn send(&mut self, c: Command) -> Result<(), SerialError> {
        self.send_all(&[c])
    }

    /// Writes `commands` in one write, one line each.
    fn send_all(&mut self, commands: &[Command]) -> Result<(), SerialError> {
        let mut text = String::with_capacity(16 * commands.len());
        for c in commands {
            let line = c
                .to_line()
                .map_err(|e| self.io(std::io::Error::new(ErrorKind::InvalidInput, e)))?;
            text.push_str(&line);
        }
        let Some(port) = self.port.as_mut() else {
            return Err(self.closed());
        };
        port.write_all(text.as_bytes())
            .and_then(|()| port.flush())
            .map_err(|e| self.io(e))?;
        self.counters.commands += commands.len() as u64;
        Ok(())
    }

    /// The newest valid telemetry.
    pub fn latest(&self) -> Option<Telemetry> {
        self.latest
    }

    /// The counts so far.
    pub fn counters(&self) -> SerialCounters {
        self.counters
    }

    /// Leaves the jet at its safe input (the minimum power of its bounds, the flow as it was:
    /// stopping the helium lets air into the jet) and closes the port.
    pub fn close(mut self) -> Result<SerialCounters, SerialError> {
        let power = self.config.limits.inputs.power_w.min;
        self.send(Command::Power(power))?;
        Ok(self.counters)
    }
}

#[cfg(test)]
mod tests {
    use super::super::protocol::{format_line, line_crc};
    use super::*;

    #[test]
    fn a_damaged_line_that_passes_the_crc_never_gives_its_z() {
        // A line at Z = 12.00 mm loses the "1" of its Z: "2.00" keeps the layout, and the CRC
        // it carries is made to match (as one in 256 such lines does by chance).
        let good = Telemetry {
            millis: 52_310.0,
            applied_voltage: 5.2,
            frequency_khz: 20.0,
            flow_slm: 3.0,
            distance_mm: 12.0,
            duty_pct: 100.0,
            intensity_1: 260,
            intensity_2: 234,
            embedded_voltage: 1.61,
            embedded_temperature_c: 41.3,
            embedded_current: 1.61,
            x_mm: 0.0,
            y_mm: 0.0,
            secondary_flow: 0.0,
            power_setpoint_w: 2.6,
            embedded_power_w: 2.58,
        };
        let text = format_line(&good);
        let (data, _) = text.trim_end().rsplit_once(',').unwrap();
        let damaged_data = data.replacen(",12.00,", ",2.00,", 1);
        assert_ne!(damaged_data, data);
        let damaged = format!("{damaged_data},{}\r\n", line_crc(&damaged_data));
        let parsed = parse_line(&damaged).expect("the check passes the damaged line");
        assert_eq!(parsed.distance_mm, 2.0);

        let mut z = ZConfirmation::default();
        // The first line after an open is not confirmed; the second agrees.
        assert!(z.observe(12.0, 1) && z.confirmed.is_none());
        assert!(z.observe(12.0, 2) && z.confirmed == Some(12.0));
        // The damaged line disagrees, and so does the good one after it (with the damaged one).
        assert!(!z.observe(parsed.distance_mm, 3) && z.confirmed.is_none());
        assert!(!z.observe(12.0, 4) && z.confirmed.is_none());
        assert!(z.observe(12.0, 5) && z.confirmed == Some(12.0));
        // A stepper that moves 0.04 mm per line, with two bad lines skipped, agrees.
        assert!(z.observe(12.04, 6) && z.observe(12.16, 9) && z.confirmed == Some(12.16));
        assert!(!z.observe(12.30, 10));
    }
}
