//! The one configuration shared by every controller, the experiment runner and the daemon:
//! horizons, weights in physical units, regularisation and solver caps. Read from TOML; every
//! field has a documented default (`configs/control.toml` spells them out).

use super::ControlError;
use crate::limits::JetLimits;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Which cost the controllers minimise.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectiveKind {
    /// Surface-temperature tracking.
    Tracking,
    /// Terminal thermal-dose error.
    Dose,
}

/// Horizons, samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Horizons {
    /// Past horizon T_ini (5 in the paper).
    pub t_ini: usize,
    /// Prediction horizon N for tracking (10 in the paper).
    pub n: usize,
    /// Prediction horizon N for the dose objective (5 in the paper).
    pub n_dose: usize,
}

impl Default for Horizons {
    fn default() -> Self {
        Self {
            t_ini: 5,
            n: 10,
            n_dose: 5,
        }
    }
}

/// Cost weights, in physical units.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Weights {
    /// Ts tracking error weight Q, 1/°C².
    pub q_ts: f64,
    /// Terminal Ts weight P on the last predicted output, 1/°C².
    pub p_ts: f64,
    /// Input-increment weight R on power, 1/W².
    pub r_power: f64,
    /// Input-increment weight R on flow, 1/slm².
    pub r_flow: f64,
    /// Terminal dose error weight, 1/min² (CEM43 minutes).
    pub dose: f64,
    /// Quadratic penalty on output-bound slacks, 1/°C².
    pub slack_quadratic: f64,
    /// Linear (exact) penalty on output-bound slacks, 1/°C.
    pub slack_linear: f64,
    /// Margin below the Ts upper bound (42.5 °C) that the controllers plan to, °C: the
    /// predictions are not exact and the bound is soft, so a margin keeps the true Ts below it.
    pub ts_backoff_c: f64,
    /// Margin below the Tg upper bound (80 °C) that the controllers plan to, °C. Tg is
    /// bounded, not tracked, and least well predicted where the plan lowers the flow ahead of
    /// a downward reference step: with 0.5 °C the true Tg reached 81–82 °C there
    /// (`docs/results.md`, "Tg at reference steps"), with 2 °C it stays below 80 °C.
    pub tg_backoff_c: f64,
}

impl Default for Weights {
    fn default() -> Self {
        Self {
            q_ts: 10.0,
            p_ts: 10.0,
            r_power: 0.05,
            r_flow: 0.05,
            dose: 1.0e4,
            slack_quadratic: 1.0e4,
            slack_linear: 1.0e3,
            ts_backoff_c: 0.5,
            tg_backoff_c: 2.0,
        }
    }
}

/// Regularisation of the neural controllers (NPV-DeePC and Neural DeePC).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NeuralSettings {
    /// λ_g on ‖g̃‖², the correction of the least-squares prediction, 1/°C².
    pub lambda_g: f64,
    /// λ_s on ‖M g̃‖², the slack of the kernel constraint, 1/°C².
    pub lambda_s: f64,
    /// Online adaptation of the output layer (`[neural.adaptation]`).
    pub adaptation: AdaptationSettings,
}

impl Default for NeuralSettings {
    fn default() -> Self {
        Self {
            lambda_g: 1.0e3,
            lambda_s: 1.0e3,
            adaptation: AdaptationSettings::default(),
        }
    }
}

/// Online adaptation of the network's output layer `θ` by recursive least squares on what
/// the loop measures, guarded by the trained `θ`'s errors (`crate::control::adapt`). Off by
/// default: it is for a model of another day's jet, and measured there (docs/real-jet.md,
/// "Another day's model, adapted online").
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdaptationSettings {
    /// Whether the output layer adapts.
    pub enabled: bool,
    /// The forgetting factor per sample, (0, 1]: a pair's weight halves after
    /// ln 2 / (1 − λ) samples (69 at 0.99); the guard's error means forget at the same rate.
    pub forgetting: f64,
    /// How many pairs the trained `θ` is worth as the estimate's prior (> 0): the larger, the
    /// slower the adapted `θ` leaves it.
    pub prior_samples: f64,
}

impl Default for AdaptationSettings {
    fn default() -> Self {
        Self {
            enabled: false,
            forgetting: 0.99,
            prior_samples: 100.0,
        }
    }
}

/// DeePC with projection regularisation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DeepcSettings {
    /// Samples L of recorded data behind the Hankel matrices (300 in the paper).
    pub samples: usize,
    /// λ_g on ‖(I − Π) g‖².
    pub lambda_g: f64,
    /// λ_σ on the slack of y_ini, 1/°C².
    pub lambda_sigma: f64,
}

impl Default for DeepcSettings {
    fn default() -> Self {
        Self {
            samples: 300,
            lambda_g: 10.0,
            lambda_sigma: 1.0e4,
        }
    }
}

/// Caps and tolerances of the sequential quadratic programme.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SqpSettings {
    /// Iteration cap. 15: the steps that reach it (on slow jets, where the line search
    /// shortens most steps) track as well stopped at 15 as at 20 on every jet measured, and
    /// the cap sets the step time's tail (docs/real-jet.md, "The iteration cap").
    pub max_iterations: u32,
    /// Time cap of one control step, ms.
    pub max_time_ms: f64,
    /// Converged when the iterate is stationary: the full step of the QP at the iterate, max
    /// |Δu| in W or slm, is below this. A Gauss–Newton QP's step vanishes exactly at a KKT
    /// point of the nonlinear problem, so this is its first-order residual in the units of the
    /// inputs, whatever fraction of the step the line search then takes (a short accepted step
    /// or a small fall of the cost is no test: where the line search halves or Gauss–Newton
    /// contracts slowly, both are small far from the solution). The plant's steady-state gains
    /// are about 4 °C/W and −3 °C/slm, so 10⁻³ moves Ts by a few 10⁻³ °C, 50 times less than
    /// the measurement noise (σ = 0.2 °C). The test costs the QP at the final iterate
    /// (`docs/results.md`, "Convergence test").
    pub tol_step: f64,
    /// When the full step raises the true cost, solve the QP once more with the prediction's
    /// curvature over that step added (a second-order correction) before shortening it. Off,
    /// the iterations approach an active soft output bound at half the distance each; on, the
    /// iteration tail at reference steps shrinks but the closed loop of some models moves
    /// (`docs/results.md`, "Step time"), so it is off by default.
    pub second_order_correction: bool,
    /// Where two successive full steps point the same way and shrink by θ, try the point the
    /// iterates converge to, `θ/(1 − θ)` steps ahead (Aitken's extrapolation), and keep it if
    /// it lowers the true cost. Gauss–Newton contracts only linearly at reference steps.
    pub extrapolate: bool,
    /// The real-time iteration (acados's `SQP_RTI`): one QP per sample from the shifted
    /// previous plan, its step taken in full without the line search, so that the iterate
    /// improves across samples rather than within one. A step costs one linearisation and one
    /// QP; what it costs the closed loop against the converged SQP is in `docs/results.md`,
    /// "Step time". Its steps report `max_iterations` (the cap of one QP). A step that does not
    /// continue the last one (the first after a start, a gap or a reset), which has no plan
    /// to improve, runs the converged SQP.
    pub real_time_iteration: bool,
}

impl Default for SqpSettings {
    fn default() -> Self {
        Self {
            max_iterations: 15,
            max_time_ms: 100.0,
            tol_step: 1e-3,
            second_order_correction: false,
            extrapolate: true,
            real_time_iteration: false,
        }
    }
}

/// Offset-free prediction for the neural controllers (NPV-DeePC and Neural DeePC; DeePC only
/// if asked, MPC's Kalman filter has its own): a constant output disturbance `b` is added to
/// every predicted output. At the first step after a start or a gap it is the model's error at
/// the steady state of the held input (the window was filled under it); then it follows the
/// one-step prediction error, `b ← b + g · (y_measured − ŷ − b)`, where `ŷ` is the
/// predictor's output for the newest sample from the previous step. It removes the steady bias
/// of the network where the loop settles, which is what made one trained network track well
/// and another of the same recipe badly, and what a jet other than the simulator shifts most
/// (docs/results.md, "Robustness"). Because the corrected model is accurate on average, the
/// controller then plans right to its Ts bound, and the error it makes after a change is what
/// the `error_backoff` covers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DisturbanceSettings {
    /// Filter gain of the estimate per sample, 0 … 1 (0: off, 1: the last error).
    pub gain: f64,
    /// Extra back-off below the Ts bound per °C of the recent RMS one-step error that the
    /// estimate does not explain (°C/°C): right after a change the model is least accurate,
    /// and a controller that plans to its bound (the dose experiment) needs the margin most.
    pub error_backoff: f64,
    /// Whether DeePC gets the estimate too. Off by default: the paper's DeePC has none, and
    /// the neural controllers' estimate is a part of this project's NPV-DeePC, not of the
    /// baseline (docs/results.md compares both).
    pub deepc: bool,
    /// How much of each new measurement enters the past window the predictor reads, in
    /// (0, 1] (dimensionless; 1, the default: the measurements as they are). Below 1 the
    /// window holds `ŷ + b + α (y − ŷ − b)` for each sample since the last start or gap, with
    /// `ŷ` the one-step prediction of that sample and `b` the estimate before it: an observer
    /// of the predictor's own output that filters the measurement noise a network fed with
    /// raw outputs amplifies (docs/real-jet.md, "Measurement noise and the past window"). The
    /// disturbance estimate still reads the raw measurement. Without the estimate (`gain` 0,
    /// DeePC unless `deepc`, MPC with its own Kalman filter) the window is the measurements.
    pub measurement_weight: f64,
}

impl Default for DisturbanceSettings {
    fn default() -> Self {
        Self {
            gain: 0.075,
            error_backoff: 2.0,
            deepc: false,
            measurement_weight: 1.0,
        }
    }
}

/// Everything the controllers are configured with.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControlConfig {
    /// Horizons.
    pub horizons: Horizons,
    /// Cost weights.
    pub weights: Weights,
    /// Neural controllers.
    pub neural: NeuralSettings,
    /// DeePC.
    pub deepc: DeepcSettings,
    /// The SQP.
    pub sqp: SqpSettings,
    /// Offset-free prediction.
    pub disturbance: DisturbanceSettings,
    /// The limits of the jet controlled: its hard input bounds and the soft output bounds
    /// planned with. Not read from the control file: they are the jet's (its jet file,
    /// `crate::jet`), set by whoever builds the controller; Table I by default.
    #[serde(skip)]
    pub limits: JetLimits,
}

impl ControlConfig {
    /// Reads a TOML file; missing fields take their defaults, unknown fields are errors.
    pub fn load(path: &Path) -> Result<Self, ControlError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| ControlError::BadConfig(format!("{}: {e}", path.display())))?;
        Self::from_toml(&text, &path.display().to_string())
    }

    /// Reads the TOML text of a configuration file; `origin` names it in errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, ControlError> {
        let config: Self =
            toml::from_str(text).map_err(|e| ControlError::BadConfig(format!("{origin}: {e}")))?;
        config.validate()?;
        Ok(config)
    }

    /// The prediction horizon for an objective.
    pub fn horizon(&self, kind: ObjectiveKind) -> usize {
        match kind {
            ObjectiveKind::Tracking => self.horizons.n,
            ObjectiveKind::Dose => self.horizons.n_dose,
        }
    }

    /// Checks horizons are positive and weights finite and non-negative.
    pub fn validate(&self) -> Result<(), ControlError> {
        self.limits
            .validate()
            .map_err(|e| ControlError::BadConfig(format!("jet limits: {e}")))?;
        let h = &self.horizons;
        if h.t_ini == 0 || h.n == 0 || h.n_dose == 0 {
            return Err(ControlError::BadConfig("horizons must be >= 1".into()));
        }
        let w = &self.weights;
        let nonneg = [
            ("weights.q_ts", w.q_ts),
            ("weights.p_ts", w.p_ts),
            ("weights.r_power", w.r_power),
            ("weights.r_flow", w.r_flow),
            ("weights.dose", w.dose),
            ("weights.slack_quadratic", w.slack_quadratic),
            ("weights.slack_linear", w.slack_linear),
            ("weights.ts_backoff_c", w.ts_backoff_c),
            ("weights.tg_backoff_c", w.tg_backoff_c),
            ("neural.lambda_g", self.neural.lambda_g),
            ("neural.lambda_s", self.neural.lambda_s),
            ("deepc.lambda_g", self.deepc.lambda_g),
            ("deepc.lambda_sigma", self.deepc.lambda_sigma),
            ("sqp.max_time_ms", self.sqp.max_time_ms),
            ("sqp.tol_step", self.sqp.tol_step),
            ("disturbance.error_backoff", self.disturbance.error_backoff),
        ];
        for (name, x) in nonneg {
            if !(x.is_finite() && x >= 0.0) {
                return Err(ControlError::BadConfig(format!(
                    "{name} must be finite and >= 0, got {x}"
                )));
            }
        }
        if w.r_power <= 0.0 || w.r_flow <= 0.0 {
            return Err(ControlError::BadConfig(
                "weights.r_power and weights.r_flow must be > 0 (they keep the QP strictly convex)"
                    .into(),
            ));
        }
        let g = self.disturbance.gain;
        if !(0.0..=1.0).contains(&g) {
            return Err(ControlError::BadConfig(format!(
                "disturbance.gain must be in [0, 1], got {g}"
            )));
        }
        let alpha = self.disturbance.measurement_weight;
        if !(alpha > 0.0 && alpha <= 1.0) {
            return Err(ControlError::BadConfig(format!(
                "disturbance.measurement_weight must be in (0, 1], got {alpha}"
            )));
        }
        let a = &self.neural.adaptation;
        if !(a.forgetting > 0.0 && a.forgetting <= 1.0) {
            return Err(ControlError::BadConfig(format!(
                "neural.adaptation.forgetting must be in (0, 1], got {}",
                a.forgetting
            )));
        }
        if !(a.prior_samples.is_finite() && a.prior_samples > 0.0) {
            return Err(ControlError::BadConfig(format!(
                "neural.adaptation.prior_samples must be finite and > 0, got {}",
                a.prior_samples
            )));
        }
        if self.sqp.max_iterations == 0 {
            return Err(ControlError::BadConfig(
                "sqp.max_iterations must be >= 1".into(),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_file_equals_the_defaults() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/control.toml");
        assert_eq!(
            ControlConfig::load(&path).unwrap(),
            ControlConfig::default()
        );
    }

    #[test]
    fn the_slow_jet_file_changes_only_the_past_window_and_the_horizon() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/control-slow-jet.toml");
        let slow = ControlConfig::load(&path).unwrap();
        assert_eq!((slow.horizons.t_ini, slow.horizons.n), (10, 20));
        assert_eq!(
            ControlConfig {
                horizons: Horizons::default(),
                ..slow
            },
            ControlConfig::default()
        );
    }

    #[test]
    fn the_lab_jet_file_changes_only_the_move_weights_the_window_filter_and_the_cap() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/control-lab-jet.toml");
        let lab = ControlConfig::load(&path).unwrap();
        assert_eq!((lab.weights.r_power, lab.weights.r_flow), (2.0, 2.0));
        assert_eq!(lab.disturbance.measurement_weight, 0.5);
        assert_eq!(lab.sqp.max_iterations, 10);
        let defaults = ControlConfig::default();
        assert_eq!(
            ControlConfig {
                weights: defaults.weights.clone(),
                disturbance: defaults.disturbance.clone(),
                sqp: defaults.sqp.clone(),
                ..lab.clone()
            },
            defaults
        );
        assert_eq!(
            SqpSettings {
                max_iterations: 15,
                ..lab.sqp
            },
            defaults.sqp
        );
        assert_eq!(
            DisturbanceSettings {
                measurement_weight: 1.0,
                ..lab.disturbance
            },
            defaults.disturbance
        );
    }

    #[test]
    fn bad_files_are_refused_with_the_field_named() {
        let dir = std::env::temp_dir().join(format!("appj-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let cases = [
            ("[weights]\nq_ts = -1.0\n", "weights.q_ts"),
            ("[weights]\nbogus = 1.0\n", "bogus"),
            ("[horizons]\nn = 0\n", "horizons"),
            (
                "[disturbance]\nmeasurement_weight = 0.0\n",
                "disturbance.measurement_weight",
            ),
            (
                "[disturbance]\nmeasurement_weight = 1.5\n",
                "disturbance.measurement_weight",
            ),
            ("not toml at all [", "control"),
        ];
        for (i, (text, want)) in cases.iter().enumerate() {
            let path = dir.join(format!("c{i}.toml"));
            std::fs::write(&path, text).unwrap();
            let err = ControlConfig::load(&path).unwrap_err().to_string();
            assert!(err.contains(want), "{text:?}: {err}");
        }
        assert!(ControlConfig::load(&dir.join("missing.toml")).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
