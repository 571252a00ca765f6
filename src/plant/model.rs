//! The two-state APPJ model of `shared/docs/plant-model.md` (Gidon, Bonzanini, Mesbah):
//! constants, the algebraic relations that hold while the inputs are constant, the state
//! derivative, its Jacobian and the closed-form steady state; and what a real jet adds to it,
//! each off unless a plant variant turns it on: slow modes of the substrate and its holder (more
//! states, [`SlowCoefficients`]) and a smooth saturation of the delivered power ([`PowerSaturation`]).
//!
//! Everything here is in SI units with temperatures in kelvin; [`KELVIN_OFFSET`] converts to the
//! °C reported outside, with the source model's 273 (not 273.15) so the published check points
//! hold.

use super::integrator::StiffSystem;
use super::{Inputs, Outputs};

/// Offset between kelvin and the °C the model reports (the source code uses 273, not 273.15).
pub const KELVIN_OFFSET: f64 = 273.0;

/// Physical constants of the jet and the substrate (plant-model.md, "Constants").
#[derive(Debug, Clone, Copy, PartialEq)]
#[allow(non_snake_case)]
pub struct Constants {
    /// Heat capacity of the gas, J/(kg K).
    pub cp: f64,
    /// Molar mass used by the source code, kg/mol (the model's calibration).
    pub Mw: f64,
    /// Substrate (glass) density, kg/m³.
    pub rho_s: f64,
    /// Substrate heat capacity, J/(kg K).
    pub cp_s: f64,
    /// Substrate conductivity, W/(m K).
    pub k_s: f64,
    /// Substrate thickness, m.
    pub d_s: f64,
    /// Jet radius, m.
    pub r: f64,
    /// Ambient temperature, K.
    pub T_inf: f64,
    /// Gas constant, J/(mol K).
    pub R: f64,
    /// Pressure, Pa.
    pub P_atm: f64,
    /// Gas-heating profile constant (dimensionless).
    pub e1: f64,
    /// Gas-heating constant (dimensionless).
    pub H_I: f64,
    /// Plasma length, m.
    pub L_p: f64,
    /// Power-coupling efficiency at zero distance, η = eta_base + eta_gain · dsep / 4 mm
    /// (dimensionless).
    pub eta_base: f64,
    /// Growth of the power-coupling efficiency per 4 mm of distance (dimensionless).
    pub eta_gain: f64,
}

impl Default for Constants {
    fn default() -> Self {
        Self {
            cp: 5193.1,
            Mw: 4.948e-3,
            rho_s: 2800.0,
            cp_s: 795.0,
            k_s: 1.43,
            d_s: 0.2e-3,
            r: 1.5e-3,
            T_inf: 293.0,
            R: 8.314,
            P_atm: 101.3e3,
            e1: 0.9,
            H_I: 1.6,
            L_p: 0.01,
            eta_base: 0.4,
            eta_gain: 0.07,
        }
    }
}

/// The coefficients of the two state equations for one constant input and distance.
///
/// With them the model reads
/// `dT1/dt = T1 · (a_in (T_in − T1) − a_loss (T1 − T∞))` (the `T1` factor comes from the gas
/// density ρ1 = P·Mw/(R·T1)) and `dTs/dt = b_gs (T1 − Ts) − b_loss (Ts − T∞)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coefficients {
    /// Inlet gas temperature after plasma heating, K.
    pub t_in: f64,
    /// Convective inflow coefficient of the gas equation, 1/(K s).
    pub a_in: f64,
    /// Radial heat-loss coefficient of the gas equation, 1/(K s).
    pub a_loss: f64,
    /// Gas-to-surface transfer coefficient of the surface equation, 1/s.
    pub b_gs: f64,
    /// Conduction-loss coefficient of the surface equation, 1/s.
    pub b_loss: f64,
    /// Ambient temperature, K.
    pub t_inf: f64,
}

impl Coefficients {
    /// Evaluates the algebraic relations of plant-model.md for inputs `u` at distance `d_mm`.
    ///
    /// Requires `u.flow_slm > 0` and `d_mm > 0`; the caller validates.
    pub fn new(c: &Constants, u: Inputs, d_mm: f64) -> Self {
        let dsep = d_mm * 1e-3;
        let ac = std::f64::consts::PI * c.r * c.r;
        let eta = c.eta_base + c.eta_gain * dsep / 4e-3;
        let rho_in = c.P_atm * c.Mw / (c.R * c.T_inf);
        let v = u.flow_slm * (1.0 / 60.0) * 1e-3 * (c.T_inf / 273.0) / ac;
        let pow_density = eta * u.power_w / (ac * c.L_p);
        let sqrt_v = v.sqrt();
        let a = c.H_I * c.L_p * sqrt_v / (rho_in * v * c.cp * c.r);
        let profile = (1.0 - c.e1) + (2.0 * c.e1 - 1.0) * (-a).exp() - c.e1 * (-2.0 * a).exp();
        let t_in = c.T_inf + (c.r * pow_density / (c.H_I * sqrt_v)) * profile;
        let u_h = 1.83 * sqrt_v;
        let h_gs = 50.0 * v.powf(0.8);
        // ρ1 cp dsep Ac = (P Mw / (R T1)) cp dsep Ac =: gas_capacity / T1.
        let gas_capacity = c.P_atm * c.Mw / c.R * c.cp * dsep * ac;
        let surface_capacity = c.rho_s * c.cp_s * ac * c.d_s;
        Self {
            t_in,
            a_in: rho_in * v * c.cp * ac / gas_capacity,
            a_loss: u_h * dsep * 2.0 * std::f64::consts::PI * c.r / gas_capacity,
            b_gs: ac * h_gs / surface_capacity,
            b_loss: 2.0 * std::f64::consts::PI * c.d_s * c.k_s / surface_capacity,
            t_inf: c.T_inf,
        }
    }

    /// State derivative `[dT1/dt, dTs/dt]` in K/s at state `x = [T1, Ts]` (K).
    pub fn derivative(&self, x: [f64; 2]) -> [f64; 2] {
        let [t1, ts] = x;
        [
            t1 * (self.a_in * (self.t_in - t1) - self.a_loss * (t1 - self.t_inf)),
            self.b_gs * (t1 - ts) - self.b_loss * (ts - self.t_inf),
        ]
    }

    /// Jacobian of [`Self::derivative`] with respect to the state, row-major, 1/s.
    pub fn jacobian(&self, x: [f64; 2]) -> [[f64; 2]; 2] {
        let t1 = x[0];
        let g = self.a_in * (self.t_in - t1) - self.a_loss * (t1 - self.t_inf);
        [
            [g - t1 * (self.a_in + self.a_loss), 0.0],
            [self.b_gs, -(self.b_gs + self.b_loss)],
        ]
    }

    /// The equilibrium state `[T1, Ts]` in K: both derivatives vanish.
    pub fn equilibrium(&self) -> [f64; 2] {
        let t1 = (self.a_in * self.t_in + self.a_loss * self.t_inf) / (self.a_in + self.a_loss);
        let ts = (self.b_gs * t1 + self.b_loss * self.t_inf) / (self.b_gs + self.b_loss);
        [t1, ts]
    }
}

impl StiffSystem<2> for Coefficients {
    fn derivative(&self, x: [f64; 2]) -> [f64; 2] {
        Coefficients::derivative(self, x)
    }

    fn jacobian(&self, x: [f64; 2]) -> [[f64; 2]; 2] {
        Coefficients::jacobian(self, x)
    }

    /// Cramer's rule, the model's solve since it was written (see the trait).
    fn solve(&self, w: &[[f64; 2]; 2], b: [f64; 2]) -> [f64; 2] {
        let det = w[0][0] * w[1][1] - w[0][1] * w[1][0];
        [
            (b[0] * w[1][1] - w[0][1] * b[1]) / det,
            (w[0][0] * b[1] - w[1][0] * b[0]) / det,
        ]
    }
}

/// The flow at which the bulk mode's gain and the saturation power are given, slm (the middle
/// of the 1.5–7.5 slm the lab's jet is run at).
pub const REFERENCE_FLOW_SLM: f64 = 4.0;

/// A slow thermal mode: the bulk of the substrate under the surface spot (temperature Tb), or
/// the holder the substrate sits on (Th). The surface conducts its loss into the bulk (instead
/// of the ambient), the bulk into the holder (or the ambient when there is no holder mode), the
/// holder into the ambient; and the jet heats each of them directly with a share of its power:
///
/// - `τ_b · dTb/dt = Th + k_b · P · (q / 4 slm)^(−e_b) − Tb` (Th = T∞ without a holder mode),
/// - `τ_h · dTh/dt = T∞ + k_h · P · (q / 4 slm)^(−e_h) − Th`,
/// - and the surface equation's loss term becomes `b_loss (Ts − Tb)`,
///
/// with P the delivered power (W) and q the flow (slm). At steady state the holder sits
/// `k_h P (q/4)^(−e_h)` kelvin above the ambient and the bulk `k_b P (q/4)^(−e_b)` above the
/// holder; the surface carries the share `b_loss / (b_gs + b_loss)` of the bulk's rise on top
/// of its own fast response, and that part of a step of Ts arrives with the slow time
/// constants ([`SlowCoefficients::slow_share`]). Why this form: on the lab's recordings the slow
/// part of a step depends on the flow otherwise than the fast part (which falls with it), as
/// a substrate heated by the plume's whole enthalpy (spreading over it) would, and a bulk fed
/// by the surface alone cannot; the holder is the second, slower mode (minutes) that a jet
/// lit from cold shows over its first quarter of an hour.
///
/// `tau_s = 0` (the default) turns a mode off; with both off the model is the two-state DAE.
/// A holder mode needs the bulk mode.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SlowMode {
    /// Time constant, s (0: no such mode).
    pub tau_s: f64,
    /// Steady-state rise per watt of delivered power at 4 slm, K/W (over the holder for the
    /// bulk, over the ambient for the holder).
    pub k_per_w: f64,
    /// How the gain falls with the flow: the exponent e of `(q / 4 slm)^(−e)`
    /// (dimensionless; 0: independent of the flow).
    pub flow_exponent: f64,
}

impl SlowMode {
    /// Whether the mode is on.
    pub fn is_on(&self) -> bool {
        self.tau_s > 0.0
    }

    /// The steady-state rise this mode adds for delivered inputs `u`, K.
    pub fn rise_k(&self, u: Inputs) -> f64 {
        self.k_per_w * (u.flow_slm / REFERENCE_FLOW_SLM).powf(-self.flow_exponent) * u.power_w
    }
}

/// The coefficients of the model with its slow modes, states `[T1, Ts, Tb, Th]` (gas,
/// surface, bulk, holder), for one constant input and distance. Without a holder mode Th stays
/// at the ambient (its derivative is zero).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SlowCoefficients {
    /// The gas and surface equations' coefficients (the surface loses to Tb, not to T∞).
    pub fast: Coefficients,
    /// Time constant of the bulk, s.
    pub bulk_tau_s: f64,
    /// The bulk's steady rise over the holder at this input, K.
    pub bulk_rise_k: f64,
    /// Time constant of the holder, s (0: no holder mode).
    pub holder_tau_s: f64,
    /// The temperature the holder relaxes to at this input, K.
    pub holder_target_k: f64,
}

impl SlowCoefficients {
    /// The coefficients for delivered inputs `u` at distance `d_mm` (the caller validates, as
    /// for [`Coefficients::new`]; `bulk` must be on).
    pub fn new(c: &Constants, bulk: &SlowMode, holder: &SlowMode, u: Inputs, d_mm: f64) -> Self {
        let (holder_tau_s, holder_target_k) = if holder.is_on() {
            (holder.tau_s, c.T_inf + holder.rise_k(u))
        } else {
            (0.0, c.T_inf)
        };
        Self {
            fast: Coefficients::new(c, u, d_mm),
            bulk_tau_s: bulk.tau_s,
            bulk_rise_k: bulk.rise_k(u),
            holder_tau_s,
            holder_target_k,
        }
    }

    /// The equilibrium state `[T1, Ts, Tb, Th]` in K.
    pub fn equilibrium(&self) -> [f64; 4] {
        let f = &self.fast;
        let t1 = f.equilibrium()[0];
        let th = self.holder_target_k;
        let tb = th + self.bulk_rise_k;
        let ts = (f.b_gs * t1 + f.b_loss * tb) / (f.b_gs + f.b_loss);
        [t1, ts, tb, th]
    }

    /// The share of the steady-state rise of Ts over the ambient that the slow modes carry,
    /// that is the fraction of a step of Ts from rest that arrives with their time constants
    /// (dimensionless, 0–1).
    pub fn slow_share(&self) -> f64 {
        let f = &self.fast;
        let [_, ts, tb, _] = self.equilibrium();
        let rise = ts - f.t_inf;
        if rise.abs() < 1e-12 {
            return 0.0;
        }
        f.b_loss / (f.b_gs + f.b_loss) * (tb - f.t_inf) / rise
    }
}

impl StiffSystem<4> for SlowCoefficients {
    fn derivative(&self, x: [f64; 4]) -> [f64; 4] {
        let f = &self.fast;
        let [t1, ts, tb, th] = x;
        let holder = if self.holder_tau_s > 0.0 {
            (self.holder_target_k - th) / self.holder_tau_s
        } else {
            0.0
        };
        [
            t1 * (f.a_in * (f.t_in - t1) - f.a_loss * (t1 - f.t_inf)),
            f.b_gs * (t1 - ts) - f.b_loss * (ts - tb),
            (th + self.bulk_rise_k - tb) / self.bulk_tau_s,
            holder,
        ]
    }

    fn jacobian(&self, x: [f64; 4]) -> [[f64; 4]; 4] {
        let f = &self.fast;
        let j = f.jacobian([x[0], x[1]]);
        let tb = 1.0 / self.bulk_tau_s;
        let th = if self.holder_tau_s > 0.0 {
            -1.0 / self.holder_tau_s
        } else {
            0.0
        };
        [
            [j[0][0], 0.0, 0.0, 0.0],
            [f.b_gs, -(f.b_gs + f.b_loss), f.b_loss, 0.0],
            [0.0, 0.0, -tb, tb],
            [0.0, 0.0, 0.0, th],
        ]
    }
}

/// A smooth limit of the delivered power: the lab's firmware runs its own power loop on the
/// applied voltage, and above a power that its voltage limit allows the setpoint no longer
/// raises what the jet gets.
///
/// `P = smin(P_cmd, P_sat) = P_sat − w · ln(1 + e^((P_sat − P_cmd) / w))`, with
/// `P_sat = power_w + slope_w_per_slm · (q − 4 slm)` (the plasma's resistance, and so the
/// power at the voltage limit, changes with the flow) and `w` the width of the bend, W: P
/// follows the command `w` or more below `P_sat` (P_cmd − P < w · e^(−1)) and never exceeds
/// `P_sat`; it is smooth and increasing in the command, so a fit has gradients everywhere.
///
/// `power_w = 0` (the default) turns it off: the jet gets the command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PowerSaturation {
    /// The saturation power at 4 slm, W (0: no saturation).
    pub power_w: f64,
    /// Change of the saturation power per slm of flow, W/slm.
    pub slope_w_per_slm: f64,
    /// Width of the bend, W (> 0).
    pub width_w: f64,
}

impl Default for PowerSaturation {
    fn default() -> Self {
        Self {
            power_w: 0.0,
            slope_w_per_slm: 0.0,
            width_w: 0.1,
        }
    }
}

impl PowerSaturation {
    /// Whether the saturation is on.
    pub fn is_on(&self) -> bool {
        self.power_w > 0.0
    }

    /// The saturation power at flow `flow_slm`, W.
    pub fn limit_w(&self, flow_slm: f64) -> f64 {
        self.power_w + self.slope_w_per_slm * (flow_slm - REFERENCE_FLOW_SLM)
    }

    /// The delivered inputs for the commanded `u`: the power limited smoothly, the flow as
    /// commanded (`u` itself when the saturation is off).
    pub fn apply(&self, u: Inputs) -> Inputs {
        if !self.is_on() {
            return u;
        }
        let limit = self.limit_w(u.flow_slm);
        let x = (limit - u.power_w) / self.width_w;
        // softplus(x) = ln(1 + e^x), without overflow.
        let softplus = x.max(0.0) + (-x.abs()).exp().ln_1p();
        Inputs {
            power_w: limit - self.width_w * softplus,
            flow_slm: u.flow_slm,
        }
    }
}

/// Converts a state `[T1, Ts]` in K to the reported outputs in °C.
pub fn outputs_of(x: [f64; 2]) -> Outputs {
    Outputs {
        ts_c: x[1] - KELVIN_OFFSET,
        tg_c: x[0] - KELVIN_OFFSET,
    }
}

/// Converts reported outputs in °C back to the state `[T1, Ts]` in K.
pub fn state_of(y: Outputs) -> [f64; 2] {
    [y.tg_c + KELVIN_OFFSET, y.ts_c + KELVIN_OFFSET]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn coefficients(p: f64, q: f64, d: f64) -> Coefficients {
        Coefficients::new(
            &Constants::default(),
            Inputs {
                power_w: p,
                flow_slm: q,
            },
            d,
        )
    }

    #[test]
    fn jacobian_matches_central_differences() {
        for &(p, q, d, x) in &[
            (3.0, 1.0, 4.0, [340.0, 310.0]),
            (8.0, 6.0, 7.0, [420.0, 330.0]),
            (1.5, 2.5, 2.0, [300.0, 296.0]),
        ] {
            let c = coefficients(p, q, d);
            assert_jacobian_matches(|x| c.derivative(x), c.jacobian(x), x);
        }
    }

    /// `jac` against central differences of `f` at `x` (step 1e-4 K, relative 1e-6).
    fn assert_jacobian_matches<const N: usize>(
        f: impl Fn([f64; N]) -> [f64; N],
        jac: [[f64; N]; N],
        x: [f64; N],
    ) {
        for j in 0..N {
            let h = 1e-4;
            let (mut xp, mut xm) = (x, x);
            xp[j] += h;
            xm[j] -= h;
            let (fp, fm) = (f(xp), f(xm));
            for i in 0..N {
                let fd = (fp[i] - fm[i]) / (2.0 * h);
                let scale = fd.abs().max(1.0);
                assert!(
                    (jac[i][j] - fd).abs() / scale < 1e-6,
                    "J[{i}][{j}] = {} but finite difference {fd}",
                    jac[i][j]
                );
            }
        }
    }

    #[test]
    fn equilibrium_is_a_root_of_the_derivative() {
        let c = coefficients(4.0, 3.0, 5.0);
        let f = c.derivative(c.equilibrium());
        assert!(f[0].abs() < 1e-6 && f[1].abs() < 1e-9, "{f:?}");
    }

    fn slow(tau_s: f64, k_per_w: f64, flow_exponent: f64) -> SlowMode {
        SlowMode {
            tau_s,
            k_per_w,
            flow_exponent,
        }
    }

    #[test]
    fn slow_jacobian_matches_central_differences() {
        for holder in [slow(0.0, 0.0, 0.0), slow(300.0, 1.5, -0.5)] {
            for &(p, q, d, x) in &[
                (3.0, 1.0, 4.0, [340.0, 310.0, 300.0, 295.0]),
                (8.0, 6.0, 7.0, [420.0, 330.0, 320.0, 310.0]),
            ] {
                let c = SlowCoefficients::new(
                    &Constants::default(),
                    &slow(30.0, 4.0, 0.2),
                    &holder,
                    Inputs {
                        power_w: p,
                        flow_slm: q,
                    },
                    d,
                );
                assert_jacobian_matches(|x| c.derivative(x), StiffSystem::jacobian(&c, x), x);
                let f = c.derivative(c.equilibrium());
                assert!(f.iter().all(|v| v.abs() < 1e-6), "{f:?}");
            }
        }
    }

    #[test]
    fn gaussian_elimination_solves_what_cramer_solves() {
        let w = [[3.0, 0.5, 0.0], [1.0, -2.0, 0.25], [0.0, 4.0, 1.5]];
        let b = [1.0, 2.0, -3.0];
        let z = crate::plant::integrator::gauss_solve(&w, b);
        for r in 0..3 {
            let lhs: f64 = (0..3).map(|k| w[r][k] * z[k]).sum();
            assert!((lhs - b[r]).abs() < 1e-12, "row {r}: {lhs} vs {}", b[r]);
        }
        let c = coefficients(3.0, 2.0, 4.0);
        let w2 = [[2.0, 0.0], [0.5, 1.5]];
        let (zc, zg) = (
            StiffSystem::solve(&c, &w2, [1.0, 1.0]),
            crate::plant::integrator::gauss_solve(&w2, [1.0, 1.0]),
        );
        assert!((zc[0] - zg[0]).abs() < 1e-15 && (zc[1] - zg[1]).abs() < 1e-15);
    }

    /// The saturation: the identity when off; smooth, increasing, below the limit and close to
    /// the command well below it; its derivative in the command (a logistic) matches central
    /// differences.
    #[test]
    fn power_saturation_is_smooth_monotone_and_bounded() {
        let u = |p: f64, q: f64| Inputs {
            power_w: p,
            flow_slm: q,
        };
        let off = PowerSaturation::default();
        assert_eq!(off.apply(u(7.3, 2.0)), u(7.3, 2.0));
        let sat = PowerSaturation {
            power_w: 2.8,
            slope_w_per_slm: 0.1,
            width_w: 0.1,
        };
        for q in [1.5, 4.0, 7.5] {
            let limit = sat.limit_w(q);
            let mut last = f64::NEG_INFINITY;
            for i in 0..=800 {
                let p = i as f64 * 0.01;
                let del = sat.apply(u(p, q)).power_w;
                // Strictly increasing until the bend is spent, then equal to the limit in f64.
                let rising = p < limit + 1.0;
                assert!(
                    del <= limit && (del > last || (!rising && del >= last)),
                    "{p} W at {q} slm: {del} after {last}"
                );
                last = del;
                let h = 1e-5;
                let fd =
                    (sat.apply(u(p + h, q)).power_w - sat.apply(u(p - h, q)).power_w) / (2.0 * h);
                let exact = 1.0 / (1.0 + ((p - limit) / sat.width_w).exp());
                assert!((fd - exact).abs() < 1e-6, "slope at {p} W: {fd} vs {exact}");
            }
            assert!((sat.apply(u(limit - 1.0, q)).power_w - (limit - 1.0)).abs() < 1e-4);
            assert!((sat.apply(u(limit + 2.0, q)).power_w - limit).abs() < 1e-8);
            assert_eq!(sat.apply(u(3.0, q)).flow_slm, q);
        }
        assert!((sat.limit_w(6.0) - 3.0).abs() < 1e-12);
    }
}
