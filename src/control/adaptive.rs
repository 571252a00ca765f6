//! Online adaptation of the neural predictors' output layer θ from the closed loop's own
//! samples: what a trained network got wrong about this jet (a steady bias where the loop
//! settles, a gain or a time constant) is corrected from the measurements, with nothing the
//! simulator knows.
//!
//! Every step the newest sample joins a history of the last T_ini + N consecutive samples; once
//! it is full, the oldest window of it is a complete Hankel column `(u_NN, p, Y_f)` of the jet
//! as it is. Its features `φ̄ = [φ_HL(u_NN, p); 1]` (the fixed network) and targets `Y_f` update
//! an exponentially weighted least-squares estimate of θ that is pulled towards the offline
//! `θ_LS` (a regularised forgetting, so that directions the closed loop does not excite keep
//! the offline values instead of winding up):
//!
//! `R ← λ R + φ̄ φ̄ᵀ + (1 − λ) μ I`,  `S ← λ S + Y_f φ̄ᵀ + (1 − λ) μ θ_LS`,  `θ = S R⁻¹`,
//!
//! starting from `R = μ I`, `S = μ θ_LS` (so `θ = θ_LS`). `λ` is the forgetting factor per
//! sample and `μ` the weight of the prior in columns. The estimate is **bounded and watched**:
//! the a-priori errors of the adapted θ and of θ_LS on each new column are averaged with the
//! same forgetting, and θ falls back to θ_LS (and the estimate restarts) when the adapted one
//! does worse on the recent data, moves further than `max_change` (relative, Frobenius) from
//! θ_LS, or is not finite.

use super::{PastWindow, NU, NY};
use crate::nn::Predictor as Network;
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Settings of the online output layer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdaptationSettings {
    /// Adapt θ online (NPV-DeePC and Neural DeePC).
    pub enabled: bool,
    /// Forgetting factor λ per sample, in (0, 1): the memory is about 1/(1 − λ) samples.
    pub forgetting: f64,
    /// Weight μ of the prior θ_LS, in columns.
    pub prior_weight: f64,
    /// Largest relative distance ‖θ − θ_LS‖_F / ‖θ_LS‖_F before θ falls back to θ_LS.
    pub max_change: f64,
}

impl Default for AdaptationSettings {
    fn default() -> Self {
        Self {
            enabled: false,
            forgetting: 0.98,
            prior_weight: 5.0,
            max_change: 0.5,
        }
    }
}

impl AdaptationSettings {
    /// Checks the ranges; the error names the setting.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.forgetting > 0.0 && self.forgetting < 1.0) {
            return Err(format!(
                "adaptation.forgetting must be in (0, 1), got {}",
                self.forgetting
            ));
        }
        for (name, v) in [
            ("adaptation.prior_weight", self.prior_weight),
            ("adaptation.max_change", self.max_change),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be a finite number > 0, got {v}"));
            }
        }
        Ok(())
    }
}

/// What the adaptation did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct AdaptationCounters {
    /// Columns learnt from.
    pub updates: u64,
    /// Falls back to θ_LS.
    pub fallbacks: u64,
}

/// The online estimate of θ and the history it learns from.
#[derive(Debug, Clone)]
pub struct OutputLayerRls {
    settings: AdaptationSettings,
    t_ini: usize,
    n: usize,
    theta_ls: DMatrix<f64>,
    theta: DMatrix<f64>,
    r: DMatrix<f64>,
    s: DMatrix<f64>,
    /// Scaled samples `(u, y, d)` of the jet, consecutive, oldest first.
    history: VecDeque<([f64; NU], [f64; NY], f64)>,
    /// Exponentially weighted a-priori squared errors of θ and θ_LS.
    err_adapted: f64,
    err_prior: f64,
    counters: AdaptationCounters,
    /// The fixed network with θ_LS, for the features of history columns.
    probe: Network,
    // Work buffers, allocated once.
    u_nn: Vec<f64>,
    p: Vec<f64>,
    phi_bar: DVector<f64>,
    y_f: DVector<f64>,
    residual: DVector<f64>,
    work: DMatrix<f64>,
    theta_t: DMatrix<f64>,
}

impl OutputLayerRls {
    /// An estimate starting at `net`'s θ (its θ_LS), for past horizon `t_ini`.
    pub fn new(net: &Network, t_ini: usize, settings: AdaptationSettings) -> Result<Self, String> {
        settings.validate()?;
        let h = net.architecture().horizons;
        let theta_ls = net.theta().clone();
        let cols = theta_ls.ncols();
        let mu = settings.prior_weight;
        Ok(Self {
            t_ini,
            n: h.n,
            r: DMatrix::identity(cols, cols) * mu,
            s: &theta_ls * mu,
            theta: theta_ls.clone(),
            theta_ls,
            history: VecDeque::with_capacity(t_ini + h.n + 1),
            err_adapted: 0.0,
            err_prior: 0.0,
            counters: AdaptationCounters::default(),
            u_nn: vec![0.0; h.input_dim()],
            p: vec![0.0; h.context_dim()],
            phi_bar: DVector::zeros(cols),
            y_f: DVector::zeros(h.output_dim()),
            residual: DVector::zeros(h.output_dim()),
            work: DMatrix::zeros(cols, cols),
            theta_t: DMatrix::zeros(cols, h.output_dim()),
            probe: net.clone(),
            settings,
        })
    }

    /// The current estimate of θ (scaled units).
    pub fn theta(&self) -> &DMatrix<f64> {
        &self.theta
    }

    /// The counters so far.
    pub fn counters(&self) -> AdaptationCounters {
        self.counters
    }

    /// Forgets the history (not the estimate): the next window does not follow the last one.
    pub fn break_history(&mut self) {
        self.history.clear();
    }

    /// Forgets everything: θ back to θ_LS.
    pub fn reset(&mut self) {
        self.history.clear();
        self.restart();
    }

    fn restart(&mut self) {
        let mu = self.settings.prior_weight;
        self.r.fill_with_identity();
        self.r *= mu;
        self.s.copy_from(&self.theta_ls);
        self.s *= mu;
        self.theta.copy_from(&self.theta_ls);
        self.err_adapted = 0.0;
        self.err_prior = 0.0;
    }

    /// Takes in the step's window (`continues`: it is the last step's shifted by one sample)
    /// and, when a complete column is at hand, updates θ. Returns whether θ changed.
    pub fn observe(&mut self, past: &PastWindow, continues: bool) -> bool {
        let scalers = *self.probe.scalers();
        let (us, ys) = (scalers.inputs(), scalers.outputs());
        let scaled = |u: &crate::plant::Inputs, y: &crate::plant::Outputs, d: f64| {
            (
                [us[0].scale(u.power_w), us[1].scale(u.flow_slm)],
                [ys[0].scale(y.ts_c), ys[1].scale(y.tg_c)],
                scalers.d_mm.scale(d),
            )
        };
        if continues && !self.history.is_empty() {
            let k = past.u.len() - 1;
            self.history
                .push_back(scaled(&past.u[k], &past.y[k], past.d[k]));
        } else {
            self.history.clear();
            for k in 0..past.u.len() {
                self.history
                    .push_back(scaled(&past.u[k], &past.y[k], past.d[k]));
            }
        }
        let depth = self.t_ini + self.n;
        if self.history.len() < depth {
            return false;
        }
        while self.history.len() > depth {
            self.history.pop_front();
        }
        self.update();
        true
    }

    /// One column from the history: `u_NN`, `p` and `Y_f` of its oldest window.
    fn update(&mut self) {
        let probe = &mut self.probe;
        let t = self.t_ini;
        for (i, (u, y, d)) in self.history.iter().enumerate() {
            if i < t {
                self.u_nn[NU * i..NU * i + NU].copy_from_slice(u);
                self.u_nn[NU * t + NY * i..NU * t + NY * i + NY].copy_from_slice(y);
            } else {
                let j = i - t;
                let f = (NU + NY) * t + NU * j;
                self.u_nn[f..f + NU].copy_from_slice(u);
                self.y_f[NY * j] = y[0];
                self.y_f[NY * j + 1] = y[1];
            }
            // The context d(k − T_ini + 1 … k), k the first predicted sample.
            if (1..=t).contains(&i) {
                self.p[i - 1] = *d;
            }
        }
        probe.set_context(&self.p);
        probe.evaluate(&self.u_nn);
        let n_l = probe.phi().len();
        self.phi_bar.rows_mut(0, n_l).copy_from(probe.phi());
        self.phi_bar[n_l] = 1.0;
        // A-priori errors of the offline and of the adapted output layer.
        self.residual.copy_from(&self.y_f);
        self.residual -= probe.y_hat();
        let e_prior = self.residual.norm_squared();
        self.residual.copy_from(&self.y_f);
        self.residual.gemv(-1.0, &self.theta, &self.phi_bar, 1.0);
        let e_adapted = self.residual.norm_squared();
        let lambda = self.settings.forgetting;
        self.err_prior = lambda * self.err_prior + e_prior;
        self.err_adapted = lambda * self.err_adapted + e_adapted;
        // R ← λR + φ̄φ̄ᵀ + (1 − λ)μI ; S ← λS + Y_f φ̄ᵀ + (1 − λ)μ θ_LS.
        let leak = (1.0 - lambda) * self.settings.prior_weight;
        self.r *= lambda;
        self.r.ger(1.0, &self.phi_bar, &self.phi_bar, 1.0);
        for i in 0..self.r.nrows() {
            self.r[(i, i)] += leak;
        }
        self.s *= lambda;
        self.s.ger(1.0, &self.y_f, &self.phi_bar, 1.0);
        self.s.zip_apply(&self.theta_ls, |s, t| *s += leak * t);
        // θᵀ = R⁻¹ Sᵀ (R is symmetric positive definite: it holds μ(1 − λ) I at least).
        self.work.copy_from(&self.r);
        let work = std::mem::replace(&mut self.work, DMatrix::zeros(0, 0));
        self.theta_t.tr_copy_from(&self.s);
        let solved = match work.cholesky() {
            Some(chol) => {
                chol.solve_mut(&mut self.theta_t);
                self.work = chol.unpack_dirty();
                true
            }
            None => {
                self.work = DMatrix::zeros(self.r.nrows(), self.r.ncols());
                false
            }
        };
        self.counters.updates += 1;
        if solved {
            self.theta.tr_copy_from(&self.theta_t);
        }
        let distance = self
            .theta
            .iter()
            .zip(self.theta_ls.iter())
            .map(|(a, b)| (a - b) * (a - b))
            .sum::<f64>()
            .sqrt();
        let change = distance / self.theta_ls.norm().max(1e-12);
        let misbehaves = !solved
            || !self.theta.iter().all(|v| v.is_finite())
            || change > self.settings.max_change
            || self.err_adapted > self.err_prior;
        if misbehaves {
            tracing::debug!(change, "adapted output layer falls back to θ_LS");
            self.counters.fallbacks += 1;
            self.restart();
        }
    }
}
