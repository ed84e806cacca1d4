//! NatureCNN (Mnih et al. 2015), the ML-Agents starter kit's `vis_encode_type: nature_cnn`.

use burn::nn::Linear;
use burn::prelude::*;
use burn::tensor::activation::relu;
use rand_pcg::Pcg64Mcg;

use super::conv::{StridedConv, StridedConvConfig};
use super::simple::conv_out;
use super::{orthogonal, tap2, tap4, LayerTap, RELU_GAIN};
use crate::onnx::{Graph, Scope};

/// Conv 8×8/4 → 32, conv 4×4/2 → 64, conv 3×3/1 → 64, FC → `hidden`, ReLU throughout.
#[derive(Config, Debug)]
pub struct NatureCnnConfig {
    /// Frame `[height, width]`.
    pub frame: [usize; 2],
    /// Output features.
    pub hidden: usize,
}

/// The encoder itself.
#[derive(Module, Debug)]
pub struct NatureCnn<B: Backend> {
    conv1: StridedConv<B>,
    conv2: StridedConv<B>,
    conv3: StridedConv<B>,
    fc: Linear<B>,
}

impl NatureCnnConfig {
    /// Builds it with orthogonal weights (gain √2).
    pub fn init<B: Backend>(&self, device: &B::Device, rng: &mut Pcg64Mcg) -> NatureCnn<B> {
        let [h, w] = self.frame;
        let side = |x: usize| conv_out(conv_out(conv_out(x, 8, 4), 4, 2), 3, 1);
        let conv1 = StridedConvConfig::new([1, 32], 8, 4).init(device, rng);
        let conv2 = StridedConvConfig::new([32, 64], 4, 2).init(device, rng);
        let conv3 = StridedConvConfig::new([64, 64], 3, 1).init(device, rng);
        NatureCnn {
            conv1,
            conv2,
            conv3,
            fc: orthogonal(64 * side(h) * side(w), self.hidden, RELU_GAIN, device, rng),
        }
    }
}

impl<B: Backend> NatureCnn<B> {
    /// Features `[batch, hidden]` of frames `[batch, 1, 86, 155]`.
    pub fn forward(&self, x: Tensor<B, 4>) -> Tensor<B, 2> {
        self.forward_tapped(x, &mut None)
    }

    /// [`forward`](Self::forward), showing each layer to `tap` under the names of
    /// ML-Agents' `NatureVisualEncoder` (`conv_layers.0`–`5`, `dense.0`–`1`).
    pub fn forward_tapped(&self, x: Tensor<B, 4>, tap: &mut LayerTap<'_, B>) -> Tensor<B, 2> {
        // [batch, 32, 20, 37], [batch, 64, 9, 17], [batch, 64, 7, 15]
        let names = [
            ["conv_layers.0", "conv_layers.1"],
            ["conv_layers.2", "conv_layers.3"],
            ["conv_layers.4", "conv_layers.5"],
        ];
        let mut x = x;
        for (conv, [conv_name, act_name]) in [&self.conv1, &self.conv2, &self.conv3]
            .into_iter()
            .zip(names)
        {
            x = conv.forward(x);
            tap4(tap, conv_name, &x);
            x = relu(x);
            tap4(tap, act_name, &x);
        }
        let x = self.fc.forward(x.flatten::<2>(1, 3)); // [batch, 256]
        tap2(tap, "dense.0", &x);
        let x = relu(x);
        tap2(tap, "dense.1", &x);
        x
    }

    /// [`forward`](Self::forward) as ONNX operators, named as ML-Agents'
    /// `NatureVisualEncoder` (`conv_layers` 0–5, `dense` 0–1) at `scope`.
    pub(crate) fn onnx(&self, g: &mut Graph, scope: &Scope, x: &str) -> String {
        let convs = scope.child("conv_layers");
        let mut x = x.to_string();
        for (i, conv) in [&self.conv1, &self.conv2, &self.conv3]
            .into_iter()
            .enumerate()
        {
            x = conv.onnx(g, &convs.item(2 * i), &x);
            x = g.op(&convs.item(2 * i + 1), "Relu", &[&x], vec![]);
        }
        let x = g.flatten(scope, &x, self.fc.weight.dims()[0]);
        let dense = scope.child("dense");
        let x = g.linear(&dense.item(0), &x, &self.fc);
        g.op(&dense.item(1), "Relu", &[&x], vec![])
    }
}
