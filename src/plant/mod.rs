//! The simulated plasma jet: the model of `shared/docs/plant-model.md`, a stiff-safe integrator,
//! seeded measurement noise, distance profiles and the CEM43 thermal dose.
//!
//! Inputs are the delivered power P (W) and helium flow q (slm); the scheduling parameter is the
//! tip-to-surface distance d (mm); the outputs are the surface temperature Ts and the gas
//! temperature Tg (°C).

mod distance;
mod dose;
pub mod integrator;
pub mod model;
mod noise;
mod variant;

pub use distance::{DistanceProfile, ProfileError};
pub use dose::{cem_increment_min, ThermalDose};
pub use noise::MeasurementNoise;
pub use variant::{plant_files_in, PlantFileError, PlantModel, SHIPPED_PLANTS_DIR};

use integrator::{IntegrationStats, Tolerances};
use model::Coefficients;
use serde::{Deserialize, Serialize};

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
    /// form; an actuator lag does not change it).
    pub fn steady_state(&self, u: Inputs, d_mm: f64) -> Result<Outputs, PlantError> {
        validate(u, d_mm)?;
        let c = Coefficients::new(&self.constants, u, d_mm);
        Ok(model::outputs_of(c.equilibrium()))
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
/// zero-order hold does; without an actuator lag they are also what the jet receives.
#[derive(Debug, Clone)]
pub struct Plant {
    model: PlantModel,
    tolerances: Tolerances,
    state_k: [f64; 2],
    /// The inputs the actuators deliver now (equal to the last command without a lag).
    delivered: Inputs,
    last_stats: IntegrationStats,
}

impl Plant {
    /// A plant of the built-in model resting at the steady state of `u` at distance `d_mm`.
    pub fn at_steady_state(u: Inputs, d_mm: f64) -> Result<Self, PlantError> {
        Self::new(&PlantModel::default(), u, d_mm)
    }

    /// A plant of `model` resting at the steady state of `u` at distance `d_mm`.
    pub fn new(model: &PlantModel, u: Inputs, d_mm: f64) -> Result<Self, PlantError> {
        validate(u, d_mm)?;
        let state_k = Coefficients::new(&model.constants, u, d_mm).equilibrium();
        Ok(Self {
            model: *model,
            tolerances: Tolerances::default(),
            state_k,
            delivered: u,
            last_stats: IntegrationStats::default(),
        })
    }

    /// Holds `u` at distance `d_mm` for `duration_s` seconds and returns the outputs at the end.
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
        let lag = self.model.actuator_lag_s;
        if lag == 0.0 {
            let c = Coefficients::new(&self.model.constants, u, d_mm);
            let (x, stats) = integrator::integrate(&c, self.state_k, duration_s, &self.tolerances);
            self.state_k = x;
            self.last_stats = stats;
            self.delivered = u;
            return Ok(self.outputs());
        }
        // First-order lag: delivered(t) = u + (delivered(0) − u) e^(−t/τ). Each sub-step holds
        // the delivered input at its exact mean over the sub-step. The gas temperature follows
        // the input within milliseconds, so the last sub-step is short: the Tg measured at the
        // end of the sample is that of the input delivered then.
        let tail = (duration_s / 10.0).min(LAST_SUBSTEP_S);
        let body = ((SUBSTEPS_PER_LAG * (duration_s - tail) / lag).ceil() as usize).clamp(1, 64);
        let steps = std::iter::repeat_n((duration_s - tail) / body as f64, body)
            .chain(std::iter::once(tail));
        let (mut x, mut stats) = (self.state_k, IntegrationStats::default());
        let mut delivered = self.delivered;
        for h in steps {
            let decay = (-h / lag).exp();
            let mean_factor = lag / h * (1.0 - decay);
            let mean = Inputs {
                power_w: u.power_w + (delivered.power_w - u.power_w) * mean_factor,
                flow_slm: u.flow_slm + (delivered.flow_slm - u.flow_slm) * mean_factor,
            };
            let c = Coefficients::new(&self.model.constants, mean, d_mm);
            let (x_new, s) = integrator::integrate(&c, x, h, &self.tolerances);
            x = x_new;
            stats.accepted += s.accepted;
            stats.rejected += s.rejected;
            delivered = Inputs {
                power_w: u.power_w + (delivered.power_w - u.power_w) * decay,
                flow_slm: u.flow_slm + (delivered.flow_slm - u.flow_slm) * decay,
            };
        }
        self.state_k = x;
        self.last_stats = stats;
        self.delivered = delivered;
        Ok(self.outputs())
    }

    /// The inputs the actuators deliver at the end of the last step (the last command
    /// without an actuator lag).
    pub fn delivered(&self) -> Inputs {
        self.delivered
    }

    /// The true (noise-free) outputs now.
    pub fn outputs(&self) -> Outputs {
        model::outputs_of(self.state_k)
    }

    /// Integrator work of the last [`Plant::advance`].
    pub fn last_integration(&self) -> IntegrationStats {
        self.last_stats
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn u(p: f64, q: f64) -> Inputs {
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
}
