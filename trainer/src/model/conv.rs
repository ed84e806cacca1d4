//! The encoders' convolutions, with a fast CPU path: [`StridedConv`] (valid, strided) and
//! [`conv2d_forward`] (burn's `Conv2d`, e.g. the residual blocks' padded 3×3).
//!
//! burn-ndarray computes the input gradient of a strided convolution as a transposed
//! convolution that takes ~680 ms of a 750 ms train step (shared/STACK.md). On the ndarray
//! backends (`NdArray`, and `Autodiff<NdArray>` for training) [`StridedConv`] runs
//! [`conv_kernel`](super::conv_kernel) instead: im2col and matrix products, forward and
//! backward, registered with burn's autodiff graph as one operation with its own backward.
//!
//! On any other backend it falls back to a formulation in burn's tensor ops, which needs the
//! kernel to be a multiple of the stride:
//! 1. space-to-depth by the stride: `[B, C, H, W]` → `[B, C·s², H/s, W/s]`;
//! 2. the `m × m` (m = k/s) shifted windows of that, side by side on the channel axis
//!    (im2col with unit-step slices): `[B, C·k², OH, OW]`;
//! 3. a product with the weight as a `[C·k², O]` matrix.
//!
//! The weight keeps the stock layout `[O, C, k, k]`, so checkpoints and tests compare with
//! [`burn::nn::conv::Conv2d`] directly.

use std::any::{Any, TypeId};
use std::borrow::Cow;

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::autodiff::NodeId;
use burn::backend::ndarray::{NdArrayTensor, SharedArray};
use burn::backend::{Autodiff, NdArray};
use burn::module::Param;
use burn::nn::conv::Conv2d;
use burn::nn::PaddingConfig2d;
use burn::prelude::*;
use burn::tensor::{TensorMetadata, TensorPrimitive};
use ndarray::{ArrayViewD, Dimension, Ix1, Ix4};
use rand_pcg::Pcg64Mcg;

use super::conv_kernel::{self, ConvShape};
use super::{init, RELU_GAIN};
use crate::onnx::{Graph, Scope};

/// A valid (unpadded) convolution with a square kernel and stride.
#[derive(Config, Debug)]
pub struct StridedConvConfig {
    /// `[in, out]` channels.
    pub channels: [usize; 2],
    /// Kernel side `k`.
    pub kernel: usize,
    /// Stride `s` (on backends other than ndarray, `k` must be a multiple of it).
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
    /// If the kernel or the stride is 0.
    pub fn init<B: Backend>(&self, device: &B::Device, rng: &mut Pcg64Mcg) -> StridedConv<B> {
        let [c_in, c_out] = self.channels;
        let k = self.kernel;
        assert!(
            self.stride > 0 && k > 0,
            "kernel {k} and stride {} must be positive",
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

/// The training backend of `forage-train`.
type TrainCpu = Autodiff<NdArray>;

/// Moves `value` into type `U` when it is that type. burn has no specialisation: this is how
/// the CPU kernel is picked for the ndarray backends while the module stays generic.
fn same_type<T: 'static, U: 'static>(value: T) -> Result<U, T> {
    if TypeId::of::<T>() != TypeId::of::<U>() {
        return Err(value);
    }
    let boxed: Box<dyn Any> = Box::new(value);
    Ok(*boxed.downcast::<U>().expect("the type ids are equal"))
}

/// `x` convolved by `weight` `[out, in, k, k]` plus `bias` at `stride`, zero-padded by
/// `padding` on each side, through [`conv_kernel`] on the ndarray backends; `Err(x)` on any
/// other.
fn cpu_kernel<B: Backend>(
    x: Tensor<B, 4>,
    weight: Tensor<B, 4>,
    bias: Tensor<B, 1>,
    stride: usize,
    padding: usize,
) -> Result<Tensor<B, 4>, Tensor<B, 4>> {
    let x = match same_type::<_, Tensor<TrainCpu, 4>>(x) {
        Ok(x) => {
            let weight = same_type(weight).expect("weight on the input's backend");
            let bias = same_type(bias).expect("bias on the input's backend");
            let y = cpu_autodiff(x, weight, bias, [stride, padding]);
            return Ok(same_type(y).expect("the output goes back to the input's backend"));
        }
        Err(x) => x,
    };
    let x = same_type::<_, Tensor<NdArray, 4>>(x)?;
    let weight = same_type(weight).expect("weight on the input's backend");
    let bias = same_type(bias).expect("bias on the input's backend");
    let y = cpu_inference(x, weight, bias, [stride, padding]);
    Ok(same_type(y).expect("the output goes back to the input's backend"))
}

/// `conv.forward(x)`, through [`conv_kernel`] on the ndarray backends when the convolution is
/// one it computes (square kernel and stride, the same padding on all sides, a bias, no
/// dilation or groups): burn-ndarray's own 3×3 convolution is several times slower, and its
/// backward slower still.
pub fn conv2d_forward<B: Backend>(conv: &Conv2d<B>, x: Tensor<B, 4>) -> Tensor<B, 4> {
    let padding = match conv.padding {
        PaddingConfig2d::Valid => Some(0),
        PaddingConfig2d::Explicit(top, left, bottom, right)
            if top == left && left == bottom && bottom == right =>
        {
            Some(top)
        }
        _ => None,
    };
    let [k, k_w] = conv.kernel_size;
    let [s, s_w] = conv.stride;
    let plain = k == k_w && s == s_w && conv.dilation == [1, 1] && conv.groups == 1;
    match (padding, &conv.bias) {
        (Some(padding), Some(bias)) if plain => {
            match cpu_kernel(x, conv.weight.val(), bias.val(), s, padding) {
                Ok(y) => y,
                Err(x) => conv.forward(x),
            }
        }
        _ => conv.forward(x),
    }
}

impl<B: Backend> StridedConv<B> {
    /// This convolution as an ONNX `Conv` at `scope` on `x`.
    pub(crate) fn onnx(&self, g: &mut Graph, scope: &Scope, x: &str) -> String {
        g.conv(scope, x, &self.weight, Some(&self.bias), self.stride, 0)
    }

    /// `[batch, in, h, w]` → `[batch, out, (h − k)/s + 1, (w − k)/s + 1]`.
    pub fn forward(&self, x: Tensor<B, 4>) -> Tensor<B, 4> {
        let (weight, bias) = (self.weight.val(), self.bias.val());
        match cpu_kernel(x, weight, bias, self.stride, 0) {
            Ok(y) => y,
            Err(x) => self.forward_as_matmul(x),
        }
    }

    /// The formulation in burn's tensor ops (what backends other than ndarray run).
    ///
    /// # Panics
    /// If the kernel is not a multiple of the stride.
    pub fn forward_as_matmul(&self, x: Tensor<B, 4>) -> Tensor<B, 4> {
        let (k, s) = (self.kernel, self.stride);
        assert!(
            k.is_multiple_of(s),
            "kernel {k} is not a multiple of stride {s}"
        );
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

/// The kernel's `[stride, padding]`.
type Geometry = [usize; 2];

fn conv_shape(x: &[usize], weight: &[usize], [stride, padding]: Geometry) -> ConvShape {
    assert_eq!(
        x[1], weight[1],
        "input channels {} do not match the weight's {}",
        x[1], weight[1]
    );
    ConvShape {
        batch: x[0],
        channels: x[1],
        height: x[2],
        width: x[3],
        out: weight[0],
        kernel: weight[2],
        stride,
        padding,
    }
}

/// The `f32` values of a tensor in row-major order, in place when they already lie so.
fn values(tensor: &NdArrayTensor) -> Cow<'_, [f32]> {
    let NdArrayTensor::F32(storage) = tensor else {
        panic!(
            "the convolution runs on f32 tensors, got {:?}",
            tensor.dtype()
        );
    };
    let view = storage.view();
    if let Some(slice) = view.to_slice() {
        return Cow::Borrowed(slice);
    }
    // A broadcast or permuted gradient: copy it through a fixed-rank view, whose iterator is
    // many times faster than the dynamic-rank one.
    Cow::Owned(match view.ndim() {
        1 => fixed::<Ix1>(view),
        4 => fixed::<Ix4>(view),
        _ => view.iter().copied().collect(),
    })
}

fn fixed<D: Dimension>(view: ArrayViewD<'_, f32>) -> Vec<f32> {
    let view = view
        .into_dimensionality::<D>()
        .expect("the rank was checked");
    view.iter().copied().collect()
}

fn tensor(values: Vec<f32>, dims: &[usize]) -> NdArrayTensor {
    let array = SharedArray::from_shape_vec(dims, values).expect("values match the dims");
    NdArrayTensor::from(array)
}

fn forward_kernel(
    x: &NdArrayTensor,
    weight: &NdArrayTensor,
    bias: &NdArrayTensor,
    geometry: Geometry,
) -> NdArrayTensor {
    use burn::tensor::TensorMetadata;
    let shape = conv_shape(&x.shape(), &weight.shape(), geometry);
    let dims = shape.out_dims();
    let mut y = vec![0.0; dims.iter().product()];
    conv_kernel::forward(&shape, &values(x), &values(weight), &values(bias), &mut y);
    tensor(y, &dims)
}

fn cpu_inference(
    x: Tensor<NdArray, 4>,
    weight: Tensor<NdArray, 4>,
    bias: Tensor<NdArray, 1>,
    geometry: Geometry,
) -> Tensor<NdArray, 4> {
    let y = forward_kernel(
        &x.into_primitive().tensor(),
        &weight.into_primitive().tensor(),
        &bias.into_primitive().tensor(),
        geometry,
    );
    Tensor::from_primitive(TensorPrimitive::Float(y))
}

/// The backward of the convolution in burn's autodiff graph.
#[derive(Debug)]
struct ConvBackward;

impl Backward<NdArray, 3> for ConvBackward {
    /// The input's and the weight's nodes, the stride and the padding.
    type State = (NodeId, NodeId, Geometry);

    fn backward(
        self,
        ops: Ops<Self::State, 3>,
        grads: &mut Gradients,
        checkpointer: &mut Checkpointer,
    ) {
        let [node_x, node_weight, node_bias] = ops.parents;
        let dy = grads.consume::<NdArray>(&ops.node);
        let (x_state, weight_state, geometry) = ops.state;
        let x = checkpointer.retrieve_node_output::<NdArrayTensor>(x_state);
        let weight = checkpointer.retrieve_node_output::<NdArrayTensor>(weight_state);
        let (x_dims, weight_dims) = (x.shape().to_vec(), weight.shape().to_vec());
        let shape = conv_shape(&x_dims, &weight_dims, geometry);
        let g = conv_kernel::backward(
            &shape,
            &values(&x),
            &values(&weight),
            &values(&dy),
            node_x.is_some(),
        );
        if let (Some(node), Some(dx)) = (node_x, g.x) {
            grads.register::<NdArray>(node.id, tensor(dx, &x_dims));
        }
        if let Some(node) = node_weight {
            grads.register::<NdArray>(node.id, tensor(g.weight, &weight_dims));
        }
        if let Some(node) = node_bias {
            grads.register::<NdArray>(node.id, tensor(g.bias, &[shape.out]));
        }
    }
}

fn cpu_autodiff(
    x: Tensor<TrainCpu, 4>,
    weight: Tensor<TrainCpu, 4>,
    bias: Tensor<TrainCpu, 1>,
    geometry: Geometry,
) -> Tensor<TrainCpu, 4> {
    let (x, weight, bias) = (
        x.into_primitive().tensor(),
        weight.into_primitive().tensor(),
        bias.into_primitive().tensor(),
    );
    let prepared = ConvBackward
        .prepare::<NoCheckpointing>([x.node.clone(), weight.node.clone(), bias.node.clone()])
        .compute_bound()
        .stateful();
    let y = match prepared {
        OpsKind::Tracked(mut prep) => {
            let x_state = prep.checkpoint(&x);
            let weight_state = prep.checkpoint(&weight);
            let y = forward_kernel(&x.primitive, &weight.primitive, &bias.primitive, geometry);
            prep.finish((x_state, weight_state, geometry), y)
        }
        OpsKind::UnTracked(prep) => prep.finish(forward_kernel(
            &x.primitive,
            &weight.primitive,
            &bias.primitive,
            geometry,
        )),
    };
    Tensor::from_primitive(TensorPrimitive::Float(y))
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::backend::{Autodiff, NdArray};
    use burn::module::AutodiffModule;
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

    /// `conv2d_forward` on a padded 3×3 (a residual block's) against `Conv2d::forward`, with
    /// its gradients, and the inference backend's output too.
    #[test]
    fn padded_conv2d_takes_the_kernel_with_the_stock_result() {
        let device = Default::default();
        let stock = Conv2dConfig::new([3, 4], [3, 3])
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .init::<B>(&device);
        let x = Tensor::<B, 4>::random([2, 3, 6, 9], Distribution::Default, &device);
        let (xa, xb) = (x.clone().require_grad(), x.require_grad());
        let (ya, yb) = (
            conv2d_forward(&stock, xa.clone()),
            stock.forward(xb.clone()),
        );
        assert_eq!(ya.dims(), [2, 4, 6, 9]);
        assert!(max_diff(ya.clone().inner(), yb.clone().inner()) < 1e-5);
        let weights = |y: &Tensor<B, 4>| {
            let n = y.shape().num_elements();
            Tensor::<B, 1, Int>::arange(0..n as i64, &device)
                .float()
                .reshape(y.dims())
                .sin()
        };
        let (wa, wb) = (weights(&ya), weights(&yb));
        let (ga, gb) = ((ya * wa).sum().backward(), (yb * wb).sum().backward());
        let dx = max_diff(xa.grad(&ga).unwrap(), xb.grad(&gb).unwrap());
        let dw = max_diff(
            stock.weight.val().grad(&ga).unwrap(),
            stock.weight.val().grad(&gb).unwrap(),
        );
        assert!(dx < 1e-4 && dw < 1e-3, "{dx} {dw}");
        let inference = stock.valid();
        let x = xa.inner();
        let d = max_diff(conv2d_forward(&inference, x.clone()), inference.forward(x));
        assert!(d < 1e-5, "{d}");
    }

    #[test]
    fn equals_the_stock_convolution_and_its_gradients() {
        agrees_with_stock(1, 4, 8, 4, [30, 41]); // conv1's shape, smaller
        agrees_with_stock(5, 6, 4, 2, [20, 37]); // conv2's
        agrees_with_stock(3, 2, 3, 1, [9, 12]); // NatureCNN's conv3
    }
}
