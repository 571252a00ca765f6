//! The hot paths allocate nothing after warm-up: the network's (set_context, evaluate,
//! evaluate_with_jacobian and the physical Jacobian), a whole NPV-DeePC control step on the
//! shipped model and configuration (SQP, QP assembly, line search, extrapolation) and the
//! controller node's per-step path around it (decoding the measurement, the window, encoding the
//! setpoint and the statistics record), except for the one allocation Clarabel 0.11 makes inside
//! each solve (its timer tree: resetting the `solve` timer drops the child timers, which the
//! next solve inserts again, 404 bytes). A counting global allocator proves it. Kept in its own test binary with a single test, so no other test runs
//! (and allocates) in the same process.

use appj::data::{Horizons, Scalers, SignalScaler};
use appj::nn::{JacobianWrt, Network, Preset, Weights};
use nalgebra::DMatrix;
use rand::SeedableRng;
use stats_alloc::{Region, StatsAlloc, INSTRUMENTED_SYSTEM};
use std::alloc::System;

// Counts every allocation of the process; this is why this test is a binary of its own with a
// single test (no other test thread can allocate while it measures).
#[global_allocator]
static GLOBAL: &StatsAlloc<System> = &INSTRUMENTED_SYSTEM;

/// The fewest allocations of five measurements of `f`: the allocator counts the whole process,
/// so a stray allocation by the test harness's own thread can land in a region, but a
/// deterministic hot path that allocated would do so in every repetition.
fn quietest(mut f: impl FnMut()) -> usize {
    (0..5)
        .map(|_| {
            let region = Region::new(GLOBAL);
            f();
            let st = region.change();
            st.allocations + st.reallocations
        })
        .min()
        .expect("five regions")
}

#[test]
fn hot_paths_do_not_allocate() {
    network_hot_path();
    control_step(false, 1.0);
    // The output layer's online adaptation learns a pair a step, allocation-free too.
    control_step(true, 1.0);
    // And so does the filter of the past window.
    control_step(false, 0.5);
    controller_node_step();
}

/// Steps of NPV-DeePC through reference changes (several SQP iterations, extrapolations) after
/// warm-up steps that allocate the plan; with `adapt`, the output layer adapting online; with
/// `measurement_weight` below 1, the past window filtered.
fn control_step(adapt: bool, measurement_weight: f64) {
    use appj::control::factory::{build, ControllerKind, ControllerSources};
    use appj::control::{
        ControlConfig, Objective, ObjectiveKind, PastWindow, StepRequest, StepStatus,
    };
    use appj::plant::Inputs;
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut config = ControlConfig::load(&root.join("configs/control.toml")).unwrap();
    config.neural.adaptation.enabled = adapt;
    config.disturbance.measurement_weight = measurement_weight;
    let sources = ControllerSources::shipped(root);
    let mut controller = build(
        ControllerKind::Npv,
        ObjectiveKind::Tracking,
        &config,
        &sources,
        None,
    )
    .unwrap();
    let request = |ts_ref_c: f64| StepRequest {
        past: PastWindow::from_parts(
            vec![
                Inputs {
                    power_w: 3.0,
                    flow_slm: 3.0
                };
                5
            ],
            [36.0, 55.0].repeat(5),
            vec![4.0; 5],
            2,
        ),
        objective: Objective::Tracking {
            ts_ref_c: vec![ts_ref_c; 10],
        },
        last_input: Inputs {
            power_w: 3.0,
            flow_slm: 3.0,
        },
        distance_mm: 4.0,
        continues: true,
    };
    // The requests are built before the regions: they are the caller's.
    let requests: Vec<StepRequest> = [37.0, 40.5, 38.0, 41.0, 36.5]
        .into_iter()
        .map(request)
        .collect();
    for r in &requests {
        controller.step(r).unwrap();
    }
    // One QP per SQP iteration: the second-order correction, which would add some, is off.
    assert!(!config.sqp.second_order_correction);
    // Allocations beyond Clarabel's one per QP, the fewest of five repetitions (the harness's
    // thread may allocate in one; the controller's state, and so its iteration count, moves on
    // between repetitions).
    let mut qp_solves = 0;
    let excess = (0..5)
        .map(|_| {
            let region = Region::new(GLOBAL);
            let mut solves = 0;
            for r in &requests {
                let out = controller.step(r).unwrap();
                assert_ne!(out.status, StepStatus::Fallback);
                solves += out.iterations as usize;
            }
            let st = region.change();
            qp_solves = solves;
            (st.allocations + st.reallocations) as i64 - solves as i64
        })
        .min()
        .expect("five repetitions");
    assert!(
        excess <= 0,
        "{excess} allocations in {} NPV-DeePC steps beyond Clarabel's one per QP",
        requests.len()
    );
    // Reference changes of 3–4 °C: the steps iterate, so the SQP loop itself was measured.
    assert!(qp_solves > 2 * requests.len(), "{qp_solves} SQP iterations");
}

/// The controller node's per-step path on the shipped NPV-DeePC: a measurement payload decoded,
/// the window and the request rewritten, the control step, the setpoint and the statistics
/// record encoded into the publisher's buffers. What follows is Zenoh's: its `put` takes the
/// bytes as an owned buffer, and allocates inside.
fn controller_node_step() {
    use appj::control::factory::{build, ControllerKind, ControllerSources};
    use appj::control::{ControlConfig, ObjectiveKind, StepStatus};
    use appj::node::controller::{ControllerCore, ControllerSettings, Reference};
    use appj_msgs::{encode, encode_into, Measurement};
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let config = ControlConfig::load(&root.join("configs/control.toml")).unwrap();
    let controller = build(
        ControllerKind::Npv,
        ObjectiveKind::Tracking,
        &config,
        &ControllerSources::shipped(root),
        None,
    )
    .unwrap();
    // Reference steps every 2.5 s of model time (5 samples), so that the measured steps iterate.
    let settings = ControllerSettings {
        reference: Reference::Steps(
            (0..8)
                .map(|k| (2.5 * k as f64, [37.0, 40.5, 38.0, 41.0][k % 4]))
                .collect(),
        ),
        ..ControllerSettings::default()
    };
    let mut core = ControllerCore::new(settings, controller);
    let now_ns = 1_000_000_000_000u64;
    // The payloads are the plant's, built before the regions.
    let payloads: Vec<Vec<u8>> = (0..40u64)
        .map(|seq| {
            encode(&Measurement {
                jet: appj_msgs::DEFAULT_JET.to_string(),
                run_id: 7,
                seq,
                t_valid_ns: now_ns + seq * 500_000_000,
                ts_c: 36.0 + 0.05 * seq as f64,
                tg_c: Some(55.0),
                distance_mm: 4.0,
            })
        })
        .collect();
    let (mut setpoint_bytes, mut stats_bytes) = (Vec::new(), Vec::new());
    let mut step = |payload: &[u8], seq: u64| {
        let reply = core
            .on_payload(payload, now_ns + seq * 500_000_000)
            .expect("an active controller answers every measurement");
        encode_into(&reply.setpoint, &mut setpoint_bytes);
        core.record(&reply, std::time::Duration::from_millis(2))
            .write_json(&mut stats_bytes);
        (reply.status, reply.iterations as usize)
    };
    // Warm-up: the window fills, the first plan and the buffers get their room.
    for (seq, p) in payloads.iter().enumerate().take(15) {
        step(p, seq as u64);
    }
    // Five windows of five steps after the warm-up; the fewest excess allocations of them
    // (as in `quietest`: the harness's thread may allocate in one window).
    let mut qp_solves = 0;
    let excess = (0..5)
        .map(|window| {
            let region = Region::new(GLOBAL);
            let mut solves = 0;
            let first = 15 + 5 * window;
            for (seq, payload) in payloads.iter().enumerate().skip(first).take(5) {
                let (status, iterations) = step(payload, seq as u64);
                assert!(
                    matches!(status, StepStatus::Converged | StepStatus::MaxIterations),
                    "{status:?}"
                );
                solves += iterations;
            }
            let st = region.change();
            qp_solves += solves;
            (st.allocations + st.reallocations) as i64 - solves as i64
        })
        .min()
        .expect("five windows");
    assert!(
        excess <= 0,
        "{excess} allocations in five controller-node steps beyond Clarabel's one per QP"
    );
    // The references step every five samples: the SQP iterated.
    assert!(qp_solves > 25, "{qp_solves} SQP iterations in 25 steps");
    assert!(!setpoint_bytes.is_empty() && stats_bytes.starts_with(b"{"));
}

fn network_hot_path() {
    let h = Horizons::default();
    let s = |min, max| SignalScaler { min, max };
    let scalers = Scalers {
        power_w: s(1.5, 8.0),
        flow_slm: s(1.0, 6.0),
        ts_c: s(25.0, 60.0),
        tg_c: Some(s(30.0, 200.0)),
        d_mm: s(2.0, 7.0),
    };
    for (hyper, linear_skip) in [(true, false), (false, false), (true, true)] {
        for preset in [Preset::C1, Preset::C3, Preset::C5] {
            let arch = appj::nn::Architecture {
                linear_skip,
                ..preset.architecture(h, hyper)
            };
            let h = arch.dims();
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
            let w = Weights::init(&arch, &mut rng);
            let theta = w.trained_theta();
            let mut pred = Network::new(&arch, w, theta, scalers);
            let x = vec![0.3; h.input_dim()];
            let p = vec![-0.5; h.context_dim()];
            let mut buf = vec![0.0; h.context_dim()];
            let d_mm = vec![4.0; h.context_dim()];
            let mut y = vec![0.0; h.output_dim()];
            let mut jf = DMatrix::zeros(h.output_dim(), 2 * h.n);
            let mut jall = DMatrix::zeros(h.output_dim(), h.input_dim());
            let n = quietest(|| {
                for _ in 0..3 {
                    pred.set_context(&p);
                    pred.set_context_physical(&d_mm, &mut buf);
                    pred.evaluate(&x);
                    pred.y_hat_physical_into(&mut y);
                    pred.evaluate_with_jacobian(&x, JacobianWrt::Future);
                    pred.output_jacobian_physical_into(&mut jf);
                    pred.evaluate_with_jacobian(&x, JacobianWrt::Full);
                    pred.output_jacobian_physical_into(&mut jall);
                }
            });
            assert_eq!(
                n, 0,
                "{preset:?} hyper={hyper} skip={linear_skip}: {n} allocations in the hot path"
            );
            assert!(y.iter().all(|v| v.is_finite()));
        }
    }
}
