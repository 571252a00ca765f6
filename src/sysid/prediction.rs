//! Stacked multi-step predictions for MPC.

use super::model::check_dim;
use super::subspace::toeplitz;
use super::{StateSpace, SysIdError};
use nalgebra::{DMatrix, DVector};

/// The affine map from the current state estimate and the future inputs to the future outputs
/// over `horizon` = N steps:
///
/// ```text
/// Y = Φ x̂(k) + Γ U + offset,
/// U = [u(k); u(k+1); …; u(k+N−1)]   (physical inputs, m·N),
/// Y = [y(k); y(k+1); …; y(k+N−1)]   (physical outputs, p·N),
/// ```
///
/// where x̂(k) is the (deviation) state at the start of interval k — after
/// [`KalmanFilter::update`](super::KalmanFilter::update) with (u(k−1), y(k−1)) — u(k+j) is held
/// over interval k+j and y(k+j) is the output at its end. Block j of Φ is C Aʲ; block (j, l) of
/// the block lower-triangular Toeplitz Γ is D for l = j, C A^{j−l−1} B for l < j, 0 for l > j;
/// `offset` = 1⊗y₀ − Γ (1⊗u₀) turns the deviation model into physical units.
#[derive(Debug, Clone, PartialEq)]
pub struct PredictionMatrices {
    /// Prediction horizon N (samples).
    pub horizon: usize,
    /// Φ (p·N × n).
    pub phi: DMatrix<f64>,
    /// Γ (p·N × m·N).
    pub gamma: DMatrix<f64>,
    /// The constant term 1⊗y₀ − Γ (1⊗u₀) (p·N, output units).
    pub offset: DVector<f64>,
}

impl PredictionMatrices {
    /// The prediction matrices of `model` for `horizon` ≥ 1 steps.
    pub fn new(model: &StateSpace, horizon: usize) -> Result<Self, SysIdError> {
        if horizon == 0 {
            return Err(SysIdError::InvalidSettings(
                "prediction horizon must be at least 1",
            ));
        }
        let (n, m, p) = (model.order(), model.n_inputs(), model.n_outputs());
        let mut phi = DMatrix::zeros(p * horizon, n);
        let mut c_ak = model.c().clone();
        for j in 0..horizon {
            phi.view_mut((j * p, 0), (p, n)).copy_from(&c_ak);
            c_ak = &c_ak * model.a();
        }
        let gamma = toeplitz(model, horizon);
        let u0 = DVector::from_fn(m * horizon, |r, _| model.u_offset()[r % m]);
        let y0 = DVector::from_fn(p * horizon, |r, _| model.y_offset()[r % p]);
        let offset = y0 - &gamma * u0;
        Ok(Self {
            horizon,
            phi,
            gamma,
            offset,
        })
    }

    /// Writes Y = Φ x + Γ U + offset into `y` (p·N) without allocating.
    pub fn predict_into(
        &self,
        x: &DVector<f64>,
        u: &DVector<f64>,
        y: &mut DVector<f64>,
    ) -> Result<(), SysIdError> {
        check_dim("prediction state", self.phi.ncols(), x.len())?;
        check_dim("stacked inputs", self.gamma.ncols(), u.len())?;
        check_dim("stacked outputs", self.phi.nrows(), y.len())?;
        y.copy_from(&self.offset);
        y.gemv(1.0, &self.phi, x, 1.0);
        y.gemv(1.0, &self.gamma, u, 1.0);
        Ok(())
    }

    /// Y = Φ x + Γ U + offset (allocates the result).
    pub fn predict(&self, x: &DVector<f64>, u: &DVector<f64>) -> Result<DVector<f64>, SysIdError> {
        let mut y = DVector::zeros(self.phi.nrows());
        self.predict_into(x, u, &mut y)?;
        Ok(y)
    }
}
