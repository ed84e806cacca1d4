//! The Track 1 GLU block: Swish(FC(z)) ⊙ σ(FC(z)), projected back to the feature width.

use burn::module::Param;
use burn::nn::Linear;
use burn::prelude::*;
use burn::tensor::activation::{sigmoid, silu};
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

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

/// Feature-path bias of [`GluConfig::init_near_identity`]: Swish(z + c) - c = (z + c)·σ(z + c)
/// - c differs from z by under 0.003 for z ≥ 0, 0.015 at z = -2 and 0.05 at z = -3.4.
pub const NEAR_IDENTITY_SHIFT: f64 = 8.0;

/// Gate bias of [`GluConfig::init_near_identity`]: every gate starts at σ(2) = 0.88, open
/// and with room to close (σ' = 0.10, where σ(4) would leave 0.018).
pub const NEAR_IDENTITY_GATE_BIAS: f64 = 2.0;

/// How phase 2 starts a GLU block that phase 1's checkpoint did not have.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum GluStart {
    /// Orthogonal weights (the seed's): the heads see new features, and the policy is lost
    /// until they relearn them (phase 2's first minutes of a 30-minute run fall to 0-20%
    /// success on normal).
    #[default]
    Fresh,
    /// Near the identity (`NEAR_IDENTITY_*`): the block passes phase 1's features through,
    /// so phase 2 starts from phase 1's policy, and the gates and paths learn from there.
    NearIdentity,
}

impl GluStart {
    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            GluStart::Fresh => "fresh",
            GluStart::NearIdentity => "near-identity",
        }
    }
}

fn scaled_identity<B: Backend>(
    width: usize,
    gain: f64,
    bias: f64,
    device: &B::Device,
) -> Linear<B> {
    let weight = Tensor::<B, 2>::eye(width, device).mul_scalar(gain);
    Linear {
        weight: Param::from_tensor(weight),
        bias: Some(Param::from_tensor(Tensor::full([width], bias, device))),
    }
}

impl GluConfig {
    /// Builds it as near the identity as Swish and a gate allow: feature path I with bias c,
    /// gate path 0 with bias b, output I / σ(b) with bias -c, so that the block gives
    /// Swish(z + c)·σ(b)/σ(b) - c ≈ z while z + c stays where Swish is linear.
    pub fn init_near_identity<B: Backend>(&self, device: &B::Device) -> Glu<B> {
        let (w, c, b) = (self.width, NEAR_IDENTITY_SHIFT, NEAR_IDENTITY_GATE_BIAS);
        let open = 1.0 / (1.0 + (-b).exp());
        Glu {
            feature: scaled_identity(w, 1.0, c, device),
            gate: scaled_identity(w, 0.0, b, device),
            output: scaled_identity(w, 1.0 / open, -c, device),
        }
    }
}

impl<B: Backend> Glu<B> {
    /// Feature width in and out.
    pub fn width(&self) -> usize {
        self.output.weight.dims()[1]
    }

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
