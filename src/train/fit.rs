//! The training loop and the least-squares finish (candle; the `train` feature).

use super::{
    kappa_of_features, metrics, CandleNet, EpochReport, Metrics, StopReason, TrainError,
    TrainSettings,
};
use crate::data::{Dataset, HankelData};
use crate::nn::{
    lifted, matrix_to_rows, Architecture, DataProvenance, Model, ModelMeta, Network, Weights,
    FORMAT_VERSION,
};
use candle_core::{DType, Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use nalgebra::DMatrix;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// The result of [`train`]: the best weights and the history.
#[derive(Debug, Clone)]
pub struct TrainOutcome {
    /// The weights of the best validation epoch (or the initial ones if no epoch finished).
    pub weights: Weights,
    /// One report per finished epoch.
    pub history: Vec<EpochReport>,
    /// Best epoch (0 if none finished).
    pub best_epoch: usize,
    /// Why training ended.
    pub stop: StopReason,
    /// Wall time of the training loop, s.
    pub wall_time_s: f64,
}

/// The columns of a Hankel set as batch-major f32 tensors `(x, p, y)`.
pub fn hankel_tensors(
    h: &HankelData,
    dev: &Device,
) -> candle_core::Result<(Tensor, Tensor, Tensor)> {
    // nalgebra is column-major: a `dim × K` matrix is a row-major `K × dim` buffer.
    let t = |m: &DMatrix<f64>| {
        let v: Vec<f32> = m.iter().map(|&x| x as f32).collect();
        Tensor::from_vec(v, (m.ncols(), m.nrows()), dev)
    };
    Ok((t(&h.u_nn)?, t(&h.p)?, t(&h.y_f)?))
}

fn to_rows_f64(t: &Tensor) -> candle_core::Result<DMatrix<f64>> {
    let (r, c) = t.dims2()?;
    let v = t.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()?;
    Ok(DMatrix::from_row_slice(r, c, &v))
}

/// MSE and κ of the network on a whole set (no gradient).
fn eval_set(net: &CandleNet, x: &Tensor, p: &Tensor, y: &Tensor) -> Result<(f64, f64), TrainError> {
    let (phi, y_hat) = net.forward(x, p)?;
    let mse = (y_hat - y)?.sqr()?.mean_all()?.to_scalar::<f32>()? as f64;
    let (k, _) = kappa_of_features(&to_rows_f64(&phi)?);
    Ok((mse, k))
}

/// Trains a network of `arch` on `data`, from `init` (fine-tuning a trained model) or, if
/// `None`, from random weights drawn with `settings.seed`. `stop` is polled after every batch:
/// raising it ends training with the best weights so far. `on_epoch` is called after every epoch
/// (progress display).
pub fn train(
    arch: &Architecture,
    data: &Dataset,
    settings: &TrainSettings,
    init: Option<Weights>,
    stop: &AtomicBool,
    on_epoch: &mut dyn FnMut(&EpochReport),
) -> Result<TrainOutcome, TrainError> {
    settings.validate()?;
    arch.validate().map_err(TrainError::Settings)?;
    let dev = Device::Cpu;
    let mut rng = ChaCha8Rng::seed_from_u64(settings.seed);
    let random = Weights::init(arch, &mut rng);
    let init = match init {
        Some(w) if !same_shapes(&w, &random) => {
            return Err(TrainError::Settings(
                "the initial weights do not have the shapes of the architecture".into(),
            ))
        }
        Some(w) => w,
        None => random,
    };
    let net = CandleNet::from_weights(arch, &init, &dev)?;
    let (xt, pt, yt) = hankel_tensors(&data.train, &dev)?;
    let (xv, pv, yv) = hankel_tensors(&data.val, &dev)?;
    let vars = net.vars();
    let mut opt = AdamW::new(
        vars.clone(),
        ParamsAdamW {
            lr: settings.learning_rate,
            weight_decay: 0.0,
            ..ParamsAdamW::default()
        },
    )?;
    let k = data.train.len();
    let mut order: Vec<u32> = (0..k as u32).collect();
    let start = Instant::now();
    let mut best = (f64::INFINITY, 0usize, init);
    let mut lr_best = f64::INFINITY;
    let (mut since_best, mut since_lr) = (0usize, 0usize);
    let mut history = Vec::new();
    let mut reason = StopReason::MaxEpochs;
    let decay = settings.weight_ema;
    // The moving average of the weights, with its variables, when one is kept.
    let averaged = if decay > 0.0 {
        let a = CandleNet::from_weights(arch, &best.2, &dev)?;
        let v = a.vars();
        Some((a, v))
    } else {
        None
    };
    'epochs: for epoch in 1..=settings.epochs {
        order.shuffle(&mut rng);
        let (mut sum_loss, mut sum_mse, mut batches) = (0.0, 0.0, 0usize);
        for chunk in order.chunks(settings.batch_size) {
            if stop.load(Ordering::Relaxed) {
                reason = StopReason::Interrupted;
                break 'epochs;
            }
            if chunk.len() < 2 {
                continue;
            }
            let idx = Tensor::from_slice(chunk, chunk.len(), &dev)?;
            let (x, p, y) = (
                xt.index_select(&idx, 0)?,
                pt.index_select(&idx, 0)?,
                yt.index_select(&idx, 0)?,
            );
            let (phi, y_hat) = net.forward(&x, &p)?;
            let mse = (y_hat - y)?.sqr()?.mean_all()?;
            let mut loss = mse.clone();
            let mut kappa = 0.0;
            if settings.lambda_kappa > 0.0 {
                let (kv, grad) = kappa_of_features(&to_rows_f64(&phi)?);
                kappa = kv;
                let g: Vec<f32> = grad.transpose().iter().map(|&v| v as f32).collect();
                let c = Tensor::from_vec(g, phi.shape(), &dev)?;
                let surrogate = (phi * c)?.sum_all()?;
                loss = (loss + (surrogate * settings.lambda_kappa)?)?;
            }
            let mut grads = loss.backward()?;
            // Clip the global ℓ2 norm of the gradient.
            let mut sq = 0.0f64;
            for v in &vars {
                if let Some(g) = grads.get(v) {
                    sq += g.sqr()?.sum_all()?.to_scalar::<f32>()? as f64;
                }
            }
            let norm = sq.sqrt();
            if norm > settings.clip_norm {
                let s = settings.clip_norm / norm;
                for v in &vars {
                    if let Some(g) = grads.remove(v) {
                        grads.insert(v, (g * s)?);
                    }
                }
            }
            opt.step(&grads)?;
            if let Some((_, averaged_vars)) = &averaged {
                for (a, v) in averaged_vars.iter().zip(&vars) {
                    a.set(&((a.as_tensor() * decay)? + (v.as_tensor() * (1.0 - decay))?)?)?;
                }
            }
            let m = mse.to_scalar::<f32>()? as f64;
            sum_mse += m;
            sum_loss += m + settings.lambda_kappa * kappa;
            batches += 1;
        }
        let judged = averaged.as_ref().map_or(&net, |(a, _)| a);
        let (val_mse, val_kappa) = eval_set(judged, &xv, &pv, &yv)?;
        let val_loss = val_mse + settings.lambda_kappa * val_kappa;
        let lr = opt.learning_rate();
        if val_loss < best.0 - settings.min_delta {
            best = (val_loss, epoch, judged.to_weights()?);
            since_best = 0;
        } else {
            since_best += 1;
        }
        if val_loss < lr_best - settings.min_delta {
            lr_best = val_loss;
            since_lr = 0;
        } else {
            since_lr += 1;
            if since_lr >= settings.lr_patience {
                opt.set_learning_rate((lr * settings.lr_factor).max(settings.min_lr));
                since_lr = 0;
            }
        }
        let report = EpochReport {
            epoch,
            train_loss: sum_loss / batches.max(1) as f64,
            train_mse: sum_mse / batches.max(1) as f64,
            val_loss,
            val_mse,
            val_kappa,
            lr,
            best_epoch: best.1,
            elapsed_s: start.elapsed().as_secs_f64(),
        };
        on_epoch(&report);
        history.push(report);
        if since_best >= settings.patience {
            reason = StopReason::EarlyStopping;
            break;
        }
    }
    Ok(TrainOutcome {
        weights: best.2,
        history,
        best_epoch: best.1,
        stop: reason,
        wall_time_s: start.elapsed().as_secs_f64(),
    })
}

fn same_shapes(a: &Weights, b: &Weights) -> bool {
    a.layers().count() == b.layers().count()
        && a.layers()
            .zip(b.layers())
            .all(|(x, y)| x.w.shape() == y.w.shape() && x.b.len() == y.b.len())
}

/// Builds the model file contents from trained weights: `θ_o^LS` and `M` on the whole training
/// Hankel, then the metrics (stored in `model.json` too).
pub fn finish(
    arch: &Architecture,
    data: &Dataset,
    weights: Weights,
    provenance: DataProvenance,
    training: serde_json::Value,
) -> Result<(Model, Metrics), TrainError> {
    let mut pred = Network::new(arch, weights.clone(), weights.trained_theta(), data.scalers);
    let (phi, _) = pred.predict_batch(&data.train);
    let theta = lifted::least_squares_theta(&phi, &data.train.y_f)?;
    let m = lifted::kernel_map(&phi, &data.train.y_f)?;
    let mut model = Model {
        meta: ModelMeta {
            format_version: FORMAT_VERSION,
            architecture: arch.clone(),
            scalers: data.scalers,
            data: provenance,
            training,
            metrics: serde_json::Value::Null,
            theta_ls: matrix_to_rows(&theta),
            m: matrix_to_rows(&m),
        },
        weights,
    };
    let metrics = metrics::evaluate(&model, data);
    model.meta.metrics = serde_json::to_value(&metrics).expect("metrics serialise");
    Ok((model, metrics))
}

#[cfg(test)]
#[path = "tests.rs"]
mod tests;
