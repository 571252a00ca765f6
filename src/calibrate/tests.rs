//! The calibration on recordings simulated from a variant with every feature on: it finds the
//! variant again.

use super::*;
use crate::data::TimeSeriesMeta;
use rand::{Rng, SeedableRng};

pub(crate) fn synthetic() -> PlantModel {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("configs/plants/synthetic/slow-substrate.toml");
    PlantModel::load(&path).unwrap()
}

/// `n` samples of `model` at 0.5 s and 4 mm under random holds of 10–30 s over the lab's jet's
/// range (1.5–4 W, 1.5–7.5 slm), from the steady state of the first input; noise-free, and
/// Ts only read by the calibration.
pub(crate) fn recording(model: &PlantModel, n: usize, seed: u64) -> TimeSeries {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let draw = |rng: &mut rand_chacha::ChaCha8Rng| Inputs {
        power_w: rng.random_range(1.5..4.0),
        flow_slm: rng.random_range(1.5..7.5),
    };
    let mut u = draw(&mut rng);
    let mut plant = Plant::new(model, u, 4.0).unwrap();
    let mut ts = TimeSeries {
        meta: TimeSeriesMeta {
            sample_time_s: 0.5,
            source: "simulation".into(),
            generator: serde_json::Value::Null,
            // A real jet's recording: Ts only.
            outputs: crate::signals::OutputSet::ts_only(),
        },
        u: Vec::new(),
        y: Vec::new(),
        d: Vec::new(),
        breaks: Vec::new(),
    };
    let mut hold = rng.random_range(20..=60);
    for _ in 0..n {
        if hold == 0 {
            u = draw(&mut rng);
            hold = rng.random_range(20..=60);
        }
        hold -= 1;
        let y = plant.advance(u, 4.0, 0.5).unwrap();
        ts.u.push([u.power_w, u.flow_slm]);
        ts.y.push(vec![y.ts_c]);
        ts.d.push(4.0);
    }
    ts
}

/// The test of issue #29: on a recording of the synthetic variant the calibration recovers
/// each fitted constant within 5 % (the flow exponent and the slope, which could be near
/// zero, within 5 % of their scale) and the dead time exactly, and predicts the held-out part.
#[test]
fn calibration_recovers_the_variant_it_was_simulated_from() {
    let truth = synthetic();
    let ts = recording(&truth, 1400, 7);
    let cal = calibrate(&ts, &CalibrationSettings::default()).unwrap();
    eprintln!(
        "{} simulations in {:.1} s; trials {:?}; {}; fitted {:?}",
        cal.simulations, cal.seconds, cal.dead_time_trials, cal.termination, cal.fitted
    );
    assert_eq!(cal.dead_samples, 1, "{:?}", cal.dead_time_trials);
    assert_eq!(cal.model.dead_time_s, truth.dead_time_s);
    for (key, value) in &cal.fitted {
        let knob = Knob::AT_ONE_DISTANCE
            .into_iter()
            .find(|k| k.key() == *key)
            .unwrap();
        let want = knob.get(&truth);
        let scale = match knob {
            Knob::BulkFlowExponent | Knob::HolderFlowExponent | Knob::Offset => want.abs().max(1.0),
            Knob::SatSlope => want.abs().max(0.1),
            _ => want.abs(),
        };
        assert!(
            (value - want).abs() <= 0.05 * scale,
            "{key}: fitted {value}, simulated with {want}"
        );
    }
    assert!(cal.held_out.bfr_percent > 99.0, "{:?}", cal.held_out);
    // Started afresh, the held-out part starts at rest at its first Ts, which the jet was not
    // (its slow modes were still moving): that costs a few tenths of a degree here.
    assert!(
        cal.held_out_restarted.rmse_c < 0.5,
        "{:?}",
        cal.held_out_restarted
    );
    // The variant file says what it is and reads back as the calibrated model, and as a jet
    // that measures what the recording measured (Ts only: no Tg invented) within the inputs
    // it held.
    let text = variant_toml(&cal, &["test".into()], &ts);
    let back = PlantModel::from_toml(&text, "calibrated").unwrap();
    assert_eq!(back, cal.model);
    assert!(
        text.contains("Held-out") && text.starts_with("# test\n"),
        "{text}"
    );
    let jet = crate::jet::JetSpec::from_toml(&text, "calibrated").unwrap();
    assert_eq!(jet.outputs, ts.meta.outputs);
    assert_eq!(jet.outputs, crate::signals::OutputSet::ts_only());
    let held = |i: usize| {
        let on = ts.u.iter().map(|u| u[i]).filter(|&v| v > JET_OFF_BELOW);
        on.clone().fold(f64::INFINITY, f64::min)..=on.fold(f64::NEG_INFINITY, f64::max)
    };
    assert_eq!(
        (jet.limits.inputs.power_w.min, jet.limits.inputs.power_w.max),
        (*held(0).start(), *held(0).end())
    );
    assert_eq!(
        (
            jet.limits.inputs.flow_slm.min,
            jet.limits.inputs.flow_slm.max
        ),
        (*held(1).start(), *held(1).end())
    );
}

/// Runs split at breaks and at samples with the jet off; each starts again from its measured
/// Ts, and the samples where the jet is off are neither simulated nor scored.
#[test]
fn runs_restart_at_breaks_and_leave_out_the_jet_off() {
    let truth = synthetic();
    let mut ts = recording(&truth, 60, 3);
    for k in 0..5 {
        ts.u[k] = [0.0, 0.0];
    }
    ts.u[30] = [3.0, 0.0];
    ts.breaks = vec![45];
    assert_eq!(runs(&ts, 0..60), vec![5..30, 31..45, 45..60]);
    assert_eq!(runs(&ts, 10..50), vec![10..30, 31..45, 45..50]);
    let sim = simulate(&truth, &ts, 0..60).unwrap();
    for k in [0, 4, 30] {
        assert!(sim.ts_c[k].is_nan() && !sim.scored[k]);
    }
    for k in [5, 31, 45] {
        assert_eq!(sim.ts_c[k], ts.y[k][0], "a run starts at its measured Ts");
        assert!(!sim.scored[k]);
    }
    assert!(sim.scored[6] && sim.scored[46]);
    assert_eq!(sim.score(&ts, 0..60).samples, 60 - 5 - 1 - 3);
}

/// A recording too short to fit to, and settings out of range, are refused with a message
/// that says why.
#[test]
fn too_short_a_recording_is_refused() {
    let ts = recording(&synthetic(), 250, 1);
    let err = calibrate(&ts, &CalibrationSettings::default()).unwrap_err();
    assert!(matches!(err, CalibrateError::TooShort(_)), "{err}");
    let msg = err.to_string();
    assert!(
        msg.contains("250 samples") && msg.contains("at least 100"),
        "{msg}"
    );
    let bad = CalibrationSettings {
        held_out: 0.0,
        ..CalibrationSettings::default()
    };
    assert!(matches!(
        calibrate(&ts, &bad),
        Err(CalibrateError::Settings(_))
    ));
}
