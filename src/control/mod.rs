//! The predictive controllers of the paper behind one interface: NPV-DeePC, Neural DeePC, DeePC
//! with projection regularisation, and MPC on an identified LTI model.
//!
//! # Time convention
//! A sample pair `(u(j), y(j))` is the input held over interval `j` and the output measured at
//! the *end* of that interval. At control step `k` the controller knows the pairs up to `k − 1`
//! (the newest output is the measurement just received) and chooses `u(k)`; it predicts
//! `y(k) … y(k+N−1)`, i.e. the outputs at the ends of the next `N` intervals.
//!
//! All quantities here are physical: W, slm, °C, mm. Stacked vectors interleave the channels:
//! `u = [P_0, q_0, P_1, q_1, …]`, and `y` the outputs of the controller's [`OutputSet`] sample by
//! sample, Ts first: `[Ts_0, Tg_0, Ts_1, Tg_1, …]` on the paper's simulator, `[Ts_0, Ts_1, …]`
//! on a jet that measures Ts only. The number of outputs `n_y` is the model's or the data's,
//! never a constant.

// The matrix assembly indexes several arrays by the same (mathematical) index; iterator chains
// would hide the formulas.
#![allow(clippy::needless_range_loop)]

pub mod adapt;
pub mod config;
pub mod deepc;
pub mod ensemble;
pub mod factory;
pub mod mpc;
pub mod neural;
pub mod qp;
pub mod sqp;

pub use config::{ControlConfig, ObjectiveKind};

use crate::plant::{Inputs, Outputs};
use crate::signals::OutputSet;
use std::time::Duration;

/// Number of inputs (P, q).
pub const NU: usize = 2;

/// The measured past window: the last `T_ini` sample pairs and distances, oldest first.
#[derive(Debug, Clone, PartialEq)]
pub struct PastWindow {
    /// Inputs held over each past interval.
    pub u: Vec<Inputs>,
    /// Outputs at the end of each past interval, `ny` per interval in the order of the
    /// controller's [`OutputSet`] (Ts first).
    pub y: Vec<f64>,
    /// Distance over each past interval, mm.
    pub d: Vec<f64>,
    /// Outputs per interval.
    ny: usize,
}

impl PastWindow {
    /// An empty window of `ny` outputs per sample with room for `t_ini` pairs, so that
    /// [`PastWindow::push_keeping`] with that `t_ini` never allocates.
    pub fn with_capacity(t_ini: usize, ny: usize) -> Self {
        Self {
            u: Vec::with_capacity(t_ini),
            y: Vec::with_capacity(t_ini * ny),
            d: Vec::with_capacity(t_ini),
            ny,
        }
    }

    /// A window of the given pairs, outputs stacked `ny` per interval.
    pub fn from_parts(u: Vec<Inputs>, y: Vec<f64>, d: Vec<f64>, ny: usize) -> Self {
        Self { u, y, d, ny }
    }

    /// Outputs per interval.
    pub fn ny(&self) -> usize {
        self.ny
    }

    /// The outputs at the end of past interval `i` (oldest first).
    pub fn outputs_at(&self, i: usize) -> &[f64] {
        &self.y[self.ny * i..self.ny * (i + 1)]
    }

    /// The newest outputs, if any.
    pub fn last_outputs(&self) -> Option<&[f64]> {
        self.len().checked_sub(1).map(|i| self.outputs_at(i))
    }

    /// Appends the pair `(u, y)` (`ny` outputs) and the distance `d` of the newest interval and
    /// drops the oldest pairs beyond the newest `keep`: the window of a stream of samples.
    pub fn push_keeping(&mut self, keep: usize, u: Inputs, y: &[f64], d: f64) {
        debug_assert_eq!(y.len(), self.ny, "outputs per sample");
        // The oldest go first, so that a window that holds `keep` pairs never grows past them.
        let drop = (self.len() + 1).saturating_sub(keep).min(self.len());
        self.u.drain(..drop);
        self.y.drain(..drop * self.ny);
        self.d.drain(..drop);
        if keep > 0 {
            self.u.push(u);
            self.y.extend_from_slice(y);
            self.d.push(d);
        }
    }

    /// [`PastWindow::push_keeping`] with the plant's outputs `y`, of which the window keeps
    /// those of `set` (the simulator has Ts and Tg; a Ts-only controller keeps Ts).
    pub fn push_plant_keeping(
        &mut self,
        keep: usize,
        set: &OutputSet,
        u: Inputs,
        y: Outputs,
        d: f64,
    ) {
        let mut picked = [0.0; crate::signals::MAX_OUTPUTS];
        let ny = set.len();
        for (slot, &signal) in picked.iter_mut().zip(set.signals()) {
            *slot = y.get(signal).unwrap_or(f64::NAN);
        }
        self.push_keeping(keep, u, &picked[..ny], d);
    }

    /// Empties the window (after a gap in the samples), keeping its room.
    pub fn clear(&mut self) {
        self.u.clear();
        self.y.clear();
        self.d.clear();
    }

    /// Number of pairs in the window.
    pub fn len(&self) -> usize {
        self.u.len()
    }

    /// Whether the window is empty.
    pub fn is_empty(&self) -> bool {
        self.u.is_empty()
    }

    /// Checks the window holds as many outputs per sample as `set` names; `who` (the
    /// predictor) names the error.
    pub fn require_outputs(&self, set: &OutputSet, who: &str) -> Result<(), ControlError> {
        if self.ny == set.len() {
            return Ok(());
        }
        Err(ControlError::BadWindow(format!(
            "{who} predicts {} outputs ({}), the window holds {}",
            set.len(),
            set.describe(),
            self.ny
        )))
    }

    /// Checks the three sequences have `t_ini` finite entries each.
    pub fn validate(&self, t_ini: usize) -> Result<(), ControlError> {
        if self.u.len() != t_ini || self.y.len() != t_ini * self.ny || self.d.len() != t_ini {
            return Err(ControlError::BadWindow(format!(
                "need {t_ini} inputs, {} outputs ({} per sample) and {t_ini} distances, got {}, {}, {}",
                t_ini * self.ny,
                self.ny,
                self.u.len(),
                self.y.len(),
                self.d.len()
            )));
        }
        let finite = self
            .u
            .iter()
            .all(|u| u.power_w.is_finite() && u.flow_slm.is_finite())
            && self.y.iter().all(|y| y.is_finite())
            && self.d.iter().all(|d| d.is_finite());
        if !finite {
            return Err(ControlError::BadWindow(
                "non-finite value in the past window".into(),
            ));
        }
        Ok(())
    }
}

/// What a control step is asked to achieve.
#[derive(Debug, Clone, PartialEq)]
pub enum Objective {
    /// Track a surface-temperature reference: `ts_ref_c[i]` is the reference for the predicted
    /// `Ts(k+i)`, for `i = 0 … N−1`, °C.
    Tracking {
        /// Reference for each predicted Ts, °C.
        ts_ref_c: Vec<f64>,
    },
    /// Deliver a thermal dose: reach `target_cem_min` at the end of the horizon.
    Dose {
        /// Dose delivered so far, including the interval that ends now, CEM43 minutes.
        delivered_cem_min: f64,
        /// Target dose CEM_T, CEM43 minutes.
        target_cem_min: f64,
    },
}

impl Objective {
    /// Makes this a tracking objective with the references `ts_ref_c`, reusing the vector of
    /// a tracking objective already held (no allocation once it has room for them).
    pub fn set_tracking(&mut self, ts_ref_c: impl IntoIterator<Item = f64>) {
        match self {
            Objective::Tracking { ts_ref_c: held } => {
                held.clear();
                held.extend(ts_ref_c);
            }
            Objective::Dose { .. } => {
                *self = Objective::Tracking {
                    ts_ref_c: ts_ref_c.into_iter().collect(),
                }
            }
        }
    }
}

/// One control step's question.
#[derive(Debug, Clone, PartialEq)]
pub struct StepRequest {
    /// The past window.
    pub past: PastWindow,
    /// The objective over the horizon.
    pub objective: Objective,
    /// The input applied over the last interval (the Δu penalty is relative to it).
    pub last_input: Inputs,
    /// The distance over the coming interval, mm: the newest measurement carries it.
    pub distance_mm: f64,
    /// Whether this window is the previous step's shifted by one sample (false at a start and
    /// at the first step after a gap or a reset): what a controller learns from the stream of
    /// samples must not join two windows that do not follow each other.
    pub continues: bool,
}

/// How a control step ended (`Waiting` is the controller node's, while its window fills).
pub use appj_msgs::StepStatus;

/// The answer of one control step.
#[derive(Debug, Clone, PartialEq)]
pub struct StepOutcome {
    /// The input to apply now; always within the input bounds and finite. (The whole plan
    /// and its predicted outputs stay with the controller, `SqpController::plan` and
    /// `SqpController::predicted_outputs`, so that a step allocates nothing.)
    pub input: Inputs,
    /// How the step ended.
    pub status: StepStatus,
    /// Solver (SQP) iterations.
    pub iterations: u32,
    /// Wall time of the step.
    pub solve_time: Duration,
    /// Fallbacks so far in this controller's life.
    pub fallbacks: u64,
}

/// Errors for bad requests and broken setups; a solver that fails to converge is a
/// [`StepStatus`], not an error.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ControlError {
    /// The past window has the wrong length or a non-finite value.
    #[error("bad past window: {0}")]
    BadWindow(String),
    /// The objective does not fit the horizon or has a non-finite value.
    #[error("bad objective: {0}")]
    BadObjective(String),
    /// The configuration is invalid.
    #[error("bad control configuration: {0}")]
    BadConfig(String),
    /// The controller could not be built from its data or model.
    #[error("cannot build the controller: {0}")]
    Setup(String),
}

/// A predictive controller.
pub trait Controller: Send {
    /// Short name used in results (`npv`, `neural`, `deepc`, `mpc`).
    fn name(&self) -> &'static str;
    /// The outputs its model predicts and its past window holds (Ts first): a jet must
    /// measure each of them.
    fn outputs(&self) -> &OutputSet;
    /// The past horizon T_ini the controller needs.
    fn t_ini(&self) -> usize;
    /// The prediction horizon N.
    fn horizon(&self) -> usize;
    /// Computes the input to apply now.
    fn step(&mut self, request: &StepRequest) -> Result<StepOutcome, ControlError>;
    /// Forgets everything learnt online (warm starts, state estimates) before a new run.
    fn reset(&mut self);
}

#[cfg(test)]
mod tests;

#[cfg(test)]
mod predictor_tests;
