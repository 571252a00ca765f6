//! The predictors against independent truth: DeePC and MPC on data of a known LTI system
//! (Willems' lemma makes DeePC exact there), the neural adapter's Jacobian against finite
//! differences on the shipped model.

use super::config::{DeepcSettings, NeuralSettings};
use super::deepc::DeepcPredictor;
use super::mpc::MpcPredictor;
use super::neural::NeuralPredictor;
use super::sqp::Predictor;
use super::PastWindow;
use crate::plant::Inputs;
use crate::signals::OutputSet;
use crate::sysid::{StateSpace, SubspaceSettings};
use nalgebra::{DMatrix, DVector};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// A stable order-3 system with feedthrough around (4 W, 3 slm) → (35 °C, 50 °C).
fn lti() -> StateSpace {
    lti_of(2)
}

/// [`lti`] measured by its first `ny` outputs: `lti_of(1)` is a jet that measures Ts only.
fn lti_of(ny: usize) -> StateSpace {
    let a = DMatrix::from_row_slice(3, 3, &[0.7, 0.1, 0.0, -0.1, 0.6, 0.05, 0.0, 0.0, 0.3]);
    let b = DMatrix::from_row_slice(3, 2, &[0.5, -0.2, 0.1, 0.3, 0.4, 0.0]);
    let c = DMatrix::from_row_slice(2, 3, &[1.0, 0.5, 0.2, 0.3, -0.4, 1.0]);
    let d = DMatrix::from_row_slice(2, 2, &[0.2, 0.0, 0.1, -0.1]);
    StateSpace::new(
        a,
        b,
        c.rows(0, ny).into_owned(),
        d.rows(0, ny).into_owned(),
        DVector::from_vec(vec![4.0, 3.0]),
        DVector::from_vec(vec![35.0, 50.0][..ny].to_vec()),
    )
    .unwrap()
}

/// The output set of a model of `ny` outputs.
fn set_of(ny: usize) -> OutputSet {
    if ny == 1 {
        OutputSet::ts_only()
    } else {
        OutputSet::ts_tg()
    }
}

fn record(model: &StateSpace, samples: usize, seed: u64) -> (Vec<[f64; 2]>, Vec<Vec<f64>>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let u = DMatrix::from_fn(samples, 2, |_, c| {
        let x: f64 = StandardNormal.sample(&mut rng);
        [4.0, 3.0][c] + x
    });
    let y = model.simulate(&DVector::zeros(3), &u).unwrap();
    let u_rows = (0..u.nrows()).map(|r| [u[(r, 0)], u[(r, 1)]]).collect();
    let y_rows = (0..y.nrows())
        .map(|r| y.row(r).iter().copied().collect())
        .collect();
    (u_rows, y_rows)
}

fn window(u: &[[f64; 2]], y: &[Vec<f64>], start: usize, t_ini: usize) -> PastWindow {
    let inputs = (start..start + t_ini)
        .map(|j| Inputs {
            power_w: u[j][0],
            flow_slm: u[j][1],
        })
        .collect();
    let outputs = (start..start + t_ini).flat_map(|j| y[j].clone()).collect();
    PastWindow::from_parts(inputs, outputs, vec![4.0; t_ini], y[start].len())
}

/// On exact data of an LTI system whose order is at most T_ini, DeePC predicts a fresh
/// trajectory exactly (Willems' fundamental lemma), and its Jacobian is the constant map.
/// With Ts and Tg, and with Ts only (a real jet's data): the number of outputs is the data's.
#[test]
fn deepc_is_exact_on_lti_data() {
    for ny in [2, 1] {
        let model = lti_of(ny);
        let (u, y) = record(&model, 400, 1);
        let (t_ini, n) = (5, 6);
        let settings = DeepcSettings {
            samples: 300,
            ..DeepcSettings::default()
        };
        let mut p = DeepcPredictor::new(&u, &y, set_of(ny), t_ini, n, &settings).unwrap();
        assert_eq!(p.outputs().len(), ny);
        assert_eq!(p.extra_map().nrows(), ny * n);
        // A window from the unused tail of the record, and its true continuation.
        let start = 350;
        p.set_context(&window(&u, &y, start, t_ini), 4.0).unwrap();
        let uf: Vec<f64> = (0..n).flat_map(|i| u[start + t_ini + i]).collect();
        let mut pred = vec![0.0; ny * n];
        let mut jac = DMatrix::zeros(ny * n, 2 * n);
        p.predict(&uf, &mut pred, Some(&mut jac));
        for i in 0..n {
            for c in 0..ny {
                let truth = y[start + t_ini + i][c];
                assert!(
                    (pred[ny * i + c] - truth).abs() < 1e-6,
                    "ny {ny}: y[{i}][{c}] {} vs {truth}",
                    pred[ny * i + c]
                );
            }
        }
        // Causality: no output depends on a later input.
        for r in 0..ny * n {
            for c in 0..2 * n {
                if c / 2 > r / ny {
                    assert!(jac[(r, c)].abs() < 1e-6, "J[{r},{c}] = {}", jac[(r, c)]);
                }
            }
        }
        // Too little data is refused clearly, and so is a window of other outputs.
        let short = DeepcPredictor::new(&u[..50], &y[..50], set_of(ny), t_ini, n, &settings);
        assert!(short.is_err());
        let (_, other) = record(&lti_of(3 - ny), 400, 1);
        let err = p.set_context(&window(&u, &other, start, t_ini), 4.0);
        assert!(
            matches!(err, Err(super::ControlError::BadWindow(_))),
            "{err:?}"
        );
    }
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
        y: y.clone(),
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
    let mut joined = DeepcPredictor::new(&u, &y, set_of(2), t_ini, n, &settings).unwrap();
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
/// With Ts and Tg, and with Ts only.
#[test]
fn mpc_predicts_lti_data() {
    for ny in [2, 1] {
        let model = lti_of(ny);
        let (u, y) = record(&model, 1500, 2);
        let (t_ini, n) = (5, 6);
        let settings = SubspaceSettings::default();
        let mut p =
            MpcPredictor::new(&u[..1200], &y[..1200], set_of(ny), t_ini, n, &settings).unwrap();
        assert_eq!(p.identified().order, 3, "ny {ny}");
        // Feed the filter a long stretch, then predict.
        let start = 1300;
        for k in (1200..start).step_by(1) {
            p.set_context(&window(&u, &y, k - t_ini + 1, t_ini), 4.0)
                .unwrap();
        }
        let uf: Vec<f64> = (0..n).flat_map(|i| u[start + i]).collect();
        let mut pred = vec![0.0; ny * n];
        p.predict(&uf, &mut pred, None);
        for i in 0..n {
            for c in 0..ny {
                let truth = y[start + i][c];
                assert!(
                    (pred[ny * i + c] - truth).abs() < 1e-3,
                    "ny {ny}: y[{i}][{c}] {} vs {truth}",
                    pred[ny * i + c]
                );
            }
        }
    }
}

/// A past window of five samples with rising power and Ts, its distance stepping from 4 to
/// 5 mm: a context for the neural predictors' tests.
pub(super) fn window_at_5mm() -> PastWindow {
    let u = (0..5)
        .map(|i| Inputs {
            power_w: 3.0 + 0.2 * i as f64,
            flow_slm: 3.0,
        })
        .collect();
    let y = (0..5).flat_map(|i| [36.0 + 0.1 * i as f64, 55.0]).collect();
    PastWindow::from_parts(u, y, vec![4.0, 4.0, 4.0, 5.0, 5.0], 2)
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

/// `model` with a linear skip: its θ_LS given skip columns of ±0.05 per scaled input (so that
/// the path acts) and `M` zero rows for them.
fn with_skip(mut model: crate::nn::Model) -> crate::nn::Model {
    let n_in = model.meta.architecture.dims().input_dim();
    model.meta.architecture.linear_skip = true;
    for (r, row) in model.meta.theta_ls.iter_mut().enumerate() {
        let bias = row.pop().unwrap();
        row.extend((0..n_in).map(|c| if (r + c) % 2 == 0 { 0.05 } else { -0.05 }));
        row.push(bias);
    }
    let ones = model.meta.m.pop().unwrap();
    let width = ones.len();
    model.meta.m.extend((0..n_in).map(|_| vec![0.0; width]));
    model.meta.m.push(ones);
    let w = &mut model.weights.output.w;
    *w = w.clone().resize_horizontally(w.ncols() + n_in, 0.0);
    model.validate().unwrap();
    model
}

/// The adapter's physical Jacobian — including the held tail when the controller's horizon is
/// shorter than the network's, and a linear skip's path — against central differences of its
/// own prediction.
#[test]
fn neural_adapter_jacobian_matches_finite_differences() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/npv-c3/member-1");
    let plain = crate::nn::Model::load(&dir).unwrap();
    for (model, n) in [
        (plain.clone(), 10),
        (plain.clone(), 5),
        (with_skip(plain), 10),
    ] {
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
