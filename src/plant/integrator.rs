//! A stiff-safe integrator for the plant: the L-stable, linearly implicit Rosenbrock method ROS2
//! (Verwer, Spee, Blom and Hundsdorfer 1999) with an embedded first-order error estimate and
//! adaptive steps.
//!
//! Written by hand because the ODE crates on crates.io either carry no L-stable method with step
//! control or pull in far more than a two-state system needs; the method is a dozen lines and is
//! checked in the tests against a fine-step explicit reference.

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

/// A stiff system the integrator can step: a state derivative and its Jacobian, constant
/// over a call of [`integrate`] (the inputs are held).
pub trait StiffSystem<const N: usize> {
    /// State derivative in K/s at state `x` (K).
    fn derivative(&self, x: [f64; N]) -> [f64; N];
    /// Jacobian of [`Self::derivative`] with respect to the state, row-major, 1/s.
    fn jacobian(&self, x: [f64; N]) -> [[f64; N]; N];
    /// Solves `w · z = b` for the step's matrix `w = I − γ h J`. The default is Gaussian
    /// elimination with partial pivoting; the two-state model keeps its closed-form 2 × 2
    /// solve (Cramer's rule), so that its trajectories stay what they were bit for bit.
    fn solve(&self, w: &[[f64; N]; N], b: [f64; N]) -> [f64; N] {
        gauss_solve(w, b)
    }
}

/// Solves `w · z = b` by Gaussian elimination with partial pivoting (`w` is `I − γ h J` of a
/// well-posed step, so it is not singular).
pub fn gauss_solve<const N: usize>(w: &[[f64; N]; N], b: [f64; N]) -> [f64; N] {
    let (mut a, mut z) = (*w, b);
    for col in 0..N {
        let pivot = (col..N)
            .max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))
            .unwrap_or(col);
        a.swap(col, pivot);
        z.swap(col, pivot);
        let (top, below) = a.split_at_mut(col + 1);
        let pivot_row = &top[col];
        for (row, r) in below.iter_mut().enumerate() {
            let l = r[col] / pivot_row[col];
            for (x, p) in r[col..].iter_mut().zip(&pivot_row[col..]) {
                *x -= l * p;
            }
            z[col + 1 + row] -= l * z[col];
        }
    }
    for col in (0..N).rev() {
        let mut s = z[col];
        for (a_k, z_k) in a[col][col + 1..].iter().zip(&z[col + 1..]) {
            s -= a_k * z_k;
        }
        z[col] = s / a[col][col];
    }
    z
}

/// Integrates `dx/dt = f(x)` of a system with constant coefficients over `duration_s` seconds,
/// starting from `x` (K), and returns the state at the end.
pub fn integrate<S: StiffSystem<N>, const N: usize>(
    c: &S,
    x: [f64; N],
    duration_s: f64,
    tol: &Tolerances,
) -> ([f64; N], IntegrationStats) {
    integrate_logged(c, x, duration_s, tol, None)
}

/// [`integrate`], appending the size of each accepted step to `accepted` if given (s): the
/// steps [`replay`] takes again.
pub fn integrate_logged<S: StiffSystem<N>, const N: usize>(
    c: &S,
    mut x: [f64; N],
    duration_s: f64,
    tol: &Tolerances,
    mut accepted: Option<&mut Vec<f64>>,
) -> ([f64; N], IntegrationStats) {
    let mut stats = IntegrationStats::default();
    let mut t = 0.0;
    let mut h = tol.first_step_s.min(duration_s);
    while t < duration_s {
        h = h.min(duration_s - t);
        let (x_new, err) = ros2_step(c, x, h);
        let scale = |i: usize| tol.abs_k + tol.rel * x[i].abs().max(x_new[i].abs());
        let mut err_norm = (err[0] / scale(0)).abs();
        for (i, e) in err.iter().enumerate().skip(1) {
            err_norm = err_norm.max((e / scale(i)).abs());
        }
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
            if let Some(log) = accepted.as_deref_mut() {
                log.push(h);
            }
        } else {
            stats.rejected += 1;
        }
        h *= factor;
    }
    (x, stats)
}

/// Takes the ROS2 steps `steps` (s) from `x`, without step-size control: the same
/// integration as the [`integrate_logged`] call that chose them, for a state or an input near
/// that call's. A forward difference through the adaptive integrator can jump where a
/// perturbation flips a step's acceptance; through the replayed steps the map is smooth, which
/// is how a linearisation by differences (the oracle's) stays exact to its step.
pub fn replay<S: StiffSystem<N>, const N: usize>(
    c: &S,
    mut x: [f64; N],
    steps: &[f64],
) -> [f64; N] {
    for &h in steps {
        x = ros2_step(c, x, h).0;
    }
    x
}

/// One ROS2 step of size `h`; returns the new state and the embedded error estimate.
fn ros2_step<S: StiffSystem<N>, const N: usize>(
    c: &S,
    x: [f64; N],
    h: f64,
) -> ([f64; N], [f64; N]) {
    let j = c.jacobian(x);
    // W = I − γ h J.
    let mut w = [[0.0; N]; N];
    for r in 0..N {
        for k in 0..N {
            w[r][k] = if r == k {
                1.0 - GAMMA * h * j[r][k]
            } else {
                -GAMMA * h * j[r][k]
            };
        }
    }
    let k1 = c.solve(&w, c.derivative(x));
    let f2 = c.derivative(std::array::from_fn(|i| x[i] + h * k1[i]));
    let k2 = c.solve(&w, std::array::from_fn(|i| f2[i] - 2.0 * k1[i]));
    let x_new = std::array::from_fn(|i| x[i] + h * (1.5 * k1[i] + 0.5 * k2[i]));
    let err = std::array::from_fn(|i| 0.5 * h * (k1[i] + k2[i]));
    (x_new, err)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::plant::model::{Coefficients, Constants};
    use crate::plant::Inputs;

    /// Classical RK4 with a fixed step far below the gas time constant: an independent reference.
    pub(crate) fn rk4_reference<S: StiffSystem<N>, const N: usize>(
        c: &S,
        mut x: [f64; N],
        duration_s: f64,
    ) -> [f64; N] {
        let n = (duration_s / 2e-6).ceil() as usize;
        let h = duration_s / n as f64;
        let add = |x: [f64; N], k: [f64; N], s: f64| std::array::from_fn(|i| x[i] + s * k[i]);
        for _ in 0..n {
            let k1 = c.derivative(x);
            let k2 = c.derivative(add(x, k1, h / 2.0));
            let k3 = c.derivative(add(x, k2, h / 2.0));
            let k4 = c.derivative(add(x, k3, h));
            for i in 0..N {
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
