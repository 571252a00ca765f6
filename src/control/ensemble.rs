//! An ensemble of HyperDNNs as one [`Predictor`]: the mean of the members' predictions and
//! Jacobians, and the mean of their kernel costs, so the QP keeps the single network's shape
//! (one `g̃` in scaled output units). Members must share the scalers (trained on one series).

use super::config::NeuralSettings;
use super::neural::NeuralPredictor;
use super::sqp::Predictor;
use super::{ControlError, PastWindow, NU};
use crate::nn::Model;
use crate::signals::OutputSet;
use nalgebra::DMatrix;

/// Several networks averaged, with their buffers allocated once (a step allocates nothing).
#[derive(Debug, Clone)]
pub struct EnsemblePredictor {
    members: Vec<NeuralPredictor>,
    y: Vec<f64>,
    jac: DMatrix<f64>,
    cost: DMatrix<f64>,
    map: DMatrix<f64>,
}

impl EnsemblePredictor {
    /// An ensemble of `models` (at least one) with controller horizon `n`.
    pub fn new(
        models: &[Model],
        t_ini: usize,
        n: usize,
        settings: &NeuralSettings,
    ) -> Result<Self, ControlError> {
        let members = models
            .iter()
            .map(|m| NeuralPredictor::new(m, t_ini, n, settings))
            .collect::<Result<Vec<_>, _>>()?;
        let first = members
            .first()
            .ok_or_else(|| ControlError::Setup("an ensemble needs at least one model".into()))?;
        let scalers = first.network().scalers();
        if let Some(i) = members
            .iter()
            .position(|m| m.network().scalers() != scalers)
        {
            return Err(ControlError::Setup(format!(
                "ensemble member {i} was trained with other scalers than member 0"
            )));
        }
        let k = members.len() as f64;
        let map = first.extra_map();
        let out = map.nrows();
        // The cost is on g̃, of the network's output size (its horizon, which the controller's
        // may be shorter than).
        let w = map.ncols();
        let mut cost = DMatrix::zeros(w, w);
        for m in &members {
            cost += m.extra_cost() / k;
        }
        Ok(Self {
            y: vec![0.0; out],
            jac: DMatrix::zeros(out, NU * n),
            cost,
            map,
            members,
        })
    }
}

impl Predictor for EnsemblePredictor {
    fn outputs(&self) -> &OutputSet {
        self.members[0].outputs()
    }

    fn t_ini(&self) -> usize {
        self.members[0].t_ini()
    }

    fn horizon(&self) -> usize {
        self.members[0].horizon()
    }

    fn set_context(&mut self, past: &PastWindow, distance_mm: f64) -> Result<(), ControlError> {
        for m in &mut self.members {
            m.set_context(past, distance_mm)?;
        }
        Ok(())
    }

    fn predict(&mut self, u: &[f64], y: &mut [f64], mut jacobian: Option<&mut DMatrix<f64>>) {
        let k = self.members.len() as f64;
        y.fill(0.0);
        if let Some(j) = jacobian.as_deref_mut() {
            j.fill(0.0);
        }
        for m in &mut self.members {
            match jacobian.as_deref_mut() {
                Some(j) => {
                    m.predict(u, &mut self.y, Some(&mut self.jac));
                    for (a, b) in j.iter_mut().zip(self.jac.iter()) {
                        *a += b / k;
                    }
                }
                None => m.predict(u, &mut self.y, None),
            }
            for (a, b) in y.iter_mut().zip(&self.y) {
                *a += b / k;
            }
        }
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
        for m in &mut self.members {
            m.reset();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::predictor_tests::{
        assert_jacobian_matches_central_differences, window_at_5mm,
    };
    use super::*;
    use crate::nn::ensemble::load_members;

    /// The first network of the shipped seed model `seed`.
    fn network_of_seed(seed: u32) -> Model {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join(format!("models/seeds/c3-seed{seed}"));
        load_members(&dir).unwrap().swap_remove(0)
    }

    /// The ensemble against its members run one by one, and its Jacobian against central
    /// differences of its own prediction.
    #[test]
    fn an_ensemble_predicts_the_mean_of_its_members() {
        let models = [network_of_seed(1), network_of_seed(2)];
        let settings = NeuralSettings::default();
        let n = 10;
        let mut ensemble = EnsemblePredictor::new(&models, 5, n, &settings).unwrap();
        let mut singles: Vec<NeuralPredictor> = models
            .iter()
            .map(|m| NeuralPredictor::new(m, 5, n, &settings).unwrap())
            .collect();
        let u: Vec<f64> = (0..2 * n)
            .map(|k| {
                if k % 2 == 0 {
                    4.0 + 0.1 * k as f64
                } else {
                    2.5
                }
            })
            .collect();
        ensemble.set_context(&window_at_5mm(), 5.0).unwrap();
        let (mut y, mut jac) = (vec![0.0; 2 * n], DMatrix::zeros(2 * n, NU * n));
        ensemble.predict(&u, &mut y, Some(&mut jac));

        let (mut y_mean, mut jac_mean) = (vec![0.0; 2 * n], DMatrix::zeros(2 * n, NU * n));
        let mut cost_mean = DMatrix::zeros(2 * n, 2 * n);
        for s in &mut singles {
            s.set_context(&window_at_5mm(), 5.0).unwrap();
            let (mut ys, mut js) = (vec![0.0; 2 * n], DMatrix::zeros(2 * n, NU * n));
            s.predict(&u, &mut ys, Some(&mut js));
            for (a, b) in y_mean.iter_mut().zip(&ys) {
                *a += b / 2.0;
            }
            jac_mean += js / 2.0;
            cost_mean += s.extra_cost() / 2.0;
        }
        for (a, b) in y.iter().zip(&y_mean) {
            assert!((a - b).abs() < 1e-9, "{a} vs {b}");
        }
        assert!((&jac - &jac_mean).amax() < 1e-9);
        assert!((ensemble.extra_cost() - cost_mean).amax() < 1e-9 * ensemble.cost.amax());
        assert_eq!(ensemble.extra_map(), singles[0].extra_map());
        // The two networks do differ, so the mean is not one of them.
        let mut y0 = vec![0.0; 2 * n];
        singles[0].predict(&u, &mut y0, None);
        assert!(y.iter().zip(&y0).any(|(a, b)| (a - b).abs() > 1e-3));

        assert_jacobian_matches_central_differences(&mut ensemble, &u, &jac);
    }

    /// The dose's horizon (5) on networks trained for 10: the cost stays on the network's g̃.
    #[test]
    fn a_shorter_controller_horizon_keeps_the_networks_cost() {
        let models = [network_of_seed(1), network_of_seed(2)];
        let settings = NeuralSettings::default();
        let ensemble = EnsemblePredictor::new(&models, 5, 5, &settings).unwrap();
        let single = NeuralPredictor::new(&models[0], 5, 5, &settings).unwrap();
        assert_eq!(ensemble.extra_cost().shape(), single.extra_cost().shape());
        assert_eq!(ensemble.extra_map(), single.extra_map());
    }

    #[test]
    fn members_with_other_scalers_or_horizons_are_refused() {
        let a = network_of_seed(1);
        let mut b = network_of_seed(2);
        b.meta.scalers.ts_c.max += 1.0;
        let e = EnsemblePredictor::new(&[a.clone(), b], 5, 10, &NeuralSettings::default())
            .err()
            .unwrap();
        assert!(e.to_string().contains("scalers"), "{e}");
        assert!(EnsemblePredictor::new(&[], 5, 10, &NeuralSettings::default()).is_err());
        assert!(EnsemblePredictor::new(&[a], 6, 10, &NeuralSettings::default()).is_err());
    }
}
