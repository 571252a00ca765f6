//! The shipped secured configuration (the plant node a router with
//! configs/zenoh/secure-router.json5, everyone else its clients with secure-client.json5 and the
//! credentials of configs/zenoh/users.txt): only the controller may drive the setpoint and
//! statistics keys, only the operator the reference key, and only the plant the measurement
//! key; other authenticated users may watch, and a peer without credentials or with a wrong
//! password cannot connect at all. The same on the fleet's secured router
//! (configs/zenoh/fleet-router.json5), where the plant is a client authenticated as `plant`.
//!
//! No fixed waits: a publication is known to have passed (or been refused at) the router once
//! a liveliness query from the same session has been answered, since both travel the same
//! link in order; and a subscriber is known to be in place once a probe reaches it.

use crate::support::{endpoint, free_port, subscriber_to};
use appj::node::net::{NetArgs, Role};
use appj_msgs::{topic_key, JetId, Topic};
use std::path::PathBuf;
use std::time::Duration;

fn config_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("configs/zenoh")
}

/// The plant's side: the router that enforces the rules.
fn router_args(ep: &str) -> NetArgs {
    NetArgs {
        zenoh_config: Some(config_dir().join("secure-router.json5")),
        listen: vec![ep.to_owned()],
        ..NetArgs::default()
    }
}

/// A client authenticated as `user`.
fn client_args(user: &str, ep: &str) -> NetArgs {
    NetArgs {
        zenoh_config: Some(config_dir().join("secure-client.json5")),
        connect: vec![ep.to_owned()],
        zenoh_user: Some(user.to_owned()),
        zenoh_password_file: Some(config_dir().join("users.txt")),
        ..NetArgs::default()
    }
}

async fn open(args: NetArgs, role: Role) -> zenoh::Session {
    zenoh::open(args.to_config(role).unwrap()).await.unwrap()
}

type Sub = zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// Waits until everything `session` has sent so far has been through the router: a liveliness
/// query goes out on the same link after it and its answer comes back through the router.
async fn flushed(session: &zenoh::Session) {
    let replies = session
        .liveliness()
        .get("appj/**")
        .timeout(Duration::from_secs(5))
        .await
        .unwrap();
    while replies.recv_async().await.is_ok() {}
}

/// Publishes a probe from `from` on `topic` until `sub` sees one: the route is in place.
async fn route_ready(from: &zenoh::Session, jet: &JetId, topic: Topic, sub: &Sub) {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(20);
    loop {
        from.put(topic_key(jet, topic), b"probe".to_vec())
            .await
            .unwrap();
        if tokio::time::timeout(Duration::from_millis(100), sub.recv_async())
            .await
            .is_ok()
        {
            break;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "no route for {topic:?}"
        );
    }
    // Probes still on their way land before the next flush; drop them.
    flushed(from).await;
    tokio::time::sleep(Duration::from_millis(50)).await;
    while sub.try_recv().ok().flatten().is_some() {}
}

/// What `sub` received, once `senders` have flushed their publications through the router.
async fn received(sub: &Sub, senders: &[&zenoh::Session]) -> Vec<Vec<u8>> {
    for s in senders {
        flushed(s).await;
    }
    // The router has forwarded what it accepted before it answered; let delivery finish.
    tokio::time::sleep(Duration::from_millis(50)).await;
    sub.drain()
        .map(|s| s.payload().to_bytes().into_owned())
        .filter(|p| p != b"probe")
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn each_key_is_published_only_by_its_role() {
    let ep = endpoint(free_port());
    let plant = open(router_args(&ep), Role::Listener).await;
    each_key_only_by_its_role(&plant, &ep).await;
    plant.close().await.unwrap();
}

/// The same rules on the fleet's router (configs/zenoh/fleet-router.json5), where the plant is
/// a client too and authenticates as `plant`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn on_the_fleet_router_each_key_is_published_only_by_its_role() {
    let ep = endpoint(free_port());
    let router_config = NetArgs {
        zenoh_config: Some(config_dir().join("fleet-router.json5")),
        listen: vec![ep.clone()],
        ..NetArgs::default()
    };
    let router = open(router_config, Role::Listener).await;
    let plant = open(client_args("plant", &ep), Role::Connector).await;
    each_key_only_by_its_role(&plant, &ep).await;
    plant.close().await.unwrap();
    router.close().await.unwrap();
}

/// With `plant` the plant's session and the router at `ep`: only the controller's setpoints and
/// statistics, the operator's references and the plant's measurements get through; clients
/// without valid credentials get no session.
async fn each_key_only_by_its_role(plant: &zenoh::Session, ep: &str) {
    let ep = ep.to_owned();
    let jet = JetId::new("guarded").unwrap();
    let controller = open(client_args("controller", &ep), Role::Connector).await;
    let operator = open(client_args("operator", &ep), Role::Connector).await;
    let stray = open(client_args("monitor", &ep), Role::Connector).await;
    let watcher = open(client_args("monitor", &ep), Role::Connector).await;

    let setpoints_at_plant = subscriber_to(plant, &jet, Topic::Setpoint).await;
    // Deliveries within one session do not pass the router: every check below subscribes on a
    // session other than the publishers it checks.
    let references_at_watcher = subscriber_to(&watcher, &jet, Topic::Reference).await;
    let stats_at_watcher = subscriber_to(&watcher, &jet, Topic::Stats).await;
    let measurements_at_controller = subscriber_to(&controller, &jet, Topic::Measurement).await;
    let measurements_at_watcher = subscriber_to(&watcher, &jet, Topic::Measurement).await;
    route_ready(&controller, &jet, Topic::Setpoint, &setpoints_at_plant).await;
    route_ready(&operator, &jet, Topic::Reference, &references_at_watcher).await;
    route_ready(&controller, &jet, Topic::Stats, &stats_at_watcher).await;
    route_ready(plant, &jet, Topic::Measurement, &measurements_at_controller).await;
    while measurements_at_watcher.try_recv().ok().flatten().is_some() {}

    let put = |s: &zenoh::Session, topic: Topic, payload: &'static [u8]| {
        let s = s.clone();
        let key = topic_key(&jet, topic);
        async move { s.put(key, payload).await.unwrap() }
    };
    put(&controller, Topic::Setpoint, b"from the controller").await;
    put(&stray, Topic::Setpoint, b"from a stray").await;
    put(&operator, Topic::Setpoint, b"from the operator").await;
    put(&operator, Topic::Reference, b"reference from the operator").await;
    put(
        &controller,
        Topic::Reference,
        b"reference from the controller",
    )
    .await;
    put(&stray, Topic::Reference, b"reference from a stray").await;
    put(&controller, Topic::Stats, b"stats from the controller").await;
    put(&operator, Topic::Stats, b"stats from the operator").await;
    put(plant, Topic::Measurement, b"from the plant").await;
    put(&stray, Topic::Measurement, b"forged").await;
    put(&operator, Topic::Measurement, b"forged by the operator").await;

    let all: [&zenoh::Session; 4] = [&controller, &operator, &stray, plant];
    assert_eq!(
        received(&setpoints_at_plant, &all).await,
        [b"from the controller".to_vec()]
    );
    assert_eq!(
        received(&references_at_watcher, &all).await,
        [b"reference from the operator".to_vec()]
    );
    assert_eq!(
        received(&stats_at_watcher, &all).await,
        [b"stats from the controller".to_vec()]
    );
    assert_eq!(
        received(&measurements_at_controller, &all).await,
        [b"from the plant".to_vec()]
    );
    // Watching is allowed.
    assert_eq!(
        received(&measurements_at_watcher, &all).await,
        [b"from the plant".to_vec()]
    );

    // Without credentials, or with a wrong password, a client gets no session at all: the
    // router closes the link during the authentication, so the connection fails.
    for (what, key, value) in [
        ("no credentials", "transport/auth/usrpwd", "{}"),
        (
            "a wrong password",
            "transport/auth/usrpwd/password",
            "\"guess\"",
        ),
    ] {
        let mut config = client_args("controller", &ep)
            .to_config(Role::Connector)
            .unwrap();
        config.insert_json5(key, value).unwrap();
        config.insert_json5("connect/timeout_ms", "1000").unwrap();
        let err = match zenoh::open(config).await {
            Ok(_) => panic!("a client with {what} connected"),
            Err(e) => e.to_string(),
        };
        assert!(
            err.contains(&ep) || err.to_lowercase().contains("connect"),
            "{what}: {err}"
        );
    }

    for s in [watcher, stray, operator, controller] {
        s.close().await.unwrap();
    }
}

#[test]
fn the_secure_configurations_set_each_role_and_refuse_unknown_users() {
    let router = router_args("tcp/127.0.0.1:7447")
        .to_config(Role::Listener)
        .unwrap();
    assert_eq!(router.get_json("mode").unwrap(), "\"router\"");
    assert_eq!(router.get_json("access_control/enabled").unwrap(), "true");
    let mut client = client_args("controller", "tcp/127.0.0.1:1");
    client.connect.clear();
    let config = client.to_config(Role::Connector).unwrap();
    let get = |k: &str| config.get_json(k).unwrap();
    assert_eq!(get("mode"), "\"client\"");
    assert_eq!(get("transport/auth/usrpwd/user"), "\"controller\"");
    assert_eq!(get("listen/endpoints"), "[]");
    assert_eq!(get("connect/endpoints"), "[\"tcp/127.0.0.1:7447\"]");
    let e = client_args("intruder", "tcp/127.0.0.1:1")
        .to_config(Role::Connector)
        .unwrap_err();
    assert!(
        format!("{e:#}").contains("no password for user \"intruder\""),
        "{e:#}"
    );
    let mut missing = client_args("controller", "tcp/127.0.0.1:1");
    missing.zenoh_password_file = Some("/nonexistent/users.txt".into());
    assert!(missing.to_config(Role::Connector).is_err());
}
