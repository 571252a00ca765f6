//! The oracle: the best any controller could do on a tracking run, an anchor for every
//! controller's figure.
//!
//! For a plant known exactly, a reference known in advance and every bound kept, the oracle
//! is the input sequence over the whole run that minimises the run's tracking cost, the sum of
//! the squared Ts errors the experiments' RMSE is made of (each output at the end of its
//! interval against the reference there, `run_closed_loop`'s convention), from the same start
//! (the steady state of [`scenario::INITIAL_INPUT`] at the run's first distance). The input
//! bounds are hard; the upper and lower output bounds (Ts's, and Tg's where the jet measures
//! Tg) are kept by an exact penalty (`PENALTY_PER_C` per °C of violation), so that the
//! solution keeps them wherever they can be kept and says by how much where they cannot.
//!
//! The problem ([`OracleProblem`]) is solved by Gauss–Newton sequential quadratic programming
//! with Levenberg–Marquardt damping, each QP on Clarabel: the outputs of the whole run and
//! their Jacobian with respect to every input chained from each sample's linearisation (the
//! plant's state vector and input differenced through that sample's integration steps
//! replayed, `Plant::advance_replayed`), the output
//! bounds as linear constraints on the rows near them. No crate does optimal control over a
//! black-box simulator with bounds here: `argmin` and `levenberg-marquardt` have no bound or
//! inequality constraints, and the QP is the project's Clarabel.
//!
//! Its stationarity ([`OracleSolution::kkt_decrease`]) is the decrease of the merit that the
//! (all but undamped) Gauss–Newton QP at the solution still promises: zero exactly where the
//! first-order conditions of the problem hold, since the QP is the problem linearised there
//! (its step need not vanish: power and flow trade off, so the QP has flat directions, but
//! its optimal value does not depend on them). The SQP stops there; the tests check it and
//! search perturbed inputs for a better one.

// The assembly indexes several arrays by the same (mathematical) index.
#![allow(clippy::needless_range_loop)]

use super::RunSpec;
use crate::limits::{Interval, JetLimits};
use crate::plant::{DistanceProfile, Inputs, Plant, PlantError, PlantModel, SAMPLE_TIME_S};
use crate::scenario::{self, Reference};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use serde::Serialize;

/// The exact penalty on an output bound's violation, per °C: far above any gradient of the
/// tracking cost (2 · 240 samples · a few °C), so that a bound that can be kept is kept.
pub const PENALTY_PER_C: f64 = 1e4;

/// Rows whose output is within this of a bound at the iterate carry the bound in the QP, °C;
/// the others cannot reach it within one damped step.
const NEAR_BOUND_C: f64 = 5.0;

/// Forward-difference step of an input, W or slm.
const FD_STEP: f64 = 1e-6;

/// Forward-difference step of a state value (K, or W and slm for the delivered and waiting
/// inputs): above the rounding of temperatures near 300 K, far below the model's nonlinearity.
/// The differences go through the base sample's integration steps replayed, so they are
/// smooth at any step (through the adaptive integrator, 10⁻⁵ K flipped a step's acceptance
/// and moved an entry by 8 %).
const FD_STEP_STATE: f64 = 1e-5;

/// The damping of the QP that measures stationarity, 1/(W² or slm²): enough to make its flat
/// directions (power against flow) definite, far too little to change its optimal value.
const UNDAMPED: f64 = 1e-9;

/// One tracking run, posed as an optimal control problem.
#[derive(Debug, Clone, PartialEq)]
pub struct OracleProblem {
    /// The plant, known exactly.
    pub plant: PlantModel,
    /// Distance over the run.
    pub distance: DistanceProfile,
    /// The reference, known in advance.
    pub reference: Reference,
    /// Samples of 0.5 s.
    pub steps: usize,
    /// The jet's bounds.
    pub limits: JetLimits,
    /// Whether Tg's bound applies (the jet measures Tg).
    pub bound_tg: bool,
}

/// When the SQP stops.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OracleSettings {
    /// Most Gauss–Newton iterations.
    pub max_iterations: usize,
    /// Converged when the QP promises a decrease of less than this fraction of the tracking
    /// cost (the RMSE would move by half that fraction at most; relative to the cost, not the
    /// merit, whose penalty for a violation no input can avoid, a jet's start above its bound,
    /// would make any decrease look small). 10⁻⁶: on a jet whose power saturates,
    /// where the cost is flat in the power beyond it, Gauss–Newton creeps, and 10⁻⁹ cost 100
    /// iterations (130 s in the dev build for 80 samples of the calibrated 2019 jet) for a
    /// change in the sixth digit.
    pub tol_decrease: f64,
}

impl Default for OracleSettings {
    fn default() -> Self {
        Self {
            max_iterations: 100,
            tol_decrease: 1e-6,
        }
    }
}

/// The oracle's input sequence and what it gives.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct OracleSolution {
    /// The input of each interval.
    pub inputs: Vec<Inputs>,
    /// Ts at the end of each interval, °C.
    pub ts_c: Vec<f64>,
    /// Tg at the end of each interval, °C.
    pub tg_c: Vec<f64>,
    /// The run's RMSE of Ts against the reference, °C: no controller does better within the
    /// bounds.
    pub rmse_c: f64,
    /// The largest violation of an output bound, °C (0 when every bound is kept).
    pub worst_violation_c: f64,
    /// Gauss–Newton iterations.
    pub iterations: usize,
    /// The decrease of the merit (°C², the summed squared error plus the penalty) the
    /// Gauss–Newton QP at the solution still promises: its stationarity residual.
    pub kkt_decrease: f64,
    /// The tracking cost at the solution, the sum of the squared Ts errors, °C².
    pub tracking_cost: f64,
}

/// Why the oracle has no answer.
#[derive(Debug, thiserror::Error)]
pub enum OracleError {
    /// The plant refused an input or a distance.
    #[error(transparent)]
    Plant(#[from] PlantError),
    /// Clarabel could not solve a QP.
    #[error("the oracle's QP: {0}")]
    Qp(String),
}

impl OracleProblem {
    /// The problem of `spec`'s run (its plant, distance, reference, length and bounds); Tg's
    /// bound applies where the jet measures Tg.
    pub fn for_run(spec: &RunSpec) -> Self {
        Self {
            plant: spec.plant,
            distance: spec.distance.clone(),
            reference: spec.reference.clone(),
            steps: spec.steps,
            limits: spec.limits,
            bound_tg: spec.outputs.has(crate::signals::OutputSignal::Tg),
        }
    }

    /// The reference at the end of interval `k`, °C.
    fn reference_at(&self, k: usize) -> f64 {
        self.reference.at((k + 1) as f64 * SAMPLE_TIME_S)
    }

    /// The distance over interval `k`, mm.
    fn distance_at(&self, k: usize) -> f64 {
        self.distance.at(k as f64 * SAMPLE_TIME_S)
    }

    /// The plant at the run's start.
    fn start(&self) -> Result<Plant, PlantError> {
        Plant::new(&self.plant, scenario::INITIAL_INPUT, self.distance_at(0))
    }

    /// Ts and Tg at the end of every interval for the stacked inputs `u` (`[P_0, q_0, …]`),
    /// and, if asked, the plant before each interval.
    fn simulate(
        &self,
        u: &[f64],
        mut states: Option<&mut Vec<Plant>>,
    ) -> Result<(Vec<f64>, Vec<f64>), PlantError> {
        let mut plant = self.start()?;
        let (mut ts, mut tg) = (
            Vec::with_capacity(self.steps),
            Vec::with_capacity(self.steps),
        );
        for k in 0..self.steps {
            if let Some(s) = states.as_deref_mut() {
                s.push(plant.clone());
            }
            let y = plant.advance(input_at(u, k), self.distance_at(k), SAMPLE_TIME_S)?;
            ts.push(y.ts_c);
            tg.push(y.tg_c);
        }
        Ok((ts, tg))
    }

    /// The bounded outputs: (row index into `[ts | tg]`, its bound).
    fn bounds(&self) -> Vec<(usize, Interval)> {
        let n = self.steps;
        let mut rows: Vec<(usize, Interval)> =
            (0..n).map(|k| (k, self.limits.outputs.ts_c)).collect();
        if self.bound_tg {
            rows.extend((0..n).map(|k| (n + k, self.limits.outputs.tg_c)));
        }
        rows
    }

    /// The tracking cost, the penalty and the worst violation of outputs `(ts, tg)`.
    fn merit(&self, ts: &[f64], tg: &[f64]) -> (f64, f64, f64) {
        let cost: f64 = ts
            .iter()
            .enumerate()
            .map(|(k, t)| (t - self.reference_at(k)).powi(2))
            .sum();
        let mut worst = 0.0f64;
        let mut penalty = 0.0;
        for (row, b) in self.bounds() {
            let y = if row < self.steps {
                ts[row]
            } else {
                tg[row - self.steps]
            };
            let v = (y - b.max).max(b.min - y).max(0.0);
            worst = worst.max(v);
            penalty += PENALTY_PER_C * v;
        }
        (cost, penalty, worst)
    }

    /// `J = ∂[ts | tg]/∂u` (2N × 2N) along the trajectory whose plant before each interval is
    /// `states[k]`: each sample's map from the plant's state and input to its next state and
    /// outputs linearised by forward differences of the plant, then chained
    /// (`∂y_k/∂u_j = C_k A_{k−1} ⋯ A_{j+1} B_j`). Differencing every input through the rest of
    /// the run instead would simulate 2N · N/2 samples per Jacobian (57,600 for `tracking`'s
    /// 240), this N · (n + 3) for a state of n values: 30–40 times fewer, where the plant's
    /// integration is nine tenths of the oracle's time.
    fn jacobian(&self, u: &[f64], states: &[Plant]) -> Result<nalgebra::DMatrix<f64>, PlantError> {
        use nalgebra::DMatrix;
        let n = self.steps;
        let mut jac = DMatrix::zeros(2 * n, 2 * n);
        // Per sample: A (state to next state), B (input to next state), C (state to the
        // outputs at the interval's end) and D (input to those outputs).
        let mut a_k = Vec::with_capacity(n);
        let mut b_k = Vec::with_capacity(n);
        let mut c_k = Vec::with_capacity(n);
        for k in 0..n {
            let input = input_at(u, k);
            let d = self.distance_at(k);
            let mut base = states[k].clone();
            // Every perturbed sample takes the base's integration steps again (a difference
            // through the adaptive integrator jumps where a perturbation flips a step).
            let (y0, steps) = base.advance_logged(input, d, SAMPLE_TIME_S)?;
            let x1 = base.state_vector();
            let x0 = states[k].state_vector();
            // A dead time that is not a whole number of samples changes how many commands
            // wait from the first sample to the second: A is then not square.
            let nx = x0.len();
            let mut a = DMatrix::zeros(x1.len(), nx);
            let mut c = DMatrix::zeros(2, nx);
            for i in 0..nx {
                let mut x = x0.clone();
                x[i] += FD_STEP_STATE;
                let mut p = states[k].with_state_vector(&x);
                let y = p.advance_replayed(input, d, SAMPLE_TIME_S, &steps)?;
                for (r, v) in p.state_vector().iter().enumerate() {
                    a[(r, i)] = (v - x1[r]) / FD_STEP_STATE;
                }
                c[(0, i)] = (y.ts_c - y0.ts_c) / FD_STEP_STATE;
                c[(1, i)] = (y.tg_c - y0.tg_c) / FD_STEP_STATE;
            }
            let mut b = DMatrix::zeros(x1.len(), 2);
            for col in 0..2 {
                let stacked = 2 * k + col;
                let h = if u[stacked] + FD_STEP <= self.input_bound(stacked).max {
                    FD_STEP
                } else {
                    -FD_STEP
                };
                let mut perturbed = input;
                if col == 0 {
                    perturbed.power_w += h;
                } else {
                    perturbed.flow_slm += h;
                }
                let mut p = states[k].clone();
                let y = p.advance_replayed(perturbed, d, SAMPLE_TIME_S, &steps)?;
                for (r, v) in p.state_vector().iter().enumerate() {
                    b[(r, col)] = (v - x1[r]) / h;
                }
                jac[(k, stacked)] = (y.ts_c - y0.ts_c) / h;
                jac[(n + k, stacked)] = (y.tg_c - y0.tg_c) / h;
            }
            a_k.push(a);
            b_k.push(b);
            c_k.push(c);
        }
        for j in 0..n {
            // The sensitivity of the state after interval k to input j, for k ≥ j.
            let mut s = b_k[j].clone();
            for k in j + 1..n {
                let rows = &c_k[k] * &s;
                for col in 0..2 {
                    jac[(k, 2 * j + col)] = rows[(0, col)];
                    jac[(n + k, 2 * j + col)] = rows[(1, col)];
                }
                s = &a_k[k] * s;
            }
        }
        Ok(jac)
    }

    /// The bound of stacked input `c` (power at even, flow at odd indices).
    fn input_bound(&self, c: usize) -> Interval {
        if c % 2 == 0 {
            self.limits.inputs.power_w
        } else {
            self.limits.inputs.flow_slm
        }
    }

    /// The step `δ` of the Gauss–Newton QP at `u` with damping `mu`, and the decrease of the
    /// linearised merit it promises (the part the slacks of the near rows carry at `δ = 0`
    /// included): minimise
    /// `‖ts + J_ts δ − r‖² + mu ‖δ‖² + penalty · Σ s` with `u + δ` in the input bounds and the
    /// linearised outputs of the rows near a bound within it up to the slack `s ≥ 0`.
    fn qp_step(
        &self,
        u: &[f64],
        ts: &[f64],
        tg: &[f64],
        jac: &nalgebra::DMatrix<f64>,
        mu: f64,
        corrected: Option<&[f64]>,
    ) -> Result<(Vec<f64>, f64), OracleError> {
        let n = self.steps;
        let m = 2 * n;
        // The bounded outputs the constraints are linearised from: the iterate's, or, for a
        // second-order correction, `[ts | tg]` at the rejected trial less the step's linear
        // part (so that the constraints see the outputs' curvature along the step).
        let y_of = |row: usize| match corrected {
            Some(c) => c[row],
            None if row < n => ts[row],
            None => tg[row - n],
        };
        let near: Vec<(usize, Interval)> = self
            .bounds()
            .into_iter()
            .filter(|&(row, b)| {
                let y = y_of(row);
                y > b.max - NEAR_BOUND_C || y < b.min + NEAR_BOUND_C
            })
            .collect();
        let ns = near.len();
        let nx = m + ns;
        // The slacks' value at δ = 0: the near rows' present violations.
        let at_zero: f64 = near
            .iter()
            .map(|&(row, bound)| {
                let y = y_of(row);
                PENALTY_PER_C * (y - bound.max).max(bound.min - y).max(0.0)
            })
            .sum();
        // Cost ½ xᵀ P x + qᵀ x over x = [δ | s].
        let jts = jac.rows(0, n);
        let mut p = (jts.transpose() * jts) * 2.0;
        for i in 0..m {
            p[(i, i)] += 2.0 * mu;
        }
        let resid: Vec<f64> = (0..n).map(|k| ts[k] - self.reference_at(k)).collect();
        let mut q = vec![0.0; nx];
        for c in 0..m {
            q[c] = 2.0 * (0..n).map(|k| jts[(k, c)] * resid[k]).sum::<f64>();
        }
        for i in 0..ns {
            q[m + i] = PENALTY_PER_C;
        }
        let mut p_cols: Vec<(usize, usize, f64)> = Vec::new();
        for c in 0..m {
            for r in 0..=c {
                let v = p[(r, c)];
                if v != 0.0 || r == c {
                    p_cols.push((r, c, v));
                }
            }
        }
        // Rows: input upper, input lower, each near output's upper and lower, slacks ≥ 0.
        let mut a: Vec<(usize, usize, f64)> = Vec::new();
        let mut b = Vec::new();
        for c in 0..m {
            let bound = self.input_bound(c);
            a.push((b.len(), c, 1.0));
            b.push(bound.max - u[c]);
            a.push((b.len(), c, -1.0));
            b.push(u[c] - bound.min);
        }
        for (i, &(row, bound)) in near.iter().enumerate() {
            let y = y_of(row);
            let upper = b.len();
            for c in 0..m {
                let g = jac[(row, c)];
                if g != 0.0 {
                    a.push((upper, c, g));
                    a.push((upper + 1, c, -g));
                }
            }
            a.push((upper, m + i, -1.0));
            b.push(bound.max - y);
            a.push((upper + 1, m + i, -1.0));
            b.push(y - bound.min);
        }
        for i in 0..ns {
            a.push((b.len(), m + i, -1.0));
            b.push(0.0);
        }
        let rows = b.len();
        let p_csc = csc(nx, nx, p_cols);
        let a_csc = csc(rows, nx, a);
        let cones = [SupportedConeT::NonnegativeConeT(rows)];
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .max_iter(200)
            .build()
            .expect("valid Clarabel settings");
        let mut solver = DefaultSolver::new(&p_csc, &q, &a_csc, &b, &cones, settings)
            .map_err(|e| OracleError::Qp(e.to_string()))?;
        solver.solve();
        match solver.solution.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {}
            other => return Err(OracleError::Qp(format!("status {other:?}"))),
        }
        let promised = (at_zero - solver.solution.obj_val).max(0.0);
        Ok((solver.solution.x[..m].to_vec(), promised))
    }

    /// Solves the problem from the initial input held over the whole run.
    pub fn solve(&self, settings: &OracleSettings) -> Result<OracleSolution, OracleError> {
        let n = self.steps;
        let held = self.limits.inputs.clamp(scenario::INITIAL_INPUT);
        let mut u: Vec<f64> = (0..n).flat_map(|_| [held.power_w, held.flow_slm]).collect();
        let mut states = Vec::with_capacity(n);
        let (mut ts, mut tg) = self.simulate(&u, Some(&mut states))?;
        let total = |ts: &[f64], tg: &[f64]| {
            let (c, p, _) = self.merit(ts, tg);
            c + p
        };
        let mut merit = total(&ts, &tg);
        let mut cost = self.merit(&ts, &tg).0;
        let mut mu = 1e-3;
        let mut iterations = 0;
        let mut jac = self.jacobian(&u, &states)?;
        let mut kkt_decrease = self.qp_step(&u, &ts, &tg, &jac, UNDAMPED, None)?.1;
        while iterations < settings.max_iterations
            && kkt_decrease > settings.tol_decrease * cost.max(1e-12)
        {
            iterations += 1;
            let mut accepted = None;
            // Levenberg–Marquardt: raise the damping until the step lowers the true merit.
            let try_step = |step: &[f64]| -> Result<_, OracleError> {
                let trial: Vec<f64> = u
                    .iter()
                    .zip(step)
                    .enumerate()
                    .map(|(c, (x, d))| self.input_bound(c).clamp(x + d))
                    .collect();
                let (t_ts, t_tg) = self.simulate(&trial, None)?;
                let trial_merit = total(&t_ts, &t_tg);
                Ok((trial, t_ts, t_tg, trial_merit))
            };
            for _ in 0..12 {
                let (step, _) = self.qp_step(&u, &ts, &tg, &jac, mu, None)?;
                let (trial, t_ts, t_tg, trial_merit) = try_step(&step)?;
                if trial_merit < merit {
                    accepted = Some((trial, trial_merit));
                    mu = (mu / 3.0).max(1e-9);
                    break;
                }
                // A second-order correction: the same QP with the constraints moved by the
                // outputs' curvature along the rejected step (a step along a curved active
                // bound, as Tg's at 80 °C, otherwise crosses it and is refused at every size).
                let moved = &jac * nalgebra::DVector::from_column_slice(&step);
                let corrected: Vec<f64> = t_ts
                    .iter()
                    .chain(&t_tg)
                    .zip(moved.iter())
                    .zip(ts.iter().chain(&tg))
                    .map(|((trial_y, lin), _)| trial_y - lin)
                    .collect();
                let (soc, _) = self.qp_step(&u, &ts, &tg, &jac, mu, Some(&corrected))?;
                let (trial, _, _, trial_merit) = try_step(&soc)?;
                if trial_merit < merit {
                    accepted = Some((trial, trial_merit));
                    break;
                }
                mu *= 10.0;
            }
            let Some((trial, trial_merit)) = accepted else {
                break;
            };
            u = trial;
            merit = trial_merit;
            states.clear();
            (ts, tg) = self.simulate(&u, Some(&mut states))?;
            cost = self.merit(&ts, &tg).0;
            jac = self.jacobian(&u, &states)?;
            kkt_decrease = self.qp_step(&u, &ts, &tg, &jac, UNDAMPED, None)?.1;
        }
        let (cost, _, worst) = self.merit(&ts, &tg);
        Ok(OracleSolution {
            inputs: (0..n).map(|k| input_at(&u, k)).collect(),
            ts_c: ts,
            tg_c: tg,
            rmse_c: (cost / n.max(1) as f64).sqrt(),
            worst_violation_c: worst,
            iterations,
            kkt_decrease,
            tracking_cost: cost,
        })
    }

    /// The tracking cost plus the penalty of the inputs `inputs`, for checks of a solution.
    pub fn merit_of(&self, inputs: &[Inputs]) -> Result<f64, PlantError> {
        let u: Vec<f64> = inputs
            .iter()
            .flat_map(|i| [i.power_w, i.flow_slm])
            .collect();
        let (ts, tg) = self.simulate(&u, None)?;
        let (c, p, _) = self.merit(&ts, &tg);
        Ok(c + p)
    }
}

fn input_at(u: &[f64], k: usize) -> Inputs {
    Inputs {
        power_w: u[2 * k],
        flow_slm: u[2 * k + 1],
    }
}

/// A CSC matrix of the entries `(row, col, value)`.
fn csc(m: usize, n: usize, mut entries: Vec<(usize, usize, f64)>) -> CscMatrix<f64> {
    entries.sort_by_key(|&(r, c, _)| (c, r));
    let mut colptr = vec![0usize; n + 1];
    for &(_, c, _) in &entries {
        colptr[c + 1] += 1;
    }
    for c in 0..n {
        colptr[c + 1] += colptr[c];
    }
    let rowval = entries.iter().map(|&(r, _, _)| r).collect();
    let nzval = entries.iter().map(|&(_, _, v)| v).collect();
    CscMatrix::new(m, n, colptr, rowval, nzval)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// `∂[ts | tg]/∂u` by differences of every input through the rest of the run, the plant
    /// integrated a thousand times more tightly than by default: the independent truth the
    /// chained one-sample linearisations are checked against.
    fn whole_run_differences(problem: &OracleProblem, u: &[f64]) -> nalgebra::DMatrix<f64> {
        let tight = crate::plant::integrator::Tolerances {
            abs_k: 1e-7,
            rel: 1e-12,
            ..Default::default()
        };
        let run = |u: &[f64]| {
            let mut plant = problem.start().unwrap().with_tolerances(tight);
            let (mut ts, mut tg) = (Vec::new(), Vec::new());
            for k in 0..problem.steps {
                let y = plant
                    .advance(input_at(u, k), problem.distance_at(k), SAMPLE_TIME_S)
                    .unwrap();
                ts.push(y.ts_c);
                tg.push(y.tg_c);
            }
            (ts, tg)
        };
        let n = problem.steps;
        let (ts, tg) = run(u);
        let mut jac = nalgebra::DMatrix::zeros(2 * n, 2 * n);
        let h = 1e-5;
        for c in 0..2 * n {
            let mut perturbed = u.to_vec();
            perturbed[c] -= h;
            let (pts, ptg) = run(&perturbed);
            for k in 0..n {
                jac[(k, c)] = (ts[k] - pts[k]) / h;
                jac[(n + k, c)] = (tg[k] - ptg[k]) / h;
            }
        }
        jac
    }

    /// On a jet with everything the plant can have (slow modes, a dead time of 1.4 samples,
    /// a saturating power, an actuator lag, a warm-up drift fast enough to halve its slow gain's
    /// deficit within the run), along a varied input sequence, the Jacobian the oracle chains
    /// from one-sample linearisations is the whole run's forward differences: each sample is
    /// linearised at the jet as it is then.
    #[test]
    fn the_chained_jacobian_is_the_whole_runs_forward_differences() {
        let mut text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/configs/plants/synthetic/slow-substrate.toml"
        ))
        .unwrap();
        text = text.replace(
            "dead_time_s = 0.5",
            "dead_time_s = 0.7\nactuator_lag_s = 0.3\nwarmup_tau_s = 6.0\n\
             warmup_ts_offset_c = -2.0\nwarmup_slow_gain = 0.5",
        );
        let plant = PlantModel::from_toml(&text, "test").unwrap();
        assert!(plant.dead_time_s == 0.7 && plant.actuator_lag_s == 0.3);
        assert!(plant.warmup.is_on());
        let problem = OracleProblem {
            plant,
            distance: DistanceProfile::Constant(4.0),
            reference: Reference::Constant(40.0),
            steps: 16,
            limits: JetLimits::paper(),
            bound_tg: true,
        };
        // Powers on both sides of the 2.8 W saturation, away from its knee.
        let u: Vec<f64> = (0..problem.steps)
            .flat_map(|k| [2.0 + 0.25 * (k % 7) as f64, 2.0 + 0.3 * (k % 5) as f64])
            .collect();
        let mut states = Vec::new();
        problem.simulate(&u, Some(&mut states)).unwrap();
        let chained = problem.jacobian(&u, &states).unwrap();
        let truth = whole_run_differences(&problem, &u);
        let scale = truth.amax();
        assert!(scale > 0.1, "{scale}");
        // The default integration's own accuracy (its error control at 10⁻⁴ K a step) bounds
        // the agreement: 3·10⁻⁴ of the largest entry measured, 10⁻⁴ with this jet's lag.
        let worst = (&chained - &truth).amax();
        assert!(worst < 1e-3 * scale, "off by {worst} of {scale}");
        // Causal: no output depends on a later input.
        for k in 0..problem.steps {
            for c in 2 * (k + 1)..2 * problem.steps {
                assert_eq!(chained[(k, c)], 0.0);
            }
        }
    }

    /// A short run with a reference step the jet cannot follow at once: the oracle is a
    /// stationary point (its undamped QP step vanishes), keeps the bounds, and no perturbed
    /// input sequence within the bounds does better.
    #[test]
    fn the_oracle_is_stationary_and_no_perturbed_input_beats_it() {
        let problem = OracleProblem {
            plant: PlantModel::default(),
            distance: DistanceProfile::Constant(4.0),
            reference: Reference::Steps(vec![(0.0, 38.0), (6.0, 41.0)]),
            steps: 24,
            limits: JetLimits::paper(),
            bound_tg: true,
        };
        let sol = problem.solve(&OracleSettings::default()).unwrap();
        assert!(sol.kkt_decrease <= 1e-6 * sol.tracking_cost, "{sol:?}");
        assert!(sol.iterations < 100, "{sol:?}");
        assert_eq!(sol.worst_violation_c, 0.0, "{sol:?}");
        assert!(sol
            .inputs
            .iter()
            .all(|u| JetLimits::paper().inputs.contains(*u)));
        let best = problem.merit_of(&sol.inputs).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for scale in [1e-3, 1e-2, 1e-1] {
            for _ in 0..40 {
                let tried: Vec<Inputs> = sol
                    .inputs
                    .iter()
                    .map(|u| {
                        problem.limits.inputs.clamp(Inputs {
                            power_w: u.power_w + scale * rng.random_range(-1.0..1.0),
                            flow_slm: u.flow_slm + scale * rng.random_range(-1.0..1.0),
                        })
                    })
                    .collect();
                let m = problem.merit_of(&tried).unwrap();
                assert!(
                    m >= best * (1.0 - 1e-6),
                    "a perturbation of {scale} does better: {m} < {best}"
                );
            }
        }
    }

    /// A reference the jet reaches at once is tracked exactly: the oracle's RMSE is the first
    /// sample's error alone, which `appj floor`'s one-sample bound gives independently.
    #[test]
    fn a_reachable_reference_leaves_only_the_first_samples_floor() {
        let steps = 20;
        let problem = OracleProblem {
            plant: PlantModel::default(),
            distance: DistanceProfile::Constant(4.0),
            reference: Reference::Constant(36.0),
            steps,
            limits: JetLimits::paper(),
            bound_tg: true,
        };
        let sol = problem.solve(&OracleSettings::default()).unwrap();
        let floor =
            super::super::floor::first_sample_floor(&PlantModel::default(), 4.0, 36.0, steps)
                .unwrap();
        assert!(
            sol.rmse_c >= floor.rmse_floor_c - 1e-9,
            "the oracle {} below the one-sample floor {}",
            sol.rmse_c,
            floor.rmse_floor_c
        );
        assert!(
            sol.rmse_c < floor.rmse_floor_c + 0.05,
            "{} vs {}",
            sol.rmse_c,
            floor.rmse_floor_c
        );
        let tail = &sol.ts_c[steps / 2..];
        assert!(tail.iter().all(|t| (t - 36.0).abs() < 1e-3), "{tail:?}");
    }
}
