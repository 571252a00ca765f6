//! The simulated plasma jet: the model of `shared/docs/plant-model.md`, a stiff-safe integrator,
//! seeded measurement noise, distance profiles and the CEM43 thermal dose.
//!
//! Inputs are the delivered power P (W) and helium flow q (slm); the scheduling parameter is the
//! tip-to-surface distance d (mm); the outputs are the surface temperature Ts and the gas
//! temperature Tg (°C).
//!
//! A plant variant ([`PlantModel`]) may add what a real jet has: a command reaches the jet after
//! a dead time, its power is limited smoothly, the actuators lag, the substrate has a slow bulk
//! mode (and its holder a slower one) and the reported Ts an offset. The chain from a command to the model is dead time →
//! saturation → lag; each part is off by default, and then the plant computes exactly what the
//! paper's model does.

mod distance;
mod dose;
mod filter;
pub mod integrator;
pub mod model;
mod noise;
mod variant;

pub use distance::{DistanceProfile, ProfileError};
pub use dose::{cem_increment_min, ThermalDose};
pub use filter::{FilterNoise, PlantFilter};
pub use noise::MeasurementNoise;
pub use variant::{
    plant_files_in, read_plant_file, PlantFileError, PlantModel, WarmupDrift, SHIPPED_PLANTS_DIR,
};

use integrator::{IntegrationStats, Tolerances};
use model::{Coefficients, SlowCoefficients};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// The sample time of the paper and of every experiment, s.
pub const SAMPLE_TIME_S: f64 = 0.5;

/// The manipulated inputs of the jet.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Inputs {
    /// Delivered power, W.
    pub power_w: f64,
    /// Helium flow, slm (standard litres per minute).
    pub flow_slm: f64,
}

/// The measured outputs of the jet.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Outputs {
    /// Substrate surface temperature, °C.
    pub ts_c: f64,
    /// Gas (plume) temperature, °C.
    pub tg_c: f64,
}

impl Outputs {
    /// The simulated value of `signal`: Ts and Tg; the simulator has no emission intensity.
    pub fn get(&self, signal: crate::signals::OutputSignal) -> Option<f64> {
        use crate::signals::OutputSignal;
        match signal {
            OutputSignal::Ts => Some(self.ts_c),
            OutputSignal::Tg => Some(self.tg_c),
            OutputSignal::Intensity => None,
        }
    }
}

/// Why the plant refused to take a step.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlantError {
    /// Power or flow is not finite, or the flow is not positive (the model divides by it).
    #[error("invalid plant input: power {power_w} W, flow {flow_slm} slm (need finite values and flow > 0)")]
    InvalidInput {
        /// The offending power, W.
        power_w: f64,
        /// The offending flow, slm.
        flow_slm: f64,
    },
    /// The distance is not finite or not positive.
    #[error("invalid tip-to-surface distance {0} mm (need a finite value > 0)")]
    InvalidDistance(f64),
    /// The duration of a step is not finite or not positive.
    #[error("invalid step duration {0} s (need a finite value > 0)")]
    InvalidDuration(f64),
    /// A Ts to start from that the model cannot rest at (not finite, or at or below absolute
    /// zero in the model's state).
    #[error("cannot start the plant at Ts = {0} °C")]
    InvalidStart(f64),
    /// An output the simulator does not compute (it has Ts and Tg, no emission intensity).
    #[error("the simulator has no {0} output")]
    NotSimulated(&'static str),
}

fn validate(u: Inputs, d_mm: f64) -> Result<(), PlantError> {
    if !(u.power_w.is_finite() && u.flow_slm.is_finite() && u.flow_slm > 0.0) {
        return Err(PlantError::InvalidInput {
            power_w: u.power_w,
            flow_slm: u.flow_slm,
        });
    }
    if !(d_mm.is_finite() && d_mm > 0.0) {
        return Err(PlantError::InvalidDistance(d_mm));
    }
    Ok(())
}

/// The steady-state outputs of the built-in model for inputs `u` held at distance `d_mm`
/// (closed form).
pub fn steady_state(u: Inputs, d_mm: f64) -> Result<Outputs, PlantError> {
    PlantModel::default().steady_state(u, d_mm)
}

impl PlantModel {
    /// The steady-state outputs of this model for inputs `u` held at distance `d_mm` (closed
    /// form: the power as the saturation delivers it, the bulk at its equilibrium, the offset
    /// added; an actuator lag and a dead time do not change it).
    pub fn steady_state(&self, u: Inputs, d_mm: f64) -> Result<Outputs, PlantError> {
        validate(u, d_mm)?;
        Ok(self.report(self.equilibrium(u, d_mm).0))
    }

    /// The share of the steady-state rise of Ts over the ambient that the bulk mode carries at
    /// inputs `u` and distance `d_mm`: the fraction of a step from rest that arrives with
    /// `bulk_tau_s` (0 without the bulk mode).
    pub fn slow_share(&self, u: Inputs, d_mm: f64) -> Result<f64, PlantError> {
        validate(u, d_mm)?;
        if !self.bulk.is_on() {
            return Ok(0.0);
        }
        let u = self.power_saturation.apply(u);
        Ok(self.slow_coefficients(u, d_mm).slow_share())
    }

    /// The coefficients with the slow modes for delivered inputs `u` (the bulk mode on).
    fn slow_coefficients(&self, u: Inputs, d_mm: f64) -> SlowCoefficients {
        SlowCoefficients::new(&self.constants, &self.bulk, &self.holder, u, d_mm)
    }

    /// The equilibrium `([T1, Ts], [Tb, Th])` in K of commanded inputs `u` at `d_mm` (Tb and
    /// Th are T∞ without the slow modes).
    fn equilibrium(&self, u: Inputs, d_mm: f64) -> ([f64; 2], [f64; 2]) {
        let u = self.power_saturation.apply(u);
        if self.bulk.is_on() {
            let [t1, ts, tb, th] = self.slow_coefficients(u, d_mm).equilibrium();
            ([t1, ts], [tb, th])
        } else {
            let c = Coefficients::new(&self.constants, u, d_mm);
            let t_inf = self.constants.T_inf;
            (c.equilibrium(), [t_inf, t_inf])
        }
    }

    /// The outputs reported for the state `[T1, Ts]` (K): the offset added to Ts.
    fn report(&self, x: [f64; 2]) -> Outputs {
        let mut y = model::outputs_of(x);
        if self.ts_offset_c != 0.0 {
            y.ts_c += self.ts_offset_c;
        }
        y
    }
}

/// Sub-steps per actuator time constant when the actuator lags: the delivered input is held at
/// its exact mean over each sub-step, which follows the lag's exponential to a few per cent.
const SUBSTEPS_PER_LAG: f64 = 8.0;

/// The last sub-step of a lagging actuator, s: long against the gas temperature's millisecond
/// relaxation, short against the lag.
const LAST_SUBSTEP_S: f64 = 0.01;

/// A simulated jet: the true (noise-free) state and the integrator settings.
///
/// The commanded inputs are held constant over each call of [`Plant::advance`], as a
/// zero-order hold does; without a dead time, a saturation or an actuator lag they are also what
/// the jet receives.
#[derive(Debug, Clone)]
pub struct Plant {
    model: PlantModel,
    tolerances: Tolerances,
    state_k: [f64; 2],
    /// The bulk's and the holder's temperatures `[Tb, Th]`, K (T∞, and unused, without the
    /// slow modes).
    slow_k: [f64; 2],
    /// The inputs the actuators deliver now (equal to the last command without a dead time,
    /// a saturation or a lag).
    delivered: Inputs,
    /// With a dead time: the commands sent over the last `dead_time_s` and not yet delivered,
    /// oldest first, each with how long it is held, s. They cover exactly the dead time.
    pending: VecDeque<(Inputs, f64)>,
    /// Time since the plant was made, s: how far a warm-up drift has gone.
    elapsed_s: f64,
    last_stats: IntegrationStats,
    steps: StepControl,
}

/// The integrator's accepted steps of one [`Plant::advance_logged`], s: one list per
/// integration, in the order the advance made them (a dead time's pieces and a lag's sub-steps
/// each integrate separately).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StepLog(Vec<Vec<f64>>);

/// How the plant's integrations choose their steps.
#[derive(Debug, Clone, Default)]
enum StepControl {
    /// By the integrator's error control (every advance but the two below).
    #[default]
    Adaptive,
    /// By error control, each integration's accepted steps appended.
    Record(Vec<Vec<f64>>),
    /// Each integration takes the next recorded list of steps again.
    Replay(VecDeque<Vec<f64>>),
}

impl StepControl {
    fn integrate<S: integrator::StiffSystem<N>, const N: usize>(
        &mut self,
        system: &S,
        x: [f64; N],
        duration_s: f64,
        tol: &Tolerances,
    ) -> ([f64; N], IntegrationStats) {
        match self {
            Self::Adaptive => integrator::integrate(system, x, duration_s, tol),
            Self::Record(log) => {
                let mut accepted = Vec::new();
                let out =
                    integrator::integrate_logged(system, x, duration_s, tol, Some(&mut accepted));
                log.push(accepted);
                out
            }
            Self::Replay(logs) => {
                let steps = logs
                    .pop_front()
                    .expect("a replayed advance makes the integrations of the one it replays");
                let stats = IntegrationStats {
                    accepted: steps.len() as u32,
                    rejected: 0,
                };
                (integrator::replay(system, x, &steps), stats)
            }
        }
    }
}

impl Plant {
    /// A plant of the built-in model resting at the steady state of `u` at distance `d_mm`.
    pub fn at_steady_state(u: Inputs, d_mm: f64) -> Result<Self, PlantError> {
        Self::new(&PlantModel::default(), u, d_mm)
    }

    /// A plant of `model` resting at the steady state of `u` at distance `d_mm` (with a dead
    /// time, `u` has also been commanded over the dead time before now). With a warm-up drift
    /// it is just switched on: at the steady state of the jet as it is then, from which the
    /// drift moves it.
    pub fn new(model: &PlantModel, u: Inputs, d_mm: f64) -> Result<Self, PlantError> {
        validate(u, d_mm)?;
        let (state_k, slow_k) = model.warmed_for(0.0).equilibrium(u, d_mm);
        Ok(Self::with_state(model, u, state_k, slow_k))
    }

    /// A plant of `model` at rest whose Ts reads `ts_c` (°C, as reported, offset included):
    /// every state's rise over the ambient (gas, surface and bulk) is that of the steady state
    /// of `u` at `d_mm`, scaled by the one factor that makes Ts read `ts_c`. It is how a
    /// simulation of a recording starts from the first measured Ts when the jet was not at the
    /// steady state of its first inputs: a jet just lit, with the surface near the ambient,
    /// starts with a cold bulk too, and one that ran hotter before with a warmer bulk. Commands
    /// before now (over a dead time) are `u`, and the actuators deliver `u`.
    pub fn resting_at(
        model: &PlantModel,
        u: Inputs,
        d_mm: f64,
        ts_c: f64,
    ) -> Result<Self, PlantError> {
        validate(u, d_mm)?;
        if !ts_c.is_finite() {
            return Err(PlantError::InvalidStart(ts_c));
        }
        let at_switch_on = model.warmed_for(0.0);
        let (x, slow) = at_switch_on.equilibrium(u, d_mm);
        let t_inf = model.constants.T_inf;
        let wanted = ts_c - at_switch_on.ts_offset_c + model::KELVIN_OFFSET;
        let rise = x[1] - t_inf;
        let (state_k, slow_k) = if rise.abs() > 1e-9 {
            let scale = (wanted - t_inf) / rise;
            let at = |t: f64| t_inf + scale * (t - t_inf);
            ([at(x[0]), wanted], [at(slow[0]), at(slow[1])])
        } else {
            ([x[0], wanted], slow)
        };
        if !state_k.iter().chain(&slow_k).all(|&t| t > 0.0) {
            return Err(PlantError::InvalidStart(ts_c));
        }
        Ok(Self::with_state(model, u, state_k, slow_k))
    }

    fn with_state(model: &PlantModel, u: Inputs, state_k: [f64; 2], slow_k: [f64; 2]) -> Self {
        let mut pending = VecDeque::new();
        if model.dead_time_s > 0.0 {
            pending.push_back((u, model.dead_time_s));
        }
        Self {
            model: *model,
            tolerances: Tolerances::default(),
            state_k,
            slow_k,
            delivered: model.power_saturation.apply(u),
            pending,
            elapsed_s: 0.0,
            last_stats: IntegrationStats::default(),
            steps: StepControl::Adaptive,
        }
    }

    /// Holds `u` at distance `d_mm` for `duration_s` seconds and returns the outputs at the end.
    ///
    /// With a dead time, what the actuators get over these seconds are the commands sent a
    /// dead time earlier (piece by piece, as they were held), and `u` waits its turn.
    ///
    /// On an error the state is unchanged.
    pub fn advance(
        &mut self,
        u: Inputs,
        d_mm: f64,
        duration_s: f64,
    ) -> Result<Outputs, PlantError> {
        validate(u, d_mm)?;
        if !(duration_s.is_finite() && duration_s > 0.0) {
            return Err(PlantError::InvalidDuration(duration_s));
        }
        if self.model.dead_time_s == 0.0 {
            self.last_stats = self.hold(u, d_mm, duration_s);
            return Ok(self.outputs());
        }
        self.pending.push_back((u, duration_s));
        // Deliver the oldest `duration_s` seconds of commands; pieces that differ from a whole
        // command by float rounding (under a nanosecond) are taken whole.
        let (mut left, mut stats) = (duration_s, IntegrationStats::default());
        while left > 1e-9 {
            let Some(front) = self.pending.front_mut() else {
                break;
            };
            let (command, held) = *front;
            let take = if held - left <= 1e-9 { held } else { left };
            if take >= held {
                self.pending.pop_front();
            } else {
                front.1 = held - take;
            }
            let s = self.hold(command, d_mm, take);
            stats.accepted += s.accepted;
            stats.rejected += s.rejected;
            left -= take;
        }
        self.last_stats = stats;
        Ok(self.outputs())
    }

    /// Holds the command `u` as the actuators get it (after the dead time) for `duration_s`:
    /// saturation, then the lag, then the model.
    fn hold(&mut self, u: Inputs, d_mm: f64, duration_s: f64) -> IntegrationStats {
        let u = self.model.power_saturation.apply(u);
        let lag = self.model.actuator_lag_s;
        if lag == 0.0 {
            let stats = self.integrate(u, d_mm, duration_s);
            self.delivered = u;
            return stats;
        }
        // First-order lag: delivered(t) = u + (delivered(0) − u) e^(−t/τ). Each sub-step holds
        // the delivered input at its exact mean over the sub-step. The gas temperature follows
        // the input within milliseconds, so the last sub-step is short: the Tg measured at the
        // end of the sample is that of the input delivered then.
        let tail = (duration_s / 10.0).min(LAST_SUBSTEP_S);
        let body = ((SUBSTEPS_PER_LAG * (duration_s - tail) / lag).ceil() as usize).clamp(1, 64);
        let steps = std::iter::repeat_n((duration_s - tail) / body as f64, body)
            .chain(std::iter::once(tail));
        let mut stats = IntegrationStats::default();
        let mut delivered = self.delivered;
        for h in steps {
            let decay = (-h / lag).exp();
            let mean_factor = lag / h * (1.0 - decay);
            let mean = Inputs {
                power_w: u.power_w + (delivered.power_w - u.power_w) * mean_factor,
                flow_slm: u.flow_slm + (delivered.flow_slm - u.flow_slm) * mean_factor,
            };
            let s = self.integrate(mean, d_mm, h);
            stats.accepted += s.accepted;
            stats.rejected += s.rejected;
            delivered = Inputs {
                power_w: u.power_w + (delivered.power_w - u.power_w) * decay,
                flow_slm: u.flow_slm + (delivered.flow_slm - u.flow_slm) * decay,
            };
        }
        self.delivered = delivered;
        stats
    }

    /// Integrates the model over `h` seconds with the delivered input `u` held. A warm-up
    /// drift is held at its value at the middle of the `h` seconds (a sample at most, against
    /// a drift of minutes).
    fn integrate(&mut self, u: Inputs, d_mm: f64, h: f64) -> IntegrationStats {
        let m = &self.model.warmed_for(self.elapsed_s + 0.5 * h);
        self.elapsed_s += h;
        if m.bulk.is_on() {
            let c = m.slow_coefficients(u, d_mm);
            let ([t1, ts], [tb, th]) = (self.state_k, self.slow_k);
            let (x, stats) = self
                .steps
                .integrate(&c, [t1, ts, tb, th], h, &self.tolerances);
            self.state_k = [x[0], x[1]];
            self.slow_k = [x[2], x[3]];
            stats
        } else {
            let c = Coefficients::new(&m.constants, u, d_mm);
            let (x, stats) = self.steps.integrate(&c, self.state_k, h, &self.tolerances);
            self.state_k = x;
            stats
        }
    }

    /// [`Plant::advance`], with the integrator's accepted steps: a plant in the same state
    /// or near it takes them again with [`Plant::advance_replayed`].
    pub fn advance_logged(
        &mut self,
        u: Inputs,
        d_mm: f64,
        duration_s: f64,
    ) -> Result<(Outputs, StepLog), PlantError> {
        self.steps = StepControl::Record(Vec::new());
        let outputs = self.advance(u, d_mm, duration_s);
        let StepControl::Record(log) = std::mem::take(&mut self.steps) else {
            unreachable!("only advance_logged records");
        };
        outputs.map(|y| (y, StepLog(log)))
    }

    /// [`Plant::advance`] on the steps of an [`Plant::advance_logged`] of the same command
    /// length, instead of steps chosen for this state: for a state and an input near that
    /// advance's the integration is the same smooth map of both, so a forward difference of
    /// two replayed advances is the derivative of the numerical one-sample map (an adaptive
    /// integration's step choices would add jumps of its error tolerance, 10⁻⁴ K).
    ///
    /// # Panics
    /// If `log` holds fewer integrations than this advance makes: it is another plant's, or of
    /// an advance of another length.
    pub fn advance_replayed(
        &mut self,
        u: Inputs,
        d_mm: f64,
        duration_s: f64,
        log: &StepLog,
    ) -> Result<Outputs, PlantError> {
        self.steps = StepControl::Replay(log.0.iter().cloned().collect());
        let outputs = self.advance(u, d_mm, duration_s);
        self.steps = StepControl::Adaptive;
        outputs
    }

    /// The inputs the actuators deliver at the end of the last step (the last command
    /// without a dead time, a saturation or an actuator lag).
    pub fn delivered(&self) -> Inputs {
        self.delivered
    }

    /// The true (noise-free) outputs now (with the model's Ts offset, and what is left of a
    /// warm-up's).
    pub fn outputs(&self) -> Outputs {
        self.model.warmed_for(self.elapsed_s).report(self.state_k)
    }

    /// Time since the plant was made (switched on), s.
    pub fn elapsed_s(&self) -> f64 {
        self.elapsed_s
    }

    /// The bulk's temperature now, °C (the ambient without the bulk mode).
    pub fn bulk_c(&self) -> f64 {
        self.slow_k[0] - model::KELVIN_OFFSET
    }

    /// The holder's temperature now, °C (the ambient without the holder mode).
    pub fn holder_c(&self) -> f64 {
        self.slow_k[1] - model::KELVIN_OFFSET
    }

    /// This plant integrating within `tolerances` instead of the defaults: a tighter
    /// integration is the reference the default one's derivatives are checked against.
    pub fn with_tolerances(mut self, tolerances: Tolerances) -> Self {
        self.tolerances = tolerances;
        self
    }

    /// Integrator work of the last [`Plant::advance`].
    pub fn last_integration(&self) -> IntegrationStats {
        self.last_stats
    }

    /// Everything that decides the plant's future, as one vector: the gas's and the surface's
    /// temperatures, K; with the slow modes, the bulk's and the holder's, K; with an actuator
    /// lag, the delivered power and flow, W and slm; with a dead time, the commands still
    /// waiting, oldest first, W and slm each. It is what a linearisation of the plant's
    /// one-sample map varies ([`Plant::with_state_vector`]); the waiting commands' hold times
    /// are not in it: they depend on when the commands were sent, not on their values.
    pub fn state_vector(&self) -> Vec<f64> {
        let mut x = self.state_k.to_vec();
        if self.model.bulk.is_on() {
            x.extend(self.slow_k);
        }
        if self.model.actuator_lag_s > 0.0 {
            x.extend([self.delivered.power_w, self.delivered.flow_slm]);
        }
        for (command, _) in &self.pending {
            x.extend([command.power_w, command.flow_slm]);
        }
        x
    }

    /// This plant with the state `x`, laid out as [`Plant::state_vector`] lays it out (the
    /// waiting commands' hold times kept).
    ///
    /// # Panics
    /// If `x` is not as long as this plant's state vector: the layout is this plant's, so a
    /// vector of another length is a caller's mistake.
    pub fn with_state_vector(&self, x: &[f64]) -> Plant {
        let len = self.state_vector().len();
        assert_eq!(x.len(), len, "a state vector of {len} values");
        let mut plant = self.clone();
        plant.state_k = [x[0], x[1]];
        let mut at = 2;
        if self.model.bulk.is_on() {
            plant.slow_k = [x[2], x[3]];
            at = 4;
        }
        if self.model.actuator_lag_s > 0.0 {
            plant.delivered = Inputs {
                power_w: x[at],
                flow_slm: x[at + 1],
            };
            at += 2;
        }
        for (command, _) in plant.pending.iter_mut() {
            *command = Inputs {
                power_w: x[at],
                flow_slm: x[at + 1],
            };
            at += 2;
        }
        plant
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Inputs of `p` W and `q` slm.
    pub(super) fn u(p: f64, q: f64) -> Inputs {
        Inputs {
            power_w: p,
            flow_slm: q,
        }
    }

    /// The check points of plant-model.md, to 0.05 °C.
    #[test]
    fn steady_states_match_the_check_points() {
        let table = [
            (3.0, 1.0, 4.0, 92.7, 41.3),
            (1.5, 1.0, 2.0, 53.74, 29.87),
            (4.0, 3.0, 4.0, 52.51, 36.22),
            (4.0, 3.0, 6.0, 54.88, 37.40),
            (8.0, 6.0, 4.0, 52.6, 40.7),
        ];
        for (p, q, d, tg, ts) in table {
            let y = steady_state(u(p, q), d).unwrap();
            assert!(
                (y.tg_c - tg).abs() <= 0.05,
                "Tg at {p} W {q} slm {d} mm: {}",
                y.tg_c
            );
            assert!(
                (y.ts_c - ts).abs() <= 0.05,
                "Ts at {p} W {q} slm {d} mm: {}",
                y.ts_c
            );
        }
    }

    #[test]
    fn steady_states_span_the_documented_range() {
        let mut ts = (f64::INFINITY, f64::NEG_INFINITY);
        let mut tg = ts;
        for p in [1.5, 8.0] {
            for q in [1.0, 6.0] {
                for d in [2.0, 7.0] {
                    let y = steady_state(u(p, q), d).unwrap();
                    ts = (ts.0.min(y.ts_c), ts.1.max(y.ts_c));
                    tg = (tg.0.min(y.tg_c), tg.1.max(y.tg_c));
                }
            }
        }
        // plant-model.md: "roughly Ts 23.6–83 °C and Tg 25.7–235 °C".
        assert!(
            (ts.0 - 23.6).abs() < 0.5 && (ts.1 - 83.0).abs() < 1.0,
            "{ts:?}"
        );
        assert!(
            (tg.0 - 25.7).abs() < 0.5 && (tg.1 - 235.0).abs() < 2.0,
            "{tg:?}"
        );
    }

    #[test]
    fn integration_converges_to_the_steady_state() {
        let mut plant = Plant::at_steady_state(u(1.5, 1.0), 2.0).unwrap();
        let target = steady_state(u(8.0, 6.0), 7.0).unwrap();
        let mut y = plant.outputs();
        for _ in 0..40 {
            y = plant.advance(u(8.0, 6.0), 7.0, SAMPLE_TIME_S).unwrap();
        }
        assert!((y.ts_c - target.ts_c).abs() < 1e-4, "{y:?} vs {target:?}");
        assert!((y.tg_c - target.tg_c).abs() < 1e-4, "{y:?} vs {target:?}");
    }

    /// A step response over several samples against the fine-step RK4 reference.
    #[test]
    fn step_response_agrees_with_a_fine_step_reference() {
        let consts = model::Constants::default();
        let mut plant = Plant::at_steady_state(u(3.0, 3.0), 4.0).unwrap();
        let mut x_ref = model::state_of(plant.outputs());
        let schedule = [
            (6.0, 2.0, 5.0),
            (6.0, 2.0, 5.0),
            (2.0, 5.0, 3.0),
            (2.0, 5.0, 3.0),
        ];
        for (p, q, d) in schedule {
            let y = plant.advance(u(p, q), d, SAMPLE_TIME_S).unwrap();
            let c = Coefficients::new(&consts, u(p, q), d);
            x_ref = integrator::tests::rk4_reference(&c, x_ref, SAMPLE_TIME_S);
            let y_ref = model::outputs_of(x_ref);
            assert!((y.ts_c - y_ref.ts_c).abs() < 1e-3, "{y:?} vs {y_ref:?}");
            assert!((y.tg_c - y_ref.tg_c).abs() < 1e-3, "{y:?} vs {y_ref:?}");
        }
    }

    /// With an actuator lag the delivered input follows the command as e^(−t/τ), and the
    /// outputs as the lag-free plant driven by that input (here a fine piecewise-constant
    /// staircase of the exponential, integrated by the lag-free model).
    #[test]
    fn an_actuator_lag_delays_the_response_as_a_first_order_filter() {
        let tau = 0.8;
        let lagged = PlantModel {
            actuator_lag_s: tau,
            ..PlantModel::default()
        };
        let (from, to) = (u(3.0, 3.0), u(7.0, 2.0));
        let mut slow = Plant::new(&lagged, from, 4.0).unwrap();
        let mut reference = Plant::at_steady_state(from, 4.0).unwrap();
        let mut instant = Plant::at_steady_state(from, 4.0).unwrap();
        let fine = 200;
        let mut t = 0.0;
        for _ in 0..4 {
            let y = slow.advance(to, 4.0, SAMPLE_TIME_S).unwrap();
            let y_instant = instant.advance(to, 4.0, SAMPLE_TIME_S).unwrap();
            let mut y_ref = reference.outputs();
            for _ in 0..fine {
                let dt = SAMPLE_TIME_S / fine as f64;
                let w = (-(t + 0.5 * dt) / tau).exp();
                let mid = u(
                    to.power_w + (from.power_w - to.power_w) * w,
                    to.flow_slm + (from.flow_slm - to.flow_slm) * w,
                );
                y_ref = reference.advance(mid, 4.0, dt).unwrap();
                t += dt;
            }
            assert!(
                (y.ts_c - y_ref.ts_c).abs() < 0.02 && (y.tg_c - y_ref.tg_c).abs() < 0.2,
                "t = {t}: {y:?} vs {y_ref:?}"
            );
            assert!(y.ts_c < y_instant.ts_c - 0.05, "the lag does not slow Ts");
        }
        let w = (-t / tau).exp();
        assert!((slow.delivered().power_w - (7.0 - 4.0 * w)).abs() < 1e-9);
        // The steady state does not depend on the lag.
        assert_eq!(
            lagged.steady_state(to, 4.0).unwrap(),
            steady_state(to, 4.0).unwrap()
        );
    }

    #[test]
    fn bad_inputs_are_rejected_and_change_nothing() {
        let mut plant = Plant::at_steady_state(u(3.0, 3.0), 4.0).unwrap();
        let before = plant.outputs();
        assert!(plant.advance(u(f64::NAN, 3.0), 4.0, 0.5).is_err());
        assert!(plant.advance(u(3.0, 0.0), 4.0, 0.5).is_err());
        assert!(plant.advance(u(3.0, 3.0), f64::INFINITY, 0.5).is_err());
        assert!(plant.advance(u(3.0, 3.0), 4.0, -1.0).is_err());
        assert_eq!(plant.outputs(), before);
        assert!(steady_state(u(3.0, -1.0), 4.0).is_err());
    }

    /// The outputs of the code before the real jet's features (commit 52c42fc), bit for bit:
    /// with every new feature off the plant computes exactly what it did, with and without an
    /// actuator lag, stepping and at steady state.
    #[test]
    fn with_the_new_features_off_the_plant_is_what_it_was_bit_for_bit() {
        const BEFORE: [u64; 24] = [
            0x4043dc0c64955af0,
            0x4057ea267360e3e8,
            0x40462d3c6822b060,
            0x4057ea267360e3e8,
            0x404168e58de1df18,
            0x403d6a198f49eb50,
            0x40495683d340f308,
            0x406d53f8039e642c,
            0x404201783121e9b8,
            0x4039a9a4bdf72e10,
            0x4042b30753f0dd70,
            0x404b702de6cd3ae8,
            0x4041c5bd9d2eae60,
            0x405321fdbf62d668,
            0x4044401742f9a330,
            0x405668be0ba4fdec,
            0x4042f03913f71080,
            0x4042bf47d8a3d5a8,
            0x4044a1ba6398d248,
            0x405c198a59307298,
            0x4042f59622d4ded8,
            0x4041002fdfb13ad0,
            0x4042b30753f0dd70,
            0x404b702de6cd3ae8,
        ];
        let mut now = Vec::new();
        for lag in [0.0, 0.4] {
            let model = PlantModel {
                actuator_lag_s: lag,
                ..PlantModel::default()
            };
            let mut p = Plant::new(&model, u(3.0, 3.0), 4.0).unwrap();
            let schedule = [
                (6.0, 2.0, 5.0),
                (6.0, 2.0, 5.0),
                (2.0, 5.0, 3.0),
                (8.0, 1.0, 7.0),
                (1.5, 6.0, 2.0),
            ];
            for (pw, q, d) in schedule {
                let y = p.advance(u(pw, q), d, SAMPLE_TIME_S).unwrap();
                now.extend([y.ts_c.to_bits(), y.tg_c.to_bits()]);
            }
            let y = model.steady_state(u(4.0, 3.0), 6.0).unwrap();
            now.extend([y.ts_c.to_bits(), y.tg_c.to_bits()]);
        }
        assert_eq!(now, BEFORE);
    }

    /// A model with every feature of the real jet on (the test cases below take it apart).
    fn real_like() -> PlantModel {
        PlantModel {
            bulk: model::SlowMode {
                tau_s: 30.0,
                k_per_w: 4.0,
                flow_exponent: 0.2,
            },
            holder: model::SlowMode {
                tau_s: 50.0,
                k_per_w: 1.0,
                flow_exponent: -0.5,
            },
            dead_time_s: 0.5,
            power_saturation: model::PowerSaturation {
                power_w: 5.0,
                slope_w_per_slm: 0.2,
                width_w: 0.1,
            },
            ts_offset_c: 2.0,
            actuator_lag_s: 0.3,
            ..PlantModel::default()
        }
    }

    /// The state vector holds everything that decides the future: a plant rebuilt from its
    /// own vector runs as the original, bit for bit, and each value of the vector (the four
    /// temperatures, the delivered inputs, the waiting command) changes what comes next.
    #[test]
    fn a_plant_rebuilt_from_its_state_vector_runs_as_the_original() {
        for model in [PlantModel::default(), real_like()] {
            let mut plant = Plant::new(&model, u(3.0, 3.0), 4.0).unwrap();
            plant.advance(u(6.0, 2.0), 4.0, 0.5).unwrap();
            let x = plant.state_vector();
            let expected = if model.is_default() { 2 } else { 2 + 2 + 2 + 2 };
            assert_eq!(x.len(), expected);
            let mut rebuilt = plant.with_state_vector(&x);
            let mut original = plant.clone();
            for command in [u(2.0, 5.0), u(8.0, 1.0), u(4.0, 3.0)] {
                let a = original.advance(command, 4.0, 0.5).unwrap();
                let b = rebuilt.advance(command, 4.0, 0.5).unwrap();
                assert_eq!(a, b);
            }
            for i in 0..x.len() {
                let mut moved = x.clone();
                moved[i] += 0.5;
                let mut a = plant.clone();
                let mut b = plant.with_state_vector(&moved);
                let (mut differs, command) = (false, u(4.0, 3.0));
                for _ in 0..3 {
                    differs |= a.advance(command, 4.0, 0.5).unwrap()
                        != b.advance(command, 4.0, 0.5).unwrap();
                }
                assert!(differs, "value {i} of the state vector changes nothing");
            }
        }
    }

    /// A replayed advance is the logged one bit for bit, and its outputs are a smooth function
    /// of the input: forward differences at steps a hundred times apart agree closely, where
    /// the adaptive integration's choices of steps are free to differ between them.
    #[test]
    fn a_replayed_advance_is_the_logged_one_and_smooth_in_its_input() {
        let model = real_like();
        let mut plant = Plant::new(&model, u(3.0, 3.0), 4.0).unwrap();
        plant.advance(u(6.0, 2.0), 4.0, 0.5).unwrap();
        let command = u(4.0, 3.0);
        let mut logged = plant.clone();
        let (y, log) = logged.advance_logged(command, 4.0, 0.5).unwrap();
        // A dead time of one sample delivers one command; the lag splits it into sub-steps.
        assert!(log.0.len() > 1, "{log:?}");
        let mut replayed = plant.clone();
        assert_eq!(
            replayed.advance_replayed(command, 4.0, 0.5, &log).unwrap(),
            y
        );
        assert_eq!(replayed.state_vector(), logged.state_vector());
        // The next advance, with no log, chooses its own steps again.
        assert_eq!(
            replayed.advance(command, 4.0, 0.5).unwrap(),
            logged.advance(command, 4.0, 0.5).unwrap()
        );
        // The waiting command is the one perturbed: it acts on the next sample's outputs.
        let mut after = plant.clone();
        after.advance(command, 4.0, 0.5).unwrap();
        let (y0, log) = after.clone().advance_logged(command, 4.0, 0.5).unwrap();
        let slope = |h: f64| {
            let mut x = after.state_vector();
            let waiting_power = x.len() - 2;
            x[waiting_power] += h;
            let y = after
                .with_state_vector(&x)
                .advance_replayed(command, 4.0, 0.5, &log)
                .unwrap();
            (y.ts_c - y0.ts_c) / h
        };
        let (coarse, fine) = (slope(1e-4), slope(1e-6));
        assert!(coarse.abs() > 0.1, "{coarse}");
        assert!(
            (coarse - fine).abs() < 1e-4 * coarse.abs(),
            "{coarse} vs {fine}"
        );
    }

    #[test]
    #[should_panic(expected = "a replayed advance makes the integrations")]
    fn a_log_of_fewer_integrations_is_refused() {
        let mut plant = Plant::new(&real_like(), u(3.0, 3.0), 4.0).unwrap();
        let _ = plant.advance_replayed(u(4.0, 3.0), 4.0, 0.5, &StepLog::default());
    }

    #[test]
    #[should_panic(expected = "a state vector of 8 values")]
    fn a_state_vector_of_another_layout_is_refused() {
        let plant = Plant::new(&real_like(), u(3.0, 3.0), 4.0).unwrap();
        let _ = plant.with_state_vector(&[300.0, 300.0]);
    }

    /// A dead time of whole samples delivers each command exactly that many samples late: the
    /// delayed plant's outputs are the undelayed plant's, bit for bit, shifted. A dead time of
    /// a sample and a half delivers half a sample of each of two commands.
    #[test]
    fn a_dead_time_delays_the_commands_exactly() {
        let commands = [
            u(6.0, 2.0),
            u(2.0, 5.0),
            u(8.0, 1.0),
            u(1.5, 6.0),
            u(5.0, 3.0),
            u(3.0, 3.0),
        ];
        let start = u(3.0, 3.0);
        for base in [PlantModel::default(), real_like()] {
            let none = PlantModel {
                dead_time_s: 0.0,
                ..base
            };
            let late = PlantModel {
                dead_time_s: 2.0 * SAMPLE_TIME_S,
                ..base
            };
            let mut a = Plant::new(&none, start, 4.0).unwrap();
            let mut b = Plant::new(&late, start, 4.0).unwrap();
            let mut expected = vec![
                a.advance(start, 4.0, SAMPLE_TIME_S).unwrap(),
                a.advance(start, 4.0, SAMPLE_TIME_S).unwrap(),
            ];
            for &c in &commands[..commands.len() - 2] {
                expected.push(a.advance(c, 4.0, SAMPLE_TIME_S).unwrap());
            }
            for (k, &c) in commands.iter().enumerate() {
                assert_eq!(
                    b.advance(c, 4.0, SAMPLE_TIME_S).unwrap(),
                    expected[k],
                    "sample {k}"
                );
            }
            // A sample and a half: each sample holds the tail of one command and the head of
            // the next (against a plant stepped in quarter samples, to integrator accuracy).
            let half = PlantModel {
                dead_time_s: 1.5 * SAMPLE_TIME_S,
                ..none
            };
            let mut c = Plant::new(&half, start, 4.0).unwrap();
            let mut d = Plant::new(&none, start, 4.0).unwrap();
            let quarter = SAMPLE_TIME_S / 2.0;
            let mut delivered = vec![start, start, start];
            for &cmd in &commands {
                delivered.extend([cmd, cmd]);
            }
            for (k, &cmd) in commands.iter().enumerate() {
                let y = c.advance(cmd, 4.0, SAMPLE_TIME_S).unwrap();
                d.advance(delivered[2 * k], 4.0, quarter).unwrap();
                let y_ref = d.advance(delivered[2 * k + 1], 4.0, quarter).unwrap();
                assert!(
                    (y.ts_c - y_ref.ts_c).abs() < 1e-3 && (y.tg_c - y_ref.tg_c).abs() < 1e-2,
                    "sample {k}: {y:?} vs {y_ref:?}"
                );
            }
        }
    }

    /// After a power step from rest the bulk mode brings its share of the change with its own
    /// time constant: Ts follows the closed form of a fast first-order surface (τ_f =
    /// 1/(b_gs + b_loss)) driven by the gas and by the bulk's exponential.
    #[test]
    fn the_bulk_mode_brings_its_share_of_a_step_with_its_time_constant() {
        let model = PlantModel {
            bulk: model::SlowMode {
                tau_s: 30.0,
                k_per_w: 4.0,
                flow_exponent: 0.2,
            },
            ..PlantModel::default()
        };
        let (from, to, d) = (u(2.0, 4.0), u(3.0, 4.0), 4.0);
        let share = model.slow_share(to, d).unwrap();
        assert!((0.2..0.8).contains(&share), "{share}");
        assert_eq!(model.slow_share(from, d).unwrap(), share, "linear in P");
        assert_eq!(PlantModel::default().slow_share(to, d).unwrap(), 0.0);
        let c = Coefficients::new(&model.constants, to, d);
        let tau_f = 1.0 / (c.b_gs + c.b_loss);
        let tau_b = model.bulk.tau_s;
        let y0 = model.steady_state(from, d).unwrap().ts_c;
        let y_end = model.steady_state(to, d).unwrap().ts_c;
        let mut plant = Plant::new(&model, from, d).unwrap();
        let mut t = 0.0;
        for _ in 0..240 {
            let y = plant.advance(to, d, SAMPLE_TIME_S).unwrap().ts_c;
            t += SAMPLE_TIME_S;
            let fast = 1.0 - (-t / tau_f).exp();
            let slow =
                1.0 - (tau_b * (-t / tau_b).exp() - tau_f * (-t / tau_f).exp()) / (tau_b - tau_f);
            let expected = (1.0 - share) * fast + share * slow;
            let fraction = (y - y0) / (y_end - y0);
            assert!(
                (fraction - expected).abs() < 2e-3,
                "t = {t} s: {fraction} vs {expected}"
            );
        }
        // The bulk from 20 + 4·2 to 20 + 4·3 °C (4 K/W at 4 slm), exponentially.
        let bulk = 32.0 - 4.0 * (-t / tau_b).exp();
        assert!(
            (plant.bulk_c() - bulk).abs() < 1e-4,
            "{} vs {bulk}",
            plant.bulk_c()
        );
    }

    /// Every feature on: the steady state is where a long hold ends, a plant resting at the
    /// steady state's Ts is the steady-state plant, and the offset moves Ts only.
    #[test]
    fn steady_states_with_every_feature_are_where_the_plant_settles() {
        let model = real_like();
        for (p, q, d) in [(3.0, 3.0, 4.0), (7.0, 1.5, 6.0), (1.5, 6.0, 2.0)] {
            let mut plant = Plant::new(&model, u(2.0, 2.0), 3.0).unwrap();
            let mut y = plant.outputs();
            for _ in 0..1200 {
                y = plant.advance(u(p, q), d, SAMPLE_TIME_S).unwrap();
            }
            let ss = model.steady_state(u(p, q), d).unwrap();
            assert!(
                (y.ts_c - ss.ts_c).abs() < 1e-4 && (y.tg_c - ss.tg_c).abs() < 1e-3,
                "{p} W {q} slm {d} mm: {y:?} vs {ss:?}"
            );
            let rest = Plant::resting_at(&model, u(p, q), d, ss.ts_c).unwrap();
            let new = Plant::new(&model, u(p, q), d).unwrap();
            assert!((rest.outputs().tg_c - new.outputs().tg_c).abs() < 1e-9);
            assert!((rest.bulk_c() - new.bulk_c()).abs() < 1e-9);
            assert!((rest.holder_c() - new.holder_c()).abs() < 1e-9);
            // The holder above the ambient, the bulk above the holder, by their gains.
            let delivered = model.power_saturation.apply(u(p, q));
            let holder = 20.0 + model.holder.rise_k(delivered);
            assert!((new.holder_c() - holder).abs() < 1e-9);
            assert!((new.bulk_c() - holder - model.bulk.rise_k(delivered)).abs() < 1e-9);
            let plain = PlantModel {
                ts_offset_c: 0.0,
                ..model
            };
            let y_plain = plain.steady_state(u(p, q), d).unwrap();
            assert_eq!(y_plain.tg_c, ss.tg_c);
            assert!((ss.ts_c - y_plain.ts_c - 2.0).abs() < 1e-12);
        }
        // A jet just lit: Ts near the ambient gives a bulk near the ambient.
        let cold = Plant::resting_at(&model, u(3.0, 3.0), 4.0, 22.5).unwrap();
        assert!((cold.outputs().ts_c - 22.5).abs() < 1e-12);
        assert!((cold.bulk_c() - 20.0).abs() < 1.0, "{}", cold.bulk_c());
        assert!((cold.holder_c() - 20.0).abs() < 0.5, "{}", cold.holder_c());
        assert!(Plant::resting_at(&model, u(3.0, 3.0), 4.0, f64::NAN).is_err());
        assert!(Plant::resting_at(&model, u(3.0, 3.0), 4.0, -400.0).is_err());
    }

    /// The saturation acts on the command as [`model::PowerSaturation::apply`] does: a plant
    /// commanded above the limit is, bit for bit, a plant without the saturation commanded the
    /// delivered power.
    #[test]
    fn the_saturation_limits_the_delivered_power() {
        let sat = PlantModel {
            power_saturation: model::PowerSaturation {
                power_w: 2.8,
                slope_w_per_slm: 0.0,
                width_w: 0.1,
            },
            ..PlantModel::default()
        };
        let mut a = Plant::new(&sat, u(2.0, 4.0), 4.0).unwrap();
        let start = sat.power_saturation.apply(u(2.0, 4.0));
        let mut b = Plant::new(&PlantModel::default(), start, 4.0).unwrap();
        for p in [5.0, 8.0, 2.0, 2.9] {
            let delivered = sat.power_saturation.apply(u(p, 4.0));
            assert_eq!(
                a.advance(u(p, 4.0), 4.0, SAMPLE_TIME_S).unwrap(),
                b.advance(delivered, 4.0, SAMPLE_TIME_S).unwrap()
            );
            assert_eq!(a.delivered(), delivered);
        }
        let hot = sat.steady_state(u(8.0, 4.0), 4.0).unwrap().ts_c;
        let warm = sat.steady_state(u(3.5, 4.0), 4.0).unwrap().ts_c;
        assert!(
            (hot - warm).abs() < 1e-3,
            "above the limit the power does nothing"
        );
    }
}
