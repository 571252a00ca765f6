//! Both nodes in one process over Zenoh: NPV-DeePC on the shipped HyperDNN closes the loop
//! around the simulated jet.

use crate::support::{linked_sessions, npv_controller, spawn_plant, subscriber_to, wait_for_token};
use appj::limits::INPUT_BOUNDS;
use appj::node::controller::{run_controller, ControllerCore, ControllerSettings, Reference};
use appj::node::plant::PlantSettings;
use appj::plant::Inputs;
use appj_msgs::{decode, ControllerStats, JetId, Measurement, Setpoint, Topic};
use std::time::Duration;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn npv_deepc_tracks_a_reference_change_between_two_sessions() {
    let (plant_side, controller_side) = linked_sessions().await;
    let jet = JetId::new("loop").unwrap();
    let controller = npv_controller();
    let period = Duration::from_millis(60);
    let settings = ControllerSettings {
        jet: jet.clone(),
        period,
        max_age: Duration::from_secs(1),
        reference: Reference::Constant(39.0),
        ..ControllerSettings::default()
    };
    // Watch what the controller publishes.
    let setpoints = subscriber_to(&plant_side, &jet, Topic::Setpoint).await;
    let stats = subscriber_to(&plant_side, &jet, Topic::Stats).await;
    let measurements = subscriber_to(&plant_side, &jet, Topic::Measurement).await;
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let ctl = tokio::spawn({
        let s = controller_side.clone();
        async move {
            run_controller(&s, ControllerCore::new(settings, controller), async {
                let _ = stop_rx.await;
            })
            .await
        }
    });
    wait_for_token(&plant_side, &jet, "controller", Duration::from_secs(10)).await;
    let samples = 70;
    let settings = PlantSettings {
        jet: jet.clone(),
        period,
        max_samples: Some(samples),
        ..PlantSettings::default()
    };
    let (plant, _) = spawn_plant(&plant_side, settings);
    let counters = tokio::time::timeout(Duration::from_secs(30), plant)
        .await
        .expect("plant finishes")
        .unwrap()
        .unwrap();
    // The plant stays a period after its last sample for the answer to reach it (run_plant),
    // so the controller has answered every sample by now.
    stop_tx.send(()).unwrap();
    let ctl_counters = ctl.await.unwrap().unwrap();

    let ts: Vec<f64> = measurements
        .drain()
        .map(|s| decode::<Measurement>(&s.payload().to_bytes()).unwrap().ts_c)
        .collect();
    assert_eq!(ts.len() as u64, samples);
    // From 3 W / 3 slm (Ts ≈ 32 °C) to 39 °C: the last 20 samples sit on the reference.
    let tail = &ts[ts.len() - 20..];
    let worst = tail.iter().map(|t| (t - 39.0).abs()).fold(0.0, f64::max);
    assert!(worst < 0.3, "tracking error {worst} °C; Ts = {tail:?}");
    assert!(ts[0] < 33.0);
    for s in setpoints.drain() {
        let sp: Setpoint = decode(&s.payload().to_bytes()).unwrap();
        assert!(
            INPUT_BOUNDS.contains(Inputs {
                power_w: sp.power_w,
                flow_slm: sp.flow_slm
            }),
            "{sp:?}"
        );
    }
    let records: Vec<ControllerStats> = stats
        .drain()
        .map(|s| ControllerStats::from_json(&s.payload().to_bytes()).unwrap())
        .collect();
    assert!(
        records.len() as u64 >= samples - 2,
        "{} stats records",
        records.len()
    );
    assert!(records
        .iter()
        .any(|r| r.status == appj::control::StepStatus::Converged));
    assert!(records
        .iter()
        .take(5)
        .all(|r| r.status == appj::control::StepStatus::Waiting));
    assert_eq!(ctl_counters.fallbacks, 0);
    assert_eq!(counters.setpoints.non_finite, 0);
    assert!(counters.setpoints.accepted >= samples - 2);
    plant_side.close().await.unwrap();
    controller_side.close().await.unwrap();
}
