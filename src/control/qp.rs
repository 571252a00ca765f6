//! The quadratic programme every controller solves (once per step for the linear predictors,
//! once per SQP iteration for the neural ones), on Clarabel.
//!
//! Decision variables `x = [u (n_u·N) | y (n_y·N) | w (n_w) | s (n_y·N)]`: future inputs,
//! predicted outputs, the predictor's extra variables (g̃ for NPV-DeePC, σ and the projected g
//! for DeePC) and the slacks of the soft output bounds; [`QpLayout`] names where each block
//! and each block of constraints sits. `n_y` is the predictor's (Ts only on a real jet, Ts and
//! Tg on the paper's simulator); Ts is output 0 of every sample. Keeping `y` as a variable
//! keeps the problem sparse.
//!
//! - equality: `y − J u − E w = f − J u⁰` (the prediction, linearised at `u⁰`);
//! - hard input bounds; soft output bounds `y_min − s ≤ y ≤ y_max + s`, `s ≥ 0`;
//! - cost: tracking `Σ q_i (Ts_i − r_i)²` (terminal weight on the last), or the linearised
//!   terminal dose error `W (CEM_T − a − bᵀ Ts)²`; `Σ ΔuᵀRΔu` with `Δu_0 = u_0 − u_last`;
//!   `wᵀ C w`; `ρ₂‖s‖² + ρ₁ 1ᵀs`.
//!
//! Each QP is centred on the current iterate (see `PredictiveQp::centre`), so that Clarabel's
//! tolerances are tolerances on the cost.
//!
//! The solve keeps a deadline on the project's own clock (see [`PredictiveQp::solve`]):
//! Clarabel's `time_limit` is left infinite, because its clock adds the setup time and the
//! post-processing of every earlier solve of a solver reused through `update_*` (upstream
//! Clarabel.rs issue 233), so a finite limit is eventually exceeded by every solve.
//!
//! The matrices are accumulated dense (at most ~100 × 130 here) and gathered into a CSC pattern
//! fixed at construction, so the solver is built once and later steps only call Clarabel's
//! `update_*` without allocating. The pattern holds only what can be non-zero: the dense Ts
//! block of the dose term only for a dose QP, and the entries of `C` and `E` that are non-zero
//! (`E` is diagonal for the neural predictors); every structural entry is fill in the KKT
//! factorisation that Clarabel repeats at each interior-point iteration.

#![allow(non_snake_case)]

use super::{ControlError, NU};
use crate::limits::{InputBounds, Interval};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use nalgebra::DMatrix;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Instant;

/// Why a QP gave no solution.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum QpError {
    /// The data does not have the shapes the QP was built for.
    #[error("QP data of the wrong shape")]
    WrongShape,
    /// Clarabel refused the problem or its update.
    #[error("{0}")]
    Setup(String),
    /// The deadline passed before the interior-point method finished.
    #[error("QP deadline passed after {iterations} interior-point iterations")]
    Deadline {
        /// Interior-point iterations done.
        iterations: u32,
    },
    /// Clarabel stopped without a solution (infeasible, iteration limit, numerical trouble).
    #[error("QP solver status {0:?}")]
    Status(SolverStatus),
    /// Clarabel reported success with a non-finite solution.
    #[error("QP solution is not finite")]
    NotFinite,
}

/// Where the variables and the constraint rows of a QP sit, for `nu` inputs, `ny` outputs, a
/// horizon of `n` samples and `n_w` extra variables. Every offset is named here, so that no
/// code reads `2·N` for "the outputs" because the paper's jet happens to have two of each.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct QpLayout {
    /// Inputs per sample.
    pub nu: usize,
    /// Outputs per sample (Ts first).
    pub ny: usize,
    /// Horizon N, samples.
    pub n: usize,
    /// Extra variables of the predictor.
    pub n_w: usize,
}

impl QpLayout {
    /// Number of input variables, `nu·N`.
    pub fn n_inputs(&self) -> usize {
        self.nu * self.n
    }
    /// Number of predicted outputs (and of slacks), `ny·N`.
    pub fn n_outputs(&self) -> usize {
        self.ny * self.n
    }
    /// First output variable.
    pub fn y(&self) -> usize {
        self.n_inputs()
    }
    /// First extra variable.
    pub fn w(&self) -> usize {
        self.n_inputs() + self.n_outputs()
    }
    /// First slack variable.
    pub fn s(&self) -> usize {
        self.w() + self.n_w
    }
    /// Number of variables.
    pub fn variables(&self) -> usize {
        self.s() + self.n_outputs()
    }
    /// The output variable of Ts at sample `i`.
    pub fn ts(&self, i: usize) -> usize {
        self.y() + self.ny * i
    }
    /// First row of the upper input bounds (the prediction's equalities come first, `ny·N`).
    pub fn upper_u(&self) -> usize {
        self.n_outputs()
    }
    /// First row of the lower input bounds.
    pub fn lower_u(&self) -> usize {
        self.upper_u() + self.n_inputs()
    }
    /// First row of the upper output bounds.
    pub fn upper_y(&self) -> usize {
        self.lower_u() + self.n_inputs()
    }
    /// First row of the lower output bounds.
    pub fn lower_y(&self) -> usize {
        self.upper_y() + self.n_outputs()
    }
    /// First row of the slacks' non-negativity.
    pub fn slack_rows(&self) -> usize {
        self.lower_y() + self.n_outputs()
    }
    /// Number of constraint rows.
    pub fn rows(&self) -> usize {
        self.slack_rows() + self.n_outputs()
    }
}

/// The bounds a QP plans with: the jet's hard input bounds and, per output of the predictor,
/// the soft bound (Table I's or the jet's, less the back-off for the model's error).
#[derive(Debug, Clone, PartialEq)]
pub struct PlanBounds {
    /// Hard input bounds.
    pub inputs: InputBounds,
    /// Soft bound of each output, in the predictor's order (Ts first), °C (or the output's
    /// unit).
    pub outputs: Vec<Interval>,
}

/// The cost terms of the QP that do not come from the predictor.
#[derive(Debug, Clone, PartialEq)]
pub struct CostWeights {
    /// Weight of each predicted Ts error, 1/°C² (length N; the last is the terminal weight).
    pub ts: Vec<f64>,
    /// Input-increment weights (power 1/W², flow 1/slm²).
    pub r: [f64; NU],
    /// Terminal dose weight, 1/min² (used by the dose objective only).
    pub dose: f64,
    /// Quadratic slack penalty, 1/°C².
    pub slack_quadratic: f64,
    /// Linear slack penalty, 1/°C.
    pub slack_linear: f64,
    /// The bounds planned with. Ts's upper bound is the jet's (Table I's 42.5 °C) less a
    /// back-off for the model's error: the bound is soft, so only a margin keeps the true Ts
    /// below it. An output the predictor does not predict (Tg on a real jet) has no bound.
    pub bounds: PlanBounds,
}

impl CostWeights {
    /// The Ts upper bound planned with, °C.
    pub fn ts_max_c(&self) -> f64 {
        self.bounds.outputs[0].max
    }
}

/// The objective's data for one QP.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum QpObjective<'a> {
    /// Ts references, °C, one per predicted output.
    Tracking(&'a [f64]),
    /// The dose linearised as `CEM(N) ≈ a + bᵀ Ts`: the error `target − a − bᵀ Ts` is penalised.
    Dose {
        /// Target dose minus the constant part `a`, min.
        residual_offset: f64,
        /// Sensitivity `b` of the final dose to each predicted Ts, min/°C.
        sensitivity: &'a [f64],
    },
}

/// The data of one QP.
#[derive(Debug, Clone, Copy)]
pub struct QpData<'a> {
    /// Predicted outputs at the linearisation point, °C (`ny·N`).
    pub f: &'a [f64],
    /// Jacobian of the prediction with respect to the inputs, °C/(W|slm) (`ny·N × nu·N`).
    pub J: &'a DMatrix<f64>,
    /// Linearisation point of the inputs (`nu·N`).
    pub u0: &'a [f64],
    /// Current iterate of the extra variables (n_w): with `u0` it fixes the point the QP is
    /// centred on.
    pub w0: &'a [f64],
    /// The objective.
    pub objective: QpObjective<'a>,
    /// The input applied over the last interval, `[P, q]`.
    pub u_last: [f64; NU],
}

/// The solution of one QP, written by [`PredictiveQp::solve`] into vectors allocated once.
#[derive(Debug, Clone, PartialEq)]
pub struct QpSolution {
    /// Inputs (`nu·N`).
    pub u: Vec<f64>,
    /// Outputs (`ny·N`).
    pub y: Vec<f64>,
    /// Extra variables (n_w).
    pub w: Vec<f64>,
    /// Interior-point iterations.
    pub iterations: u32,
}

/// The QP of one horizon and predictor shape, with its Clarabel solver built once.
pub struct PredictiveQp {
    layout: QpLayout,
    weights: CostWeights,
    /// `wᵀ C w`, the cost of the extra variables.
    C: DMatrix<f64>,
    /// `y += E w`.
    E: DMatrix<f64>,
    dense_P: DMatrix<f64>,
    dense_A: DMatrix<f64>,
    q: Vec<f64>,
    b: Vec<f64>,
    /// `b` before centring: the constant bound rows and, per QP, the prediction rows.
    b_abs: Vec<f64>,
    /// The point the QP is centred on, `[u⁰ | f + E w⁰ | w⁰ | 0]`.
    x0: Vec<f64>,
    P: CscMatrix<f64>,
    A: CscMatrix<f64>,
    /// For each stored entry of `P` and `A`, its (row, column) in the dense matrices.
    P_entries: Vec<(usize, usize)>,
    A_entries: Vec<(usize, usize)>,
    cones: Vec<SupportedConeT<f64>>,
    solver: Option<DefaultSolver<f64>>,
    solution: QpSolution,
    /// The current solve's deadline, ns after `epoch`, read by the solver's termination
    /// callback at every interior-point iteration.
    deadline_ns: Arc<AtomicU64>,
    epoch: Instant,
}

impl std::fmt::Debug for PredictiveQp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PredictiveQp")
            .field("layout", &self.layout)
            .finish_non_exhaustive()
    }
}

impl PredictiveQp {
    /// A QP for horizon `n` with extra variables of cost `C` (n_w × n_w, symmetric PSD) entering
    /// the prediction through `E` (`ny·N` × n_w), for as many outputs as `weights.bounds`
    /// bounds; `dose` makes room for the dose objective's dense Ts block, which a tracking QP
    /// does not need.
    pub fn new(
        n: usize,
        weights: CostWeights,
        C: DMatrix<f64>,
        E: DMatrix<f64>,
        dose: bool,
    ) -> Result<Self, ControlError> {
        let layout = QpLayout {
            nu: NU,
            ny: weights.bounds.outputs.len(),
            n,
            n_w: C.nrows(),
        };
        let n_w = layout.n_w;
        if layout.ny == 0
            || weights.ts.len() != n
            || C.ncols() != n_w
            || E.nrows() != layout.n_outputs()
            || E.ncols() != n_w
        {
            return Err(ControlError::Setup(format!(
                "QP shapes: horizon {n}, {} outputs, {} Ts weights, C {}×{}, E {}×{}",
                layout.ny,
                weights.ts.len(),
                C.nrows(),
                C.ncols(),
                E.nrows(),
                E.ncols()
            )));
        }
        let L = layout;
        let (nx, rows) = (L.variables(), L.rows());
        let (iy, iw, is) = (L.y(), L.w(), L.s());
        // The pattern of P (upper triangle): Δu couplings, the Ts block (dense: the dose term),
        // the other outputs' diagonal, the extra block, slack diagonal.
        let mut P_entries = Vec::new();
        for j in 0..nx {
            for i in 0..=j {
                let keep = if j < iy {
                    i == j || (j >= NU && i == j - NU)
                } else if j < iw {
                    let (yi, yj) = (i.wrapping_sub(iy), j - iy);
                    i >= iy && (yi == yj || (dose && yi % L.ny == 0 && yj % L.ny == 0))
                } else if j < is {
                    i >= iw && C[(i - iw, j - iw)] != 0.0
                } else {
                    i == j
                };
                if keep {
                    P_entries.push((i, j));
                }
            }
        }
        // The pattern of A, column by column.
        let mut A_entries = Vec::new();
        let eq = 0;
        for c in 0..nx {
            if c < iy {
                for r in 0..L.n_outputs() {
                    A_entries.push((eq + r, c));
                }
                A_entries.push((L.upper_u() + c, c));
                A_entries.push((L.lower_u() + c, c));
            } else if c < iw {
                let k = c - iy;
                A_entries.push((eq + k, c));
                A_entries.push((L.upper_y() + k, c));
                A_entries.push((L.lower_y() + k, c));
            } else if c < is {
                for r in 0..L.n_outputs() {
                    if E[(r, c - iw)] != 0.0 {
                        A_entries.push((eq + r, c));
                    }
                }
            } else {
                let k = c - is;
                A_entries.push((L.upper_y() + k, c));
                A_entries.push((L.lower_y() + k, c));
                A_entries.push((L.slack_rows() + k, c));
            }
        }
        let P = csc_from_entries(nx, nx, &P_entries);
        let A = csc_from_entries(rows, nx, &A_entries);
        let cones = vec![
            SupportedConeT::ZeroConeT(L.n_outputs()),
            SupportedConeT::NonnegativeConeT(rows - L.n_outputs()),
        ];
        let mut qp = Self {
            layout,
            weights,
            C,
            E,
            dense_P: DMatrix::zeros(nx, nx),
            dense_A: DMatrix::zeros(rows, nx),
            q: vec![0.0; nx],
            b: vec![0.0; rows],
            x0: vec![0.0; nx],
            b_abs: vec![0.0; rows],
            P,
            A,
            P_entries,
            A_entries,
            cones,
            solver: None,
            solution: QpSolution {
                u: vec![0.0; L.n_inputs()],
                y: vec![0.0; L.n_outputs()],
                w: vec![0.0; n_w],
                iterations: 0,
            },
            deadline_ns: Arc::new(AtomicU64::new(u64::MAX)),
            epoch: Instant::now(),
        };
        qp.fill_constant_parts();
        Ok(qp)
    }

    /// Where the QP's variables and rows sit.
    pub fn layout(&self) -> QpLayout {
        self.layout
    }

    /// The horizon N.
    pub fn horizon(&self) -> usize {
        self.layout.n
    }

    /// The map `E` of the extra variables into the prediction.
    pub fn extra_map(&self) -> &DMatrix<f64> {
        &self.E
    }

    /// The cost matrix `C` of the extra variables.
    pub fn extra_cost(&self) -> &DMatrix<f64> {
        &self.C
    }

    /// The cost weights.
    pub fn weights(&self) -> &CostWeights {
        &self.weights
    }

    /// Moves the Ts upper bound the QP plans with (°C) from the next solve on.
    pub fn set_ts_max(&mut self, ts_max_c: f64) {
        self.weights.bounds.outputs[0].max = ts_max_c;
        let L = self.layout;
        for i in 0..L.n {
            self.b_abs[L.upper_y() + L.ny * i] = ts_max_c;
        }
    }

    /// Entries of A and b that never change: bounds and slack structure.
    fn fill_constant_parts(&mut self) {
        let L = self.layout;
        let (iy, iw, is) = (L.y(), L.w(), L.s());
        let A = &mut self.dense_A;
        let inputs = &self.weights.bounds.inputs;
        for k in 0..L.n_inputs() {
            let u = if k % NU == 0 {
                inputs.power_w
            } else {
                inputs.flow_slm
            };
            A[(L.upper_u() + k, k)] = 1.0;
            self.b_abs[L.upper_u() + k] = u.max;
            A[(L.lower_u() + k, k)] = -1.0;
            self.b_abs[L.lower_u() + k] = -u.min;
        }
        for k in 0..L.n_outputs() {
            let y = self.weights.bounds.outputs[k % L.ny];
            A[(k, iy + k)] = 1.0;
            A[(L.upper_y() + k, iy + k)] = 1.0;
            A[(L.upper_y() + k, is + k)] = -1.0;
            self.b_abs[L.upper_y() + k] = y.max;
            A[(L.lower_y() + k, iy + k)] = -1.0;
            A[(L.lower_y() + k, is + k)] = -1.0;
            self.b_abs[L.lower_y() + k] = -y.min;
            A[(L.slack_rows() + k, is + k)] = -1.0;
        }
        for r in 0..L.n_outputs() {
            for c in 0..L.n_w {
                A[(r, iw + c)] = -self.E[(r, c)];
            }
        }
    }

    /// Writes P, q, A, b for `data`.
    fn assemble(&mut self, data: &QpData<'_>) {
        let L = self.layout;
        let n = L.n;
        let (iw, is) = (L.w(), L.s());
        let P = &mut self.dense_P;
        P.fill(0.0);
        self.q.fill(0.0);
        let w = &self.weights;
        // Δu: Σ_i (u_i − u_{i−1})ᵀ R (u_i − u_{i−1}), u_{−1} = u_last.
        for i in 0..n {
            for c in 0..NU {
                let k = NU * i + c;
                let r = w.r[c];
                P[(k, k)] += 2.0 * r;
                if i + 1 < n {
                    P[(k, k)] += 2.0 * r;
                    P[(k, k + NU)] -= 2.0 * r;
                }
            }
        }
        for c in 0..NU {
            self.q[c] -= 2.0 * w.r[c] * data.u_last[c];
        }
        match data.objective {
            QpObjective::Tracking(r) => {
                for i in 0..n {
                    let k = L.ts(i);
                    P[(k, k)] += 2.0 * w.ts[i];
                    self.q[k] -= 2.0 * w.ts[i] * r[i];
                }
            }
            QpObjective::Dose {
                residual_offset,
                sensitivity,
            } => {
                for i in 0..n {
                    for j in i..n {
                        P[(L.ts(i), L.ts(j))] += 2.0 * w.dose * sensitivity[i] * sensitivity[j];
                    }
                    self.q[L.ts(i)] -= 2.0 * w.dose * residual_offset * sensitivity[i];
                }
            }
        }
        for j in 0..L.n_w {
            for i in 0..=j {
                P[(iw + i, iw + j)] += 2.0 * self.C[(i, j)];
            }
        }
        for k in 0..L.n_outputs() {
            P[(is + k, is + k)] += 2.0 * w.slack_quadratic;
            self.q[is + k] = w.slack_linear;
        }
        // Prediction: y − J u − E w = f − J u⁰.
        for r in 0..L.n_outputs() {
            let mut rhs = data.f[r];
            for c in 0..L.n_inputs() {
                let j = data.J[(r, c)];
                self.dense_A[(r, c)] = -j;
                rhs -= j * data.u0[c];
            }
            self.b_abs[r] = rhs;
        }
        self.centre(data);
        for (v, &(i, j)) in self.P.nzval.iter_mut().zip(&self.P_entries) {
            *v = self.dense_P[(i, j)];
        }
        for (v, &(i, j)) in self.A.nzval.iter_mut().zip(&self.A_entries) {
            *v = self.dense_A[(i, j)];
        }
    }

    /// Moves the origin of the QP to the current iterate `x⁰ = [u⁰ | f + E w⁰ | w⁰ | 0]`: the
    /// variables become `x − x⁰`, `q ← q + P x⁰` (the cost's gradient at the iterate) and
    /// `b ← b − A x⁰`. The objective then starts at 0 and ends at minus the predicted decrease,
    /// a number of the size of the true cost, so Clarabel's gap tolerances are tolerances on the
    /// cost itself; uncentred, the objective is of the order of −Σ q_i r_i² (about −10⁵) and its
    /// relative gap of 10⁻⁸ would allow an absolute error of 10⁻³ in the cost.
    fn centre(&mut self, data: &QpData<'_>) {
        let L = self.layout;
        let (iy, iw, is) = (L.y(), L.w(), L.s());
        self.x0[..iy].copy_from_slice(data.u0);
        for r in 0..L.n_outputs() {
            let mut y = data.f[r];
            for c in 0..L.n_w {
                y += self.E[(r, c)] * data.w0[c];
            }
            self.x0[iy + r] = y;
        }
        self.x0[iw..is].copy_from_slice(data.w0);
        self.x0[is..].fill(0.0);
        // P is stored as its upper triangle.
        for &(i, j) in &self.P_entries {
            let v = self.dense_P[(i, j)];
            self.q[i] += v * self.x0[j];
            if i != j {
                self.q[j] += v * self.x0[i];
            }
        }
        self.b.copy_from_slice(&self.b_abs);
        for &(i, j) in &self.A_entries {
            self.b[i] -= self.dense_A[(i, j)] * self.x0[j];
        }
    }

    /// Clarabel's own reading of its last solve's time, s: for a reused solver it includes the
    /// setup and the post-processing of every earlier solve, which is why the QP does not let
    /// Clarabel keep the deadline.
    #[cfg(test)]
    pub(crate) fn clarabel_clock_s(&self) -> f64 {
        self.solver.as_ref().map_or(0.0, |s| s.info.solve_time)
    }

    /// Solves the QP for `data`, giving up at `deadline` (checked at every interior-point
    /// iteration, on the monotonic clock). The solver is built at the first call and updated in
    /// place afterwards; the solution is the QP's own, overwritten by the next solve, so a
    /// solve allocates nothing after the first.
    pub fn solve(&mut self, data: &QpData<'_>, deadline: Instant) -> Result<&QpSolution, QpError> {
        let L = self.layout;
        let (n_u, n_y) = (L.n_inputs(), L.n_outputs());
        if data.f.len() != n_y
            || data.u0.len() != n_u
            || data.w0.len() != L.n_w
            || data.J.shape() != (n_y, n_u)
        {
            return Err(QpError::WrongShape);
        }
        self.assemble(data);
        let deadline_ns = deadline.saturating_duration_since(self.epoch).as_nanos();
        self.deadline_ns.store(
            u64::try_from(deadline_ns).unwrap_or(u64::MAX),
            Ordering::Relaxed,
        );
        match &mut self.solver {
            Some(solver) => {
                solver
                    .update_P(&self.P.nzval)
                    .and_then(|_| solver.update_q(&self.q))
                    .and_then(|_| solver.update_A(&self.A.nzval))
                    .and_then(|_| solver.update_b(&self.b))
                    .map_err(|e| QpError::Setup(format!("updating the QP: {e}")))?;
            }
            None => {
                let mut solver =
                    DefaultSolver::new(&self.P, &self.q, &self.A, &self.b, &self.cones, settings())
                        .map_err(|e| QpError::Setup(format!("building the QP solver: {e}")))?;
                let (epoch, deadline_ns) = (self.epoch, Arc::clone(&self.deadline_ns));
                solver.set_termination_callback(move |_| {
                    epoch.elapsed().as_nanos() >= u128::from(deadline_ns.load(Ordering::Relaxed))
                });
                self.solver = Some(solver);
            }
        }
        let solver = self.solver.as_mut().expect("built above");
        solver.solve();
        let sol = &solver.solution;
        match sol.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {}
            SolverStatus::CallbackTerminated => {
                return Err(QpError::Deadline {
                    iterations: sol.iterations,
                })
            }
            other => return Err(QpError::Status(other)),
        }
        if sol.x.iter().any(|v| !v.is_finite()) {
            return Err(QpError::NotFinite);
        }
        let (iy, iw) = (L.y(), L.w());
        let out = &mut self.solution;
        for k in 0..n_u {
            out.u[k] = self.x0[k] + sol.x[k];
        }
        for k in 0..n_y {
            out.y[k] = self.x0[iy + k] + sol.x[iy + k];
        }
        for k in 0..L.n_w {
            out.w[k] = self.x0[iw + k] + sol.x[iw + k];
        }
        out.iterations = sol.iterations;
        Ok(&self.solution)
    }
}

/// Clarabel's settings. The tolerances apply to the centred QP, whose objective is of the size
/// of the true cost (about 10⁻³ to 10 near the solution, in units of `q_ts`·°C²): a gap of
/// 10⁻⁷ is a Ts error of 10⁻⁴ °C in one sample. Measured over the tracking run, 10⁻⁷ keeps
/// every applied input within 1.2·10⁻⁴ W (or slm) of the one at 10⁻¹⁰, a tenth of the SQP's
/// step tolerance; 10⁻⁸ costs half an interior-point iteration more for no visible change.
/// Iterative refinement of the KKT solves is off: termination is judged on the unregularised
/// residuals either way, the interior-point iteration count is the same with and without it,
/// and without it a QP takes half the time (0.33 instead of 0.70 ms, measured on the NPV-DeePC
/// tracking run). No time limit: the deadline is kept by the termination callback.
fn settings() -> DefaultSettings<f64> {
    DefaultSettingsBuilder::default()
        .verbose(false)
        .presolve_enable(false)
        .max_iter(200)
        .time_limit(f64::INFINITY)
        .tol_gap_abs(1e-7)
        .tol_gap_rel(1e-7)
        .tol_feas(1e-7)
        .iterative_refinement_enable(false)
        .build()
        .expect("valid Clarabel settings")
}

/// A CSC matrix with the given structural entries (sorted by column, then row), values zero.
fn csc_from_entries(m: usize, n: usize, entries: &[(usize, usize)]) -> CscMatrix<f64> {
    debug_assert!(entries
        .windows(2)
        .all(|w| (w[0].1, w[0].0) < (w[1].1, w[1].0)));
    let mut colptr = vec![0usize; n + 1];
    for &(_, c) in entries {
        colptr[c + 1] += 1;
    }
    for c in 0..n {
        colptr[c + 1] += colptr[c];
    }
    let rowval = entries.iter().map(|&(r, _)| r).collect();
    CscMatrix::new(m, n, colptr, rowval, vec![0.0; entries.len()])
}
