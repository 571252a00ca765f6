//! The daemons' run loops, in library code so that tests can run whole nodes in one process.
//!
//! Each node splits into a synchronous core that holds the logic and state (tested without a
//! network, with injected time) and an async loop that wires the core to Zenoh topics.

pub mod bridge;
pub mod capacity;
pub mod clock;
pub mod controller;
pub mod dashboard;
pub mod election;
pub mod fleet;
pub mod gate;
pub mod monitor;
pub mod net;
pub mod plant;
pub mod router;
pub mod serial;

use std::time::{SystemTime, UNIX_EPOCH};

/// A fresh plant run id, drawn from the operating system's entropy, for a plant node or bridge
/// that starts (see [`appj_msgs::RunId`]).
pub fn new_run_id() -> appj_msgs::RunId {
    rand::random()
}

/// Checks that a jet can be published as [`appj_msgs::Measurement`]s, for the plant node and the
/// bridge: its outputs are Ts and possibly Tg (the measurement has no field for the emission
/// intensity), and its limits are valid.
pub fn check_jet_for_the_wire(spec: &crate::jet::JetSpec) -> anyhow::Result<()> {
    use crate::signals::OutputSignal;
    if let Some(other) = spec
        .outputs
        .signals()
        .iter()
        .find(|s| !matches!(s, OutputSignal::Ts | OutputSignal::Tg))
    {
        anyhow::bail!(
            "the jet measures {}, which a measurement cannot carry (Ts and Tg only)",
            other.name()
        );
    }
    spec.limits
        .validate()
        .map_err(|e| anyhow::anyhow!("the jet's limits: {e}"))
}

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

/// Declares the jet's `role` liveliness token (`appj/{jet}/alive/{role}`), which tells the
/// other nodes that a plant, or something driving the jet, is there while it is held.
pub async fn declare_alive(
    session: &zenoh::Session,
    jet: &appj_msgs::JetId,
    role: &str,
) -> anyhow::Result<zenoh::liveliness::LivelinessToken> {
    session
        .liveliness()
        .declare_token(appj_msgs::alive_key(jet, role))
        .await
        .map_err(zenoh_error)
}

/// The jet's measurements in and its setpoints out: what a node that drives a jet (the
/// controller node, `appj identify`) declares before it announces itself with the jet's
/// `controller` token.
pub async fn declare_driver(
    session: &zenoh::Session,
    jet: &appj_msgs::JetId,
) -> anyhow::Result<(
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    zenoh::pubsub::Publisher<'static>,
)> {
    use appj_msgs::{topic_key, Topic};
    let measurements = session
        .declare_subscriber(topic_key(jet, Topic::Measurement))
        .await
        .map_err(zenoh_error)?;
    let setpoints = session
        .declare_publisher(topic_key(jet, Topic::Setpoint))
        .await
        .map_err(zenoh_error)?;
    Ok((measurements, setpoints))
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
/// launch script alike. On Unix the handlers are installed by this call, not at the future's
/// first poll: a signal that arrives before the node's loop first waits on it is kept, not left to
/// the default action (which kills the process without closing the session). Call it inside the
/// Tokio runtime, once the node is about to run, so that a Ctrl-C during a hung start-up (a
/// Zenoh peer that does not answer) still ends the process.
pub fn shutdown_signal() -> impl std::future::Future<Output = ()> + Send {
    #[cfg(unix)]
    let waits = {
        use tokio::signal::unix::{signal, SignalKind};
        let install = |kind: SignalKind, name: &str| {
            signal(kind)
                .map_err(|e| tracing::warn!("cannot handle {name}: {e}"))
                .ok()
        };
        let (int, term) = (
            install(SignalKind::interrupt(), "SIGINT"),
            install(SignalKind::terminate(), "SIGTERM"),
        );
        let recv = |s: Option<tokio::signal::unix::Signal>| async move {
            match s {
                Some(mut s) => {
                    s.recv().await;
                }
                None => std::future::pending::<()>().await,
            }
        };
        (recv(int), recv(term))
    };
    #[cfg(not(unix))]
    let waits = (
        async {
            let _ = tokio::signal::ctrl_c().await;
        },
        std::future::pending::<()>(),
    );
    async move {
        let (int, term) = waits;
        tokio::select! {
            _ = int => {}
            _ = term => {}
        }
        tracing::info!("shutdown requested");
    }
}

/// Logs to stderr with `tracing`, at the level of `RUST_LOG` (default `info`).
pub fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        // A log line that cannot be written is dropped: by default the logger reports it with
        // `eprintln!`, which panics when stderr is a closed pipe (`plant-node run 2>&1 | head`),
        // and a node must not stop because its log's reader went away (crate::cli).
        .log_internal_errors(false)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .try_init();
}

#[cfg(test)]
mod controller_tests;
