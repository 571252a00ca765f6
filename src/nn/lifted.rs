//! The lifted Hankel matrices of the paper (Section III.C): the least-squares output layer
//! `θ_o^LS = Y_f [Φ_HL; 1ᵀ]^†` (eq. LSprob), the kernel map `M = [Φ_HL; 1ᵀ] Y_f^†` of the
//! online problem, and the conditioning of `col(Φ_HL, 1ᵀ)`. All in f64, scaled units.

use nalgebra::DMatrix;

/// Why a lifted matrix could not be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LiftError {
    /// `Y_f` is not of full row rank, so `Y_f^†` does not give a right inverse.
    #[error("Y_f is rank deficient: singular values {sigma_min:e} .. {sigma_max:e}")]
    RankDeficient {
        /// Smallest singular value.
        sigma_min: f64,
        /// Largest singular value.
        sigma_max: f64,
    },
    /// Sizes do not match (different numbers of columns).
    #[error("shape mismatch: {0}")]
    Shape(String),
}

/// `col(Φ, 1ᵀ)`: the features with a row of ones appended, `(n_l + 1) × K`.
pub fn with_ones_row(phi: &DMatrix<f64>) -> DMatrix<f64> {
    let (n, k) = phi.shape();
    let mut a = DMatrix::from_element(n + 1, k, 1.0);
    a.rows_mut(0, n).copy_from(phi);
    a
}

/// `θ_o^LS = argmin ‖Y_f − θ col(Φ_HL, 1ᵀ)‖_F`, `n_y N × (n_l + 1)`, by an SVD least-squares
/// solve (minimum-norm if the features are rank deficient).
pub fn least_squares_theta(
    phi: &DMatrix<f64>,
    y_f: &DMatrix<f64>,
) -> Result<DMatrix<f64>, LiftError> {
    if phi.ncols() != y_f.ncols() {
        return Err(LiftError::Shape(format!(
            "Φ_HL has {} columns, Y_f {}",
            phi.ncols(),
            y_f.ncols()
        )));
    }
    let at = with_ones_row(phi).transpose();
    let svd = at.svd(true, true);
    let eps = 1e-12 * svd.singular_values.max();
    let theta_t = svd
        .solve(&y_f.transpose(), eps)
        .map_err(|e| LiftError::Shape(e.to_string()))?;
    Ok(theta_t.transpose())
}

/// `M = col(Φ_HL, 1ᵀ) Y_f^†`, `(n_l + 1) × n_y N`, after checking that `Y_f` has full row rank
/// (relative singular value above 1e-10).
pub fn kernel_map(phi: &DMatrix<f64>, y_f: &DMatrix<f64>) -> Result<DMatrix<f64>, LiftError> {
    if phi.ncols() != y_f.ncols() {
        return Err(LiftError::Shape(format!(
            "Φ_HL has {} columns, Y_f {}",
            phi.ncols(),
            y_f.ncols()
        )));
    }
    // Y_fᵀ = U Σ Vᵀ  ⇒  Y_f^† = U Σ⁻¹ Vᵀ.
    let svd = y_f.transpose().svd(true, true);
    let s = &svd.singular_values;
    let (smin, smax) = (s.min(), s.max());
    if y_f.ncols() < y_f.nrows() || smin.is_nan() || smin <= 1e-10 * smax {
        return Err(LiftError::RankDeficient {
            sigma_min: smin,
            sigma_max: smax,
        });
    }
    let u = svd.u.as_ref().expect("requested U");
    let v_t = svd.v_t.as_ref().expect("requested Vᵀ");
    let a = with_ones_row(phi);
    let mut au = &a * u;
    for (c, sc) in s.iter().enumerate() {
        au.column_mut(c).unscale_mut(*sc);
    }
    Ok(au * v_t)
}

/// Singular values of `col(Φ_HL, 1ᵀ)` divided by `√K` (so they do not grow with the number of
/// columns), largest first.
pub fn normalized_singular_values(phi: &DMatrix<f64>) -> Vec<f64> {
    let k = phi.ncols().max(1) as f64;
    let a = with_ones_row(phi);
    // Singular values of A from the small Gram matrix A Aᵀ (n_l + 1 square).
    let g = &a * a.transpose();
    let mut ev: Vec<f64> = g
        .symmetric_eigenvalues()
        .iter()
        .map(|l| (l.max(0.0) / k).sqrt())
        .collect();
    ev.sort_by(|x, y| y.total_cmp(x));
    ev
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn least_squares_recovers_an_exact_affine_map_and_m_is_a_right_inverse_map() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let (n_l, k, ny) = (6, 200, 4);
        let phi = DMatrix::from_fn(n_l, k, |_, _| rng.random_range(-1.0..1.0));
        let theta = DMatrix::from_fn(ny, n_l + 1, |_, _| rng.random_range(-2.0..2.0));
        let y = &theta * with_ones_row(&phi);
        let est = least_squares_theta(&phi, &y).unwrap();
        assert!((est - &theta).abs().max() < 1e-9);
        let m = kernel_map(&phi, &y).unwrap();
        assert_eq!(m.shape(), (n_l + 1, ny));
        // θ M = Y_f A^† A Y_f^† = I here, since Y_f = θ A exactly.
        let id = &theta * &m;
        assert!((id - DMatrix::<f64>::identity(ny, ny)).abs().max() < 1e-8);
        // A rank-deficient Y_f is refused.
        let mut bad = y.clone();
        let r0 = bad.row(0).into_owned();
        bad.row_mut(1).copy_from(&r0);
        assert!(matches!(
            kernel_map(&phi, &bad),
            Err(LiftError::RankDeficient { .. })
        ));
        let sv = normalized_singular_values(&phi);
        assert_eq!(sv.len(), n_l + 1);
        assert!(sv[0] >= sv[n_l]);
    }
}
