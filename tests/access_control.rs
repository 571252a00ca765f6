//! The shipped secured configuration (the plant node a router with
//! configs/zenoh/secure-router.json5, everyone else its clients with secure-client.json5 and the
//! credentials of configs/zenoh/users.txt): only the controller may drive the
//! setpoint key and only the plant the measurement key; other authenticated users may watch,
//! and a peer without credentials cannot connect at all.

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

/// Payloads received on `key` by `sub` within a short wait.
async fn received(
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
) -> Vec<Vec<u8>> {
    tokio::time::sleep(Duration::from_millis(400)).await;
    sub.drain()
        .map(|s| s.payload().to_bytes().into_owned())
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_the_controller_drives_setpoints_and_only_the_plant_measurements() {
    let ep = endpoint(free_port());
    let jet = JetId::new("guarded").unwrap();
    let plant = open(router_args(&ep), Role::Listener).await;
    let controller = open(client_args("controller", &ep), Role::Connector).await;
    let stray = open(client_args("monitor", &ep), Role::Connector).await;
    let watcher = open(client_args("monitor", &ep), Role::Connector).await;
    tokio::time::sleep(Duration::from_millis(500)).await;

    let setpoints_at_plant = subscriber_to(&plant, &jet, Topic::Setpoint).await;
    let measurements_at_controller = subscriber_to(&controller, &jet, Topic::Measurement).await;
    let measurements_at_watcher = subscriber_to(&watcher, &jet, Topic::Measurement).await;
    tokio::time::sleep(Duration::from_millis(300)).await;

    let put = |s: &zenoh::Session, topic: Topic, payload: &'static [u8]| {
        let s = s.clone();
        let key = topic_key(&jet, topic);
        async move { s.put(key, payload).await.unwrap() }
    };
    put(&controller, Topic::Setpoint, b"from the controller").await;
    put(&stray, Topic::Setpoint, b"from a stray").await;
    put(&plant, Topic::Measurement, b"from the plant").await;
    put(&stray, Topic::Measurement, b"forged").await;

    assert_eq!(
        received(&setpoints_at_plant).await,
        [b"from the controller".to_vec()]
    );
    assert_eq!(
        received(&measurements_at_controller).await,
        [b"from the plant".to_vec()]
    );
    // Watching is allowed.
    assert_eq!(
        received(&measurements_at_watcher).await,
        [b"from the plant".to_vec()]
    );

    // Without credentials (or with a wrong password) a client gets no session at all.
    let mut anonymous = client_args("monitor", &ep)
        .to_config(Role::Connector)
        .unwrap();
    anonymous
        .insert_json5("transport/auth/usrpwd", "{}")
        .unwrap();
    anonymous
        .insert_json5("connect/timeout_ms", "1000")
        .unwrap();
    assert!(
        zenoh::open(anonymous).await.is_err(),
        "anonymous client connected"
    );
    let mut wrong = client_args("controller", &ep)
        .to_config(Role::Connector)
        .unwrap();
    wrong
        .insert_json5("transport/auth/usrpwd/password", "\"guess\"")
        .unwrap();
    wrong.insert_json5("connect/timeout_ms", "1000").unwrap();
    assert!(zenoh::open(wrong).await.is_err(), "wrong password accepted");

    for s in [watcher, stray, controller, plant] {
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
