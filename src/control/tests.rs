//! Tests of the QP and the SQP on a small nonlinear predictor with known derivatives.

use super::config::{ControlConfig, ObjectiveKind};
use super::sqp::{Predictor, SqpController};
use super::*;
use crate::signals::OutputSet;
use nalgebra::{DMatrix, DVector};

/// `Ts_i = base + Σ_{j≤i} ρ^{i−j} (a tanh(c (P_j − 4)) + b (q_j − 3))`, `Tg_i = base + 10 + (Ts_i − base)/2`
/// with `base` the mean past Ts: nonlinear in P, causal, with a closed-form Jacobian. With
/// Ts only ([`Toy::ts_only`]) it predicts the same Ts and no Tg, as a model of a real jet would.
#[derive(Debug, Clone)]
struct Toy {
    outputs: OutputSet,
    n: usize,
    t_ini: usize,
    base: f64,
    linear: bool,
    lambda: f64,
    poison: bool,
    /// Drive convex in P (`1.5 (e^{0.4 (P − 4)} − 1)`) in place of the tanh: heating towards
    /// a bound, the linearisation undershoots the true outputs.
    convex: bool,
}

impl Toy {
    fn new(n: usize, linear: bool) -> Self {
        Self {
            outputs: OutputSet::ts_tg(),
            n,
            t_ini: 5,
            base: 30.0,
            linear,
            lambda: 50.0,
            poison: false,
            convex: false,
        }
    }

    fn ts_only(n: usize, linear: bool) -> Self {
        Self {
            outputs: OutputSet::ts_only(),
            ..Self::new(n, linear)
        }
    }

    fn ny(&self) -> usize {
        self.outputs.len()
    }

    fn drive(&self, p: f64, q: f64) -> (f64, f64, f64) {
        if self.linear {
            (1.2 * (p - 4.0) + 0.4 * (q - 3.0), 1.2, 0.4)
        } else if self.convex {
            let e = (0.4 * (p - 4.0)).exp();
            (1.5 * (e - 1.0) - 0.6 * (q - 3.0), 0.6 * e, -0.6)
        } else {
            let t = (0.5 * (p - 4.0)).tanh();
            (3.0 * t - 0.6 * (q - 3.0), 1.5 * (1.0 - t * t), -0.6)
        }
    }
}

impl Predictor for Toy {
    fn outputs(&self) -> &OutputSet {
        &self.outputs
    }
    fn t_ini(&self) -> usize {
        self.t_ini
    }
    fn horizon(&self) -> usize {
        self.n
    }
    fn set_context(&mut self, past: &PastWindow, _distance_mm: f64) -> Result<(), ControlError> {
        let ts = (0..past.len()).map(|i| past.outputs_at(i)[0]);
        self.base = ts.sum::<f64>() / past.len() as f64;
        Ok(())
    }
    fn predict(&mut self, u: &[f64], y: &mut [f64], jacobian: Option<&mut DMatrix<f64>>) {
        let rho: f64 = 0.6;
        let ny = self.ny();
        let mut jac = jacobian;
        if let Some(j) = jac.as_deref_mut() {
            j.fill(0.0);
        }
        for i in 0..self.n {
            let mut ts = self.base;
            for j in 0..=i {
                let (g, dp, dq) = self.drive(u[2 * j], u[2 * j + 1]);
                let w = rho.powi((i - j) as i32);
                ts += w * g;
                if let Some(jm) = jac.as_deref_mut() {
                    jm[(ny * i, 2 * j)] = w * dp;
                    jm[(ny * i, 2 * j + 1)] = w * dq;
                    if ny == 2 {
                        jm[(ny * i + 1, 2 * j)] = 0.5 * w * dp;
                        jm[(ny * i + 1, 2 * j + 1)] = 0.5 * w * dq;
                    }
                }
            }
            y[ny * i] = if self.poison { f64::NAN } else { ts };
            if ny == 2 {
                y[ny * i + 1] = self.base + 10.0 + 0.5 * (ts - self.base);
            }
        }
    }
    fn is_linear(&self) -> bool {
        self.linear
    }
    fn extra_cost(&self) -> DMatrix<f64> {
        let rows = self.ny() * self.n;
        DMatrix::identity(rows, rows) * self.lambda
    }
    fn extra_map(&self) -> DMatrix<f64> {
        let rows = self.ny() * self.n;
        DMatrix::identity(rows, rows)
    }
}

/// A request of horizon `n` after five samples at (4 W, 3 slm), Ts 33 °C and Tg 50 °C.
fn request(n: usize, refs: impl Fn(usize) -> f64) -> StepRequest {
    let held = Inputs {
        power_w: 4.0,
        flow_slm: 3.0,
    };
    let y = [33.0, 50.0].repeat(5);
    StepRequest {
        past: PastWindow::from_parts(vec![held; 5], y, vec![4.0; 5], 2),
        objective: Objective::Tracking {
            ts_ref_c: (0..n).map(refs).collect(),
        },
        last_input: Inputs {
            power_w: 4.0,
            flow_slm: 3.0,
        },
        distance_mm: 4.0,
        continues: false,
    }
}

/// [`request`] for a controller of Ts only: the same window without its Tg.
fn ts_only_request(n: usize, refs: impl Fn(usize) -> f64) -> StepRequest {
    let mut r = request(n, refs);
    r.past = PastWindow::from_parts(r.past.u.clone(), vec![33.0; 5], r.past.d.clone(), 1);
    r
}

/// The largest difference between two plans, W or slm.
fn largest_gap(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

fn config(n: usize) -> ControlConfig {
    let mut c = ControlConfig::default();
    c.horizons.n = n;
    c.horizons.n_dose = n;
    c.sqp.tol_step = 1e-9;
    c.sqp.max_iterations = 100;
    c.sqp.max_time_ms = 10_000.0;
    c
}

/// The window of a stream keeps the newest `T_ini` pairs, oldest first, in the room it was made
/// with; a tracking objective is rewritten in its own vector.
#[test]
fn the_past_window_keeps_the_newest_pairs_in_place() {
    let mut w = PastWindow::with_capacity(3, 2);
    let room = (w.u.capacity(), w.y.capacity());
    for k in 0..7 {
        let x = k as f64;
        w.push_keeping(
            3,
            Inputs {
                power_w: x,
                flow_slm: 1.0,
            },
            &[30.0 + x, 50.0],
            4.0 + x,
        );
        assert_eq!(w.len(), (k + 1).min(3));
    }
    assert_eq!(
        w.u.iter().map(|u| u.power_w).collect::<Vec<_>>(),
        [4.0, 5.0, 6.0]
    );
    assert_eq!(w.y, [34.0, 50.0, 35.0, 50.0, 36.0, 50.0]);
    assert_eq!(w.outputs_at(1), [35.0, 50.0]);
    assert_eq!(w.last_outputs(), Some(&[36.0, 50.0][..]));
    assert_eq!(w.d, [8.0, 9.0, 10.0]);
    assert_eq!((w.u.capacity(), w.y.capacity()), room);
    w.validate(3).unwrap();
    w.clear();
    assert!(w.is_empty());

    let mut objective = Objective::Tracking {
        ts_ref_c: Vec::with_capacity(4),
    };
    let held = match &objective {
        Objective::Tracking { ts_ref_c } => ts_ref_c.as_ptr(),
        Objective::Dose { .. } => unreachable!(),
    };
    objective.set_tracking([37.0, 38.0, 39.0, 40.0]);
    match &objective {
        Objective::Tracking { ts_ref_c } => {
            assert_eq!(ts_ref_c, &[37.0, 38.0, 39.0, 40.0]);
            assert_eq!(ts_ref_c.as_ptr(), held);
        }
        Objective::Dose { .. } => panic!("not a tracking objective"),
    }
    let mut dose = Objective::Dose {
        delivered_cem_min: 0.0,
        target_cem_min: 0.25,
    };
    dose.set_tracking([38.0]);
    assert_eq!(
        dose,
        Objective::Tracking {
            ts_ref_c: vec![38.0]
        }
    );
}

#[test]
fn toy_jacobian_matches_finite_differences() {
    for convex in [false, true] {
        toy_jacobian_matches_finite_differences_for(Toy {
            convex,
            ..Toy::new(4, false)
        });
    }
}

fn toy_jacobian_matches_finite_differences_for(mut toy: Toy) {
    let u: Vec<f64> = (0..8).map(|k| 2.0 + 0.37 * k as f64).collect();
    let mut y = vec![0.0; 8];
    let mut jac = DMatrix::zeros(8, 8);
    toy.predict(&u, &mut y, Some(&mut jac));
    for c in 0..8 {
        let (mut up, mut um) = (u.clone(), u.clone());
        up[c] += 1e-6;
        um[c] -= 1e-6;
        let (mut yp, mut ym) = (vec![0.0; 8], vec![0.0; 8]);
        toy.predict(&up, &mut yp, None);
        toy.predict(&um, &mut ym, None);
        for r in 0..8 {
            let fd = (yp[r] - ym[r]) / 2e-6;
            assert!(
                (fd - jac[(r, c)]).abs() < 1e-6,
                "({r},{c}): {fd} vs {}",
                jac[(r, c)]
            );
        }
    }
}

/// For a linear predictor with inactive bounds, one QP must equal the closed-form minimiser of
/// the quadratic cost (normal equations solved by nalgebra): with Ts and Tg, and with Ts only
/// (the QP's layout then has half the output rows, which no offset may assume).
#[test]
fn qp_matches_the_closed_form_least_squares_solution() {
    let n = 4;
    let refs = |i: usize| 33.0 + 0.5 * i as f64;
    qp_matches_the_closed_form_for(Toy::new(n, true), request(n, refs));
    qp_matches_the_closed_form_for(Toy::ts_only(n, true), ts_only_request(n, refs));
}

fn qp_matches_the_closed_form_for(toy: Toy, req: StepRequest) {
    let n = toy.n;
    let ny = toy.ny();
    let cfg = config(n);
    let mut ctl = SqpController::new("toy", toy.clone(), &cfg, ObjectiveKind::Tracking).unwrap();
    let out = ctl.step(&req).unwrap();
    assert_eq!(out.status, StepStatus::Converged);
    assert_eq!(ctl.predicted_outputs().len(), n);
    assert!(ctl.predicted_outputs().iter().all(|y| y.len() == ny));
    // Closed form: minimise Σ q_i (ts_i − r_i)² + Σ ΔuᵀRΔu + λ‖w‖² with y = f0 + J u + w.
    let mut t = toy;
    t.set_context(&req.past, 4.0).unwrap();
    let m = 2 * n;
    let my = ny * n;
    let mut jac = DMatrix::zeros(my, m);
    let mut f0 = vec![0.0; my];
    t.predict(&vec![0.0; m], &mut f0, Some(&mut jac));
    let nv = m + my; // [u; w]
    let mut h = DMatrix::zeros(nv, nv);
    let mut g = DVector::zeros(nv);
    let w = &cfg.weights;
    let Objective::Tracking { ts_ref_c } = &req.objective else {
        unreachable!()
    };
    for i in 0..n {
        let qi = if i == n - 1 { w.p_ts } else { w.q_ts };
        // ts_i = f0 + J_row u + w_row: gradient rows.
        let mut a = DVector::zeros(nv);
        for c in 0..m {
            a[c] = jac[(ny * i, c)];
        }
        a[m + ny * i] = 1.0;
        let resid = f0[ny * i] - ts_ref_c[i];
        h += 2.0 * qi * &a * a.transpose();
        g += 2.0 * qi * resid * &a;
    }
    for i in 0..n {
        for ch in 0..2 {
            let r = [w.r_power, w.r_flow][ch];
            let mut a = DVector::zeros(nv);
            a[2 * i + ch] = 1.0;
            let mut off = 0.0;
            if i > 0 {
                a[2 * (i - 1) + ch] = -1.0;
            } else {
                off = -[4.0, 3.0][ch];
            }
            h += 2.0 * r * &a * a.transpose();
            g += 2.0 * r * off * &a;
        }
    }
    for k in 0..my {
        h[(m + k, m + k)] += 2.0 * 50.0;
    }
    let x = h.lu().solve(&(-g)).unwrap();
    let plan = ctl.plan().unwrap().to_vec();
    assert_eq!(ctl.extra().len(), my);
    // Clarabel stops at a duality gap of 1e-7 on the centred QP, whose objective is the cost
    // minus its value at the iterate; on this cost (curvature ~30 per W²) that bounds the error
    // of u by about sqrt(2·1e-7/30) ≈ 1e-4 W.
    for k in 0..m {
        assert!(
            (plan[k] - x[k]).abs() < 5e-4,
            "u[{k}]: QP {} closed form {}",
            plan[k],
            x[k]
        );
    }
    for k in 0..my {
        assert!((ctl.extra()[k] - x[m + k]).abs() < 5e-4, "w[{k}]");
    }
    // The bounds were indeed inactive, so the comparison is fair.
    assert!(
        plan.iter().step_by(2).all(|&p| p > 1.6 && p < 7.9),
        "{plan:?}"
    );
}

/// The converged SQP iterate satisfies the first-order conditions of the nonlinear problem: the
/// gradient of the true cost (by central differences) vanishes in free directions and points
/// outwards at active input bounds.
#[test]
fn sqp_solution_is_a_kkt_point_of_the_nonlinear_problem() {
    let n = 5;
    // A reference the jet can follow early and cannot later (forces P to its upper bound).
    let refs = |i: usize| if i < 2 { 34.0 } else { 39.0 };
    sqp_solution_is_a_kkt_point_for(Toy::new(n, false), request(n, refs));
    sqp_solution_is_a_kkt_point_for(Toy::ts_only(n, false), ts_only_request(n, refs));
}

fn sqp_solution_is_a_kkt_point_for(toy: Toy, req: StepRequest) {
    let n = toy.n;
    let mut ctl = SqpController::new("toy", toy, &config(n), ObjectiveKind::Tracking).unwrap();
    let out = ctl.step(&req).unwrap();
    assert_eq!(out.status, StepStatus::Converged, "{out:?}");
    assert!(
        out.iterations > 1,
        "a nonlinear problem needs more than one QP"
    );
    let u = ctl.plan().unwrap().to_vec();
    let w = ctl.extra().to_vec();
    let base = ctl.cost_of(&req, &u, &w);
    let h = 1e-6;
    let mut at_bound = 0;
    for k in 0..u.len() {
        let (lo, hi) = if k % 2 == 0 { (1.5, 8.0) } else { (1.0, 6.0) };
        let (mut up, mut um) = (u.clone(), u.clone());
        up[k] += h;
        um[k] -= h;
        let grad = (ctl.cost_of(&req, &up, &w) - ctl.cost_of(&req, &um, &w)) / (2.0 * h);
        if u[k] >= hi - 1e-4 {
            at_bound += 1;
            assert!(grad <= 1e-3, "u[{k}] at upper bound with gradient {grad}");
        } else if u[k] <= lo + 1e-4 {
            at_bound += 1;
            assert!(grad >= -1e-3, "u[{k}] at lower bound with gradient {grad}");
        } else {
            assert!(
                grad.abs() < 1e-3 * base.max(1.0),
                "∂J/∂u[{k}] = {grad} (J = {base})"
            );
        }
    }
    assert!(
        at_bound > 0,
        "the test should exercise an active bound: {u:?}"
    );
    for k in 0..w.len() {
        let (mut wp, mut wm) = (w.clone(), w.clone());
        wp[k] += h;
        wm[k] -= h;
        let grad = (ctl.cost_of(&req, &u, &wp) - ctl.cost_of(&req, &u, &wm)) / (2.0 * h);
        assert!(grad.abs() < 1e-3 * base.max(1.0), "∂J/∂w[{k}] = {grad}");
    }
}

/// Tg enters a plan only through its bound, so a controller of Ts alone plans as one of Ts and
/// Tg while Tg's bound is slack, and ignores that bound where its model has no Tg: the bound
/// is enforced only where a model predicts Tg.
#[test]
fn a_ts_only_controller_plans_as_one_of_ts_and_tg_without_the_tg_bound() {
    let n = 5;
    let refs = |i: usize| 33.0 + 1.5 * i as f64;
    let plan_of = |toy: Toy, req: StepRequest, tg_max_c: f64| {
        let mut cfg = config(n);
        cfg.limits.outputs.tg_c.max = tg_max_c;
        let mut ctl = SqpController::new("toy", toy, &cfg, ObjectiveKind::Tracking).unwrap();
        let out = ctl.step(&req).unwrap();
        assert_eq!(out.status, StepStatus::Converged, "{out:?}");
        ctl.plan().unwrap().to_vec()
    };
    let ts_only = plan_of(Toy::ts_only(n, false), ts_only_request(n, refs), 80.0);
    let both = plan_of(Toy::new(n, false), request(n, refs), 80.0);
    let gap = largest_gap(&ts_only, &both);
    assert!(gap < 1e-5, "plans {gap} apart with Tg's bound slack");
    // A Tg bound of 45 °C (planned at 43 °C with the back-off) binds the toy's Tg (base + 10 +
    // half the Ts rise): the controller of Ts and Tg heats less; the one of Ts alone cannot
    // see it and plans as before.
    let capped = plan_of(Toy::new(n, false), request(n, refs), 45.0);
    let ts_only_capped = plan_of(Toy::ts_only(n, false), ts_only_request(n, refs), 45.0);
    assert!(largest_gap(&capped, &both) > 0.1, "{capped:?} vs {both:?}");
    assert!(largest_gap(&ts_only_capped, &ts_only) < 1e-9);
}

/// The jet's own input bounds (a real jet's 1.5–5 W) hold for every planned input.
#[test]
fn the_plan_keeps_the_jets_own_input_bounds() {
    let n = 5;
    let mut cfg = config(n);
    cfg.limits.inputs.power_w.max = 5.0;
    let req = ts_only_request(n, |_| 41.0);
    let mut ctl =
        SqpController::new("toy", Toy::ts_only(n, false), &cfg, ObjectiveKind::Tracking).unwrap();
    let out = ctl.step(&req).unwrap();
    let plan = ctl.plan().unwrap();
    assert!(plan.iter().step_by(2).all(|&p| p <= 5.0 + 1e-9), "{plan:?}");
    assert!(
        (out.input.power_w - 5.0).abs() < 1e-4,
        "a reference out of reach takes the jet's highest power: {out:?}"
    );
    assert!(cfg.limits.inputs.contains(out.input));
}

#[test]
fn dose_objective_converges_to_the_target() {
    let n = 5;
    let toy = Toy::new(n, false);
    let cfg = config(n);
    let mut ctl = SqpController::new("toy", toy, &cfg, ObjectiveKind::Dose).unwrap();
    let mut req = request(n, |_| 0.0);
    // Past Ts of 40 °C: reachable dose rates are around 0.03 min per sample.
    req.past.y = [40.0, 60.0].repeat(5);
    req.objective = Objective::Dose {
        delivered_cem_min: 0.1,
        target_cem_min: 0.12,
    };
    let out = ctl.step(&req).unwrap();
    assert_eq!(out.status, StepStatus::Converged, "{out:?}");
    let dose = 0.1
        + ctl
            .predicted_outputs()
            .iter()
            .map(|y| crate::plant::cem_increment_min(y[0], 0.5))
            .sum::<f64>();
    assert!((dose - 0.12).abs() < 1e-3, "predicted final dose {dose}");
}

#[test]
fn failures_fall_back_within_bounds_and_are_counted() {
    let n = 4;
    let mut toy = Toy::new(n, false);
    let cfg = config(n);
    let req = request(n, |_| 35.0);
    let mut ctl = SqpController::new("toy", toy.clone(), &cfg, ObjectiveKind::Tracking).unwrap();
    let good = ctl.step(&req).unwrap();
    // A predictor that starts returning NaN: the shifted previous plan is applied.
    toy.poison = true;
    let mut poisoned = SqpController::new("toy", toy, &cfg, ObjectiveKind::Tracking).unwrap();
    let first = poisoned.step(&req).unwrap();
    assert_eq!(first.status, StepStatus::Fallback);
    assert_eq!(first.input.power_w, 1.5, "no plan yet: minimum power");
    assert_eq!(first.fallbacks, 1);
    let second = poisoned.step(&req).unwrap();
    assert_eq!(second.fallbacks, 2);
    for out in [&good, &first, &second] {
        assert!(crate::limits::INPUT_BOUNDS.contains(out.input), "{out:?}");
    }
}

#[test]
fn bad_requests_are_errors_and_leave_the_plan_alone() {
    let n = 4;
    let mut ctl = SqpController::new(
        "toy",
        Toy::new(n, false),
        &config(n),
        ObjectiveKind::Tracking,
    )
    .unwrap();
    ctl.step(&request(n, |_| 35.0)).unwrap();
    let plan = ctl.plan().unwrap().to_vec();
    let mut short = request(n, |_| 35.0);
    short.past.y.truncate(short.past.y.len() - 2);
    assert!(matches!(ctl.step(&short), Err(ControlError::BadWindow(_))));
    let mut nan = request(n, |_| 35.0);
    nan.past.y[2 * 2] = f64::NAN;
    assert!(matches!(ctl.step(&nan), Err(ControlError::BadWindow(_))));
    assert!(matches!(
        ctl.step(&request(n, |i| if i == 1 { f64::NAN } else { 35.0 })),
        Err(ControlError::BadObjective(_))
    ));
    assert!(matches!(
        ctl.step(&request(n + 1, |_| 35.0)),
        Err(ControlError::BadObjective(_))
    ));
    assert_eq!(ctl.plan().unwrap(), &plan[..]);
}

/// Whenever the shipped SQP tolerances report convergence, the plan is within `tol_step` of
/// the tightly converged solution: the convergence test's distance estimate is not optimistic.
/// The first reference must converge. The second is the KKT test's (P at its bound,
/// Gauss–Newton contracting by only ≈ 0.7 per iteration), where a test on the relative cost
/// decrease alone stopped 0.03 W short and claimed convergence; it may instead end at the
/// iteration cap, reported as such.
#[test]
fn shipped_tolerances_stop_within_tol_step_of_the_solution() {
    let n = 5;
    let mut shipped = config(n);
    shipped.sqp = ControlConfig::default().sqp;
    for (k, req) in [
        request(n, |i| 34.0 + 0.5 * i as f64),
        request(n, |i| if i < 2 { 34.0 } else { 39.0 }),
    ]
    .into_iter()
    .enumerate()
    {
        let toy = || Toy::new(n, false);
        let mut tight =
            SqpController::new("toy", toy(), &config(n), ObjectiveKind::Tracking).unwrap();
        tight.step(&req).unwrap();
        let mut ctl = SqpController::new("toy", toy(), &shipped, ObjectiveKind::Tracking).unwrap();
        let out = ctl.step(&req).unwrap();
        let err = largest_gap(ctl.plan().unwrap(), tight.plan().unwrap());
        match out.status {
            StepStatus::Converged => assert!(
                err < shipped.sqp.tol_step,
                "reference {k}: converged {err} W from the solution after {} iterations",
                out.iterations
            ),
            // The slowly contracting case may use up the iterations; then it says so, and its
            // iterate is still close.
            StepStatus::MaxIterations if k == 1 => assert!(err < 0.05, "reference {k}: {err} W"),
            other => panic!(
                "reference {k}: {other:?} after {} iterations",
                out.iterations
            ),
        }
    }
}

/// The request after `req` (Ts and Tg) when `applied` was applied and `measured` came in: the
/// window's oldest pair drops out, the new pair comes in, and the window continues.
fn next_request(req: &StepRequest, applied: Inputs, measured: [f64; 2]) -> StepRequest {
    let mut next = req.clone();
    next.past.u.remove(0);
    next.past.u.push(applied);
    next.past.y.drain(..2);
    next.past.y.extend(measured);
    next.last_input = applied;
    next.continues = true;
    next
}

/// With a disturbance gain of 1 the estimate is the last one-step prediction error, and it
/// shifts every predicted output by that amount.
#[test]
fn disturbance_estimate_is_the_one_step_error_and_shifts_the_prediction() {
    let n = 4;
    let mut cfg = config(n);
    cfg.disturbance.gain = 1.0;
    let toy = Toy::new(n, true);
    let mut ctl = SqpController::new("toy", toy.clone(), &cfg, ObjectiveKind::Tracking).unwrap();
    let req = request(n, |_| 34.0);
    let first = ctl.step(&req).unwrap();
    // What the predictor alone expects for the newest sample of the next window.
    let mut model = toy;
    model.set_context(&req.past, req.distance_mm).unwrap();
    let mut y = vec![0.0; 2 * n];
    model.predict(ctl.plan().unwrap(), &mut y, None);
    // A measurement 0.7 °C above the expectation (Tg 0.3 below) comes in.
    let next = next_request(&req, first.input, [y[0] + 0.7, y[1] - 0.3]);
    ctl.step(&next).unwrap();
    model.set_context(&next.past, next.distance_mm).unwrap();
    model.predict(ctl.plan().unwrap(), &mut y, None);
    let w = ctl.extra();
    for (i, p) in ctl.predicted_outputs().iter().enumerate() {
        assert!((p[0] - (y[2 * i] + w[2 * i] + 0.7)).abs() < 1e-9, "Ts[{i}]");
        assert!(
            (p[1] - (y[2 * i + 1] + w[2 * i + 1] - 0.3)).abs() < 1e-9,
            "Tg[{i}]"
        );
    }
}

/// With `measurement_weight` α the predictor reads the newest sample as `ŷ + b + α (y − ŷ − b)`
/// (the one-step expectation, the estimate before the step, the raw measurement), while the
/// estimate itself follows the raw measurement; after a gap it reads the measurements again.
/// Checked against the toy predictor given that window by hand.
#[test]
fn a_measurement_weight_filters_the_newest_sample_of_the_window() {
    let n = 4;
    let (alpha, gain) = (0.25, 0.5);
    let mut cfg = config(n);
    cfg.disturbance.gain = gain;
    cfg.disturbance.measurement_weight = alpha;
    let toy = Toy::new(n, true);
    let mut ctl = SqpController::new("toy", toy.clone(), &cfg, ObjectiveKind::Tracking).unwrap();
    let req = request(n, |_| 34.0);
    let first = ctl.step(&req).unwrap();
    let mut model = toy;
    // The first estimate: the model's error at the held input's steady state.
    model.set_context(&req.past, req.distance_mm).unwrap();
    let mut held = vec![0.0; 2 * n];
    let u_held: Vec<f64> = [4.0, 3.0].repeat(n);
    model.predict(&u_held, &mut held, None);
    let b0 = [33.0 - held[0], 50.0 - held[1]];
    let mut y = vec![0.0; 2 * n];
    model.predict(ctl.plan().unwrap(), &mut y, None);
    let expected = [y[0], y[1]];
    let measured = [expected[0] + 0.7, expected[1] - 0.3];
    let next = next_request(&req, first.input, measured);
    ctl.step(&next).unwrap();

    let mut seen = next.clone();
    let at = seen.past.y.len() - 2;
    for i in 0..2 {
        let prior = expected[i] + b0[i];
        seen.past.y[at + i] = prior + alpha * (measured[i] - prior);
    }
    let bias: Vec<f64> = (0..2)
        .map(|i| b0[i] + gain * (measured[i] - expected[i] - b0[i]))
        .collect();
    let check = |ctl: &SqpController<Toy>, window: &PastWindow, bias: &[f64]| {
        let mut model = Toy::new(n, true);
        model.set_context(window, 4.0).unwrap();
        let mut y = vec![0.0; 2 * n];
        model.predict(ctl.plan().unwrap(), &mut y, None);
        let w = ctl.extra();
        for (i, p) in ctl.predicted_outputs().iter().enumerate() {
            for r in 0..2 {
                let want = y[2 * i + r] + w[2 * i + r] + bias[r];
                assert!(
                    (p[r] - want).abs() < 1e-9,
                    "output {r} at {i}: {} against {want}",
                    p[r]
                );
            }
        }
    };
    check(&ctl, &seen.past, &bias);
    // The filter moved the context: the raw window would have predicted otherwise.
    let mut raw = Toy::new(n, true);
    raw.set_context(&next.past, 4.0).unwrap();
    assert!((raw.base - seen.past.y.iter().step_by(2).sum::<f64>() / 5.0).abs() > 1e-3);

    // A gap: the window as measured again, the estimate restarted from the held input.
    let mut after_gap = next.clone();
    after_gap.continues = false;
    ctl.step(&after_gap).unwrap();
    let mut model = Toy::new(n, true);
    model.set_context(&after_gap.past, 4.0).unwrap();
    let u_last: Vec<f64> = [after_gap.last_input.power_w, after_gap.last_input.flow_slm].repeat(n);
    model.predict(&u_last, &mut held, None);
    let newest = &after_gap.past.y[at..];
    let restarted = [newest[0] - held[0], newest[1] - held[1]];
    check(&ctl, &after_gap.past, &restarted);
}

/// A small tracking QP (horizon 2, no extra variables) and its data, for the solver-reuse
/// tests: a step of the reference with a linear prediction `y = f0 + J u`.
fn small_qp() -> (super::qp::PredictiveQp, Vec<f64>, DMatrix<f64>, Vec<f64>) {
    use super::qp::{CostWeights, PredictiveQp};
    let n = 2;
    let weights = CostWeights {
        ts: vec![10.0; n],
        r: [0.1, 0.1],
        dose: 0.0,
        slack_quadratic: 1e3,
        slack_linear: 1e2,
        bounds: super::qp::PlanBounds {
            inputs: crate::limits::INPUT_BOUNDS,
            outputs: vec![
                crate::limits::Interval {
                    min: 25.0,
                    max: 42.0,
                },
                crate::limits::OUTPUT_BOUNDS.tg_c,
            ],
        },
    };
    let qp = PredictiveQp::new(
        n,
        weights,
        DMatrix::zeros(0, 0),
        DMatrix::zeros(2 * n, 0),
        false,
    )
    .unwrap();
    let f0 = vec![35.0, 50.0, 35.0, 50.0];
    let jac = DMatrix::from_fn(2 * n, 2 * n, |r, c| if c <= r { 0.8 } else { 0.0 });
    let u0 = vec![3.0, 3.0, 3.0, 3.0];
    (qp, f0, jac, u0)
}

/// Clarabel's own clock adds the setup and every earlier solve's post-processing of a reused
/// solver (upstream Clarabel.rs issue 233): with its time limit in charge, a solver reused for
/// tens of thousands of solves times out at every later one. The QP keeps its deadline on its
/// own clock, so the 100,000th solve meets a 5 ms deadline as the first did, although Clarabel's
/// clock has by then run past 5 ms. (Misses of a thread the test machine preempts for longer
/// than the deadline are tolerated up to 10 %: 1.3 % were measured with three builds running
/// beside the tests on two cores; the defect made every solve after the point where Clarabel's
/// clock passes 5 ms miss, two thirds of them here.)
#[test]
fn a_solver_reused_for_100k_solves_still_meets_its_deadline() {
    use super::qp::{QpData, QpError, QpObjective};
    use std::time::{Duration, Instant};
    const SOLVES: u32 = 100_000;
    const DEADLINE: Duration = Duration::from_millis(5);
    let (mut qp, f0, jac, u0) = small_qp();
    let mut missed = 0u32;
    for k in 0..SOLVES {
        let r = 36.0 + (k % 7) as f64 * 0.5;
        let refs = [r, r];
        let data = QpData {
            f: &f0,
            J: &jac,
            u0: &u0,
            w0: &[],
            objective: QpObjective::Tracking(&refs),
            u_last: [3.0, 3.0],
        };
        match qp.solve(&data, Instant::now() + DEADLINE) {
            Ok(s) => assert!(s.u.iter().all(|u| u.is_finite())),
            Err(QpError::Deadline { .. }) => missed += 1,
            Err(e) => panic!("solve {k}: {e}"),
        }
    }
    assert!(
        missed <= SOLVES / 10,
        "{missed} of {SOLVES} solves missed a {DEADLINE:?} deadline"
    );
    // The condition under which Clarabel's own time limit would have failed every solve.
    assert!(
        qp.clarabel_clock_s() > DEADLINE.as_secs_f64(),
        "Clarabel's clock reads {} s: this test no longer reaches the case it guards",
        qp.clarabel_clock_s()
    );
}

/// A deadline that has passed stops the solve at its first check, with a typed error; the SQP
/// then falls back (first iteration) within the bounds.
#[test]
fn a_passed_deadline_stops_the_qp_and_the_step_falls_back() {
    use super::qp::{QpData, QpError, QpObjective};
    use std::time::Instant;
    let (mut qp, f0, jac, u0) = small_qp();
    let refs = [38.0, 38.0];
    let data = QpData {
        f: &f0,
        J: &jac,
        u0: &u0,
        w0: &[],
        objective: QpObjective::Tracking(&refs),
        u_last: [3.0, 3.0],
    };
    let err = qp.solve(&data, Instant::now()).unwrap_err();
    assert!(matches!(err, QpError::Deadline { .. }), "{err:?}");
    // The same solver still solves once given time.
    let later = Instant::now() + std::time::Duration::from_secs(1);
    assert!(qp.solve(&data, later).is_ok());

    let n = 4;
    let mut cfg = config(n);
    cfg.sqp.max_time_ms = 0.0;
    let mut ctl =
        SqpController::new("toy", Toy::new(n, false), &cfg, ObjectiveKind::Tracking).unwrap();
    let out = ctl.step(&request(n, |_| 36.0)).unwrap();
    assert_eq!(out.status, StepStatus::Fallback);
    assert!(crate::limits::INPUT_BOUNDS.contains(out.input));
}

/// At the first step after a start (or a gap) the disturbance estimate is the model's error at
/// the steady state of the held input: what the model predicts for holding it, against the
/// newest measurement. A window that does not continue the last step's restarts it.
#[test]
fn the_first_step_starts_the_disturbance_from_the_held_input() {
    let n = 4;
    let mut cfg = config(n);
    cfg.disturbance.gain = 0.5;
    let toy = Toy::new(n, true);
    let mut ctl = SqpController::new("toy", toy.clone(), &cfg, ObjectiveKind::Tracking).unwrap();
    let mut req = request(n, |_| 34.0);
    req.past.y[2 * 4] = 35.0;
    // Holding (4 W, 3 slm) the toy predicts its base, the mean past Ts (33.4 °C), and Tg
    // 10 °C above it: the estimate starts at (+1.6, +6.6) °C.
    let expected_bias = [35.0 - 33.4, 50.0 - 43.4];
    let check = |ctl: &SqpController<Toy>, req: &StepRequest| {
        let mut model = toy.clone();
        model.set_context(&req.past, req.distance_mm).unwrap();
        let mut y = vec![0.0; 2 * n];
        model.predict(ctl.plan().unwrap(), &mut y, None);
        let w = ctl.extra();
        for (i, p) in ctl.predicted_outputs().iter().enumerate() {
            let ts = y[2 * i] + w[2 * i] + expected_bias[0];
            let tg = y[2 * i + 1] + w[2 * i + 1] + expected_bias[1];
            assert!((p[0] - ts).abs() < 1e-9, "Ts[{i}] {} vs {ts}", p[0]);
            assert!((p[1] - tg).abs() < 1e-9, "Tg[{i}] {} vs {tg}", p[1]);
        }
    };
    ctl.step(&req).unwrap();
    check(&ctl, &req);
    // The same window again, not continuing the first: the estimate starts over, the same.
    ctl.step(&req).unwrap();
    check(&ctl, &req);
}

/// After a one-step error the estimate did not expect, the controller plans further below the
/// Ts bound (the error back-off), and back at the bound once the errors have died away.
#[test]
fn an_unexplained_error_backs_the_plan_off_the_ts_bound() {
    let n = 4;
    let mut cfg = config(n);
    cfg.disturbance.gain = 0.5;
    cfg.disturbance.error_backoff = 2.0;
    cfg.weights.ts_backoff_c = 0.5;
    let mut ctl =
        SqpController::new("toy", Toy::new(n, true), &cfg, ObjectiveKind::Tracking).unwrap();
    // A reference above the bound: the plan sits at the bound it plans with.
    let mut req = request(n, |_| 45.0);
    let highest = |ctl: &SqpController<Toy>| {
        ctl.predicted_outputs()
            .iter()
            .map(|y| y[0])
            .fold(f64::NEG_INFINITY, f64::max)
    };
    let first = ctl.step(&req).unwrap();
    assert!((highest(&ctl) - 42.0).abs() < 0.05, "{}", highest(&ctl));
    // The next measurement is 2 °C above the prediction, more above what the model alone
    // expected: the unexplained error is at least 2 °C, its mean square at least 0.1·2², so
    // the plan backs off by at least 2·√0.4 = 1.26 °C more. Without the error back-off it
    // stays at the bound.
    let expected = ctl.predicted_outputs()[0].clone();
    req.past.u.remove(0);
    req.past.u.push(first.input);
    req.past.y.drain(..2);
    req.past.y.extend([expected[0] + 2.0, expected[1]]);
    req.last_input = first.input;
    req.continues = true;
    let mut plain_cfg = cfg.clone();
    plain_cfg.disturbance.error_backoff = 0.0;
    let mut plain = SqpController::new(
        "toy",
        Toy::new(n, true),
        &plain_cfg,
        ObjectiveKind::Tracking,
    )
    .unwrap();
    plain.step(&request(n, |_| 45.0)).unwrap();
    ctl.step(&req).unwrap();
    plain.step(&req).unwrap();
    assert!((highest(&plain) - 42.0).abs() < 0.05, "{}", highest(&plain));
    assert!(
        highest(&ctl) < 42.0 - 1.2 && highest(&ctl) > 36.0,
        "{}",
        highest(&ctl)
    );
}

/// A reference above the Ts bound at the end of the horizon (a reference step entering the
/// preview) makes the soft Ts bound active where the prediction curves. Without the
/// second-order correction every full step overshoots the bound and is halved; with it the
/// SQP converges in fewer iterations, to the same point.
#[test]
fn the_second_order_correction_reaches_the_same_point_in_fewer_iterations() {
    let n = 5;
    let req = request(n, |i| if i < 3 { 36.0 } else { 45.0 });
    let solve = |correction: bool| {
        let mut c = config(n);
        c.sqp.second_order_correction = correction;
        let toy = Toy {
            convex: true,
            ..Toy::new(n, false)
        };
        let mut ctl = SqpController::new("toy", toy, &c, ObjectiveKind::Tracking).unwrap();
        let out = ctl.step(&req).unwrap();
        assert_eq!(out.status, StepStatus::Converged, "{correction}: {out:?}");
        (
            out.iterations,
            ctl.plan().unwrap().to_vec(),
            ctl.predicted_outputs(),
        )
    };
    let (halved, plan_halved, _) = solve(false);
    let (corrected, plan_corrected, predicted) = solve(true);
    let gap = largest_gap(&plan_halved, &plan_corrected);
    assert!(gap < 1e-6, "the two converge {gap} W apart");
    assert!(
        corrected < halved,
        "{corrected} iterations with the correction, {halved} without"
    );
    // The bound is what the test is about: the planned Ts reaches it.
    let ts_max = crate::limits::OUTPUT_BOUNDS.ts_c.max - config(n).weights.ts_backoff_c;
    let top = predicted.iter().map(|y| y[0]).fold(f64::MIN, f64::max);
    assert!((top - ts_max).abs() < 0.05, "planned Ts peaks at {top} °C");
}

/// Where Gauss–Newton contracts slowly along one direction (the input at its bound, ≈ 0.7
/// per iteration, the case of the KKT test), the extrapolation reaches the point the plain
/// iteration converges to in fewer iterations.
#[test]
fn the_extrapolation_reaches_the_same_point_in_fewer_iterations() {
    let n = 5;
    let req = request(n, |i| if i < 2 { 34.0 } else { 39.0 });
    let solve = |extrapolate: bool| {
        let mut c = config(n);
        c.sqp.extrapolate = extrapolate;
        let mut ctl =
            SqpController::new("toy", Toy::new(n, false), &c, ObjectiveKind::Tracking).unwrap();
        let out = ctl.step(&req).unwrap();
        assert_eq!(out.status, StepStatus::Converged, "{extrapolate}: {out:?}");
        (out.iterations, ctl.plan().unwrap().to_vec())
    };
    let (plain, plan_plain) = solve(false);
    let (extrapolated, plan_extrapolated) = solve(true);
    let gap = largest_gap(&plan_plain, &plan_extrapolated);
    assert!(gap < 1e-5, "the two converge {gap} W apart");
    assert!(
        extrapolated < plain,
        "{extrapolated} iterations with the extrapolation, {plain} without"
    );
}

/// The real-time iteration converges its first step and any step after a gap (there is no plan
/// to improve), and otherwise solves one QP per step and takes its step in full: one
/// iteration, `max_iterations`, and a point the converged SQP improves on.
#[test]
fn the_real_time_iteration_solves_one_qp_per_step_after_a_converged_first() {
    let n = 5;
    let mut c = config(n);
    // A fixed problem from sample to sample: no disturbance estimate moving the outputs.
    c.disturbance.gain = 0.0;
    let converged_config = c.clone();
    c.sqp.real_time_iteration = true;
    let toy = Toy::new(n, false);
    let mut rti = SqpController::new("toy", toy.clone(), &c, ObjectiveKind::Tracking).unwrap();
    let mut sqp =
        SqpController::new("toy", toy, &converged_config, ObjectiveKind::Tracking).unwrap();
    let first = request(n, |_| 34.0);
    let (a, b) = (rti.step(&first).unwrap(), sqp.step(&first).unwrap());
    assert_eq!(
        (a.status, a.iterations),
        (StepStatus::Converged, b.iterations)
    );
    assert!(b.iterations > 1, "the toy needs iterations: {b:?}");
    assert!(largest_gap(rti.plan().unwrap(), sqp.plan().unwrap()) < 1e-9);
    // A reference step: the converged SQP iterates, the RTI solves one QP.
    let mut step = request(n, |i| if i < 2 { 34.0 } else { 38.0 });
    step.continues = true;
    let mut costs = Vec::new();
    for k in 0..4 {
        let out = rti.step(&step).unwrap();
        assert_eq!(
            (out.status, out.iterations),
            (StepStatus::MaxIterations, 1),
            "{k}"
        );
        let u = rti.plan().unwrap().to_vec();
        let w = rti.extra().to_vec();
        costs.push(rti.cost_of(&step, &u, &w));
    }
    let reference = sqp.step(&step).unwrap();
    assert!(reference.iterations > 1, "{reference:?}");
    let optimum = {
        let (u, w) = (sqp.plan().unwrap().to_vec(), sqp.extra().to_vec());
        sqp.cost_of(&step, &u, &w)
    };
    assert!(
        costs.iter().all(|&k| k >= optimum - 1e-9),
        "{costs:?} below the converged {optimum}"
    );
    assert!(
        costs[0] > optimum + 1e-6,
        "one QP reached the optimum: {costs:?}"
    );
    // A window that does not continue the last step's (a gap, a reset) converges again.
    let mut after_gap = request(n, |_| 36.0);
    after_gap.continues = false;
    let out = rti.step(&after_gap).unwrap();
    assert!(
        out.status == StepStatus::Converged && out.iterations > 1,
        "{out:?}"
    );
}

/// Where every full step overshoots a soft output bound and the line search halves it (the
/// convex drive against the Ts bound, as in the second-order correction's test), a short
/// accepted step or a small fall of the cost says nothing about the distance left: the step
/// converges only once the QP's full step at the iterate, its KKT residual in W or slm, is
/// below `tol_step`, and then stands within that of the KKT point a tolerance of 10⁻⁹ reaches.
#[test]
fn a_halved_step_converges_only_at_the_kkt_point() {
    let n = 5;
    let req = request(n, |i| if i < 3 { 36.0 } else { 45.0 });
    let toy = Toy {
        convex: true,
        ..Toy::new(n, false)
    };
    let solve = |tol_step: f64| {
        let mut c = config(n);
        c.sqp.tol_step = tol_step;
        c.sqp.extrapolate = false;
        let mut ctl = SqpController::new("toy", toy.clone(), &c, ObjectiveKind::Tracking).unwrap();
        let out = ctl.step(&req).unwrap();
        assert_eq!(out.status, StepStatus::Converged, "{tol_step}: {out:?}");
        (out.iterations, ctl.plan().unwrap().to_vec())
    };
    let (exact_iterations, exact) = solve(1e-9);
    for tol in [1e-2, 1e-3] {
        let (iterations, plan) = solve(tol);
        let gap = largest_gap(&plan, &exact);
        assert!(
            gap < tol,
            "tol_step {tol}: {gap} W or slm from the KKT point after {iterations} iterations"
        );
        assert!(
            iterations < exact_iterations,
            "{iterations} {exact_iterations}"
        );
    }
}
