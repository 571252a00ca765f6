//! The plant node's run loop over real Zenoh sessions in this process.

use crate::support::{
    controller_ticket, linked_sessions, next_payload, publisher_to, session, spawn_plant,
    subscriber_to,
};
use appj::node::plant::PlantSettings;
use appj_msgs::{alive_key, decode, encode, JetId, Measurement, Setpoint, Topic};
use std::time::Duration;

fn fast_settings(jet: &str) -> PlantSettings {
    PlantSettings {
        jet: JetId::new(jet).unwrap(),
        period: Duration::from_millis(20),
        watchdog: Duration::from_secs(30),
        ..PlantSettings::default()
    }
}

/// A publisher in the same process sends setpoints over Zenoh and the measurements respond.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn measurements_respond_to_setpoints_over_zenoh() {
    let s = session(None, None).await;
    let jet = JetId::new("respond").unwrap();
    let measurements = subscriber_to(&s, &jet, Topic::Measurement).await;
    let setpoints = publisher_to(&s, &jet, Topic::Setpoint).await;
    let (controller, _ticket) = controller_ticket(&s, &jet).await;
    let (node, stop_tx) = spawn_plant(&s, fast_settings("respond"));
    let first: Measurement =
        decode(&next_payload(&measurements, Duration::from_secs(5)).await).unwrap();
    assert_eq!(first.jet, "respond");
    // Full power: Ts must climb. A malformed payload and a NaN setpoint on the way change nothing.
    setpoints.put(b"\x01\x02\x03".to_vec()).await.unwrap();
    let nan = Setpoint {
        seq: 0,
        run_id: first.run_id,
        answers_seq: first.seq,
        controller,
        power_w: f64::NAN,
        flow_slm: 3.0,
    };
    setpoints.put(encode(&nan)).await.unwrap();
    let high = Setpoint {
        seq: 1,
        run_id: first.run_id,
        answers_seq: first.seq,
        controller,
        power_w: 8.0,
        flow_slm: 3.0,
    };
    setpoints.put(encode(&high)).await.unwrap();
    let mut last = first.clone();
    for _ in 0..25 {
        last = decode(&next_payload(&measurements, Duration::from_secs(5)).await).unwrap();
    }
    assert!(
        last.ts_c > first.ts_c + 3.0,
        "Ts {} → {} after a power step",
        first.ts_c,
        last.ts_c
    );
    assert!(last.seq > first.seq + 20, "sequence numbers must increase");
    // Back to low power: Ts falls again.
    let low = Setpoint {
        seq: 2,
        run_id: last.run_id,
        answers_seq: last.seq,
        controller,
        power_w: 1.5,
        flow_slm: 3.0,
    };
    setpoints.put(encode(&low)).await.unwrap();
    let peak = last.ts_c;
    for _ in 0..25 {
        last = decode(&next_payload(&measurements, Duration::from_secs(5)).await).unwrap();
    }
    assert!(
        last.ts_c < peak - 3.0,
        "Ts {peak} → {} after a power drop",
        last.ts_c
    );
    stop_tx.send(()).unwrap();
    let counters = node.await.unwrap().unwrap();
    assert_eq!(counters.setpoints.accepted, 2);
    assert_eq!(counters.setpoints.malformed, 1);
    assert_eq!(counters.setpoints.non_finite, 1);
    s.close().await.unwrap();
}

/// Two sessions over loopback TCP: measurements and the liveliness token cross the link, and the
/// node stops by itself after its sample limit.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plant_publishes_across_sessions_and_declares_liveliness() {
    let (plant_side, client) = linked_sessions().await;
    let jet = JetId::new("linked").unwrap();
    let measurements = subscriber_to(&client, &jet, Topic::Measurement).await;
    let settings = PlantSettings {
        max_samples: Some(40),
        ..fast_settings("linked")
    };
    let (node, _) = spawn_plant(&plant_side, settings);
    let m: Measurement =
        decode(&next_payload(&measurements, Duration::from_secs(5)).await).unwrap();
    assert_eq!(m.distance_mm, 4.0);
    let alive = client
        .liveliness()
        .get(alive_key(&jet, "plant"))
        .timeout(Duration::from_secs(2))
        .await
        .unwrap();
    let token = tokio::time::timeout(Duration::from_secs(3), alive.recv_async())
        .await
        .expect("liveliness reply")
        .expect("reply channel");
    assert_eq!(
        token.result().unwrap().key_expr().as_str(),
        "appj/linked/alive/plant"
    );
    let counters = tokio::time::timeout(Duration::from_secs(10), node)
        .await
        .expect("the plant stops after its sample limit")
        .unwrap()
        .unwrap();
    assert_eq!(counters.measurements, 40);
    // With no controller the watchdog (30 s) never trips in this short run.
    assert_eq!(counters.setpoints.watchdog_trips, 0);
    plant_side.close().await.unwrap();
    client.close().await.unwrap();
}

/// Two jets on one Zenoh network: a setpoint for one does not move the other.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn jets_with_different_ids_do_not_interfere() {
    let s = session(None, None).await;
    let (a, b) = (JetId::new("jet-a").unwrap(), JetId::new("jet-b").unwrap());
    let sub_a = subscriber_to(&s, &a, Topic::Measurement).await;
    let sub_b = subscriber_to(&s, &b, Topic::Measurement).await;
    let setpoints_a = publisher_to(&s, &a, Topic::Setpoint).await;
    let (controller, _ticket) = controller_ticket(&s, &a).await;
    let plants: Vec<_> = ["jet-a", "jet-b"]
        .into_iter()
        .map(|jet| {
            let settings = PlantSettings {
                max_samples: Some(30),
                ..fast_settings(jet)
            };
            spawn_plant(&s, settings).0
        })
        .collect();
    let first_a: Measurement = decode(&next_payload(&sub_a, Duration::from_secs(5)).await).unwrap();
    let first_b: Measurement = decode(&next_payload(&sub_b, Duration::from_secs(5)).await).unwrap();
    let high = Setpoint {
        seq: 0,
        run_id: first_a.run_id,
        answers_seq: first_a.seq,
        controller,
        power_w: 8.0,
        flow_slm: 3.0,
    };
    setpoints_a.put(encode(&high)).await.unwrap();
    for p in plants {
        tokio::time::timeout(Duration::from_secs(10), p)
            .await
            .unwrap()
            .unwrap()
            .unwrap();
    }
    let last = |sub: &zenoh::pubsub::Subscriber<
        zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>,
    >|
     -> Measurement {
        let all: Vec<Measurement> = sub
            .drain()
            .map(|x| decode(&x.payload().to_bytes()).unwrap())
            .collect();
        all.last().unwrap().clone()
    };
    let (last_a, last_b) = (last(&sub_a), last(&sub_b));
    assert_eq!(
        (last_a.jet.as_str(), last_b.jet.as_str()),
        ("jet-a", "jet-b")
    );
    assert!(last_a.ts_c > first_a.ts_c + 3.0, "jet a did not respond");
    assert!(
        (last_b.ts_c - first_b.ts_c).abs() < 1e-9,
        "jet b moved: {} → {}",
        first_b.ts_c,
        last_b.ts_c
    );
    s.close().await.unwrap();
}

/// `--wait-for-controller`: the plant publishes nothing until the jet's controller token is
/// declared, then starts at sequence number 0. `--wait-for-subscriber`: likewise for a
/// subscriber to the measurements. A wait that runs out starts the plant anyway.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_plant_waits_for_its_controller_or_subscriber_before_the_first_sample() {
    let (plant_side, client) = linked_sessions().await;
    let jet = JetId::new("waiting").unwrap();
    let measurements = subscriber_to(&client, &jet, Topic::Measurement).await;
    let settings = PlantSettings {
        wait_for_controller: Some(Duration::from_secs(20)),
        max_samples: Some(5),
        ..fast_settings("waiting")
    };
    let (node, _) = spawn_plant(&plant_side, settings);
    // A subscriber is there, but no controller: nothing comes.
    let early = tokio::time::timeout(Duration::from_millis(600), measurements.recv_async()).await;
    assert!(early.is_err(), "the plant did not wait for the controller");
    let (_, token) = controller_ticket(&client, &jet).await;
    let first: Measurement =
        decode(&next_payload(&measurements, Duration::from_secs(5)).await).unwrap();
    assert_eq!(first.seq, 0);
    tokio::time::timeout(Duration::from_secs(10), node)
        .await
        .unwrap()
        .unwrap()
        .unwrap();
    token.undeclare().await.unwrap();

    // Waiting for a subscriber: the plant starts when one declares itself.
    let other = JetId::new("watched-first").unwrap();
    let settings = PlantSettings {
        wait_for_subscriber: Some(Duration::from_secs(20)),
        max_samples: Some(3),
        ..fast_settings("watched-first")
    };
    let (node, _) = spawn_plant(&plant_side, settings);
    tokio::time::sleep(Duration::from_millis(300)).await;
    let late = subscriber_to(&client, &other, Topic::Measurement).await;
    let first: Measurement = decode(&next_payload(&late, Duration::from_secs(5)).await).unwrap();
    assert_eq!(first.seq, 0, "the plant did not wait for the subscriber");
    tokio::time::timeout(Duration::from_secs(10), node)
        .await
        .unwrap()
        .unwrap()
        .unwrap();

    // A wait that runs out: the plant starts anyway.
    let settings = PlantSettings {
        wait_for_controller: Some(Duration::from_millis(200)),
        max_samples: Some(3),
        ..fast_settings("nobody-comes")
    };
    let (node, _) = spawn_plant(&plant_side, settings);
    let counters = tokio::time::timeout(Duration::from_secs(10), node)
        .await
        .expect("the plant starts without its controller")
        .unwrap()
        .unwrap();
    assert_eq!(counters.measurements, 3);
    plant_side.close().await.unwrap();
    client.close().await.unwrap();
}
