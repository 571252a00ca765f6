//! `appj dashboard` over Zenoh in one process: the page's event stream carries the loop, and
//! what the page sends (a reference, a recording) is checked before it acts.

use crate::support::http::{get, post, post_json, EventStream};
use crate::support::{
    npv_controller, publisher_to, session, spawn_plant, subscriber_to, tempdir, wait_for_token,
};
use appj::node::controller::{run_controller, ControllerCore, ControllerSettings, Reference};
use appj::node::dashboard::{feed::Jets, run_dashboard};
use appj::node::monitor::CSV_HEADER;
use appj::node::plant::PlantSettings;
use appj_msgs::{decode, ControllerStats, JetId, ReferenceChange, Topic};
use std::net::SocketAddr;
use std::time::Duration;

/// The dashboard of `jets` on `session` in a task, on a free port; the sender stops it.
pub async fn spawn_dashboard(
    session: &zenoh::Session,
    jets: Jets,
    record_dir: std::path::PathBuf,
) -> (
    SocketAddr,
    tokio::task::JoinHandle<anyhow::Result<()>>,
    tokio::sync::oneshot::Sender<()>,
) {
    spawn_dashboard_of(session, jets, appj::jet::JetSpec::paper(), record_dir).await
}

/// [`spawn_dashboard`] for jets with the outputs and limits `spec`.
pub async fn spawn_dashboard_of(
    session: &zenoh::Session,
    jets: Jets,
    spec: appj::jet::JetSpec,
    record_dir: std::path::PathBuf,
) -> (
    SocketAddr,
    tokio::task::JoinHandle<anyhow::Result<()>>,
    tokio::sync::oneshot::Sender<()>,
) {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let s = session.clone();
    let task = tokio::spawn(async move {
        run_dashboard(&s, listener, jets, spec, record_dir, async {
            let _ = stopped.await;
        })
        .await
    });
    (addr, task, stop)
}

/// The controller node with the shipped NPV-DeePC on `session` in a task; the sender stops it.
pub fn spawn_controller(
    session: &zenoh::Session,
    jet: &JetId,
    period: Duration,
) -> (
    tokio::task::JoinHandle<anyhow::Result<appj::node::controller::ControllerCounters>>,
    tokio::sync::oneshot::Sender<()>,
) {
    let settings = ControllerSettings {
        jet: jet.clone(),
        period,
        max_age: Duration::from_secs(1),
        reference: Reference::Constant(38.0),
        ..ControllerSettings::default()
    };
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let s = session.clone();
    let task = tokio::spawn(async move {
        run_controller(&s, ControllerCore::new(settings, npv_controller()), async {
            let _ = stopped.await;
        })
        .await
    });
    (task, stop)
}

/// Waits (10 s at most) for a statistics record on `stats` that carries the reference
/// `ts_ref_c`, failing with `what` otherwise.
pub async fn wait_for_reference_in_stats(
    stats: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    ts_ref_c: f64,
    what: &str,
) {
    let applied = tokio::time::timeout(Duration::from_secs(10), async {
        loop {
            let payload = crate::support::next_payload(stats, Duration::from_secs(5)).await;
            if ControllerStats::from_json(&payload).unwrap().ts_ref_c == ts_ref_c {
                break;
            }
        }
    })
    .await;
    assert!(applied.is_ok(), "{what}");
}

fn json(text: &str) -> serde_json::Value {
    serde_json::from_str(text).unwrap_or_else(|e| panic!("{e}: {text}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dashboard_streams_the_loop_and_checks_what_the_page_sends() {
    let s = session(None, None).await;
    let jet = JetId::new("dash-http").unwrap();
    let dir = tempdir("dashboard-http");
    let (addr, dash, stop_dash) = spawn_dashboard(&s, Jets::One(jet.clone()), dir.clone()).await;
    let (page_status, head, page) = get(addr, "/").await;
    assert_eq!(page_status, 200);
    assert!(head.to_ascii_lowercase().contains("text/html"), "{head}");
    assert!(
        page.contains("<canvas id=\"plot-ts\""),
        "the page has its plots"
    );

    let mut events = EventStream::open(addr, "/events").await;
    let config = events.next(Duration::from_secs(5)).await;
    assert_eq!(config.name, "config");
    let config = json(&config.data);
    assert_eq!(config["jet"], "dash-http");
    assert_eq!(
        (config["ts_max_c"].as_f64(), config["tg_max_c"].as_f64()),
        (Some(42.5), Some(80.0))
    );

    // No controller yet: a reference would reach nobody, and is refused as such.
    let body = r#"{"jet": "dash-http", "ts_ref_c": 39.0}"#;
    let (status, answer) = post_json(addr, "/api/reference", body).await;
    assert_eq!(status, 409, "{answer}");
    assert!(answer.contains("no controller"), "{answer}");

    let period = Duration::from_millis(50);
    let references = subscriber_to(&s, &jet, Topic::Reference).await;
    let (ctl, stop_ctl) = spawn_controller(&s, &jet, period);
    wait_for_token(&s, &jet, "controller", Duration::from_secs(10)).await;
    let plant_settings = PlantSettings {
        jet: jet.clone(),
        period,
        max_samples: Some(400),
        ..PlantSettings::default()
    };
    let (plant, stop_plant) = spawn_plant(&s, plant_settings);

    // The stream carries the nodes' tokens and every kind of message of the loop.
    let m = json(
        &events
            .next_named("measurement", Duration::from_secs(10))
            .await
            .data,
    );
    assert_eq!(m["jet"], "dash-http");
    let t_valid_ms = m["t_valid_ms"].as_f64().unwrap();
    let now_ms = appj::node::unix_now_ns() as f64 * 1e-6;
    assert!(
        (now_ms - t_valid_ms).abs() < 5_000.0,
        "t_valid_ms {t_valid_ms} against now {now_ms}"
    );
    assert!(m["ts_c"].as_f64().unwrap() > 20.0);
    let sp = json(
        &events
            .next_named("setpoint", Duration::from_secs(10))
            .await
            .data,
    );
    assert!(
        sp["power_w"].as_f64().is_some() && sp["flow_slm"].as_f64().is_some(),
        "{sp}"
    );
    let st = json(
        &events
            .next_named("stats", Duration::from_secs(10))
            .await
            .data,
    );
    assert_eq!(st["ts_ref_c"].as_f64(), Some(38.0), "{st}");
    assert!(
        st["status"].is_string() && st["latency_ms"].as_f64().is_some(),
        "{st}"
    );

    // What the page sends is checked before anything is published.
    for (body, expected) in [
        (r#"{"jet": "dash-http", "ts_ref_c": 60.0}"#, "outside"),
        (
            r#"{"jet": "dash-http", "ts_ref_c": "warm"}"#,
            "malformed request",
        ),
        (r#"{"jet": "dash-http"}"#, "malformed request"),
        (r#"{"jet": "other", "ts_ref_c": 39.0}"#, "not shown"),
        (
            r#"{"jet": "dash-http", "ts_ref_c": 39.0, "force": true}"#,
            "unknown field",
        ),
    ] {
        let (status, answer) = post_json(addr, "/api/reference", body).await;
        assert_eq!(status, 400, "{body}: {answer}");
        assert!(answer.contains(expected), "{body}: {answer}");
    }
    // As a form of another site would send it (no CORS preflight): refused.
    let body = r#"{"jet": "dash-http", "ts_ref_c": 39.0}"#;
    let (status, answer) = post(addr, "/api/reference", "text/plain", body).await;
    assert_eq!(status, 400, "{answer}");
    assert!(answer.contains("application/json"), "{answer}");
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert!(
        references.drain().next().is_none(),
        "a refused reference was published"
    );

    // A valid one reaches the controller: its statistics follow it.
    let (status, answer) = post_json(
        addr,
        "/api/reference",
        r#"{"jet": "dash-http", "ts_ref_c": 39.5}"#,
    )
    .await;
    assert_eq!(status, 200, "{answer}");
    let sent = crate::support::next_payload(&references, Duration::from_secs(5)).await;
    assert_eq!(decode::<ReferenceChange>(&sent).unwrap().ts_ref_c, 39.5);
    let stats = subscriber_to(&s, &jet, Topic::Stats).await;
    wait_for_reference_in_stats(&stats, 39.5, "the controller never applied the reference").await;

    // A recording: one at a time, rows of the loop in the monitor's format.
    let start = r#"{"jet": "dash-http", "action": "start"}"#;
    let (status, answer) = post_json(addr, "/api/recording", start).await;
    assert_eq!(status, 200, "{answer}");
    let path = json(&answer)["path"].as_str().unwrap().to_owned();
    let (status, answer) = post_json(addr, "/api/recording", start).await;
    assert_eq!(status, 409, "{answer}");
    tokio::time::sleep(Duration::from_millis(800)).await;
    let (status, answer) = post_json(
        addr,
        "/api/recording",
        r#"{"jet": "dash-http", "action": "stop"}"#,
    )
    .await;
    assert_eq!(status, 200, "{answer}");
    let rows = json(&answer)["rows"].as_u64().unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], CSV_HEADER);
    assert_eq!(lines.len() as u64, rows + 1, "{text}");
    assert!(rows >= 8, "{rows} rows in 0.8 s at 50 ms");
    let summary = appj::node::monitor::summarize(std::path::Path::new(&path)).unwrap();
    assert_eq!(summary.rows as u64, rows);
    let (status, answer) = post_json(
        addr,
        "/api/recording",
        r#"{"jet": "dash-http", "action": "stop"}"#,
    )
    .await;
    assert_eq!(status, 409, "{answer}");

    let _ = stop_plant.send(());
    plant.await.unwrap().unwrap();
    let _ = stop_ctl.send(());
    ctl.await.unwrap().unwrap();
    let _ = stop_dash.send(());
    tokio::time::timeout(Duration::from_secs(10), dash)
        .await
        .expect("the dashboard stops with a page connected")
        .unwrap()
        .unwrap();
    s.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dashboard_shows_a_malformed_payload_and_a_node_that_goes() {
    let s = session(None, None).await;
    let jet = JetId::new("dash-bad").unwrap();
    let (addr, dash, stop_dash) = spawn_dashboard(&s, Jets::All, tempdir("dashboard-bad")).await;
    let mut events = EventStream::open(addr, "/events").await;
    let config = json(
        &events
            .next_named("config", Duration::from_secs(5))
            .await
            .data,
    );
    assert!(config["jet"].is_null(), "every jet: {config}");
    events.next_named("live", Duration::from_secs(5)).await;
    tokio::time::sleep(Duration::from_millis(300)).await;

    let measurements = publisher_to(&s, &jet, Topic::Measurement).await;
    measurements.put(vec![2u8, 0, 7]).await.unwrap();
    let problem = json(
        &events
            .next_named("problem", Duration::from_secs(5))
            .await
            .data,
    );
    assert_eq!(problem["jet"], "dash-bad");
    assert!(
        problem["message"]
            .as_str()
            .unwrap()
            .contains("malformed measurement"),
        "{problem}"
    );

    let (_, token) = crate::support::controller_ticket(&s, &jet).await;
    let alive = json(
        &events
            .next_named("alive", Duration::from_secs(5))
            .await
            .data,
    );
    assert_eq!(
        (
            alive["jet"].as_str(),
            alive["node"].as_str(),
            alive["alive"].as_bool()
        ),
        (Some("dash-bad"), Some("controller"), Some(true))
    );
    token.undeclare().await.unwrap();
    let gone = json(
        &events
            .next_named("alive", Duration::from_secs(5))
            .await
            .data,
    );
    assert_eq!(gone["alive"].as_bool(), Some(false), "{gone}");

    let _ = stop_dash.send(());
    dash.await.unwrap().unwrap();
    s.close().await.unwrap();
}

/// A dashboard given a Ts-only jet with the lab's limits: its `config` event names the outputs,
/// draws no Tg bound (`null`) and the jet's power range (1.5–5 W), not Table I's; a Ts-only
/// plant node's measurements reach the page with `tg_c: null`, never a number.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dashboard_of_a_ts_only_jet_draws_its_bounds_and_no_tg() {
    let s = session(None, None).await;
    let jet = JetId::new("dash-ts").unwrap();
    let file = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("configs/plants/calibrated/mesbah-2020.toml");
    let spec = appj::jet::JetSpec::load(&file).unwrap();
    let (addr, dash, stop_dash) = spawn_dashboard_of(
        &s,
        Jets::One(jet.clone()),
        spec.clone(),
        tempdir("dashboard-ts"),
    )
    .await;
    let mut events = EventStream::open(addr, "/events").await;
    let config = json(
        &events
            .next_named("config", Duration::from_secs(5))
            .await
            .data,
    );
    assert_eq!(config["outputs"], serde_json::json!(["ts_c"]), "{config}");
    assert!(config["tg_max_c"].is_null(), "{config}");
    let limits = &spec.limits;
    assert_eq!(
        config["ts_max_c"].as_f64(),
        Some(limits.outputs.ts_c.max),
        "{config}"
    );
    assert_eq!(config["power_w"], serde_json::json!([1.5, 5.0]), "{config}");
    assert_eq!(
        config["flow_slm"],
        serde_json::json!([limits.inputs.flow_slm.min, limits.inputs.flow_slm.max]),
        "{config}"
    );
    events.next_named("live", Duration::from_secs(5)).await;
    let (plant, stop_plant) = spawn_plant(
        &s,
        PlantSettings {
            jet: jet.clone(),
            model: appj::plant::PlantModel::load(&file).unwrap(),
            jet_spec: spec,
            period: Duration::from_millis(50),
            ..PlantSettings::default()
        },
    );
    for _ in 0..3 {
        let m = json(
            &events
                .next_named("measurement", Duration::from_secs(10))
                .await
                .data,
        );
        assert_eq!(m["jet"], "dash-ts", "{m}");
        assert!(m["ts_c"].as_f64().is_some(), "{m}");
        assert!(m.get("tg_c").is_some_and(serde_json::Value::is_null), "{m}");
    }
    let _ = stop_plant.send(());
    plant.await.unwrap().unwrap();
    let _ = stop_dash.send(());
    dash.await.unwrap().unwrap();
    s.close().await.unwrap();
}
