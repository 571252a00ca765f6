//! A jet the models have never seen, learnt through its topics: a plant node running a shipped
//! variant (`configs/plants/warm-lab.toml`), `appj identify`'s run loop recording it over Zenoh,
//! a short fine-tune of the shipped HyperDNN on that recording, and the controller node
//! closing the loop on the same jet with the fine-tuned model.

use crate::support::{linked_sessions, spawn_plant, subscriber_to};
use appj::control::factory::{build, ControllerKind, ControllerSources};
use appj::control::{ControlConfig, ObjectiveKind};
use appj::data::{Horizons, Split, TimeSeries, TimeSeriesMeta};
use appj::identify::{run_identify, IdentifyCore, IdentifySettings};
use appj::nn::Preset;
use appj::node::controller::{run_controller, ControllerCore, ControllerSettings, Reference};
use appj::node::plant::PlantSettings;
use appj::pipeline::{train_model, TrainRequest};
use appj::plant::{DistanceProfile, PlantModel};
use appj::train::TrainSettings;
use appj_msgs::{decode, JetId, Measurement, Topic};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Duration;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("appj-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn meta() -> TimeSeriesMeta {
    TimeSeriesMeta {
        sample_time_s: 0.5,
        source: "test".into(),
        generator: serde_json::Value::Null,
        outputs: Default::default(),
    }
}

/// `appj identify`'s loop on `jet`, described by `spec`, for `samples` samples into `recording`.
async fn identify_jet(
    client: &zenoh::Session,
    jet: &JetId,
    spec: &appj::jet::JetSpec,
    samples: usize,
    recording: &Path,
) -> appj::identify::IdentifyReport {
    let settings = IdentifySettings {
        jet: jet.clone(),
        samples,
        outputs: spec.outputs.clone(),
        limits: spec.limits,
        ..IdentifySettings::default()
    };
    let core = IdentifyCore::new(settings, appj::scenario::INITIAL_INPUT).unwrap();
    let ts_meta = TimeSeriesMeta {
        outputs: spec.outputs.clone(),
        ..meta()
    };
    run_identify(
        client,
        core,
        recording,
        &ts_meta,
        Duration::from_secs(5),
        |_| {},
        std::future::pending(),
    )
    .await
    .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn identify_fine_tune_and_control_a_variant_over_zenoh() {
    let (plant_side, client) = linked_sessions().await;
    let jet = JetId::new("variant").unwrap();
    let dir = temp_dir("identify-e2e");
    let model = PlantModel::load(&root().join("configs/plants/warm-lab.toml")).unwrap();
    let identification_plant = PlantSettings {
        jet: jet.clone(),
        model,
        period: Duration::from_millis(15),
        distance: DistanceProfile::random(3, 3600.0),
        watchdog: Duration::from_secs(5),
        ..PlantSettings::default()
    };
    let (plant, stop_plant) = spawn_plant(&plant_side, identification_plant);
    // 1. Identify: 400 samples through the topics.
    let core = IdentifyCore::new(
        IdentifySettings {
            jet: jet.clone(),
            samples: 400,
            ..IdentifySettings::default()
        },
        appj::scenario::INITIAL_INPUT,
    )
    .unwrap();
    let recording = dir.join("rec.jsonl");
    let report = run_identify(
        &client,
        core,
        &recording,
        &meta(),
        Duration::from_secs(5),
        |_| {},
        std::future::pending(),
    )
    .await
    .unwrap();
    assert!(
        report.complete && report.counters.recorded == 400,
        "{report:?}"
    );
    let ts = TimeSeries::load(&recording).unwrap();
    assert_eq!(ts.len(), 400);
    stop_plant.send(()).unwrap();
    let identified = plant.await.unwrap().unwrap().setpoints;
    // 2. A short fine-tune of the shipped HyperDNN on it.
    let request = TrainRequest {
        arch: Preset::C3.architecture(Horizons::default(), true),
        settings: TrainSettings {
            epochs: 20,
            ..TrainSettings::default()
        },
        split: Split::default(),
        // One member of the shipped ensemble: the loop is what is tested, and a member
        // fine-tunes in a third of the time (`appj train --init-from` does every member).
        init_from: Some(root().join("models/npv-c3/member-1")),
    };
    let (tuned, _) = train_model(&ts, &request, &AtomicBool::new(false), &mut |_| {}).unwrap();
    let tuned_dir = dir.join("tuned");
    tuned.save(&tuned_dir).unwrap();
    // 3. The controller node on the fine-tuned model closes the loop on the same jet, started
    // again (a new plant run) so that the run does not depend on how long the fine-tune took:
    // its distance steps 4 → 6 mm at 10 s, and its period leaves a loaded machine room for
    // the dev build's steps.
    let control_plant = PlantSettings {
        jet: jet.clone(),
        model,
        period: Duration::from_millis(40),
        distance: DistanceProfile::Piecewise(vec![(0.0, 4.0), (10.0, 6.0)]),
        watchdog: Duration::from_secs(5),
        ..PlantSettings::default()
    };
    let (plant, stop_plant) = spawn_plant(&plant_side, control_plant);
    let mut sources = ControllerSources::shipped(root());
    sources.npv_model = tuned_dir;
    let controller = build(
        ControllerKind::Npv,
        ObjectiveKind::Tracking,
        &ControlConfig::default(),
        &sources,
        None,
    )
    .unwrap();
    let core = ControllerCore::new(
        ControllerSettings {
            jet: jet.clone(),
            period: Duration::from_millis(40),
            max_age: Duration::from_secs(1),
            reference: Reference::Constant(39.0),
            ..ControllerSettings::default()
        },
        controller,
    );
    let measurements = subscriber_to(&client, &jet, Topic::Measurement).await;
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let c = client.clone();
    let node = tokio::spawn(async move {
        run_controller(&c, core, async {
            let _ = stopped.await;
        })
        .await
    });
    let mut ts_c = Vec::new();
    while ts_c.len() < 160 {
        let s = tokio::time::timeout(Duration::from_secs(10), measurements.recv_async())
            .await
            .expect("the plant keeps publishing")
            .unwrap();
        ts_c.push(decode::<Measurement>(&s.payload().to_bytes()).unwrap().ts_c);
    }
    stop.send(()).unwrap();
    let counters = node.await.unwrap().unwrap();
    stop_plant.send(()).unwrap();
    let controlled = plant.await.unwrap().unwrap().setpoints;
    // Every setpoint of the identification and of the controller reached the jet as sent:
    // none had to be clamped into the input bounds, none was refused.
    for (phase, at_plant, least) in [("identify", identified, 400), ("control", controlled, 150)] {
        assert!(at_plant.accepted >= least, "{phase}: {at_plant:?}");
        assert_eq!(
            (at_plant.clamped, at_plant.non_finite, at_plant.other_run),
            (0, 0, 0),
            "{phase}: {at_plant:?}"
        );
    }
    let tail = &ts_c[120..];
    let worst = tail.iter().map(|t| (t - 39.0).abs()).fold(0.0, f64::max);
    assert!(worst < 0.3, "Ts off the reference by {worst} °C: {tail:?}");
    assert_eq!(counters.fallbacks, 0, "{counters:?}");
    std::fs::remove_dir_all(&dir).unwrap();
    plant_side.close().await.unwrap();
    client.close().await.unwrap();
}

/// No plant on the jet: a clear error, and no recording file left behind. A controller
/// already driving the jet: refused likewise.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn identify_refuses_a_jet_without_a_plant_or_with_a_controller() {
    let (a, b) = linked_sessions().await;
    let dir = temp_dir("identify-refuse");
    let out = dir.join("rec.jsonl");
    let jet = JetId::new("nobody").unwrap();
    let core = || {
        IdentifyCore::new(
            IdentifySettings {
                jet: jet.clone(),
                samples: 10,
                ..IdentifySettings::default()
            },
            appj::scenario::INITIAL_INPUT,
        )
        .unwrap()
    };
    let refusal = || async {
        run_identify(
            &b,
            core(),
            &out,
            &meta(),
            Duration::from_millis(500),
            |_| {},
            std::future::pending(),
        )
        .await
        .unwrap_err()
        .to_string()
    };
    let err = refusal().await;
    assert!(
        err.contains("no plant node or bridge is alive on jet nobody"),
        "{err}"
    );
    assert!(!out.exists(), "a refused run left a file");
    let plant = a
        .liveliness()
        .declare_token(appj_msgs::alive_key(&jet, "plant"))
        .await
        .unwrap();
    let (_, controller) = crate::support::controller_ticket(&a, &jet).await;
    crate::support::wait_for_token(&b, &jet, "controller", Duration::from_secs(10)).await;
    let err = refusal().await;
    assert!(err.contains("a controller is driving jet nobody"), "{err}");
    assert!(!out.exists());
    plant.undeclare().await.unwrap();
    controller.undeclare().await.unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    a.close().await.unwrap();
    b.close().await.unwrap();
}

/// `appj identify` as a user runs it against nothing: it says why it cannot start, fails, and
/// writes no recording.
#[test]
fn the_identify_command_refuses_a_jet_with_no_plant_clearly() {
    let dir = temp_dir("identify-cli");
    let out = dir.join("rec.jsonl");
    let ep = crate::support::endpoint(crate::support::free_port());
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_appj"))
        .args([
            "identify",
            "--jet",
            "absent",
            "--connect",
            &ep,
            "--samples",
            "10",
        ])
        .args(["--wait-for-plant", "0.5", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success(), "{err}");
    assert!(
        err.contains("no plant node or bridge is alive on jet absent"),
        "{err}"
    );
    assert!(!out.exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The lab's jet as a calibrated variant (Ts only, 1.5–5 W) on the plant node, identified
/// through its topics with its jet file: the measurements carry no Tg, the recording is a
/// Ts-only series (one output per sample, `meta.outputs = ["ts_c"]`), no setpoint leaves the
/// jet's bounds; identified as the paper's jet instead, the run stops at the first
/// measurement and says why. (This jet sits above Table I's Ts bound even at its minimum power,
/// 42.9 °C at 1.5 W, 3 slm, 4 mm, and its file keeps that bound: the supervisor holds it near
/// minimum power, which is not what is tested here.)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn identify_a_ts_only_calibrated_jet_over_zenoh() {
    use appj::jet::JetSpec;
    use appj::signals::OutputSet;
    let (plant_side, client) = linked_sessions().await;
    let jet = JetId::new("lab-ts").unwrap();
    let dir = temp_dir("identify-ts-only");
    let file = root().join("configs/plants/calibrated/mesbah-2020.toml");
    let spec = JetSpec::load(&file).unwrap();
    assert_eq!(spec.outputs, OutputSet::ts_only());
    let plant_settings = PlantSettings {
        jet: jet.clone(),
        model: PlantModel::load(&file).unwrap(),
        jet_spec: spec.clone(),
        period: Duration::from_millis(15),
        watchdog: Duration::from_secs(5),
        ..PlantSettings::default()
    };
    // Collected by callbacks: a bounded channel left undrained would hold up the sessions.
    let collect = |session: &zenoh::Session, topic: Topic| {
        let seen = std::sync::Arc::new(std::sync::Mutex::new(Vec::<Vec<u8>>::new()));
        let sink = seen.clone();
        let key = appj_msgs::topic_key(&jet, topic);
        let session = session.clone();
        async move {
            let subscriber = session
                .declare_subscriber(key)
                .callback(move |s| sink.lock().unwrap().push(s.payload().to_bytes().to_vec()))
                .await
                .unwrap();
            (subscriber, seen)
        }
    };
    let (_m_sub, measurements) = collect(&client, Topic::Measurement).await;
    let (_s_sub, setpoints) = collect(&plant_side, Topic::Setpoint).await;
    let (plant, stop_plant) = spawn_plant(&plant_side, plant_settings);
    let recording = dir.join("rec.jsonl");
    let report = identify_jet(&client, &jet, &spec, 150, &recording).await;
    assert!(
        report.complete && report.counters.recorded == 150,
        "{report:?}"
    );
    assert_eq!(report.max_tg_c, None, "{report:?}");
    assert_eq!(report.counters.invalid, 0, "{report:?}");
    let ts = TimeSeries::load(&recording).unwrap();
    assert_eq!(ts.meta.outputs, OutputSet::ts_only());
    assert_eq!(ts.len(), 150);
    assert!(ts.y.iter().all(|y| y.len() == 1), "a sample with Tg");
    let text = std::fs::read_to_string(&recording).unwrap();
    assert!(text
        .lines()
        .next()
        .unwrap()
        .contains(r#""outputs":["ts_c"]"#));
    // What was on the wire: no measurement with a Tg, no setpoint outside 1.5–5 W.
    let seen: Vec<Measurement> = measurements
        .lock()
        .unwrap()
        .iter()
        .map(|b| decode(b).unwrap())
        .collect();
    assert!(seen.len() >= 150, "{} measurements seen", seen.len());
    assert!(
        seen.iter().all(|m| m.tg_c.is_none()),
        "a measurement with Tg"
    );
    let sent: Vec<appj_msgs::Setpoint> = setpoints
        .lock()
        .unwrap()
        .iter()
        .map(|b| decode(b).unwrap())
        .collect();
    assert!(sent.len() >= 150, "{} setpoints seen", sent.len());
    let p = spec.limits.inputs.power_w;
    assert!(
        sent.iter().all(|s| p.contains(s.power_w)),
        "a setpoint outside {p:?}"
    );
    // The same jet identified as the paper's (Ts and Tg): refused at the first measurement.
    let core = IdentifyCore::new(
        IdentifySettings {
            jet: jet.clone(),
            samples: 10,
            ..IdentifySettings::default()
        },
        appj::scenario::INITIAL_INPUT,
    )
    .unwrap();
    let err = run_identify(
        &client,
        core,
        &dir.join("paper.jsonl"),
        &meta(),
        Duration::from_secs(5),
        |_| {},
        std::future::pending(),
    )
    .await
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("measures no Tg") && err.contains("--jet-file"),
        "{err}"
    );
    stop_plant.send(()).unwrap();
    let counters = plant.await.unwrap().unwrap();
    assert_eq!(counters.setpoints.clamped, 0, "{counters:?}");
    std::fs::remove_dir_all(&dir).unwrap();
    plant_side.close().await.unwrap();
    client.close().await.unwrap();
}

/// The README's "On your own jet" for a jet that measures Ts only, through its topics: a
/// plant node playing the calibrated 2020 jet of the paper's lab (Ts only, 1.5–5 W), `appj
/// identify`'s loop recording it, a HyperDNN of Ts alone trained from scratch on the recording,
/// and the controller node closing the loop with it within the jet's own limits. Nothing on
/// the wire or in a file carries a Tg.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_ts_only_jet_is_identified_trained_and_controlled_through_its_topics() {
    use appj::jet::JetSpec;
    use appj::signals::OutputSet;
    let (plant_side, client) = linked_sessions().await;
    let jet = JetId::new("lab-2020").unwrap();
    let dir = temp_dir("ts-only-e2e");
    let file = root().join("configs/plants/calibrated/mesbah-2020.toml");
    let spec = JetSpec::load(&file).unwrap();
    let model = PlantModel::load(&file).unwrap();
    let plant_at = |period_ms: u64| PlantSettings {
        jet: jet.clone(),
        model,
        jet_spec: spec.clone(),
        period: Duration::from_millis(period_ms),
        watchdog: Duration::from_secs(5),
        ..PlantSettings::default()
    };
    // 1. Identify: 800 samples (400 s of jet time, the slow mode's 25 s many times over).
    let (plant, stop_plant) = spawn_plant(&plant_side, plant_at(15));
    let recording = dir.join("rec.jsonl");
    let report = identify_jet(&client, &jet, &spec, 800, &recording).await;
    assert!(report.complete, "{report:?}");
    stop_plant.send(()).unwrap();
    plant.await.unwrap().unwrap();
    let ts = TimeSeries::load(&recording).unwrap();
    assert_eq!(ts.meta.outputs, OutputSet::ts_only());
    // 2. A HyperDNN of Ts alone, trained from scratch on the recording (the shipped ones
    // model Ts and Tg and cannot be refitted to a jet without Tg).
    let model_dir = crate::support::train_ts_only(&ts, &dir.join("model"));
    let meta_json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(model_dir.join("model.json")).unwrap())
            .unwrap();
    assert_eq!(
        meta_json["architecture"]["outputs"],
        serde_json::json!(["ts_c"])
    );
    // 3. The controller node on it, with the jet's limits, on the jet started again.
    let mut sources = ControllerSources::shipped(root());
    sources.npv_model = model_dir;
    let config = ControlConfig {
        limits: spec.limits,
        ..ControlConfig::default()
    };
    let controller = build(
        ControllerKind::Npv,
        ObjectiveKind::Tracking,
        &config,
        &sources,
        None,
    )
    .unwrap();
    let said = appj::node::controller::check_jet(controller.as_ref(), &spec).unwrap();
    assert!(said.contains("Tg not enforced"), "{said}");
    let reference = 46.0;
    let core = ControllerCore::new(
        ControllerSettings {
            jet: jet.clone(),
            period: Duration::from_millis(40),
            max_age: Duration::from_secs(1),
            reference: Reference::Constant(reference),
            limits: spec.limits,
            ..ControllerSettings::default()
        },
        controller,
    );
    let (plant, stop_plant) = spawn_plant(&plant_side, plant_at(40));
    let measurements = subscriber_to(&client, &jet, Topic::Measurement).await;
    // Collected by a callback: a bounded channel left undrained would hold up the sessions.
    let sink = std::sync::Arc::new(std::sync::Mutex::new(Vec::<Vec<u8>>::new()));
    let into = sink.clone();
    let _setpoints = plant_side
        .declare_subscriber(appj_msgs::topic_key(&jet, Topic::Setpoint))
        .callback(move |s| into.lock().unwrap().push(s.payload().to_bytes().to_vec()))
        .await
        .unwrap();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let c = client.clone();
    let node = tokio::spawn(async move {
        run_controller(&c, core, async {
            let _ = stopped.await;
        })
        .await
    });
    let mut seen = Vec::new();
    while seen.len() < 240 {
        let s = tokio::time::timeout(Duration::from_secs(10), measurements.recv_async())
            .await
            .expect("the plant keeps publishing")
            .unwrap();
        seen.push(decode::<Measurement>(&s.payload().to_bytes()).unwrap());
    }
    stop.send(()).unwrap();
    let counters = node.await.unwrap().unwrap();
    stop_plant.send(()).unwrap();
    let at_plant = plant.await.unwrap().unwrap().setpoints;
    let sent: Vec<appj_msgs::Setpoint> = sink
        .lock()
        .unwrap()
        .iter()
        .map(|b| decode(b).unwrap())
        .collect();
    assert!(
        seen.iter().all(|m| m.tg_c.is_none()),
        "a measurement with Tg"
    );
    let p = spec.limits.inputs.power_w;
    assert!(sent.len() >= 200, "{} setpoints", sent.len());
    assert!(
        sent.iter().all(|s| p.contains(s.power_w)),
        "a setpoint outside {p:?}"
    );
    assert_eq!(
        (at_plant.clamped, at_plant.non_finite, at_plant.other_run),
        (0, 0, 0),
        "{at_plant:?}"
    );
    assert_eq!(
        (counters.invalid, counters.unmeasured),
        (0, 0),
        "{counters:?}"
    );
    let tail: Vec<f64> = seen[160..].iter().map(|m| m.ts_c).collect();
    let mean_error = tail.iter().map(|t| (t - reference).abs()).sum::<f64>() / tail.len() as f64;
    eprintln!(
        "Ts-only jet: mean |Ts - {reference}| over the last 80 samples {mean_error:.3} °C; {counters:?}"
    );
    // Measured 0.002 °C in each run; a limit cycle (the undertrained model of
    // `train_ts_only`'s history) would be 0.3 °C and more.
    assert!(
        mean_error < 0.1,
        "Ts {mean_error} °C off the reference: {tail:?}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
    plant_side.close().await.unwrap();
    client.close().await.unwrap();
}

/// A `--supervisor-plant` that is not a plant file is refused before anything is sent, naming
/// the flag and the file.
#[test]
fn the_identify_command_refuses_a_bad_supervisor_plant() {
    let dir = temp_dir("identify-supervisor-plant");
    let out = dir.join("rec.jsonl");
    let bad = dir.join("not-a-plant.toml");
    std::fs::write(&bad, "Mw = \"heavy\"\n").unwrap();
    for plant in [bad.clone(), dir.join("missing.toml")] {
        let run = std::process::Command::new(env!("CARGO_BIN_EXE_appj"))
            .args(["identify", "--samples", "10", "--wait-for-plant", "0.5"])
            .arg("--supervisor-plant")
            .arg(&plant)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&run.stderr);
        assert!(!run.status.success(), "{err}");
        assert!(
            err.contains("--supervisor-plant") && err.contains(&*plant.to_string_lossy()),
            "{err}"
        );
        assert!(!out.exists());
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Without `--supervisor-plant`, a `--jet-file` that is a plant variant (the calibrated 2020
/// jet) is the supervisor's model, and a jet file of outputs and limits alone leaves the
/// two-sample estimate; each run says which before it looks for the jet.
#[test]
fn a_jet_file_that_is_a_plant_variant_is_the_supervisors_model() {
    let dir = temp_dir("identify-supervisor-default");
    let out = dir.join("rec.jsonl");
    let jet_only = dir.join("jet.toml");
    std::fs::write(
        &jet_only,
        "outputs = [\"ts_c\"]\n[limits]\npower_w = [1.5, 5.0]\n",
    )
    .unwrap();
    let variant =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/plants/calibrated/mesbah-2020.toml");
    for (file, expected) in [
        (
            variant.clone(),
            format!("with the plant variant {}", variant.display()),
        ),
        (
            jet_only.clone(),
            "extrapolates Ts over two samples".to_owned(),
        ),
    ] {
        let run = std::process::Command::new(env!("CARGO_BIN_EXE_appj"))
            .args(["identify", "--samples", "10", "--wait-for-plant", "0.2"])
            .arg("--jet-file")
            .arg(&file)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&run.stderr);
        assert!(err.contains(&expected), "{err}");
        // No jet is alive here: refused before anything is sent or recorded.
        assert!(
            !run.status.success() && err.contains("no plant node or bridge is alive"),
            "{err}"
        );
        assert!(!out.exists());
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
