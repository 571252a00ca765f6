//! The plant side's guard on setpoints, shared by the plant node and the hardware bridge: what
//! reaches the jet is always a finite input inside the bounds, from the controller that is
//! active in the plant's view (see [`super::election`]), answering a measurement of this run
//! that has been published and is not older than one already applied, and the safe input once
//! the controller has gone silent. The bounds are the jet's ([`JetLimits`], from its jet file;
//! Table I by default), given at construction.

use crate::limits::{InputBounds, JetLimits};
use crate::plant::Inputs;
use appj_msgs::{decode, ControllerId, RunId, Setpoint};
use serde::Serialize;
use std::time::{Duration, Instant};

/// The safe input the watchdog applies: the jet's minimum power (`bounds.power_w.min`, W), the
/// flow left as it was (stopping the helium flow would let air into the jet).
pub fn safe_input(bounds: &InputBounds, current: Inputs) -> Inputs {
    Inputs {
        power_w: bounds.power_w.min,
        flow_slm: current.flow_slm,
    }
}

/// What happened to one setpoint payload.
#[derive(Debug, Clone, PartialEq)]
pub enum SetpointOutcome {
    /// Accepted as the input to apply; `clamped` if it was moved into the bounds.
    Accepted {
        /// The measurement the setpoint answers.
        answers_seq: u64,
        /// The input that will be applied.
        input: Inputs,
        /// Whether clamping changed it.
        clamped: bool,
    },
    /// Refused: a NaN or infinite value.
    NonFinite,
    /// Refused: answers an older measurement than one already applied.
    Stale,
    /// Refused: answers a measurement of another run (a setpoint meant for this plant before
    /// it restarted, or for another plant on the same jet id).
    OtherRun {
        /// The run the setpoint answers.
        found: RunId,
    },
    /// Refused: published by a controller that is not the active one in the plant's view (a
    /// standby that believes itself active while the network is split, say), or while no
    /// controller is alive.
    NotActive {
        /// The controller that published it.
        found: ControllerId,
    },
    /// Refused: answers a measurement this run has not published (yet).
    Unpublished {
        /// The measurement it claims to answer.
        answers_seq: u64,
    },
    /// Refused: the bytes are not a setpoint.
    Malformed(String),
}

/// The gate's counts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct SetpointCounters {
    /// Setpoints accepted (possibly after clamping).
    pub accepted: u64,
    /// Accepted setpoints that had to be clamped into the input bounds.
    pub clamped: u64,
    /// Setpoints refused for a NaN or infinite value.
    pub non_finite: u64,
    /// Payloads on the setpoint key that did not decode.
    pub malformed: u64,
    /// Setpoints answering an older measurement than one already applied (late or duplicate).
    pub stale: u64,
    /// Setpoints answering a measurement of another plant run.
    pub other_run: u64,
    /// Setpoints answering a measurement not published yet.
    pub unpublished: u64,
    /// Setpoints of a controller that is not the active one.
    pub not_active: u64,
    /// Times the watchdog took the jet to the safe input.
    pub watchdog_trips: u64,
}

/// Accepts or refuses setpoints and runs the watchdog.
#[derive(Debug, Clone)]
pub struct SetpointGate {
    run_id: RunId,
    /// The jet's hard input bounds: every commanded input lies in them.
    bounds: InputBounds,
    /// The controller whose setpoints are applied, if one is alive.
    active_controller: Option<ControllerId>,
    /// The newest setpoint refused because its controller was not the active one.
    held_back: Option<Setpoint>,
    /// The latest measurement published in this run.
    last_published_seq: Option<u64>,
    commanded: Inputs,
    last_answered_seq: Option<u64>,
    last_valid: Instant,
    watchdog: Duration,
    tripped: bool,
    counters: SetpointCounters,
}

impl SetpointGate {
    /// A gate for the plant run `run_id` of a jet with the limits `limits` (its input bounds
    /// clamp every setpoint and set the safe input's power), commanding `initial` (clamped into
    /// the bounds), whose watchdog expires `watchdog` after the last valid setpoint, counting
    /// from `now`.
    pub fn new(
        run_id: RunId,
        limits: &JetLimits,
        initial: Inputs,
        watchdog: Duration,
        now: Instant,
    ) -> Self {
        let bounds = limits.inputs;
        Self {
            run_id,
            bounds,
            active_controller: None,
            held_back: None,
            last_published_seq: None,
            commanded: bounds.clamp(initial),
            last_answered_seq: None,
            last_valid: now,
            watchdog,
            tripped: false,
            counters: SetpointCounters::default(),
        }
    }

    /// The run this gate accepts setpoints of.
    pub fn run_id(&self) -> RunId {
        self.run_id
    }

    /// Makes `controller` the one whose setpoints are applied (`None`: no controller is alive,
    /// every setpoint is refused until one is). A standby that takes over may answer before
    /// the plant has seen the old controller's ticket go: the newest setpoint refused as not
    /// active is kept, and if it is the new active controller's it is considered now (with
    /// every other check), so the takeover's first answer is not lost. Returns what happened
    /// to it.
    pub fn set_active_controller(
        &mut self,
        controller: Option<ControllerId>,
        now: Instant,
    ) -> Option<SetpointOutcome> {
        self.active_controller = controller;
        let held = self.held_back.take()?;
        (Some(held.controller) == controller).then(|| self.consider(held, now))
    }

    /// The controller whose setpoints are applied.
    pub fn active_controller(&self) -> Option<ControllerId> {
        self.active_controller
    }

    /// Tells the gate that the measurement `seq` of its run has been published, so that
    /// setpoints may answer it.
    pub fn published(&mut self, seq: u64) {
        self.last_published_seq = Some(self.last_published_seq.map_or(seq, |s| s.max(seq)));
    }

    /// Handles a payload received on the setpoint key at `now`; a refused one changes nothing
    /// but its counter.
    pub fn on_setpoint(&mut self, payload: &[u8], now: Instant) -> SetpointOutcome {
        let sp = match decode::<Setpoint>(payload) {
            Ok(sp) => sp,
            Err(e) => {
                self.counters.malformed += 1;
                return SetpointOutcome::Malformed(e.to_string());
            }
        };
        if sp.run_id != self.run_id {
            self.counters.other_run += 1;
            return SetpointOutcome::OtherRun { found: sp.run_id };
        }
        if self.active_controller != Some(sp.controller) {
            self.counters.not_active += 1;
            self.held_back = Some(sp.clone());
            return SetpointOutcome::NotActive {
                found: sp.controller,
            };
        }
        self.consider(sp, now)
    }

    /// The checks after the sender's: the measurement answered, the values, the order.
    fn consider(&mut self, sp: Setpoint, now: Instant) -> SetpointOutcome {
        if self
            .last_published_seq
            .is_none_or(|last| sp.answers_seq > last)
        {
            self.counters.unpublished += 1;
            return SetpointOutcome::Unpublished {
                answers_seq: sp.answers_seq,
            };
        }
        if !(sp.power_w.is_finite() && sp.flow_slm.is_finite()) {
            self.counters.non_finite += 1;
            return SetpointOutcome::NonFinite;
        }
        if self
            .last_answered_seq
            .is_some_and(|last| sp.answers_seq < last)
        {
            self.counters.stale += 1;
            return SetpointOutcome::Stale;
        }
        let wanted = Inputs {
            power_w: sp.power_w,
            flow_slm: sp.flow_slm,
        };
        let input = self.bounds.clamp(wanted);
        let clamped = input != wanted;
        self.counters.accepted += 1;
        self.counters.clamped += u64::from(clamped);
        self.last_answered_seq = Some(sp.answers_seq);
        self.last_valid = now;
        self.tripped = false;
        self.commanded = input;
        SetpointOutcome::Accepted {
            answers_seq: sp.answers_seq,
            input,
            clamped,
        }
    }

    /// Checks the watchdog at `now`: with no valid setpoint for longer than the watchdog time,
    /// the commanded input becomes the safe input. Returns `true` exactly when it trips.
    pub fn expire(&mut self, now: Instant) -> bool {
        let silent = now.saturating_duration_since(self.last_valid);
        if silent <= self.watchdog || self.tripped {
            return false;
        }
        self.tripped = true;
        self.counters.watchdog_trips += 1;
        self.commanded = safe_input(&self.bounds, self.commanded);
        tracing::warn!(
            silent_ms = silent.as_millis() as u64,
            "no valid setpoint within the watchdog time: applying the safe input"
        );
        true
    }

    /// The jet's input bounds this gate holds the inputs to.
    pub fn bounds(&self) -> &InputBounds {
        &self.bounds
    }

    /// The input to apply now.
    pub fn commanded(&self) -> Inputs {
        self.commanded
    }

    /// The counts so far.
    pub fn counters(&self) -> SetpointCounters {
        self.counters
    }
}

/// Logs what the gate did with a setpoint, the same way for the plant node and the bridge.
pub fn log_outcome(outcome: &SetpointOutcome) {
    match outcome {
        SetpointOutcome::Accepted {
            clamped: true,
            input,
            ..
        } => tracing::warn!(?input, "setpoint outside the input bounds: clamped"),
        SetpointOutcome::Accepted { .. } => {}
        SetpointOutcome::NonFinite => tracing::warn!("setpoint with NaN or infinity refused"),
        SetpointOutcome::Stale => tracing::debug!("late or duplicate setpoint dropped"),
        SetpointOutcome::OtherRun { found } => {
            tracing::warn!(run_id = found, "setpoint for another plant run refused")
        }
        SetpointOutcome::NotActive { found } => tracing::debug!(
            controller = found,
            "setpoint of a controller that is not the active one refused"
        ),
        SetpointOutcome::Unpublished { answers_seq } => tracing::warn!(
            answers_seq,
            "setpoint answering a measurement not yet published refused"
        ),
        SetpointOutcome::Malformed(e) => tracing::warn!(error = %e, "malformed setpoint refused"),
    }
}
