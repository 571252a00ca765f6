//! MPC on an LTI model identified from the training data by subspace identification
//! (PO-MOESP, [`crate::sysid`]), with an offset-free Kalman filter (an output-disturbance state
//! gives integral action) and the same QP as every other controller.

use super::sqp::Predictor;
use super::{ControlError, PastWindow, NU};
use crate::signals::OutputSet;
use crate::sysid::{
    identify, Identified, KalmanFilter, NoiseCovariances, PredictionMatrices, SubspaceSettings,
};
use nalgebra::{DMatrix, DVector};

/// The identified model, its filter and prediction matrices.
#[derive(Debug, Clone)]
pub struct MpcPredictor {
    outputs: OutputSet,
    t_ini: usize,
    n: usize,
    identified: Identified,
    filter_template: KalmanFilter,
    filter: Option<KalmanFilter>,
    prediction: PredictionMatrices,
    u_stack: DVector<f64>,
    y_stack: DVector<f64>,
}

impl MpcPredictor {
    /// Identifies the model from `u` (W, slm) and `y` (°C, the outputs of `outputs` in its
    /// order) pairs (`y[j]` at the end of the interval of `u[j]`) and prepares predictions over
    /// `n` steps.
    pub fn new(
        u: &[[f64; NU]],
        y: &[Vec<f64>],
        outputs: OutputSet,
        t_ini: usize,
        n: usize,
        settings: &SubspaceSettings,
    ) -> Result<Self, ControlError> {
        let setup = |e: crate::sysid::SysIdError| ControlError::Setup(format!("MPC: {e}"));
        let ny = outputs.len();
        if let Some(row) = y.iter().find(|row| row.len() != ny) {
            return Err(ControlError::Setup(format!(
                "MPC data: a sample of {} outputs where {ny} ({}) are declared",
                row.len(),
                outputs.describe()
            )));
        }
        let um = DMatrix::from_fn(u.len(), NU, |r, c| u[r][c]);
        let ym = DMatrix::from_fn(y.len(), ny, |r, c| y[r][c]);
        let identified = identify(&um, &ym, settings).map_err(setup)?;
        let model = &identified.model;
        let order = model.order();
        // Noise model for the filter: process noise on the states, measurement noise of the
        // sensor, and a random-walk output disturbance that absorbs the plant–model mismatch.
        let noise = NoiseCovariances {
            process: DMatrix::identity(order, order) * 1e-2,
            measurement: DMatrix::identity(ny, ny) * 0.04,
        };
        let disturbance = DMatrix::identity(ny, ny) * 1e-1;
        let filter = KalmanFilter::offset_free(model, &noise, &disturbance).map_err(setup)?;
        let prediction = PredictionMatrices::new(filter.model(), n).map_err(setup)?;
        Ok(Self {
            outputs,
            t_ini,
            n,
            identified,
            filter_template: filter,
            filter: None,
            prediction,
            u_stack: DVector::zeros(NU * n),
            y_stack: DVector::zeros(ny * n),
        })
    }

    /// The identification result (order, singular values), for reports.
    pub fn identified(&self) -> &Identified {
        &self.identified
    }
}

impl Predictor for MpcPredictor {
    fn outputs(&self) -> &OutputSet {
        &self.outputs
    }

    fn t_ini(&self) -> usize {
        self.t_ini
    }

    fn horizon(&self) -> usize {
        self.n
    }

    /// Feeds the newest pair to the filter; on the first call of a run, the whole window.
    fn set_context(&mut self, past: &PastWindow, _distance_mm: f64) -> Result<(), ControlError> {
        past.validate(self.t_ini)?;
        past.require_outputs(&self.outputs, "MPC")?;
        let fresh = self.filter.is_none();
        let filter = self
            .filter
            .get_or_insert_with(|| self.filter_template.clone());
        let pairs = if fresh {
            0..past.len()
        } else {
            past.len() - 1..past.len()
        };
        for i in pairs {
            let u = past.u[i];
            filter
                .update(&[u.power_w, u.flow_slm], past.outputs_at(i))
                .map_err(|e| ControlError::BadWindow(format!("MPC state estimate: {e}")))?;
        }
        Ok(())
    }

    fn predict(&mut self, u: &[f64], y: &mut [f64], jacobian: Option<&mut DMatrix<f64>>) {
        let filter = self.filter.as_ref().expect("set_context comes first");
        self.u_stack.copy_from_slice(u);
        self.prediction
            .predict_into(filter.state(), &self.u_stack, &mut self.y_stack)
            .expect("shapes fixed at construction");
        y.copy_from_slice(self.y_stack.as_slice());
        if let Some(j) = jacobian {
            j.copy_from(&self.prediction.gamma);
        }
    }

    fn is_linear(&self) -> bool {
        true
    }

    fn is_offset_free(&self) -> bool {
        true
    }

    fn extra_cost(&self) -> DMatrix<f64> {
        DMatrix::zeros(0, 0)
    }

    fn extra_map(&self) -> DMatrix<f64> {
        DMatrix::zeros(self.outputs.len() * self.n, 0)
    }

    fn reset(&mut self) {
        self.filter = None;
    }
}
