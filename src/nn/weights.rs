//! The learned parameters of a HyperDNN in f64 nalgebra form, as used for inference.

use super::Architecture;
use nalgebra::{DMatrix, DVector};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// One affine layer `x ↦ W x + b`, `W: out × in`.
#[derive(Debug, Clone, PartialEq)]
pub struct Dense {
    /// Weights, `out × in`.
    pub w: DMatrix<f64>,
    /// Bias, `out`.
    pub b: DVector<f64>,
}

impl Dense {
    /// Glorot-uniform weights (the Keras default) and zero bias.
    pub fn glorot(out: usize, inp: usize, rng: &mut ChaCha8Rng) -> Self {
        let a = (6.0 / (out + inp) as f64).sqrt();
        Self {
            w: DMatrix::from_fn(out, inp, |_, _| rng.random_range(-a..a)),
            b: DVector::zeros(out),
        }
    }
}

/// All parameters, in the order of [`Architecture::tensor_shapes`].
#[derive(Debug, Clone, PartialEq)]
pub struct Weights {
    /// The fixed hidden layers of the target network (`m` of them).
    pub fixed: Vec<Dense>,
    /// The hypernetwork: its hidden layers, then its linear output layer (empty for a DNN).
    pub hyper: Vec<Dense>,
    /// The trained output layer `θ_o = [W_o b_o]` (before the least-squares refinement).
    pub output: Dense,
}

impl Weights {
    /// Random initial weights: Glorot-uniform everywhere; the hypernetwork's output layer starts
    /// with weights scaled by 0.1 and a bias equal to a Glorot-initialised generated layer, so
    /// that training starts close to an ordinary MLP and the context's effect grows from there.
    pub fn init(arch: &Architecture, rng: &mut ChaCha8Rng) -> Self {
        let mut fixed = Vec::new();
        for i in 0..arch.n_fixed() {
            fixed.push(Dense::glorot(
                arch.main_hidden[i],
                arch.main_layer_input(i),
                rng,
            ));
        }
        let mut hyper = Vec::new();
        if let Some(h) = &arch.hyper_hidden {
            let mut inp = arch.dims().context_dim();
            for &n in h {
                hyper.push(Dense::glorot(n, inp, rng));
                inp = n;
            }
            let mut out = Dense::glorot(arch.hyper_output_dim(), inp, rng);
            out.w *= 0.1;
            let generated = Dense::glorot(arch.n_l(), arch.generated_input(), rng);
            let gi = arch.generated_input();
            for r in 0..arch.n_l() {
                for c in 0..gi {
                    out.b[r * gi + c] = generated.w[(r, c)];
                }
            }
            hyper.push(out);
        }
        let mut output = Dense::glorot(arch.dims().output_dim(), arch.n_lifted(), rng);
        // A linear skip starts at zero: training starts from the network alone.
        output
            .w
            .columns_mut(arch.n_l(), arch.n_lifted() - arch.n_l())
            .fill(0.0);
        Self {
            fixed,
            hyper,
            output,
        }
    }

    /// The layers in the order of [`Architecture::tensor_shapes`].
    pub fn layers(&self) -> impl Iterator<Item = &Dense> {
        self.fixed
            .iter()
            .chain(&self.hyper)
            .chain(std::iter::once(&self.output))
    }

    /// The layers, mutable, in the order of [`Architecture::tensor_shapes`].
    pub fn layers_mut(&mut self) -> impl Iterator<Item = &mut Dense> {
        self.fixed
            .iter_mut()
            .chain(&mut self.hyper)
            .chain(std::iter::once(&mut self.output))
    }

    /// The trained output layer as one matrix `[W_o b_o]`, `n_y N × (n_lifted + 1)`.
    pub fn trained_theta(&self) -> DMatrix<f64> {
        let (r, c) = self.output.w.shape();
        let mut t = DMatrix::zeros(r, c + 1);
        t.columns_mut(0, c).copy_from(&self.output.w);
        t.column_mut(c).copy_from(&self.output.b);
        t
    }
}
