//! A strided convolution written as space-to-depth, shifted slices and one matrix product.
//!
//! burn-ndarray computes the input gradient of a strided convolution as a transposed
//! convolution that takes ~680 ms of a 750 ms train step (shared/STACK.md). When the kernel
//! is a multiple of the stride (8×8/4, 4×4/2, 3×3/1 here), the same convolution is:
//!
//! 1. space-to-depth by the stride: `[B, C, H, W]` → `[B, C·s², H/s, W/s]`;
//! 2. the `m × m` (m = k/s) shifted windows of that, side by side on the channel axis
//!    (im2col with unit-step slices): `[B, C·k², OH, OW]`;
//! 3. a product with the weight as a `[C·k², O]` matrix.
//!
//! Every step is a reshape, a permutation, a unit-step slice, a concatenation or a matrix
//! product, whose gradients burn has in fast forms. The weight keeps the stock layout
//! `[O, C, k, k]`, so checkpoints and tests compare with [`burn::nn::conv::Conv2d`] directly.

use burn::module::Param;
use burn::prelude::*;
use burn::tensor::ops::ConvOptions;
use rand_pcg::Pcg64Mcg;

use super::{init, RELU_GAIN};

/// A valid (unpadded) convolution with a kernel that is a multiple of its stride.
#[derive(Config, Debug)]
pub struct StridedConvConfig {
    /// `[in, out]` channels.
    pub channels: [usize; 2],
    /// Kernel side `k`.
    pub kernel: usize,
    /// Stride `s` (`k` must be a multiple of it).
    pub stride: usize,
}

/// The convolution's parameters: the weight `[out, in, k, k]` and the bias `[out]`.
#[derive(Module, Debug)]
pub struct StridedConv<B: Backend> {
    /// `[out, in, k, k]`, as `Conv2d` keeps it.
    pub weight: Param<Tensor<B, 4>>,
    /// `[out]`.
    pub bias: Param<Tensor<B, 1>>,
    kernel: usize,
    stride: usize,
}

impl StridedConvConfig {
    /// Orthogonal weights of gain √2 over `[out, in·k·k]`, zero bias.
    ///
    /// # Panics
    /// If the kernel is not a multiple of the stride.
    pub fn init<B: Backend>(&self, device: &B::Device, rng: &mut Pcg64Mcg) -> StridedConv<B> {
        let [c_in, c_out] = self.channels;
        let k = self.kernel;
        assert!(
            self.stride > 0 && k.is_multiple_of(self.stride),
            "kernel {k} is not a multiple of stride {}",
            self.stride
        );
        let weight = init::orthogonal_matrix(c_out, c_in * k * k, RELU_GAIN, rng);
        StridedConv {
            weight: Param::from_tensor(Tensor::from_data(
                TensorData::new(weight, [c_out, c_in, k, k]),
                device,
            )),
            bias: Param::from_tensor(Tensor::zeros([c_out], device)),
            kernel: k,
            stride: self.stride,
        }
    }
}

impl<B: Backend> StridedConv<B> {
    /// `[batch, in, h, w]` → `[batch, out, (h − k)/s + 1, (w − k)/s + 1]`.
    ///
    /// Without autodiff (inference on the inner backend) the stock convolution is faster
    /// and is used; with it, the matrix formulation, whose backward is.
    pub fn forward(&self, x: Tensor<B, 4>) -> Tensor<B, 4> {
        if !B::ad_enabled(&x.device()) {
            let s = self.stride;
            return burn::tensor::module::conv2d(
                x,
                self.weight.val(),
                Some(self.bias.val()),
                ConvOptions::new([s, s], [0, 0], [1, 1], 1),
            );
        }
        self.forward_as_matmul(x)
    }

    /// The matrix formulation (what training runs), whatever the backend.
    pub fn forward_as_matmul(&self, x: Tensor<B, 4>) -> Tensor<B, 4> {
        let (k, s) = (self.kernel, self.stride);
        let m = k / s;
        let [batch, c, h, w] = x.dims();
        let [c_out, ..] = self.weight.dims();
        let (oh, ow) = ((h - k) / s + 1, (w - k) / s + 1);
        // Rows and columns the output reads, in blocks of s.
        let (hb, wb) = (oh + m - 1, ow + m - 1);
        // 1. Space-to-depth: channel c·s² + ph·s + pw holds pixel (s·i + ph, s·j + pw).
        let x = x
            .slice([0..batch, 0..c, 0..hb * s, 0..wb * s])
            .reshape([batch, c, hb, s, wb, s])
            .permute([0, 1, 3, 5, 2, 4])
            .reshape([batch, c * s * s, hb, wb]);
        // 2. The m × m shifted windows, window (dh, dw) at channels (dh·m + dw)·C·s².
        let windows: Vec<Tensor<B, 4>> = (0..m * m)
            .map(|i| {
                let (dh, dw) = (i / m, i % m);
                x.clone()
                    .slice([0..batch, 0..c * s * s, dh..dh + oh, dw..dw + ow])
            })
            .collect();
        let patches = Tensor::cat(windows, 1).reshape([batch, c * k * k, oh * ow]);
        // 3. The weight in the same order: out × (dh, dw, c, ph, pw).
        let weight = self
            .weight
            .val()
            .reshape([c_out, c, m, s, m, s])
            .permute([0, 2, 4, 1, 3, 5])
            .reshape([1, c_out, c * k * k]);
        // One product per sample, [out, C·k²] × [C·k², oh·ow]: the result is already NCHW.
        let y = weight.matmul(patches) + self.bias.val().reshape([1, c_out, 1]);
        y.reshape([batch, c_out, oh, ow])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::backend::{Autodiff, NdArray};
    use burn::nn::conv::Conv2dConfig;
    use burn::tensor::Distribution;

    type B = Autodiff<NdArray>;

    fn max_diff<const D: usize>(a: Tensor<NdArray, D>, b: Tensor<NdArray, D>) -> f32 {
        (a - b).abs().max().into_scalar()
    }

    /// Output and the gradients of input, weight and bias against burn's stock `Conv2d`.
    fn agrees_with_stock(c_in: usize, c_out: usize, k: usize, s: usize, hw: [usize; 2]) {
        let device = Default::default();
        let ours =
            StridedConvConfig::new([c_in, c_out], k, s).init::<B>(&device, &mut init::rng(3));
        let mut stock = Conv2dConfig::new([c_in, c_out], [k, k])
            .with_stride([s, s])
            .init::<B>(&device);
        stock.weight = Param::from_tensor(ours.weight.val());
        stock.bias = Some(Param::from_tensor(Tensor::<B, 1>::random(
            [c_out],
            Distribution::Default,
            &device,
        )));
        let ours = StridedConv {
            bias: Param::from_tensor(stock.bias.as_ref().unwrap().val()),
            ..ours
        };
        let x = Tensor::<B, 4>::random([3, c_in, hw[0], hw[1]], Distribution::Default, &device);
        let probe = |y: Tensor<B, 4>| {
            // A loss that weighs every output differently.
            let n = y.shape().num_elements();
            let w = Tensor::<B, 1, Int>::arange(0..n as i64, &device)
                .float()
                .reshape(y.dims())
                .sin();
            (y * w).sum()
        };
        let (xa, xb) = (x.clone().require_grad(), x.require_grad());
        let (ya, yb) = (ours.forward(xa.clone()), stock.forward(xb.clone()));
        assert_eq!(ya.dims(), yb.dims());
        assert!(max_diff(ya.clone().inner(), yb.clone().inner()) < 1e-4);
        let (ga, gb) = (probe(ya).backward(), probe(yb).backward());
        let tol = 1e-4;
        let dx = max_diff(xa.grad(&ga).unwrap(), xb.grad(&gb).unwrap());
        let dw = max_diff(
            ours.weight.val().grad(&ga).unwrap(),
            stock.weight.val().grad(&gb).unwrap(),
        );
        let db = max_diff(
            ours.bias.val().grad(&ga).unwrap(),
            stock.bias.as_ref().unwrap().val().grad(&gb).unwrap(),
        );
        assert!(
            dx < tol && dw < tol * 10.0 && db < tol * 10.0,
            "k{k}/s{s}: {dx} {dw} {db}"
        );
    }

    #[test]
    fn inference_takes_the_stock_path_with_the_same_result() {
        let device = Default::default();
        let conv = StridedConvConfig::new([4, 3], 4, 2).init::<NdArray>(&device, &mut init::rng(1));
        let x = Tensor::<NdArray, 4>::random([2, 4, 12, 15], Distribution::Default, &device);
        let d = max_diff(conv.forward(x.clone()), conv.forward_as_matmul(x));
        assert!(d < 1e-5, "{d}");
    }

    #[test]
    fn equals_the_stock_convolution_and_its_gradients() {
        agrees_with_stock(1, 4, 8, 4, [30, 41]); // conv1's shape, smaller
        agrees_with_stock(5, 6, 4, 2, [20, 37]); // conv2's
        agrees_with_stock(3, 2, 3, 1, [9, 12]); // NatureCNN's conv3
    }
}
