//! The controller's per-step statistics record, published as JSON on `appj/{jet}/stats`.

use serde::{Deserialize, Serialize};

/// Version of the statistics record, carried in every record as `version`.
pub const STATS_SCHEMA_VERSION: u32 = 2;

/// One control step's timing and outcome, with the rolling figures of the run so far.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControllerStats {
    /// [`STATS_SCHEMA_VERSION`].
    pub version: u32,
    /// The jet.
    pub jet: String,
    /// Sequence number of the measurement this step answered.
    pub seq: u64,
    /// From receiving the measurement to publishing the setpoint, µs.
    pub latency_us: u64,
    /// Time spent in the solver, µs.
    pub solve_us: u64,
    /// The Ts reference this step tracked (its first predicted sample), °C.
    pub ts_ref_c: f64,
    /// Solver iterations (SQP iterations for the neural controllers).
    pub iterations: u32,
    /// Solver status, such as `converged`, `max_iterations`, `max_time`, `fallback`, `waiting`.
    pub status: String,
    /// Fallback inputs published so far.
    pub fallbacks: u64,
    /// Steps so far that did not publish within the period.
    pub deadline_misses: u64,
    /// Rolling median of the step time, µs.
    pub step_p50_us: u64,
    /// Rolling 99th percentile of the step time, µs.
    pub step_p99_us: u64,
    /// Largest step time so far, µs.
    pub step_max_us: u64,
}

impl ControllerStats {
    /// The record as one line of JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("plain struct serialises")
    }

    /// Reads a record, refusing another schema version.
    pub fn from_json(bytes: &[u8]) -> Result<Self, String> {
        let stats: Self = serde_json::from_slice(bytes).map_err(|e| e.to_string())?;
        if stats.version != STATS_SCHEMA_VERSION {
            return Err(format!(
                "stats schema version {}, this build reads {STATS_SCHEMA_VERSION}",
                stats.version
            ));
        }
        Ok(stats)
    }
}
