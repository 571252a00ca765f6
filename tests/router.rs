//! The fleet's router (`appj router`'s engine, from `configs/zenoh/router.json5`) with the plant
//! node, the controller node and a monitor as its clients (`configs/zenoh/client.json5`).
//! The router stops: the plant falls to its safe input; it comes back on the same endpoint: the
//! clients reconnect by themselves within 0.5 s and the loop is back in charge within T_ini + 2
//! samples.

use crate::support::{endpoint, free_port, npv_controller, spawn_plant, start_controller};
use appj::node::controller::{ControllerCore, ControllerSettings, Reference};
use appj::node::net::{NetArgs, Role};
use appj::node::plant::PlantSettings;
use appj_msgs::{decode, topic_key, ControllerStats, JetId, Measurement, StepStatus, Topic};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use tokio::sync::oneshot;

const PERIOD: Duration = Duration::from_millis(100);
const T_INI: u64 = 5;

fn config_file(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("configs/zenoh")
        .join(name)
}

/// The shipped router configuration, listening on `ep`, run until the returned sender fires.
fn start_router(
    ep: &str,
) -> (
    oneshot::Sender<()>,
    tokio::task::JoinHandle<anyhow::Result<()>>,
) {
    let mut config = zenoh::Config::from_file(config_file("router.json5")).unwrap();
    config
        .insert_json5("listen/endpoints", &format!("[\"{ep}\"]"))
        .unwrap();
    let (tx, rx) = oneshot::channel::<()>();
    let task = tokio::spawn(appj::node::router::run_router(config, async {
        let _ = rx.await;
    }));
    (tx, task)
}

/// A client of the router at `ep`, with the shipped client configuration.
async fn client(ep: &str) -> zenoh::Session {
    let net = NetArgs {
        zenoh_config: Some(config_file("client.json5")),
        connect: vec![ep.to_owned()],
        ..NetArgs::default()
    };
    net.open(Role::Connector).await.unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_loop_resumes_by_itself_when_the_router_comes_back() {
    let ep = endpoint(free_port());
    let (stop_router, router) = start_router(&ep);
    tokio::time::sleep(Duration::from_millis(300)).await;
    let (plant_side, controller_side, monitor_side) =
        (client(&ep).await, client(&ep).await, client(&ep).await);
    let jet = JetId::new("routed").unwrap();
    let measurements = monitor_side
        .declare_subscriber(topic_key(&jet, Topic::Measurement))
        .await
        .unwrap();
    let stats = monitor_side
        .declare_subscriber(topic_key(&jet, Topic::Stats))
        .await
        .unwrap();
    let settings = ControllerSettings {
        jet: jet.clone(),
        period: PERIOD,
        max_age: Duration::from_secs(1),
        reference: Reference::Constant(38.0),
        ..ControllerSettings::default()
    };
    let (stop_controller, controller) = start_controller(
        &controller_side,
        ControllerCore::new(settings, npv_controller()),
    );
    crate::support::wait_for_token(&monitor_side, &jet, "controller", Duration::from_secs(10))
        .await;
    let (plant, stop_plant) = spawn_plant(
        &plant_side,
        PlantSettings {
            jet: jet.clone(),
            period: PERIOD,
            watchdog: Duration::from_millis(500),
            ..PlantSettings::default()
        },
    );
    let converged =
        |s: &ControllerStats| matches!(s.status, StepStatus::Converged | StepStatus::MaxIterations);
    // Through the router, the loop runs.
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut solved_before = 0;
    while solved_before < 10 {
        assert!(
            Instant::now() < deadline,
            "the loop never ran through the router"
        );
        let s = tokio::time::timeout(Duration::from_secs(5), stats.recv_async())
            .await
            .expect("statistics through the router")
            .unwrap();
        let s = ControllerStats::from_json(&s.payload().to_bytes()).unwrap();
        solved_before += usize::from(converged(&s));
    }
    // The router goes for 1.5 s, three watchdog times.
    stop_router.send(()).unwrap();
    router.await.unwrap().unwrap();
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let _ = measurements.drain().count();
    let _ = stats.drain().count();
    let (stop_router, router) = start_router(&ep);
    let back = Instant::now();
    // The first measurement after the return, and the first solved step after it.
    let first = tokio::time::timeout(Duration::from_secs(20), measurements.recv_async())
        .await
        .expect("the plant's measurements come back through the router")
        .unwrap();
    let first: Measurement = decode(&first.payload().to_bytes()).unwrap();
    let reconnected = back.elapsed();
    let solved = loop {
        let s = tokio::time::timeout(Duration::from_secs(20), stats.recv_async())
            .await
            .expect("the controller's statistics come back")
            .unwrap();
        let s = ControllerStats::from_json(&s.payload().to_bytes()).unwrap();
        if s.seq >= first.seq && converged(&s) {
            break s;
        }
    };
    println!(
        "router back: first measurement after {reconnected:?} (seq {}), solved again at seq {} ({} samples)",
        first.seq,
        solved.seq,
        solved.seq - first.seq
    );
    // The clients retry every 0.1 s (`client.json5`); with a back-off to 1 s they came back
    // up to a second after the router.
    assert!(
        reconnected <= Duration::from_millis(500),
        "the plant's measurements came back {reconnected:?} after the router"
    );
    assert!(
        solved.seq - first.seq <= T_INI + 2,
        "back in charge {} samples after the router's return",
        solved.seq - first.seq
    );
    stop_plant.send(()).unwrap();
    let plant = plant.await.unwrap().unwrap();
    stop_controller.send(()).unwrap();
    let controller = controller.await.unwrap().unwrap();
    assert!(
        plant.setpoints.watchdog_trips >= 1,
        "the plant did not fall to its safe input without the router: {plant:?}"
    );
    assert_eq!(controller.fallbacks, 0, "{controller:?}");
    stop_router.send(()).unwrap();
    router.await.unwrap().unwrap();
    for s in [plant_side, controller_side, monitor_side] {
        s.close().await.unwrap();
    }
}
