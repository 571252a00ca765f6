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
    let (controller, _ticket) = crate::support::controller_ticket(&s, &jet).await;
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
                controller,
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

/// No controller answers: after the watchdog time the bridge writes the safe input to the
/// program (`"source":"watchdog"`), and when the bridge stops it writes the safe input once
/// more (`"source":"shutdown"`) before it closes the program's stdin. Both carry the latest
/// measurement's number as an integer.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_bridge_writes_the_watchdog_and_shutdown_lines() {
    let s = session(None, None).await;
    let jet = JetId::new("unattended").unwrap();
    let dir = std::env::temp_dir().join(format!("appj-bridge-lines-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let received = dir.join("stdin.jsonl");
    // The program copies its stdin to a file (fd 3: a background job's own stdin is /dev/null)
    // and prints a measurement every 20 ms.
    let script = r#"exec 3<&0; cat <&3 > "$1" & i=0; while [ $i -lt 500 ]; do echo '{"ts_c": 35, "tg_c": 50, "distance_mm": 4}'; i=$((i+1)); sleep 0.02; done"#;
    let settings = BridgeSettings {
        jet: jet.clone(),
        command: vec![
            "sh".into(),
            "-c".into(),
            script.into(),
            "sh".into(),
            received.display().to_string(),
        ],
        watchdog: Duration::from_millis(300),
        exit_grace: Duration::from_millis(500),
        ..BridgeSettings::default()
    };
    let measurements = subscriber_to(&s, &jet, Topic::Measurement).await;
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let bridge = tokio::spawn({
        let s = s.clone();
        async move {
            run_bridge(&s, settings, async {
                let _ = stopped.await;
            })
            .await
        }
    });
    // Let it run well past the watchdog time, then stop it.
    for _ in 0..40 {
        next_payload(&measurements, Duration::from_secs(10)).await;
    }
    stop.send(()).unwrap();
    // The program never exits by itself: it is killed after the grace time, or ends on a
    // broken pipe once the bridge stops reading; either is the bridge's normal stop here.
    let _ = tokio::time::timeout(Duration::from_secs(10), bridge)
        .await
        .expect("the bridge stops")
        .unwrap();
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(&received)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    std::fs::remove_dir_all(&dir).unwrap();
    let sources: Vec<&str> = lines
        .iter()
        .map(|l| l["source"].as_str().unwrap())
        .collect();
    assert_eq!(sources, ["watchdog", "shutdown"], "{lines:?}");
    for l in &lines {
        assert_eq!(l["power_w"], 1.5, "{l}");
        assert!(l["answers_seq"].is_u64(), "{l}");
    }
    s.close().await.unwrap();
}

/// The lines of a Ts-only jet's program and of a Ts+Tg jet's, through the bridge: for the
/// Ts-only jet (`--jet-file` of a calibrated variant) every measurement goes out without Tg, a
/// `tg_c` the program sends is ignored (counted), and a bad line keeps its number; for the
/// paper's jet a line without `tg_c` is a bad line, not published.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_bridge_publishes_what_its_jet_measures() {
    let s = session(None, None).await;
    let script = r#"sleep 0.3
echo '{"ts_c": 35, "distance_mm": 4}'
echo '{"ts_c": 35.5, "tg_c": 50, "distance_mm": 4}'
echo '{"ts_c": 36, "tg_c": 51, "distance_mm": 4}'
echo 'not json'
echo '{"ts_c": 36.5, "distance_mm": 4}'
sleep 0.3"#;
    let file = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("configs/plants/calibrated/mesbah-2020.toml");
    let run = |jet: &'static str, jet_spec: appj::jet::JetSpec| {
        let s = s.clone();
        async move {
            let jet = JetId::new(jet).unwrap();
            let measurements = subscriber_to(&s, &jet, Topic::Measurement).await;
            let settings = BridgeSettings {
                jet: jet.clone(),
                jet_spec,
                command: vec!["sh".into(), "-c".into(), script.into()],
                ..BridgeSettings::default()
            };
            let counters = run_bridge(&s, settings, std::future::pending())
                .await
                .unwrap();
            let seen: Vec<Measurement> = measurements
                .drain()
                .map(|m| decode(&m.payload().to_bytes()).unwrap())
                .collect();
            (counters, seen)
        }
    };
    let (counters, seen) = run("bridge-ts", appj::jet::JetSpec::load(&file).unwrap()).await;
    let seqs: Vec<u64> = seen.iter().map(|m| m.seq).collect();
    assert_eq!(seqs, vec![0, 1, 2, 4], "{seen:?}");
    assert!(seen.iter().all(|m| m.tg_c.is_none()), "{seen:?}");
    assert_eq!(seen[1].ts_c, 35.5);
    assert_eq!(
        (
            counters.measurements,
            counters.bad_lines,
            counters.ignored_tg
        ),
        (4, 1, 2),
        "{counters:?}"
    );
    let (counters, seen) = run("bridge-tg", appj::jet::JetSpec::paper()).await;
    let got: Vec<(u64, Option<f64>)> = seen.iter().map(|m| (m.seq, m.tg_c)).collect();
    assert_eq!(got, vec![(1, Some(50.0)), (2, Some(51.0))], "{seen:?}");
    assert_eq!(
        (
            counters.measurements,
            counters.bad_lines,
            counters.ignored_tg
        ),
        (2, 3, 0),
        "{counters:?}"
    );
    s.close().await.unwrap();
}
