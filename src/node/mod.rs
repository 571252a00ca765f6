//! The daemons' run loops, in library code so that tests can run whole nodes in one process.
//!
//! Each node splits into a synchronous core that holds the logic and state (tested without a
//! network, with injected time) and an async loop that wires the core to Zenoh topics.

pub mod bridge;
pub mod controller;
pub mod gate;
pub mod monitor;
pub mod net;
pub mod plant;

use std::time::{SystemTime, UNIX_EPOCH};

/// Nanoseconds since the Unix epoch now, for times of validity.
pub fn unix_now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// Zenoh's boxed error as an `anyhow` error, for the `?` of the run loops and binaries.
pub fn zenoh_error(e: zenoh::Error) -> anyhow::Error {
    anyhow::anyhow!("{e}")
}

/// The multi-threaded tokio runtime every node runs on (Zenoh panics on the current-thread
/// runtime).
pub fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    use anyhow::Context;
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")
}

/// Completes on Ctrl-C (SIGINT) or SIGTERM, so that a node stops cleanly under a terminal or a
/// launch script alike.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {}
        _ = term => {}
    }
    tracing::info!("shutdown requested");
}

/// Logs to stderr with `tracing`, at the level of `RUST_LOG` (default `info`).
pub fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .try_init();
}

#[cfg(test)]
mod controller_tests;
