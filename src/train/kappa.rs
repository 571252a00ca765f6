//! The condition-number penalty `κ(col(Φ_HL, 1ᵀ))` of eq. NLSprob and its gradient.
//!
//! candle has no symmetric eigendecomposition, so κ and `∂κ/∂A` are computed outside the graph
//! in f64 (nalgebra) from the small Gram matrix `G = A Aᵀ` (`(n_l+1)²`), and injected into the
//! graph as the surrogate `Σ Φ ⊙ C` with `C = ∂κ/∂Φ` held constant: autograd through `Φ` then
//! yields exactly `∂κ/∂Φ`.
//!
//! With eigenpairs `(λ_i, v_i)` of `G`, `κ = √(λ_max/λ_min)` and `∂λ_i/∂A = 2 v_i v_iᵀ A`, so
//! `∂κ/∂A = κ (v_max v_maxᵀ A / λ_max − v_min v_minᵀ A / λ_min)`.

use nalgebra::{DMatrix, SymmetricEigen};

/// `κ(A) = ς_max/ς_min` of `A` (`r × B`, `r ≤ B`) and `∂κ/∂A` (`r × B`).
///
/// `λ_min` is floored at `1e-12 λ_max` so a rank-deficient batch gives a large, finite κ.
pub fn kappa_and_gradient(a: &DMatrix<f64>) -> (f64, DMatrix<f64>) {
    let g = a * a.transpose();
    let eig = SymmetricEigen::new(g);
    let (mut imax, mut imin) = (0, 0);
    for (i, &l) in eig.eigenvalues.iter().enumerate() {
        if l > eig.eigenvalues[imax] {
            imax = i;
        }
        if l < eig.eigenvalues[imin] {
            imin = i;
        }
    }
    let lmax = eig.eigenvalues[imax].max(f64::MIN_POSITIVE);
    let lmin = eig.eigenvalues[imin].max(1e-12 * lmax);
    let kappa = (lmax / lmin).sqrt();
    let vmax = eig.eigenvectors.column(imax);
    let vmin = eig.eigenvectors.column(imin);
    // v vᵀ A = v (Aᵀ v)ᵀ
    let grad = (vmax * (a.transpose() * vmax).transpose()) * (kappa / lmax)
        - (vmin * (a.transpose() * vmin).transpose()) * (kappa / lmin);
    (kappa, grad)
}

/// `κ` of `col(Φ, 1ᵀ)` and `∂κ/∂Φ` for features given batch-major (`B` rows of `n_l`), the
/// layout of the training tensors. The gradient is returned in the same `B × n_l` layout.
pub fn kappa_of_features(phi_rows: &DMatrix<f64>) -> (f64, DMatrix<f64>) {
    let (b, n_l) = phi_rows.shape();
    let mut a = DMatrix::from_element(n_l + 1, b, 1.0);
    a.rows_mut(0, n_l).copy_from(&phi_rows.transpose());
    let (k, grad) = kappa_and_gradient(&a);
    (k, grad.rows(0, n_l).transpose())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn gradient_matches_central_finite_differences() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let phi = DMatrix::from_fn(40, 6, |_, _| rng.random_range(-1.0..1.0));
        let (k0, grad) = kappa_of_features(&phi);
        assert!(k0 > 1.0);
        let h = 1e-6;
        let mut max_err: f64 = 0.0;
        for r in 0..phi.nrows() {
            for c in 0..phi.ncols() {
                let mut p = phi.clone();
                p[(r, c)] += h;
                let kp = kappa_of_features(&p).0;
                p[(r, c)] -= 2.0 * h;
                let km = kappa_of_features(&p).0;
                let fd = (kp - km) / (2.0 * h);
                max_err = max_err.max((fd - grad[(r, c)]).abs() / (1.0 + fd.abs()));
            }
        }
        assert!(max_err < 1e-5, "max relative error {max_err}");
    }

    #[test]
    fn orthogonal_rows_of_equal_norm_have_kappa_one() {
        // Rows ±1 patterns (Walsh functions) are orthogonal to each other and to the ones row.
        let b = 8;
        let phi = DMatrix::from_fn(b, 2, |r, c| if (r >> c) & 1 == 0 { 1.0 } else { -1.0 });
        let (k, _) = kappa_of_features(&phi);
        assert!((k - 1.0).abs() < 1e-12, "κ = {k}");
    }
}
