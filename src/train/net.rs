//! The HyperDNN as a candle graph (f32, CPU), for training. Same parameters and forward pass as
//! [`crate::nn::Network`], batch-major: inputs are `B × dim` tensors.

use crate::nn::{Architecture, Dense, Weights};
use candle_core::{DType, Device, Result, Tensor, Var};
use nalgebra::{DMatrix, DVector};

/// One trainable affine layer (`weight: out × in`, `bias: out`).
#[derive(Debug, Clone)]
pub struct VarLayer {
    /// Weights, `out × in`.
    pub weight: Var,
    /// Bias, `out`.
    pub bias: Var,
}

impl VarLayer {
    fn from_dense(d: &Dense, dev: &Device) -> Result<Self> {
        let w: Vec<f32> = d.w.transpose().iter().map(|&x| x as f32).collect();
        let b: Vec<f32> = d.b.iter().map(|&x| x as f32).collect();
        Ok(Self {
            weight: Var::from_slice(&w, (d.w.nrows(), d.w.ncols()), dev)?,
            bias: Var::from_slice(&b, d.b.len(), dev)?,
        })
    }

    fn to_dense(&self) -> Result<Dense> {
        let w = self
            .weight
            .as_tensor()
            .to_dtype(DType::F64)?
            .to_vec2::<f64>()?;
        let b = self
            .bias
            .as_tensor()
            .to_dtype(DType::F64)?
            .to_vec1::<f64>()?;
        Ok(Dense {
            w: DMatrix::from_fn(w.len(), w[0].len(), |r, c| w[r][c]),
            b: DVector::from_vec(b),
        })
    }

    /// `x Wᵀ + b` for a batch `x: B × in`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        x.matmul(&self.weight.as_tensor().t()?)?
            .broadcast_add(self.bias.as_tensor())
    }
}

/// The trainable network.
#[derive(Debug, Clone)]
pub struct CandleNet {
    arch: Architecture,
    fixed: Vec<VarLayer>,
    hyper: Vec<VarLayer>,
    output: VarLayer,
}

impl CandleNet {
    /// A graph holding `w` (converted to f32) for `arch`.
    pub fn from_weights(arch: &Architecture, w: &Weights, dev: &Device) -> Result<Self> {
        Ok(Self {
            arch: arch.clone(),
            fixed: w
                .fixed
                .iter()
                .map(|d| VarLayer::from_dense(d, dev))
                .collect::<Result<_>>()?,
            hyper: w
                .hyper
                .iter()
                .map(|d| VarLayer::from_dense(d, dev))
                .collect::<Result<_>>()?,
            output: VarLayer::from_dense(&w.output, dev)?,
        })
    }

    /// The current parameters as f64 nalgebra weights.
    pub fn to_weights(&self) -> Result<Weights> {
        Ok(Weights {
            fixed: self
                .fixed
                .iter()
                .map(VarLayer::to_dense)
                .collect::<Result<_>>()?,
            hyper: self
                .hyper
                .iter()
                .map(VarLayer::to_dense)
                .collect::<Result<_>>()?,
            output: self.output.to_dense()?,
        })
    }

    /// All trainable variables, in the order of [`Architecture::tensor_shapes`].
    pub fn vars(&self) -> Vec<Var> {
        self.fixed
            .iter()
            .chain(&self.hyper)
            .chain(std::iter::once(&self.output))
            .flat_map(|l| [l.weight.clone(), l.bias.clone()])
            .collect()
    }

    /// Forward pass for a batch: `x: B × input_dim`, `p: B × context_dim` (scaled). Returns
    /// `(Φ_HL: B × n_l, Φ_NN: B × n_y N)`, the output layer acting on `[Φ_HL, x]` with a
    /// linear skip; `p` is ignored without a hypernetwork.
    pub fn forward(&self, x: &Tensor, p: &Tensor) -> Result<(Tensor, Tensor)> {
        let mut z = x.clone();
        for l in &self.fixed {
            z = l.forward(&z)?.tanh()?;
        }
        if let Some((out_layer, hidden)) = self.hyper.split_last() {
            let mut h = p.clone();
            for l in hidden {
                h = l.forward(&h)?.tanh()?;
            }
            let gen = out_layer.forward(&h)?;
            let b = z.dim(0)?;
            let (n_l, gi) = (self.arch.n_l(), self.arch.generated_input());
            let w_gen = gen
                .narrow(1, 0, n_l * gi)?
                .contiguous()?
                .reshape((b, n_l, gi))?;
            let b_gen = gen.narrow(1, n_l * gi, n_l)?;
            z = w_gen
                .matmul(&z.unsqueeze(2)?.contiguous()?)?
                .squeeze(2)?
                .add(&b_gen)?
                .tanh()?;
        }
        let y = if self.arch.linear_skip {
            self.output.forward(&Tensor::cat(&[&z, x], 1)?)?
        } else {
            self.output.forward(&z)?
        };
        Ok((z, y))
    }
}
