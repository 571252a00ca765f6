//! The control step shared by every controller: a Gauss–Newton sequential quadratic programme
//! over a [`Predictor`], with a line search on the true cost, warm start from the shifted
//! previous plan, iteration and time caps, and the fallback rules.
//!
//! For a linear predictor and the tracking cost one QP is the exact solution and the loop stops
//! after it; the neural predictors and the (nonlinear) dose cost iterate.

use super::config::{ControlConfig, ObjectiveKind};
use super::qp::{CostWeights, PredictiveQp, QpData, QpError, QpObjective};
use super::{
    ControlError, Controller, Objective, PastWindow, StepOutcome, StepRequest, StepStatus, NU, NY,
};
use crate::limits::{INPUT_BOUNDS, OUTPUT_BOUNDS};
use crate::plant::{Inputs, Outputs, SAMPLE_TIME_S};
use nalgebra::DMatrix;
use std::time::{Duration, Instant};

/// A multi-step output predictor: `y = f(u) + E w` over the horizon, in physical units.
pub trait Predictor: Send {
    /// The past horizon it needs.
    fn t_ini(&self) -> usize;
    /// The prediction horizon N.
    fn horizon(&self) -> usize;
    /// Fixes the per-step context (the past window and the distance over the coming interval,
    /// mm) before [`Predictor::predict`] is called.
    fn set_context(&mut self, past: &PastWindow, distance_mm: f64) -> Result<(), ControlError>;
    /// Writes `f(u)` (2N outputs, °C) for future inputs `u` (2N, W and slm) and, if asked,
    /// the Jacobian `∂f/∂u` (2N × 2N, °C per W or slm).
    fn predict(&mut self, u: &[f64], y: &mut [f64], jacobian: Option<&mut DMatrix<f64>>);
    /// Whether `f` is affine in `u` (one QP then solves a tracking step exactly).
    fn is_linear(&self) -> bool;
    /// The cost `wᵀ C w` of the extra variables (n_w × n_w).
    fn extra_cost(&self) -> DMatrix<f64>;
    /// How the extra variables enter the prediction, `E` (2N × n_w).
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
    /// Copies of the QP's cost weights and of the predictor's `C` and `E`, kept beside the
    /// predictor so that a step can read them while it calls the predictor.
    weights: CostWeights,
    extra_cost: DMatrix<f64>,
    extra_map: DMatrix<f64>,
    /// The last plan, for the warm start and the fallback.
    plan: Option<Vec<f64>>,
    /// The output-disturbance estimate added to every predicted output (Ts, Tg), °C.
    bias: [f64; NY],
    /// The predictor's output (without the bias and the extra variables) for the sample the
    /// next measurement will be, from the last step, °C.
    expected: Option<[f64; NY]>,
    /// Exponentially weighted mean square of the Ts one-step error the disturbance estimate did
    /// not explain, °C², for the error back-off.
    innovation_ms: f64,
    fallbacks: u64,
    // Work buffers, allocated once.
    u: Vec<f64>,
    w: Vec<f64>,
    f: Vec<f64>,
    jac: DMatrix<f64>,
    y_trial: Vec<f64>,
    /// The linearisation of a second-order correction (2N), °C.
    f_soc: Vec<f64>,
    u_trial: Vec<f64>,
    w_trial: Vec<f64>,
    sensitivity: Vec<f64>,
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
    /// The outputs predicted for the last plan (2N, °C), unless the last step fell back.
    predicted: Vec<f64>,
    has_prediction: bool,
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

/// How one candidate `(u, w)` scores on the controller's (nonlinear) cost.
fn true_cost(
    weights: &CostWeights,
    objective: &Objective,
    u_last: [f64; NU],
    u: &[f64],
    y: &[f64],
    w: &[f64],
    c: &DMatrix<f64>,
) -> f64 {
    let n = weights.ts.len();
    let mut cost = 0.0;
    match objective {
        Objective::Tracking { ts_ref_c } => {
            for i in 0..n {
                cost += weights.ts[i] * (y[NY * i] - ts_ref_c[i]).powi(2);
            }
        }
        Objective::Dose {
            delivered_cem_min,
            target_cem_min,
        } => {
            let final_dose = delivered_cem_min
                + (0..n)
                    .map(|i| planned_dose_increment_min(y[NY * i]))
                    .sum::<f64>();
            cost += weights.dose * (target_cem_min - final_dose).powi(2);
        }
    }
    for i in 0..n {
        for ch in 0..NU {
            let prev = if i == 0 {
                u_last[ch]
            } else {
                u[NU * (i - 1) + ch]
            };
            cost += weights.r[ch] * (u[NU * i + ch] - prev).powi(2);
        }
    }
    for i in 0..w.len() {
        for j in 0..w.len() {
            cost += w[i] * c[(i, j)] * w[j];
        }
    }
    let ts_bound = crate::limits::Interval {
        min: OUTPUT_BOUNDS.ts_c.min,
        max: weights.ts_max_c,
    };
    for i in 0..n {
        let tg_bound = crate::limits::Interval {
            min: OUTPUT_BOUNDS.tg_c.min,
            max: weights.tg_max_c,
        };
        for (k, b) in [(NY * i, ts_bound), (NY * i + 1, tg_bound)] {
            let s = (y[k] - b.max).max(b.min - y[k]).max(0.0);
            cost += weights.slack_quadratic * s * s + weights.slack_linear * s;
        }
    }
    cost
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
        let weights = CostWeights {
            ts,
            r: [w.r_power, w.r_flow],
            dose: w.dose,
            slack_quadratic: w.slack_quadratic,
            slack_linear: w.slack_linear,
            ts_max_c: OUTPUT_BOUNDS.ts_c.max - w.ts_backoff_c,
            tg_max_c: OUTPUT_BOUNDS.tg_c.max - w.tg_backoff_c,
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
            weights,
            extra_cost,
            extra_map,
            plan: None,
            bias: [0.0; NY],
            innovation_ms: 0.0,
            expected: None,
            fallbacks: 0,
            u: vec![0.0; NU * n],
            w: vec![0.0; n_w],
            f: vec![0.0; NY * n],
            jac: DMatrix::zeros(NY * n, NU * n),
            y_trial: vec![0.0; NY * n],
            f_soc: vec![0.0; NY * n],
            u_trial: vec![0.0; NU * n],
            w_trial: vec![0.0; n_w],
            sensitivity: vec![0.0; n],
            du: vec![0.0; NU * n],
            dw: vec![0.0; n_w],
            du_previous: vec![0.0; NU * n],
            y_jump: vec![0.0; NY * n],
            qp_u: vec![0.0; NU * n],
            qp_y: vec![0.0; NY * n],
            qp_w: vec![0.0; n_w],
            planned: vec![0.0; NU * n],
            predicted: vec![0.0; NY * n],
            has_prediction: false,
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
        for r in 0..y.len() {
            y[r] += self.bias[r % NY];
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

    /// The full input plan of the last solution (2N).
    pub fn plan(&self) -> Option<&[f64]> {
        self.plan.as_deref()
    }

    /// The outputs predicted for the last plan over the horizon (empty after a fallback, which
    /// predicts nothing). Allocates: for diagnostics and tests, not for the control loop.
    pub fn predicted_outputs(&self) -> Vec<Outputs> {
        if !self.has_prediction {
            return Vec::new();
        }
        self.predicted
            .chunks(NY)
            .map(|c| Outputs {
                ts_c: c[0],
                tg_c: c[1],
            })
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
                    self.planned[NU * i] = INPUT_BOUNDS.power_w.min;
                    self.planned[NU * i + 1] = request.last_input.flow_slm;
                }
            }
        }
        clamp_plan_in_place(&mut self.planned);
        self.keep_plan();
        let input = INPUT_BOUNDS.clamp(Inputs {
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

/// The contraction θ of two successive steps along one line (|cosine| ≥ 0.95, so that one
/// mode dominates the error), `θ = Δ_kᵀΔ_{k−1} / ‖Δ_{k−1}‖²`, if |θ| ≤ 0.9. A negative θ is an
/// iteration that overshoots and alternates about the solution (Gauss–Newton at reference
/// steps, θ ≈ −0.7); a positive one creeps towards it. Beyond 0.9 the jump, θ/(1 − θ) steps,
/// rests on a ratio too uncertain to trust.
fn dominant_contraction(step: &[f64], previous: &[f64]) -> Option<f64> {
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    let (cross, prev2, step2) = (
        dot(step, previous),
        dot(previous, previous),
        dot(step, step),
    );
    if prev2 <= 0.0 || step2 <= 0.0 || cross.abs() < 0.95 * (prev2 * step2).sqrt() {
        return None;
    }
    let theta = cross / prev2;
    (theta.abs() <= 0.9).then_some(theta)
}

/// Weight of the newest sample in the mean square of the one-step error (a memory of about
/// ten samples, the length of a transient after a step of the distance or the reference).
const INNOVATION_RATE: f64 = 0.1;

/// Makes the plan `u` safe to apply, in place: non-finite entries become the lowest input,
/// then all are clamped into the bounds.
fn clamp_plan_in_place(u: &mut [f64]) {
    let lowest = Inputs {
        power_w: INPUT_BOUNDS.power_w.min,
        flow_slm: INPUT_BOUNDS.flow_slm.min,
    };
    for c in u.chunks_mut(NU) {
        let wanted = Inputs {
            power_w: c[0],
            flow_slm: c[1],
        };
        let safe = INPUT_BOUNDS.sanitize(wanted, lowest);
        c[0] = safe.power_w;
        c[1] = safe.flow_slm;
    }
}

impl<P: Predictor> Controller for SqpController<P> {
    fn name(&self) -> &'static str {
        self.name
    }

    fn t_ini(&self) -> usize {
        self.config.horizons.t_ini
    }

    fn horizon(&self) -> usize {
        self.qp.horizon()
    }

    fn reset(&mut self) {
        self.plan = None;
        self.bias = [0.0; NY];
        self.innovation_ms = 0.0;
        self.expected = None;
        self.predictor.reset();
    }

    fn step(&mut self, request: &StepRequest) -> Result<StepOutcome, ControlError> {
        let started = Instant::now();
        request.past.validate(self.config.horizons.t_ini)?;
        self.check_objective(&request.objective)?;
        let last = request.last_input;
        if !(last.power_w.is_finite() && last.flow_slm.is_finite()) {
            return Err(ControlError::BadWindow("last input is not finite".into()));
        }
        if !request.distance_mm.is_finite() {
            return Err(ControlError::BadWindow("distance is not finite".into()));
        }
        self.predictor
            .set_context(&request.past, request.distance_mm)?;
        let gain = self.config.disturbance.gain;
        let n = self.qp.horizon();
        if !request.continues {
            // The newest sample does not follow the last step's window: its expectation
            // says nothing about it.
            self.expected = None;
        }
        if gain > 0.0 && !self.predictor.is_offset_free() {
            if let Some(y) = request.past.y.last() {
                let measured = [y.ts_c, y.tg_c];
                match self.expected {
                    Some(expected) => {
                        let innovation = measured[0] - expected[0] - self.bias[0];
                        self.innovation_ms +=
                            INNOVATION_RATE * (innovation * innovation - self.innovation_ms);
                        for i in 0..NY {
                            self.bias[i] += gain * (measured[i] - expected[i] - self.bias[i]);
                        }
                    }
                    // The first step after a start or a reset: the window was filled under a
                    // held input, so the jet is near the steady state of that input, and the
                    // model's error there is the first estimate.
                    None => {
                        for i in 0..n {
                            self.u_trial[NU * i] = last.power_w;
                            self.u_trial[NU * i + 1] = last.flow_slm;
                        }
                        self.predictor.predict(&self.u_trial, &mut self.f, None);
                        for i in 0..NY {
                            self.bias[i] = measured[i] - self.f[i];
                        }
                    }
                }
            }
        }
        self.expected = None;
        let error_backoff = self.config.disturbance.error_backoff;
        if gain > 0.0 && error_backoff > 0.0 {
            let planned = self.config.weights.ts_backoff_c;
            let ts_max =
                OUTPUT_BOUNDS.ts_c.max - planned - error_backoff * self.innovation_ms.sqrt();
            let ts_max = ts_max.max(OUTPUT_BOUNDS.ts_c.min + 1.0);
            self.weights.ts_max_c = ts_max;
            self.qp.set_ts_max(ts_max);
        }
        let sqp = self.config.sqp.clone();
        let deadline = started + Duration::from_secs_f64(sqp.max_time_ms / 1000.0);
        let u_last = [last.power_w, last.flow_slm];

        // Warm start: the previous plan shifted by one sample, or the last input held.
        match &self.plan {
            Some(plan) => {
                self.u[..NU * (n - 1)].copy_from_slice(&plan[NU..]);
                let tail = NU * (n - 1);
                self.u.copy_within(tail - NU..tail, tail);
            }
            None => {
                for i in 0..n {
                    self.u[NU * i..NU * (i + 1)].copy_from_slice(&u_last);
                }
            }
        }
        clamp_plan_in_place(&mut self.u);
        self.w.fill(0.0);

        let weights = &self.weights;
        let c = &self.extra_cost;
        let e = &self.extra_map;
        let single_qp = self.predictor.is_linear() && self.kind == ObjectiveKind::Tracking;
        let mut status = StepStatus::MaxIterations;
        let mut iterations = 0;
        let bias = self.bias;
        let predict_full = |pred: &mut P, u: &[f64], w: &[f64], y: &mut [f64]| {
            pred.predict(u, y, None);
            for r in 0..y.len() {
                y[r] += bias[r % NY];
                for k in 0..w.len() {
                    y[r] += e[(r, k)] * w[k];
                }
            }
        };
        // The true cost of (u, w), its outputs left in `y`.
        let evaluate = |pred: &mut P, u: &[f64], w: &[f64], y: &mut [f64]| {
            predict_full(pred, u, w, y);
            true_cost(weights, &request.objective, u_last, u, y, w, c)
        };
        let mut cost = evaluate(&mut self.predictor, &self.u, &self.w, &mut self.y_trial);
        // The last step not shortened by the line search, for the convergence test.
        let mut previous_step: Option<f64> = None;
        // The largest |θ| an extrapolation of this step was made on (0 before any).
        let mut slowest_jump = 0.0f64;
        let mut extrapolations = 0u32;
        while iterations < sqp.max_iterations {
            iterations += 1;
            self.predictor
                .predict(&self.u, &mut self.f, Some(&mut self.jac));
            for r in 0..self.f.len() {
                self.f[r] += bias[r % NY];
            }
            // The dose, linearised at the current outputs: CEM(N) ≈ a + bᵀ Ts.
            let objective = match &request.objective {
                Objective::Tracking { ts_ref_c } => QpObjective::Tracking(ts_ref_c),
                Objective::Dose {
                    delivered_cem_min,
                    target_cem_min,
                } => {
                    let mut a = *delivered_cem_min;
                    for i in 0..n {
                        let ts = self.y_trial[NY * i];
                        let inc = planned_dose_increment_min(ts);
                        self.sensitivity[i] = inc * std::f64::consts::LN_2;
                        a += inc - self.sensitivity[i] * ts;
                    }
                    QpObjective::Dose {
                        residual_offset: target_cem_min - a,
                        sensitivity: &self.sensitivity,
                    }
                }
            };
            let data = QpData {
                f: &self.f,
                J: &self.jac,
                u0: &self.u,
                w0: &self.w,
                objective,
                u_last,
            };
            let qp_iterations = match self.qp.solve(&data, deadline) {
                Ok(s) => {
                    self.qp_u.copy_from_slice(&s.u);
                    self.qp_y.copy_from_slice(&s.y);
                    self.qp_w.copy_from_slice(&s.w);
                    s.iterations
                }
                Err(reason) if iterations == 1 => {
                    tracing::warn!(controller = self.name, %reason, "QP failed: fallback");
                    return Ok(self.fallback(request, started));
                }
                Err(reason) => {
                    tracing::debug!(controller = self.name, %reason, "QP failed: keeping the iterate");
                    status = match reason {
                        QpError::Deadline { .. } => StepStatus::MaxTime,
                        _ => StepStatus::MaxIterations,
                    };
                    break;
                }
            };
            if single_qp {
                self.u.copy_from_slice(&self.qp_u);
                self.w.copy_from_slice(&self.qp_w);
                status = StepStatus::Converged;
                break;
            }
            // Backtracking line search on the true cost along the QP step.
            let mut alpha = 1.0;
            let mut accepted = None;
            while alpha >= 1.0 / 64.0 {
                for k in 0..self.u.len() {
                    self.u_trial[k] = self.u[k] + alpha * (self.qp_u[k] - self.u[k]);
                }
                for k in 0..self.w.len() {
                    self.w_trial[k] = self.w[k] + alpha * (self.qp_w[k] - self.w[k]);
                }
                let trial = evaluate(
                    &mut self.predictor,
                    &self.u_trial,
                    &self.w_trial,
                    &mut self.y_trial,
                );
                if trial <= cost {
                    accepted = Some(trial);
                    break;
                }
                if alpha == 1.0 && sqp.second_order_correction {
                    // The full step raised the true cost. Where a soft output bound is active
                    // the usual cause is the prediction's curvature over the step, which
                    // carries the true outputs past the bound that the QP's linear ones just
                    // touch; halving the step then only approaches the bound at half the
                    // distance per iteration. A second-order correction (Nocedal & Wright,
                    // §18.3) adds that curvature, the true outputs at the full step minus the
                    // QP's, to the linearisation and solves the QP once more.
                    for r in 0..self.f.len() {
                        self.f_soc[r] = self.f[r] + (self.y_trial[r] - self.qp_y[r]);
                    }
                    let corrected = QpData {
                        f: &self.f_soc,
                        ..data
                    };
                    if let Ok(soc) = self.qp.solve(&corrected, deadline) {
                        self.u_trial.copy_from_slice(&soc.u);
                        self.w_trial.copy_from_slice(&soc.w);
                        let trial = evaluate(
                            &mut self.predictor,
                            &self.u_trial,
                            &self.w_trial,
                            &mut self.y_trial,
                        );
                        if trial <= cost {
                            accepted = Some(trial);
                            break;
                        }
                    }
                }
                alpha *= 0.5;
            }
            tracing::trace!(
                controller = self.name,
                it = iterations,
                qp_iterations,
                alpha,
                cost,
                new_cost = accepted.unwrap_or(f64::NAN),
                "SQP iteration"
            );
            let Some(new_cost) = accepted else {
                // No descent along the QP step: the iterate is stationary to the model's
                // accuracy.
                predict_full(&mut self.predictor, &self.u, &self.w, &mut self.y_trial);
                status = StepStatus::Converged;
                break;
            };
            let step = self
                .u
                .iter()
                .zip(&self.u_trial)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            let decrease = (cost - new_cost) / cost.abs().max(1e-12);
            let full_step = alpha == 1.0;
            for k in 0..self.u.len() {
                self.du[k] = self.u_trial[k] - self.u[k];
            }
            for k in 0..self.w.len() {
                self.dw[k] = self.w_trial[k] - self.w[k];
            }
            self.u.copy_from_slice(&self.u_trial);
            self.w.copy_from_slice(&self.w_trial);
            cost = new_cost;
            // The distance of the new iterate from the solution, estimated from the contraction
            // θ = ‖Δ_k‖/‖Δ_{k−1}‖ of the last two full steps: if the error keeps shrinking by θ
            // per iteration it is at most ‖Δ_k‖ θ/(1 − θ). After the first full step there is no
            // θ yet and the step itself is used (the estimate for θ = ½); a step the line search
            // shortened says nothing about the distance left.
            let remaining = match previous_step {
                _ if !full_step => f64::INFINITY,
                Some(p) if step < p => {
                    // After an extrapolation the first ratios mislead (the jump removed the
                    // slow mode, not the error in it that the next steps show): the
                    // contraction that called for the jump stays a lower bound.
                    let theta = (step / p).max(slowest_jump);
                    step * theta / (1.0 - theta)
                }
                Some(_) => f64::INFINITY,
                // After an extrapolation the error need not shrink like the step did: the
                // next two full steps must measure the contraction again.
                None if slowest_jump > 0.0 => f64::INFINITY,
                None => step,
            };
            // `du_previous` holds that step while this is `Some` (the extrapolation's test).
            let previous_full = previous_step.is_some();
            previous_step = full_step.then_some(step);

            // A small step that no longer lowers the cost is a stall at the QP's accuracy.
            if remaining < sqp.tol_step || (step < sqp.tol_step && decrease < sqp.tol_cost) {
                status = StepStatus::Converged;
                break;
            }
            // Gauss–Newton contracts linearly where the tracking errors are large (at
            // reference steps, by 0.6–0.7 per iteration), nearly along one direction: then the
            // limit of the iterates is about `u + Δ θ/(1 − θ)` (Aitken's extrapolation), tried
            // and kept if it lowers the true cost. The iterates still end on a QP step, so the
            // convergence test and the point it accepts are the method's.
            let mut jumped = false;
            if sqp.extrapolate && full_step && previous_full {
                if let Some(theta) = dominant_contraction(&self.du, &self.du_previous) {
                    let factor = theta / (1.0 - theta);
                    for k in 0..self.u.len() {
                        self.u_trial[k] = self.u[k] + factor * self.du[k];
                    }
                    clamp_plan_in_place(&mut self.u_trial);
                    for k in 0..self.w.len() {
                        self.w_trial[k] = self.w[k] + factor * self.dw[k];
                    }
                    // Its own output buffer: `y_trial` keeps the outputs at the iterate, where
                    // the dose is linearised next.
                    let trial = evaluate(
                        &mut self.predictor,
                        &self.u_trial,
                        &self.w_trial,
                        &mut self.y_jump,
                    );
                    if trial < cost {
                        self.u.copy_from_slice(&self.u_trial);
                        self.w.copy_from_slice(&self.w_trial);
                        self.y_trial.copy_from_slice(&self.y_jump);
                        cost = trial;
                        jumped = true;
                        slowest_jump = slowest_jump.max(theta.abs());
                        extrapolations += 1;
                    }
                }
            }
            if jumped {
                // The jump breaks the sequence the contraction is read from.
                previous_step = None;
            } else {
                self.du_previous.copy_from_slice(&self.du);
            }
            if Instant::now() >= deadline {
                status = StepStatus::MaxTime;
                break;
            }
        }
        predict_full(&mut self.predictor, &self.u, &self.w, &mut self.y_trial);
        self.planned.copy_from_slice(&self.u);
        clamp_plan_in_place(&mut self.planned);
        if self
            .planned
            .iter()
            .zip(&self.u)
            .any(|(a, b)| (a - b).abs() > 1e-6)
            || self.y_trial.iter().any(|y| !y.is_finite())
        {
            tracing::warn!(
                controller = self.name,
                "solution outside bounds or not finite: fallback"
            );
            return Ok(self.fallback(request, started));
        }
        tracing::trace!(
            controller = self.name,
            iterations,
            extrapolations,
            ms = started.elapsed().as_secs_f64() * 1e3,
            ?status,
            "SQP step"
        );
        if self.config.disturbance.gain > 0.0 && !self.predictor.is_offset_free() {
            self.predictor.predict(&self.planned, &mut self.f, None);
            self.expected = Some([self.f[0], self.f[1]]);
        }
        self.keep_plan();
        self.predicted.copy_from_slice(&self.y_trial);
        self.has_prediction = true;
        Ok(StepOutcome {
            input: Inputs {
                power_w: self.planned[0],
                flow_slm: self.planned[1],
            },
            status,
            iterations,
            solve_time: started.elapsed(),
            fallbacks: self.fallbacks,
        })
    }
}
