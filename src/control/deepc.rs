//! DeePC (paper eq. DeePC) with the projection regularisation ‖(I − Π) g‖² (paper eq.
//! regularization) and a slack σ on y_ini, as a linear [`Predictor`].
//!
//! With `Z = [U_p; Y_p; U_f; 1ᵀ]` (the row of ones makes the behaviour affine, so the data need
//! not be centred on an equilibrium), every `g` solving `Z g = z` is `g = Z^† z + N h` with `N`
//! an orthonormal basis of the kernel of `Z`, and `‖(I − Π) g‖² = ‖h‖²`. The prediction is then
//! `y = Y_f Z^† z + v` with `v = Y_f N h`; the smallest `‖h‖²` giving `v` is
//! `vᵀ (Y_f (I − Π) Y_fᵀ)⁻¹ v`. So the QP needs only `σ` (`n_y·T_ini`) and `v` (`n_y·N`)
//! instead of the K ≈ 290 entries of `g`, and the regularisation is exactly the paper's. The
//! outputs are the data's (Ts only from a real jet's recording).

use super::sqp::Predictor;
use super::{ControlError, PastWindow, NU};
use crate::control::config::DeepcSettings;
use crate::data::TimeSeries;
use crate::signals::OutputSet;
use nalgebra::DMatrix;

/// DeePC's predictor, built from `L` recorded samples.
#[derive(Debug, Clone)]
pub struct DeepcPredictor {
    outputs: OutputSet,
    t_ini: usize,
    n: usize,
    /// `Y_f Z^†` split by blocks of `z`.
    g_up: DMatrix<f64>,
    g_yp: DMatrix<f64>,
    g_uf: DMatrix<f64>,
    g_one: Vec<f64>,
    /// The part of the prediction fixed by the past window.
    free: Vec<f64>,
    cost: DMatrix<f64>,
    map: DMatrix<f64>,
}

impl DeepcPredictor {
    /// Builds the Hankel matrices of depth T_ini + N from the first `settings.samples` pairs of
    /// `u` (W, slm) and `y` (°C, the outputs of `outputs` in its order): `y[j]` is the output
    /// at the end of the interval over which `u[j]` was held.
    pub fn new(
        u: &[[f64; NU]],
        y: &[Vec<f64>],
        outputs: OutputSet,
        t_ini: usize,
        n: usize,
        settings: &DeepcSettings,
    ) -> Result<Self, ControlError> {
        let l = settings.samples;
        if u.len() < l || y.len() < l {
            return Err(ControlError::Setup(format!(
                "DeePC needs {l} samples, got {} inputs and {} outputs",
                u.len(),
                y.len()
            )));
        }
        let starts: Vec<usize> = (0..(l + 1).saturating_sub(t_ini + n)).collect();
        Self::from_columns(u, y, outputs, &starts, t_ini, n, settings)
    }

    /// As [`DeepcPredictor::new`] for a series with gaps: the columns are the windows of its
    /// first `settings.samples` samples that cross no break.
    pub fn from_series(
        data: &TimeSeries,
        t_ini: usize,
        n: usize,
        settings: &DeepcSettings,
    ) -> Result<Self, ControlError> {
        let l = settings.samples;
        if data.len() < l {
            return Err(ControlError::Setup(format!(
                "DeePC needs {l} samples, the data have {}",
                data.len()
            )));
        }
        let starts = data.slice(0, l).window_starts(t_ini + n);
        let outputs = data.meta.outputs.clone();
        Self::from_columns(&data.u, &data.y, outputs, &starts, t_ini, n, settings)
    }

    /// Builds the Hankel columns starting at `starts` (each a window of T_ini + N samples).
    fn from_columns(
        u: &[[f64; NU]],
        y: &[Vec<f64>],
        outputs: OutputSet,
        starts: &[usize],
        t_ini: usize,
        n: usize,
        settings: &DeepcSettings,
    ) -> Result<Self, ControlError> {
        let l = settings.samples;
        let depth = t_ini + n;
        if starts.is_empty() {
            return Err(ControlError::Setup(format!(
                "{l} samples hold no window of T_ini + N = {depth}"
            )));
        }
        let ny = outputs.len();
        if let Some(row) = y.iter().find(|row| row.len() != ny) {
            return Err(ControlError::Setup(format!(
                "DeePC data: a sample of {} outputs where {} ({}) are declared",
                row.len(),
                ny,
                outputs.describe()
            )));
        }
        let k = starts.len();
        let rows_z = (NU + ny) * t_ini + NU * n + 1;
        if k < rows_z {
            return Err(ControlError::Setup(format!(
                "{l} samples give {k} Hankel columns, fewer than the {rows_z} rows of Z"
            )));
        }
        let mut z = DMatrix::zeros(rows_z, k);
        let mut y_f = DMatrix::zeros(ny * n, k);
        for (j, &s) in starts.iter().enumerate() {
            for i in 0..t_ini {
                for c in 0..NU {
                    z[(NU * i + c, j)] = u[s + i][c];
                }
                for c in 0..ny {
                    z[(NU * t_ini + ny * i + c, j)] = y[s + i][c];
                }
            }
            for i in 0..n {
                for c in 0..NU {
                    z[((NU + ny) * t_ini + NU * i + c, j)] = u[s + t_ini + i][c];
                }
                for c in 0..ny {
                    y_f[(ny * i + c, j)] = y[s + t_ini + i][c];
                }
            }
            z[(rows_z - 1, j)] = 1.0;
        }
        if z.iter().chain(y_f.iter()).any(|v| !v.is_finite()) {
            return Err(ControlError::Setup(
                "non-finite value in the DeePC data".into(),
            ));
        }
        // The inputs must be persistently exciting: [U_p; U_f; 1ᵀ] of full row rank. Z itself
        // is rank deficient for exact data of a low-order LTI system (Y_p follows from the
        // state), which the pseudo-inverse handles.
        let inputs_rows: Vec<usize> = (0..NU * t_ini).chain((NU + ny) * t_ini..rows_z).collect();
        let zu = z.select_rows(&inputs_rows);
        let su = zu.svd(false, false);
        let rank_u = su.rank(1e-9 * su.singular_values.max());
        if rank_u < inputs_rows.len() {
            return Err(ControlError::Setup(format!(
                "the inputs are not persistently exciting: rank {rank_u} < {} input rows",
                inputs_rows.len()
            )));
        }
        let svd = z.clone().svd(true, true);
        let z_pinv = svd
            .pseudo_inverse(1e-9 * z.norm())
            .map_err(|e| ControlError::Setup(e.to_string()))?;
        let g = &y_f * &z_pinv;
        let (a, b) = (NU * t_ini, (NU + ny) * t_ini);
        let projector_complement = DMatrix::identity(k, k) - &z_pinv * &z;
        let w_inv = &y_f * projector_complement * y_f.transpose();
        // Y_f (I − Π) Y_fᵀ is positive definite for data of a nonlinear (or noisy) plant; a tiny
        // ridge keeps the inverse finite for nearly linear data.
        let mean_square = y_f.norm_squared() / (k * ny * n) as f64;
        let ridge = 1e-6 * mean_square.max(1e-12);
        let w = (w_inv + DMatrix::identity(ny * n, ny * n) * ridge)
            .try_inverse()
            .ok_or_else(|| ControlError::Setup("Y_f (I − Π) Y_fᵀ is singular".into()))?;
        let n_sigma = ny * t_ini;
        let n_w = n_sigma + ny * n;
        let mut cost = DMatrix::zeros(n_w, n_w);
        for i in 0..n_sigma {
            cost[(i, i)] = settings.lambda_sigma;
        }
        let w_sym = (&w + w.transpose()) * 0.5;
        cost.view_mut((n_sigma, n_sigma), (ny * n, ny * n))
            .copy_from(&(w_sym * settings.lambda_g));
        let g_yp = g.columns(a, b - a).into_owned();
        let mut map = DMatrix::zeros(ny * n, n_w);
        map.view_mut((0, 0), (ny * n, n_sigma)).copy_from(&g_yp);
        map.view_mut((0, n_sigma), (ny * n, ny * n))
            .fill_with_identity();
        Ok(Self {
            outputs,
            t_ini,
            n,
            g_up: g.columns(0, a).into_owned(),
            g_yp,
            g_uf: g.columns(b, NU * n).into_owned(),
            g_one: g.column(rows_z - 1).iter().copied().collect(),
            free: vec![0.0; ny * n],
            cost,
            map,
        })
    }
}

impl Predictor for DeepcPredictor {
    fn outputs(&self) -> &OutputSet {
        &self.outputs
    }

    fn t_ini(&self) -> usize {
        self.t_ini
    }

    fn horizon(&self) -> usize {
        self.n
    }

    fn set_context(&mut self, past: &PastWindow, _distance_mm: f64) -> Result<(), ControlError> {
        past.validate(self.t_ini)?;
        past.require_outputs(&self.outputs, "DeePC")?;
        let ny = self.outputs.len();
        for r in 0..ny * self.n {
            let mut acc = self.g_one[r];
            for (i, u) in past.u.iter().enumerate() {
                acc += self.g_up[(r, NU * i)] * u.power_w + self.g_up[(r, NU * i + 1)] * u.flow_slm;
            }
            for (k, y) in past.y.iter().enumerate() {
                acc += self.g_yp[(r, k)] * y;
            }
            self.free[r] = acc;
        }
        Ok(())
    }

    fn predict(&mut self, u: &[f64], y: &mut [f64], jacobian: Option<&mut DMatrix<f64>>) {
        for r in 0..self.free.len() {
            let mut acc = self.free[r];
            for c in 0..NU * self.n {
                acc += self.g_uf[(r, c)] * u[c];
            }
            y[r] = acc;
        }
        if let Some(j) = jacobian {
            j.copy_from(&self.g_uf);
        }
    }

    fn is_linear(&self) -> bool {
        true
    }

    fn extra_cost(&self) -> DMatrix<f64> {
        self.cost.clone()
    }

    fn extra_map(&self) -> DMatrix<f64> {
        self.map.clone()
    }
}
