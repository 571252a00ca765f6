//! NPV-DeePC (and Neural DeePC, the same with the plain DNN) as a [`Predictor`]: the paper's
//! eq. NpvDeePC with the slack of the kernel constraint penalised in the cost,
//!
//! `y = θ_o^LS [φ_HL(u_NN(u), p); 1] + g̃`,   cost `λ_g ‖g̃‖² + λ_s ‖M g̃‖²`,   `M = [Φ_HL; 1ᵀ] Y_f^†`,
//!
//! (shared/docs/npv-deepc-online.md). The network works in scaled units; this adapter feeds it
//! scaled inputs and returns physical predictions (°C) and Jacobians (°C per W or slm), with
//! `g̃` kept in scaled output units (so λ_g and λ_s weigh the network's own units).
//!
//! A controller horizon shorter than the network's (the dose experiment's N = 5 on a network
//! trained for N = 10) holds the last planned input over the remaining steps and uses the first
//! N predicted outputs.

use super::adapt::OutputAdaptation;
use super::config::NeuralSettings;
use super::sqp::Predictor;
use super::{ControlError, PastWindow, NU};
use crate::nn::{JacobianWrt, Model, Network};
use crate::signals::OutputSet;
use nalgebra::DMatrix;

/// The HyperDNN (or plain DNN) and its buffers, allocated once.
#[derive(Debug, Clone)]
pub struct NeuralPredictor {
    net: Network,
    /// The outputs the network predicts (its architecture's).
    outputs: OutputSet,
    t_ini: usize,
    n: usize,
    n_model: usize,
    hyper: bool,
    u_nn: Vec<f64>,
    p_buf: Vec<f64>,
    d_buf: Vec<f64>,
    y_model: Vec<f64>,
    jac_model: DMatrix<f64>,
    cost: DMatrix<f64>,
    map: DMatrix<f64>,
    /// The output layer's online adaptation, if configured.
    adaptation: Option<OutputAdaptation>,
}

impl NeuralPredictor {
    /// An adapter for `model` with controller horizon `n` (≤ the model's).
    pub fn new(
        model: &Model,
        t_ini: usize,
        n: usize,
        settings: &NeuralSettings,
    ) -> Result<Self, ControlError> {
        let net = model.network();
        let arch = net.architecture().clone();
        let h = arch.dims();
        if h.t_ini != t_ini || n == 0 || n > h.n {
            return Err(ControlError::Setup(format!(
                "model horizons T_ini {} N {} cannot serve T_ini {t_ini} N {n}: set the \
                 configuration's [horizons] t_ini to {} and n (n_dose) to at most {}, or train \
                 a model for these (`appj train --t-ini {t_ini} --horizon {n}`)",
                h.t_ini, h.n, h.t_ini, h.n
            )));
        }
        let ny = h.ny;
        let out = h.output_dim();
        let m = model.m();
        let cost = DMatrix::identity(out, out) * settings.lambda_g
            + m.transpose() * &m * settings.lambda_s;
        let cost = (&cost + cost.transpose()) * 0.5;
        let scalers = net.scalers();
        let mut map = DMatrix::zeros(ny * n, out);
        for r in 0..ny * n {
            map[(r, r)] = 1.0 / scalers.output(r % ny).gain();
        }
        let adaptation = settings
            .adaptation
            .enabled
            .then(|| OutputAdaptation::new(&net, h.t_ini, h.n, settings.adaptation));
        Ok(Self {
            adaptation,
            outputs: arch.outputs.clone(),
            hyper: arch.has_hyper(),
            t_ini,
            n,
            n_model: h.n,
            u_nn: vec![0.0; h.input_dim()],
            p_buf: vec![0.0; h.context_dim()],
            d_buf: vec![0.0; h.context_dim()],
            y_model: vec![0.0; out],
            jac_model: DMatrix::zeros(out, NU * h.n),
            cost,
            map,
            net,
        })
    }

    /// The network.
    pub fn network(&self) -> &Network {
        &self.net
    }

    /// The output layer's online adaptation, if configured.
    pub fn adaptation(&self) -> Option<&OutputAdaptation> {
        self.adaptation.as_ref()
    }
}

impl Predictor for NeuralPredictor {
    fn outputs(&self) -> &OutputSet {
        &self.outputs
    }

    fn t_ini(&self) -> usize {
        self.t_ini
    }

    fn horizon(&self) -> usize {
        self.n
    }

    /// The hypernetwork's context is the last T_ini distances ending with the one over the
    /// coming interval (see `crate::data::hankel`).
    fn set_context(&mut self, past: &PastWindow, distance_mm: f64) -> Result<(), ControlError> {
        past.validate(self.t_ini)?;
        past.require_outputs(&self.outputs, "the network")?;
        if let Some(a) = self.adaptation.as_mut() {
            a.observe(past, &mut self.net);
        }
        let ny = self.outputs.len();
        let s = self.net.scalers();
        let us = s.inputs();
        for (i, u) in past.u.iter().enumerate() {
            self.u_nn[NU * i] = us[0].scale(u.power_w);
            self.u_nn[NU * i + 1] = us[1].scale(u.flow_slm);
        }
        let past_y = NU * self.t_ini;
        for (k, y) in past.y.iter().enumerate() {
            self.u_nn[past_y + k] = s.output(k % ny).scale(*y);
        }
        if self.hyper {
            let t = self.t_ini;
            self.d_buf[..t - 1].copy_from_slice(&past.d[1..]);
            self.d_buf[t - 1] = distance_mm;
            self.net.set_context_physical(&self.d_buf, &mut self.p_buf);
        }
        Ok(())
    }

    fn predict(&mut self, u: &[f64], y: &mut [f64], jacobian: Option<&mut DMatrix<f64>>) {
        let us = self.net.scalers().inputs();
        let ny = self.outputs.len();
        let f0 = (NU + ny) * self.t_ini;
        for i in 0..self.n_model {
            let src = NU * i.min(self.n - 1);
            for c in 0..NU {
                self.u_nn[f0 + NU * i + c] = us[c].scale(u[src + c]);
            }
        }
        match jacobian {
            None => self.net.evaluate(&self.u_nn),
            Some(jac) => {
                self.net
                    .evaluate_with_jacobian(&self.u_nn, JacobianWrt::Future);
                self.net.output_jacobian_physical_into(&mut self.jac_model);
                let (rows, last) = (ny * self.n, NU * (self.n - 1));
                for r in 0..rows {
                    for c in 0..NU * self.n {
                        jac[(r, c)] = self.jac_model[(r, c)];
                    }
                    // The held tail acts through the last planned input.
                    for c in NU * self.n..NU * self.n_model {
                        jac[(r, last + c % NU)] += self.jac_model[(r, c)];
                    }
                }
            }
        }
        self.net.y_hat_physical_into(&mut self.y_model);
        y.copy_from_slice(&self.y_model[..ny * self.n]);
    }

    fn is_linear(&self) -> bool {
        false
    }

    fn extra_cost(&self) -> DMatrix<f64> {
        self.cost.clone()
    }

    fn extra_map(&self) -> DMatrix<f64> {
        self.map.clone()
    }

    fn reset(&mut self) {
        if let Some(a) = self.adaptation.as_mut() {
            a.reset(&mut self.net);
        }
    }
}
