//! The two-state APPJ model of `shared/docs/plant-model.md` (Gidon, Bonzanini, Mesbah):
//! constants, the algebraic relations that hold while the inputs are constant, the state
//! derivative, its Jacobian and the closed-form steady state.
//!
//! Everything here is in SI units with temperatures in kelvin; [`KELVIN_OFFSET`] converts to the
//! °C reported outside, with the source model's 273 (not 273.15) so the published check points
//! hold.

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
            let jac = c.jacobian(x);
            for j in 0..2 {
                let h = 1e-4;
                let mut xp = x;
                let mut xm = x;
                xp[j] += h;
                xm[j] -= h;
                let (fp, fm) = (c.derivative(xp), c.derivative(xm));
                for i in 0..2 {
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
    }

    #[test]
    fn equilibrium_is_a_root_of_the_derivative() {
        let c = coefficients(4.0, 3.0, 5.0);
        let f = c.derivative(c.equilibrium());
        assert!(f[0].abs() < 1e-6 && f[1].abs() < 1e-9, "{f:?}");
    }
}
