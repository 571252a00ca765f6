//! Tests of the training pipeline on tiny data (seconds, not minutes).

use super::*;
use crate::data::{generate, GenerateSettings, Horizons, Split, TimeSeries};
use crate::nn::{Architecture, Preset};
use rand::Rng;

fn tiny_series(samples: usize) -> TimeSeries {
    generate(&GenerateSettings {
        samples,
        seed: 3,
        ..GenerateSettings::default()
    })
    .unwrap()
}

/// [`tiny_series`] split and scaled with the default horizons.
fn tiny_dataset(samples: usize) -> Dataset {
    Dataset::from_timeseries(&tiny_series(samples), Horizons::default(), Split::default()).unwrap()
}

#[test]
fn candle_forward_equals_nalgebra_inference() {
    let ts = tiny_series(200);
    let h = Horizons::default();
    let data = Dataset::from_timeseries(&ts, h, Split::default()).unwrap();
    for arch in [
        Preset::C1.architecture(h, true),
        Preset::C3.architecture(h, true),
        Preset::C5.architecture(h, true),
        Preset::C3.architecture(h, false),
        Architecture {
            linear_skip: true,
            ..Preset::C1.architecture(h, true)
        },
    ] {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut w = Weights::init(&arch, &mut rng);
        // A skip starts at zero; give it weights so that its path is compared too.
        if arch.linear_skip {
            let n_l = arch.n_l();
            let n = arch.n_lifted() - n_l;
            w.output
                .w
                .columns_mut(n_l, n)
                .apply(|x| *x = rng.random_range(-0.3..0.3));
        }
        if let Some(out) = w.hyper.last_mut() {
            out.w *= 10.0;
        }
        // Round the weights to f32 first so both sides use the same parameters.
        for l in w.layers_mut() {
            l.w.apply(|x| *x = *x as f32 as f64);
            l.b.apply(|x| *x = *x as f32 as f64);
        }
        let net = CandleNet::from_weights(&arch, &w, &Device::Cpu).unwrap();
        let (x, p, _) = hankel_tensors(&data.train, &Device::Cpu).unwrap();
        let (phi_c, y_c) = net.forward(&x, &p).unwrap();
        let mut pred = Network::new(&arch, w.clone(), w.trained_theta(), data.scalers);
        let (phi_n, y_n) = pred.predict_batch(&data.train);
        let phi_c = to_rows_f64(&phi_c).unwrap().transpose();
        let y_c = to_rows_f64(&y_c).unwrap().transpose();
        let e_phi = (phi_c - phi_n.rows(0, arch.n_l())).abs().max();
        let e_y = (y_c - y_n).abs().max();
        assert!(
            e_phi < 1e-5 && e_y < 1e-5,
            "{:?} (skip {}): φ {e_phi:e}, ŷ {e_y:e}",
            arch.main_hidden,
            arch.linear_skip
        );
        // And the weights survive the trip into candle and back.
        assert_eq!(net.to_weights().unwrap(), w);
    }
}

#[test]
fn kappa_surrogate_gives_the_kappa_gradient_through_autograd() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let (b, n_l) = (50, 5);
    let phi = DMatrix::from_fn(b, n_l, |_, _| rng.random_range(-1.0f64..1.0) as f32 as f64);
    let (_, grad) = kappa_of_features(&phi);
    let v: Vec<f32> = phi.transpose().iter().map(|&x| x as f32).collect();
    let var = candle_core::Var::from_vec(v, (b, n_l), &Device::Cpu).unwrap();
    let gv: Vec<f32> = grad.transpose().iter().map(|&x| x as f32).collect();
    let c = Tensor::from_vec(gv, (b, n_l), &Device::Cpu).unwrap();
    let surrogate = (var.as_tensor() * c).unwrap().sum_all().unwrap();
    let grads = surrogate.backward().unwrap();
    let g = to_rows_f64(grads.get(var.as_tensor()).unwrap()).unwrap();
    assert!((g - &grad).abs().max() < 1e-5 * (1.0 + grad.abs().max()));
}

#[test]
fn short_training_reduces_the_loss_and_is_reproducible() {
    let ts = tiny_series(900);
    let h = Horizons::default();
    let data = Dataset::from_timeseries(&ts, h, Split::default()).unwrap();
    let arch = Preset::C1.architecture(h, true);
    let settings = TrainSettings {
        epochs: 6,
        batch_size: 32,
        learning_rate: 3e-3,
        ..TrainSettings::default()
    };
    let stop = AtomicBool::new(false);
    let a = train(&arch, &data, &settings, None, &stop, &mut |_| {}).unwrap();
    assert_eq!(a.history.len(), 6);
    let first = a.history[0].val_mse;
    let best = a
        .history
        .iter()
        .map(|r| r.val_mse)
        .fold(f64::INFINITY, f64::min);
    assert!(best < 0.7 * first, "val mse {first} -> {best}");
    assert!(a.best_epoch >= 1);
    let b = train(&arch, &data, &settings, None, &stop, &mut |_| {}).unwrap();
    assert_eq!(a.weights, b.weights, "same seed, same weights");

    // The least-squares output layer is at least as good as the trained one on the training set.
    let prov = DataProvenance {
        timeseries: ts.meta.clone(),
        samples: ts.len(),
        split: Split::default(),
    };
    let (model, metrics) = finish(
        &arch,
        &data,
        a.weights.clone(),
        prov,
        serde_json::Value::Null,
    )
    .unwrap();
    let mut trained = Network::new(
        &arch,
        a.weights.clone(),
        a.weights.trained_theta(),
        data.scalers,
    );
    let mse = |p: &mut Network| {
        (p.predict_batch(&data.train).1 - &data.train.y_f)
            .map(|e| e * e)
            .mean()
    };
    assert!(mse(&mut model.network()) <= mse(&mut trained) + 1e-12);
    assert!(metrics.kappa >= 1.0 && metrics.sigma_min > 0.0);
    assert!(metrics.test_bfr_percent > 0.0 && metrics.test_bfr_percent <= 100.0);
}

#[test]
fn raised_stop_flag_ends_training_with_the_initial_weights() {
    let data = tiny_dataset(400);
    let arch = Preset::C1.architecture(Horizons::default(), false);
    let stop = AtomicBool::new(true);
    let out = train(
        &arch,
        &data,
        &TrainSettings::default(),
        None,
        &stop,
        &mut |_| {},
    )
    .unwrap();
    assert_eq!(out.stop, StopReason::Interrupted);
    assert!(out.history.is_empty());
    let mut rng = ChaCha8Rng::seed_from_u64(TrainSettings::default().seed);
    assert_eq!(out.weights, Weights::init(&arch, &mut rng));
}

#[test]
fn fine_tuning_starts_from_the_given_weights_and_refuses_other_shapes() {
    let data = tiny_dataset(400);
    let arch = Preset::C1.architecture(Horizons::default(), true);
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let start = Weights::init(&arch, &mut rng);
    let stop = AtomicBool::new(true);
    let settings = TrainSettings::default();
    let out = train(
        &arch,
        &data,
        &settings,
        Some(start.clone()),
        &stop,
        &mut |_| {},
    )
    .unwrap();
    assert_eq!(
        out.weights, start,
        "an interrupted fine-tune keeps its start"
    );

    let other = Weights::init(
        &Preset::C2.architecture(Horizons::default(), true),
        &mut rng,
    );
    let err = train(&arch, &data, &settings, Some(other), &stop, &mut |_| {}).unwrap_err();
    assert!(
        matches!(err, TrainError::Settings(ref m) if m.contains("shapes")),
        "{err}"
    );
}

#[test]
fn the_weight_average_is_what_is_validated_and_saved() {
    let data = tiny_dataset(600);
    let arch = Preset::C1.architecture(Horizons::default(), true);
    let stop = AtomicBool::new(false);
    let run = |weight_ema: f64| {
        let settings = TrainSettings {
            epochs: 2,
            batch_size: 32,
            learning_rate: 3e-3,
            weight_ema,
            ..TrainSettings::default()
        };
        train(&arch, &data, &settings, None, &stop, &mut |_| {}).unwrap()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(TrainSettings::default().seed);
    let init = Weights::init(&arch, &mut rng);
    let distance = |w: &Weights| {
        w.layers()
            .zip(init.layers())
            .map(|(a, b)| (&a.w - &b.w).abs().max().max((&a.b - &b.b).abs().max()))
            .fold(0.0f64, f64::max)
    };
    let raw = run(0.0);
    let frozen = run(1.0 - 1e-9);
    let averaged = run(0.9);
    assert!(raw.best_epoch >= 1 && frozen.best_epoch >= 1);
    // An average that (almost) never moves keeps the start; a real one lags the raw weights.
    assert!(
        distance(&frozen.weights) < 1e-6,
        "{}",
        distance(&frozen.weights)
    );
    assert!(distance(&raw.weights) > 1e-2);
    assert!(distance(&averaged.weights) > 1e-4 && averaged.weights != raw.weights);
}
