//! `appj monitor`: subscribes to a jet's topics and prints a line per measurement with the
//! latest setpoint, so a person can watch the loop.

use appj_msgs::{decode, topic_key, ControllerStats, JetId, Measurement, Setpoint, Topic};
use std::future::Future;
use std::io::Write;

/// What the monitor saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MonitorCounts {
    /// Measurements printed.
    pub measurements: u64,
    /// Setpoints received.
    pub setpoints: u64,
    /// Statistics records received.
    pub stats: u64,
    /// Payloads that did not decode.
    pub malformed: u64,
}

/// The header of the monitor's table.
pub const HEADER: &str = "    seq    Ts °C    Tg °C   d mm     P W   q slm  step ms";

/// Prints a line to `out` per measurement of `jet` until `shutdown` completes or `count`
/// measurements have been printed.
pub async fn run_monitor(
    session: &zenoh::Session,
    jet: &JetId,
    count: Option<u64>,
    mut out: impl Write,
    shutdown: impl Future<Output = ()>,
) -> anyhow::Result<MonitorCounts> {
    let zerr = super::zenoh_error;
    let measurements = session
        .declare_subscriber(topic_key(jet, Topic::Measurement))
        .await
        .map_err(zerr)?;
    let setpoints = session
        .declare_subscriber(topic_key(jet, Topic::Setpoint))
        .await
        .map_err(zerr)?;
    let stats = session
        .declare_subscriber(topic_key(jet, Topic::Stats))
        .await
        .map_err(zerr)?;
    let mut counts = MonitorCounts::default();
    let mut last_setpoint: Option<Setpoint> = None;
    let mut last_step_ms: Option<f64> = None;
    writeln!(out, "{HEADER}")?;
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            _ = &mut shutdown => break,
            Ok(sample) = measurements.recv_async() => {
                match decode::<Measurement>(&sample.payload().to_bytes()) {
                    Ok(m) => {
                        let (p, q) = last_setpoint.as_ref().map_or(
                            ("-".to_owned(), "-".to_owned()),
                            |s| (format!("{:.3}", s.power_w), format!("{:.3}", s.flow_slm)),
                        );
                        writeln!(
                            out,
                            "{:>7} {:>8.3} {:>8.3} {:>6.2} {:>7} {:>7} {:>8}",
                            m.seq, m.ts_c, m.tg_c, m.distance_mm, p, q,
                            last_step_ms.map_or("-".to_owned(), |t| format!("{t:.2}")),
                        )?;
                        out.flush()?;
                        counts.measurements += 1;
                        if count.is_some_and(|n| counts.measurements >= n) {
                            break;
                        }
                    }
                    Err(e) => {
                        counts.malformed += 1;
                        tracing::warn!(error = %e, "malformed measurement");
                    }
                }
            }
            Ok(sample) = setpoints.recv_async() => {
                match decode::<Setpoint>(&sample.payload().to_bytes()) {
                    Ok(s) => {
                        counts.setpoints += 1;
                        last_setpoint = Some(s);
                    }
                    Err(e) => {
                        counts.malformed += 1;
                        tracing::warn!(error = %e, "malformed setpoint");
                    }
                }
            }
            Ok(sample) = stats.recv_async() => {
                match ControllerStats::from_json(&sample.payload().to_bytes()) {
                    Ok(s) => {
                        counts.stats += 1;
                        last_step_ms = Some(s.latency_us as f64 / 1000.0);
                    }
                    Err(e) => {
                        counts.malformed += 1;
                        tracing::warn!(error = %e, "malformed statistics record");
                    }
                }
            }
        }
    }
    Ok(counts)
}
