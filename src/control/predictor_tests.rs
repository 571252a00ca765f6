//! The predictors against independent truth: DeePC and MPC on data of a known LTI system
//! (Willems' lemma makes DeePC exact there), the neural adapter's Jacobian against finite
//! differences on the shipped model.

use super::config::{DeepcSettings, NeuralSettings};
use super::deepc::DeepcPredictor;
use super::mpc::MpcPredictor;
use super::neural::NeuralPredictor;
use super::sqp::Predictor;
use super::PastWindow;
use crate::plant::{Inputs, Outputs};
use crate::sysid::{StateSpace, SubspaceSettings};
use nalgebra::{DMatrix, DVector};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// A stable order-3 system with feedthrough around (4 W, 3 slm) → (35 °C, 50 °C).
fn lti() -> StateSpace {
    let a = DMatrix::from_row_slice(3, 3, &[0.7, 0.1, 0.0, -0.1, 0.6, 0.05, 0.0, 0.0, 0.3]);
    let b = DMatrix::from_row_slice(3, 2, &[0.5, -0.2, 0.1, 0.3, 0.4, 0.0]);
    let c = DMatrix::from_row_slice(2, 3, &[1.0, 0.5, 0.2, 0.3, -0.4, 1.0]);
    let d = DMatrix::from_row_slice(2, 2, &[0.2, 0.0, 0.1, -0.1]);
    StateSpace::new(
        a,
        b,
        c,
        d,
        DVector::from_vec(vec![4.0, 3.0]),
        DVector::from_vec(vec![35.0, 50.0]),
    )
    .unwrap()
}

fn record(model: &StateSpace, samples: usize, seed: u64) -> (Vec<[f64; 2]>, Vec<[f64; 2]>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let u = DMatrix::from_fn(samples, 2, |_, c| {
        let x: f64 = StandardNormal.sample(&mut rng);
        [4.0, 3.0][c] + x
    });
    let y = model.simulate(&DVector::zeros(3), &u).unwrap();
    let rows = |m: &DMatrix<f64>| (0..m.nrows()).map(|r| [m[(r, 0)], m[(r, 1)]]).collect();
    (rows(&u), rows(&y))
}

fn window(u: &[[f64; 2]], y: &[[f64; 2]], start: usize, t_ini: usize) -> PastWindow {
    PastWindow {
        u: (start..start + t_ini)
            .map(|j| Inputs {
                power_w: u[j][0],
                flow_slm: u[j][1],
            })
            .collect(),
        y: (start..start + t_ini)
            .map(|j| Outputs {
                ts_c: y[j][0],
                tg_c: y[j][1],
            })
            .collect(),
        d: vec![4.0; t_ini],
    }
}

/// On exact data of an LTI system whose order is at most T_ini, DeePC predicts a fresh
/// trajectory exactly (Willems' fundamental lemma), and its Jacobian is the constant map.
#[test]
fn deepc_is_exact_on_lti_data() {
    let model = lti();
    let (u, y) = record(&model, 400, 1);
    let (t_ini, n) = (5, 6);
    let settings = DeepcSettings {
        samples: 300,
        ..DeepcSettings::default()
    };
    let mut p = DeepcPredictor::new(&u, &y, t_ini, n, &settings).unwrap();
    // A window from the unused tail of the record, and its true continuation.
    let start = 350;
    p.set_context(&window(&u, &y, start, t_ini), 4.0).unwrap();
    let uf: Vec<f64> = (0..n).flat_map(|i| u[start + t_ini + i]).collect();
    let mut pred = vec![0.0; 2 * n];
    let mut jac = DMatrix::zeros(2 * n, 2 * n);
    p.predict(&uf, &mut pred, Some(&mut jac));
    for i in 0..n {
        for c in 0..2 {
            let truth = y[start + t_ini + i][c];
            assert!(
                (pred[2 * i + c] - truth).abs() < 1e-6,
                "y[{i}][{c}] {} vs {truth}",
                pred[2 * i + c]
            );
        }
    }
    // Causality: no output depends on a later input.
    for r in 0..2 * n {
        for c in 0..2 * n {
            if c / 2 > r / 2 {
                assert!(jac[(r, c)].abs() < 1e-6, "J[{r},{c}] = {}", jac[(r, c)]);
            }
        }
    }
    // Too little data is refused clearly.
    assert!(DeepcPredictor::new(&u[..50], &y[..50], t_ini, n, &settings).is_err());
}

/// Two records joined end to end are no trajectory across the joint: DeePC built over the joint
/// is no longer exact, and built with the joint marked as a break it is exact again.
#[test]
fn deepc_never_builds_a_column_across_a_gap() {
    let model = lti();
    let (mut u, mut y) = record(&model, 200, 1);
    let (u2, y2) = record(&model, 200, 3);
    u.extend(u2);
    y.extend(y2);
    let (fresh_u, fresh_y) = record(&model, 400, 5);
    let (t_ini, n) = (5, 6);
    let settings = DeepcSettings {
        samples: 400,
        ..DeepcSettings::default()
    };
    let series = crate::data::TimeSeries {
        meta: crate::data::TimeSeriesMeta {
            sample_time_s: 0.5,
            source: "test".into(),
            generator: serde_json::Value::Null,
            outputs: Default::default(),
        },
        u: u.clone(),
        y: y.iter().map(|r| r.to_vec()).collect(),
        d: vec![4.0; 400],
        breaks: vec![200],
    };
    let start = 300;
    let worst_error = |p: &mut DeepcPredictor| {
        p.set_context(&window(&fresh_u, &fresh_y, start, t_ini), 4.0)
            .unwrap();
        let uf: Vec<f64> = (0..n).flat_map(|i| fresh_u[start + t_ini + i]).collect();
        let mut pred = vec![0.0; 2 * n];
        p.predict(&uf, &mut pred, None);
        (0..2 * n)
            .map(|r| (pred[r] - fresh_y[start + t_ini + r / 2][r % 2]).abs())
            .fold(0.0, f64::max)
    };
    let mut joined = DeepcPredictor::new(&u, &y, t_ini, n, &settings).unwrap();
    let mut split = DeepcPredictor::from_series(&series, t_ini, n, &settings).unwrap();
    assert!(
        worst_error(&mut split) < 1e-6,
        "{}",
        worst_error(&mut split)
    );
    assert!(
        worst_error(&mut joined) > 1e-3,
        "{}",
        worst_error(&mut joined)
    );
}

/// MPC identifies the system from its data and predicts a fresh trajectory after its filter has
/// seen the past.
#[test]
fn mpc_predicts_lti_data() {
    let model = lti();
    let (u, y) = record(&model, 1500, 2);
    let (t_ini, n) = (5, 6);
    let mut p = MpcPredictor::new(
        &u[..1200],
        &y[..1200],
        t_ini,
        n,
        &SubspaceSettings::default(),
    )
    .unwrap();
    assert_eq!(p.identified().order, 3);
    // Feed the filter a long stretch, then predict.
    let start = 1300;
    for k in (1200..start).step_by(1) {
        p.set_context(&window(&u, &y, k - t_ini + 1, t_ini), 4.0)
            .unwrap();
    }
    let uf: Vec<f64> = (0..n).flat_map(|i| u[start + i]).collect();
    let mut pred = vec![0.0; 2 * n];
    p.predict(&uf, &mut pred, None);
    for i in 0..n {
        for c in 0..2 {
            let truth = y[start + i][c];
            assert!(
                (pred[2 * i + c] - truth).abs() < 1e-3,
                "y[{i}][{c}] {} vs {truth}",
                pred[2 * i + c]
            );
        }
    }
}

/// A past window of five samples with rising power and Ts, its distance stepping from 4 to
/// 5 mm: a context for the neural predictors' tests.
pub(super) fn window_at_5mm() -> PastWindow {
    PastWindow {
        u: (0..5)
            .map(|i| Inputs {
                power_w: 3.0 + 0.2 * i as f64,
                flow_slm: 3.0,
            })
            .collect(),
        y: (0..5)
            .map(|i| Outputs {
                ts_c: 36.0 + 0.1 * i as f64,
                tg_c: 55.0,
            })
            .collect(),
        d: vec![4.0, 4.0, 4.0, 5.0, 5.0],
    }
}

/// Checks `jac`, the Jacobian `p` gave at `u`, against central differences of `p`'s own
/// prediction (step 1e-5 W or slm, relative tolerance 1e-5).
pub(super) fn assert_jacobian_matches_central_differences(
    p: &mut dyn Predictor,
    u: &[f64],
    jac: &DMatrix<f64>,
) {
    let (rows, h) = (jac.nrows(), 1e-5);
    for c in 0..u.len() {
        let (mut up, mut um) = (u.to_vec(), u.to_vec());
        up[c] += h;
        um[c] -= h;
        let (mut yp, mut ym) = (vec![0.0; rows], vec![0.0; rows]);
        p.predict(&up, &mut yp, None);
        p.predict(&um, &mut ym, None);
        for r in 0..rows {
            let fd = (yp[r] - ym[r]) / (2.0 * h);
            assert!(
                (fd - jac[(r, c)]).abs() < 1e-5 * fd.abs().max(1.0),
                "{rows} outputs: J[{r},{c}] = {} vs {fd}",
                jac[(r, c)]
            );
        }
    }
}

/// The adapter's physical Jacobian — including the held tail when the controller's horizon is
/// shorter than the network's — against central differences of its own prediction.
#[test]
fn neural_adapter_jacobian_matches_finite_differences() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/npv-c3/member-1");
    let model = crate::nn::Model::load(&dir).unwrap();
    for n in [10, 5] {
        let mut p = NeuralPredictor::new(&model, 5, n, &NeuralSettings::default()).unwrap();
        p.set_context(&window_at_5mm(), 5.0).unwrap();
        let u: Vec<f64> = (0..2 * n)
            .map(|k| {
                if k % 2 == 0 {
                    4.0 + 0.1 * k as f64
                } else {
                    2.5
                }
            })
            .collect();
        let mut y = vec![0.0; 2 * n];
        let mut jac = DMatrix::zeros(2 * n, 2 * n);
        p.predict(&u, &mut y, Some(&mut jac));
        assert_jacobian_matches_central_differences(&mut p, &u, &jac);
        assert!(
            y.iter().all(|v| v.is_finite() && *v > 0.0 && *v < 300.0),
            "{y:?}"
        );
    }
}
