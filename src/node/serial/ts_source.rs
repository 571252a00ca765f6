//! The surface temperature Ts, from outside the Arduino: a lab's own camera program that prints
//! one Ts per line (°C), or a file or FIFO that one writes to. The lab's Lepton reader
//! (`getSurfaceTemperature` of Mesbah-APPJ's `thermal_camera.py`) plugs in as a command: a
//! loop that prints its return value, flushed, once per frame.
//!
//! Readings are checked ([`TsChecks`]): one equal to the previous one (the camera sent the same
//! frame again, as a frozen Lepton does), none within a time (the source stopped), or a change
//! faster than a rate (°C/s, not physical for the jet's surface) is reported as a [`TsEvent`].

use std::io::{BufRead, BufReader, Read};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

/// Where the Ts readings come from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum TsSourceSpec {
    /// A program and its arguments, started by the bridge; one Ts (°C) per line on its stdout.
    Command(Vec<String>),
    /// A file or FIFO read line by line: a FIFO is read across its writers (one after another); a
    /// regular file is followed as it grows (as `tail -f`).
    File(PathBuf),
}

/// What is checked of the readings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TsChecks {
    /// No reading for longer than this is [`TsEvent::Stopped`].
    pub max_silence: Duration,
    /// A change faster than this, °C/s, is [`TsEvent::Jump`]. The rate is taken between the
    /// readings' arrivals, so a source must print each frame as it comes (flushed, not in
    /// batches).
    pub max_rate_c_per_s: f64,
}

impl Default for TsChecks {
    /// Two seconds of silence (the lab samples every 0.5–1 s); 20 °C/s, far above what the
    /// jet's surface does (a few °C/s after a power step).
    fn default() -> Self {
        Self {
            max_silence: Duration::from_secs(2),
            max_rate_c_per_s: 20.0,
        }
    }
}

/// Something wrong with the readings.
#[derive(Debug, Clone, PartialEq)]
pub enum TsEvent {
    /// The reading equals the previous one exactly: the same frame again. `times` counts the
    /// repeats in a row.
    Repeated {
        /// Repeats in a row so far.
        times: u32,
    },
    /// The reading changed faster than the configured rate.
    Jump {
        /// The change, °C.
        delta_c: f64,
        /// Its rate, °C/s.
        rate_c_per_s: f64,
    },
    /// No reading within the configured time.
    Stopped {
        /// Time since the last reading (or the start).
        silent: Duration,
    },
    /// A line that is not a finite number; it is not a reading.
    NotANumber {
        /// The line.
        line: String,
    },
    /// The source ended (the command exited, the file could not be read); no more readings.
    Ended {
        /// Why.
        reason: String,
    },
}

/// The checks on a stream of readings, without the input/output: what [`TsSource`] applies.
#[derive(Debug, Clone)]
pub struct TsMonitor {
    checks: TsChecks,
    last: Option<(f64, Instant)>,
    repeats: u32,
    since: Instant,
    stop_reported: bool,
}

impl TsMonitor {
    /// A monitor with `checks`, counting silence from `now`.
    pub fn new(checks: TsChecks, now: Instant) -> Self {
        Self {
            checks,
            last: None,
            repeats: 0,
            since: now,
            stop_reported: false,
        }
    }

    /// Takes the reading `ts_c` made at `at`; returns what is wrong with it, if anything.
    pub fn observe(&mut self, ts_c: f64, at: Instant) -> Option<TsEvent> {
        self.stop_reported = false;
        self.since = at;
        let previous = self.last.replace((ts_c, at));
        let (before, then) = previous?;
        if ts_c == before {
            self.repeats += 1;
            return Some(TsEvent::Repeated {
                times: self.repeats,
            });
        }
        self.repeats = 0;
        let delta_c = ts_c - before;
        let dt = at.saturating_duration_since(then).as_secs_f64();
        let rate_c_per_s = if dt > 0.0 {
            delta_c.abs() / dt
        } else {
            f64::INFINITY
        };
        (rate_c_per_s > self.checks.max_rate_c_per_s).then_some(TsEvent::Jump {
            delta_c,
            rate_c_per_s,
        })
    }

    /// [`TsEvent::Stopped`] once when no reading has come for longer than the configured time
    /// at `now` (again after the next reading).
    pub fn check_silence(&mut self, now: Instant) -> Option<TsEvent> {
        let silent = now.saturating_duration_since(self.since);
        if silent <= self.checks.max_silence || self.stop_reported {
            return None;
        }
        self.stop_reported = true;
        Some(TsEvent::Stopped { silent })
    }

    /// The last reading and when it came.
    pub fn last(&self) -> Option<(f64, Instant)> {
        self.last
    }
}

/// A reading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TsReading {
    /// The surface temperature, °C.
    pub ts_c: f64,
    /// When it was read.
    pub at: Instant,
}

/// What a source's reader thread sends: a line with its arrival, or the end.
enum Line {
    Text(String, Instant),
    End(String),
}

/// A running Ts source: a thread reads its lines; [`TsSource::next`] hands out readings and
/// events.
pub struct TsSource {
    lines: Receiver<Line>,
    monitor: TsMonitor,
    child: Option<Child>,
    ended: bool,
}

impl std::fmt::Debug for TsSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TsSource")
            .field("monitor", &self.monitor)
            .finish_non_exhaustive()
    }
}

/// How often a followed regular file is read again at its end.
const FILE_POLL: Duration = Duration::from_millis(20);

impl TsSource {
    /// Starts the source `spec`. A command that cannot be started is refused here, naming it; a
    /// file is opened by the reader thread.
    pub fn start(spec: &TsSourceSpec, checks: TsChecks) -> std::io::Result<Self> {
        let (tx, lines) = mpsc::channel();
        let mut child = None;
        match spec {
            TsSourceSpec::Command(argv) => {
                let (program, args) = argv.split_first().ok_or_else(|| {
                    std::io::Error::new(std::io::ErrorKind::InvalidInput, "an empty Ts command")
                })?;
                let mut c = Command::new(program)
                    .args(args)
                    .stdin(Stdio::null())
                    .stdout(Stdio::piped())
                    .spawn()
                    .map_err(|e| {
                        std::io::Error::new(e.kind(), format!("starting Ts command {program}: {e}"))
                    })?;
                let stdout = c.stdout.take().expect("piped");
                child = Some(c);
                std::thread::spawn(move || {
                    let why = read_lines(stdout, &tx);
                    let _ = tx.send(Line::End(
                        why.unwrap_or_else(|| "the command exited".into()),
                    ));
                });
            }
            TsSourceSpec::File(path) => {
                let path = path.clone();
                std::thread::spawn(move || follow_file(&path, &tx));
            }
        }
        Ok(Self {
            lines,
            monitor: TsMonitor::new(checks, Instant::now()),
            child,
            ended: false,
        })
    }

    /// Waits up to `timeout` for the next line: a reading (with what is wrong with it, if
    /// anything), or an event alone (a line that is no number, the source's silence or end).
    /// `(None, None)` when nothing came and nothing is wrong.
    pub fn next(&mut self, timeout: Duration) -> (Option<TsReading>, Option<TsEvent>) {
        if self.ended {
            return (None, None);
        }
        match self.lines.recv_timeout(timeout) {
            Ok(Line::Text(text, at)) => match text.trim().parse::<f64>() {
                Ok(ts_c) if ts_c.is_finite() => {
                    let event = self.monitor.observe(ts_c, at);
                    (Some(TsReading { ts_c, at }), event)
                }
                _ => (None, Some(TsEvent::NotANumber { line: text })),
            },
            Ok(Line::End(reason)) => {
                self.ended = true;
                (None, Some(TsEvent::Ended { reason }))
            }
            Err(RecvTimeoutError::Timeout) => (None, self.monitor.check_silence(Instant::now())),
            Err(RecvTimeoutError::Disconnected) => {
                self.ended = true;
                (
                    None,
                    Some(TsEvent::Ended {
                        reason: "the reader stopped".into(),
                    }),
                )
            }
        }
    }

    /// The last reading, if any.
    pub fn last(&self) -> Option<TsReading> {
        self.monitor.last().map(|(ts_c, at)| TsReading { ts_c, at })
    }
}

impl Drop for TsSource {
    fn drop(&mut self) {
        if let Some(child) = &mut self.child {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// Sends every line of `input` until its end; returns why it stopped if not at its end (or
/// when the receiver has gone).
fn read_lines(input: impl Read, tx: &mpsc::Sender<Line>) -> Option<String> {
    for line in BufReader::new(input).lines() {
        match line {
            Ok(text) => {
                if tx.send(Line::Text(text, Instant::now())).is_err() {
                    return Some("closed".into());
                }
            }
            Err(e) => return Some(format!("reading: {e}")),
        }
    }
    None
}

/// Reads the file or FIFO at `path`: a FIFO again after each writer; a regular file followed
/// as it grows.
fn follow_file(path: &std::path::Path, tx: &mpsc::Sender<Line>) {
    let end = |reason: String| {
        let _ = tx.send(Line::End(format!("{}: {reason}", path.display())));
    };
    loop {
        // A FIFO is opened for writing too: the reader then holds a writer end of its own, so
        // that a camera program that closes it and another that opens it never meet a pipe
        // without a reader (their write would fail, EPIPE) or this side an end of file.
        let is_fifo = std::fs::metadata(path).is_ok_and(|m| !m.is_file() && !m.is_dir());
        let opened = std::fs::OpenOptions::new()
            .read(true)
            .write(is_fifo)
            .open(path);
        let file = match opened {
            Ok(f) => f,
            Err(e) => return end(e.to_string()),
        };
        let fifo = file.metadata().map(|m| !m.is_file()).unwrap_or(false);
        let mut reader = BufReader::new(file);
        let mut pending = String::new();
        loop {
            match reader.read_line(&mut pending) {
                Ok(0) if fifo => break,
                Ok(0) => std::thread::sleep(FILE_POLL),
                Ok(_) if pending.ends_with('\n') => {
                    let text = pending.trim_end().to_owned();
                    pending.clear();
                    if tx.send(Line::Text(text, Instant::now())).is_err() {
                        return;
                    }
                }
                // A line still being written: the rest comes later.
                Ok(_) => std::thread::sleep(FILE_POLL),
                Err(e) => return end(e.to_string()),
            }
        }
    }
}

#[cfg(test)]
mod tests;
