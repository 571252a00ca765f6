//! System identification for the MPC baseline: an LTI model from one recorded input/output
//! sequence by PO-MOESP subspace identification, a steady-state (optionally offset-free) Kalman
//! filter, and the stacked prediction matrices of MPC.
//!
//! Conventions (the project's sampling): row k of a record holds u(k), the input held over
//! interval k, and y(k), the output measured at the *end* of interval k; hence D ≠ 0 in general.
//! Inputs and outputs are in physical units (W, slm, °C); models work in deviation variables
//! around an operating point (u₀, y₀), by default the means of the identification record.
//!
//! - [`identify`] with [`SubspaceSettings`] → [`Identified`] (model, singular values, order,
//!   initial state, innovation gain K and covariance);
//! - [`StateSpace`]: the model, its Markov parameters and simulation;
//! - [`KalmanFilter`]: steady-state predictor from a gain or from noise covariances
//!   ([`NoiseCovariances`], [`solve_filter_riccati`]), optionally offset-free with an output
//!   disturbance state;
//! - [`PredictionMatrices`]: Y = Φ x̂ + Γ U + offset over a horizon.
//!
//! Why PO-MOESP is explained at [`identify`].

mod error;
mod kalman;
mod model;
mod prediction;
mod subspace;
#[cfg(test)]
mod tests;

pub use error::SysIdError;
pub use kalman::{solve_filter_riccati, KalmanFilter, NoiseCovariances};
pub use model::{spectral_radius, StateSpace};
pub use prediction::PredictionMatrices;
pub use subspace::{identify, Identified, OrderSelection, SubspaceSettings};
