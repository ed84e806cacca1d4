//! SimpleCNN, the Track 1 encoder: two convolutions with aggressive downsampling and one
//! fully connected layer.

use burn::nn::Linear;
use burn::prelude::*;
use burn::tensor::activation::leaky_relu;
use rand_pcg::Pcg64Mcg;

use super::conv::{StridedConv, StridedConvConfig};
use super::{orthogonal, tap2, tap4, LayerTap, RELU_GAIN};
use crate::onnx::{Graph, Scope};

/// Negative slope of the LeakyReLUs (the seed's α).
pub const LEAKY_SLOPE: f64 = 0.2;

/// Conv 8×8 stride 4 → 16, conv 4×4 stride 2 → 32, FC → `hidden`.
#[derive(Config, Debug)]
pub struct SimpleCnnConfig {
    /// Frame `[height, width]`.
    pub frame: [usize; 2],
    /// Output features.
    pub hidden: usize,
}

/// The encoder itself.
#[derive(Module, Debug)]
pub struct SimpleCnn<B: Backend> {
    conv1: StridedConv<B>,
    conv2: StridedConv<B>,
    fc: Linear<B>,
}

/// Output side of a valid convolution.
pub(crate) fn conv_out(size: usize, kernel: usize, stride: usize) -> usize {
    (size - kernel) / stride + 1
}

impl SimpleCnnConfig {
    /// Flattened size of the second convolution's output (32·9·17 on 86×155).
    pub fn flat(&self) -> usize {
        let [h, w] = self.frame;
        let (h, w) = (conv_out(h, 8, 4), conv_out(w, 8, 4));
        32 * conv_out(h, 4, 2) * conv_out(w, 4, 2)
    }

    /// Builds it with orthogonal weights (gain √2).
    pub fn init<B: Backend>(&self, device: &B::Device, rng: &mut Pcg64Mcg) -> SimpleCnn<B> {
        SimpleCnn {
            conv1: StridedConvConfig::new([1, 16], 8, 4).init(device, rng),
            conv2: StridedConvConfig::new([16, 32], 4, 2).init(device, rng),
            fc: orthogonal(self.flat(), self.hidden, RELU_GAIN, device, rng),
        }
    }
}

impl<B: Backend> SimpleCnn<B> {
    /// Features `[batch, hidden]` of frames `[batch, 1, 86, 155]`.
    pub fn forward(&self, x: Tensor<B, 4>) -> Tensor<B, 2> {
        self.forward_tapped(x, &mut None)
    }

    /// [`forward`](Self::forward), showing each layer to `tap` under the names of
    /// ML-Agents' `SimpleVisualEncoder` (`conv_layers.0`–`3`, `dense.0`–`1`).
    pub fn forward_tapped(&self, x: Tensor<B, 4>, tap: &mut LayerTap<'_, B>) -> Tensor<B, 2> {
        let x = self.conv1.forward(x); // [batch, 16, 20, 37]
        tap4(tap, "conv_layers.0", &x);
        let x = leaky_relu(x, LEAKY_SLOPE);
        tap4(tap, "conv_layers.1", &x);
        let x = self.conv2.forward(x); // [batch, 32, 9, 17]
        tap4(tap, "conv_layers.2", &x);
        let x = leaky_relu(x, LEAKY_SLOPE);
        tap4(tap, "conv_layers.3", &x);
        let x = self.fc.forward(x.flatten::<2>(1, 3)); // [batch, 256]
        tap2(tap, "dense.0", &x);
        let x = leaky_relu(x, LEAKY_SLOPE);
        tap2(tap, "dense.1", &x);
        x
    }

    /// [`forward`](Self::forward) as ONNX operators, named as ML-Agents'
    /// `SimpleVisualEncoder` (`conv_layers` 0–3, `dense` 0–1) at `scope`.
    pub(crate) fn onnx(&self, g: &mut Graph, scope: &Scope, x: &str) -> String {
        let convs = scope.child("conv_layers");
        let x = self.conv1.onnx(g, &convs.item(0), x);
        let x = g.leaky_relu(&convs.item(1), &x, LEAKY_SLOPE);
        let x = self.conv2.onnx(g, &convs.item(2), &x);
        let x = g.leaky_relu(&convs.item(3), &x, LEAKY_SLOPE);
        let x = g.flatten(scope, &x, self.fc.weight.dims()[0]);
        let dense = scope.child("dense");
        let x = g.linear(&dense.item(0), &x, &self.fc);
        g.leaky_relu(&dense.item(1), &x, LEAKY_SLOPE)
    }
}
