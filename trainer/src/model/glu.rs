//! The Track 1 GLU block: Swish(FC(z)) ⊙ σ(FC(z)), projected back to the feature width.

use burn::nn::Linear;
use burn::prelude::*;
use burn::tensor::activation::{sigmoid, silu};
use rand_pcg::Pcg64Mcg;

use super::orthogonal;

/// A GLU block on `width` features (hidden width = input width, as in the seed).
#[derive(Config, Debug)]
pub struct GluConfig {
    /// Feature width in and out.
    pub width: usize,
}

/// Feature path, gate path and output projection.
#[derive(Module, Debug)]
pub struct Glu<B: Backend> {
    feature: Linear<B>,
    gate: Linear<B>,
    output: Linear<B>,
}

impl GluConfig {
    /// Builds it with orthogonal weights (gain 1).
    pub fn init<B: Backend>(&self, device: &B::Device, rng: &mut Pcg64Mcg) -> Glu<B> {
        let w = self.width;
        Glu {
            feature: orthogonal(w, w, 1.0, device, rng),
            gate: orthogonal(w, w, 1.0, device, rng),
            output: orthogonal(w, w, 1.0, device, rng),
        }
    }
}

impl<B: Backend> Glu<B> {
    /// `[batch, width]` → `[batch, width]`.
    pub fn forward(&self, z: Tensor<B, 2>) -> Tensor<B, 2> {
        let f = silu(self.feature.forward(z.clone())); // Swish
        let g = sigmoid(self.gate.forward(z));
        self.output.forward(f * g)
    }
}
