//! The predictor's hot path (set_context, evaluate, evaluate_with_jacobian and the physical
//! Jacobian) allocates nothing: a counting global allocator proves it. Kept in its own test
//! binary so no other test runs (and allocates) in the same process.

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

#[test]
fn hot_path_does_not_allocate() {
    let h = Horizons::default();
    let s = |min, max| SignalScaler { min, max };
    let scalers = Scalers {
        power_w: s(1.5, 8.0),
        flow_slm: s(1.0, 6.0),
        ts_c: s(25.0, 60.0),
        tg_c: s(30.0, 200.0),
        d_mm: s(2.0, 7.0),
    };
    for hyper in [true, false] {
        for preset in [Preset::C1, Preset::C3, Preset::C5] {
            let arch = preset.architecture(h, hyper);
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
            // The allocator counts the whole process, so a stray allocation by the test
            // harness's own thread can land in a region. The hot path is deterministic: if it
            // allocated, every repetition would, so the quietest of five regions is its count.
            let n = (0..5)
                .map(|_| {
                    let region = Region::new(GLOBAL);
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
                    let st = region.change();
                    st.allocations + st.reallocations
                })
                .min()
                .expect("five regions");
            assert_eq!(
                n, 0,
                "{preset:?} hyper={hyper}: {n} allocations in the hot path"
            );
            assert!(y.iter().all(|v| v.is_finite()));
        }
    }
}
