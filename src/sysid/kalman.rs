//! Steady-state Kalman filter (one-step predictor form), optionally offset-free.

use super::model::{check_dim, check_finite_matrix, spectral_radius};
use super::{StateSpace, SysIdError};
use nalgebra::{DMatrix, DVector, DVectorView};

/// Noise covariances of `x(k+1) = A x(k) + B Δu(k) + w(k)`, `y(k) = C x(k) + D Δu(k) + y₀ + v(k)`,
/// with w and v white and uncorrelated.
#[derive(Debug, Clone, PartialEq)]
pub struct NoiseCovariances {
    /// Process-noise covariance Q = E[w wᵀ] (n×n, state units², symmetric positive semidefinite).
    pub process: DMatrix<f64>,
    /// Measurement-noise covariance R = E[v vᵀ] (p×p, output units², e.g. °C², positive
    /// definite).
    pub measurement: DMatrix<f64>,
}

fn check_symmetric(what: &'static str, m: &DMatrix<f64>) -> Result<(), SysIdError> {
    check_finite_matrix(what, m)?;
    let tol = 1e-9 * m.amax().max(f64::MIN_POSITIVE);
    if (m - m.transpose()).amax() > tol {
        return Err(SysIdError::NotPositiveDefinite(what));
    }
    Ok(())
}

/// Solves the filter Riccati equation
/// `P = A P Aᵀ + Q − A P Cᵀ (C P Cᵀ + R)⁻¹ C P Aᵀ`
/// for the stabilising P (the steady-state covariance of the one-step prediction error) by the
/// structure-preserving doubling iteration, which converges quadratically even when the filter
/// is slow (e.g. a random-walk disturbance with little noise).
///
/// Q must be symmetric positive semidefinite, R symmetric positive definite, and (A, C)
/// detectable; otherwise the iteration does not converge or the result fails the residual check.
#[allow(non_snake_case)]
pub fn solve_filter_riccati(
    A: &DMatrix<f64>,
    C: &DMatrix<f64>,
    Q: &DMatrix<f64>,
    R: &DMatrix<f64>,
) -> Result<DMatrix<f64>, SysIdError> {
    let n = A.nrows();
    let p = C.nrows();
    check_dim("A (columns)", n, A.ncols())?;
    check_dim("C (columns)", n, C.ncols())?;
    check_dim("Q (rows)", n, Q.nrows())?;
    check_dim("Q (columns)", n, Q.ncols())?;
    check_dim("R (rows)", p, R.nrows())?;
    check_dim("R (columns)", p, R.ncols())?;
    check_finite_matrix("A", A)?;
    check_finite_matrix("C", C)?;
    check_symmetric("process covariance Q", Q)?;
    check_symmetric("measurement covariance R", R)?;
    let r_chol = R
        .clone()
        .cholesky()
        .ok_or(SysIdError::NotPositiveDefinite("measurement covariance R"))?;
    // Dual of the control DARE with (Aᵀ, Cᵀ): A₀ = Aᵀ, G₀ = Cᵀ R⁻¹ C, H₀ = Q.
    let mut a_k = A.transpose();
    let mut g_k = C.transpose() * r_chol.solve(C);
    let mut h_k = Q.clone();
    let eye = DMatrix::<f64>::identity(n, n);
    const MAX_ITER: usize = 60;
    for iter in 0..MAX_ITER {
        let w = &eye + &g_k * &h_k;
        let lu = w.lu();
        let w_inv_a = lu
            .solve(&a_k)
            .ok_or(SysIdError::RiccatiNotConverged { iterations: iter })?;
        let w_inv_g = lu
            .solve(&g_k)
            .ok_or(SysIdError::RiccatiNotConverged { iterations: iter })?;
        let h_next = &h_k + a_k.transpose() * &h_k * &w_inv_a;
        let g_next = &g_k + &a_k * w_inv_g * a_k.transpose();
        let a_next = &a_k * w_inv_a;
        let change = (&h_next - &h_k).amax();
        h_k = h_next;
        g_k = g_next;
        a_k = a_next;
        if !h_k.iter().all(|v| v.is_finite()) {
            return Err(SysIdError::RiccatiNotConverged {
                iterations: iter + 1,
            });
        }
        if change <= 1e-14 * h_k.amax().max(f64::MIN_POSITIVE) {
            let p_sol = (&h_k + h_k.transpose()) * 0.5;
            let residual = riccati_residual(A, C, Q, R, &p_sol);
            if residual > 1e-8 * p_sol.amax().max(Q.amax()).max(f64::MIN_POSITIVE) {
                return Err(SysIdError::RiccatiNotConverged {
                    iterations: iter + 1,
                });
            }
            return Ok(p_sol);
        }
    }
    Err(SysIdError::RiccatiNotConverged {
        iterations: MAX_ITER,
    })
}

/// max |A P Aᵀ + Q − A P Cᵀ (C P Cᵀ + R)⁻¹ C P Aᵀ − P|.
#[allow(non_snake_case)]
pub(crate) fn riccati_residual(
    A: &DMatrix<f64>,
    C: &DMatrix<f64>,
    Q: &DMatrix<f64>,
    R: &DMatrix<f64>,
    P: &DMatrix<f64>,
) -> f64 {
    let s = C * P * C.transpose() + R;
    let apc = A * P * C.transpose();
    let Some(ch) = s.cholesky() else {
        return f64::INFINITY;
    };
    let rhs = A * P * A.transpose() + Q - &apc * ch.solve(&apc.transpose());
    (rhs - P).amax()
}

/// A steady-state Kalman filter in one-step predictor form,
///
/// ```text
/// e(k)   = y(k) − y₀ − C x̂(k|k−1) − D (u(k) − u₀)          (innovation)
/// x̂(k+1|k) = A x̂(k|k−1) + B (u(k) − u₀) + K e(k)
/// ```
///
/// on an estimator model (the identified model, or the model augmented with an output
/// disturbance, see [`KalmanFilter::offset_free`]). [`KalmanFilter::update`] takes the physical
/// input applied over interval k and the output measured at its end, and leaves the estimate
/// of the state at the start of interval k+1 — the initial state MPC needs to choose u(k+1)
/// (see [`PredictionMatrices`](super::PredictionMatrices), built from [`KalmanFilter::model`]).
///
/// All memory is allocated in the constructors; `update` only writes into preallocated vectors.
#[derive(Debug, Clone)]
pub struct KalmanFilter {
    model: StateSpace,
    gain: DMatrix<f64>,
    plant_order: usize,
    state: DVector<f64>,
    next: DVector<f64>,
    du: DVector<f64>,
    innovation: DVector<f64>,
}

impl KalmanFilter {
    /// A filter with a given innovation gain K (n×p), e.g. [`Identified::kalman_gain`](
    /// super::Identified::kalman_gain). Fails unless A − K C is stable. The estimate starts at 0
    /// (the operating point).
    pub fn with_gain(model: StateSpace, gain: DMatrix<f64>) -> Result<Self, SysIdError> {
        let n = model.order();
        check_dim("Kalman gain (rows)", n, gain.nrows())?;
        check_dim("Kalman gain (columns)", model.n_outputs(), gain.ncols())?;
        check_finite_matrix("Kalman gain", &gain)?;
        let rho = spectral_radius(&(model.a() - &gain * model.c()));
        if rho.is_nan() || rho >= 1.0 {
            return Err(SysIdError::UnstableEstimator {
                spectral_radius: rho,
            });
        }
        Ok(Self {
            plant_order: n,
            state: DVector::zeros(n),
            next: DVector::zeros(n),
            du: DVector::zeros(model.n_inputs()),
            innovation: DVector::zeros(model.n_outputs()),
            gain,
            model,
        })
    }

    /// The steady-state filter of `model` for the noise covariances `noise` (Q: n×n, R: p×p):
    /// K = A P Cᵀ (C P Cᵀ + R)⁻¹ with P from [`solve_filter_riccati`].
    pub fn steady_state(model: &StateSpace, noise: &NoiseCovariances) -> Result<Self, SysIdError> {
        let gain = riccati_gain(model, noise)?;
        Self::with_gain(model.clone(), gain)
    }

    /// An offset-free filter: the model is augmented with an output disturbance d (p states, a
    /// random walk with covariance `disturbance` (p×p, output units² per sample)),
    ///
    /// ```text
    /// [x; d](k+1) = [A 0; 0 I] [x; d](k) + [B; 0] Δu(k),   y(k) = [C I] [x; d](k) + D Δu(k) + y₀,
    /// ```
    ///
    /// so a persistent plant–model mismatch at steady state is absorbed by d and MPC built on
    /// [`KalmanFilter::model`] tracks without steady-state error. Needs A stable (no eigenvalue
    /// at 1, which would make d undetectable). The estimate is `[x̂; d̂]`.
    pub fn offset_free(
        model: &StateSpace,
        noise: &NoiseCovariances,
        disturbance: &DMatrix<f64>,
    ) -> Result<Self, SysIdError> {
        let (n, m, p) = (model.order(), model.n_inputs(), model.n_outputs());
        check_dim("process covariance Q (rows)", n, noise.process.nrows())?;
        check_dim("process covariance Q (columns)", n, noise.process.ncols())?;
        check_dim("disturbance covariance (rows)", p, disturbance.nrows())?;
        check_dim("disturbance covariance (columns)", p, disturbance.ncols())?;
        let na = n + p;
        let mut a = DMatrix::<f64>::identity(na, na);
        a.view_mut((0, 0), (n, n)).copy_from(model.a());
        let mut b = DMatrix::<f64>::zeros(na, m);
        b.view_mut((0, 0), (n, m)).copy_from(model.b());
        let mut c = DMatrix::<f64>::zeros(p, na);
        c.view_mut((0, 0), (p, n)).copy_from(model.c());
        c.view_mut((0, n), (p, p)).fill_with_identity();
        let augmented = StateSpace::new(
            a,
            b,
            c,
            model.d().clone(),
            model.u_offset().clone(),
            model.y_offset().clone(),
        )?;
        let mut q = DMatrix::<f64>::zeros(na, na);
        q.view_mut((0, 0), (n, n)).copy_from(&noise.process);
        q.view_mut((n, n), (p, p)).copy_from(disturbance);
        let aug_noise = NoiseCovariances {
            process: q,
            measurement: noise.measurement.clone(),
        };
        let gain = riccati_gain(&augmented, &aug_noise)?;
        let mut filter = Self::with_gain(augmented, gain)?;
        filter.plant_order = n;
        Ok(filter)
    }

    /// One filter step: `u` is the physical input applied over interval k (m values), `y` the
    /// physical output measured at its end (p values). Afterwards [`KalmanFilter::state`] is
    /// x̂(k+1|k). Allocation-free. On an error (wrong length, non-finite value) nothing changes.
    pub fn update(&mut self, u: &[f64], y: &[f64]) -> Result<(), SysIdError> {
        let (m, p) = (self.du.len(), self.innovation.len());
        check_dim("filter input", m, u.len())?;
        check_dim("filter measurement", p, y.len())?;
        for (what, values) in [("filter input", u), ("filter measurement", y)] {
            if let Some(ch) = values.iter().position(|v| !v.is_finite()) {
                return Err(SysIdError::NonFinite {
                    what,
                    sample: 0,
                    channel: ch,
                });
            }
        }
        self.du.copy_from_slice(u);
        self.du -= self.model.u_offset();
        self.innovation.copy_from_slice(y);
        self.innovation -= self.model.y_offset();
        self.innovation.gemv(-1.0, self.model.c(), &self.state, 1.0);
        self.innovation.gemv(-1.0, self.model.d(), &self.du, 1.0);
        self.next.gemv(1.0, self.model.a(), &self.state, 0.0);
        self.next.gemv(1.0, self.model.b(), &self.du, 1.0);
        self.next.gemv(1.0, &self.gain, &self.innovation, 1.0);
        std::mem::swap(&mut self.state, &mut self.next);
        Ok(())
    }

    /// The estimator's state x̂(k+1|k) after the last update (deviation variables; `[x̂; d̂]`
    /// for an offset-free filter).
    pub fn state(&self) -> &DVector<f64> {
        &self.state
    }

    /// The plant-model part x̂ of the state (the first n entries).
    pub fn plant_state(&self) -> DVectorView<'_, f64> {
        self.state.rows(0, self.plant_order)
    }

    /// The output-disturbance estimate d̂ (p values, output units) of an offset-free filter.
    pub fn disturbance(&self) -> Option<DVectorView<'_, f64>> {
        (self.state.len() > self.plant_order).then(|| {
            self.state
                .rows(self.plant_order, self.state.len() - self.plant_order)
        })
    }

    /// The last innovation e(k) (p values, output units).
    pub fn innovation(&self) -> &DVector<f64> {
        &self.innovation
    }

    /// Overwrites the estimate (e.g. with an identified initial state). Fails on a wrong length.
    pub fn set_state(&mut self, x: &[f64]) -> Result<(), SysIdError> {
        check_dim("filter state", self.state.len(), x.len())?;
        self.state.copy_from_slice(x);
        Ok(())
    }

    /// The estimator model (augmented for an offset-free filter); build MPC predictions on it.
    pub fn model(&self) -> &StateSpace {
        &self.model
    }

    /// The predictor gain K (estimator states × p).
    pub fn gain(&self) -> &DMatrix<f64> {
        &self.gain
    }
}

fn riccati_gain(model: &StateSpace, noise: &NoiseCovariances) -> Result<DMatrix<f64>, SysIdError> {
    let p_sol = solve_filter_riccati(model.a(), model.c(), &noise.process, &noise.measurement)?;
    let s = model.c() * &p_sol * model.c().transpose() + &noise.measurement;
    let apc = model.a() * &p_sol * model.c().transpose();
    let ch = s
        .cholesky()
        .ok_or(SysIdError::NotPositiveDefinite("innovation covariance"))?;
    Ok(ch.solve(&apc.transpose()).transpose())
}
