//! Faults over Zenoh, with the real NPV-DeePC controller node in the loop: the test plays the
//! plant with a [`PlantCore`] so that it can stop publishing, send garbage, a NaN or an
//! implausible measurement, a stray out-of-bounds setpoint and a clock that jumps back an hour
//! at chosen samples; a second test stops the controller
//! under a running plant node. Every time, the loop must resume and no setpoint outside the
//! input bounds may appear.

use crate::support::{
    linked_sessions, npv_controller, publisher_to, session, spawn_plant, start_controller,
    subscriber_to, wait_for_token,
};
use appj::limits::INPUT_BOUNDS;
use appj::node::controller::{ControllerCore, ControllerSettings, Reference};
use appj::node::plant::{PlantCore, PlantSettings};
use appj::node::unix_now_ns;
use appj::plant::Inputs;
use appj_msgs::{decode, encode, topic_key, ControllerStats, JetId, Measurement, Setpoint, Topic};
use std::time::{Duration, Instant};

const REFERENCE_C: f64 = 39.0;

/// The sequence number of the stray setpoint, to tell it from the controller's.
const STRAY_SEQ: u64 = 999_999;

fn npv_core(jet: &JetId, period: Duration) -> ControllerCore {
    let controller = npv_controller();
    let settings = ControllerSettings {
        jet: jet.clone(),
        period,
        max_age: Duration::from_secs(1),
        reference: Reference::Constant(REFERENCE_C),
        ..ControllerSettings::default()
    };
    ControllerCore::new(settings, controller)
}

fn in_bounds(sp: &Setpoint) -> bool {
    INPUT_BOUNDS.contains(Inputs {
        power_w: sp.power_w,
        flow_slm: sp.flow_slm,
    })
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Fault {
    None,
    /// The plant publishes nothing for this sample.
    Silent,
    /// Bytes that are not a measurement.
    Garbage,
    /// A measurement with Ts = NaN.
    NanTs,
    /// A measurement with an implausible Tg (a sensor fault, not a temperature).
    ImplausibleTg,
}

fn fault_at(k: u64) -> Fault {
    match k {
        30..=35 => Fault::Silent,
        50 => Fault::Garbage,
        65 => Fault::NanTs,
        72 => Fault::ImplausibleTg,
        _ => Fault::None,
    }
}

/// From this sample on the plant's clock is an hour behind (a clock that jumps back).
const CLOCK_JUMP_AT: u64 = 90;
const HOUR_NS: u64 = 3_600_000_000_000;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_controller_survives_plant_faults_and_resumes_tracking() {
    let (plant_side, controller_side) = linked_sessions().await;
    let jet = JetId::new("faulty").unwrap();
    let core = npv_core(&jet, Duration::from_secs(1));
    let controller = core.ticket().id;
    let (stop, ctl) = start_controller(&controller_side, core);
    let publisher = publisher_to(&plant_side, &jet, Topic::Measurement).await;
    let setpoints = subscriber_to(&plant_side, &jet, Topic::Setpoint).await;
    let stats = subscriber_to(&plant_side, &jet, Topic::Stats).await;
    let stray = publisher_to(&controller_side, &jet, Topic::Setpoint).await;
    wait_for_token(&plant_side, &jet, "controller", Duration::from_secs(10)).await;

    let t0 = Instant::now();
    let mut plant = PlantCore::new(
        PlantSettings {
            jet: jet.clone(),
            watchdog: Duration::from_secs(60),
            ..PlantSettings::default()
        },
        t0,
    )
    .unwrap();
    plant.set_active_controller(Some(controller), t0);
    let mut all_setpoints = Vec::new();
    let mut ts = Vec::new();
    for k in 0..110u64 {
        // Model time advances 0.5 s per sample, whatever the wall clock does.
        let now = t0 + Duration::from_millis(500 * k);
        let clock = if k >= CLOCK_JUMP_AT {
            unix_now_ns() - HOUR_NS
        } else {
            unix_now_ns()
        };
        let mut m = plant.tick(now, clock);
        ts.push(plant.plant().outputs().ts_c);
        let payload = match fault_at(k) {
            Fault::Silent => continue,
            Fault::Garbage => b"\x01\x01not a measurement".to_vec(),
            Fault::NanTs => {
                m.ts_c = f64::NAN;
                encode(&m)
            }
            Fault::ImplausibleTg => {
                m.tg_c = Some(1e6);
                encode(&m)
            }
            Fault::None => encode(&m),
        };
        publisher.put(payload).await.unwrap();
        if fault_at(k) == Fault::Garbage {
            continue;
        }
        // Lock-step: apply every setpoint that arrives until the answer to this measurement.
        loop {
            let sample = tokio::time::timeout(Duration::from_secs(5), setpoints.recv_async())
                .await
                .unwrap_or_else(|_| panic!("no setpoint answers sample {k}"))
                .unwrap();
            let payload = sample.payload().to_bytes();
            plant.on_setpoint(&payload, now);
            let sp: Setpoint = decode(&payload).unwrap();
            let answered = sp.answers_seq == m.seq && sp.seq != STRAY_SEQ;
            all_setpoints.push(sp);
            if answered {
                break;
            }
        }
        if k == 80 {
            // A stray publisher elsewhere on the network asks for 20 W in the active
            // controller's name (nothing stops that without the access control): the plant
            // clamps it to 8 W, and the controller takes over again at the next sample. In
            // its own name (a second controller that believes itself active) it is refused.
            let bad = Setpoint {
                seq: STRAY_SEQ,
                run_id: m.run_id,
                answers_seq: m.seq,
                controller,
                power_w: 20.0,
                flow_slm: 3.0,
            };
            stray.put(encode(&bad)).await.unwrap();
            let rival = Setpoint {
                controller: controller.wrapping_add(1),
                power_w: 7.0,
                ..bad
            };
            stray.put(encode(&rival)).await.unwrap();
        }
    }
    stop.send(()).unwrap();
    let counters = ctl.await.unwrap().unwrap();

    let (strays, ours): (Vec<Setpoint>, Vec<Setpoint>) = all_setpoints
        .into_iter()
        .partition(|sp| sp.seq == STRAY_SEQ);
    assert_eq!(strays.len(), 2);
    assert!(ours.iter().all(in_bounds), "the controller left the bounds");
    assert_eq!(plant.counters().setpoints.clamped, 1);
    assert_eq!(plant.counters().setpoints.not_active, 1);
    assert_eq!(counters.malformed, 1);
    assert_eq!(counters.invalid, 2);
    // The silent samples and the garbage one are gaps in the sequence.
    assert_eq!(counters.gaps, 2);
    assert_eq!(counters.resets, 4);
    assert_eq!(counters.fallbacks, 0);
    // The clock jump is counted and taken for what it is, not for stale samples.
    assert_eq!(
        (counters.clock_jumps, counters.stale),
        (1, 0),
        "{counters:?}"
    );
    let records: Vec<ControllerStats> = stats
        .drain()
        .map(|s| ControllerStats::from_json(&s.payload().to_bytes()).unwrap())
        .collect();
    let status = |seq: u64| {
        records
            .iter()
            .find(|r| r.seq == seq)
            .map(|r| r.status.as_str())
            .unwrap_or("missing")
    };
    // After each fault the window refills (T_ini = 5 pairs) before the solver runs again.
    for resumed in [36u64, 51, 66, 73] {
        assert_eq!(status(resumed), "waiting", "seq {resumed}");
        assert_eq!(status(resumed + 5), "converged", "seq {resumed} + 5");
    }
    assert_eq!((status(65), status(72)), ("invalid", "invalid"));
    assert_eq!(status(CLOCK_JUMP_AT), "converged");
    // And tracking resumes: the last 20 samples sit on the reference.
    let worst = ts[90..]
        .iter()
        .map(|t| (t - REFERENCE_C).abs())
        .fold(0.0, f64::max);
    assert!(worst < 0.3, "tracking error {worst} °C after the faults");
    plant_side.close().await.unwrap();
    controller_side.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_plant_goes_safe_when_the_controller_stops_and_recovers_when_it_returns() {
    let (plant_side, controller_side) = linked_sessions().await;
    let jet = JetId::new("orphan").unwrap();
    let period = Duration::from_millis(40);
    let measurements = subscriber_to(&controller_side, &jet, Topic::Measurement).await;
    let settings = PlantSettings {
        jet: jet.clone(),
        period,
        watchdog: Duration::from_millis(300),
        ..PlantSettings::default()
    };
    let (plant, stop_plant) = spawn_plant(&plant_side, settings);
    let ts_over = |n: usize| {
        let measurements = &measurements;
        async move {
            let mut ts = Vec::new();
            while ts.len() < n {
                let s = tokio::time::timeout(Duration::from_secs(5), measurements.recv_async())
                    .await
                    .expect("the plant keeps publishing")
                    .unwrap();
                ts.push(decode::<Measurement>(&s.payload().to_bytes()).unwrap().ts_c);
            }
            ts
        }
    };
    let (stop, ctl) = start_controller(&controller_side, npv_core(&jet, period));
    let controlled = ts_over(70).await;
    stop.send(()).unwrap();
    ctl.await.unwrap().unwrap();
    let orphaned = ts_over(30).await;
    let (stop, ctl) = start_controller(&controller_side, npv_core(&jet, period));
    let resumed = ts_over(70).await;
    stop.send(()).unwrap();
    ctl.await.unwrap().unwrap();
    stop_plant.send(()).unwrap();
    let counters = plant.await.unwrap().unwrap();

    let near = |ts: &[f64]| ts.iter().all(|t| (t - REFERENCE_C).abs() < 0.3);
    assert!(
        near(&controlled[50..]),
        "not tracking before: {controlled:?}"
    );
    // At minimum power the surface cools by degrees within the silent second.
    let (before, after) = (orphaned[0], *orphaned.last().unwrap());
    assert!(after < before - 2.0, "Ts {before} → {after} while orphaned");
    // At least once (a stall of the loaded machine may add one while the first controller
    // starts).
    assert!(counters.setpoints.watchdog_trips >= 1, "{counters:?}");
    assert!(near(&resumed[50..]), "not tracking after: {resumed:?}");
    plant_side.close().await.unwrap();
    controller_side.close().await.unwrap();
}

/// Two loops on one Zenoh network, told apart by their jet ids only, each given its reference
/// on its own reference topic.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_jets_on_one_network_do_not_interfere() {
    let s = session(None, None).await;
    let period = Duration::from_millis(40);
    let references = [("left", 37.0), ("right", 40.0)];
    let mut tasks = Vec::new();
    for (name, reference) in references {
        let jet = JetId::new(name).unwrap();
        let (stop, ctl) = start_controller(&s, npv_core(&jet, period));
        // Each loop gets its reference live, over its own reference topic, once its
        // controller is listening (its token comes after its subscribers).
        wait_for_token(&s, &jet, "controller", Duration::from_secs(10)).await;
        let change = appj_msgs::ReferenceChange {
            ts_ref_c: reference,
        };
        s.put(topic_key(&jet, Topic::Reference), encode(&change))
            .await
            .unwrap();
        let measurements = subscriber_to(&s, &jet, Topic::Measurement).await;
        let settings = PlantSettings {
            jet,
            period,
            max_samples: Some(70),
            ..PlantSettings::default()
        };
        let (plant, _) = spawn_plant(&s, settings);
        tasks.push((name, reference, stop, ctl, measurements, plant));
    }
    for (name, reference, stop, ctl, measurements, plant) in tasks {
        tokio::time::timeout(Duration::from_secs(30), plant)
            .await
            .expect("plant finishes")
            .unwrap()
            .unwrap();
        stop.send(()).unwrap();
        let counters = ctl.await.unwrap().unwrap();
        let ts: Vec<Measurement> = measurements
            .drain()
            .map(|m| decode(&m.payload().to_bytes()).unwrap())
            .collect();
        assert_eq!(ts.len(), 70, "{name}");
        assert!(ts.iter().all(|m| m.jet == name));
        let worst = ts[50..]
            .iter()
            .map(|m| (m.ts_c - reference).abs())
            .fold(0.0, f64::max);
        assert!(worst < 0.3, "{name}: error {worst} °C");
        assert_eq!(counters.malformed, 0, "{name} saw the other jet's messages");
        assert_eq!(counters.references_applied, 1, "{name}");
    }
    s.close().await.unwrap();
}

/// A controller whose solver fails: every other step it refuses, every other it answers with a
/// NaN power. The node answers every measurement anyway, inside the bounds, with the held
/// input, and counts each fallback; the jet never sees the watchdog.
struct FailingSolver(u64);

impl appj::control::Controller for FailingSolver {
    fn name(&self) -> &'static str {
        "failing"
    }
    fn outputs(&self) -> &appj::signals::OutputSet {
        static TS_TG: std::sync::LazyLock<appj::signals::OutputSet> =
            std::sync::LazyLock::new(appj::signals::OutputSet::ts_tg);
        &TS_TG
    }
    fn t_ini(&self) -> usize {
        5
    }
    fn horizon(&self) -> usize {
        10
    }
    fn step(
        &mut self,
        _request: &appj::control::StepRequest,
    ) -> Result<appj::control::StepOutcome, appj::control::ControlError> {
        self.0 += 1;
        if self.0 % 2 == 0 {
            return Err(appj::control::ControlError::Setup(
                "injected failure".into(),
            ));
        }
        Ok(appj::control::StepOutcome {
            input: Inputs {
                power_w: f64::NAN,
                flow_slm: 3.0,
            },
            status: appj::control::StepStatus::Converged,
            iterations: 1,
            solve_time: Duration::ZERO,
            fallbacks: 0,
        })
    }
    fn reset(&mut self) {}
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_failing_solver_falls_back_inside_the_bounds_at_every_step() {
    let (plant_side, controller_side) = linked_sessions().await;
    let jet = JetId::new("failing").unwrap();
    let settings = ControllerSettings {
        jet: jet.clone(),
        period: Duration::from_millis(40),
        ..ControllerSettings::default()
    };
    let (stop, ctl) = start_controller(
        &controller_side,
        ControllerCore::new(settings, Box::new(FailingSolver(0))),
    );
    let setpoints = subscriber_to(&plant_side, &jet, Topic::Setpoint).await;
    let plant_settings = PlantSettings {
        jet: jet.clone(),
        period: Duration::from_millis(40),
        watchdog: Duration::from_millis(500),
        max_samples: Some(40),
        wait_for_controller: Some(Duration::from_secs(10)),
        ..PlantSettings::default()
    };
    let (plant, _) = spawn_plant(&plant_side, plant_settings);
    let counters_plant = tokio::time::timeout(Duration::from_secs(30), plant)
        .await
        .expect("the plant finishes")
        .unwrap()
        .unwrap();
    stop.send(()).unwrap();
    let counters = ctl.await.unwrap().unwrap();
    let sps: Vec<Setpoint> = setpoints
        .drain()
        .map(|s| decode(&s.payload().to_bytes()).unwrap())
        .collect();
    assert!(sps.len() >= 39, "{} setpoints", sps.len());
    assert!(sps.iter().all(in_bounds), "a setpoint left the bounds");
    // From the sixth sample on every step went to the failing solver: all fallbacks.
    assert_eq!(counters.fallbacks, counters.accepted - 5, "{counters:?}");
    assert_eq!(counters_plant.setpoints.watchdog_trips, 0);
    assert_eq!(counters_plant.setpoints.non_finite, 0);
    plant_side.close().await.unwrap();
    controller_side.close().await.unwrap();
}

/// Messages of another schema version, older (1 without the run id, 2 without the controller
/// id, 3 with a mandatory Tg) or newer, on the
/// measurement and the setpoint topics: refused and counted, never answered, never applied.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn other_schema_versions_are_refused_on_both_topics() {
    let (plant_side, controller_side) = linked_sessions().await;
    let jet = JetId::new("versions").unwrap();
    let (stop, ctl) = start_controller(&controller_side, npv_core(&jet, Duration::from_secs(1)));
    let measurements = publisher_to(&plant_side, &jet, Topic::Measurement).await;
    let answers = subscriber_to(&plant_side, &jet, Topic::Setpoint).await;
    wait_for_token(&plant_side, &jet, "controller", Duration::from_secs(10)).await;
    let m = Measurement {
        jet: jet.to_string(),
        run_id: 1,
        seq: 0,
        t_valid_ns: unix_now_ns(),
        ts_c: 35.0,
        tg_c: Some(50.0),
        distance_mm: 4.0,
    };
    for version in [1u8, 2, 3, appj_msgs::SCHEMA_VERSION + 1] {
        let mut bytes = encode(&m);
        bytes[0] = version;
        measurements.put(bytes).await.unwrap();
    }
    // A setpoint of version 1 at a plant node: refused, the input unchanged.
    let t0 = Instant::now();
    let mut plant = PlantCore::new(
        PlantSettings {
            jet: jet.clone(),
            run_id: Some(1),
            ..PlantSettings::default()
        },
        t0,
    )
    .unwrap();
    plant.tick(t0, 0);
    let mut sp = encode(&Setpoint {
        seq: 0,
        run_id: 1,
        answers_seq: 0,
        controller: 1,
        power_w: 8.0,
        flow_slm: 3.0,
    });
    plant.set_active_controller(Some(1), t0);
    sp[0] = 1;
    assert!(matches!(
        plant.on_setpoint(&sp, t0),
        appj::node::gate::SetpointOutcome::Malformed(ref e) if e.contains("schema version 1")
    ));
    sp[0] = 2;
    assert!(matches!(
        plant.on_setpoint(&sp, t0),
        appj::node::gate::SetpointOutcome::Malformed(ref e) if e.contains("no controller id")
    ));
    plant.tick(t0 + Duration::from_millis(500), 0);
    assert_eq!(plant.applied(), appj::scenario::INITIAL_INPUT);
    // After both (the same publisher, in order), a valid one is still answered.
    measurements.put(encode(&m)).await.unwrap();
    let answer = tokio::time::timeout(Duration::from_secs(5), answers.recv_async())
        .await
        .expect("the valid measurement is answered")
        .unwrap();
    let answer: Setpoint = decode(&answer.payload().to_bytes()).unwrap();
    assert_eq!((answer.run_id, answer.answers_seq), (1, 0));
    stop.send(()).unwrap();
    let counters = ctl.await.unwrap().unwrap();
    assert_eq!(
        (counters.malformed, counters.accepted),
        (4, 1),
        "{counters:?}"
    );
    assert!(
        answers.drain().next().is_none(),
        "a refused version was answered"
    );
    plant_side.close().await.unwrap();
    controller_side.close().await.unwrap();
}
