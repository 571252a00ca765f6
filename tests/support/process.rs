//! Node binaries run as daemons on loopback and stopped by a signal, as a terminal (Ctrl-C) or
//! a launch script (SIGTERM) stops them. Shared by the tests of the `appj`, `plant-node` and
//! `controller-node` packages (included by path: each package's tests know only their own
//! binaries).

#![allow(dead_code)] // Each including test crate uses its own part of this.

pub use nix::sys::signal::Signal;

use nix::sys::signal::kill;
use nix::unistd::Pid;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc::{channel, Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

/// A TCP port on 127.0.0.1 that was free a moment ago.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("bind an ephemeral loopback port")
}

/// `tcp/127.0.0.1:{port}`.
pub fn endpoint(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

/// A running binary whose stderr (the `tracing` log) is collected line by line.
pub struct Daemon {
    child: Child,
    lines: Receiver<String>,
    log: Vec<String>,
}

impl Daemon {
    /// Starts `exe` with `args` in `dir`, stdout discarded and stderr collected.
    pub fn start(exe: &str, args: &[&str], dir: &Path) -> Self {
        let mut child = Command::new(exe)
            .args(args)
            .current_dir(dir)
            .env("RUST_LOG", "info,zenoh=warn")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("starting {exe}: {e}"));
        let stderr = child.stderr.take().expect("stderr is piped");
        let (tx, lines) = channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Self {
            child,
            lines,
            log: Vec::new(),
        }
    }

    /// Waits up to `timeout` for a log line containing `needle`; false if none came.
    pub fn wait_for_log(&mut self, needle: &str, timeout: Duration) -> bool {
        if self.log.iter().any(|l| l.contains(needle)) {
            return true;
        }
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    let hit = line.contains(needle);
                    self.log.push(line);
                    if hit {
                        return true;
                    }
                }
                Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => return false,
            }
        }
    }

    /// Fails the test unless a log line containing `needle` comes within `timeout`.
    pub fn expect_log(&mut self, needle: &str, timeout: Duration) {
        if !self.wait_for_log(needle, timeout) {
            panic!("no {needle:?} within {timeout:?}:\n{}", self.full_log());
        }
    }

    /// Sends `signal` to the process.
    pub fn signal(&self, signal: Signal) {
        let pid = Pid::from_raw(i32::try_from(self.child.id()).expect("a pid fits an i32"));
        kill(pid, signal).unwrap_or_else(|e| panic!("sending {signal}: {e}"));
    }

    /// Waits up to `timeout` for the process to exit; `None` if it is still running.
    pub fn wait_exit(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(status) = self.child.try_wait().expect("poll the child") {
                return Some(status);
            }
            if Instant::now() >= deadline {
                return None;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Sends `signal` and checks that the node exits with success within 10 s, having logged
    /// that a shutdown was requested; returns its whole log for further checks.
    pub fn stop_cleanly(&mut self, signal: Signal) -> String {
        self.signal(signal);
        let status = self.wait_exit(Duration::from_secs(10));
        let log = self.full_log();
        let status = status.unwrap_or_else(|| panic!("{signal} ignored:\n{log}"));
        assert!(status.success(), "{status} after {signal}\n{log}");
        assert!(log.contains("shutdown requested"), "{log}");
        log
    }

    /// The whole log of an exited process (up to the end of its stderr), one line each.
    pub fn full_log(&mut self) -> String {
        let deadline = Instant::now() + Duration::from_secs(5);
        while let Ok(line) = self
            .lines
            .recv_timeout(deadline.saturating_duration_since(Instant::now()))
        {
            self.log.push(line);
        }
        self.log.join("\n")
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The measurements answered by more than one setpoint among `setpoints`, with the controllers
/// that answered each: what must stay empty when several controllers serve one jet.
pub fn answered_more_than_once<'a>(
    setpoints: impl Iterator<Item = &'a appj_msgs::Setpoint>,
) -> Vec<(u64, Vec<appj_msgs::ControllerId>)> {
    let mut answered_by = std::collections::BTreeMap::<u64, Vec<_>>::new();
    for sp in setpoints {
        answered_by
            .entry(sp.answers_seq)
            .or_default()
            .push(sp.controller);
    }
    answered_by
        .into_iter()
        .filter(|(_, c)| c.len() > 1)
        .collect()
}
