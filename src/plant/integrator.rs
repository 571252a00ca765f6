//! A stiff-safe integrator for the plant: the L-stable, linearly implicit Rosenbrock method ROS2
//! (Verwer, Spee, Blom and Hundsdorfer 1999) with an embedded first-order error estimate and
//! adaptive steps.
//!
//! Written by hand because the ODE crates on crates.io either carry no L-stable method with step
//! control or pull in far more than a two-state system needs; the method is a dozen lines and is
//! checked in the tests against a fine-step explicit reference.

use super::model::Coefficients;

/// γ = 1 + 1/√2 makes ROS2 L-stable: the gas temperature, which relaxes in milliseconds, is
/// damped correctly however long a step the surface temperature allows.
const GAMMA: f64 = 1.0 + std::f64::consts::FRAC_1_SQRT_2;

/// Step-size control settings of [`integrate`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tolerances {
    /// Absolute error allowed per step, K.
    pub abs_k: f64,
    /// Relative error allowed per step (of the temperature in K).
    pub rel: f64,
    /// First trial step, s. Input changes excite the millisecond gas dynamics, so each sample
    /// starts small and lets the controller grow the step.
    pub first_step_s: f64,
}

impl Default for Tolerances {
    fn default() -> Self {
        Self {
            abs_k: 1e-4,
            rel: 1e-9,
            first_step_s: 1e-5,
        }
    }
}

/// Work done by one call of [`integrate`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct IntegrationStats {
    /// Accepted steps.
    pub accepted: u32,
    /// Rejected steps.
    pub rejected: u32,
}

/// Integrates `dx/dt = f(x)` of the model with constant coefficients over `duration_s` seconds,
/// starting from `x` (K), and returns the state at the end.
pub fn integrate(
    c: &Coefficients,
    mut x: [f64; 2],
    duration_s: f64,
    tol: &Tolerances,
) -> ([f64; 2], IntegrationStats) {
    let mut stats = IntegrationStats::default();
    let mut t = 0.0;
    let mut h = tol.first_step_s.min(duration_s);
    while t < duration_s {
        h = h.min(duration_s - t);
        let (x_new, err) = ros2_step(c, x, h);
        let scale = |i: usize| tol.abs_k + tol.rel * x[i].abs().max(x_new[i].abs());
        let err_norm = (err[0] / scale(0)).abs().max((err[1] / scale(1)).abs());
        // Order-2 method with an order-1 estimate: the error scales with h², hence the 1/2.
        let factor = if err_norm > 0.0 {
            (0.9 * err_norm.powf(-0.5)).clamp(0.2, 5.0)
        } else {
            5.0
        };
        if err_norm <= 1.0 || h <= 1e-12 {
            x = x_new;
            t += h;
            stats.accepted += 1;
        } else {
            stats.rejected += 1;
        }
        h *= factor;
    }
    (x, stats)
}

/// One ROS2 step of size `h`; returns the new state and the embedded error estimate.
fn ros2_step(c: &Coefficients, x: [f64; 2], h: f64) -> ([f64; 2], [f64; 2]) {
    let j = c.jacobian(x);
    // W = I − γ h J, solved directly as a 2×2 system.
    let w = [
        [1.0 - GAMMA * h * j[0][0], -GAMMA * h * j[0][1]],
        [-GAMMA * h * j[1][0], 1.0 - GAMMA * h * j[1][1]],
    ];
    let det = w[0][0] * w[1][1] - w[0][1] * w[1][0];
    let solve = |b: [f64; 2]| {
        [
            (b[0] * w[1][1] - w[0][1] * b[1]) / det,
            (w[0][0] * b[1] - w[1][0] * b[0]) / det,
        ]
    };
    let k1 = solve(c.derivative(x));
    let f2 = c.derivative([x[0] + h * k1[0], x[1] + h * k1[1]]);
    let k2 = solve([f2[0] - 2.0 * k1[0], f2[1] - 2.0 * k1[1]]);
    let x_new = [
        x[0] + h * (1.5 * k1[0] + 0.5 * k2[0]),
        x[1] + h * (1.5 * k1[1] + 0.5 * k2[1]),
    ];
    let err = [0.5 * h * (k1[0] + k2[0]), 0.5 * h * (k1[1] + k2[1])];
    (x_new, err)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::plant::model::Constants;
    use crate::plant::Inputs;

    /// Classical RK4 with a fixed step far below the gas time constant: an independent reference.
    pub(crate) fn rk4_reference(c: &Coefficients, mut x: [f64; 2], duration_s: f64) -> [f64; 2] {
        let n = (duration_s / 2e-6).ceil() as usize;
        let h = duration_s / n as f64;
        let add = |x: [f64; 2], k: [f64; 2], s: f64| [x[0] + s * k[0], x[1] + s * k[1]];
        for _ in 0..n {
            let k1 = c.derivative(x);
            let k2 = c.derivative(add(x, k1, h / 2.0));
            let k3 = c.derivative(add(x, k2, h / 2.0));
            let k4 = c.derivative(add(x, k3, h));
            for i in 0..2 {
                x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
        }
        x
    }

    #[test]
    fn one_sample_agrees_with_fine_rk4() {
        let consts = Constants::default();
        let start = [300.0, 295.0];
        for &(p, q, d) in &[(8.0, 6.0, 2.0), (1.5, 1.0, 7.0), (5.0, 3.0, 4.0)] {
            let c = Coefficients::new(
                &consts,
                Inputs {
                    power_w: p,
                    flow_slm: q,
                },
                d,
            );
            let (x, stats) = integrate(&c, start, 0.5, &Tolerances::default());
            let reference = rk4_reference(&c, start, 0.5);
            for i in 0..2 {
                assert!(
                    (x[i] - reference[i]).abs() < 1e-4,
                    "state {i}: ROS2 {} vs RK4 {} at {p} W {q} slm {d} mm",
                    x[i],
                    reference[i]
                );
            }
            assert!(stats.accepted < 2000, "too many steps: {stats:?}");
        }
    }
}
