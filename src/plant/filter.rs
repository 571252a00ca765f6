//! An extended Kalman filter on a plant's whole state: the gas's and the surface's
//! temperatures, the slow modes, a lagging actuator's delivered inputs and the commands waiting
//! out a dead time ([`Plant::state_vector`]), plus a bias on the measured Ts.
//!
//! It is how a known plant model predicts from measurements: a correction of the output alone
//! (the error at the last measurement added to every future sample) treats a wrong slow mode as
//! a constant offset, so a prediction after a step carries the wrong part of the error for tens
//! of seconds; the filter moves the state that explains the error. Each sample's linearisation
//! is differenced through that sample's integration steps replayed ([`Plant::advance_logged`]),
//! the derivative the oracle chains too.

use super::{Inputs, Plant, PlantError};
use nalgebra::{DMatrix, DVector};

/// The filter's noise levels: how much each part of the state may move in a sample that the
/// model does not explain, and how noisy the measurement is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FilterNoise {
    /// Standard deviation of the gas's and the surface's temperatures' unexplained change per
    /// sample, K.
    pub fast_k: f64,
    /// Standard deviation of the bulk's and the holder's unexplained change per sample, K.
    pub slow_k: f64,
    /// Standard deviation of the Ts bias's change per sample (a random walk), °C.
    pub bias_c: f64,
    /// Standard deviation of the Ts measurement, °C.
    pub measurement_c: f64,
}

impl Default for FilterNoise {
    /// The recordings' camera noise (about 0.08 °C a sample); the states' and the bias's
    /// levels as measured best among a few tried on the lab's recordings (docs/real-jet.md,
    /// "The calibrated plant with a state estimate"): a bias that moves fast and states that
    /// move little, so that the filter explains a lasting error by the slow modes and a
    /// sudden one by the bias.
    fn default() -> Self {
        Self {
            fast_k: 0.02,
            slow_k: 0.02,
            bias_c: 0.1,
            measurement_c: 0.08,
        }
    }
}

/// Initial standard deviations: the start state is a guess from one measured Ts, right to a
/// kelvin in the fast states and a few in the slow ones.
const START_FAST_K: f64 = 1.0;
const START_SLOW_K: f64 = 3.0;
const START_BIAS_C: f64 = 0.5;

/// Perturbation of a state entry for its column of the one-sample Jacobian (K, W or slm):
/// large against the replayed integration's rounding, small against its curvature.
const DIFF_STEP: f64 = 1e-4;

/// The filter's estimate: the plant in its estimated state, the Ts bias and their covariance.
#[derive(Debug, Clone)]
pub struct PlantFilter {
    plant: Plant,
    bias_c: f64,
    /// Covariance of (state vector, bias), in the state vector's units and °C.
    cov: DMatrix<f64>,
    noise: FilterNoise,
}

impl PlantFilter {
    /// A filter starting from `plant`'s state with the start's uncertainty, no bias.
    pub fn new(plant: Plant, noise: FilterNoise) -> Self {
        let slow_modes = plant.model.bulk.is_on();
        let n = plant.state_vector().len();
        let mut cov = DMatrix::zeros(n + 1, n + 1);
        for i in 0..n {
            cov[(i, i)] = match role(i, slow_modes) {
                Role::Fast => START_FAST_K.powi(2),
                Role::Slow => START_SLOW_K.powi(2),
                Role::Known => 0.0,
            };
        }
        cov[(n, n)] = START_BIAS_C.powi(2);
        Self {
            plant,
            bias_c: 0.0,
            cov,
            noise,
        }
    }

    /// The estimated Ts now, °C (the plant's Ts with the bias).
    pub fn ts_c(&self) -> f64 {
        self.plant.outputs().ts_c + self.bias_c
    }

    /// The estimated Ts bias, °C.
    pub fn bias_c(&self) -> f64 {
        self.bias_c
    }

    /// The plant in its estimated state.
    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// The covariance of (state vector, bias).
    pub fn covariance(&self) -> &DMatrix<f64> {
        &self.cov
    }

    /// Moves the estimate one sample on: the command `u` held for `duration_s` at `d_mm`.
    /// On an error (an input the plant refuses) the estimate is unchanged.
    pub fn predict(&mut self, u: Inputs, d_mm: f64, duration_s: f64) -> Result<(), PlantError> {
        let x = self.plant.state_vector();
        let mut next = self.plant.clone();
        let (_, log) = next.advance_logged(u, d_mm, duration_s)?;
        let x_next = next.state_vector();
        let (n, m) = (x.len(), x_next.len());
        // The Jacobian of (state, bias) → (next state, bias).
        let mut f = DMatrix::zeros(m + 1, n + 1);
        for i in 0..n {
            let mut xi = x.clone();
            xi[i] += DIFF_STEP;
            let mut p = self.plant.with_state_vector(&xi);
            p.advance_replayed(u, d_mm, duration_s, &log)?;
            for (r, (a, b)) in p.state_vector().iter().zip(&x_next).enumerate() {
                f[(r, i)] = (a - b) / DIFF_STEP;
            }
        }
        f[(m, n)] = 1.0;
        let mut cov = &f * &self.cov * f.transpose();
        for r in 0..m {
            cov[(r, r)] += match role(r, self.plant.model.bulk.is_on()) {
                Role::Fast => self.noise.fast_k.powi(2),
                Role::Slow => self.noise.slow_k.powi(2),
                Role::Known => 0.0,
            };
        }
        cov[(m, m)] += self.noise.bias_c.powi(2);
        self.plant = next;
        self.cov = cov;
        Ok(())
    }

    /// Corrects the estimate by a measured Ts, °C (Joseph's form, which keeps the covariance
    /// symmetric and positive). A measurement that is not finite changes nothing.
    pub fn update(&mut self, ts_measured_c: f64) {
        if !ts_measured_c.is_finite() {
            return;
        }
        let n = self.cov.nrows() - 1;
        // Ts = surface temperature − 273.15 + offset + bias.
        let mut h = DVector::zeros(n + 1);
        h[1] = 1.0;
        h[n] = 1.0;
        let ph = &self.cov * &h;
        let s = h.dot(&ph) + self.noise.measurement_c.powi(2);
        let gain = ph / s;
        let innovation = ts_measured_c - self.ts_c();
        let mut x = self.plant.state_vector();
        for (xi, g) in x.iter_mut().zip(gain.iter()) {
            *xi += g * innovation;
        }
        self.bias_c += gain[n] * innovation;
        self.plant = self.plant.with_state_vector(&x);
        let i_kh = DMatrix::identity(n + 1, n + 1) - &gain * h.transpose();
        self.cov = &i_kh * &self.cov * i_kh.transpose()
            + &gain * gain.transpose() * self.noise.measurement_c.powi(2);
    }

    /// Ts (°C, bias included) after each command of `inputs` in turn, each held for
    /// `duration_s` at its distance, from the estimate now; the estimate is unchanged.
    pub fn forecast(
        &self,
        inputs: impl IntoIterator<Item = (Inputs, f64)>,
        duration_s: f64,
    ) -> Result<Vec<f64>, PlantError> {
        let mut plant = self.plant.clone();
        inputs
            .into_iter()
            .map(|(u, d_mm)| Ok(plant.advance(u, d_mm, duration_s)?.ts_c + self.bias_c))
            .collect()
    }
}

/// What an entry of the state vector is, for its noise.
enum Role {
    /// The gas's or the surface's temperature.
    Fast,
    /// The bulk's or the holder's temperature.
    Slow,
    /// A delivered input or a waiting command: known from the commands sent.
    Known,
}

fn role(i: usize, slow_modes: bool) -> Role {
    match i {
        0 | 1 => Role::Fast,
        2 | 3 if slow_modes => Role::Slow,
        _ => Role::Known,
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::u;
    use super::*;
    use crate::plant::PlantModel;

    /// A plant with slow modes, a dead time and a lag, as the calibrated jets have.
    fn slow_jet() -> PlantModel {
        let mut m = PlantModel::from_toml(
            include_str!("../../configs/plants/calibrated/mesbah-2022.toml"),
            "mesbah-2022.toml",
        )
        .expect("the shipped variant parses");
        m.actuator_lag_s = 0.3;
        m
    }

    #[test]
    fn without_noise_or_error_the_filter_follows_the_plant() {
        let model = slow_jet();
        let mut truth = Plant::new(&model, u(2.5, 5.0), 4.0).unwrap();
        let mut filter = PlantFilter::new(truth.clone(), FilterNoise::default());
        for k in 0..200 {
            let cmd = u(if (k / 40) % 2 == 0 { 3.0 } else { 1.8 }, 5.0);
            let y = truth.advance(cmd, 4.0, 0.5).unwrap().ts_c;
            filter.predict(cmd, 4.0, 0.5).unwrap();
            filter.update(y);
            assert!((filter.ts_c() - y).abs() < 1e-6, "sample {k}");
        }
    }

    #[test]
    fn the_filter_finds_a_cold_bulk_that_a_bias_would_mistake_for_an_offset() {
        // The truth's slow modes are 4 K colder than the filter's start; after a while the
        // filter's 20-sample forecast is near the truth's, where holding the error as a bias
        // (the start's plant plus the error now) is not.
        let model = slow_jet();
        let start = Plant::new(&model, u(2.5, 5.0), 4.0).unwrap();
        let mut x = start.state_vector();
        x[2] -= 4.0;
        x[3] -= 4.0;
        let mut truth = start.with_state_vector(&x);
        let mut filter = PlantFilter::new(start.clone(), FilterNoise::default());
        let mut open = start;
        let cmd = |k: usize| u(if (k / 30) % 2 == 0 { 2.8 } else { 1.6 }, 5.0);
        for k in 0..240 {
            let y = truth.advance(cmd(k), 4.0, 0.5).unwrap().ts_c;
            open.advance(cmd(k), 4.0, 0.5).unwrap();
            filter.predict(cmd(k), 4.0, 0.5).unwrap();
            filter.update(y);
        }
        let ahead: Vec<(Inputs, f64)> = (240..260).map(|k| (cmd(k), 4.0)).collect();
        let want = {
            let mut t = truth.clone();
            ahead
                .iter()
                .map(|&(c, d)| t.advance(c, d, 0.5).unwrap().ts_c)
                .collect::<Vec<_>>()
        };
        let got = filter.forecast(ahead.iter().copied(), 0.5).unwrap();
        let bias = truth.outputs().ts_c - open.outputs().ts_c;
        let biased = {
            let mut o = open.clone();
            ahead
                .iter()
                .map(|&(c, d)| o.advance(c, d, 0.5).unwrap().ts_c + bias)
                .collect::<Vec<_>>()
        };
        let err = |p: &[f64]| {
            p.iter()
                .zip(&want)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max)
        };
        assert!(err(&got) < 0.05, "filter {}", err(&got));
        assert!(err(&biased) > 2.0 * err(&got), "bias {}", err(&biased));
    }

    #[test]
    fn a_measurement_that_is_not_finite_changes_nothing() {
        let plant = Plant::new(&slow_jet(), u(2.5, 5.0), 4.0).unwrap();
        let mut filter = PlantFilter::new(plant, FilterNoise::default());
        let before = (filter.ts_c(), filter.covariance().clone());
        filter.update(f64::NAN);
        assert_eq!((filter.ts_c(), filter.covariance().clone()), before);
        assert!(filter.predict(u(2.0, f64::NAN), 4.0, 0.5).is_err());
        assert_eq!((filter.ts_c(), filter.covariance().clone()), before);
    }
}
