//! Online adaptation of a network's output layer `θ` (issue #30, item 4): a model identified
//! on one day controls the jet of another, whose gains and offsets differ; the features
//! `φ_HL` of the network still describe the jet's dynamics, so the linear layer on top of them
//! is re-estimated from what the loop measures, by recursive least squares with forgetting.
//!
//! Every step, once `T_ini + N` samples have passed without a gap, the window that ended N
//! samples ago is a training pair the offline least squares would have used: its past, the
//! inputs applied since and the outputs measured since. The network's features at that past
//! and those inputs are the regressor, the measured outputs (scaled) the target. The trained
//! `θ` is the prior (worth [`AdaptationSettings::prior_samples`] such pairs), so the estimate
//! moves only as far as the data say.
//!
//! The guard: both the trained and the adapted `θ` predict each new pair before it is learned
//! (the a-priori errors), their mean squares are tracked with the same forgetting, and the
//! network predicts with the adapted `θ` only while its error is the smaller. An adaptation
//! fed by data that do not excite the jet (a long hold) cannot do worse than the model it
//! started from by more than its errors show, and the bounds stay the QP's, whatever `θ`.

use super::config::AdaptationSettings;
use super::{PastWindow, NU};
use crate::nn::Network;
use nalgebra::{DMatrix, DVector};

/// The recursive least squares on `θ` and the samples it learns from, allocated once.
#[derive(Debug, Clone)]
pub struct OutputAdaptation {
    settings: AdaptationSettings,
    t_ini: usize,
    n: usize,
    ny: usize,
    /// The trained `θ`, `n_y N × (n_l + 1)`.
    trained: DMatrix<f64>,
    /// The adapted `θ`.
    adapted: DMatrix<f64>,
    /// The inverse information matrix of the regressor `[φ; 1]`.
    p: DMatrix<f64>,
    /// Exponentially weighted mean squares of the trained and the adapted `θ`'s a-priori
    /// errors (scaled output units²).
    trained_ms: f64,
    adapted_ms: f64,
    /// Pairs learned since the start.
    learned: u64,
    /// The last `T_ini + N` samples without a gap, oldest first: inputs `[P W, q slm, …]`,
    /// outputs `n_y` per sample, distances.
    u: Vec<f64>,
    y: Vec<f64>,
    d: Vec<f64>,
    // Work buffers.
    x: DVector<f64>,
    px: DVector<f64>,
    target: DVector<f64>,
    err: DVector<f64>,
    u_nn: Vec<f64>,
    d_buf: Vec<f64>,
    p_buf: Vec<f64>,
}

impl OutputAdaptation {
    /// An adaptation of `net`'s `θ` for windows of `t_ini` past and `n` future samples (the
    /// network's own horizons).
    pub fn new(net: &Network, t_ini: usize, n: usize, settings: AdaptationSettings) -> Self {
        let h = net.architecture().dims();
        let theta = net.theta().clone();
        let m = theta.ncols();
        let cap = t_ini + n;
        Self {
            settings,
            t_ini,
            n,
            ny: h.ny,
            p: DMatrix::identity(m, m) / settings.prior_samples,
            adapted: theta.clone(),
            trained: theta,
            trained_ms: 0.0,
            adapted_ms: 0.0,
            learned: 0,
            u: Vec::with_capacity((cap + 1) * NU),
            y: Vec::with_capacity((cap + 1) * h.ny),
            d: Vec::with_capacity(cap + 1),
            x: DVector::zeros(m),
            px: DVector::zeros(m),
            target: DVector::zeros(h.output_dim()),
            err: DVector::zeros(h.output_dim()),
            u_nn: vec![0.0; h.input_dim()],
            d_buf: vec![0.0; h.context_dim()],
            p_buf: vec![0.0; h.context_dim()],
        }
    }

    /// The pairs learned since the start.
    pub fn learned(&self) -> u64 {
        self.learned
    }

    /// The adapted `θ`.
    pub fn adapted(&self) -> &DMatrix<f64> {
        &self.adapted
    }

    /// Whether the network predicts with the adapted `θ` (its recent errors the smaller).
    pub fn in_use(&self) -> bool {
        self.learned > 0 && self.adapted_ms < self.trained_ms
    }

    /// Forgets the samples (a gap); what was learned is kept.
    pub fn clear_samples(&mut self) {
        self.u.clear();
        self.y.clear();
        self.d.clear();
    }

    /// Forgets everything learned (a new run) and gives `net` the trained `θ` again.
    pub fn reset(&mut self, net: &mut Network) {
        self.clear_samples();
        self.adapted.copy_from(&self.trained);
        let m = self.p.nrows();
        self.p = DMatrix::identity(m, m) / self.settings.prior_samples;
        self.trained_ms = 0.0;
        self.adapted_ms = 0.0;
        self.learned = 0;
        net.theta_mut().copy_from(&self.trained);
    }

    /// Takes the newest sample of `past` (or all of it after a gap), learns from the window
    /// that ended N samples ago if there is one, and leaves in `net` the `θ` to predict with.
    /// The network's context is left at that window's: set the step's context after this.
    pub fn observe(&mut self, past: &PastWindow, net: &mut Network) {
        self.take(past);
        if self.d.len() == self.t_ini + self.n {
            self.learn(net);
        }
        let theta = if self.in_use() {
            &self.adapted
        } else {
            &self.trained
        };
        net.theta_mut().copy_from(theta);
    }

    /// Appends the newest sample of `past` if the window follows the samples kept (its
    /// older entries are theirs), or starts again from the window.
    fn take(&mut self, past: &PastWindow) {
        let (t, ny) = (past.d.len(), self.ny);
        let kept = self.d.len();
        let older = t.saturating_sub(1);
        let follows = t >= 1
            && kept >= older
            && kept > 0
            && past.u[..older]
                .iter()
                .zip(self.u[NU * (kept - older)..].chunks(NU))
                .all(|(a, b)| [a.power_w, a.flow_slm] == b[..])
            && past.y[..older * ny] == self.y[(kept - older) * ny..]
            && past.d[..older] == self.d[kept - older..];
        if !follows {
            self.clear_samples();
        }
        let new = if follows { older } else { 0 };
        for u in &past.u[new..] {
            self.u.extend_from_slice(&[u.power_w, u.flow_slm]);
        }
        self.y.extend_from_slice(&past.y[new * ny..]);
        self.d.extend_from_slice(&past.d[new..]);
        let cap = self.t_ini + self.n;
        if self.d.len() > cap {
            let drop = self.d.len() - cap;
            self.u.drain(..drop * NU);
            self.y.drain(..drop * ny);
            self.d.drain(..drop);
        }
    }

    /// One recursive-least-squares step on the window of the samples kept (`T_ini + N`).
    fn learn(&mut self, net: &mut Network) {
        let (t, ny) = (self.t_ini, self.ny);
        let s = net.scalers();
        s.scale_u_nn_into(
            &self.u[..NU * t],
            &self.y[..t * ny],
            &self.u[NU * t..],
            &mut self.u_nn,
        );
        self.target
            .as_mut_slice()
            .copy_from_slice(&self.y[t * ny..]);
        s.scale_outputs_in_place(self.target.as_mut_slice());
        if net.architecture().has_hyper() {
            // The context: the distances ending with the one over the first future interval.
            self.d_buf.copy_from_slice(&self.d[1..=t]);
            net.set_context_physical(&self.d_buf, &mut self.p_buf);
        }
        net.evaluate(&self.u_nn);
        let n_l = net.phi().len();
        self.x.rows_mut(0, n_l).copy_from(net.phi());
        self.x[n_l] = 1.0;
        let lambda = self.settings.forgetting;
        // The trained θ's a-priori error, then the adapted one's (the one learned from).
        self.err.copy_from(&self.target);
        self.err.gemv(-1.0, &self.trained, &self.x, 1.0);
        self.trained_ms = lambda * self.trained_ms + (1.0 - lambda) * self.err.norm_squared();
        self.err.copy_from(&self.target);
        self.err.gemv(-1.0, &self.adapted, &self.x, 1.0);
        self.adapted_ms = lambda * self.adapted_ms + (1.0 - lambda) * self.err.norm_squared();
        // k = P x / (λ + xᵀ P x); θ += e kᵀ; P = (P − k (P x)ᵀ) / λ.
        self.px.gemv(1.0, &self.p, &self.x, 0.0);
        let denom = lambda + self.x.dot(&self.px);
        self.adapted.ger(1.0 / denom, &self.err, &self.px, 1.0);
        self.p.ger(-1.0 / denom, &self.px, &self.px, 1.0);
        self.p /= lambda;
        self.learned += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::{generate, GenerateSettings, HankelData};
    use crate::nn::ensemble::load_members;
    use crate::nn::Model;
    use crate::plant::Inputs;

    fn shipped_member() -> Model {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/npv-c3");
        load_members(&dir).unwrap().swap_remove(0)
    }

    fn series(samples: usize, seed: u64) -> crate::data::TimeSeries {
        generate(&GenerateSettings {
            samples,
            seed,
            ..GenerateSettings::default()
        })
        .unwrap()
    }

    /// Feeds the samples of `ts` to `a` as a controller's past windows arrive, one a step.
    fn feed(a: &mut OutputAdaptation, net: &mut Network, ts: &crate::data::TimeSeries, t: usize) {
        let ny = ts.ny();
        for k in t..=ts.len() {
            let u = (k - t..k)
                .map(|i| Inputs {
                    power_w: ts.u[i][0],
                    flow_slm: ts.u[i][1],
                })
                .collect();
            let y = (k - t..k).flat_map(|i| ts.y[i].clone()).collect();
            let past = PastWindow::from_parts(u, y, ts.d[k - t..k].to_vec(), ny);
            a.observe(&past, net);
        }
    }

    /// Without forgetting, the recursive estimate is the batch least squares with the trained
    /// θ as prior, `θ = (w θ₀ + T Xᵀ)(w I + X Xᵀ)⁻¹`, on the windows the training builds
    /// (`HankelData`, another path to the same pairs).
    #[test]
    fn the_recursive_estimate_is_the_batch_least_squares_with_the_prior() {
        let model = shipped_member();
        let mut net = model.network();
        let h = net.architecture().dims();
        let settings = AdaptationSettings {
            enabled: true,
            forgetting: 1.0,
            prior_samples: 5.0,
        };
        let mut a = OutputAdaptation::new(&net, h.t_ini, h.n, settings);
        let ts = series(120, 7);
        feed(&mut a, &mut net, &ts, h.t_ini);
        let windows = ts.len() - (h.t_ini + h.n) + 1;
        assert_eq!(a.learned(), windows as u64);

        let scaled = net.scalers().scale_series(&ts);
        let data = HankelData::build(&scaled, crate::data::Horizons::default()).unwrap();
        assert_eq!(data.len(), windows);
        let mut reference = model.network();
        let (phi, _) = reference.predict_batch(&data);
        let x = crate::nn::lifted::with_ones_row(&phi);
        let m = x.nrows();
        let w = settings.prior_samples;
        let theta0 = model.theta_ls();
        let lhs = DMatrix::identity(m, m) * w + &x * x.transpose();
        let rhs = &theta0 * w + &data.y_f * x.transpose();
        let want = rhs * lhs.try_inverse().unwrap();
        let err = (a.adapted() - &want).abs().max();
        assert!(err < 1e-6 * want.abs().max(), "largest difference {err}");
        assert!((a.adapted() - &theta0).abs().max() > 1e-3, "it moved");
    }

    /// On the jet the model was trained on, measured 3 °C too hot, the adapted θ learns the
    /// offset and the guard hands it to the network; on the jet itself the guard keeps
    /// whichever θ predicts better, and the network always holds the one it chose.
    #[test]
    fn the_guard_uses_the_adapted_layer_only_while_it_predicts_better() {
        let model = shipped_member();
        let mut net = model.network();
        let h = net.architecture().dims();
        let settings = AdaptationSettings {
            enabled: true,
            ..AdaptationSettings::default()
        };
        let mut a = OutputAdaptation::new(&net, h.t_ini, h.n, settings);
        assert!(!a.in_use(), "nothing learned yet");
        let mut hot = series(400, 11);
        for y in &mut hot.y {
            y[0] += 3.0;
        }
        feed(&mut a, &mut net, &hot, h.t_ini);
        assert!(a.in_use(), "a 3 °C error is the adapted layer's to remove");
        assert_eq!(net.theta(), a.adapted());
        assert!(
            a.adapted_ms < 0.5 * a.trained_ms,
            "{} {}",
            a.adapted_ms,
            a.trained_ms
        );

        a.reset(&mut net);
        assert!(!a.in_use() && a.learned() == 0);
        assert_eq!(net.theta(), &model.theta_ls());
    }
}
