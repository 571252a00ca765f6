//! The controller's per-step statistics record, published as JSON on `appj/{jet}/stats`.

use serde::{Deserialize, Serialize};

/// Version of the statistics record, carried in every record as `version`. Version 3 added
/// `run_id`; version 2 had no run id, version 1 no `ts_ref_c`.
pub const STATS_SCHEMA_VERSION: u32 = 3;

/// One control step's timing and outcome, with the rolling figures of the run so far.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerStats {
    /// [`STATS_SCHEMA_VERSION`].
    pub version: u32,
    /// The jet.
    pub jet: String,
    /// The plant run of the measurement this step answered.
    pub run_id: crate::RunId,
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

    /// Reads a record, refusing another schema version, a missing or unknown field and a jet
    /// id that breaks the rules of [`crate::JetId`].
    pub fn from_json(bytes: &[u8]) -> Result<Self, String> {
        // The version first, so that an older record is named as such rather than as one
        // with a missing field.
        #[derive(Deserialize)]
        struct Version {
            version: u32,
        }
        let Version { version } = serde_json::from_slice(bytes).map_err(|e| e.to_string())?;
        if version != STATS_SCHEMA_VERSION {
            return Err(format!(
                "stats schema version {version}, this build reads {STATS_SCHEMA_VERSION}"
            ));
        }
        let stats: Self = serde_json::from_slice(bytes).map_err(|e| e.to_string())?;
        crate::JetId::new(&stats.jet).map_err(|e| e.to_string())?;
        Ok(stats)
    }
}
