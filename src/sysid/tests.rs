//! Tests against independent truth: known random systems and the plasma-jet simulator.

use super::*;
use nalgebra::{DMatrix, DVector};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

fn randn(rng: &mut ChaCha8Rng, r: usize, c: usize) -> DMatrix<f64> {
    DMatrix::from_fn(r, c, |_, _| StandardNormal.sample(rng))
}

/// A stable 2-input 2-output system of order 4 with poles 0.9, 0.6, 0.5 ± 0.4i in a random basis
/// and operating point u₀ = (3, 2), y₀ = (40, 60).
fn true_system(seed: u64) -> StateSpace {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let modal = DMatrix::from_row_slice(
        4,
        4,
        &[
            0.9, 0.0, 0.0, 0.0, //
            0.0, 0.6, 0.0, 0.0, //
            0.0, 0.0, 0.5, 0.4, //
            0.0, 0.0, -0.4, 0.5,
        ],
    );
    let t = DMatrix::<f64>::identity(4, 4) + 0.3 * randn(&mut rng, 4, 4);
    let a = &t * modal * t.clone().try_inverse().unwrap();
    StateSpace::new(
        a,
        randn(&mut rng, 4, 2),
        randn(&mut rng, 2, 4),
        randn(&mut rng, 2, 2),
        DVector::from_vec(vec![3.0, 2.0]),
        DVector::from_vec(vec![40.0, 60.0]),
    )
    .unwrap()
}

/// White Gaussian inputs around the operating point.
fn random_inputs(model: &StateSpace, samples: usize, seed: u64) -> DMatrix<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut u = randn(&mut rng, samples, model.n_inputs());
    for mut row in u.row_iter_mut() {
        row += model.u_offset().transpose();
    }
    u
}

fn add_noise(y: &DMatrix<f64>, std: f64, seed: u64) -> DMatrix<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    y + std * randn(&mut rng, y.nrows(), y.ncols())
}

fn markov_error(truth: &StateSpace, model: &StateSpace, count: usize) -> f64 {
    let t = truth.markov_parameters(count);
    let e = model.markov_parameters(count);
    let scale = t.iter().map(|m| m.amax()).fold(0.0, f64::max);
    t.iter()
        .zip(&e)
        .map(|(a, b)| (a - b).amax())
        .fold(0.0, f64::max)
        / scale
}

fn rms(x: &DMatrix<f64>) -> f64 {
    (x.norm_squared() / x.len() as f64).sqrt()
}

/// Best fit rate per output, %: 100 (1 − ‖y − ŷ‖ / ‖y − ȳ‖).
fn bfr(y: &DMatrix<f64>, y_hat: &DMatrix<f64>) -> Vec<f64> {
    (0..y.ncols())
        .map(|c| {
            let col = y.column(c);
            let mean = col.mean();
            let err = (col - y_hat.column(c)).norm();
            let spread = col.map(|v| v - mean).norm();
            100.0 * (1.0 - err / spread)
        })
        .collect()
}

#[test]
fn noise_free_markov_parameters_and_order() {
    let truth = true_system(1);
    let u = random_inputs(&truth, 800, 2);
    let y = truth.simulate(&DVector::zeros(4), &u).unwrap();
    for order in [
        OrderSelection::Gap { max_order: 10 },
        OrderSelection::Energy {
            fraction: 1.0 - 1e-12,
        },
        OrderSelection::Fixed(4),
    ] {
        let settings = SubspaceSettings {
            order,
            ..SubspaceSettings::default()
        };
        let id = identify(&u, &y, &settings).unwrap();
        assert_eq!(id.order, 4, "{order:?}: σ = {:?}", id.singular_values);
        assert_eq!(id.model.order(), 4);
        let err = markov_error(&truth, &id.model, 30);
        assert!(err < 1e-6, "{order:?}: relative Markov error {err:e}");
        assert!(id.kalman_gain.is_none(), "noise-free data need no gain");
        // The identified model reproduces the record from its estimated initial state.
        let y_hat = id.model.simulate(&id.initial_state, &u).unwrap();
        assert!((&y - y_hat).amax() < 1e-6 * y.amax());
    }
}

#[test]
fn forced_zero_d_fits_strictly_proper_system() {
    let t = true_system(3);
    let truth = StateSpace::new(
        t.a().clone(),
        t.b().clone(),
        t.c().clone(),
        DMatrix::zeros(2, 2),
        t.u_offset().clone(),
        t.y_offset().clone(),
    )
    .unwrap();
    let u = random_inputs(&truth, 800, 4);
    let y = truth.simulate(&DVector::zeros(4), &u).unwrap();
    let settings = SubspaceSettings {
        estimate_d: false,
        ..SubspaceSettings::default()
    };
    let id = identify(&u, &y, &settings).unwrap();
    assert_eq!(id.order, 4);
    assert_eq!(id.model.d(), &DMatrix::zeros(2, 2));
    assert!(markov_error(&truth, &id.model, 30) < 1e-6);
    // The means are the operating point used.
    let u_mean = DVector::from_iterator(2, u.column_iter().map(|c| c.mean()));
    assert!((id.model.u_offset() - u_mean).amax() < 1e-12);
}

#[test]
fn noisy_data_order_and_prediction_error() {
    let truth = true_system(5);
    let std = 0.02;
    let u = random_inputs(&truth, 2000, 6);
    let y0 = truth.simulate(&DVector::zeros(4), &u).unwrap();
    let y = add_noise(&y0, std, 7);
    let id = identify(&u, &y, &SubspaceSettings::default()).unwrap();
    assert_eq!(id.order, 4, "σ = {:?}", id.singular_values);
    assert!(markov_error(&truth, &id.model, 30) < 0.02);
    let r = &id.innovation_covariance;
    assert!((r.trace() / 2.0).sqrt() < 1.5 * std, "innovations {r}");

    // Fresh data: free-run (multi-step) simulation against the measurements is at the noise level.
    let u_new = random_inputs(&truth, 1000, 8);
    let y_new0 = truth.simulate(&DVector::zeros(4), &u_new).unwrap();
    let y_new = add_noise(&y_new0, std, 9);
    let y_sim = id.model.simulate(&DVector::zeros(4), &u_new).unwrap();
    let multi = rms(&(&y_new - &y_sim).rows(50, 950).into_owned());
    assert!(multi < 1.3 * std, "multi-step RMS {multi} vs noise {std}");

    // One-step prediction with the identified (or a covariance-based) filter, also at noise level.
    let mut kf = match &id.kalman_gain {
        Some(k) => KalmanFilter::with_gain(id.model.clone(), k.clone()).unwrap(),
        None => KalmanFilter::steady_state(
            &id.model,
            &NoiseCovariances {
                process: 1e-6 * DMatrix::identity(4, 4),
                measurement: std * std * DMatrix::identity(2, 2),
            },
        )
        .unwrap(),
    };
    let mut sq = 0.0;
    for k in 0..1000 {
        kf.update(
            u_new.row(k).transpose().as_slice(),
            y_new.row(k).transpose().as_slice(),
        )
        .unwrap();
        if k >= 50 {
            sq += kf.innovation().norm_squared(); // e(k) = y(k) − ŷ(k|k−1)
        }
    }
    let one = (sq / (950.0 * 2.0)).sqrt();
    assert!(one < 1.3 * std, "one-step RMS {one} vs noise {std}");
}

#[test]
fn prediction_matrices_match_simulation() {
    let model = true_system(11);
    let horizon = 7;
    let pm = PredictionMatrices::new(&model, horizon).unwrap();
    assert_eq!(pm.phi.shape(), (14, 4));
    assert_eq!(pm.gamma.shape(), (14, 14));
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let x0 = DVector::from_fn(4, |_, _| StandardNormal.sample(&mut rng));
    let u = random_inputs(&model, horizon, 13);
    let y_sim = model.simulate(&x0, &u).unwrap();
    // Stack rows: U = [u(k); …; u(k+N−1)], Y likewise.
    let u_stacked = DVector::from_iterator(2 * horizon, u.transpose().iter().copied());
    let y_stacked = DVector::from_iterator(2 * horizon, y_sim.transpose().iter().copied());
    let y_pred = pm.predict(&x0, &u_stacked).unwrap();
    assert!((&y_pred - &y_stacked).amax() < 1e-10 * y_stacked.amax());
    // Γ is block lower triangular with D on the diagonal.
    for j in 0..horizon {
        assert_eq!(pm.gamma.view((2 * j, 2 * j), (2, 2)), *model.d());
        for l in j + 1..horizon {
            assert!(pm.gamma.view((2 * j, 2 * l), (2, 2)).amax() == 0.0);
        }
    }
    assert!(PredictionMatrices::new(&model, 0).is_err());
    let mut out = DVector::zeros(3);
    assert!(matches!(
        pm.predict_into(&x0, &u_stacked, &mut out),
        Err(SysIdError::DimensionMismatch { .. })
    ));
}

/// Simulates the true system with process noise w ~ N(0, q I) and measurement noise v ~ N(0, r I);
/// returns (inputs, measured outputs, true states at the start of each interval).
fn noisy_run(
    model: &StateSpace,
    x0: &DVector<f64>,
    samples: usize,
    q: f64,
    r: f64,
    seed: u64,
) -> (DMatrix<f64>, DMatrix<f64>, Vec<DVector<f64>>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let u = random_inputs(model, samples, seed + 1);
    let mut y = DMatrix::zeros(samples, model.n_outputs());
    let mut states = Vec::with_capacity(samples + 1);
    let mut x = x0.clone();
    for k in 0..samples {
        states.push(x.clone());
        let du = u.row(k).transpose() - model.u_offset();
        let v = r.sqrt() * randn(&mut rng, model.n_outputs(), 1);
        let yk = model.c() * &x + model.d() * &du + model.y_offset() + v.column(0);
        y.set_row(k, &yk.transpose());
        let w = q.sqrt() * randn(&mut rng, model.order(), 1);
        x = model.a() * &x + model.b() * &du + w.column(0);
    }
    states.push(x);
    (u, y, states)
}

#[test]
fn riccati_solution_satisfies_equation() {
    let model = true_system(21);
    let q = 0.01 * DMatrix::identity(4, 4);
    let r = 0.04 * DMatrix::identity(2, 2);
    let p = solve_filter_riccati(model.a(), model.c(), &q, &r).unwrap();
    let res = kalman::riccati_residual(model.a(), model.c(), &q, &r, &p);
    assert!(res < 1e-12 * p.amax(), "residual {res}");
    assert!(
        p.clone().cholesky().is_some(),
        "P must be positive definite"
    );
    // Non-positive-definite R is refused.
    assert!(matches!(
        solve_filter_riccati(model.a(), model.c(), &q, &DMatrix::zeros(2, 2)),
        Err(SysIdError::NotPositiveDefinite(_))
    ));
}

#[test]
fn kalman_filter_converges_to_true_state() {
    let model = true_system(31);
    let x0 = DVector::from_vec(vec![5.0, -3.0, 2.0, 4.0]);
    let noise = NoiseCovariances {
        process: 0.01 * DMatrix::identity(4, 4),
        measurement: 0.04 * DMatrix::identity(2, 2),
    };
    // Noise-free data: the estimate converges to the true state.
    let (u, y, states) = noisy_run(&model, &x0, 200, 0.0, 0.0, 32);
    let mut kf = KalmanFilter::steady_state(&model, &noise).unwrap();
    assert!(kf.disturbance().is_none());
    let initial = (kf.state() - &states[0]).norm();
    for k in 0..200 {
        kf.update(
            u.row(k).transpose().as_slice(),
            y.row(k).transpose().as_slice(),
        )
        .unwrap();
    }
    let final_err = (kf.state() - &states[200]).norm();
    assert!(final_err < 1e-9 * initial, "{final_err} vs {initial}");

    // Noisy data with the true covariances: the error covariance matches the Riccati P.
    let samples = 4000;
    let (u, y, states) = noisy_run(&model, &x0, samples, 0.01, 0.04, 33);
    let p = solve_filter_riccati(model.a(), model.c(), &noise.process, &noise.measurement).unwrap();
    let mut kf = KalmanFilter::steady_state(&model, &noise).unwrap();
    let mut sq = 0.0;
    for k in 0..samples {
        kf.update(
            u.row(k).transpose().as_slice(),
            y.row(k).transpose().as_slice(),
        )
        .unwrap();
        if k >= 100 {
            sq += (kf.state() - &states[k + 1]).norm_squared();
        }
    }
    let ratio = sq / (samples - 100) as f64 / p.trace();
    assert!(
        (0.8..1.25).contains(&ratio),
        "empirical / predicted error {ratio}"
    );
}

#[test]
fn offset_free_filter_absorbs_output_bias() {
    let model = true_system(41);
    let bias = DVector::from_vec(vec![1.5, -0.7]);
    let noise = NoiseCovariances {
        process: 1e-4 * DMatrix::identity(4, 4),
        measurement: 1e-2 * DMatrix::identity(2, 2),
    };
    let mut kf =
        KalmanFilter::offset_free(&model, &noise, &(1e-3 * DMatrix::identity(2, 2))).unwrap();
    assert_eq!(kf.state().len(), 6);
    assert_eq!(kf.model().order(), 6);
    let u = random_inputs(&model, 600, 42);
    let mut y = model.simulate(&DVector::zeros(4), &u).unwrap();
    for mut row in y.row_iter_mut() {
        row += bias.transpose();
    }
    for k in 0..600 {
        kf.update(
            u.row(k).transpose().as_slice(),
            y.row(k).transpose().as_slice(),
        )
        .unwrap();
    }
    let d = kf.disturbance().unwrap().into_owned();
    assert!((&d - &bias).amax() < 1e-6, "d̂ = {d}");
    assert!(kf.innovation().amax() < 1e-6);
    // Predictions from the augmented model include the bias.
    let pm = PredictionMatrices::new(kf.model(), 3).unwrap();
    assert_eq!(pm.phi.ncols(), 6);
    assert!(pm.phi.view((0, 4), (2, 2)) == DMatrix::<f64>::identity(2, 2));
}

#[test]
fn filter_update_rejects_bad_measurements_without_changing_state() {
    let model = true_system(51);
    let mut kf = KalmanFilter::with_gain(model.clone(), DMatrix::zeros(4, 2)).unwrap();
    kf.set_state(&[1.0, 2.0, 3.0, 4.0]).unwrap();
    let before = kf.state().clone();
    assert!(matches!(
        kf.update(&[3.0, 2.0], &[f64::NAN, 1.0]),
        Err(SysIdError::NonFinite { channel: 0, .. })
    ));
    assert!(matches!(
        kf.update(&[3.0], &[40.0, 60.0]),
        Err(SysIdError::DimensionMismatch { .. })
    ));
    assert_eq!(kf.state(), &before);
    // A gain that destabilises A − K C is refused.
    assert!(matches!(
        KalmanFilter::with_gain(model, DMatrix::from_element(4, 2, 100.0)),
        Err(SysIdError::UnstableEstimator { .. })
    ));
}

#[test]
fn bad_data_give_the_right_error() {
    let truth = true_system(61);
    let u = random_inputs(&truth, 500, 62);
    let y = truth.simulate(&DVector::zeros(4), &u).unwrap();
    let s = SubspaceSettings::default();

    let mut u_nan = u.clone();
    u_nan[(17, 1)] = f64::NAN;
    assert_eq!(
        identify(&u_nan, &y, &s),
        Err(SysIdError::NonFinite {
            what: "inputs",
            sample: 17,
            channel: 1
        })
    );
    let mut y_inf = y.clone();
    y_inf[(3, 0)] = f64::INFINITY;
    assert!(matches!(
        identify(&u, &y_inf, &s),
        Err(SysIdError::NonFinite {
            what: "outputs",
            ..
        })
    ));
    assert_eq!(
        identify(&u, &y.rows(0, 499).into_owned(), &s),
        Err(SysIdError::LengthMismatch {
            inputs: 500,
            outputs: 499
        })
    );
    let short = s.min_samples(2, 2) - 1;
    assert_eq!(
        identify(
            &u.rows(0, short).into_owned(),
            &y.rows(0, short).into_owned(),
            &s
        ),
        Err(SysIdError::TooLittleData {
            samples: short,
            needed: short + 1
        })
    );
    assert!(matches!(
        identify(&DMatrix::zeros(500, 0), &y, &s),
        Err(SysIdError::EmptySignal { .. })
    ));
    let constant = DMatrix::from_element(500, 2, 1.0);
    assert_eq!(
        identify(&constant, &y, &s),
        Err(SysIdError::NotPersistentlyExciting { order: 20 })
    );
    let too_high = SubspaceSettings {
        order: OrderSelection::Fixed(19),
        ..s
    };
    assert_eq!(
        identify(&u, &y, &too_high),
        Err(SysIdError::InvalidOrder {
            requested: 19,
            max: 18
        })
    );
    let bad = SubspaceSettings { block_rows: 1, ..s };
    assert!(matches!(
        identify(&u, &y, &bad),
        Err(SysIdError::InvalidSettings(_))
    ));
    // An unstable system cannot be identified by simulation-based B, D estimation.
    let unstable = StateSpace::new(
        truth.a() * 1.2,
        truth.b().clone(),
        truth.c().clone(),
        truth.d().clone(),
        truth.u_offset().clone(),
        truth.y_offset().clone(),
    )
    .unwrap();
    let y_unstable = unstable
        .simulate(&DVector::zeros(4), &u.rows(0, 120).into_owned())
        .unwrap();
    let few = SubspaceSettings {
        block_rows: 3,
        order: OrderSelection::Fixed(4),
        ..s
    };
    assert!(matches!(
        identify(&u.rows(0, 120).into_owned(), &y_unstable, &few),
        Err(SysIdError::UnstableModel { .. })
    ));
}

/// Records `samples` steps of the jet at 4 mm under random piecewise-constant inputs (held 1–6
/// samples) drawn uniformly from `power` (W) × `flow` (slm), starting at the steady state of the
/// box centre. Rows: u = (P, q), y = (Ts, Tg) at the end of each 0.5 s interval.
fn jet_record(
    samples: usize,
    power: std::ops::Range<f64>,
    flow: std::ops::Range<f64>,
    seed: u64,
) -> (DMatrix<f64>, DMatrix<f64>) {
    use crate::plant::{Inputs, Plant, SAMPLE_TIME_S};
    let d_mm = 4.0;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let centre = Inputs {
        power_w: 0.5 * (power.start + power.end),
        flow_slm: 0.5 * (flow.start + flow.end),
    };
    let mut plant = Plant::at_steady_state(centre, d_mm).unwrap();
    let mut u = DMatrix::zeros(samples, 2);
    let mut y = DMatrix::zeros(samples, 2);
    let mut held = centre;
    let mut left = 0;
    for k in 0..samples {
        if left == 0 {
            held = Inputs {
                power_w: rng.random_range(power.clone()),
                flow_slm: rng.random_range(flow.clone()),
            };
            left = rng.random_range(1..=6);
        }
        left -= 1;
        let out = plant.advance(held, d_mm, SAMPLE_TIME_S).unwrap();
        u[(k, 0)] = held.power_w;
        u[(k, 1)] = held.flow_slm;
        y[(k, 0)] = out.ts_c;
        y[(k, 1)] = out.tg_c;
    }
    (u, y)
}

/// Identifies on 2000 samples, validates by free-run simulation on 1000 fresh samples;
/// returns (order, spectral radius, BFR per output in %).
fn identify_jet(power: std::ops::Range<f64>, flow: std::ops::Range<f64>) -> (usize, f64, Vec<f64>) {
    let (u, y) = jet_record(2000, power.clone(), flow.clone(), 71);
    let id = identify(&u, &y, &SubspaceSettings::default()).unwrap();
    let (u_new, y_new) = jet_record(1000, power.clone(), flow.clone(), 72);
    let y_sim = id
        .model
        .simulate(&DVector::zeros(id.order), &u_new)
        .unwrap();
    let fit = bfr(
        &y_new.rows(20, 980).into_owned(),
        &y_sim.rows(20, 980).into_owned(),
    );
    eprintln!(
        "plasma jet P {power:?} W, q {flow:?} slm: order {}, |λ| {:.3}, σ[..4] = {:?}, BFR Ts {:.1} %, Tg {:.1} %",
        id.order,
        id.model.spectral_radius(),
        &id.singular_values[..4],
        fit[0],
        fit[1]
    );
    (id.order, id.model.spectral_radius(), fit)
}

#[test]
fn identifies_the_plasma_jet_locally() {
    // Around (4 W, 3 slm) the jet is nearly linear: one slow state (Ts, τ ≈ 0.9 s, so the pole
    // is e^(−0.5/0.9) ≈ 0.57) and a static Tg in D; the fit on fresh data is excellent.
    let (order, rho, fit) = identify_jet(3.5..4.5, 2.75..3.25);
    assert_eq!(order, 1);
    assert!((0.5..0.65).contains(&rho), "pole {rho}");
    assert!(fit.iter().all(|&f| f > 93.0), "BFR {fit:?}");
}

#[test]
fn identifies_the_plasma_jet_over_the_whole_input_box() {
    // Over P 1.5–8 W × q 1–6 slm the jet is strongly nonlinear (Tg ∝ P/√q-like, 25–235 °C), so
    // an LTI model explains only about half of the output variation: the limitation the paper's
    // MPC baseline suffers from.
    let (order, rho, fit) = identify_jet(1.5..8.0, 1.0..6.0);
    assert_eq!(order, 1);
    assert!(rho < 1.0);
    assert!(fit.iter().all(|&f| f > 45.0), "BFR {fit:?}");
}

#[test]
fn estimated_kalman_gain_predicts_nearly_optimally() {
    // Innovation-form truth: x⁺ = A x + B Δu + K e, y = C x + D Δu + y₀ + e, e ~ N(0, σ² I), with
    // a stabilising K taken from a Riccati solution.
    let truth = true_system(81);
    let std = 0.05;
    let k_true = KalmanFilter::steady_state(
        &truth,
        &NoiseCovariances {
            process: 0.01 * DMatrix::identity(4, 4),
            measurement: std * std * DMatrix::identity(2, 2),
        },
    )
    .unwrap()
    .gain()
    .clone();
    let run = |samples: usize, seed: u64| {
        let u = random_inputs(&truth, samples, seed);
        let mut rng = ChaCha8Rng::seed_from_u64(seed + 100);
        let mut x = DVector::zeros(4);
        let mut y = DMatrix::zeros(samples, 2);
        for k in 0..samples {
            let du = u.row(k).transpose() - truth.u_offset();
            let e = std * randn(&mut rng, 2, 1).column(0).into_owned();
            let yk = truth.c() * &x + truth.d() * &du + truth.y_offset() + &e;
            y.set_row(k, &yk.transpose());
            x = truth.a() * &x + truth.b() * &du + &k_true * &e;
        }
        (u, y)
    };
    let (u, y) = run(3000, 82);
    let id = identify(&u, &y, &SubspaceSettings::default()).unwrap();
    assert_eq!(id.order, 4, "σ = {:?}", id.singular_values);
    let k_id = id.kalman_gain.clone().expect("noisy data give a gain");
    let r = &id.innovation_covariance;
    assert!(
        (r - std * std * DMatrix::<f64>::identity(2, 2)).amax() < 0.25 * std * std,
        "innovation covariance {r}"
    );
    let (u_new, y_new) = run(2000, 83);
    let one_step_rms = |mut kf: KalmanFilter| {
        let mut sq = 0.0;
        for k in 0..2000 {
            kf.update(
                u_new.row(k).transpose().as_slice(),
                y_new.row(k).transpose().as_slice(),
            )
            .unwrap();
            if k >= 100 {
                sq += kf.innovation().norm_squared();
            }
        }
        (sq / (1900.0 * 2.0)).sqrt()
    };
    let optimal = one_step_rms(KalmanFilter::with_gain(truth.clone(), k_true).unwrap());
    let identified = one_step_rms(KalmanFilter::with_gain(id.model.clone(), k_id).unwrap());
    let open_loop =
        one_step_rms(KalmanFilter::with_gain(id.model.clone(), DMatrix::zeros(4, 2)).unwrap());
    eprintln!(
        "one-step RMS: optimal {optimal:.4}, identified K {identified:.4}, K = 0 {open_loop:.4}"
    );
    assert!(
        identified < 1.1 * optimal,
        "{identified} vs optimal {optimal}"
    );
    assert!(identified < 0.9 * open_loop);
}

#[test]
fn settings_read_from_json_with_defaults() {
    let s: SubspaceSettings =
        serde_json::from_str(r#"{"block_rows": 12, "order": {"fixed": 3}}"#).unwrap();
    assert_eq!(s.block_rows, 12);
    assert_eq!(s.order, OrderSelection::Fixed(3));
    assert!(s.estimate_d && s.remove_means);
    let back: SubspaceSettings = serde_json::from_str(&serde_json::to_string(&s).unwrap()).unwrap();
    assert_eq!(back, s);
    assert!(SubspaceSettings::default().validate().is_ok());
}
