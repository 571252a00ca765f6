//! The safety supervisor of an identification run: it sits between the excitation and the jet
//! and needs nothing but the measurements.
//!
//! The surface temperature responds to a held input as a first-order lag, so two consecutive
//! measurements tell where it is heading: `E = Ts(k) + c (Ts(k) − Ts(k−1))` is the steady state
//! of the input in force (`c = ρ/(1 − ρ)`, ρ the per-sample decay; 1.6 covers time constants up
//! to about 1.2 s). The gas temperature follows the input within milliseconds, so its
//! measurement is already the steady state of the input in force.
//!
//! - **Lower the power** when the measured Ts or E is within `ts_margin_c` of the Ts bound, or
//!   the measured Tg within `tg_margin_c` of the Tg bound: minimum power, the flow not lowered.
//! - **Limit heating moves** (more power, less flow) otherwise, so that the next sample stays
//!   below the bound less half the margin, with conservative sensitivities of the steady state
//!   to the inputs (about 1.5 times the largest the simulator has where Ts ≤ 43 °C and
//!   Tg ≤ 80 °C) and the fastest plausible decay. Cooling moves pass unchanged.
//!
//! The bounds are the jet's ([`JetLimits`], from its jet file; Table I by default). Tg's bound
//! is enforced only on a measurement that has a Tg: a jet that measures Ts only is kept below
//! its Ts bound alone.
//!
//! **A slow jet** (the lab's: most of its Ts response in modes of 10 s and more, a dead time)
//! keeps heating long after two samples say it has settled, so the two-sample estimate comes
//! too late. Given a plant model of the jet ([`Supervisor::with_model`], its calibrated
//! variant), the supervisor runs the model alongside the jet with the inputs in force
//! ([`Supervisor::observe`]; started at rest at the first measured Ts, as
//! [`Plant::resting_at`] starts a simulation of a recording) and takes as the heading of an
//! input the larger of the model's steady state of it and of the model's Ts over the next 12 s
//! from its state now, raised by what the jet measures above the model now: a response that
//! rises monotonically stays below its steady state, whatever its time constants and dead
//! time, and a jet still cooling from a hotter past (its slow modes decaying while its fast
//! ones rise to the new input) peaks within the look ahead. It lowers the power when the input
//! in force heads within half the margin of the bound, and shortens a heating move to the
//! largest fraction whose heading stays below the bound less the whole margin (by bisection;
//! the steady state rises with the power and falls with the flow).

use crate::limits::JetLimits;
use crate::plant::{Inputs, Plant, PlantModel, SAMPLE_TIME_S};
use serde::{Deserialize, Serialize};

/// How cautious the supervisor is.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SupervisorSettings {
    /// The power is lowered when the measured Ts, or the level it is heading for, is within
    /// this of the jet's Ts bound (Table I's 42.5 °C by default), °C.
    pub ts_margin_c: f64,
    /// The power is lowered when the measured Tg is within this of the jet's Tg bound (Table
    /// I's 80 °C by default), °C; unused for a jet that does not measure Tg.
    pub tg_margin_c: f64,
    /// Sensitivity of the steady Ts to power assumed for a heating move, °C/W.
    pub ts_per_w: f64,
    /// Sensitivity of the steady Ts to less flow, °C/slm.
    pub ts_per_slm: f64,
    /// Sensitivity of Tg to power, °C/W.
    pub tg_per_w: f64,
    /// Sensitivity of Tg to less flow, °C/slm.
    pub tg_per_slm: f64,
    /// `c = ρ/(1 − ρ)` of the heading estimate.
    pub heading_factor: f64,
    /// The fastest per-sample decay ρ of Ts assumed for the next sample.
    pub fastest_decay: f64,
}

impl Default for SupervisorSettings {
    fn default() -> Self {
        Self {
            ts_margin_c: 0.5,
            tg_margin_c: 5.0,
            ts_per_w: 12.0,
            ts_per_slm: 12.0,
            tg_per_w: 40.0,
            tg_per_slm: 85.0,
            heading_factor: 1.6,
            fastest_decay: 0.45,
        }
    }
}

impl SupervisorSettings {
    /// Checks that every setting is a finite number in its range, and that the margins leave
    /// room below the bounds of `limits`.
    pub fn validate(&self, limits: &JetLimits) -> Result<(), String> {
        let positive = [
            ("ts_margin_c", self.ts_margin_c),
            ("tg_margin_c", self.tg_margin_c),
            ("ts_per_w", self.ts_per_w),
            ("ts_per_slm", self.ts_per_slm),
            ("tg_per_w", self.tg_per_w),
            ("tg_per_slm", self.tg_per_slm),
            ("heading_factor", self.heading_factor),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("supervisor {name} must be > 0, got {v}"));
            }
        }
        let bounds = &limits.outputs;
        let ts_span = bounds.ts_c.max - bounds.ts_c.min;
        let tg_span = bounds.tg_c.max - bounds.tg_c.min;
        if self.ts_margin_c >= ts_span || self.tg_margin_c >= tg_span {
            return Err(format!(
                "supervisor margins {} / {} °C leave no room below the bounds",
                self.ts_margin_c, self.tg_margin_c
            ));
        }
        if !(0.0..1.0).contains(&self.fastest_decay) {
            return Err(format!(
                "supervisor fastest_decay must be in [0, 1), got {}",
                self.fastest_decay
            ));
        }
        Ok(())
    }
}

/// What the supervisor sees of one measurement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measured {
    /// Surface temperature Ts, °C.
    pub ts_c: f64,
    /// Gas temperature Tg, °C; `None` for a jet that does not measure it.
    pub tg_c: Option<f64>,
}

/// What the supervisor did to an input.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Intervention {
    /// Power lowered to the minimum: a temperature came within its margin.
    Lowered {
        /// The measured Ts, °C.
        ts_c: f64,
        /// Where Ts was heading, °C.
        heading_c: f64,
        /// The measured Tg, °C, if the jet measures it.
        tg_c: Option<f64>,
    },
    /// A heating move shortened to this fraction, so that the next sample stays below the
    /// bound.
    Limited {
        /// Fraction of the wished move applied, 0 … 1.
        fraction: f64,
    },
}

impl Intervention {
    /// A one-line description for the recording.
    pub fn describe(&self) -> String {
        match self {
            Self::Lowered {
                ts_c,
                heading_c,
                tg_c,
            } => {
                let mut line =
                    format!("power lowered: Ts {ts_c:.2} °C heading for {heading_c:.2} °C");
                if let Some(tg) = tg_c {
                    line += &format!(", Tg {tg:.2} °C");
                }
                line
            }
            Self::Limited { fraction } => {
                format!("heating move limited to {:.0} %", fraction * 100.0)
            }
        }
    }
}

/// The supervisor. Without a model it keeps no state of its own (the caller passes the last
/// two measurements); with one, the model's state.
#[derive(Debug, Clone)]
pub struct Supervisor {
    settings: SupervisorSettings,
    /// The jet's bounds: inputs kept inside, outputs kept below.
    limits: JetLimits,
    /// The jet's model run alongside it, if the supervisor has one.
    shadow: Option<Shadow>,
}

/// A plant model of the jet run alongside it.
#[derive(Debug, Clone)]
struct Shadow {
    model: PlantModel,
    /// The model's state now; `None` before the first measurement and after a gap.
    plant: Option<Plant>,
    /// The newest measured distance, mm.
    d_mm: f64,
    /// How far the jet's Ts is above the model's now, °C (0 when below).
    above_c: f64,
}

/// The model's look ahead beyond its steady state: where a jet still cooling from a hotter
/// past peaks under a new input (its fast modes rise to the new level while its slow ones
/// decay), s, taken every [`LOOK_AHEAD_STEP_S`].
const LOOK_AHEAD_S: f64 = 12.0;
const LOOK_AHEAD_STEP_S: f64 = 2.0;

impl Supervisor {
    /// A supervisor with `settings` (validated) for a jet with the limits `limits`.
    pub fn new(settings: SupervisorSettings, limits: JetLimits) -> Result<Self, String> {
        limits.validate()?;
        settings.validate(&limits)?;
        Ok(Self {
            settings,
            limits,
            shadow: None,
        })
    }

    /// A supervisor that predicts where Ts is heading with `model`, a plant model of the jet
    /// (see the module's documentation); the two-sample estimate is not used.
    pub fn with_model(mut self, model: PlantModel) -> Self {
        self.shadow = Some(Shadow {
            model,
            plant: None,
            d_mm: 0.0,
            above_c: 0.0,
        });
        self
    }

    /// Advances the jet's model by one sample with `in_force`, the input over the sample that
    /// `y` ends, at `d_mm`; with `follows` false (the first measurement, or one after a gap)
    /// the model starts afresh at rest at `y`'s Ts. Does nothing without a model.
    pub fn observe(&mut self, in_force: Inputs, y: Measured, d_mm: f64, follows: bool) {
        let Some(shadow) = &mut self.shadow else {
            return;
        };
        let u = self.limits.inputs.clamp(in_force);
        shadow.d_mm = d_mm;
        let advanced = shadow
            .plant
            .as_mut()
            .filter(|_| follows)
            .and_then(|p| p.advance(u, d_mm, SAMPLE_TIME_S).ok());
        let model_ts = match advanced {
            Some(out) => Some(out.ts_c),
            None => {
                shadow.plant = Plant::resting_at(&shadow.model, u, d_mm, y.ts_c).ok();
                shadow.plant.as_ref().map(|p| p.outputs().ts_c)
            }
        };
        // Without a model state (a start the model cannot take), the measurement stands for
        // the model's Ts.
        let model_ts = model_ts.unwrap_or(y.ts_c);
        shadow.above_c = (y.ts_c - model_ts).max(0.0);
    }

    /// The highest Ts under `u` held, by the model: the larger of its steady state and of
    /// the model's Ts over the next [`LOOK_AHEAD_S`] from its state now (a jet cooling from
    /// a hotter past peaks there), raised by what the jet measures above the model; `None`
    /// without a model, and infinite when the model cannot say.
    fn model_heading(&self, u: Inputs) -> Option<f64> {
        let shadow = self.shadow.as_ref()?;
        let d = shadow.d_mm.max(0.1);
        let Ok(steady) = shadow.model.steady_state(u, d) else {
            return Some(f64::INFINITY);
        };
        let mut highest = steady.ts_c;
        if let Some(mut plant) = shadow.plant.clone() {
            let mut t = 0.0;
            while t < LOOK_AHEAD_S {
                match plant.advance(u, d, LOOK_AHEAD_STEP_S) {
                    Ok(y) => highest = highest.max(y.ts_c),
                    Err(_) => return Some(f64::INFINITY),
                }
                t += LOOK_AHEAD_STEP_S;
            }
        }
        Some(highest + shadow.above_c)
    }

    /// The jet's limits it keeps to.
    pub fn limits(&self) -> &JetLimits {
        &self.limits
    }

    /// The settings.
    pub fn settings(&self) -> &SupervisorSettings {
        &self.settings
    }

    /// The input to send instead of `wish`, given the input in force `last`, the newest
    /// measurement `y` and the one before it if it is consecutive; always within the jet's
    /// input bounds. Tg's bound is kept only when `y` has a Tg.
    pub fn filter(
        &self,
        wish: Inputs,
        last: Inputs,
        y: Measured,
        y_before: Option<Measured>,
    ) -> (Inputs, Option<Intervention>) {
        let s = &self.settings;
        let bounds = &self.limits.inputs;
        let wish = bounds.clamp(wish);
        let last = bounds.clamp(last);
        let (ts_max, tg_max) = (self.limits.outputs.ts_c.max, self.limits.outputs.tg_c.max);
        let trend = y_before.map_or(0.0, |p| y.ts_c - p.ts_c);
        let heading = self
            .model_heading(last)
            .unwrap_or(y.ts_c + s.heading_factor * trend);
        let ts_limit = ts_max - s.ts_margin_c;
        // With a model, heating moves head for the margin's edge at most and the power is
        // lowered when the input in force heads beyond half the margin (what the jet does
        // above the model, noise among it, crossing the edge); without one, moves are kept so
        // that the next sample stays within half the margin, and the power is lowered at its
        // edge.
        let (lower_at, ts_target) = if self.shadow.is_some() {
            (ts_max - 0.5 * s.ts_margin_c, ts_limit)
        } else {
            (ts_limit, ts_max - 0.5 * s.ts_margin_c)
        };
        let tg_near = y.tg_c.is_some_and(|tg| tg >= tg_max - s.tg_margin_c);
        if y.ts_c >= ts_limit || heading >= lower_at || tg_near {
            let lowered = Inputs {
                power_w: bounds.power_w.min,
                flow_slm: wish.flow_slm.max(last.flow_slm),
            };
            let why = Intervention::Lowered {
                ts_c: y.ts_c,
                heading_c: heading,
                tg_c: y.tg_c,
            };
            return (lowered, Some(why));
        }
        // Heating parts of the wished move.
        let more_power = (wish.power_w - last.power_w).max(0.0);
        let less_flow = (last.flow_slm - wish.flow_slm).max(0.0);
        let partial = |fraction: f64| Inputs {
            power_w: last.power_w + fraction * more_power,
            flow_slm: last.flow_slm - fraction * less_flow,
        };
        // With a model: the largest fraction whose heading stays below the target, found as
        // room per rise (1 where the whole move is safe, 0 where none is).
        let (ts_room, ts_rise) = match self.model_heading(partial(1.0)) {
            Some(whole) if whole <= ts_target => (1.0, 0.0),
            Some(_) if more_power == 0.0 && less_flow == 0.0 => (1.0, 0.0),
            Some(_) => {
                let (mut lo, mut hi) = (0.0, 1.0);
                for _ in 0..10 {
                    let mid = 0.5 * (lo + hi);
                    if self
                        .model_heading(partial(mid))
                        .is_some_and(|h| h <= ts_target)
                    {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                (lo, 1.0)
            }
            None => {
                // Next Ts ≈ ρ Ts + (1 − ρ) S, with S the steady state of the new input.
                let rho = s.fastest_decay;
                let s_max = (ts_target - rho * y.ts_c) / (1.0 - rho);
                let room = (s_max - heading).max(0.0);
                (room, s.ts_per_w * more_power + s.ts_per_slm * less_flow)
            }
        };
        let tg_rise = s.tg_per_w * more_power + s.tg_per_slm * less_flow;
        // Tg's room only where Tg is measured.
        let tg = y
            .tg_c
            .map(|tg| ((tg_max - 0.5 * s.tg_margin_c - tg).max(0.0), tg_rise));
        let fraction = std::iter::once((ts_room, ts_rise))
            .chain(tg)
            .filter(|&(_, rise)| rise > 0.0)
            .map(|(room, rise)| (room / rise).min(1.0))
            .fold(1.0, f64::min);
        let apply = |w: f64, l: f64, heats: bool| if heats { l + fraction * (w - l) } else { w };
        let sent = bounds.clamp(Inputs {
            power_w: apply(wish.power_w, last.power_w, more_power > 0.0),
            flow_slm: apply(wish.flow_slm, last.flow_slm, less_flow > 0.0),
        });
        let why = (fraction < 1.0).then_some(Intervention::Limited { fraction });
        (sent, why)
    }
}
