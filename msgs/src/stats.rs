//! The controller's per-step statistics record, published as JSON on `appj/{jet}/stats`.

use serde::{Deserialize, Serialize};

/// Version of the statistics record, carried in every record as `version`. Version 3 added
/// `run_id`; version 2 had no run id, version 1 no `ts_ref_c`.
pub const STATS_SCHEMA_VERSION: u32 = 3;

/// How a control step ended: the one status type of the controller, the controller node, the
/// statistics record and the monitor. On the wire it is the snake_case word (`converged`, …).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StepStatus {
    /// The solver converged.
    Converged,
    /// The iteration cap was reached; the best iterate is used.
    MaxIterations,
    /// The time cap was reached; the best iterate is used.
    MaxTime,
    /// The solve failed; the shifted previous plan (or the safe input) is used.
    Fallback,
    /// The past window is still filling after a start or a reset; the held input is used.
    Waiting,
    /// The measurement was NaN, infinite or implausible; the window restarts and the held
    /// input is used.
    Invalid,
    /// The measurement arrived later than the node's maximum age; the window restarts and
    /// the held input is used.
    Stale,
}

impl StepStatus {
    /// Every status, in the order above.
    pub const ALL: [StepStatus; 7] = [
        Self::Converged,
        Self::MaxIterations,
        Self::MaxTime,
        Self::Fallback,
        Self::Waiting,
        Self::Invalid,
        Self::Stale,
    ];

    /// The word used on the statistics topic and in recordings.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Converged => "converged",
            Self::MaxIterations => "max_iterations",
            Self::MaxTime => "max_time",
            Self::Fallback => "fallback",
            Self::Waiting => "waiting",
            Self::Invalid => "invalid",
            Self::Stale => "stale",
        }
    }
}

impl std::fmt::Display for StepStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for StepStatus {
    type Err = String;
    /// Reads the word of [`StepStatus::as_str`].
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|k| k.as_str() == s)
            .ok_or_else(|| format!("unknown step status {s:?}"))
    }
}

/// One control step's timing and outcome, with the rolling figures of the run so far.
///
/// The jet id is a `String` by default; the controller node builds a `ControllerStats<&str>`,
/// which borrows its own id (the JSON is the same).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerStats<J = String> {
    /// [`STATS_SCHEMA_VERSION`].
    pub version: u32,
    /// The jet.
    pub jet: J,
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
    /// How the step ended.
    pub status: StepStatus,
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

impl<J: Serialize> ControllerStats<J> {
    /// The record as one line of JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("plain struct serialises")
    }

    /// Writes the record as one line of JSON into `out`, replacing what it held; allocates only
    /// when `out` has too little capacity.
    pub fn write_json(&self, out: &mut Vec<u8>) {
        out.clear();
        serde_json::to_writer(&mut *out, self).expect("plain struct serialises");
    }
}

impl ControllerStats {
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
