//! The Track 2 network: a 4×4/4 stem, four residual stages (64, 128, 256, 512 channels, 16
//! convolutions in all) and GLU gating.
//!
//! The seed's table lists the layers but its rows sum to 10.3M parameters, not the 17,870,417
//! it states. We read "GLU gate layers" as the Track 1 GLU widened to 1024 (Swish feature path
//! ⊙ sigmoid gate on the 4,096 flattened features, projected to 256), followed by the softmax
//! gate of its equation and a dense projection: 17.0M parameters.

use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Linear, PaddingConfig2d};
use burn::prelude::*;
use burn::tensor::activation::{leaky_relu, sigmoid, silu, softmax};
use rand_pcg::Pcg64Mcg;

use super::conv::{conv2d_forward, StridedConv, StridedConvConfig};
use super::simple::LEAKY_SLOPE;
use super::{orthogonal, orthogonal_conv, tap2, tap4, LayerTap, RELU_GAIN};
use crate::onnx::{Graph, Scope};

/// Width of the first GLU layer.
const GLU_WIDTH: usize = 1024;

/// The Track 2 network.
#[derive(Config, Debug)]
pub struct ResNetGluConfig {
    /// Frame `[height, width]`.
    pub frame: [usize; 2],
    /// Output features.
    pub hidden: usize,
}

/// Two 3×3 convolutions and a skip connection.
#[derive(Module, Debug)]
pub struct ResidualBlock<B: Backend> {
    conv1: Conv2d<B>,
    conv2: Conv2d<B>,
}

impl<B: Backend> ResidualBlock<B> {
    fn new(channels: usize, device: &B::Device, rng: &mut Pcg64Mcg) -> Self {
        let config = Conv2dConfig::new([channels, channels], [3, 3])
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1));
        ResidualBlock {
            conv1: orthogonal_conv(config.clone(), device, rng),
            conv2: orthogonal_conv(config, device, rng),
        }
    }

    fn forward(&self, x: Tensor<B, 4>) -> Tensor<B, 4> {
        let y = leaky_relu(conv2d_forward(&self.conv1, x.clone()), LEAKY_SLOPE);
        leaky_relu(conv2d_forward(&self.conv2, y) + x, LEAKY_SLOPE)
    }

    fn onnx(&self, g: &mut Graph, scope: &Scope, x: &str) -> String {
        let y = g.conv2d(&scope.child("conv1"), x, &self.conv1);
        let y = g.leaky_relu(scope, &y, LEAKY_SLOPE);
        let y = g.conv2d(&scope.child("conv2"), &y, &self.conv2);
        let sum = g.op(scope, "Add", &[&y, x], vec![]);
        g.leaky_relu(scope, &sum, LEAKY_SLOPE)
    }
}

/// Stem, stages, downsampling convolutions and the GLU head.
#[derive(Module, Debug)]
pub struct ResNetGlu<B: Backend> {
    stem: StridedConv<B>,
    stage1: Vec<ResidualBlock<B>>,
    down2: StridedConv<B>,
    stage2: Vec<ResidualBlock<B>>,
    down3: StridedConv<B>,
    stage3: Vec<ResidualBlock<B>>,
    down4: StridedConv<B>,
    stage4: Vec<ResidualBlock<B>>,
    glu_feature: Linear<B>,
    glu_gate: Linear<B>,
    glu_output: Linear<B>,
    softmax_gate: Linear<B>,
    projection: Linear<B>,
}

impl ResNetGluConfig {
    /// Builds it with orthogonal weights.
    pub fn init<B: Backend>(&self, device: &B::Device, rng: &mut Pcg64Mcg) -> ResNetGlu<B> {
        fn strided<B: Backend>(
            c: [usize; 2],
            k: usize,
            device: &B::Device,
            rng: &mut Pcg64Mcg,
        ) -> StridedConv<B> {
            StridedConvConfig::new(c, k, k).init(device, rng)
        }
        fn blocks<B: Backend>(
            channels: usize,
            n: usize,
            device: &B::Device,
            rng: &mut Pcg64Mcg,
        ) -> Vec<ResidualBlock<B>> {
            (0..n)
                .map(|_| ResidualBlock::new(channels, device, rng))
                .collect()
        }
        let [h, w] = self.frame;
        let side = |x: usize| x / 4 / 2 / 2 / 2; // 86 → 2, 155 → 4
        let flat = 512 * side(h) * side(w);
        ResNetGlu {
            stem: strided([1, 64], 4, device, rng),
            stage1: blocks(64, 2, device, rng),
            down2: strided([64, 128], 2, device, rng),
            stage2: blocks(128, 1, device, rng),
            down3: strided([128, 256], 2, device, rng),
            stage3: blocks(256, 2, device, rng),
            down4: strided([256, 512], 2, device, rng),
            stage4: blocks(512, 1, device, rng),
            glu_feature: orthogonal(flat, GLU_WIDTH, 1.0, device, rng),
            glu_gate: orthogonal(flat, GLU_WIDTH, 1.0, device, rng),
            glu_output: orthogonal(GLU_WIDTH, self.hidden, 1.0, device, rng),
            softmax_gate: orthogonal(self.hidden, self.hidden, 1.0, device, rng),
            projection: orthogonal(self.hidden, self.hidden, RELU_GAIN, device, rng),
        }
    }
}

impl<B: Backend> ResNetGlu<B> {
    /// Features `[batch, hidden]` of frames `[batch, 1, 86, 155]`.
    pub fn forward(&self, x: Tensor<B, 4>) -> Tensor<B, 2> {
        self.forward_tapped(x, &mut None)
    }

    /// [`forward`](Self::forward), showing to `tap` each downsampling convolution's
    /// activation (`stem`, `down2`...), each residual block's output (`stage1.0`...), the GLU
    /// output (`glu_output`) and the encoder's output (`projection`).
    pub fn forward_tapped(&self, x: Tensor<B, 4>, tap: &mut LayerTap<'_, B>) -> Tensor<B, 2> {
        let stages = [
            ("stem", &self.stem, "stage1", &self.stage1), // [batch, 64, 21, 38]
            ("down2", &self.down2, "stage2", &self.stage2), // [batch, 128, 10, 19]
            ("down3", &self.down3, "stage3", &self.stage3), // [batch, 256, 5, 9]
            ("down4", &self.down4, "stage4", &self.stage4), // [batch, 512, 2, 4]
        ];
        let mut x = x;
        for (down_name, down, stage_name, blocks) in stages {
            x = leaky_relu(down.forward(x), LEAKY_SLOPE);
            tap4(tap, down_name, &x);
            for (i, block) in blocks.iter().enumerate() {
                x = block.forward(x);
                if tap.is_some() {
                    tap4(tap, &format!("{stage_name}.{i}"), &x);
                }
            }
        }
        let x = x.flatten::<2>(1, 3); // [batch, 4096]
        let f = silu(self.glu_feature.forward(x.clone()));
        let g = sigmoid(self.glu_gate.forward(x));
        // [batch, 256]
        let h = self.glu_output.forward(f * g);
        tap2(tap, "glu_output", &h);
        // h ⊙ softmax(W_g h), scaled by the width so that a uniform gate is the identity.
        let width = h.dims()[1] as f64;
        let gate = softmax(self.softmax_gate.forward(h.clone()), 1).mul_scalar(width);
        let y = leaky_relu(self.projection.forward(h * gate), LEAKY_SLOPE);
        tap2(tap, "projection", &y);
        y
    }

    /// [`forward`](Self::forward) as ONNX operators at `scope`, each layer under its field
    /// name (`stem`, `stage1.0.conv1`, ..., `glu_feature`, `projection`).
    pub(crate) fn onnx(&self, g: &mut Graph, scope: &Scope, x: &str) -> String {
        let mut x = x.to_string();
        let stages = [
            ("stem", &self.stem, "stage1", &self.stage1),
            ("down2", &self.down2, "stage2", &self.stage2),
            ("down3", &self.down3, "stage3", &self.stage3),
            ("down4", &self.down4, "stage4", &self.stage4),
        ];
        for (down_name, down, stage_name, blocks) in stages {
            x = down.onnx(g, &scope.child(down_name), &x);
            x = g.leaky_relu(scope, &x, LEAKY_SLOPE);
            for (i, block) in blocks.iter().enumerate() {
                x = block.onnx(g, &scope.child(&format!("{stage_name}.{i}")), &x);
            }
        }
        let x = g.flatten(scope, &x, self.glu_feature.weight.dims()[0]);
        let f = g.linear(&scope.child("glu_feature"), &x, &self.glu_feature);
        let f = g.swish(scope, &f);
        let gate = g.linear(&scope.child("glu_gate"), &x, &self.glu_gate);
        let gate = g.op(scope, "Sigmoid", &[&gate], vec![]);
        let product = g.op(scope, "Mul", &[&f, &gate], vec![]);
        let h = g.linear(&scope.child("glu_output"), &product, &self.glu_output);
        let logits = g.linear(&scope.child("softmax_gate"), &h, &self.softmax_gate);
        let gate = g.op(
            scope,
            "Softmax",
            &[&logits],
            vec![crate::onnx::attr_int("axis", 1)],
        );
        let width = self.softmax_gate.weight.dims()[1];
        let width = g.constant(scope.param("softmax_width"), &[1], &[width as f32]);
        let gate = g.op(scope, "Mul", &[&gate, &width], vec![]);
        let gated = g.op(scope, "Mul", &[&h, &gate], vec![]);
        let y = g.linear(&scope.child("projection"), &gated, &self.projection);
        g.leaky_relu(scope, &y, LEAKY_SLOPE)
    }
}
