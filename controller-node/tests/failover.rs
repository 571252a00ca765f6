//! Hot standby with real processes: two `controller-node` daemons for one jet, as a lab would
//! start them, around the plant node (in this process, listening as the README's plant node
//! does). The first drives the jet, the second stands by; the first is killed with SIGKILL (no
//! clean shutdown, as a crash): the standby must answer within 0.5 s, no measurement may be
//! answered by both, and the plant's watchdog must never trip.

use crate::process::{endpoint, free_port, Daemon, Signal};
use appj::node::plant::{run_plant, PlantSettings};
use appj_msgs::{decode, topic_key, JetId, Setpoint, Topic};
use std::path::Path;
use std::time::{Duration, Instant};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap()
}

fn controller(jet: &str, ep: &str) -> Daemon {
    let args = [
        "run",
        "--jet",
        jet,
        "--connect",
        ep,
        "--period",
        "0.1",
        "--reference",
        "38",
    ];
    Daemon::start(env!("CARGO_BIN_EXE_controller-node"), &args, root())
}

#[test]
fn a_killed_controller_process_is_replaced_by_its_standby_within_half_a_second() {
    let (ep, jet) = (endpoint(free_port()), "failover");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .unwrap();
    let plant_side = rt.block_on(async {
        let config = appj::node::net::loopback_config(std::slice::from_ref(&ep), &[]).unwrap();
        zenoh::open(config).await.unwrap()
    });
    let id = JetId::new(jet).unwrap();
    let plant = rt.spawn({
        let s = plant_side.clone();
        let settings = PlantSettings {
            jet: id.clone(),
            period: Duration::from_millis(100),
            watchdog: Duration::from_secs(1),
            max_samples: Some(120),
            wait_for_controller: Some(Duration::from_secs(120)),
            ..PlantSettings::default()
        };
        async move { run_plant(&s, settings, std::future::pending()).await }
    });
    let mut first = controller(jet, &ep);
    first.expect_log("active controller of the jet", Duration::from_secs(120));
    let mut second = controller(jet, &ep);
    second.expect_log("standby", Duration::from_secs(120));

    let (seen, killed, counters) = rt.block_on(async {
        let setpoints = plant_side
            .declare_subscriber(topic_key(&id, Topic::Setpoint))
            .await
            .unwrap();
        let mut seen: Vec<(Instant, Setpoint)> = Vec::new();
        let mut killed = None;
        // 30 answers under the first controller, then the kill, then until the plant stops.
        loop {
            let next = tokio::time::timeout(Duration::from_secs(3), setpoints.recv_async()).await;
            let Ok(Ok(sample)) = next else { break };
            seen.push((
                Instant::now(),
                decode(&sample.payload().to_bytes()).unwrap(),
            ));
            if killed.is_none() && seen.len() == 30 {
                first.signal(Signal::SIGKILL);
                killed = Some(Instant::now());
            }
        }
        let counters = tokio::time::timeout(Duration::from_secs(30), plant)
            .await
            .expect("the plant finishes")
            .unwrap()
            .unwrap();
        plant_side.close().await.unwrap();
        (
            seen,
            killed.expect("the first controller was killed"),
            counters,
        )
    });
    second.expect_log("active controller of the jet", Duration::from_secs(5));
    let _ = second.stop_cleanly(Signal::SIGINT);

    let twice = crate::process::answered_more_than_once(seen.iter().map(|(_, sp)| sp));
    assert!(twice.is_empty(), "measurements answered twice: {twice:?}");
    let first_id = seen[0].1.controller;
    let takeover = seen
        .iter()
        .find(|(_, sp)| sp.controller != first_id)
        .map(|(t, _)| t.duration_since(killed))
        .expect("the standby never answered");
    println!("takeover {takeover:?} after SIGKILL (period 0.1 s)");
    assert!(
        takeover <= Duration::from_millis(500),
        "the standby answered {takeover:?} after the kill"
    );
    let gate = counters.setpoints;
    assert_eq!(
        gate.watchdog_trips, 0,
        "the plant fell to its safe input: {gate:?}"
    );
    // Every one of the 120 measurements was answered and applied, across the kill.
    assert_eq!(gate.accepted, 120, "{gate:?}");
    assert!(seen.len() >= 100, "{} setpoints", seen.len());
}
