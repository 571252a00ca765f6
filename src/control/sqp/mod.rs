//! The control step shared by every controller: a Gauss–Newton sequential quadratic programme
//! over a [`Predictor`], with a line search on the true cost, warm start from the shifted
//! previous plan, iteration and time caps, and the fallback rules.
//!
//! For a linear predictor and the tracking cost one QP is the exact solution and the loop stops
//! after it; the neural predictors and the (nonlinear) dose cost iterate.

mod step;

use self::step::{true_cost, CostModel};
use super::config::{ControlConfig, ObjectiveKind};
use super::qp::{CostWeights, PlanBounds, PredictiveQp};
use super::{
    ControlError, Controller, Objective, PastWindow, StepOutcome, StepRequest, StepStatus, NU,
};
use crate::limits::{InputBounds, Interval};
use crate::plant::{Inputs, SAMPLE_TIME_S};
use crate::signals::{OutputSet, OutputSignal};
use nalgebra::DMatrix;
use std::time::{Duration, Instant};

/// A multi-step output predictor: `y = f(u) + E w` over the horizon, in physical units.
pub trait Predictor: Send {
    /// The outputs it predicts, in the order of every stacked output vector (Ts first): the
    /// ones its model or data has, `n_y` of them.
    fn outputs(&self) -> &OutputSet;
    /// The past horizon it needs.
    fn t_ini(&self) -> usize;
    /// The prediction horizon N.
    fn horizon(&self) -> usize;
    /// Fixes the per-step context (the past window and the distance over the coming interval,
    /// mm) before [`Predictor::predict`] is called.
    fn set_context(&mut self, past: &PastWindow, distance_mm: f64) -> Result<(), ControlError>;
    /// Writes `f(u)` (`n_y·N` outputs, °C) for future inputs `u` (`n_u·N`, W and slm) and, if
    /// asked, the Jacobian `∂f/∂u` (`n_y·N × n_u·N`, °C per W or slm).
    fn predict(&mut self, u: &[f64], y: &mut [f64], jacobian: Option<&mut DMatrix<f64>>);
    /// Whether `f` is affine in `u` (one QP then solves a tracking step exactly).
    fn is_linear(&self) -> bool;
    /// The cost `wᵀ C w` of the extra variables (n_w × n_w).
    fn extra_cost(&self) -> DMatrix<f64>;
    /// How the extra variables enter the prediction, `E` (`n_y·N × n_w`).
    fn extra_map(&self) -> DMatrix<f64>;
    /// Whether the prediction already corrects its own steady offset (MPC's offset-free
    /// Kalman filter); the SQP then adds no output-disturbance estimate of its own.
    fn is_offset_free(&self) -> bool {
        false
    }
    /// Forgets online state (a state estimate) before a new run.
    fn reset(&mut self) {}
}

/// A [`Controller`] made of a predictor and the SQP.
pub struct SqpController<P: Predictor> {
    name: &'static str,
    predictor: P,
    config: ControlConfig,
    kind: ObjectiveKind,
    qp: PredictiveQp,
    /// The cost weights, the predictor's `C` and `E` and the disturbance estimate: what the
    /// true cost of a candidate reads besides the predictor.
    model: CostModel,
    /// The last plan, for the warm start and the fallback.
    plan: Option<Vec<f64>>,
    /// The predictor's output (without the bias and the extra variables) for the sample the
    /// next measurement will be, from the last step, °C (`n_y`; valid if `has_expected`).
    expected: Vec<f64>,
    has_expected: bool,
    /// Exponentially weighted mean square of the Ts one-step error the disturbance estimate did
    /// not explain, °C², for the error back-off.
    innovation_ms: f64,
    /// The filtered outputs of the newest samples since a start or a gap, oldest first (`n_y`
    /// each, at most `T_ini` samples; `[disturbance] measurement_weight`), °C.
    smoothed: Vec<f64>,
    /// The past window the predictor reads when the measurements are filtered: the request's
    /// with the newest outputs replaced by `smoothed`.
    window: PastWindow,
    fallbacks: u64,
    // Work buffers, allocated once.
    u: Vec<f64>,
    w: Vec<f64>,
    f: Vec<f64>,
    jac: DMatrix<f64>,
    y_trial: Vec<f64>,
    /// The linearisation of a second-order correction (`n_y·N`), °C.
    f_soc: Vec<f64>,
    u_trial: Vec<f64>,
    w_trial: Vec<f64>,
    /// The dose's linearisation `CEM(N) ≈ a + bᵀ Ts` at the iterate: `b` (N) and `a`, min.
    sensitivity: Vec<f64>,
    dose_constant: f64,
    /// The last accepted step of the inputs and of the extra variables, and the full step
    /// before it, for the extrapolation.
    du: Vec<f64>,
    dw: Vec<f64>,
    du_previous: Vec<f64>,
    y_jump: Vec<f64>,
    /// The last QP's solution, copied out of the QP (which the next solve overwrites).
    qp_u: Vec<f64>,
    qp_y: Vec<f64>,
    qp_w: Vec<f64>,
    /// The plan made safe to apply.
    planned: Vec<f64>,
    /// The outputs predicted for the last plan (`n_y·N`, °C), unless the last step fell back.
    predicted: Vec<f64>,
    has_prediction: bool,
    /// The full QP step, max |Δu| in W or slm, at the last iterate the SQP tested: the KKT
    /// residual of the nonlinear problem in the units of the inputs (NaN where the step solved
    /// one QP or fell back).
    kkt_residual: f64,
}

impl<P: Predictor> std::fmt::Debug for SqpController<P> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SqpController")
            .field("name", &self.name)
            .field("kind", &self.kind)
            .field("fallbacks", &self.fallbacks)
            .finish_non_exhaustive()
    }
}

/// The dose increment the controllers plan with, CEM43 min per sample: the plant's
/// `0.5^(43 − Ts) δt` without the cut to zero below 35 °C. The cut would make the dose's
/// gradient vanish whenever the predicted Ts is below 35 °C (the dose experiment starts at about
/// 32 °C), so the controller would never start heating; without it the planned dose is
/// overestimated by at most 0.5⁸ δt ≈ 3·10⁻⁵ min per sample below 35 °C, which is negligible
/// against the 0.25 min target.
pub fn planned_dose_increment_min(ts_c: f64) -> f64 {
    0.5f64.powf(43.0 - ts_c) * SAMPLE_TIME_S / 60.0
}

impl<P: Predictor> SqpController<P> {
    /// A controller named `name` on `predictor`, for the objective `kind` of `config`.
    pub fn new(
        name: &'static str,
        predictor: P,
        config: &ControlConfig,
        kind: ObjectiveKind,
    ) -> Result<Self, ControlError> {
        config.validate()?;
        let n = config.horizon(kind);
        if predictor.horizon() != n || predictor.t_ini() != config.horizons.t_ini {
            return Err(ControlError::Setup(format!(
                "{name}: predictor horizons (T_ini {}, N {}) differ from the configuration's \
                 (T_ini {}, N {n})",
                predictor.t_ini(),
                predictor.horizon(),
                config.horizons.t_ini
            )));
        }
        let w = &config.weights;
        let mut ts = vec![w.q_ts; n];
        ts[n - 1] = w.p_ts;
        let ny = predictor.outputs().len();
        let weights = CostWeights {
            ts,
            r: [w.r_power, w.r_flow],
            dose: w.dose,
            slack_quadratic: w.slack_quadratic,
            slack_linear: w.slack_linear,
            bounds: plan_bounds(config, predictor.outputs()),
        };
        let (extra_cost, extra_map) = (predictor.extra_cost(), predictor.extra_map());
        let qp = PredictiveQp::new(
            n,
            weights.clone(),
            extra_cost.clone(),
            extra_map.clone(),
            kind == ObjectiveKind::Dose,
        )?;
        let n_w = qp.extra_cost().nrows();
        Ok(Self {
            name,
            predictor,
            config: config.clone(),
            kind,
            qp,
            model: CostModel {
                weights,
                extra_cost,
                extra_map,
                bias: vec![0.0; ny],
            },
            plan: None,
            innovation_ms: 0.0,
            smoothed: Vec::with_capacity(ny * config.horizons.t_ini),
            window: PastWindow::with_capacity(config.horizons.t_ini, ny),
            expected: vec![0.0; ny],
            has_expected: false,
            fallbacks: 0,
            u: vec![0.0; NU * n],
            w: vec![0.0; n_w],
            f: vec![0.0; ny * n],
            jac: DMatrix::zeros(ny * n, NU * n),
            y_trial: vec![0.0; ny * n],
            f_soc: vec![0.0; ny * n],
            u_trial: vec![0.0; NU * n],
            w_trial: vec![0.0; n_w],
            sensitivity: vec![0.0; n],
            dose_constant: 0.0,
            du: vec![0.0; NU * n],
            dw: vec![0.0; n_w],
            du_previous: vec![0.0; NU * n],
            y_jump: vec![0.0; ny * n],
            qp_u: vec![0.0; NU * n],
            qp_y: vec![0.0; ny * n],
            qp_w: vec![0.0; n_w],
            planned: vec![0.0; NU * n],
            predicted: vec![0.0; ny * n],
            has_prediction: false,
            kkt_residual: f64::NAN,
        })
    }

    /// The predictor.
    pub fn predictor(&self) -> &P {
        &self.predictor
    }

    /// The true cost of `(u, w)` for `request`, with the outputs from the predictor (whose
    /// context must already be set). Public so that tests can check optimality conditions.
    pub fn cost_of(&mut self, request: &StepRequest, u: &[f64], w: &[f64]) -> f64 {
        let mut y = vec![0.0; self.f.len()];
        self.predictor.predict(u, &mut y, None);
        let e = self.qp.extra_map().clone();
        let ny = self.model.bias.len();
        for r in 0..y.len() {
            y[r] += self.model.bias[r % ny];
            for c in 0..w.len() {
                y[r] += e[(r, c)] * w[c];
            }
        }
        let last = [request.last_input.power_w, request.last_input.flow_slm];
        true_cost(
            self.qp.weights(),
            &request.objective,
            last,
            u,
            &y,
            w,
            self.qp.extra_cost(),
        )
    }

    /// The extra variables of the last solution.
    pub fn extra(&self) -> &[f64] {
        &self.w
    }

    /// The stationarity the last step reported: the full QP step, max |Δu| in W or slm, at the
    /// last iterate its SQP tested, which vanishes exactly at a KKT point of the nonlinear
    /// problem (a converged step has it below `sqp.tol_step`, or below the QP's accuracy where
    /// the line search found no descent). NaN after a step of one QP (a linear predictor's or
    /// the real-time iteration's) or a fallback.
    pub fn kkt_residual(&self) -> f64 {
        self.kkt_residual
    }

    /// The full input plan of the last solution (`n_u·N`).
    pub fn plan(&self) -> Option<&[f64]> {
        self.plan.as_deref()
    }

    /// The outputs predicted for the last plan over the horizon, one vector of the predictor's
    /// outputs per sample (empty after a fallback, which predicts nothing). Allocates: for
    /// diagnostics and tests, not for the control loop.
    pub fn predicted_outputs(&self) -> Vec<Vec<f64>> {
        if !self.has_prediction {
            return Vec::new();
        }
        self.predicted
            .chunks(self.model.bias.len())
            .map(<[f64]>::to_vec)
            .collect()
    }

    fn check_objective(&self, objective: &Objective) -> Result<(), ControlError> {
        let n = self.qp.horizon();
        match (objective, self.kind) {
            (Objective::Tracking { ts_ref_c }, ObjectiveKind::Tracking) => {
                if ts_ref_c.len() != n || ts_ref_c.iter().any(|r| !r.is_finite()) {
                    return Err(ControlError::BadObjective(format!(
                        "need {n} finite Ts references, got {}",
                        ts_ref_c.len()
                    )));
                }
            }
            (
                Objective::Dose {
                    delivered_cem_min,
                    target_cem_min,
                },
                ObjectiveKind::Dose,
            ) => {
                if !(delivered_cem_min.is_finite() && target_cem_min.is_finite()) {
                    return Err(ControlError::BadObjective("non-finite dose".into()));
                }
            }
            _ => {
                return Err(ControlError::BadObjective(format!(
                    "{} was built for the {:?} objective",
                    self.name, self.kind
                )))
            }
        }
        Ok(())
    }

    /// The fallback input: the shifted previous plan, else minimum power at the last flow.
    fn fallback(&mut self, request: &StepRequest, started: Instant) -> StepOutcome {
        self.fallbacks += 1;
        self.has_prediction = false;
        self.kkt_residual = f64::NAN;
        let n = self.qp.horizon();
        match self.plan.as_mut() {
            Some(plan) => {
                plan.rotate_left(NU);
                let last = plan.len() - NU;
                plan.copy_within(last - NU..last, last);
                self.planned.copy_from_slice(plan);
            }
            None => {
                for i in 0..n {
                    self.planned[NU * i] = self.config.limits.inputs.power_w.min;
                    self.planned[NU * i + 1] = request.last_input.flow_slm;
                }
            }
        }
        clamp_plan_in_place(&self.config.limits.inputs, &mut self.planned);
        self.keep_plan();
        let input = self.config.limits.inputs.clamp(Inputs {
            power_w: self.planned[0],
            flow_slm: self.planned[1],
        });
        StepOutcome {
            input,
            status: StepStatus::Fallback,
            iterations: 0,
            solve_time: started.elapsed(),
            fallbacks: self.fallbacks,
        }
    }

    /// Keeps `planned` as the plan of the next warm start (allocating only the first time).
    fn keep_plan(&mut self) {
        match self.plan.as_mut() {
            Some(plan) => plan.copy_from_slice(&self.planned),
            None => self.plan = Some(self.planned.clone()),
        }
    }
}

/// The bounds the QP of a predictor of `outputs` plans with: the jet's input bounds, and each
/// predicted output's bound from the jet's limits, Ts's and Tg's upper bounds less their
/// back-offs. An output without a bound of the jet's (the emission intensity) gets an interval
/// wide enough never to bind (±10⁶), which keeps every row of the QP finite.
fn plan_bounds(config: &ControlConfig, outputs: &OutputSet) -> PlanBounds {
    let w = &config.weights;
    let outputs = outputs
        .signals()
        .iter()
        .map(|&signal| {
            let mut bound = config.limits.output(signal).unwrap_or(Interval {
                min: -1e6,
                max: 1e6,
            });
            bound.max -= match signal {
                OutputSignal::Ts => w.ts_backoff_c,
                OutputSignal::Tg => w.tg_backoff_c,
                OutputSignal::Intensity => 0.0,
            };
            bound
        })
        .collect();
    PlanBounds {
        inputs: config.limits.inputs,
        outputs,
    }
}

/// Makes the plan `u` safe to apply, in place: non-finite entries become the lowest input,
/// then all are clamped into `bounds`.
fn clamp_plan_in_place(bounds: &InputBounds, u: &mut [f64]) {
    let lowest = Inputs {
        power_w: bounds.power_w.min,
        flow_slm: bounds.flow_slm.min,
    };
    for c in u.chunks_mut(NU) {
        let wanted = Inputs {
            power_w: c[0],
            flow_slm: c[1],
        };
        let safe = bounds.sanitize(wanted, lowest);
        c[0] = safe.power_w;
        c[1] = safe.flow_slm;
    }
}

impl<P: Predictor> Controller for SqpController<P> {
    fn name(&self) -> &'static str {
        self.name
    }

    fn outputs(&self) -> &OutputSet {
        self.predictor.outputs()
    }

    fn t_ini(&self) -> usize {
        self.config.horizons.t_ini
    }

    fn horizon(&self) -> usize {
        self.qp.horizon()
    }

    fn reset(&mut self) {
        self.plan = None;
        self.model.bias.fill(0.0);
        self.innovation_ms = 0.0;
        self.smoothed.clear();
        self.has_expected = false;
        self.predictor.reset();
    }

    fn step(&mut self, request: &StepRequest) -> Result<StepOutcome, ControlError> {
        let started = Instant::now();
        self.check_request(request)?;
        if self.smooth_window(request) {
            self.predictor
                .set_context(&self.window, request.distance_mm)?;
        } else {
            self.predictor
                .set_context(&request.past, request.distance_mm)?;
        }
        self.estimate_disturbance(request);
        let deadline = started + Duration::from_secs_f64(self.config.sqp.max_time_ms / 1000.0);
        let u_last = [request.last_input.power_w, request.last_input.flow_slm];
        self.warm_start(u_last);
        match self.iterate(request, u_last, deadline) {
            Ok((status, progress)) => Ok(self.finish(request, started, status, &progress)),
            Err(reason) => {
                tracing::warn!(controller = self.name, %reason, "QP failed: fallback");
                Ok(self.fallback(request, started))
            }
        }
    }
}
