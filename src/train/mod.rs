//! Training of the HyperDNN with candle (CPU, f32), paper Section IV.B: Adam, gradient clipping
//! at global ℓ2 norm 1, early stopping on the validation loss with best weights restored,
//! ReduceLROnPlateau (factor 0.5), loss `mean((Y_f − Φ_NN)²) + λ_κ κ(col(Φ_HL, 1ᵀ))` with κ on
//! each batch's features; then the least-squares output layer (eq. LSprob) and the kernel map
//! `M` on the whole training Hankel.
//!
//! Loss convention: the Frobenius term is the mean over batch columns and output rows (the
//! Keras MSE), so its scale does not depend on the batch size; the validation loss is the
//! validation MSE plus `λ_κ κ` of the whole validation set's features.
//!
//! The settings, reports and errors are always built; the training itself (candle) needs the
//! `train` feature, on by default; the nodes depend on appj without it.

#[cfg(feature = "train")]
mod fit;
#[cfg(feature = "train")]
mod kappa;
#[cfg(feature = "train")]
mod net;

pub use crate::nn::metrics::{self, evaluate, Metrics};
#[cfg(feature = "train")]
pub use fit::{finish, hankel_tensors, train, TrainOutcome};
#[cfg(feature = "train")]
pub use kappa::{kappa_and_gradient, kappa_of_features};
#[cfg(feature = "train")]
pub use net::{CandleNet, VarLayer};

use crate::nn::lifted;
use serde::{Deserialize, Serialize};

/// Why training failed.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A tensor operation failed.
    #[cfg(feature = "train")]
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
    /// The least-squares refinement or the kernel map failed.
    #[error("neural space: {0}")]
    Lift(#[from] lifted::LiftError),
    /// The settings are invalid.
    #[error("invalid training settings: {0}")]
    Settings(String),
}

/// Training settings; the defaults are the project's (paper values where it gives them).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainSettings {
    /// Maximum number of epochs.
    pub epochs: usize,
    /// Mini-batch size (columns).
    pub batch_size: usize,
    /// Initial Adam learning rate. The paper uses 1e-4; the default here is 1e-3 with batches
    /// of 256, so that training converges in minutes on two CPU cores (see `docs/training.md`).
    pub learning_rate: f64,
    /// Weight λ_κ of the condition-number penalty.
    pub lambda_kappa: f64,
    /// Decay of an exponential moving average of the weights, updated after every batch and
    /// used for validation, early stopping and the saved model (0: the raw weights). Not in
    /// the paper: averaging out the last ≈100 batches' noise gave C3 a better validation loss
    /// and test BFR for both seeds tried (`docs/training.md`). Old model files, which lack the
    /// field, read as 0, which is how they were trained.
    #[serde(default)]
    pub weight_ema: f64,
    /// Global ℓ2 norm the gradient is clipped to (paper: 1.0).
    pub clip_norm: f64,
    /// Minimum improvement of the validation loss that counts (paper: 1e-6).
    pub min_delta: f64,
    /// Epochs without improvement before early stopping.
    pub patience: usize,
    /// Epochs without improvement before the learning rate is halved.
    pub lr_patience: usize,
    /// Factor of ReduceLROnPlateau (paper: 0.5).
    pub lr_factor: f64,
    /// Lower limit of the learning rate.
    pub min_lr: f64,
    /// Seed of initialisation and shuffling (ChaCha8).
    pub seed: u64,
}

impl Default for TrainSettings {
    fn default() -> Self {
        Self {
            epochs: 600,
            batch_size: 256,
            learning_rate: 1e-3,
            lambda_kappa: 5e-4,
            weight_ema: 0.99,
            clip_norm: 1.0,
            min_delta: 1e-6,
            patience: 40,
            lr_patience: 15,
            lr_factor: 0.5,
            min_lr: 1e-6,
            seed: 1,
        }
    }
}

impl TrainSettings {
    /// Checks that the settings make sense.
    pub fn validate(&self) -> Result<(), TrainError> {
        let bad = |m: &str| Err(TrainError::Settings(m.into()));
        if self.batch_size < 2 {
            return bad("batch size must be at least 2");
        }
        if !(self.learning_rate > 0.0 && self.learning_rate.is_finite()) {
            return bad("learning rate must be positive");
        }
        if !(self.lambda_kappa >= 0.0 && self.clip_norm > 0.0) {
            return bad("λ_κ must be ≥ 0 and the clip norm > 0");
        }
        if !(0.0..1.0).contains(&self.weight_ema) {
            return bad("the weight EMA decay must be in [0, 1)");
        }
        if !(self.lr_factor > 0.0 && self.lr_factor < 1.0) {
            return bad("lr factor must be in (0, 1)");
        }
        Ok(())
    }
}

/// What happened in one epoch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochReport {
    /// Epoch number, from 1.
    pub epoch: usize,
    /// Mean training loss over the epoch's batches (MSE + λ_κ κ_batch), scaled units.
    pub train_loss: f64,
    /// Mean training MSE over the epoch's batches, scaled units.
    pub train_mse: f64,
    /// Validation loss (MSE + λ_κ κ on the validation set).
    pub val_loss: f64,
    /// Validation MSE, scaled units.
    pub val_mse: f64,
    /// κ of `col(Φ_HL, 1ᵀ)` on the validation set.
    pub val_kappa: f64,
    /// Learning rate used in this epoch.
    pub lr: f64,
    /// Epoch with the best validation loss so far.
    pub best_epoch: usize,
    /// Wall time since the start of training, s.
    pub elapsed_s: f64,
}

/// Why training ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// The validation loss did not improve for `patience` epochs.
    EarlyStopping,
    /// The epoch limit was reached.
    MaxEpochs,
    /// The stop flag was raised (Ctrl-C).
    Interrupted,
}
