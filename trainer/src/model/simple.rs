//! SimpleCNN, the Track 1 encoder: two convolutions with aggressive downsampling and one
//! fully connected layer.

use burn::nn::Linear;
use burn::prelude::*;
use burn::tensor::activation::leaky_relu;
use rand_pcg::Pcg64Mcg;

use super::conv::{StridedConv, StridedConvConfig};
use super::{orthogonal, RELU_GAIN};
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
        let x = leaky_relu(self.conv1.forward(x), LEAKY_SLOPE); // [batch, 16, 20, 37]
        let x = leaky_relu(self.conv2.forward(x), LEAKY_SLOPE); // [batch, 32, 9, 17]
        let x = x.flatten::<2>(1, 3); // [batch, 4896]
        leaky_relu(self.fc.forward(x), LEAKY_SLOPE) // [batch, 256]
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
