//! The phases of one SQP step (`SqpController`'s `Controller::step`): check the request,
//! estimate the disturbance, warm start, then iterate (linearise, solve the QP, line search,
//! move and test convergence, extrapolate) and finish; with the true cost they all score on.

use super::{clamp_plan_in_place, planned_dose_increment_min, Predictor, SqpController};
use crate::control::config::{ObjectiveKind, SqpSettings};
use crate::control::qp::{CostWeights, QpData, QpError, QpObjective};
use crate::control::{ControlError, Objective, StepOutcome, StepRequest, StepStatus, NU};
use crate::plant::Inputs;
use nalgebra::DMatrix;
use std::time::Instant;

/// How one candidate `(u, w)` scores on the controller's (nonlinear) cost.
pub(super) fn true_cost(
    weights: &CostWeights,
    objective: &Objective,
    u_last: [f64; NU],
    u: &[f64],
    y: &[f64],
    w: &[f64],
    c: &DMatrix<f64>,
) -> f64 {
    let n = weights.ts.len();
    let ny = weights.bounds.outputs.len();
    let mut cost = 0.0;
    match objective {
        Objective::Tracking { ts_ref_c } => {
            for i in 0..n {
                cost += weights.ts[i] * (y[ny * i] - ts_ref_c[i]).powi(2);
            }
        }
        Objective::Dose {
            delivered_cem_min,
            target_cem_min,
        } => {
            let final_dose = delivered_cem_min
                + (0..n)
                    .map(|i| planned_dose_increment_min(y[ny * i]))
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
    for (k, &yk) in y.iter().enumerate().take(ny * n) {
        let b = weights.bounds.outputs[k % ny];
        let s = (yk - b.max).max(b.min - yk).max(0.0);
        cost += weights.slack_quadratic * s * s + weights.slack_linear * s;
    }
    cost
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
/// The length of a QP step, W or slm, below which a step that does not lower the true cost is
/// taken for the QP's own accuracy (Clarabel's tolerances, about 10⁻⁸ on the scaled problem,
/// less where an exact penalty is active): a tolerance below it (the tests' 10⁻⁹) ends at this
/// floor, converged.
const QP_STEP_FLOOR: f64 = 1e-5;
/// Where the SQP stands between its iterations.
#[derive(Debug, Clone, Copy)]
pub(super) struct Progress {
    /// QPs solved (second-order corrections aside).
    iterations: u32,
    /// The true cost at the iterate (not computed, NaN, by a step of one QP, which has no line
    /// search to compare it with).
    cost: f64,
    /// Whether the last step was a full QP step (not shortened by the line search, not an
    /// extrapolation): the first of the pair the extrapolation reads a contraction from.
    previous_full: bool,
    /// Extrapolations kept.
    extrapolations: u32,
}

/// The phases of [`Controller::step`] for the SQP, in the order the step runs them.
impl<P: Predictor> SqpController<P> {
    /// Refuses a request that cannot be solved: a window or objective of the wrong shape or
    /// with non-finite values, a non-finite last input or distance.
    pub(super) fn check_request(&self, request: &StepRequest) -> Result<(), ControlError> {
        request.past.validate(self.config.horizons.t_ini)?;
        self.check_objective(&request.objective)?;
        let last = request.last_input;
        if !(last.power_w.is_finite() && last.flow_slm.is_finite()) {
            return Err(ControlError::BadWindow("last input is not finite".into()));
        }
        if !request.distance_mm.is_finite() {
            return Err(ControlError::BadWindow("distance is not finite".into()));
        }
        Ok(())
    }

    /// Filters the newest measurement into the past window the predictor reads
    /// (`[disturbance] measurement_weight` α below 1): `ŷ + b + α (y − ŷ − b)`, from what the
    /// last step expected of this sample and the estimate before it. Returns whether the
    /// predictor is to read `self.window` (false: the request's window as measured, with the
    /// filter off, without the estimate, or at a start or after a gap, where the filter starts
    /// again). Runs before the estimate is updated, which reads the raw measurement.
    pub(super) fn smooth_window(&mut self, request: &StepRequest) -> bool {
        let alpha = self.config.disturbance.measurement_weight;
        let estimating = self.config.disturbance.gain > 0.0 && !self.predictor.is_offset_free();
        if alpha >= 1.0 || !estimating {
            return false;
        }
        let past = &request.past;
        let (Some(measured), true) = (past.last_outputs(), request.continues && self.has_expected)
        else {
            self.smoothed.clear();
            return false;
        };
        let ny = self.expected.len();
        let t_ini = self.config.horizons.t_ini;
        if self.smoothed.len() >= ny * t_ini {
            self.smoothed.drain(..ny);
        }
        for i in 0..ny {
            let prior = self.expected[i] + self.model.bias[i];
            self.smoothed.push(prior + alpha * (measured[i] - prior));
        }
        let w = &mut self.window;
        w.u.clear();
        w.u.extend_from_slice(&past.u);
        w.d.clear();
        w.d.extend_from_slice(&past.d);
        w.y.clear();
        w.y.extend_from_slice(&past.y);
        let kept = self.smoothed.len().min(w.y.len());
        let start = w.y.len() - kept;
        w.y[start..].copy_from_slice(&self.smoothed[self.smoothed.len() - kept..]);
        true
    }

    /// Updates the output-disturbance estimate from the newest measurement against what the
    /// last step expected of it (offset-free prediction, `[disturbance]`), and the Ts bound the
    /// QP plans with from the error the estimate did not explain (the error back-off).
    pub(super) fn estimate_disturbance(&mut self, request: &StepRequest) {
        let gain = self.config.disturbance.gain;
        let n = self.qp.horizon();
        let last = request.last_input;
        if !request.continues {
            // The newest sample does not follow the last step's window: its expectation
            // says nothing about it.
            self.has_expected = false;
        }
        if gain > 0.0 && !self.predictor.is_offset_free() {
            if let Some(measured) = request.past.last_outputs() {
                let bias = &mut self.model.bias;
                let expected = &self.expected;
                if self.has_expected {
                    let innovation = measured[0] - expected[0] - bias[0];
                    self.innovation_ms +=
                        INNOVATION_RATE * (innovation * innovation - self.innovation_ms);
                    for i in 0..bias.len() {
                        bias[i] += gain * (measured[i] - expected[i] - bias[i]);
                    }
                } else {
                    // The first step after a start or a reset: the window was filled under a
                    // held input, so the jet is near the steady state of that input, and the
                    // model's error there is the first estimate.
                    for i in 0..n {
                        self.u_trial[NU * i] = last.power_w;
                        self.u_trial[NU * i + 1] = last.flow_slm;
                    }
                    self.predictor.predict(&self.u_trial, &mut self.f, None);
                    for i in 0..bias.len() {
                        bias[i] = measured[i] - self.f[i];
                    }
                }
            }
        }
        self.has_expected = false;
        let error_backoff = self.config.disturbance.error_backoff;
        if gain > 0.0 && error_backoff > 0.0 {
            let planned = self.config.weights.ts_backoff_c;
            let ts_bound = self.config.limits.outputs.ts_c;
            let ts_max = ts_bound.max - planned - error_backoff * self.innovation_ms.sqrt();
            let ts_max = ts_max.max(ts_bound.min + 1.0);
            self.model.weights.bounds.outputs[0].max = ts_max;
            self.qp.set_ts_max(ts_max);
        }
    }

    /// The first iterate: the previous plan shifted by one sample, or the last input held; the
    /// extra variables at zero.
    pub(super) fn warm_start(&mut self, u_last: [f64; NU]) {
        let n = self.qp.horizon();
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
        clamp_plan_in_place(&self.config.limits.inputs, &mut self.u);
        self.w.fill(0.0);
    }

    /// The SQP from the warm start: linearise, solve the QP, search along its step, move and
    /// test convergence, extrapolate, until converged or at a cap. Returns how it ended, with
    /// the iterate in `u`, `w` and its outputs in `y_trial`; an error only when the first QP
    /// fails, when there is no iterate worth keeping.
    pub(super) fn iterate(
        &mut self,
        request: &StepRequest,
        u_last: [f64; NU],
        deadline: Instant,
    ) -> Result<(StepStatus, Progress), QpError> {
        let sqp = self.config.sqp.clone();
        let single_qp = self.predictor.is_linear() && self.kind == ObjectiveKind::Tracking;
        // The real-time iteration improves the last step's plan; a step that does not continue
        // it (the first after a start, a gap or a reset: no plan, or one made for other
        // samples) converges instead, as an RTI controller is initialised with a full solve.
        let one_qp = sqp.real_time_iteration && self.plan.is_some() && request.continues;
        let mut progress = Progress {
            iterations: 0,
            cost: f64::NAN,
            previous_full: false,
            extrapolations: 0,
        };
        self.kkt_residual = f64::NAN;
        if single_qp || one_qp {
            // The QP's solution in full: for a linear predictor it is the exact one; in the
            // real-time iteration it is all this sample's step may do.
            progress.iterations = 1;
            if matches!(request.objective, Objective::Dose { .. }) {
                // The dose's linearisation reads the outputs at the iterate.
                Scorer::new(&self.model, request, u_last).outputs(
                    &mut self.predictor,
                    &self.u,
                    &self.w,
                    &mut self.y_trial,
                );
            }
            self.linearise(request);
            self.solve_qp(request, u_last, deadline)?;
            self.u.copy_from_slice(&self.qp_u);
            self.w.copy_from_slice(&self.qp_w);
            let status = if single_qp {
                StepStatus::Converged
            } else {
                StepStatus::MaxIterations
            };
            return Ok((status, progress));
        }
        progress.cost = Scorer::new(&self.model, request, u_last).cost(
            &mut self.predictor,
            &self.u,
            &self.w,
            &mut self.y_trial,
        );
        while progress.iterations < sqp.max_iterations {
            progress.iterations += 1;
            self.linearise(request);
            let qp_iterations = match self.solve_qp(request, u_last, deadline) {
                Ok(iterations) => iterations,
                Err(reason) if progress.iterations == 1 => return Err(reason),
                Err(reason) => {
                    tracing::debug!(controller = self.name, %reason, "QP failed: keeping the iterate");
                    let status = match reason {
                        QpError::Deadline { .. } => StepStatus::MaxTime,
                        _ => StepStatus::MaxIterations,
                    };
                    return Ok((status, progress));
                }
            };
            // The stationarity of the iterate: the full QP step from it. A Gauss–Newton QP's
            // step vanishes exactly where the iterate satisfies the first-order conditions of
            // the nonlinear problem (its Hessian model is positive definite), so its length,
            // W or slm, is the KKT residual in the units of the inputs.
            let qp_step = self
                .u
                .iter()
                .zip(&self.qp_u)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            self.kkt_residual = qp_step;
            let stationary = qp_step < sqp.tol_step;
            let (alpha, accepted) =
                self.line_search(request, u_last, progress.cost, deadline, &sqp);
            tracing::trace!(
                controller = self.name,
                it = progress.iterations,
                qp_iterations,
                qp_step,
                alpha,
                cost = progress.cost,
                new_cost = accepted.unwrap_or(f64::NAN),
                "SQP iteration"
            );
            let Some(new_cost) = accepted else {
                // No descent along the QP step: stationary if the step is below the tolerance
                // or at the QP's own accuracy (`QP_STEP_FLOOR`); otherwise the linearisation
                // misleads the search and the iterate, the best point found, is kept without a
                // claim of convergence.
                Scorer::new(&self.model, request, u_last).outputs(
                    &mut self.predictor,
                    &self.u,
                    &self.w,
                    &mut self.y_trial,
                );
                let status = if stationary || qp_step < QP_STEP_FLOOR {
                    StepStatus::Converged
                } else {
                    StepStatus::MaxIterations
                };
                return Ok((status, progress));
            };
            let two_full_steps = self.take_step(&mut progress, alpha == 1.0, new_cost);
            if stationary {
                return Ok((StepStatus::Converged, progress));
            }
            let jumped = sqp.extrapolate
                && two_full_steps
                && self.extrapolate(&mut progress, request, u_last);
            if jumped {
                // The jump breaks the sequence the contraction is read from.
                progress.previous_full = false;
            } else {
                self.du_previous.copy_from_slice(&self.du);
            }
            if Instant::now() >= deadline {
                return Ok((StepStatus::MaxTime, progress));
            }
        }
        Ok((StepStatus::MaxIterations, progress))
    }

    /// Linearises the prediction at the iterate: its outputs with the disturbance estimate in
    /// `f` and its Jacobian in `jac`; for the dose, `CEM(N) ≈ a + bᵀ Ts` at the iterate's
    /// outputs (`y_trial`), `b` in `sensitivity` and `a` in `dose_constant`.
    fn linearise(&mut self, request: &StepRequest) {
        self.predictor
            .predict(&self.u, &mut self.f, Some(&mut self.jac));
        let ny = self.model.bias.len();
        for r in 0..self.f.len() {
            self.f[r] += self.model.bias[r % ny];
        }
        if let Objective::Dose {
            delivered_cem_min, ..
        } = request.objective
        {
            let mut a = delivered_cem_min;
            for i in 0..self.qp.horizon() {
                let ts = self.y_trial[ny * i];
                let inc = planned_dose_increment_min(ts);
                self.sensitivity[i] = inc * std::f64::consts::LN_2;
                a += inc - self.sensitivity[i] * ts;
            }
            self.dose_constant = a;
        }
    }

    /// Solves the QP at the linearisation and copies its solution into `qp_u`, `qp_y`, `qp_w`;
    /// returns its interior-point iterations.
    fn solve_qp(
        &mut self,
        request: &StepRequest,
        u_last: [f64; NU],
        deadline: Instant,
    ) -> Result<u32, QpError> {
        let data = QpData {
            f: &self.f,
            J: &self.jac,
            u0: &self.u,
            w0: &self.w,
            objective: qp_objective(&request.objective, &self.sensitivity, self.dose_constant),
            u_last,
        };
        let s = self.qp.solve(&data, deadline)?;
        self.qp_u.copy_from_slice(&s.u);
        self.qp_y.copy_from_slice(&s.y);
        self.qp_w.copy_from_slice(&s.w);
        Ok(s.iterations)
    }

    /// Backtracking line search on the true cost along the QP step, halving from the full
    /// step down to 1/64 of it (with the second-order correction, if on, tried once in place
    /// of the full step). Returns the last fraction tried and the true cost at the accepted
    /// point, which is left in `u_trial`, `w_trial` with its outputs in `y_trial`; `None` when
    /// no fraction lowers the cost.
    fn line_search(
        &mut self,
        request: &StepRequest,
        u_last: [f64; NU],
        cost: f64,
        deadline: Instant,
        sqp: &SqpSettings,
    ) -> (f64, Option<f64>) {
        let mut alpha = 1.0;
        while alpha >= 1.0 / 64.0 {
            for k in 0..self.u.len() {
                self.u_trial[k] = self.u[k] + alpha * (self.qp_u[k] - self.u[k]);
            }
            for k in 0..self.w.len() {
                self.w_trial[k] = self.w[k] + alpha * (self.qp_w[k] - self.w[k]);
            }
            if let Some(trial) = self.score_trial(request, u_last, cost) {
                return (alpha, Some(trial));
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
                    J: &self.jac,
                    u0: &self.u,
                    w0: &self.w,
                    objective: qp_objective(
                        &request.objective,
                        &self.sensitivity,
                        self.dose_constant,
                    ),
                    u_last,
                };
                if let Ok(soc) = self.qp.solve(&corrected, deadline) {
                    self.u_trial.copy_from_slice(&soc.u);
                    self.w_trial.copy_from_slice(&soc.w);
                    if let Some(trial) = self.score_trial(request, u_last, cost) {
                        return (alpha, Some(trial));
                    }
                }
            }
            alpha *= 0.5;
        }
        (alpha, None)
    }

    /// The true cost at the trial point `u_trial`, `w_trial` (its outputs in `y_trial`), if it
    /// is no higher than `cost`.
    fn score_trial(&mut self, request: &StepRequest, u_last: [f64; NU], cost: f64) -> Option<f64> {
        let trial = Scorer::new(&self.model, request, u_last).cost(
            &mut self.predictor,
            &self.u_trial,
            &self.w_trial,
            &mut self.y_trial,
        );
        (trial <= cost).then_some(trial)
    }

    /// Moves the iterate to the line search's point (a full step if `full`, at true cost
    /// `new_cost`). Returns whether this step and the one before it were full steps, one after
    /// the other: the pair the extrapolation reads a contraction from.
    fn take_step(&mut self, progress: &mut Progress, full: bool, new_cost: f64) -> bool {
        for k in 0..self.u.len() {
            self.du[k] = self.u_trial[k] - self.u[k];
        }
        for k in 0..self.w.len() {
            self.dw[k] = self.w_trial[k] - self.w[k];
        }
        self.u.copy_from_slice(&self.u_trial);
        self.w.copy_from_slice(&self.w_trial);
        progress.cost = new_cost;
        // `du_previous` holds that step while this is set (the extrapolation's test).
        let previous_full = progress.previous_full;
        progress.previous_full = full;
        full && previous_full
    }

    /// Gauss–Newton contracts linearly where the tracking errors are large (at reference
    /// steps, by 0.6–0.7 per iteration), nearly along one direction: then the limit of the
    /// iterates is about `u + Δ θ/(1 − θ)` (Aitken's extrapolation), tried and kept if it
    /// lowers the true cost. The iterates still end on a QP step, so the convergence test and
    /// the point it accepts are the method's. Returns whether the jump was kept.
    fn extrapolate(
        &mut self,
        progress: &mut Progress,
        request: &StepRequest,
        u_last: [f64; NU],
    ) -> bool {
        let Some(theta) = dominant_contraction(&self.du, &self.du_previous) else {
            return false;
        };
        let factor = theta / (1.0 - theta);
        for k in 0..self.u.len() {
            self.u_trial[k] = self.u[k] + factor * self.du[k];
        }
        clamp_plan_in_place(&self.config.limits.inputs, &mut self.u_trial);
        for k in 0..self.w.len() {
            self.w_trial[k] = self.w[k] + factor * self.dw[k];
        }
        // Its own output buffer: `y_trial` keeps the outputs at the iterate, where the dose is
        // linearised next.
        let trial = Scorer::new(&self.model, request, u_last).cost(
            &mut self.predictor,
            &self.u_trial,
            &self.w_trial,
            &mut self.y_jump,
        );
        if trial >= progress.cost {
            return false;
        }
        self.u.copy_from_slice(&self.u_trial);
        self.w.copy_from_slice(&self.w_trial);
        self.y_trial.copy_from_slice(&self.y_jump);
        progress.cost = trial;
        progress.extrapolations += 1;
        true
    }

    /// Ends the step: the outputs at the final iterate, the plan made safe to apply (a plan
    /// outside the input bounds or non-finite outputs fall back instead), what the next
    /// measurement should be for the disturbance estimate, and the plan kept for the next
    /// warm start.
    pub(super) fn finish(
        &mut self,
        request: &StepRequest,
        started: Instant,
        status: StepStatus,
        progress: &Progress,
    ) -> StepOutcome {
        let u_last = [request.last_input.power_w, request.last_input.flow_slm];
        Scorer::new(&self.model, request, u_last).outputs(
            &mut self.predictor,
            &self.u,
            &self.w,
            &mut self.y_trial,
        );
        self.planned.copy_from_slice(&self.u);
        clamp_plan_in_place(&self.config.limits.inputs, &mut self.planned);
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
            return self.fallback(request, started);
        }
        tracing::trace!(
            controller = self.name,
            iterations = progress.iterations,
            extrapolations = progress.extrapolations,
            ms = started.elapsed().as_secs_f64() * 1e3,
            ?status,
            "SQP step"
        );
        if self.config.disturbance.gain > 0.0 && !self.predictor.is_offset_free() {
            self.predictor.predict(&self.planned, &mut self.f, None);
            let ny = self.expected.len();
            self.expected.copy_from_slice(&self.f[..ny]);
            self.has_expected = true;
        }
        self.keep_plan();
        self.predicted.copy_from_slice(&self.y_trial);
        self.has_prediction = true;
        StepOutcome {
            input: Inputs {
                power_w: self.planned[0],
                flow_slm: self.planned[1],
            },
            status,
            iterations: progress.iterations,
            solve_time: started.elapsed(),
            fallbacks: self.fallbacks,
        }
    }
}

/// What the true cost of a candidate reads besides the predictor.
pub(super) struct CostModel {
    /// The cost weights (a copy of the QP's, kept beside the predictor so that a step can read
    /// them while it calls the predictor).
    pub(super) weights: CostWeights,
    /// The predictor's cost `C` of its extra variables and their map `E` into the outputs.
    pub(super) extra_cost: DMatrix<f64>,
    pub(super) extra_map: DMatrix<f64>,
    /// The output-disturbance estimate added to every predicted output, one per output of the
    /// predictor (Ts first), °C.
    pub(super) bias: Vec<f64>,
}

/// Scores candidates `(u, w)` of one step on the controller's (nonlinear) cost.
struct Scorer<'a> {
    model: &'a CostModel,
    objective: &'a Objective,
    u_last: [f64; NU],
}

impl<'a> Scorer<'a> {
    fn new(model: &'a CostModel, request: &'a StepRequest, u_last: [f64; NU]) -> Self {
        Self {
            model,
            objective: &request.objective,
            u_last,
        }
    }

    /// The outputs of `(u, w)` into `y`: the predictor's, the disturbance estimate and the
    /// extra variables' map added, °C.
    fn outputs<P: Predictor>(&self, predictor: &mut P, u: &[f64], w: &[f64], y: &mut [f64]) {
        predictor.predict(u, y, None);
        let e = &self.model.extra_map;
        let ny = self.model.bias.len();
        for r in 0..y.len() {
            y[r] += self.model.bias[r % ny];
            for k in 0..w.len() {
                y[r] += e[(r, k)] * w[k];
            }
        }
    }

    /// The true cost of `(u, w)`, its outputs left in `y`.
    fn cost<P: Predictor>(&self, predictor: &mut P, u: &[f64], w: &[f64], y: &mut [f64]) -> f64 {
        self.outputs(predictor, u, w, y);
        true_cost(
            &self.model.weights,
            self.objective,
            self.u_last,
            u,
            y,
            w,
            &self.model.extra_cost,
        )
    }
}

/// The QP's objective for `objective`, as linearised at the iterate (the dose's `b` in
/// `sensitivity`, its `a` in `dose_constant`).
fn qp_objective<'a>(
    objective: &'a Objective,
    sensitivity: &'a [f64],
    dose_constant: f64,
) -> QpObjective<'a> {
    match objective {
        Objective::Tracking { ts_ref_c } => QpObjective::Tracking(ts_ref_c),
        Objective::Dose { target_cem_min, .. } => QpObjective::Dose {
            residual_offset: target_cem_min - dose_constant,
            sensitivity,
        },
    }
}
