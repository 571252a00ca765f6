//! The identification run on Zenoh: the jet's measurements in, setpoints out, the recording
//! appended sample by sample.

use super::core::{IdentifyCore, IdentifyCounters};
use crate::data::{RecordingWriter, TimeSeriesMeta};
use appj_msgs::{alive_key, controllers_key, decode, encode, JetId, Measurement};
use std::future::Future;
use std::time::{Duration, Instant};

/// How the run is going, after each measurement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IdentifyProgress {
    /// The counters so far.
    pub counters: IdentifyCounters,
    /// Samples asked for.
    pub target: u64,
    /// Wall time since the first measurement.
    pub elapsed: Duration,
    /// The newest measured Ts, °C.
    pub ts_c: f64,
    /// The newest measured Tg, °C; `None` for a jet that does not measure it.
    pub tg_c: Option<f64>,
}

/// How the run ended.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct IdentifyReport {
    /// The counters.
    pub counters: IdentifyCounters,
    /// Whether the requested samples were all recorded (else the run was stopped).
    pub complete: bool,
    /// Wall time from the first measurement to the end, s.
    pub elapsed_s: f64,
    /// The highest measured Ts, °C.
    pub max_ts_c: f64,
    /// The highest measured Tg, °C; `None` (JSON `null`) for a jet that does not measure it.
    pub max_tg_c: Option<f64>,
    /// Measurements that did not decode.
    pub malformed: u64,
}

/// Whether a liveliness token matching `key` is declared now, asked with `timeout`.
async fn alive(session: &zenoh::Session, key: &str, timeout: Duration) -> anyhow::Result<bool> {
    let replies = session
        .liveliness()
        .get(key)
        .timeout(timeout)
        .await
        .map_err(crate::node::zenoh_error)?;
    Ok(matches!(replies.recv_async().await, Ok(reply) if reply.result().is_ok()))
}

/// Whether the token `appj/{jet}/alive/{node}` is declared within `wait` (now, or later).
async fn comes_alive(
    session: &zenoh::Session,
    jet: &JetId,
    node: &str,
    wait: Duration,
) -> anyhow::Result<bool> {
    let tokens = session
        .liveliness()
        .declare_subscriber(alive_key(jet, node))
        .history(true)
        .await
        .map_err(crate::node::zenoh_error)?;
    let seen = tokio::time::timeout(wait, tokens.recv_async())
        .await
        .is_ok_and(|s| s.is_ok_and(|s| s.kind() == zenoh::sample::SampleKind::Put));
    tokens.undeclare().await.map_err(crate::node::zenoh_error)?;
    Ok(seen)
}

/// Runs the identification of `core`'s jet on `session`, recording to `out` (created with
/// `meta` once the checks pass), until the requested samples are recorded or `shutdown`
/// completes. Refuses to start, with an error that says why and no file written, when no plant
/// node or bridge is alive on the jet within `wait`, or when a controller already drives it;
/// stops with an error when the jet's first measurement lacks a Tg that its outputs
/// (`meta.outputs`, the jet file's) include, so that a Ts-only jet identified as the paper's
/// jet says so instead of refusing every sample.
/// While it runs it holds a controller ticket of the jet (it is the jet's controller, and the
/// oldest: a controller node started meanwhile waits as a standby).
/// At the end it leaves the jet at minimum power.
pub async fn run_identify(
    session: &zenoh::Session,
    mut core: IdentifyCore,
    out: &std::path::Path,
    meta: &TimeSeriesMeta,
    wait: Duration,
    mut on_progress: impl FnMut(&IdentifyProgress),
    shutdown: impl Future<Output = ()>,
) -> anyhow::Result<IdentifyReport> {
    let jet = core.settings().jet.clone();
    let zerr = crate::node::zenoh_error;
    if !comes_alive(session, &jet, "plant", wait).await? {
        anyhow::bail!(
            "no plant node or bridge is alive on jet {jet} (no {} token within {:.1} s): start one first",
            alive_key(&jet, "plant"),
            wait.as_secs_f64()
        );
    }
    if alive(session, &controllers_key(&jet), Duration::from_millis(500)).await? {
        anyhow::bail!(
            "a controller is driving jet {jet} (a {} token is declared): stop it before identifying the jet",
            controllers_key(&jet)
        );
    }
    anyhow::ensure!(
        meta.outputs == core.settings().outputs,
        "the recording's outputs ({}) are not the jet's ({})",
        meta.outputs,
        core.settings().outputs
    );
    let measures_tg = meta.outputs.has(crate::signals::OutputSignal::Tg);
    let mut recording = RecordingWriter::create(out, meta)?;
    let (measurements, setpoints) = crate::node::declare_driver(session, &jet).await?;
    let token = crate::node::election::declare_ticket(session, &jet, core.ticket()).await?;
    tracing::info!(%jet, samples = core.settings().samples, "identification running");
    let mut started: Option<Instant> = None;
    let mut max_ts = f64::NEG_INFINITY;
    let mut max_tg: Option<f64> = None;
    let mut malformed = 0u64;
    tokio::pin!(shutdown);
    let outcome: anyhow::Result<()> = async {
        while !core.finished() {
            tokio::select! {
                _ = &mut shutdown => break,
                sample = measurements.recv_async() => {
                    let Ok(sample) = sample else { break };
                    let m: Measurement = match decode(&sample.payload().to_bytes()) {
                        Ok(m) => m,
                        Err(e) => {
                            malformed += 1;
                            tracing::warn!(error = %e, "malformed measurement ignored");
                            continue;
                        }
                    };
                    if started.is_none() && measures_tg && m.tg_c.is_none() {
                        anyhow::bail!(
                            "jet {jet} measures no Tg (its measurements carry none), but the jet identified measures {}: give the jet's file with --jet-file (outputs = [\"ts_c\"])",
                            meta.outputs
                        );
                    }
                    if started.is_none() && !measures_tg && m.tg_c.is_some() {
                        tracing::warn!("jet {jet} sends a Tg, but the jet file (--jet-file) says it measures Ts only: recording Ts alone");
                    }
                    let Some(step) = core.on_measurement(&m) else { continue };
                    setpoints.put(encode(&step.setpoint)).await.map_err(zerr)?;
                    if let Some(s) = &step.sample {
                        recording.append(s)?;
                    }
                    let t0 = *started.get_or_insert_with(Instant::now);
                    let tg = m.tg_c.filter(|_| measures_tg);
                    if m.ts_c.is_finite() && tg.is_none_or(f64::is_finite) {
                        max_ts = max_ts.max(m.ts_c);
                        if let Some(tg) = tg {
                            max_tg = Some(max_tg.map_or(tg, |t| t.max(tg)));
                        }
                    }
                    on_progress(&IdentifyProgress {
                        counters: core.counters(),
                        target: core.settings().samples as u64,
                        elapsed: t0.elapsed(),
                        ts_c: m.ts_c,
                        tg_c: tg,
                    });
                }
            }
        }
        Ok(())
    }
    .await;
    // Whatever happened, leave the jet at the safe input and keep what was recorded.
    if let Some(park) = core.parking_setpoint() {
        if let Err(e) = setpoints.put(encode(&park)).await {
            tracing::warn!(error = %e, "could not send the safe input at the end");
        }
    }
    let finished = recording.finish();
    token.undeclare().await.map_err(zerr)?;
    outcome?;
    finished?;
    let counters = core.counters();
    Ok(IdentifyReport {
        counters,
        complete: core.finished(),
        elapsed_s: started.map_or(0.0, |t| t.elapsed().as_secs_f64()),
        max_ts_c: max_ts,
        max_tg_c: max_tg,
        malformed,
    })
}
