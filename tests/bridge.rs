//! `plant-node bridge` with a small script playing the jet (launch-scripts/examples/toy-plant.sh):
//! its lines become measurements, setpoints reach it through the same gate as the plant node's.

use crate::support::{next_payload, publisher_to, session, subscriber_to};
use appj::node::bridge::{run_bridge, BridgeSettings};
use appj_msgs::{alive_key, decode, encode, JetId, Measurement, Setpoint, Topic};
use std::time::Duration;

fn toy_plant(samples: u32) -> Vec<String> {
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/launch-scripts/examples/toy-plant.sh"
    );
    vec!["sh".into(), script.into(), samples.to_string()]
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_script_plays_the_plant_through_the_bridge() {
    let s = session(None, None).await;
    let jet = JetId::new("lab").unwrap();
    let measurements = subscriber_to(&s, &jet, Topic::Measurement).await;
    let setpoints = publisher_to(&s, &jet, Topic::Setpoint).await;
    let settings = BridgeSettings {
        jet: jet.clone(),
        command: toy_plant(12),
        watchdog: Duration::from_secs(30),
        ..BridgeSettings::default()
    };
    let bridge = tokio::spawn({
        let s = s.clone();
        async move { run_bridge(&s, settings, std::future::pending()).await }
    });
    let mut seen = Vec::new();
    let mut answer = 0u64;
    // Lock-step with the script: one answer per measurement. 5 W first; at seq 6 a NaN
    // setpoint (refused: the script must not see it) and then 20 W (clamped to 8 W).
    for _ in 0..11 {
        let m: Measurement =
            decode(&next_payload(&measurements, Duration::from_secs(10)).await).unwrap();
        if seen.is_empty() {
            let alive = s.liveliness().get(alive_key(&jet, "plant")).await.unwrap();
            assert!(
                alive.recv_async().await.is_ok(),
                "bridge declares no liveliness"
            );
        }
        let mut send = |p: f64| {
            answer += 1;
            Setpoint {
                seq: answer,
                run_id: m.run_id,
                answers_seq: m.seq,
                power_w: p,
                flow_slm: 2.0,
            }
        };
        if m.seq == 6 {
            setpoints.put(encode(&send(f64::NAN))).await.unwrap();
        }
        let p = if m.seq < 6 { 5.0 } else { 20.0 };
        setpoints.put(encode(&send(p))).await.unwrap();
        seen.push(m);
    }
    let counters = tokio::time::timeout(Duration::from_secs(10), bridge)
        .await
        .expect("the bridge stops when the script ends")
        .unwrap()
        .unwrap();
    let seqs: Vec<u64> = seen.iter().map(|m| m.seq).collect();
    assert_eq!(
        seqs,
        [0, 1, 2, 4, 5, 6, 7, 8, 9, 10, 11],
        "line 3 is not a measurement"
    );
    assert!(seen.iter().all(|m| m.jet == "lab" && m.t_valid_ns > 0));
    // Ts → 25 + 2 P: toward 35 °C at 5 W, then toward 41 °C at the clamped 8 W.
    assert!((seen[5].ts_c - 35.0).abs() < 0.5, "{:?}", seen[5]);
    assert!(
        seen[10].ts_c > 40.0 && seen[10].ts_c < 41.0,
        "{:?}",
        seen[10]
    );
    assert_eq!(counters.measurements, 11);
    assert_eq!(counters.bad_lines, 1);
    assert_eq!(counters.setpoints.non_finite, 1);
    assert_eq!(counters.setpoints.clamped, 6);
    assert_eq!(counters.setpoints.accepted, 11);
    s.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_failing_or_missing_program_is_a_clear_error() {
    let s = session(None, None).await;
    let run = |command: Vec<String>| {
        let s = s.clone();
        async move {
            let settings = BridgeSettings {
                jet: JetId::new("broken").unwrap(),
                command,
                ..BridgeSettings::default()
            };
            run_bridge(&s, settings, std::future::pending())
                .await
                .unwrap_err()
        }
    };
    let failed = run(vec!["sh".into(), "-c".into(), "exit 3".into()]).await;
    assert!(format!("{failed:#}").contains("exited with"), "{failed:#}");
    let missing = run(vec!["/nonexistent/lab-program".into()]).await;
    assert!(
        format!("{missing:#}").contains("starting the lab program"),
        "{missing:#}"
    );
    let empty = run(vec![]).await;
    assert!(
        format!("{empty:#}").contains("needs a command"),
        "{empty:#}"
    );
    s.close().await.unwrap();
}
