//! A simulated lab Arduino (firmware v14, see [`super`]) on a Linux pseudo-terminal, with a
//! jet behind it simulated by a [`PlantModel`] (a calibrated plant variant, say). Tests open
//! [`FakeDevice::path`] as a serial port and speak the protocol to it.
//!
//! In the library rather than in `tests/support`, so that the integration tests of every
//! package (the plant node's bridge tests, later) and a lab's dry run can use the same device.
//!
//! What it does as the firmware does: commands `c,value\n` read with `toFloat`, saturated to
//! the firmware's ranges, one per loop (the rest waits in a 64-byte receive buffer, beyond
//! which bytes are lost); no acknowledgement (v14's messages are compiled out; `debug_acks`
//! prints them as its DEBUG build would, to test that a reader skips text lines); one
//! telemetry line per period with the CRC; the embedded power loop's target `w × p / 100`,
//! kept when it leaves 1–10 W (the firmware's no-op clamps); the applied voltage saturated at
//! 10; the Z stepper moving 0.04 mm per line; the 8 s hardware watchdog, which restarts the
//! board with its default setpoints when its loop hangs (see [`FakeDevice::hang`]). What it
//! adds for tests: a fraction of lines with one byte changed, a fraction with one byte dropped,
//! a fraction of bytes lost, and a log of the command lines received with their times.
//!
//! Its own choices, not the firmware's (which has real electrodes): the power the electrodes
//! deliver follows the loop's target with a first-order lag, and needs `volts_per_watt` of the
//! applied voltage, so it saturates at `10 / volts_per_watt` W; the embedded temperature
//! reads the simulated surface temperature.

use super::protocol::{format_line, Command, Telemetry, Z_TRAVEL_PER_LINE_MM};
use crate::plant::{Inputs, Plant, PlantModel};
use nix::fcntl::{fcntl, FcntlArg, OFlag};
use nix::poll::{poll, PollFd, PollFlags, PollTimeout};
use nix::sys::termios::{cfmakeraw, tcgetattr, tcsetattr, SetArg};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::fs::File;
use std::io::{ErrorKind, Read, Write};
use std::os::fd::{AsFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The firmware's watchdog time (`WDTO_8S`).
pub const FIRMWARE_WATCHDOG: Duration = Duration::from_secs(8);

/// How the fake device behaves.
#[derive(Debug, Clone)]
pub struct FakeConfig {
    /// Time between telemetry lines (wall clock).
    pub period: Duration,
    /// Simulated seconds of the jet per second of wall clock (1 for real time; more to run a
    /// long experiment quickly).
    pub time_scale: f64,
    /// The jet behind the board.
    pub model: PlantModel,
    /// Fraction of lines with one byte changed (0–1).
    pub corrupt_fraction: f64,
    /// Fraction of lines with one byte dropped (0–1).
    pub drop_fraction: f64,
    /// Fraction of the bytes written that are lost on the line (0–1), the final `\n` of a
    /// line among them (two lines then run together).
    pub lost_byte_fraction: f64,
    /// Keep every command line the board receives, with when it was read
    /// ([`FakeDevice::received`]), and every telemetry line it damaged
    /// ([`FakeDevice::damaged_lines`]); off by default, so that a long dry run keeps no log.
    pub record: bool,
    /// The seed of the corruption.
    pub seed: u64,
    /// Print the DEBUG build's messages in answer to commands.
    pub debug_acks: bool,
    /// Applied voltage (0–10) per watt delivered (see the module documentation).
    pub volts_per_watt: f64,
    /// The time constant of the delivered power, s (simulated).
    pub power_lag_s: f64,
    /// The hardware watchdog's time ([`FIRMWARE_WATCHDOG`]; shorter in tests).
    pub watchdog: Duration,
}

impl Default for FakeConfig {
    /// The built-in model in real time, a line every 20 ms, no corruption, 2 V per watt (5 W at
    /// most), a 0.2 s power lag, the firmware's 8 s watchdog.
    fn default() -> Self {
        Self {
            period: Duration::from_millis(20),
            time_scale: 1.0,
            model: PlantModel::default(),
            corrupt_fraction: 0.0,
            drop_fraction: 0.0,
            lost_byte_fraction: 0.0,
            record: false,
            seed: 0,
            debug_acks: false,
            volts_per_watt: 2.0,
            power_lag_s: 0.2,
            watchdog: FIRMWARE_WATCHDOG,
        }
    }
}

/// The firmware's setpoints, after its saturation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoints {
    /// `w`, W.
    pub power_w: f64,
    /// `q`, slm.
    pub flow_slm: f64,
    /// `p`, %.
    pub duty_pct: f64,
    /// `f`, kHz.
    pub frequency_khz: f64,
    /// `d`, mm.
    pub distance_mm: f64,
    /// `o`.
    pub secondary_flow: f64,
    /// `x`, mm.
    pub x_mm: f64,
    /// `y`, mm.
    pub y_mm: f64,
    /// `v` (v12's; kept, unused).
    pub voltage: f64,
}

impl Setpoints {
    /// The values after a (re)start of the board (the firmware's initialisers).
    pub const DEFAULT: Setpoints = Setpoints {
        power_w: 0.0,
        flow_slm: 0.0,
        duty_pct: 0.0,
        frequency_khz: 20.0,
        distance_mm: 4.0,
        secondary_flow: 0.0,
        x_mm: 0.0,
        y_mm: 0.0,
        voltage: 0.1,
    };

    /// Applies `c` as the firmware does, saturated to its range.
    pub fn apply(&mut self, c: Command) {
        let (lo, hi) = c.firmware_range();
        let v = c.value().clamp(lo, hi);
        match c {
            Command::Power(_) => self.power_w = v,
            Command::Flow(_) => self.flow_slm = v,
            Command::Duty(_) => self.duty_pct = v,
            Command::Frequency(_) => self.frequency_khz = v,
            Command::Distance(_) => self.distance_mm = v,
            Command::SecondaryFlow(_) => self.secondary_flow = v,
            Command::X(_) => self.x_mm = v,
            Command::Y(_) => self.y_mm = v,
            Command::Voltage(_) => self.voltage = v,
        }
    }
}

/// What the fake device counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FakeCounters {
    /// Telemetry lines written.
    pub lines: u64,
    /// Of them, with one byte changed.
    pub corrupted: u64,
    /// Of them, with one byte dropped.
    pub dropped: u64,
    /// Bytes lost on the line ([`FakeConfig::lost_byte_fraction`]).
    pub lost_bytes: u64,
    /// Lines with any damage (a byte changed, dropped or lost).
    pub damaged: u64,
    /// Command bytes lost because the receive buffer was full (the firmware's 64 bytes).
    pub rx_overflow: u64,
    /// Lines lost because nobody read the port (its buffer was full).
    pub overflowed: u64,
    /// Commands applied (a known letter).
    pub commands: u64,
    /// Lines read that were no command.
    pub unknown: u64,
    /// Restarts of the board (watchdog or reset).
    pub restarts: u64,
}

/// What the device thread and the handle share.
#[derive(Debug)]
struct Shared {
    setpoints: Setpoints,
    counters: FakeCounters,
    ts_c: f64,
    delivered_w: f64,
    hang_until: Option<Instant>,
    restart: bool,
    received: Vec<Received>,
    damaged_lines: Vec<DamagedLine>,
}

/// A telemetry line the board damaged.
#[derive(Debug, Clone, PartialEq)]
pub struct DamagedLine {
    /// What it meant to write.
    pub intact: String,
    /// What it wrote (lossy UTF-8).
    pub written: String,
}

/// A command line as it came over the line to the board (before its receive buffer, which
/// may lose bytes of it when full).
#[derive(Debug, Clone, PartialEq)]
pub struct Received {
    /// When its last byte was read from the terminal.
    pub at: Instant,
    /// The line, without its `\n`.
    pub line: String,
}

/// A running fake Arduino; stopped when dropped.
#[derive(Debug)]
pub struct FakeDevice {
    path: PathBuf,
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    /// The terminal's own end, held so that the device survives a reader that closes it.
    _slave: OwnedFd,
}

impl FakeDevice {
    /// Opens a pseudo-terminal and starts the board on it, its jet at rest at the steady state
    /// of 1.5 W and 3 slm at 4 mm (the board's own setpoints start at the firmware's defaults).
    pub fn start(config: FakeConfig) -> std::io::Result<Self> {
        let pty = nix::pty::openpty(None, None)?;
        let mut raw = tcgetattr(&pty.slave)?;
        cfmakeraw(&mut raw);
        tcsetattr(&pty.slave, SetArg::TCSANOW, &raw)?;
        let path = nix::unistd::ttyname(&pty.slave)?;
        fcntl(pty.master.as_fd(), FcntlArg::F_SETFL(OFlag::O_NONBLOCK))?;
        let plant = Plant::new(
            &config.model,
            Inputs {
                power_w: 1.5,
                flow_slm: 3.0,
            },
            4.0,
        )
        .map_err(|e| std::io::Error::new(ErrorKind::InvalidInput, e.to_string()))?;
        let shared = Arc::new(Mutex::new(Shared {
            setpoints: Setpoints::DEFAULT,
            counters: FakeCounters::default(),
            ts_c: plant.outputs().ts_c,
            delivered_w: 0.0,
            hang_until: None,
            restart: false,
            received: Vec::new(),
            damaged_lines: Vec::new(),
        }));
        let stop = Arc::new(AtomicBool::new(false));
        let board = Board {
            rng: ChaCha8Rng::seed_from_u64(config.seed),
            config,
            port: File::from(pty.master),
            shared: shared.clone(),
            stop: stop.clone(),
            plant,
            started: Instant::now(),
            pow_mod: 0.0,
            position_mm: Setpoints::DEFAULT.distance_mm,
            input: Vec::new(),
            line: Vec::new(),
            rx_line: Vec::new(),
        };
        let thread = std::thread::Builder::new()
            .name("fake-arduino".into())
            .spawn(move || board.run())?;
        Ok(Self {
            path,
            shared,
            stop,
            thread: Some(thread),
            _slave: pty.slave,
        })
    }

    /// The terminal to open as the serial port (`/dev/pts/N`).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The board's setpoints now.
    pub fn setpoints(&self) -> Setpoints {
        self.lock().setpoints
    }

    /// The counts so far.
    pub fn counters(&self) -> FakeCounters {
        self.lock().counters
    }

    /// Every command line received so far, oldest first, when
    /// [`FakeConfig::record`] is on (else none).
    pub fn received(&self) -> Vec<Received> {
        self.lock().received.clone()
    }

    /// Every telemetry line damaged so far, when [`FakeConfig::record`] is on (else none).
    pub fn damaged_lines(&self) -> Vec<DamagedLine> {
        self.lock().damaged_lines.clone()
    }

    /// The simulated surface temperature now, °C: what the thermal camera would read.
    pub fn surface_temperature_c(&self) -> f64 {
        self.lock().ts_c
    }

    /// The power the electrodes deliver now, W.
    pub fn delivered_power_w(&self) -> f64 {
        self.lock().delivered_w
    }

    /// Makes the board's loop hang for `duration` (a sensor that does not answer): no command
    /// is read and no line written meanwhile; if it lasts the watchdog's time, the board
    /// restarts then with its default setpoints.
    pub fn hang(&self, duration: Duration) {
        self.lock().hang_until = Some(Instant::now() + duration);
    }

    /// Restarts the board now (its reset button): default setpoints, its clock from 0.
    pub fn reset(&self) {
        self.lock().restart = true;
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Shared> {
        self.shared.lock().unwrap_or_else(|e| e.into_inner())
    }
}

impl Drop for FakeDevice {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The board's thread.
struct Board {
    config: FakeConfig,
    rng: ChaCha8Rng,
    port: File,
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
    plant: Plant,
    started: Instant,
    /// The embedded power loop's target, W.
    pow_mod: f64,
    /// Where the Z stepper is, mm.
    position_mm: f64,
    /// The receive buffer: bytes read from the terminal and not yet taken by the loop, at most
    /// [`RX_BUFFER`].
    input: Vec<u8>,
    /// The command being collected (the firmware's `inputString`).
    line: Vec<u8>,
    /// The line being received, for [`FakeDevice::received`].
    rx_line: Vec<u8>,
}

/// The size of the board's receive buffer (the Arduino core's `SERIAL_RX_BUFFER_SIZE`); a byte
/// that comes when it is full is lost.
const RX_BUFFER: usize = 64;

impl Board {
    fn lock(&self) -> std::sync::MutexGuard<'_, Shared> {
        self.shared.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn run(mut self) {
        let mut next_line = Instant::now() + self.config.period;
        while !self.stop.load(Ordering::Relaxed) {
            let hang_until = self.lock().hang_until.take();
            if let Some(until) = hang_until {
                self.hang(until);
                next_line = Instant::now() + self.config.period;
            }
            let restart = std::mem::take(&mut self.lock().restart);
            if restart {
                self.restart();
            }
            let wait = next_line.saturating_duration_since(Instant::now());
            let ms = u16::try_from(wait.as_millis().min(50)).unwrap_or(50);
            let mut fds = [PollFd::new(self.port.as_fd(), PollFlags::POLLIN)];
            if matches!(poll(&mut fds, PollTimeout::from(ms)), Ok(n) if n > 0) {
                self.read_commands();
            }
            if Instant::now() >= next_line {
                next_line += self.config.period;
                self.step();
            }
        }
    }

    /// The loop hangs until `until`, or the watchdog restarts the board first.
    fn hang(&mut self, until: Instant) {
        let bite = Instant::now() + self.config.watchdog;
        while Instant::now() < until.min(bite) && !self.stop.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(5));
        }
        if until >= bite {
            self.restart();
        }
    }

    fn restart(&mut self) {
        let mut s = self.lock();
        s.setpoints = Setpoints::DEFAULT;
        s.counters.restarts += 1;
        drop(s);
        self.pow_mod = 0.0;
        self.started = Instant::now();
        self.input.clear();
        self.line.clear();
    }

    /// Moves what the terminal has into the receive buffer; a byte that finds it full is lost.
    fn read_commands(&mut self) {
        let mut buf = [0u8; 256];
        loop {
            match self.port.read(&mut buf) {
                Ok(0) => return,
                Ok(n) => self.receive(&buf[..n]),
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                // WouldBlock, or EIO while no one holds the other end.
                Err(_) => break,
            }
        }
    }

    fn receive(&mut self, bytes: &[u8]) {
        let at = Instant::now();
        let mut lost = 0;
        let mut lines = Vec::new();
        for &b in bytes {
            // The record is of the line, before the buffer may lose the byte.
            if self.config.record {
                if b == b'\n' {
                    let line = String::from_utf8_lossy(&self.rx_line).into_owned();
                    lines.push(Received { at, line });
                    self.rx_line.clear();
                } else {
                    self.rx_line.push(b);
                }
            }
            if self.input.len() >= RX_BUFFER {
                lost += 1;
            } else {
                self.input.push(b);
            }
        }
        let mut s = self.lock();
        s.counters.rx_overflow += lost;
        s.received.extend(lines);
    }

    /// The firmware's `get_serial`: takes bytes from the receive buffer up to the first `\n`
    /// and runs that one command; the rest waits for the next loop.
    fn take_command(&mut self) {
        let Some(end) = self.input.iter().position(|&b| b == b'\n') else {
            self.line.append(&mut self.input);
            return;
        };
        self.line.extend(self.input.drain(..=end));
        let line = std::mem::take(&mut self.line);
        self.command(&String::from_utf8_lossy(&line));
    }

    /// One command line, as `manual_input` takes it: the first character, and the value from
    /// the third on.
    fn command(&mut self, line: &str) {
        let mut chars = line.chars();
        let letter = chars.next().unwrap_or('\n');
        let value = arduino_to_float(line.get(2..).unwrap_or(""));
        let Some(c) = Command::from_letter(letter, value) else {
            self.lock().counters.unknown += 1;
            return;
        };
        {
            let mut s = self.lock();
            s.setpoints.apply(c);
            s.counters.commands += 1;
        }
        if self.config.debug_acks {
            let ack = match c {
                Command::Voltage(_) => "voltage set!",
                Command::Frequency(_) => "frequency set!",
                Command::Flow(_) => "flowrate set!",
                // The firmware's text for both.
                Command::SecondaryFlow(_) | Command::Power(_) => "Second flowrate set!",
                Command::Distance(_) | Command::X(_) | Command::Y(_) => "stepper distance set!",
                Command::Duty(_) => "duty cycle set!",
            };
            self.write(format!("{ack}\r\n").as_bytes());
        }
    }

    /// One loop of the firmware: the power loop, the stepper, the jet over one period, and the
    /// telemetry line.
    fn step(&mut self) {
        self.take_command();
        let sp = self.lock().setpoints;
        let target = sp.power_w * sp.duty_pct / 100.0;
        if (1.0..=10.0).contains(&target) {
            self.pow_mod = target;
        }
        let dt_s = self.config.period.as_secs_f64() * self.config.time_scale;
        let max_w = 10.0 / self.config.volts_per_watt;
        let before = self.lock().delivered_w;
        let alpha = 1.0 - (-dt_s / self.config.power_lag_s.max(1e-9)).exp();
        let delivered = (before + alpha * (self.pow_mod - before)).clamp(0.0, max_w);
        let travel =
            (sp.distance_mm - self.position_mm).clamp(-Z_TRAVEL_PER_LINE_MM, Z_TRAVEL_PER_LINE_MM);
        self.position_mm += travel;
        let u = Inputs {
            power_w: delivered,
            // The model needs some flow; a board at flow 0 has no plasma anyway.
            flow_slm: sp.flow_slm.max(0.1),
        };
        let ts_c = match self.plant.advance(u, self.position_mm.max(0.1), dt_s) {
            Ok(y) => y.ts_c,
            Err(_) => self.lock().ts_c,
        };
        let v_rms = delivered.sqrt();
        let t = Telemetry {
            millis: self.started.elapsed().as_millis() as f64,
            applied_voltage: delivered * self.config.volts_per_watt,
            frequency_khz: sp.frequency_khz,
            flow_slm: sp.flow_slm,
            distance_mm: self.position_mm,
            duty_pct: sp.duty_pct,
            intensity_1: (delivered * 100.0).round().clamp(0.0, 1023.0) as u32,
            intensity_2: (delivered * 90.0).round().clamp(0.0, 1023.0) as u32,
            embedded_voltage: v_rms,
            embedded_temperature_c: ts_c,
            embedded_current: v_rms,
            x_mm: sp.x_mm,
            y_mm: sp.y_mm,
            secondary_flow: sp.secondary_flow,
            power_setpoint_w: sp.power_w,
            embedded_power_w: delivered,
        };
        let intact = format_line(&t);
        let mut line = intact.clone().into_bytes();
        let (mut corrupted, mut dropped) = (false, false);
        // Neither touches the final `\n`, so that the next line starts afresh.
        let body = line.len() - 1;
        if self
            .rng
            .random_bool(self.config.corrupt_fraction.clamp(0.0, 1.0))
        {
            let at = self.rng.random_range(0..body);
            line[at] ^= self.rng.random_range(1..=255u8);
            corrupted = true;
        }
        if self
            .rng
            .random_bool(self.config.drop_fraction.clamp(0.0, 1.0))
        {
            line.remove(self.rng.random_range(0..body));
            dropped = true;
        }
        let before = line.len();
        let lost = self.config.lost_byte_fraction.clamp(0.0, 1.0);
        if lost > 0.0 {
            line.retain(|_| !self.rng.random_bool(lost));
        }
        let lost_bytes = (before - line.len()) as u64;
        let damaged = corrupted || dropped || lost_bytes > 0;
        let record = (damaged && self.config.record).then(|| DamagedLine {
            written: String::from_utf8_lossy(&line).into_owned(),
            intact,
        });
        {
            let mut s = self.lock();
            s.ts_c = ts_c;
            s.delivered_w = delivered;
        }
        let written = self.write(&line);
        let mut s = self.lock();
        if written {
            s.counters.lines += 1;
            s.counters.corrupted += u64::from(corrupted);
            s.counters.dropped += u64::from(dropped);
            s.counters.lost_bytes += lost_bytes;
            s.counters.damaged += u64::from(damaged);
            s.damaged_lines.extend(record);
        } else {
            s.counters.overflowed += 1;
        }
    }

    /// Writes `bytes` whole, or nothing when the terminal's buffer is full (nobody reads).
    fn write(&mut self, bytes: &[u8]) -> bool {
        let mut fds = [PollFd::new(self.port.as_fd(), PollFlags::POLLOUT)];
        if !matches!(poll(&mut fds, PollTimeout::ZERO), Ok(n) if n > 0) {
            return false;
        }
        let mut rest = bytes;
        while !rest.is_empty() {
            match self.port.write(rest) {
                Ok(n) => rest = &rest[n..],
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) if e.kind() == ErrorKind::WouldBlock => {
                    std::thread::sleep(Duration::from_micros(200));
                }
                Err(_) => return false,
            }
        }
        true
    }
}

/// Arduino's `String::toFloat`: the longest leading decimal number (after spaces), 0 when
/// there is none.
pub fn arduino_to_float(text: &str) -> f64 {
    let t = text.trim_start();
    let mut end = 0;
    let (mut seen_digit, mut seen_point) = (false, false);
    for (i, c) in t.char_indices() {
        match c {
            '+' | '-' if i == 0 => {}
            '0'..='9' => seen_digit = true,
            '.' if !seen_point => seen_point = true,
            _ => break,
        }
        end = i + c.len_utf8();
    }
    if !seen_digit {
        return 0.0;
    }
    t[..end].trim_end_matches('.').parse().unwrap_or(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn to_float_reads_as_arduino_does() {
        assert_eq!(arduino_to_float("3.50\n"), 3.5);
        assert_eq!(arduino_to_float(" -2.5abc"), -2.5);
        assert_eq!(arduino_to_float("abc"), 0.0);
        assert_eq!(arduino_to_float(""), 0.0);
        assert_eq!(arduino_to_float("7."), 7.0);
    }

    #[test]
    fn setpoints_saturate_as_the_firmware_does() {
        let mut s = Setpoints::DEFAULT;
        s.apply(Command::Power(20.0));
        s.apply(Command::Flow(-1.0));
        s.apply(Command::Duty(5.0));
        s.apply(Command::Frequency(25.0));
        s.apply(Command::Distance(30.0));
        assert_eq!(
            (
                s.power_w,
                s.flow_slm,
                s.duty_pct,
                s.frequency_khz,
                s.distance_mm
            ),
            (12.0, 0.0, 10.0, 20.0, 15.0)
        );
    }
}
