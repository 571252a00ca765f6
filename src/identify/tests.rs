//! The identification run in lock-step with the simulated jet: every shipped plant variant, with
//! noise, kept safe by the supervisor; the recording holds what the jet did, with its gaps.

use super::*;
use crate::data::recording::RecordedSample;
use crate::limits::{JetLimits, INPUT_BOUNDS};
use crate::plant::{DistanceProfile, Inputs, MeasurementNoise, Plant, PlantModel, SAMPLE_TIME_S};
use appj_msgs::Measurement;

const RUN: u32 = 9;

/// What a lock-step identification did.
struct Outcome {
    samples: Vec<RecordedSample>,
    true_ts_max: f64,
    true_tg_max: f64,
    counters: IdentifyCounters,
    /// The true input applied over every interval (what the plant was given).
    applied: Vec<Inputs>,
}

/// Runs `samples` measurements of an identification against `model`, with measurement noise
/// σ = `noise` °C and the distance profile `distance`; `lose` drops those measurements.
fn identify_lock_step(
    model: &PlantModel,
    samples: u64,
    noise: f64,
    distance: &DistanceProfile,
    lose: &[u64],
) -> Outcome {
    identify_lock_step_with(
        model,
        samples,
        noise,
        distance,
        lose,
        SupervisorSettings::default(),
        11,
    )
}

fn identify_lock_step_with(
    model: &PlantModel,
    samples: u64,
    noise: f64,
    distance: &DistanceProfile,
    lose: &[u64],
    supervisor: SupervisorSettings,
    noise_seed: u64,
) -> Outcome {
    let settings = IdentifySettings {
        samples: samples as usize,
        seed: 4,
        supervisor,
        ..IdentifySettings::default()
    };
    identify_lock_step_of(model, settings, noise, distance, lose, noise_seed)
}

/// The lock-step run with any settings (the jet's outputs and limits among them): the plant's
/// measurements carry a Tg only where `settings.outputs` has one.
fn identify_lock_step_of(
    model: &PlantModel,
    settings: IdentifySettings,
    noise: f64,
    distance: &DistanceProfile,
    lose: &[u64],
    noise_seed: u64,
) -> Outcome {
    let initial = crate::scenario::INITIAL_INPUT;
    identify_lock_step_from(model, settings, initial, noise, distance, lose, noise_seed)
}

/// As [`identify_lock_step_of`], the jet at rest at the steady state of `initial` at the start.
fn identify_lock_step_from(
    model: &PlantModel,
    settings: IdentifySettings,
    initial: Inputs,
    noise: f64,
    distance: &DistanceProfile,
    lose: &[u64],
    noise_seed: u64,
) -> Outcome {
    let samples = settings.samples as u64;
    let bounds = settings.limits.inputs;
    let measures_tg = settings.outputs.has(crate::signals::OutputSignal::Tg);
    let mut core = IdentifyCore::new(settings, initial).unwrap();
    let mut plant = Plant::new(model, initial, distance.at(0.0)).unwrap();
    let mut noise = MeasurementNoise::new(noise, noise_seed).unwrap();
    let mut input = initial;
    let mut out = Outcome {
        samples: Vec::new(),
        true_ts_max: f64::NEG_INFINITY,
        true_tg_max: f64::NEG_INFINITY,
        counters: IdentifyCounters::default(),
        applied: Vec::new(),
    };
    for seq in 0..samples {
        let t = seq as f64 * SAMPLE_TIME_S;
        if seq > 0 {
            let y = plant
                .advance(input, distance.at(t - SAMPLE_TIME_S), SAMPLE_TIME_S)
                .unwrap();
            out.true_ts_max = out.true_ts_max.max(y.ts_c);
            out.true_tg_max = out.true_tg_max.max(y.tg_c);
            out.applied.push(input);
        }
        if lose.contains(&seq) {
            continue;
        }
        let y = noise.measure(plant.outputs());
        let m = Measurement {
            jet: "jet0".into(),
            run_id: RUN,
            seq,
            t_valid_ns: 0,
            ts_c: y.ts_c,
            tg_c: measures_tg.then_some(y.tg_c),
            distance_mm: distance.at(t),
        };
        let step = core
            .on_measurement(&m)
            .expect("a new measurement is answered");
        let sp = step.setpoint;
        let u = Inputs {
            power_w: sp.power_w,
            flow_slm: sp.flow_slm,
        };
        assert!(bounds.contains(u), "setpoint out of bounds: {sp:?}");
        assert_eq!((sp.run_id, sp.answers_seq), (RUN, seq));
        input = u;
        out.samples.extend(step.sample);
    }
    out.counters = core.counters();
    out
}

fn variants() -> Vec<(String, PlantModel)> {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/plants");
    let mut v = vec![("built-in".to_owned(), PlantModel::default())];
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    files.sort();
    for f in files {
        let name = f.file_stem().unwrap().to_string_lossy().into_owned();
        v.push((name, PlantModel::load(&f).unwrap()));
    }
    v
}

/// The target of the identification issue: on every shipped variant, with the paper's
/// measurement noise, no setpoint leaves the input bounds and the true Ts stays ≤ 43 °C.
#[test]
fn identification_keeps_every_variant_safe() {
    let distance = DistanceProfile::random(3, 1200.0);
    for (name, model) in variants() {
        let out = identify_lock_step(&model, 2000, 0.2, &distance, &[]);
        assert!(
            out.true_ts_max <= 43.0,
            "{name}: true Ts reached {:.2} °C",
            out.true_ts_max
        );
        assert_eq!(out.samples.len(), 1999, "{name}");
        // The data still reach the top of the controller's operating region.
        let hot = out.samples.iter().filter(|s| s.y[0] > 40.0).count();
        assert!(hot >= 40, "{name}: only {hot} samples above 40 °C");
        eprintln!(
            "{name}: true Ts max {:.2} °C, Tg max {:.1} °C, {} lowered, {} limited, {hot} above 40 °C",
            out.true_ts_max, out.true_tg_max, out.counters.lowered, out.counters.limited
        );
    }
}

/// Each recorded sample pairs the input applied over an interval with the output at its end,
/// and a lost measurement is a gap: the recording reads back with a break there.
#[test]
fn the_recording_pairs_inputs_with_their_responses_and_keeps_gaps() {
    let distance = DistanceProfile::Constant(4.0);
    let out = identify_lock_step(&PlantModel::default(), 60, 0.0, &distance, &[20, 21, 40]);
    // Measurements 20, 21 and 40 lost: samples 19→20, 20→21, 21→22, 39→40, 40→41 missing.
    assert_eq!(out.samples.len(), 59 - 5);
    assert_eq!(out.counters.gaps, 2);
    for s in &out.samples {
        let applied = out.applied[s.seq as usize];
        assert_eq!(s.u, [applied.power_w, applied.flow_slm], "seq {}", s.seq);
    }
    let mut lines = String::from("{\"meta\":{\"sample_time_s\":0.5,\"source\":\"test\"}}\n");
    for s in &out.samples {
        lines += &serde_json::to_string(s).unwrap();
        lines.push('\n');
    }
    let (ts, _) = crate::data::recording::parse(&lines, "test").unwrap();
    // Samples of seq 0–18, then 22–38, then 41–58.
    assert_eq!(ts.breaks, vec![19, 36]);
    // And the recorded output is the plant's response to the recorded input.
    let first = &out.samples[0];
    let mut plant = Plant::at_steady_state(crate::scenario::INITIAL_INPUT, 4.0).unwrap();
    let y = plant
        .advance(
            Inputs {
                power_w: first.u[0],
                flow_slm: first.u[1],
            },
            4.0,
            SAMPLE_TIME_S,
        )
        .unwrap();
    assert!((y.ts_c - first.y[0]).abs() < 1e-12 && (y.tg_c - first.y[1]).abs() < 1e-12);
}

#[test]
fn a_bad_measurement_lowers_the_power_and_is_never_recorded() {
    let mut core =
        IdentifyCore::new(IdentifySettings::default(), crate::scenario::INITIAL_INPUT).unwrap();
    let m = |seq: u64, ts: f64| Measurement {
        jet: "jet0".into(),
        run_id: RUN,
        seq,
        t_valid_ns: 0,
        ts_c: ts,
        tg_c: Some(50.0),
        distance_mm: 4.0,
    };
    core.on_measurement(&m(0, 35.0)).unwrap();
    let bad = core.on_measurement(&m(1, f64::NAN)).unwrap();
    assert_eq!(bad.setpoint.power_w, INPUT_BOUNDS.power_w.min);
    assert!(bad.sample.is_none());
    // The sample after it has no valid predecessor: not recorded either.
    assert!(core.on_measurement(&m(2, 35.0)).unwrap().sample.is_none());
    assert!(core.on_measurement(&m(3, 35.0)).unwrap().sample.is_some());
    // A duplicate changes nothing.
    assert!(core.on_measurement(&m(3, 35.0)).is_none());
    let c = core.counters();
    assert_eq!((c.invalid, c.recorded, c.dropped), (1, 1, 1));
}

/// The supervisor against its rules: it lowers the power near a bound, shortens heating moves
/// when the next sample would come too close, and leaves cooling moves alone.
#[test]
fn the_supervisor_lowers_limits_and_lets_cooling_pass() {
    let s = Supervisor::new(SupervisorSettings::default(), JetLimits::paper()).unwrap();
    let u = |p, q| Inputs {
        power_w: p,
        flow_slm: q,
    };
    let y = |ts, tg| Measured {
        ts_c: ts,
        tg_c: Some(tg),
    };
    // Near the Ts bound: minimum power, the flow not lowered.
    let (sent, why) = s.filter(u(6.0, 2.0), u(5.0, 3.0), y(42.1, 60.0), None);
    assert_eq!(sent, u(1.5, 3.0));
    assert!(matches!(why, Some(Intervention::Lowered { .. })));
    // Heading for the bound (rising 1 °C per sample, at 40.6 °C).
    let (_, why) = s.filter(u(5.0, 3.0), u(5.0, 3.0), y(40.6, 60.0), Some(y(39.6, 59.0)));
    assert!(matches!(why, Some(Intervention::Lowered { .. })));
    // Tg within its margin.
    let (sent, _) = s.filter(u(8.0, 1.0), u(5.0, 3.0), y(35.0, 76.0), None);
    assert_eq!(sent.power_w, 1.5);
    // Far from the bounds a small move passes, a large one is shortened.
    let (sent, why) = s.filter(u(3.2, 3.0), u(3.0, 3.0), y(32.0, 45.0), None);
    assert_eq!((sent, why), (u(3.2, 3.0), None));
    let (sent, why) = s.filter(u(8.0, 1.0), u(3.0, 3.0), y(36.0, 50.0), None);
    assert!(sent.power_w < 8.0 && sent.flow_slm > 1.0, "{sent:?}");
    assert!(matches!(why, Some(Intervention::Limited { .. })));
    // Cooling moves always pass.
    let (sent, why) = s.filter(u(1.5, 6.0), u(7.0, 2.0), y(41.0, 70.0), None);
    assert_eq!((sent, why), (u(1.5, 6.0), None));
    for bad in [
        SupervisorSettings {
            ts_margin_c: -1.0,
            ..SupervisorSettings::default()
        },
        SupervisorSettings {
            fastest_decay: 1.0,
            ..SupervisorSettings::default()
        },
    ] {
        assert!(Supervisor::new(bad, JetLimits::paper()).is_err());
    }
}

/// A Ts-only jet with the lab's limits (1.5–5 W): the excitation stays in them, the
/// supervisor's minimum power is theirs, and Tg's bound plays no part; a Tg the jet does not
/// measure is left out of the recording, one it measures but that is missing is invalid.
#[test]
fn a_ts_only_jet_is_identified_within_its_own_limits_and_records_ts_alone() {
    use crate::jet::JetSpec;
    use crate::signals::OutputSet;
    let spec = JetSpec::from_toml(
        "outputs = [\"ts_c\"]\n[limits]\npower_w = [1.5, 5.0]\nflow_slm = [1.5, 7.5]\n",
        "lab.toml",
    )
    .unwrap();
    let lab = spec.limits;
    // The supervisor: Tg is not looked at when it is not measured.
    let s = Supervisor::new(SupervisorSettings::default(), lab).unwrap();
    let u = |p, q| Inputs {
        power_w: p,
        flow_slm: q,
    };
    let ts_only = |ts| Measured {
        ts_c: ts,
        tg_c: None,
    };
    let hot_tg = Measured {
        ts_c: 35.0,
        tg_c: Some(79.0),
    };
    let (sent, why) = s.filter(u(3.2, 3.0), u(3.0, 3.0), hot_tg, None);
    assert_eq!(sent.power_w, 1.5);
    assert!(matches!(why, Some(Intervention::Lowered { .. })));
    let (sent, why) = s.filter(u(3.2, 3.0), u(3.0, 3.0), ts_only(35.0), None);
    assert_eq!((sent, why), (u(3.2, 3.0), None));
    // The jet's bounds: a wish of 8 W is clamped to 5 W before anything else.
    let (sent, _) = s.filter(u(8.0, 1.0), u(5.0, 3.0), ts_only(30.0), None);
    assert!(sent.power_w <= 5.0 && sent.flow_slm >= 1.5, "{sent:?}");
    let (sent, why) = s.filter(u(5.0, 3.0), u(5.0, 3.0), ts_only(42.2), None);
    assert_eq!(sent.power_w, 1.5);
    let text = why.unwrap().describe();
    assert!(text.contains("Ts 42.20") && !text.contains("Tg"), "{text}");
    // The lock-step run on the built-in plant with the lab jet's file.
    let settings = IdentifySettings {
        samples: 300,
        seed: 4,
        outputs: spec.outputs.clone(),
        limits: lab,
        ..IdentifySettings::default()
    };
    let distance = DistanceProfile::Constant(4.0);
    let out = identify_lock_step_of(&PlantModel::default(), settings, 0.0, &distance, &[], 1);
    assert_eq!(out.samples.len(), 299);
    assert!(out.samples.iter().all(|s| s.y.len() == 1), "a Tg recorded");
    assert!(out
        .samples
        .iter()
        .all(|s| lab.inputs.power_w.contains(s.u[0]) && lab.inputs.flow_slm.contains(s.u[1])));
    assert!(
        out.samples.iter().any(|s| s.u[0] > 4.0),
        "5 W never approached"
    );
    // The core: a Tg sent anyway is ignored; a paper jet's measurement without Tg is invalid.
    let m = |seq: u64, tg: Option<f64>| Measurement {
        jet: "jet0".into(),
        run_id: RUN,
        seq,
        t_valid_ns: 0,
        ts_c: 35.0,
        tg_c: tg,
        distance_mm: 4.0,
    };
    let lab_settings = IdentifySettings {
        outputs: OutputSet::ts_only(),
        limits: lab,
        ..IdentifySettings::default()
    };
    let mut core = IdentifyCore::new(lab_settings, crate::scenario::INITIAL_INPUT).unwrap();
    core.on_measurement(&m(0, Some(50.0))).unwrap();
    let step = core.on_measurement(&m(1, Some(50.0))).unwrap();
    assert_eq!(step.sample.unwrap().y, vec![35.0]);
    assert_eq!(core.counters().ignored_tg, 2);
    let mut paper =
        IdentifyCore::new(IdentifySettings::default(), crate::scenario::INITIAL_INPUT).unwrap();
    paper.on_measurement(&m(0, Some(50.0))).unwrap();
    let bad = paper.on_measurement(&m(1, None)).unwrap();
    assert!(bad.sample.is_none());
    assert_eq!(bad.setpoint.power_w, INPUT_BOUNDS.power_w.min);
    assert_eq!(paper.counters().invalid, 1);
}

/// The calibrated variants of the lab's jet (slow modes of 10 s and more, a saturating power)
/// and the synthetic slow jet (a dead time too), from rest at their coolest input, with a Ts
/// bound 60 % of the way from its steady state to their hottest so that the excitation presses
/// on it: with the jet's model the supervisor keeps the true Ts below the bound (never above it
/// for more than two samples, never more than 0.1 °C over it), and the data reach the bound's
/// neighbourhood about as often as with the two-sample estimate, which lets the jet with a
/// dead time run over.
#[test]
fn on_slow_jets_the_supervisor_predicts_the_heating_with_the_jets_model() {
    use crate::jet::JetSpec;
    let plants = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/plants");
    let mut files: Vec<_> = std::fs::read_dir(plants.join("calibrated"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    files.sort();
    assert!(files.len() >= 3, "{files:?}");
    // And the synthetic slow jet, which has the dead time the calibrated ones were not fitted
    // with.
    files.push(plants.join("synthetic/slow-substrate.toml"));
    let (mut over_with_model, mut over_two_sample) = (0, 0);
    for f in files {
        let name = f.file_stem().unwrap().to_string_lossy().into_owned();
        let model = PlantModel::load(&f).unwrap();
        let spec = JetSpec::load(&f).unwrap();
        let mut limits = spec.limits;
        // Between the coolest and the hottest steady state of the jet's inputs (its power
        // saturates: the 2019 jet gets no hotter than about 40 °C), above the start.
        let ss = |p: f64, q: f64| {
            model
                .steady_state(
                    Inputs {
                        power_w: p,
                        flow_slm: q,
                    },
                    4.0,
                )
                .unwrap()
                .ts_c
        };
        let (p, q) = (limits.inputs.power_w, limits.inputs.flow_slm);
        let (coolest, hottest) = (ss(p.min, q.max), ss(p.max, q.min));
        limits.outputs.ts_c.max = coolest + 0.6 * (hottest - coolest);
        // From rest at the coolest input, as a jet after its warm-up at low power.
        let initial = Inputs {
            power_w: p.min,
            flow_slm: q.max,
        };
        let bound = limits.outputs.ts_c.max;
        let run = |supervisor_model: Option<PlantModel>| {
            let settings = IdentifySettings {
                samples: 2000,
                seed: 4,
                outputs: spec.outputs.clone(),
                limits,
                supervisor_model,
                ..IdentifySettings::default()
            };
            let d = DistanceProfile::Constant(4.0);
            identify_lock_step_from(&model, settings, initial, 0.2, &d, &[], 11)
        };
        let with_model = run(Some(model));
        let two_sample = run(None);
        let over = |o: &Outcome| {
            // The true Ts at the end of each interval, from the recording's inputs replayed.
            let mut plant = Plant::new(&model, initial, 4.0).unwrap();
            let (mut longest, mut run_len, mut total) = (0, 0, 0);
            for &u in &o.applied {
                let ts = plant.advance(u, 4.0, SAMPLE_TIME_S).unwrap().ts_c;
                if ts > bound {
                    run_len += 1;
                    total += 1;
                    longest = longest.max(run_len);
                } else {
                    run_len = 0;
                }
            }
            (longest, total)
        };
        let (longest, total) = over(&with_model);
        let (old_longest, old_total) = over(&two_sample);
        let near = |o: &Outcome| o.samples.iter().filter(|s| s.y[0] > bound - 2.0).count();
        let (near, old_near) = (near(&with_model), near(&two_sample));
        eprintln!(
            "{name}: bound {bound:.2} °C (steady states {coolest:.2}–{hottest:.2}); with the model: true Ts max {:.2}, {total} samples over \
             (longest {longest}), {} lowered, {} limited, {near} within 2 °C; two-sample: true \
             Ts max {:.2}, {old_total} over (longest {old_longest}), {old_near} within 2 °C",
            with_model.true_ts_max,
            with_model.counters.lowered,
            with_model.counters.limited,
            two_sample.true_ts_max,
        );
        assert!(
            longest <= 2,
            "{name}: {longest} samples in a row above {bound:.2} °C"
        );
        assert!(
            with_model.true_ts_max <= bound + 0.1,
            "{name}: the true Ts reached {:.2} °C over a bound of {bound:.2}",
            with_model.true_ts_max
        );
        (over_with_model, over_two_sample) = (over_with_model + total, over_two_sample + old_total);
        // The data still reach the bound's neighbourhood, at least half as often as the old
        // rule's (which keeps the jet safe by luck rather than by prediction).
        assert!(
            near >= 20 && 2 * near >= old_near,
            "{name}: {near} samples within 2 °C of the bound ({old_near} with the old rule)"
        );
    }
    // The jet with a dead time is where the two-sample estimate comes late.
    assert!(
        over_two_sample > 2 * over_with_model,
        "samples over the bound: {over_with_model} with the model, {over_two_sample} without"
    );
}
