//! Allocation-free inference in nalgebra (f64): the neural features `φ_HL`, the prediction
//! `ŷ = θ [φ; 1]` (`φ = φ_HL`, or `[φ_HL; u_NN]` with a linear skip) and their Jacobians
//! with respect to the inputs, for the controller's SQP.
//!
//! Everything here works in **scaled units** (min-max to `[−3, 3]`, see
//! [`crate::data::Scalers`]): `u_NN`, `p`, `φ`, `ŷ` and the Jacobians `∂φ/∂u`, `∂ŷ/∂u` (scaled
//! output per scaled input). [`Network::output_jacobian_physical_into`] converts `∂ŷ/∂u` to
//! physical units (°C per W or per slm, and °C per °C for the `y_ini` columns).
//!
//! All memory is allocated in [`Network::new`]; [`Network::set_context`],
//! [`Network::evaluate`] and [`Network::evaluate_with_jacobian`] write into that workspace.

use super::{Architecture, Weights};
use crate::data::{HankelData, Scalers};
use nalgebra::{DMatrix, DMatrixView, DMatrixViewMut, DVector, DVectorView};

/// Which columns of `u_NN` the Jacobians are taken with respect to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JacobianWrt {
    /// The future inputs `u_f` only: `n_u N` columns (rows `future_offset..` of `u_NN`).
    Future,
    /// The whole `u_NN`: `(n_u + n_y) T_ini + n_u N` columns.
    Full,
}

/// A HyperDNN (or plain DNN) with an output matrix `θ` and its workspace.
#[derive(Debug, Clone)]
pub struct Network {
    arch: Architecture,
    weights: Weights,
    /// `θ = [W b]`, `n_y N × (n_lifted + 1)`.
    theta: DMatrix<f64>,
    scalers: Scalers,
    // workspace
    hyper_z: Vec<DVector<f64>>,
    hyper_out: DVector<f64>,
    w_gen: DMatrix<f64>,
    b_gen: DVector<f64>,
    z: Vec<DVector<f64>>,
    /// The lifted vector `θ` acts on: `φ_HL`, then `u_NN` with a linear skip.
    lifted: DVector<f64>,
    y_hat: DVector<f64>,
    jac: Vec<DMatrix<f64>>,
    dy: DMatrix<f64>,
    jac_cols: usize,
    context_set: bool,
}

/// `out = tanh(W x + b)` without allocating.
fn tanh_layer(out: &mut DVector<f64>, w: &DMatrix<f64>, b: &DVector<f64>, x: DVectorView<f64>) {
    out.copy_from(b);
    out.gemv(1.0, w, &x, 1.0);
    out.apply(|v| *v = v.tanh());
}

/// `out = a b`, column by column with `gemv`: nalgebra's `gemm` hands large products to
/// `matrixmultiply`, which allocates packing buffers; this does not allocate.
fn mat_mul_into(out: &mut DMatrixViewMut<f64>, a: DMatrixView<f64>, b: DMatrixView<f64>) {
    for j in 0..b.ncols() {
        out.column_mut(j).gemv(1.0, &a, &b.column(j), 0.0);
    }
}

impl Network {
    /// A network for `weights` of `arch` with output matrix `theta` (`θ_o^LS` for the
    /// controller, or [`Weights::trained_theta`] to reproduce the training-time network).
    ///
    /// Panics if the shapes do not match the architecture (a loaded [`super::Model`] has been
    /// validated already).
    pub fn new(
        arch: &Architecture,
        weights: Weights,
        theta: DMatrix<f64>,
        scalers: Scalers,
    ) -> Self {
        let h = arch.dims();
        assert_eq!(
            theta.shape(),
            (h.output_dim(), arch.n_lifted() + 1),
            "θ shape"
        );
        let hyper_z = arch
            .hyper_hidden
            .iter()
            .flatten()
            .map(|&n| DVector::zeros(n))
            .collect();
        let z: Vec<_> = arch
            .main_hidden
            .iter()
            .map(|&n| DVector::zeros(n))
            .collect();
        let jac = arch
            .main_hidden
            .iter()
            .map(|&n| DMatrix::zeros(n, h.input_dim()))
            .collect();
        Self {
            hyper_out: DVector::zeros(arch.hyper_output_dim()),
            w_gen: DMatrix::zeros(arch.n_l(), arch.generated_input()),
            b_gen: DVector::zeros(arch.n_l()),
            hyper_z,
            z,
            lifted: DVector::zeros(arch.n_lifted()),
            y_hat: DVector::zeros(h.output_dim()),
            dy: DMatrix::zeros(h.output_dim(), h.input_dim()),
            jac,
            jac_cols: 0,
            context_set: !arch.has_hyper(),
            arch: arch.clone(),
            weights,
            theta,
            scalers,
        }
    }

    /// The architecture.
    pub fn architecture(&self) -> &Architecture {
        &self.arch
    }

    /// The scalers the network was trained with.
    pub fn scalers(&self) -> &Scalers {
        &self.scalers
    }

    /// The output matrix `θ`, `n_y N × (n_lifted + 1)`.
    pub fn theta(&self) -> &DMatrix<f64> {
        &self.theta
    }

    /// The output matrix, to change in place (its shape is the architecture's): what the
    /// controller's online adaptation of the output layer writes.
    pub fn theta_mut(&mut self) -> &mut DMatrix<f64> {
        &mut self.theta
    }

    /// Evaluates the hypernetwork once for the context `p` (scaled past distances,
    /// `T_ini` values, oldest first) and fixes the generated layer `W_l(p), b_l(p)`. A no-op for
    /// a plain DNN. Call it once per control step, before [`Self::evaluate`].
    pub fn set_context(&mut self, p: &[f64]) {
        assert_eq!(p.len(), self.arch.dims().context_dim(), "context length");
        let Some(n_hidden) = self.arch.hyper_hidden.as_ref().map(Vec::len) else {
            return;
        };
        for j in 0..n_hidden {
            let (done, rest) = self.hyper_z.split_at_mut(j);
            let layer = &self.weights.hyper[j];
            match done.last() {
                None => tanh_layer(&mut rest[0], &layer.w, &layer.b, DVectorView::from(p)),
                Some(prev) => tanh_layer(&mut rest[0], &layer.w, &layer.b, prev.as_view()),
            }
        }
        let out_layer = &self.weights.hyper[n_hidden];
        self.hyper_out.copy_from(&out_layer.b);
        match self.hyper_z.last() {
            Some(last) => self.hyper_out.gemv(1.0, &out_layer.w, last, 1.0),
            None => self
                .hyper_out
                .gemv(1.0, &out_layer.w, &DVectorView::from(p), 1.0),
        }
        let (n_l, gi) = self.w_gen.shape();
        for r in 0..n_l {
            for c in 0..gi {
                self.w_gen[(r, c)] = self.hyper_out[r * gi + c];
            }
            self.b_gen[r] = self.hyper_out[n_l * gi + r];
        }
        self.context_set = true;
    }

    /// Scales the physical past distances `d_mm` (mm, oldest first) into `buf` and calls
    /// [`Self::set_context`]. `buf` must have `T_ini` entries; it is overwritten.
    pub fn set_context_physical(&mut self, d_mm: &[f64], buf: &mut [f64]) {
        buf.copy_from_slice(d_mm);
        self.scalers.scale_distances_in_place(buf);
        self.set_context(buf);
    }

    fn forward(&mut self, u_nn: &[f64]) {
        assert!(
            self.context_set,
            "set_context must be called before evaluate"
        );
        assert_eq!(u_nn.len(), self.arch.dims().input_dim(), "u_NN length");
        let n_hidden = self.arch.main_hidden.len();
        for i in 0..n_hidden {
            let (done, rest) = self.z.split_at_mut(i);
            let x = match done.last() {
                None => DVectorView::from(u_nn),
                Some(prev) => prev.as_view(),
            };
            if i < self.arch.n_fixed() {
                let l = &self.weights.fixed[i];
                tanh_layer(&mut rest[0], &l.w, &l.b, x);
            } else {
                tanh_layer(&mut rest[0], &self.w_gen, &self.b_gen, x);
            }
        }
        let n_l = self.arch.n_l();
        self.lifted
            .rows_mut(0, n_l)
            .copy_from(&self.z[n_hidden - 1]);
        if self.arch.linear_skip {
            self.lifted.rows_mut(n_l, u_nn.len()).copy_from_slice(u_nn);
        }
        let n = self.lifted.len();
        self.y_hat.copy_from(&self.theta.column(n));
        self.y_hat
            .gemv(1.0, &self.theta.columns(0, n), &self.lifted, 1.0);
    }

    /// Computes `φ_HL(u_NN, p)` and `ŷ = θ [φ; 1]` for one column `u_NN` (scaled), with the
    /// context of the last [`Self::set_context`]. Read them with [`Self::phi`] and
    /// [`Self::y_hat`].
    pub fn evaluate(&mut self, u_nn: &[f64]) {
        self.forward(u_nn);
    }

    /// Like [`Self::evaluate`], and also the Jacobians `∂φ/∂u` ([`Self::phi_jacobian`]) and
    /// `∂ŷ/∂u` ([`Self::output_jacobian`]) with respect to the columns chosen by `wrt`, by the
    /// chain rule `J_i = diag(1 − z_i²) W_i J_{i−1}`.
    pub fn evaluate_with_jacobian(&mut self, u_nn: &[f64], wrt: JacobianWrt) {
        self.forward(u_nn);
        let h = self.arch.dims();
        let (c0, nc) = match wrt {
            JacobianWrt::Future => (h.future_offset(), h.input_dim() - h.future_offset()),
            JacobianWrt::Full => (0, h.input_dim()),
        };
        self.jac_cols = nc;
        let n_hidden = self.arch.main_hidden.len();
        for i in 0..n_hidden {
            let w = if i < self.arch.n_fixed() {
                &self.weights.fixed[i].w
            } else {
                &self.w_gen
            };
            let (done, rest) = self.jac.split_at_mut(i);
            let mut ji = rest[0].columns_mut(0, nc);
            match done.last() {
                None => ji.copy_from(&w.columns(c0, nc)),
                Some(prev) => mat_mul_into(&mut ji, w.as_view(), prev.columns(0, nc)),
            }
            for (r, zr) in self.z[i].iter().enumerate() {
                let s = 1.0 - zr * zr;
                ji.row_mut(r).scale_mut(s);
            }
        }
        let n_l = self.arch.n_l();
        mat_mul_into(
            &mut self.dy.columns_mut(0, nc),
            self.theta.columns(0, n_l),
            self.jac[n_hidden - 1].columns(0, nc),
        );
        if self.arch.linear_skip {
            // The skip's part of the lifted vector is u_NN itself: its Jacobian selects.
            let mut dy = self.dy.columns_mut(0, nc);
            dy += self.theta.columns(n_l + c0, nc);
        }
    }

    /// The lifted vector of the last evaluation, `n_lifted`: the neural features `φ_HL`,
    /// followed by `u_NN` with a linear skip.
    pub fn phi(&self) -> &DVector<f64> {
        &self.lifted
    }

    /// The prediction `ŷ` of the last evaluation, scaled, `n_y N` stacked `[Ts, Tg, …]`.
    pub fn y_hat(&self) -> &DVector<f64> {
        &self.y_hat
    }

    /// `∂φ_HL/∂u` of the last [`Self::evaluate_with_jacobian`], `n_l × columns` (scaled
    /// units): the network's features only (a linear skip's part is the identity).
    pub fn phi_jacobian(&self) -> nalgebra::DMatrixView<'_, f64> {
        self.jac[self.jac.len() - 1].columns(0, self.jac_cols)
    }

    /// `∂ŷ/∂u` of the last [`Self::evaluate_with_jacobian`], `n_y N × columns` (scaled per
    /// scaled).
    pub fn output_jacobian(&self) -> nalgebra::DMatrixView<'_, f64> {
        self.dy.columns(0, self.jac_cols)
    }

    /// The prediction of the last evaluation in °C, stacked `[Ts, Tg, …]`, into `out`
    /// (`n_y N` entries).
    pub fn y_hat_physical_into(&self, out: &mut [f64]) {
        out.copy_from_slice(self.y_hat.as_slice());
        self.scalers.unscale_outputs_in_place(out);
    }

    /// `∂ŷ/∂u` of the last [`Self::evaluate_with_jacobian`] in physical units, into `out`
    /// (`n_y N × columns`): °C per W and per slm for input columns, °C per °C for `y_ini`
    /// columns. Entry `(r, c)` is `∂ŷ_r/∂u_c · g_u(c) / g_y(r)` with `g` the scaler gains.
    pub fn output_jacobian_physical_into(&self, out: &mut DMatrix<f64>) {
        let h = self.arch.dims();
        let nc = self.jac_cols;
        assert_eq!(out.shape(), (h.output_dim(), nc), "physical Jacobian shape");
        let c0 = h.input_dim() - nc;
        let us = self.scalers.inputs();
        let in_gain = |j: usize| {
            if h.is_input_row(j) {
                us[h.signal_of_row(j)].gain()
            } else {
                self.scalers.output(h.signal_of_row(j)).gain()
            }
        };
        for c in 0..nc {
            let gu = in_gain(c0 + c);
            for r in 0..h.output_dim() {
                out[(r, c)] = self.dy[(r, c)] * gu / self.scalers.output(r % h.ny).gain();
            }
        }
    }

    /// Evaluates every column of a Hankel set (each with its own context), returning
    /// `(Φ: n_lifted × K, Φ_NN: n_y N × K)` in scaled units (`Φ` the lifted vectors).
    /// Allocates the two results (offline use).
    pub fn predict_batch(&mut self, data: &HankelData) -> (DMatrix<f64>, DMatrix<f64>) {
        let k = data.len();
        let mut phi = DMatrix::zeros(self.arch.n_lifted(), k);
        let mut y = DMatrix::zeros(self.arch.dims().output_dim(), k);
        for j in 0..k {
            self.set_context(data.p.column(j).as_slice());
            self.evaluate(data.u_nn.column(j).as_slice());
            phi.column_mut(j).copy_from(self.phi());
            y.column_mut(j).copy_from(&self.y_hat);
        }
        (phi, y)
    }

    /// `∂ŷ/∂u` (scaled, w.r.t. the columns chosen by `wrt`) for every column of a Hankel set.
    /// Allocates one matrix per column (offline use).
    pub fn output_jacobian_batch(
        &mut self,
        data: &HankelData,
        wrt: JacobianWrt,
    ) -> Vec<DMatrix<f64>> {
        (0..data.len())
            .map(|j| {
                self.set_context(data.p.column(j).as_slice());
                self.evaluate_with_jacobian(data.u_nn.column(j).as_slice(), wrt);
                self.output_jacobian().into_owned()
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::hankel::Dims;
    use crate::data::{Horizons, SignalScaler};
    use crate::nn::Preset;
    use crate::signals::OutputSet;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    pub(crate) fn scalers() -> Scalers {
        let s = |min, max| SignalScaler { min, max };
        Scalers {
            power_w: s(1.5, 8.0),
            flow_slm: s(1.0, 6.0),
            ts_c: s(25.0, 60.0),
            tg_c: Some(s(30.0, 200.0)),
            d_mm: s(2.0, 7.0),
        }
    }

    /// The architecture of `preset` predicting `outputs`.
    fn arch_of(preset: Preset, hyper: bool, outputs: OutputSet) -> Architecture {
        Architecture {
            outputs,
            ..preset.architecture(Horizons::default(), hyper)
        }
    }

    fn random_network(arch: &Architecture, seed: u64) -> Network {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut w = Weights::init(arch, &mut rng);
        // Make the hypernetwork's effect large so its errors would show.
        if let Some(out) = w.hyper.last_mut() {
            out.w *= 10.0;
        }
        let theta = DMatrix::from_fn(arch.dims().output_dim(), arch.n_lifted() + 1, |_, _| {
            rng.random_range(-1.0..1.0)
        });
        let mut s = scalers();
        if !arch.outputs.has(crate::signals::OutputSignal::Tg) {
            s.tg_c = None;
        }
        Network::new(arch, w, theta, s)
    }

    fn random_column(h: Dims, rng: &mut ChaCha8Rng) -> (Vec<f64>, Vec<f64>) {
        let x = (0..h.input_dim())
            .map(|_| rng.random_range(-3.0..3.0))
            .collect();
        let p = (0..h.context_dim())
            .map(|_| rng.random_range(-3.0..3.0))
            .collect();
        (x, p)
    }

    #[test]
    fn jacobians_match_central_finite_differences() {
        let (two, one) = (OutputSet::ts_tg(), OutputSet::ts_only());
        let archs = [
            arch_of(Preset::C1, true, two.clone()),
            arch_of(Preset::C3, true, two.clone()),
            arch_of(Preset::C4, true, two.clone()),
            arch_of(Preset::C3, false, two),
            arch_of(Preset::C3, true, one.clone()),
            arch_of(Preset::C3, false, one.clone()),
            with_skip(arch_of(Preset::C1, true, one.clone())),
            with_skip(arch_of(Preset::C3, false, one)),
            with_skip(arch_of(Preset::C3, true, OutputSet::ts_tg())),
        ];
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for arch in &archs {
            let h = arch.dims();
            let mut pred = random_network(arch, 5);
            let (x, p) = random_column(h, &mut rng);
            pred.set_context(&p);
            for wrt in [JacobianWrt::Future, JacobianWrt::Full] {
                pred.evaluate_with_jacobian(&x, wrt);
                let jphi = pred.phi_jacobian().into_owned();
                let jy = pred.output_jacobian().into_owned();
                let c0 = h.input_dim() - jy.ncols();
                let eps = 1e-6;
                let mut err: f64 = 0.0;
                for c in 0..jy.ncols() {
                    let mut xp = x.clone();
                    xp[c0 + c] += eps;
                    pred.evaluate(&xp);
                    let (fp, yp) = (pred.phi().clone(), pred.y_hat().clone());
                    xp[c0 + c] -= 2.0 * eps;
                    pred.evaluate(&xp);
                    // φ_HL's rows: a linear skip's part of the lifted vector is u_NN.
                    let dphi = ((fp - pred.phi()) / (2.0 * eps))
                        .rows(0, arch.n_l())
                        .into_owned();
                    let dy = (yp - pred.y_hat()) / (2.0 * eps);
                    err = err.max((dphi - jphi.column(c)).abs().max());
                    err = err.max((dy - jy.column(c)).abs().max());
                }
                assert!(
                    err < 1e-6,
                    "{:?} (skip {}) {wrt:?}: max error {err}",
                    arch.main_hidden,
                    arch.linear_skip
                );
            }
        }
    }

    fn with_skip(arch: Architecture) -> Architecture {
        Architecture {
            linear_skip: true,
            ..arch
        }
    }

    #[test]
    fn physical_jacobian_matches_finite_differences_in_physical_units() {
        for outputs in [OutputSet::ts_tg(), OutputSet::ts_only()] {
            physical_jacobian_check(&arch_of(Preset::C3, true, outputs.clone()));
            physical_jacobian_check(&with_skip(arch_of(Preset::C1, true, outputs)));
        }
    }

    /// A linear skip adds `θ_z u_NN` to the network's `θ_φ φ_HL + b`: with the network's
    /// columns of `θ` zeroed the prediction is that affine map of the window, whatever the
    /// network, and the lifted vector ends with the window.
    #[test]
    fn a_linear_skip_adds_an_affine_map_of_the_window() {
        let arch = with_skip(arch_of(Preset::C1, true, OutputSet::ts_only()));
        let h = arch.dims();
        assert_eq!(arch.n_lifted(), arch.n_l() + h.input_dim());
        let mut pred = random_network(&arch, 8);
        let mut rng = ChaCha8Rng::seed_from_u64(14);
        let (x, p) = random_column(h, &mut rng);
        pred.set_context(&p);
        pred.evaluate(&x);
        let full = pred.y_hat().clone();
        let n_l = arch.n_l();
        assert_eq!(pred.phi().rows(n_l, h.input_dim()).as_slice(), &x[..]);
        let theta = pred.theta().clone();
        pred.theta_mut().columns_mut(0, n_l).fill(0.0);
        pred.evaluate(&x);
        for r in 0..h.output_dim() {
            let affine: f64 = theta[(r, arch.n_lifted())]
                + (0..h.input_dim())
                    .map(|c| theta[(r, n_l + c)] * x[c])
                    .sum::<f64>();
            assert!((pred.y_hat()[r] - affine).abs() < 1e-12, "row {r}");
        }
        // The network's part is really there in the full prediction.
        assert!((&full - pred.y_hat()).abs().max() > 1e-3);
    }

    fn physical_jacobian_check(arch: &Architecture) {
        let h = arch.dims();
        let mut pred = random_network(arch, 6);
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let (x, p) = random_column(h, &mut rng);
        let s = *pred.scalers();
        pred.set_context(&p);
        pred.evaluate_with_jacobian(&x, JacobianWrt::Full);
        let mut jp = DMatrix::zeros(h.output_dim(), h.input_dim());
        pred.output_jacobian_physical_into(&mut jp);
        // Physical column: u_ini (W, slm), y_ini (°C), u_f (W, slm).
        // Written out here rather than through `Dims::signal_of_row`, which the code under
        // test uses.
        let scaler_of = |j: usize| {
            let (past_y, future) = (2 * h.t_ini, (2 + h.ny) * h.t_ini);
            if j < past_y {
                s.inputs()[j % 2]
            } else if j < future {
                s.output((j - past_y) % h.ny)
            } else {
                s.inputs()[(j - future) % 2]
            }
        };
        let phys: Vec<f64> = x
            .iter()
            .enumerate()
            .map(|(j, &v)| scaler_of(j).unscale(v))
            .collect();
        let eval_phys = |pred: &mut Network, xp: &[f64]| {
            let sc: Vec<f64> = xp
                .iter()
                .enumerate()
                .map(|(j, &v)| scaler_of(j).scale(v))
                .collect();
            pred.evaluate(&sc);
            let mut out = vec![0.0; h.output_dim()];
            pred.y_hat_physical_into(&mut out);
            out
        };
        for c in [0, 3, 12, 14, 25, h.input_dim() - 1] {
            let eps = 1e-5;
            let mut xp = phys.clone();
            xp[c] += eps;
            let a = eval_phys(&mut pred, &xp);
            xp[c] -= 2.0 * eps;
            let b = eval_phys(&mut pred, &xp);
            for r in 0..h.output_dim() {
                let fd = (a[r] - b[r]) / (2.0 * eps);
                assert!(
                    (fd - jp[(r, c)]).abs() < 1e-5 * (1.0 + fd.abs()),
                    "({r},{c}) {fd} vs {}",
                    jp[(r, c)]
                );
            }
        }
    }

    #[test]
    fn context_changes_the_prediction_only_with_a_hypernetwork() {
        let h = Horizons::default();
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let (x, p) = random_column(h.dims(2), &mut rng);
        let p2: Vec<f64> = p.iter().map(|v| -v).collect();
        for (hyper, should_differ) in [(true, true), (false, false)] {
            let mut pred = random_network(&Preset::C3.architecture(h, hyper), 7);
            pred.set_context(&p);
            pred.evaluate(&x);
            let a = pred.y_hat().clone();
            pred.set_context(&p2);
            pred.evaluate(&x);
            let differ = (a - pred.y_hat()).abs().max() > 1e-9;
            assert_eq!(differ, should_differ);
        }
    }
}
