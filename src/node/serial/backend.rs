//! The serial side of a bridge to the lab's jet: opens the Arduino's port, sends setpoints as
//! its commands within the jet's limits, reads and checks its telemetry lines (a bad one is
//! counted and skipped, never used), and combines the latest valid telemetry with the Ts
//! source into a reading. A bridge loop calls [`SerialBackend::next_reading`],
//! [`SerialBackend::apply`] and [`SerialBackend::close`], as [`super::bridge`] does.

use super::protocol::{parse_line, Command, ProtocolError, Telemetry, BAUD};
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
    /// The pause between the power and the flow command (the lab's Python waits 0.05 s).
    pub command_pause: Duration,
}

impl SerialConfig {
    /// `device` at the firmware's rate, with `limits`, waiting 5 s for a first line and
    /// pausing 50 ms between commands, as the lab's scripts do.
    pub fn new(device: impl Into<PathBuf>, limits: JetLimits) -> Self {
        Self {
            device: device.into(),
            baud: BAUD,
            limits,
            first_line_timeout: Duration::from_secs(5),
            command_pause: Duration::from_millis(50),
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
    port: Box<dyn serialport::SerialPort>,
    pending: Vec<u8>,
    ts: Option<TsSource>,
    latest: Option<Telemetry>,
    counters: SerialCounters,
}

impl std::fmt::Debug for SerialBackend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SerialBackend")
            .field("device", &self.config.device)
            .field("counters", &self.counters)
            .finish_non_exhaustive()
    }
}

/// How long one read of the port waits.
const READ_SLICE: Duration = Duration::from_millis(20);

impl SerialBackend {
    /// Opens the port, empties what the board sent before (its first line may be cut, as the
    /// lab's reader knows), and waits for one valid telemetry line: nothing is ever sent to the
    /// jet before then. `ts` is the surface-temperature source, if any.
    pub fn open(config: SerialConfig, ts: Option<TsSource>) -> Result<Self, SerialError> {
        let port = Self::open_port(&config)?;
        let mut backend = Self {
            config,
            port,
            pending: Vec::new(),
            ts,
            latest: None,
            counters: SerialCounters::default(),
        };
        backend.first_line()?;
        Ok(backend)
    }

    /// Opens the port again (after the board was reset or unplugged and its port came back),
    /// keeping the Ts source and the counters, and waits for one valid telemetry line as
    /// [`SerialBackend::open`] does: nothing is sent before it. On an error the old port is
    /// kept (closed or not), and a later call may try again.
    pub fn reopen(&mut self) -> Result<(), SerialError> {
        self.port = Self::open_port(&self.config)?;
        self.pending.clear();
        self.latest = None;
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
        match self.port.read(&mut buf) {
            Ok(n) => self.pending.extend_from_slice(&buf[..n]),
            Err(e) if matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::WouldBlock) => {}
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(e) => return Err(self.io(e)),
        }
        Ok(())
    }

    /// The next valid telemetry line within `timeout`, skipping and counting bad ones.
    fn next_telemetry(&mut self, timeout: Duration) -> Result<Option<Telemetry>, SerialError> {
        let until = Instant::now() + timeout;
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
            if Instant::now() >= until {
                return Ok(None);
            }
            self.fill()?;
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
        self.send(Command::Power(sent.power_w))?;
        std::thread::sleep(self.config.command_pause);
        self.send(Command::Flow(sent.flow_slm))?;
        Ok(sent)
    }

    /// Writes one command.
    pub fn send(&mut self, c: Command) -> Result<(), SerialError> {
        let line = c
            .to_line()
            .map_err(|e| self.io(std::io::Error::new(ErrorKind::InvalidInput, e)))?;
        self.port
            .write_all(line.as_bytes())
            .and_then(|()| self.port.flush())
            .map_err(|e| self.io(e))?;
        self.counters.commands += 1;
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
