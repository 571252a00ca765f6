//! A plant that restarts is controlled again: the `plant-node` daemon, a real process that
//! listens on the network as in the README, is stopped and started again under a running
//! controller (NPV-DeePC on the shipped model, in this process, connected to the plant's
//! endpoint). The second run starts its sequence numbers at 0 under a new run id; the
//! controller must follow it and be back in charge within T_ini + 1 samples, and nothing
//! addressed to the first run may be applied in the second.

use crate::process::{endpoint, free_port, Daemon};
use appj::control::factory::{build, ControllerKind, ControllerSources};
use appj::control::{ControlConfig, ObjectiveKind};
use appj::limits::INPUT_BOUNDS;
use appj::node::controller::{run_controller, ControllerCore, ControllerSettings, Reference};
use appj::node::net::loopback_config;
use appj::plant::Inputs;
use appj_msgs::{decode, topic_key, ControllerStats, JetId, Measurement, Setpoint, Topic};
use std::path::Path;
use std::time::Duration;

const REFERENCE_C: f64 = 39.0;
const SAMPLES: usize = 80;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap()
}

/// One run of the plant daemon on `ep`, to its sample limit.
fn plant_run(ep: &str, jet: &str) -> Daemon {
    let samples = SAMPLES.to_string();
    let args = [
        "run",
        "--jet",
        jet,
        "--listen",
        ep,
        "--period",
        "0.05",
        "--samples",
        &samples,
        "--wait-for-controller",
        "30",
    ];
    Daemon::start(env!("CARGO_BIN_EXE_plant-node"), &args, root())
}

type Sub = zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// The next `n` measurements on `sub`.
async fn measurements(sub: &Sub, n: usize) -> Vec<Measurement> {
    let mut out = Vec::new();
    while out.len() < n {
        let s = tokio::time::timeout(Duration::from_secs(30), sub.recv_async())
            .await
            .expect("the plant publishes")
            .unwrap();
        out.push(decode(&s.payload().to_bytes()).unwrap());
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restarted_plant_process_is_controlled_again() {
    let ep = endpoint(free_port());
    let jet = JetId::new("restarted").unwrap();
    // The controller side connects to the plant's endpoint and keeps retrying it, as the
    // controller node does.
    let mut config = loopback_config(&[], std::slice::from_ref(&ep)).unwrap();
    config.insert_json5("listen/endpoints", "[]").unwrap();
    let session = zenoh::open(config).await.unwrap();
    let controller = build(
        ControllerKind::Npv,
        ObjectiveKind::Tracking,
        &ControlConfig::default(),
        &ControllerSources::shipped(root()),
        None,
    )
    .unwrap();
    let t_ini = controller.t_ini() as u64;
    let settings = ControllerSettings {
        jet: jet.clone(),
        period: Duration::from_millis(50),
        reference: Reference::Constant(REFERENCE_C),
        ..ControllerSettings::default()
    };
    let measured = session
        .declare_subscriber(topic_key(&jet, Topic::Measurement))
        .await
        .unwrap();
    let setpoints = session
        .declare_subscriber(topic_key(&jet, Topic::Setpoint))
        .await
        .unwrap();
    let stats = session
        .declare_subscriber(topic_key(&jet, Topic::Stats))
        .await
        .unwrap();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let s = session.clone();
    let node = tokio::spawn(async move {
        let core = ControllerCore::new(settings, controller);
        run_controller(&s, core, async {
            let _ = stopped.await;
        })
        .await
    });

    let mut runs = Vec::new();
    for _ in 0..2 {
        let mut plant = plant_run(&ep, jet.as_str());
        let ms = measurements(&measured, SAMPLES).await;
        plant.expect_log("plant node stopped", Duration::from_secs(30));
        assert!(plant
            .wait_exit(Duration::from_secs(10))
            .is_some_and(|s| s.success()));
        let log = plant.full_log();
        runs.push((ms, log));
    }
    stop.send(()).unwrap();
    let counters = node.await.unwrap().unwrap();
    let sps: Vec<Setpoint> = setpoints
        .drain()
        .map(|s| decode(&s.payload().to_bytes()).unwrap())
        .collect();
    let records: Vec<ControllerStats> = stats
        .drain()
        .map(|s| ControllerStats::from_json(&s.payload().to_bytes()).unwrap())
        .collect();
    session.close().await.unwrap();

    let (first, second) = (&runs[0].0, &runs[1].0);
    let (run_a, run_b) = (first[0].run_id, second[0].run_id);
    assert_ne!(run_a, run_b, "a restarted plant draws a new run id");
    assert_eq!((first[0].seq, second[0].seq), (0, 0));
    assert_eq!(counters.plant_runs, 2, "{counters:?}");
    assert_eq!(counters.dropped, 0, "{counters:?}");
    // Back in charge at the (T_ini + 1)-th sample of the new run.
    let status = |run: u32, seq: u64| {
        records
            .iter()
            .find(|r| r.run_id == run && r.seq == seq)
            .map_or("missing", |r| r.status.as_str())
            .to_owned()
    };
    for run in [run_a, run_b] {
        assert_eq!(status(run, t_ini - 1), "waiting");
        assert_eq!(status(run, t_ini), "converged", "run {run}");
    }
    // Every setpoint is within the bounds and answers a measurement of the run it names.
    assert!(sps.iter().all(|sp| INPUT_BOUNDS.contains(Inputs {
        power_w: sp.power_w,
        flow_slm: sp.flow_slm
    })));
    assert!(sps
        .iter()
        .all(|sp| (sp.run_id == run_a || sp.run_id == run_b) && sp.answers_seq < SAMPLES as u64));
    // The second run was controlled: its setpoints were applied (no watchdog trip, nothing
    // refused as stale) and Ts settles on the reference.
    let second_log = &runs[1].1;
    assert!(second_log.contains("watchdog_trips: 0"), "{second_log}");
    assert!(second_log.contains("stale: 0"), "{second_log}");
    assert!(second_log.contains("other_run: 0"), "{second_log}");
    let worst = second[SAMPLES - 20..]
        .iter()
        .map(|m| (m.ts_c - REFERENCE_C).abs())
        .fold(0.0, f64::max);
    assert!(
        worst < 0.3,
        "Ts off the reference by {worst} °C in the second run"
    );
}
