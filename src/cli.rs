//! What the command-line tools (`appj`, `plant-node`, `controller-node`) share: writing
//! their tables to standard output, their notes to standard error, and the exit code.
//!
//! A reader that stops early (`appj bench | head`, `plant-node variants | head`, `appj monitor
//! | head`) closes the pipe. Rust ignores SIGPIPE, so the next write fails with
//! `io::ErrorKind::BrokenPipe`, and `println!` panics on it ("failed printing to stdout").
//! The tools end quietly and successfully instead, as the usual Unix tools do (the reader took
//! what it wanted), by one mechanism:
//!
//! - Everything a tool prints on standard output goes through a write that returns an error:
//!   [`outln!`] and [`out!`] here (they return [`StdoutClosed`] for a closed pipe), or an
//!   `io::Write` handed to a stream's loop (the monitors, `plant-node simulate`), whose error
//!   [`closed_stdout_is_quiet`] turns into [`StdoutClosed`]. The error ends the command like
//!   any other, through `?`, so what it holds is released on the way out (a recording's
//!   buffer flushed, the Zenoh session closed).
//! - Each binary's `main` passes its result to [`exit_code`], which exits with success on
//!   [`StdoutClosed`] and prints any other error.
//!
//! Why a marker of its own and not any `BrokenPipe` in the error chain: other pipes break for
//! real reasons that must fail the command (the bridge's lab program that died and no longer
//! reads its stdin). Why not the usual C remedy, SIGPIPE back to its default: that needs
//! `unsafe` (libc's `signal`), which the workspace forbids, and the signal kills the process
//! with status 141, not 0, without the clean-up above.
//!
//! Standard error holds notes (progress, where the results went) and the nodes' logs, never a
//! command's result: a failure to write there is ignored ([`note!`], and the logger of
//! [`crate::node::init_logging`]), so that `appj floor 2>&1 | head` ends on its stdout's
//! closed pipe as above and a node does not stop because its log's reader went away.
//! `println!` and `eprintln!`, which panic instead, are refused by the workspace's clippy
//! lints (`print_stdout`, `print_stderr`) outside tests.

use std::fmt::Arguments;
use std::io::Write as _;
use std::process::ExitCode;

/// Standard output was closed by its reader before everything was written.
#[derive(Debug, thiserror::Error)]
#[error("standard output was closed by its reader")]
pub struct StdoutClosed;

/// Writes `args` to standard output; a closed pipe is [`StdoutClosed`], any other failure
/// an I/O error.
pub fn write_stdout(args: Arguments<'_>) -> anyhow::Result<()> {
    let mut out = std::io::stdout().lock();
    match out.write_fmt(args).and_then(|()| out.flush()) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Err(StdoutClosed.into()),
        Err(e) => Err(anyhow::Error::new(e).context("writing to standard output")),
    }
}

/// `e`, or [`StdoutClosed`] when `e` comes from a broken pipe: for a command whose only
/// pipe is standard output (the monitor, which writes its table through an `io::Write`).
pub fn closed_stdout_is_quiet(e: anyhow::Error) -> anyhow::Error {
    let broken_pipe = e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    });
    if broken_pipe {
        StdoutClosed.into()
    } else {
        e
    }
}

/// Writes `args` to standard error, ignoring a failure (a closed or full pipe): a note must
/// not end the tool (see the module's documentation).
pub fn write_stderr(args: Arguments<'_>) {
    let mut err = std::io::stderr().lock();
    let _ = err.write_fmt(args).and_then(|()| err.flush());
}

/// `eprintln!` that ignores a failure to write (see [`write_stderr`]) instead of panicking.
#[macro_export]
macro_rules! note {
    ($($arg:tt)*) => {
        $crate::cli::write_stderr(format_args!("{}\n", format_args!($($arg)*)))
    };
}

/// `println!` that returns an `anyhow::Result` (see [`write_stdout`]) instead of panicking.
#[macro_export]
macro_rules! outln {
    ($($arg:tt)*) => {
        $crate::cli::write_stdout(format_args!("{}\n", format_args!($($arg)*)))
    };
}

/// `print!` that returns an `anyhow::Result` (see [`write_stdout`]) instead of panicking.
#[macro_export]
macro_rules! out {
    ($($arg:tt)*) => {
        $crate::cli::write_stdout(format_args!($($arg)*))
    };
}

/// Parses a range of input holds, `MIN:MAX` samples with 1 ≤ MIN ≤ MAX (`--input-hold` of
/// `appj gen-data` and `appj identify`).
pub fn parse_hold(s: &str) -> Result<(usize, usize), String> {
    let (lo, hi) = s
        .split_once(':')
        .ok_or_else(|| format!("expected MIN:MAX samples, got {s:?}"))?;
    let parse = |v: &str| {
        v.trim()
            .parse::<usize>()
            .map_err(|e| format!("{v:?} is not a number of samples: {e}"))
    };
    let (lo, hi) = (parse(lo)?, parse(hi)?);
    if lo == 0 || hi < lo {
        return Err(format!("need 1 ≤ MIN ≤ MAX, got {lo}:{hi}"));
    }
    Ok((lo, hi))
}

/// The exit code of `tool` for `result`: success; success when the reader closed standard
/// output; otherwise the error on standard error as `tool: error: …` and failure.
pub fn exit_code(tool: &str, result: anyhow::Result<()>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if e.chain().any(|c| c.is::<StdoutClosed>()) => ExitCode::SUCCESS,
        Err(e) => {
            crate::note!("{tool}: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::parse_hold;

    #[test]
    fn input_hold_parses_min_max_and_refuses_the_rest() {
        assert_eq!(parse_hold("1:40"), Ok((1, 40)));
        assert_eq!(parse_hold(" 5 : 5 "), Ok((5, 5)));
        for bad in ["40", "0:10", "10:5", "a:3", "1:"] {
            assert!(parse_hold(bad).is_err(), "{bad:?} accepted");
        }
    }
}
