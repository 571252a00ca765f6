//! The SQP's optimum on the shipped NPV-DeePC over `tracking` (issue #30, item 5), with the
//! disturbance estimate off so that every step is a fixed nonlinear programme: the cold first
//! step is a KKT point of its problem (its Tg bound active), and every converged step is at the
//! optimum a solve to a far tighter tolerance reaches.

use appj::control::config::ObjectiveKind;
use appj::control::ensemble::EnsemblePredictor;
use appj::control::sqp::SqpController;
use appj::control::{ControlConfig, Controller, Objective, PastWindow, StepRequest};
use appj::plant::{Plant, PlantModel, SAMPLE_TIME_S};
use appj::scenario;
use std::path::Path;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn npv(config: &ControlConfig) -> SqpController<EnsemblePredictor> {
    let models = appj::nn::ensemble::load_members(&root().join("models/npv-c3")).unwrap();
    let p = EnsemblePredictor::new(
        &models,
        config.horizons.t_ini,
        config.horizons.n,
        &config.neural,
    )
    .unwrap();
    SqpController::new("NPV-DeePC", p, config, ObjectiveKind::Tracking).unwrap()
}

/// The first request of `tracking` (noise-free), as `appj experiment tracking` makes it.
fn first_request(c: &dyn Controller) -> StepRequest {
    let (t_ini, n) = (c.t_ini(), c.horizon());
    let u0 = scenario::INITIAL_INPUT;
    let distance = scenario::tracking_distance();
    let d0 = distance.at(0.0);
    let mut plant = Plant::new(&PlantModel::default(), u0, d0).unwrap();
    let mut past = PastWindow::with_capacity(t_ini, c.outputs().len());
    for _ in 0..t_ini {
        let y = plant.advance(u0, d0, SAMPLE_TIME_S).unwrap();
        past.push_plant_keeping(t_ini, c.outputs(), u0, y, d0);
    }
    let reference = scenario::Reference::Tracking;
    StepRequest {
        past,
        objective: Objective::Tracking {
            ts_ref_c: (1..=n)
                .map(|i| reference.at(i as f64 * SAMPLE_TIME_S))
                .collect(),
        },
        last_input: u0,
        distance_mm: d0,
        continues: false,
    }
}

/// The shipped configuration with the disturbance estimate off, and the same with tolerances
/// far tighter than any control step needs (the reference optimum).
fn configs() -> (ControlConfig, ControlConfig) {
    let mut config = ControlConfig::load(&root().join("configs/control.toml")).unwrap();
    config.disturbance.gain = 0.0;
    let mut tight = config.clone();
    tight.sqp.tol_step = 1e-10;
    tight.sqp.max_iterations = 500;
    tight.sqp.max_time_ms = 1e6;
    (config, tight)
}

/// The true cost of the controller's last plan.
fn cost_of_plan(c: &mut SqpController<EnsemblePredictor>, req: &StepRequest) -> f64 {
    let (u, w) = (c.plan().unwrap().to_vec(), c.extra().to_vec());
    c.cost_of(req, &u, &w)
}

/// The cold first step (8 iterations, cost 0.457, P 5.674 W, q 2.470 slm) is the optimum of the
/// controller's own problem: its first planned Tg sits on the planned bound, 80 °C less the
/// 2 °C back-off, and the gradient of the rest of the cost is that of the bound times a
/// multiplier within the exact penalty's [0, `slack_linear`], to finite-difference accuracy.
/// The 0.414 an outside IPOPT reached from the same start is the optimum of the problem without
/// the back-off (Tg ≤ 80 °C), which the SQP reaches too.
#[test]
fn the_first_tracking_step_is_the_optimum_of_its_problem() {
    use appj::control::sqp::Predictor;
    let (config, tight) = configs();
    let mut ctl = npv(&config);
    let req = first_request(&ctl);
    let out = ctl.step(&req).unwrap();
    assert_eq!(out.status, appj::control::StepStatus::Converged, "{out:?}");
    let cost = cost_of_plan(&mut ctl, &req);
    let mut reference = npv(&tight);
    reference.step(&req).unwrap();
    let optimum = cost_of_plan(&mut reference, &req);
    let residual = ctl.kkt_residual();
    eprintln!(
        "first step: {} iterations, cost {cost:.6}, optimum {optimum:.6}, relative gap {:.2e}, \
         KKT residual {residual:.2e} W or slm",
        out.iterations,
        (cost - optimum) / optimum
    );
    assert!(
        (cost - optimum).abs() <= 1e-6 * optimum,
        "{cost} against {optimum}"
    );
    assert!(residual < config.sqp.tol_step, "KKT residual {residual}");
    // The first-order conditions with the Tg bound of the first sample active.
    let (u, w) = (ctl.plan().unwrap().to_vec(), ctl.extra().to_vec());
    let nu = u.len();
    let models = appj::nn::ensemble::load_members(&root().join("models/npv-c3")).unwrap();
    let (t_ini, n) = (config.horizons.t_ini, config.horizons.n);
    let mut p = EnsemblePredictor::new(&models, t_ini, n, &config.neural).unwrap();
    p.set_context(&req.past, req.distance_mm).unwrap();
    let e = p.extra_map();
    let ny = ctl.outputs().len();
    let tg = ctl
        .outputs()
        .index_of(appj::signals::OutputSignal::Tg)
        .expect("the shipped NPV-DeePC predicts Tg");
    let tg_max = config.limits.outputs.tg_c.max - config.weights.tg_backoff_c;
    let mut y = vec![0.0; ny * n];
    let mut tg1 = |x: &[f64]| {
        p.predict(&x[..nu], &mut y, None);
        y[tg]
            + (0..x.len() - nu)
                .map(|k| e[(tg, k)] * x[nu + k])
                .sum::<f64>()
    };
    let x = [u, w].concat();
    assert!((tg1(&x) - tg_max).abs() < 1e-6, "Tg(1) = {}", tg1(&x));
    let (sq, sl) = (config.weights.slack_quadratic, config.weights.slack_linear);
    let h = 1e-6;
    let (mut smooth_gradient, mut bound_gradient) = (vec![0.0; x.len()], vec![0.0; x.len()]);
    for k in 0..x.len() {
        let (mut xp, mut xm) = (x.clone(), x.clone());
        xp[k] += h;
        xm[k] -= h;
        let mut smooth = |x: &[f64]| {
            let tg = tg1(x);
            let s = (tg - tg_max).max(0.0);
            (
                ctl.cost_of(&req, &x[..nu], &x[nu..]) - sq * s * s - sl * s,
                tg,
            )
        };
        let ((jp, tp), (jm, tm)) = (smooth(&xp), smooth(&xm));
        smooth_gradient[k] = (jp - jm) / (2.0 * h);
        bound_gradient[k] = (tp - tm) / (2.0 * h);
    }
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    let mu = -dot(&smooth_gradient, &bound_gradient) / dot(&bound_gradient, &bound_gradient);
    let residual = smooth_gradient
        .iter()
        .zip(&bound_gradient)
        .map(|(g, a)| (g + mu * a).abs())
        .fold(0.0, f64::max);
    let scale = smooth_gradient.iter().fold(0.0f64, |m, g| m.max(g.abs()));
    assert!((0.0..=sl).contains(&mu), "multiplier {mu}");
    assert!(
        residual < 1e-3 * scale,
        "KKT residual {residual} against a gradient of {scale}"
    );
    // Without the back-off: the outside IPOPT's optimum.
    let mut unbacked = config.clone();
    unbacked.weights.tg_backoff_c = 0.0;
    let mut ctl = npv(&unbacked);
    let out = ctl.step(&req).unwrap();
    let cost = cost_of_plan(&mut ctl, &req);
    assert!((cost - 0.414).abs() < 5e-4, "{cost} {out:?}");
}

/// Every step of `tracking` (noise-free, the disturbance estimate off) that reports `Converged`
/// is at the optimum a solve from the same request to a tolerance of 10⁻¹⁰ reaches, to 10⁻⁶ of
/// its cost (the target), and its first input within 10⁻⁴ W or slm of it.
#[test]
fn every_converged_tracking_step_is_at_its_optimum() {
    let (config, tight) = configs();
    let mut ctl = npv(&config);
    let mut reference = npv(&tight);
    let mut req = first_request(&ctl);
    let distance = scenario::tracking_distance();
    let u0 = scenario::INITIAL_INPUT;
    let mut plant = Plant::new(&PlantModel::default(), u0, distance.at(0.0)).unwrap();
    for _ in 0..ctl.t_ini() {
        plant.advance(u0, distance.at(0.0), SAMPLE_TIME_S).unwrap();
    }
    let steps = (scenario::TRACKING_DURATION_S / SAMPLE_TIME_S).round() as usize;
    let reference_ts = scenario::Reference::Tracking;
    let mut short = Vec::new();
    // (step, relative gap to the optimum, KKT residual) of every converged step.
    let mut converged = Vec::new();
    for k in 0..steps {
        let t = k as f64 * SAMPLE_TIME_S;
        req.objective.set_tracking(
            (1..=ctl.horizon()).map(|i| reference_ts.at(t + i as f64 * SAMPLE_TIME_S)),
        );
        let d = distance.at(t);
        req.distance_mm = d;
        req.continues = k > 0;
        let out = ctl.step(&req).unwrap();
        reference.step(&req).unwrap();
        let (cost, optimum) = (
            cost_of_plan(&mut ctl, &req),
            cost_of_plan(&mut reference, &req),
        );
        let (a, b) = (ctl.plan().unwrap(), reference.plan().unwrap());
        let first_gap = (a[0] - b[0]).abs().max((a[1] - b[1]).abs());
        let gap = (cost - optimum) / optimum.abs();
        if out.status == appj::control::StepStatus::Converged {
            converged.push((k, gap, ctl.kkt_residual()));
            if gap > 1e-6 || first_gap > 1e-4 {
                short.push((k, out.iterations, cost, optimum, first_gap));
            }
        }
        let y = plant.advance(out.input, d, SAMPLE_TIME_S).unwrap();
        req.past
            .push_plant_keeping(ctl.t_ini(), ctl.outputs(), out.input, y, d);
        req.last_input = out.input;
    }
    // What the run shows (`--nocapture`): the worst relative gap to the optimum and the
    // largest KKT residual any converged step reported, and the first step's.
    let worst_gap = converged
        .iter()
        .copied()
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap();
    let worst_residual = converged
        .iter()
        .copied()
        .max_by(|a, b| a.2.total_cmp(&b.2))
        .unwrap();
    let mut gaps: Vec<f64> = converged.iter().map(|c| c.1).collect();
    gaps.sort_by(f64::total_cmp);
    eprintln!(
        "{} of {steps} steps converged; relative gap to the optimum: worst {:.2e} (step {}), \
         median {:.2e}, first step {:.2e}; KKT residual (W or slm): largest {:.2e} (step {}), \
         first step {:.2e}",
        converged.len(),
        worst_gap.1,
        worst_gap.0,
        gaps[gaps.len() / 2],
        converged.first().map_or(f64::NAN, |c| c.1),
        worst_residual.2,
        worst_residual.0,
        converged.first().map_or(f64::NAN, |c| c.2),
    );
    assert!(
        short.is_empty(),
        "converged short of the optimum (step, iterations, cost, optimum, |Δu(0)|): {short:?}"
    );
    assert_eq!(converged.first().map(|c| c.0), Some(0), "the first step");
    let above: Vec<_> = converged
        .iter()
        .filter(|c| c.2.is_nan() || c.2 >= config.sqp.tol_step)
        .collect();
    assert!(
        above.is_empty(),
        "converged with a KKT residual not below tol_step (step, gap, residual): {above:?}"
    );
}
