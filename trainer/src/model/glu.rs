//! The Track 1 GLU block: Swish(FC(z)) ⊙ σ(FC(z)), projected back to the feature width.

use burn::nn::Linear;
use burn::prelude::*;
use burn::tensor::activation::{sigmoid, silu};
use rand_pcg::Pcg64Mcg;

use super::orthogonal;
use crate::onnx::{Graph, Scope};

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

    /// [`forward`](Self::forward) as ONNX operators at `scope`, ML-Agents' body encoder
    /// `Sequential` (`network_body._body_endoder.seq_layers`): entry 0 the feature layer, 1 its
    /// Swish, 2 the gate layer, 3 its sigmoid, 4 the output layer; the product in `scope`.
    pub(crate) fn onnx(&self, g: &mut Graph, scope: &Scope, z: &str) -> String {
        let f = g.linear(&scope.item(0), z, &self.feature);
        let f = g.swish(&scope.item(1), &f);
        let gate = g.linear(&scope.item(2), z, &self.gate);
        let gate = g.op(&scope.item(3), "Sigmoid", &[&gate], vec![]);
        let product = g.op(scope, "Mul", &[&f, &gate], vec![]);
        g.linear(&scope.item(4), &product, &self.output)
    }
}
