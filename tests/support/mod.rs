//! Helpers shared by the integration tests: loopback Zenoh sessions, typed publishers and
//! subscribers, the plant node in a task, the shipped NPV-DeePC, and (in `process`) node
//! binaries run as daemons.

pub mod http;
pub mod process;
pub mod tools;
pub mod webdriver;

pub use process::{endpoint, free_port};

use appj::node::net::loopback_config;
use std::time::Duration;

/// A session that listens on `listen` (if any) and connects to `connect` (if any), loopback only.
pub async fn session(listen: Option<&str>, connect: Option<&str>) -> zenoh::Session {
    let as_vec = |e: Option<&str>| e.map(|s| vec![s.to_owned()]).unwrap_or_default();
    let mut config = loopback_config(&as_vec(listen), &as_vec(connect)).unwrap();
    if listen.is_none() {
        config.insert_json5("listen/endpoints", "[]").unwrap();
    }
    zenoh::open(config)
        .await
        .expect("open a loopback Zenoh session")
}

/// Two sessions linked over loopback TCP on a free port: (listener, connector).
pub async fn linked_sessions() -> (zenoh::Session, zenoh::Session) {
    let ep = endpoint(free_port());
    let a = session(Some(&ep), None).await;
    let b = session(None, Some(&ep)).await;
    // Let the link come up before anyone declares.
    tokio::time::sleep(Duration::from_millis(300)).await;
    (a, b)
}

/// The plant node on `session` in a task, with the sender that stops it. A dropped sender
/// stops nothing: the plant then runs to its sample limit (or until the task is aborted).
pub fn spawn_plant(
    session: &zenoh::Session,
    settings: appj::node::plant::PlantSettings,
) -> (
    tokio::task::JoinHandle<anyhow::Result<appj::node::plant::PlantCounters>>,
    tokio::sync::oneshot::Sender<()>,
) {
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let s = session.clone();
    let task = tokio::spawn(async move {
        let shutdown = async {
            if stopped.await.is_err() {
                std::future::pending::<()>().await;
            }
        };
        appj::node::plant::run_plant(&s, settings, shutdown).await
    });
    (task, stop)
}

/// The controller node of `core` on `session` in a task; send on the returned channel to stop
/// it.
pub fn start_controller(
    session: &zenoh::Session,
    core: appj::node::controller::ControllerCore,
) -> (
    tokio::sync::oneshot::Sender<()>,
    tokio::task::JoinHandle<anyhow::Result<appj::node::controller::ControllerCounters>>,
) {
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let s = session.clone();
    let task = tokio::spawn(async move {
        appj::node::controller::run_controller(&s, core, async {
            let _ = rx.await;
        })
        .await
    });
    (tx, task)
}

/// Waits for the next payload on `sub`, failing the test after `timeout`.
pub async fn next_payload(
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    timeout: Duration,
) -> Vec<u8> {
    let sample = tokio::time::timeout(timeout, sub.recv_async())
        .await
        .expect("no message within the timeout")
        .expect("subscriber closed");
    sample.payload().to_bytes().into_owned()
}

/// NPV-DeePC on the shipped HyperDNN with the built-in configuration, for the tracking objective.
pub fn npv_controller() -> Box<dyn appj::control::Controller> {
    use appj::control::factory::{build, ControllerKind, ControllerSources};
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    build(
        ControllerKind::Npv,
        appj::control::ObjectiveKind::Tracking,
        &appj::control::ControlConfig::default(),
        &ControllerSources::shipped(root),
        None,
    )
    .expect("the shipped NPV-DeePC builds")
}

/// A subscriber on `session` to `topic` of `jet`.
pub async fn subscriber_to(
    session: &zenoh::Session,
    jet: &appj_msgs::JetId,
    topic: appj_msgs::Topic,
) -> zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>> {
    session
        .declare_subscriber(appj_msgs::topic_key(jet, topic))
        .await
        .expect("declare a subscriber")
}

/// A publisher on `session` to `topic` of `jet`.
pub async fn publisher_to(
    session: &zenoh::Session,
    jet: &appj_msgs::JetId,
    topic: appj_msgs::Topic,
) -> zenoh::pubsub::Publisher<'static> {
    session
        .declare_publisher(appj_msgs::topic_key(jet, topic))
        .await
        .expect("declare a publisher")
}

/// Waits until the liveliness token `appj/{jet}/alive/{node}` (or, for a controller, one of its
/// tickets `appj/{jet}/alive/controller/…`) is seen by `session`: a node declares its token
/// after its subscribers, so they are in place too. Fails the test after `timeout`.
pub async fn wait_for_token(
    session: &zenoh::Session,
    jet: &appj_msgs::JetId,
    node: &str,
    timeout: Duration,
) {
    let tokens = session
        .liveliness()
        .declare_subscriber(format!("{}/**", appj_msgs::alive_key(jet, node)))
        .history(true)
        .await
        .expect("declare a liveliness subscriber");
    tokio::time::timeout(timeout, tokens.recv_async())
        .await
        .unwrap_or_else(|_| panic!("no {node} token for {jet} within {timeout:?}"))
        .expect("liveliness subscriber closed");
    tokens.undeclare().await.expect("undeclare");
}

/// Declares a fresh controller ticket for `jet` on `session`, as a controller node does before
/// it publishes setpoints (the plant applies only the active controller's). Returns the id to
/// put in the setpoints and the token that keeps the ticket alive.
pub async fn controller_ticket(
    session: &zenoh::Session,
    jet: &appj_msgs::JetId,
) -> (appj_msgs::ControllerId, zenoh::liveliness::LivelinessToken) {
    let ticket = appj::node::election::new_ticket();
    let token = appj::node::election::declare_ticket(session, jet, ticket)
        .await
        .expect("declare a controller ticket");
    (ticket.id, token)
}

/// A fresh directory under the test target's temporary directory.
pub fn tempdir(name: &str) -> std::path::PathBuf {
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[cfg(feature = "train")]
/// A small HyperDNN (C1, 300 epochs, from scratch) of the outputs of `ts` saved in `dir`: what
/// the end-to-end tests train on a recording of a jet that measures Ts only (the shipped
/// models read past Tg and cannot be refitted to it). At 60 epochs the model of a 500-sample
/// recording of the calibrated 2020 jet was so far from trained that one run in five held
/// 46 °C in a limit cycle of ±0.6 °C (mean error 0.31–0.72 °C); at 300, five runs in five
/// held it within 0.015 °C, for 4 s more.
pub fn train_ts_only(ts: &appj::data::TimeSeries, dir: &std::path::Path) -> std::path::PathBuf {
    use appj::pipeline::{train_model, TrainRequest};
    let request = TrainRequest {
        arch: appj::nn::Preset::C1.architecture(appj::data::Horizons::default(), true),
        settings: appj::train::TrainSettings {
            epochs: 300,
            ..appj::train::TrainSettings::default()
        },
        split: appj::data::Split::default(),
        init_from: None,
    };
    let stop = std::sync::atomic::AtomicBool::new(false);
    let (trained, _) = train_model(ts, &request, &stop, &mut |_| {}).unwrap();
    trained.save(dir).unwrap();
    dir.to_path_buf()
}
