//! Hot standby over Zenoh: two controller nodes for one jet, one plant. The oldest ticket
//! drives the jet; the standby keeps its window warm and takes over when the active one goes;
//! a controller that believes itself active while another is (a split brain) is refused by the
//! plant.

use crate::support::{
    endpoint, free_port, npv_controller, session, spawn_plant, start_controller, subscriber_to,
    wait_for_token,
};
use appj::limits::INPUT_BOUNDS;
use appj::node::controller::{ControllerCore, ControllerSettings, Reference};
use appj::node::plant::PlantSettings;
use appj::plant::Inputs;
use appj_msgs::{
    decode, encode, ControllerStats, ControllerTicket, JetId, Measurement, Setpoint, StepStatus,
    Topic,
};
use std::time::{Duration, Instant};
use tokio::sync::oneshot;

const PERIOD: Duration = Duration::from_millis(100);

fn core(jet: &JetId, ticket: ControllerTicket) -> ControllerCore {
    let settings = ControllerSettings {
        jet: jet.clone(),
        period: PERIOD,
        max_age: Duration::from_secs(1),
        reference: Reference::Constant(38.0),
        ticket,
        ..ControllerSettings::default()
    };
    ControllerCore::new(settings, npv_controller())
}

/// Two tickets of one start time: the first sorts first (is the active one).
fn tickets() -> (ControllerTicket, ControllerTicket) {
    let started_ms = appj::node::unix_now_ns() / 1_000_000;
    (
        ControllerTicket { started_ms, id: 1 },
        ControllerTicket { started_ms, id: 2 },
    )
}

/// The plant's session and two controllers' sessions connected to it. The controllers listen
/// too, so that they find each other through the plant's session (gossip) and mesh, as the
/// nodes of `run.sh` do: a standby must see the active controller's ticket and setpoints.
async fn sessions() -> (zenoh::Session, zenoh::Session, zenoh::Session) {
    let ep = endpoint(free_port());
    let plant_side = session(Some(&ep), None).await;
    let a = session(Some(&endpoint(free_port())), Some(&ep)).await;
    let b = session(Some(&endpoint(free_port())), Some(&ep)).await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    (plant_side, a, b)
}

/// The plant node on `session` for `samples` samples at [`PERIOD`].
fn start_plant(
    session: &zenoh::Session,
    jet: &JetId,
    samples: u64,
) -> tokio::task::JoinHandle<anyhow::Result<appj::node::plant::PlantCounters>> {
    let settings = PlantSettings {
        jet: jet.clone(),
        period: PERIOD,
        watchdog: Duration::from_secs(1),
        max_samples: Some(samples),
        ..PlantSettings::default()
    };
    spawn_plant(session, settings).0
}

/// Every setpoint seen on `sub` with the instant it arrived, until `stop`.
fn collect_setpoints(
    sub: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
) -> (
    oneshot::Sender<()>,
    tokio::task::JoinHandle<Vec<(Instant, Setpoint)>>,
) {
    let (tx, mut rx) = oneshot::channel::<()>();
    let task = tokio::spawn(async move {
        let mut seen = Vec::new();
        loop {
            tokio::select! {
                _ = &mut rx => break,
                s = sub.recv_async() => {
                    let Ok(s) = s else { break };
                    seen.push((Instant::now(), decode::<Setpoint>(&s.payload().to_bytes()).unwrap()));
                }
            }
        }
        seen
    });
    (tx, task)
}

fn in_bounds(sp: &Setpoint) -> bool {
    INPUT_BOUNDS.contains(Inputs {
        power_w: sp.power_w,
        flow_slm: sp.flow_slm,
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_standby_takes_over_within_a_period_and_no_sample_is_answered_twice() {
    let (plant_side, a_side, b_side) = sessions().await;
    let jet = JetId::new("standby").unwrap();
    let (first, second) = tickets();
    let setpoints = subscriber_to(&plant_side, &jet, Topic::Setpoint).await;
    let stats = subscriber_to(&plant_side, &jet, Topic::Stats).await;
    let measurements = subscriber_to(&plant_side, &jet, Topic::Measurement).await;
    let (stop_collect, collected) = collect_setpoints(setpoints);

    let (_stop_a, a) = start_controller(&a_side, core(&jet, first));
    wait_for_token(&plant_side, &jet, "controller", Duration::from_secs(10)).await;
    let (stop_b, b) = start_controller(&b_side, core(&jet, second));
    let samples = 90;
    let plant = start_plant(&plant_side, &jet, samples);
    // Let the loop settle under the first controller, then kill it: its task dropped where it
    // stands and its session closed, as when its process dies.
    let mut measured_at_ns = std::collections::HashMap::new();
    let mut note = |sample: zenoh::sample::Sample| {
        let m = decode::<Measurement>(&sample.payload().to_bytes()).unwrap();
        measured_at_ns.insert(m.seq, m.t_valid_ns);
    };
    for _ in 0..40 {
        note(
            tokio::time::timeout(Duration::from_secs(5), measurements.recv_async())
                .await
                .expect("the plant measures")
                .unwrap(),
        );
    }
    let killed = Instant::now();
    let killed_ns = appj::node::unix_now_ns();
    a.abort();
    a_side.close().await.unwrap();
    let plant = tokio::time::timeout(Duration::from_secs(30), plant)
        .await
        .expect("the plant finishes")
        .unwrap()
        .unwrap();
    stop_b.send(()).unwrap();
    let b = b.await.unwrap().unwrap();
    stop_collect.send(()).unwrap();
    let seen = collected.await.unwrap();

    assert!(
        seen.iter().all(|(_, sp)| in_bounds(sp)),
        "a setpoint left the bounds"
    );
    let twice = crate::support::process::answered_more_than_once(seen.iter().map(|(_, sp)| sp));
    assert!(twice.is_empty(), "samples answered twice: {twice:?}");
    let by = |id: u32| seen.iter().filter(move |(_, sp)| sp.controller == id);
    let last_a = by(first.id)
        .next_back()
        .expect("the first controller drove the jet");
    let first_b = by(second.id).next().expect("the standby took over");
    // Its answers reach the test some time after they were sent, so its death shows in what
    // it answered, not in when that arrived: nothing the plant measured after the kill.
    while let Ok(Some(sample)) = measurements.try_recv() {
        note(sample);
    }
    let answered_ns = measured_at_ns[&last_a.1.answers_seq];
    assert!(
        answered_ns <= killed_ns,
        "the killed controller answered measurement {}, made {} µs after its death",
        last_a.1.answers_seq,
        (answered_ns - killed_ns) / 1000
    );
    let takeover = first_b.0.duration_since(killed);
    println!("takeover: {takeover:?} after the kill (period {PERIOD:?})");
    assert!(
        takeover <= Duration::from_millis(500),
        "the standby answered {takeover:?} after the kill"
    );
    // It answered from a warm window: its first step is a solve, not a wait for T_ini samples.
    let records: Vec<ControllerStats> = stats
        .drain()
        .map(|s| ControllerStats::from_json(&s.payload().to_bytes()).unwrap())
        .collect();
    let first_b_record = records
        .iter()
        .find(|r| r.seq == first_b.1.answers_seq)
        .expect("a statistics record of the takeover step");
    assert!(
        matches!(
            first_b_record.status,
            StepStatus::Converged | StepStatus::MaxIterations
        ),
        "the standby's first step was {:?}",
        first_b_record.status
    );
    assert_eq!(b.takeovers, 1, "{b:?}");
    let gate = plant.setpoints;
    assert_eq!(
        gate.watchdog_trips, 0,
        "the jet fell to its safe input: {gate:?}"
    );
    // Every setpoint is applied: the standby published nothing while standing by, and its
    // takeover answer, if it reached the plant before the old ticket's end did, was held back
    // and applied then.
    assert!(
        gate.not_active <= 1,
        "the standby published while standing by: {gate:?}"
    );
    assert_eq!(gate.accepted as usize, seen.len(), "{gate:?}");
    plant_side.close().await.unwrap();
    b_side.close().await.unwrap();
}

/// A split brain: a second controller that believes itself active answers every measurement
/// in its own name while the first one drives the jet. The plant applies the first one's only.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_second_controller_that_believes_itself_active_is_refused_by_the_plant() {
    let (plant_side, a_side, rogue_side) = sessions().await;
    let jet = JetId::new("split").unwrap();
    let (first, second) = tickets();
    let (stop_a, a) = start_controller(&a_side, core(&jet, first));
    wait_for_token(&plant_side, &jet, "controller", Duration::from_secs(10)).await;
    // The rogue holds a ticket behind the first one's, yet answers as if it were first in its
    // view (a core is active until told otherwise).
    let _rogue_ticket = appj::node::election::declare_ticket(&rogue_side, &jet, second)
        .await
        .unwrap();
    let mut rogue = core(&jet, second);
    assert!(rogue.is_active());
    let rogue_measurements = subscriber_to(&rogue_side, &jet, Topic::Measurement).await;
    let rogue_setpoints = rogue_side
        .declare_publisher(appj_msgs::topic_key(&jet, Topic::Setpoint))
        .await
        .unwrap();
    let rogue_task = tokio::spawn(async move {
        let mut published = 0u64;
        while let Ok(s) = rogue_measurements.recv_async().await {
            let payload = s.payload().to_bytes();
            if decode::<Measurement>(&payload).is_err() {
                continue;
            }
            if let Some(reply) = rogue.on_payload(&payload, appj::node::unix_now_ns()) {
                if rogue_setpoints.put(encode(&reply.setpoint)).await.is_err() {
                    break;
                }
                published += 1;
            }
        }
        published
    });
    let samples = 40;
    let plant = start_plant(&plant_side, &jet, samples);
    let plant = tokio::time::timeout(Duration::from_secs(30), plant)
        .await
        .expect("the plant finishes")
        .unwrap()
        .unwrap();
    stop_a.send(()).unwrap();
    let a = a.await.unwrap().unwrap();
    rogue_side.close().await.unwrap();
    let rogue_published = tokio::time::timeout(Duration::from_secs(5), rogue_task)
        .await
        .expect("the rogue stops with its session")
        .unwrap();
    let gate = plant.setpoints;
    assert!(
        rogue_published >= samples - 5,
        "the rogue answered {rogue_published}"
    );
    assert_eq!(
        gate.not_active, rogue_published,
        "every setpoint of the rogue must be refused: {gate:?}"
    );
    // Every answer of the first controller is applied (the last one may cross the plant's
    // end), and nothing else is.
    let answered = a.accepted;
    assert!(
        gate.accepted + 1 >= answered && gate.accepted <= answered,
        "{gate:?} against {a:?}"
    );
    assert_eq!(gate.watchdog_trips, 0);
    plant_side.close().await.unwrap();
    a_side.close().await.unwrap();
}
