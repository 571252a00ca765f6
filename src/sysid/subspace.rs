//! PO-MOESP subspace identification from one input/output record.

use super::model::{check_finite_matrix, spectral_radius};
use super::{StateSpace, SysIdError};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// How the model order n is chosen from the singular values σ₁ ≥ σ₂ ≥ … of the projected
/// future outputs (see [`identify`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OrderSelection {
    /// Exactly this order (1 ≤ n ≤ (block rows − 1) · p).
    Fixed(usize),
    /// The order with the largest gap: n maximising σₙ / σₙ₊₁ over `1..=max_order` (clamped to
    /// (block rows − 1) · p). Finds the true order of noise-free data (σₙ₊₁ ≈ 0) and, with
    /// noise, the order where the system's singular values drop to the noise floor.
    Gap {
        /// The largest order considered.
        max_order: usize,
    },
    /// The smallest n whose singular values hold at least `fraction` of Σσ² (0 < fraction ≤ 1),
    /// at most (block rows − 1) · p.
    Energy {
        /// Fraction of the energy to capture, e.g. 0.999.
        fraction: f64,
    },
}

/// Settings of [`identify`]; a missing field in a config file takes its default.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SubspaceSettings {
    /// Block rows i of the past and of the future Hankel matrices (samples). Default 10.
    /// Must exceed the order (n ≤ (i − 1)·p); larger i reduces noise bias but needs more data
    /// (N ≥ 2i(m + p) + 2i) and time.
    pub block_rows: usize,
    /// Order selection rule. Default [`OrderSelection::Gap`] with `max_order` 10.
    pub order: OrderSelection,
    /// Estimate the feedthrough D (default `true`, as the project's sampling convention — y(k)
    /// at the end of the interval over which u(k) is held — needs). `false` forces D = 0.
    pub estimate_d: bool,
    /// Work in deviations from an operating point (default `true`): subtract the sample means ū,
    /// ȳ, centre the Hankel rows and estimate an output bias c, giving the operating point
    /// (u₀, y₀) = (ū, ȳ + c) — the plant runs around a non-zero point. `false` identifies the raw
    /// data as a purely linear model with offsets 0.
    pub remove_means: bool,
    /// Largest spectral radius of the identified A accepted (default 1 − 1e-9); a larger one
    /// gives [`SysIdError::UnstableModel`], since B and D are estimated by simulating A.
    pub max_spectral_radius: f64,
}

impl Default for SubspaceSettings {
    fn default() -> Self {
        Self {
            block_rows: 10,
            order: OrderSelection::Gap { max_order: 10 },
            estimate_d: true,
            remove_means: true,
            max_spectral_radius: 1.0 - 1e-9,
        }
    }
}

impl SubspaceSettings {
    /// Checks the ranges of the settings (not the data).
    pub fn validate(&self) -> Result<(), SysIdError> {
        if self.block_rows < 2 {
            return Err(SysIdError::InvalidSettings("block_rows must be at least 2"));
        }
        match self.order {
            OrderSelection::Fixed(0) => {
                return Err(SysIdError::InvalidSettings(
                    "a fixed order must be at least 1",
                ));
            }
            OrderSelection::Gap { max_order: 0 } => {
                return Err(SysIdError::InvalidSettings(
                    "Gap max_order must be at least 1",
                ));
            }
            OrderSelection::Energy { fraction }
                if fraction.is_nan() || fraction <= 0.0 || fraction > 1.0 =>
            {
                return Err(SysIdError::InvalidSettings(
                    "Energy fraction must be in (0, 1]",
                ));
            }
            _ => {}
        }
        if self.max_spectral_radius.is_nan()
            || self.max_spectral_radius <= 0.0
            || self.max_spectral_radius.is_infinite()
        {
            return Err(SysIdError::InvalidSettings(
                "max_spectral_radius must be finite and > 0",
            ));
        }
        Ok(())
    }

    /// The fewest samples [`identify`] accepts for `m` inputs and `p` outputs.
    pub fn min_samples(&self, m: usize, p: usize) -> usize {
        let i = self.block_rows;
        2 * i * (m + p) + 2 * i
    }
}

/// The result of [`identify`].
#[derive(Debug, Clone, PartialEq)]
pub struct Identified {
    /// The identified model; its operating point is (ū, ȳ + c) (see
    /// [`SubspaceSettings::remove_means`]), or 0.
    pub model: StateSpace,
    /// The chosen order n (= `model.order()`).
    pub order: usize,
    /// All singular values σ₁ ≥ σ₂ ≥ … (i·p of them) of the projected future outputs, in output
    /// units × √samples; report them to justify the order.
    pub singular_values: Vec<f64>,
    /// Deviation state at sample 0 of the record, estimated with B and D.
    pub initial_state: DVector<f64>,
    /// Innovation-form Kalman gain K (n×p) estimated from the residuals of the estimated state
    /// sequence, for `x(k+1) = A x(k) + B Δu(k) + K e(k)`, `y(k) = C x(k) + D Δu(k) + y₀ + e(k)`.
    /// `None` when the data are (numerically) noise-free or the estimate gives an unstable
    /// A − K C; then build a filter from covariances instead.
    pub kalman_gain: Option<DMatrix<f64>>,
    /// Covariance of the innovations e (p×p, output units²), from the same residuals.
    pub innovation_covariance: DMatrix<f64>,
}

fn column_means(x: &DMatrix<f64>) -> DVector<f64> {
    let n = x.nrows() as f64;
    DVector::from_iterator(x.ncols(), x.column_iter().map(|c| c.sum() / n))
}

fn subtract_row(x: &DMatrix<f64>, mean: &DVector<f64>) -> DMatrix<f64> {
    let mut out = x.clone();
    for mut row in out.row_iter_mut() {
        for (v, mu) in row.iter_mut().zip(mean.iter()) {
            *v -= mu;
        }
    }
    out
}

/// Identifies an LTI model from one record by PO-MOESP (past-output MOESP).
///
/// `u` (N×m, physical input units) and `y` (N×p, physical output units) have one row per
/// sample, `y(k)` measured at the end of the interval over which `u(k)` is held. With i block
/// rows and J = N − 2i + 1 columns:
///
/// 1. The means are removed (if `remove_means`), and the block Hankel matrices of the future
///    inputs U_f, the past data W_p = [U_p; Y_p] and the future outputs Y_f are stacked, their
///    rows centred (which removes the residual affine offset exactly) and LQ-factorised (a QR of
///    the transpose).
/// 2. The SVD of L₃₂ — the part of Y_f explained by the past data but not by the future inputs —
///    spans the extended observability matrix Γᵢ; the order n is chosen from its singular values
///    ([`OrderSelection`]); Γᵢ = U₁ Σ₁^{1/2}.
/// 3. C is the first block row of Γᵢ; A solves the shift invariance Γᵢ↑ A = Γᵢ↓ in least squares.
/// 4. With A and C fixed, the output is linear in (x(0), B, D, output bias c); they are found by
///    linear least squares on the whole record (D = 0 if not `estimate_d`; c = 0 if not
///    `remove_means`). The model's operating point is (ū, ȳ + c).
/// 5. The Kalman-filter state sequence Γᵢ^† (Ŷ_f − Hᵢ U_f), with Ŷ_f the projection of Y_f
///    onto the rows of [U_f; W_p] and Hᵢ the Toeplitz matrix of the estimated Markov parameters,
///    gives residuals whose covariances yield the innovation gain K = Σ_wv Σ_vv⁻¹ and covariance
///    Σ_vv (approximate for finite i, since these states come from i-sample filters).
///
/// PO-MOESP rather than N4SID: with past outputs among the instruments it is consistent for
/// process and measurement noise in open loop, A and C come from one SVD and a shift, and
/// estimating B, D by least squares afterwards is exact on noise-free data and easy to constrain
/// (D = 0) — the behaviour our tests check.
pub fn identify(
    u: &DMatrix<f64>,
    y: &DMatrix<f64>,
    settings: &SubspaceSettings,
) -> Result<Identified, SysIdError> {
    settings.validate()?;
    let (n_samples, m) = u.shape();
    let p = y.ncols();
    if m == 0 || p == 0 {
        return Err(SysIdError::EmptySignal {
            inputs: m,
            outputs: p,
        });
    }
    if y.nrows() != n_samples {
        return Err(SysIdError::LengthMismatch {
            inputs: n_samples,
            outputs: y.nrows(),
        });
    }
    check_finite_matrix("inputs", u)?;
    check_finite_matrix("outputs", y)?;
    let needed = settings.min_samples(m, p);
    if n_samples < needed {
        return Err(SysIdError::TooLittleData {
            samples: n_samples,
            needed,
        });
    }
    let i = settings.block_rows;
    let max_order = (i - 1) * p;
    if let OrderSelection::Fixed(n) = settings.order {
        if n > max_order {
            return Err(SysIdError::InvalidOrder {
                requested: n,
                max: max_order,
            });
        }
    }

    let (u_mean, y_mean) = if settings.remove_means {
        (column_means(u), column_means(y))
    } else {
        (DVector::zeros(m), DVector::zeros(p))
    };
    let ud = subtract_row(u, &u_mean);
    let yd = subtract_row(y, &y_mean);

    // Hᵀ with H = [U_f; U_p; Y_p; Y_f]; column j of H holds samples j .. j + 2i.
    let j_cols = n_samples - 2 * i + 1;
    let (r1, r2, r3) = (i * m, i * (m + p), i * p);
    let width = r1 + r2 + r3;
    let mut ht = DMatrix::<f64>::zeros(j_cols, width);
    for j in 0..j_cols {
        for blk in 0..i {
            for c in 0..m {
                ht[(j, blk * m + c)] = ud[(i + j + blk, c)];
                ht[(j, r1 + blk * m + c)] = ud[(j + blk, c)];
            }
            for c in 0..p {
                ht[(j, r1 + i * m + blk * p + c)] = yd[(j + blk, c)];
                ht[(j, r1 + r2 + blk * p + c)] = yd[(i + j + blk, c)];
            }
        }
    }
    if settings.remove_means {
        // Centre every row of H (make it orthogonal to the ones vector): this removes the
        // constant offset that mean removal leaves in finite data (y₀ + G(1)(ū − u₀) − ȳ ≠ 0)
        // exactly, since Y_f Π = Γᵢ X Π + Hᵢ U_f Π for Π = I − 11ᵀ/J; otherwise it would show
        // up as a spurious pole at 1.
        for mut col in ht.column_iter_mut() {
            let mean = col.mean();
            col.add_scalar_mut(-mean);
        }
    }
    let qr = ht.qr();
    let r = qr.r();
    // Persistence of excitation: the 2i·m input columns must be linearly independent.
    let diag_u: Vec<f64> = (0..2 * i * m).map(|k| r[(k, k)].abs()).collect();
    let diag_max = diag_u.iter().cloned().fold(0.0, f64::max);
    if diag_max == 0.0 || diag_u.iter().any(|&d| d < 1e-10 * diag_max) {
        return Err(SysIdError::NotPersistentlyExciting { order: 2 * i });
    }
    let l = r.transpose();
    let l32 = l.view((r1 + r2, r1), (r3, r2)).into_owned();
    let svd = l32.svd(true, false);
    let singular_values: Vec<f64> = svd.singular_values.iter().copied().collect();
    let order = select_order(&singular_values, settings.order, max_order)?;
    let sigma_n = singular_values[order - 1];
    if sigma_n.is_nan() || sigma_n <= 1e-13 * singular_values[0] {
        return Err(SysIdError::RankDeficient(
            "projected output matrix (order above the data's rank)",
        ));
    }
    let u_svd = svd.u.as_ref().expect("U was requested");
    let mut gamma = u_svd.columns(0, order).into_owned();
    for (k, mut col) in gamma.column_iter_mut().enumerate() {
        col *= singular_values[k].sqrt();
    }

    let c = gamma.rows(0, p).into_owned();
    let g_up = gamma.rows(0, (i - 1) * p).into_owned();
    let g_down = gamma.rows(p, (i - 1) * p).into_owned();
    let a = g_up
        .svd(true, true)
        .solve(&g_down, 1e-13 * sigma_n.sqrt())
        .map_err(|_| SysIdError::RankDeficient("shifted observability matrix"))?;
    let rho = spectral_radius(&a);
    if rho.is_nan() || rho > settings.max_spectral_radius {
        return Err(SysIdError::UnstableModel {
            spectral_radius: rho,
        });
    }

    let (x0, b, d, y_bias) =
        estimate_x0_b_d(&a, &c, &ud, &yd, settings.estimate_d, settings.remove_means)?;
    let model = StateSpace::new(a, b, c, d, u_mean, y_mean + &y_bias)?;
    // Deviations from the model's own operating point.
    let yd = subtract_row(&yd, &y_bias);

    // Step 5: Kalman-filter state sequence and its residuals.
    let h_i = toeplitz(&model, i);
    let l11 = l.view((0, 0), (r1, r1));
    let l31 = l.view((r1 + r2, 0), (r3, r1));
    let mut proj = DMatrix::<f64>::zeros(r3, r1 + r2);
    proj.view_mut((0, 0), (r3, r1))
        .copy_from(&(l31 - &h_i * l11));
    proj.view_mut((0, r1), (r3, r2))
        .copy_from(&l.view((r1 + r2, r1), (r3, r2)));
    let mut gamma_pinv = u_svd.columns(0, order).transpose();
    for (k, mut row) in gamma_pinv.row_iter_mut().enumerate() {
        row /= singular_values[k].sqrt();
    }
    let q = qr.q();
    let states = (&gamma_pinv * proj) * q.columns(0, r1 + r2).transpose(); // n × J
    let (kalman_gain, innovation_covariance) = estimate_kalman_gain(&model, &states, &ud, &yd, i);

    Ok(Identified {
        order,
        singular_values,
        initial_state: x0,
        kalman_gain,
        innovation_covariance,
        model,
    })
}

fn select_order(sv: &[f64], rule: OrderSelection, max_order: usize) -> Result<usize, SysIdError> {
    let max_order = max_order.min(sv.len() - 1);
    match rule {
        OrderSelection::Fixed(n) => {
            if n == 0 || n > max_order {
                Err(SysIdError::InvalidOrder {
                    requested: n,
                    max: max_order,
                })
            } else {
                Ok(n)
            }
        }
        OrderSelection::Gap { max_order: cap } => {
            let top = cap.min(max_order);
            // Below 1e-13 of the largest (where `identify` refuses an order) every singular
            // value is rounding: a gap between two of them, or down to an exact zero (exact
            // data of one output give those), is no gap.
            let floor = (1e-13 * sv[0]).max(f64::MIN_POSITIVE);
            let mut best = (1, f64::NEG_INFINITY);
            for n in 1..=top {
                let ratio = sv[n - 1].max(floor).ln() - sv[n].max(floor).ln();
                if ratio > best.1 {
                    best = (n, ratio);
                }
            }
            Ok(best.0)
        }
        OrderSelection::Energy { fraction } => {
            let total: f64 = sv.iter().map(|s| s * s).sum();
            let mut acc = 0.0;
            for (k, s) in sv.iter().enumerate().take(max_order) {
                acc += s * s;
                if acc >= fraction * total {
                    return Ok(k + 1);
                }
            }
            Ok(max_order)
        }
    }
}

/// Block lower-triangular Toeplitz matrix of the first `rows` Markov parameters (p·rows × m·rows).
pub(crate) fn toeplitz(model: &StateSpace, rows: usize) -> DMatrix<f64> {
    let (p, m) = (model.n_outputs(), model.n_inputs());
    let markov = model.markov_parameters(rows);
    let mut t = DMatrix::zeros(p * rows, m * rows);
    for r in 0..rows {
        for c in 0..=r {
            t.view_mut((r * p, c * m), (p, m)).copy_from(&markov[r - c]);
        }
    }
    t
}

/// Least squares for θ = [x(0); vec B; vec D; c] in
/// y(k) = C Aᵏ x(0) + Σ_{j<k} C A^{k−1−j} B u(j) + D u(k) + c, with the output bias c only if
/// `estimate_bias` (it corrects the operating point: y₀ = ȳ + c is the equilibrium output at ū).
#[allow(clippy::type_complexity)]
fn estimate_x0_b_d(
    a: &DMatrix<f64>,
    c: &DMatrix<f64>,
    ud: &DMatrix<f64>,
    yd: &DMatrix<f64>,
    estimate_d: bool,
    estimate_bias: bool,
) -> Result<(DVector<f64>, DMatrix<f64>, DMatrix<f64>, DVector<f64>), SysIdError> {
    let (n_samples, m) = ud.shape();
    let p = yd.ncols();
    let n = a.nrows();
    let n_d = if estimate_d { p * m } else { 0 };
    let n_bias = if estimate_bias { p } else { 0 };
    let n_theta = n + n * m + n_d + n_bias;
    let mut phi = DMatrix::<f64>::zeros(n_samples * p, n_theta);
    let mut target = DVector::<f64>::zeros(n_samples * p);
    // z0 = Aᵏ; z[c] = Σ_{j<k} A^{k−1−j} u_c(j) (n×n each).
    let mut z0 = DMatrix::<f64>::identity(n, n);
    let mut z: Vec<DMatrix<f64>> = vec![DMatrix::zeros(n, n); m];
    for k in 0..n_samples {
        let rows = k * p;
        phi.view_mut((rows, 0), (p, n)).copy_from(&(c * &z0));
        for (ci, zc) in z.iter().enumerate() {
            phi.view_mut((rows, n + ci * n), (p, n))
                .copy_from(&(c * zc));
        }
        if estimate_d {
            for ci in 0..m {
                for r in 0..p {
                    phi[(rows + r, n + n * m + ci * p + r)] = ud[(k, ci)];
                }
            }
        }
        for r in 0..p {
            target[rows + r] = yd[(k, r)];
            if estimate_bias {
                phi[(rows + r, n + n * m + n_d + r)] = 1.0;
            }
        }
        z0 = a * z0;
        for (ci, zc) in z.iter_mut().enumerate() {
            let mut next = a * &*zc;
            for diag in 0..n {
                next[(diag, diag)] += ud[(k, ci)];
            }
            *zc = next;
        }
    }
    // Scale the columns to unit norm so the rank test is independent of units.
    let mut scale = DVector::<f64>::zeros(n_theta);
    for (j, mut col) in phi.column_iter_mut().enumerate() {
        let norm = col.norm();
        if norm == 0.0 {
            return Err(SysIdError::RankDeficient("regression for B, D and x(0)"));
        }
        scale[j] = norm;
        col /= norm;
    }
    let svd = phi.svd(true, true);
    let s_max = svd.singular_values.max();
    let s_min = svd.singular_values.min();
    if s_min.is_nan() || s_min <= 1e-12 * s_max {
        return Err(SysIdError::RankDeficient("regression for B, D and x(0)"));
    }
    let theta = svd
        .solve(&target, 0.0)
        .map_err(|_| SysIdError::RankDeficient("regression for B, D and x(0)"))?
        .component_div(&scale);
    let x0 = theta.rows(0, n).into_owned();
    let b = DMatrix::from_column_slice(n, m, theta.rows(n, n * m).as_slice());
    let d = if estimate_d {
        DMatrix::from_column_slice(p, m, theta.rows(n + n * m, p * m).as_slice())
    } else {
        DMatrix::zeros(p, m)
    };
    let bias = if estimate_bias {
        theta.rows(n + n * m + n_d, p).into_owned()
    } else {
        DVector::zeros(p)
    };
    Ok((x0, b, d, bias))
}

/// K = Σ_wv Σ_vv⁻¹ from the residuals w = x̂(k+1) − A x̂(k) − B Δu(k), v = Δy(k) − C x̂(k) − D Δu(k)
/// of the state sequence `states` (column j is the state at sample `first + j`).
fn estimate_kalman_gain(
    model: &StateSpace,
    states: &DMatrix<f64>,
    ud: &DMatrix<f64>,
    yd: &DMatrix<f64>,
    first: usize,
) -> (Option<DMatrix<f64>>, DMatrix<f64>) {
    let (n, p) = (model.order(), model.n_outputs());
    let count = states.ncols() - 1;
    let mut s_wv = DMatrix::<f64>::zeros(n, p);
    let mut s_vv = DMatrix::<f64>::zeros(p, p);
    let mut w_sum = DVector::<f64>::zeros(n);
    let mut v_sum = DVector::<f64>::zeros(p);
    let mut s_yy = 0.0;
    for j in 0..count {
        let t = first + j;
        let du = ud.row(t).transpose();
        let dy = yd.row(t).transpose();
        let x = states.column(j);
        let v = &dy - model.c() * x - model.d() * &du;
        let w = states.column(j + 1) - model.a() * x - model.b() * &du;
        s_wv += &w * v.transpose();
        s_vv += &v * v.transpose();
        s_yy += dy.norm_squared();
        w_sum += w;
        v_sum += v;
    }
    // Covariances about the means: the centred state sequence leaves constant residuals.
    let scale = 1.0 / count as f64;
    let (w_mean, v_mean) = (w_sum * scale, v_sum * scale);
    s_wv = s_wv * scale - &w_mean * v_mean.transpose();
    s_vv = s_vv * scale - &v_mean * v_mean.transpose();
    s_yy *= scale;
    if s_vv.trace().is_nan() || s_vv.trace() <= 1e-14 * s_yy {
        return (None, s_vv);
    }
    let gain = match s_vv.clone().cholesky() {
        Some(ch) => ch.solve(&s_wv.transpose()).transpose(),
        None => return (None, s_vv),
    };
    let closed = model.a() - &gain * model.c();
    if spectral_radius(&closed) < 1.0 {
        (Some(gain), s_vv)
    } else {
        (None, s_vv)
    }
}
