//! The strided convolution on the CPU, forward and backward, as im2col plus matrix products
//! on plain `f32` slices (NCHW, contiguous), unpadded or zero-padded on all four sides.
//!
//! burn-ndarray's own backward of a strided convolution is a transposed convolution that took
//! ~680 ms of a 750 ms train step (shared/STACK.md), and a formulation in burn's tensor ops
//! spends most of its time copying permuted tensors element by element. Here each sample is
//! one im2col gather into a scratch matrix and one to three `sgemm` calls (ndarray's
//! `general_mat_mul`, i.e. matrixmultiply), samples in parallel on rayon's pool.
//!
//! Per sample, with `P` the `[L, C·k²]` patch matrix (`L = OH·OW`, one window per row) and
//! `W` the weight as `[O, C·k²]` (the stock `[O, C, k, k]` layout, flattened):
//! - forward: `Y = W·Pᵀ + b`, `[O, L]`, already NCHW;
//! - weight gradient: `∂W += ∂Y·P`, bias gradient: `∂b += Σₗ ∂Y`;
//! - input gradient: `∂P = ∂Yᵀ·W`, scattered back onto the input (col2im).
//!
//! A padded convolution (the residual blocks' 3×3, padding 1) first copies each sample into a
//! zero-bordered scratch image and runs the unpadded one on that; its input gradient is
//! scattered onto a bordered scratch and cropped. The copy costs one pass over the input,
//! against the `C·k²`-fold gather that follows it.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;

/// The sizes of one convolution: input `[batch, channels, height, width]`, weight
/// `[out, channels, kernel, kernel]`, stride, zero padding.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvShape {
    /// Samples.
    pub batch: usize,
    /// Input channels `C`.
    pub channels: usize,
    /// Input height.
    pub height: usize,
    /// Input width.
    pub width: usize,
    /// Output channels `O`.
    pub out: usize,
    /// Kernel side `k`.
    pub kernel: usize,
    /// Stride `s`.
    pub stride: usize,
    /// Zeros added on each side of the input `p` (0: a valid convolution).
    pub padding: usize,
}

impl ConvShape {
    /// Output `[height, width]`: `(h + 2p − k)/s + 1` by `(w + 2p − k)/s + 1`.
    pub fn out_hw(&self) -> [usize; 2] {
        let padded = self.padded();
        [
            (padded.height - self.kernel) / self.stride + 1,
            (padded.width - self.kernel) / self.stride + 1,
        ]
    }

    /// The unpadded convolution on the bordered input, which computes the same output.
    fn padded(&self) -> ConvShape {
        ConvShape {
            height: self.height + 2 * self.padding,
            width: self.width + 2 * self.padding,
            padding: 0,
            ..*self
        }
    }

    /// Output `[batch, out, height, width]`.
    pub fn out_dims(&self) -> [usize; 4] {
        let [oh, ow] = self.out_hw();
        [self.batch, self.out, oh, ow]
    }

    /// Output positions per channel `L`.
    fn positions(&self) -> usize {
        let [oh, ow] = self.out_hw();
        oh * ow
    }

    /// Rows of the patch matrix, `C·k²`.
    fn patch_rows(&self) -> usize {
        self.channels * self.kernel * self.kernel
    }

    fn sample_len(&self) -> usize {
        self.channels * self.height * self.width
    }
}

/// Where each row of a sample (`[C, H, W]`, row by row) starts inside its bordered image
/// (`[C, H + 2p, W + 2p]`).
fn interior_rows(shape: &ConvShape) -> impl Iterator<Item = usize> + '_ {
    let p = shape.padding;
    let wide = shape.width + 2 * p;
    (0..shape.channels).flat_map(move |c| {
        (0..shape.height).map(move |i| (c * (shape.height + 2 * p) + i + p) * wide + p)
    })
}

/// Copies one sample into the interior of `bordered`, whose border stays zero.
fn pad(shape: &ConvShape, x: &[f32], bordered: &mut [f32]) {
    let w = shape.width;
    for (row, at) in x.chunks_exact(w).zip(interior_rows(shape)) {
        bordered[at..at + w].copy_from_slice(row);
    }
}

/// Adds the interior of `bordered` (the gradient of the bordered image) onto `dx`.
fn crop_add(shape: &ConvShape, bordered: &[f32], dx: &mut [f32]) {
    let w = shape.width;
    for (row, at) in dx.chunks_exact_mut(w).zip(interior_rows(shape)) {
        for (d, v) in row.iter_mut().zip(&bordered[at..at + w]) {
            *d += v;
        }
    }
}

/// Per-sample scratch: the patch matrix and, for a padded convolution, the bordered image.
struct Scratch {
    patches: Vec<f32>,
    bordered: Vec<f32>,
}

impl Scratch {
    fn new(shape: &ConvShape) -> Self {
        let bordered = if shape.padding > 0 {
            shape.padded().sample_len()
        } else {
            0
        };
        Scratch {
            patches: vec![0.0; shape.patch_rows() * shape.positions()],
            bordered: vec![0.0; bordered],
        }
    }

    /// One sample's patches, `[L, C·k²]`, gathered from its (bordered) input.
    fn gather(&mut self, shape: &ConvShape, x: &[f32]) {
        if shape.padding == 0 {
            im2col(shape, x, &mut self.patches);
        } else {
            pad(shape, x, &mut self.bordered);
            im2col(&shape.padded(), &self.bordered, &mut self.patches);
        }
    }

    /// Adds the patch gradients in `self.patches` onto the sample's input gradient `dx`.
    fn scatter(&mut self, shape: &ConvShape, dx: &mut [f32]) {
        if shape.padding == 0 {
            col2im(shape, &self.patches, dx);
        } else {
            self.bordered.fill(0.0);
            col2im(&shape.padded(), &self.patches, &mut self.bordered);
            crop_add(shape, &self.bordered, dx);
        }
    }
}

/// Gathers one sample's patches into `patches`, `[L, C·k²]`: output position `i·OW + j`
/// holds its window, channel-major, then row by row, each row `k` contiguous pixels of the
/// input (so both sides of every copy are contiguous). `shape` is unpadded.
fn im2col(shape: &ConvShape, x: &[f32], patches: &mut [f32]) {
    // A kernel side known at compile time turns each row copy into a few vector moves
    // instead of a call to memmove; 0 stands for any other side.
    match shape.kernel {
        8 => gather::<8>(shape, x, patches),
        4 => gather::<4>(shape, x, patches),
        3 => gather::<3>(shape, x, patches),
        2 => gather::<2>(shape, x, patches),
        _ => gather::<0>(shape, x, patches),
    }
}

/// Adds one sample's patch gradients (`[L, C·k²]`) back onto its input gradient (the
/// adjoint of [`im2col`]).
fn col2im(shape: &ConvShape, patches: &[f32], dx: &mut [f32]) {
    match shape.kernel {
        8 => scatter::<8>(shape, patches, dx),
        4 => scatter::<4>(shape, patches, dx),
        3 => scatter::<3>(shape, patches, dx),
        2 => scatter::<2>(shape, patches, dx),
        _ => scatter::<0>(shape, patches, dx),
    }
}

/// Calls `row(patch_offset, input_offset, k)` for every kernel row of every window, in the
/// order of the patch matrix. `K` is the kernel side when known at compile time, else 0.
#[inline(always)]
fn for_each_row<const K: usize>(shape: &ConvShape, mut row: impl FnMut(usize, usize, usize)) {
    let k = if K == 0 { shape.kernel } else { K };
    let (s, h, w) = (shape.stride, shape.height, shape.width);
    let [oh, ow] = shape.out_hw();
    let rows = shape.patch_rows();
    for i in 0..oh {
        for j in 0..ow {
            let patch = (i * ow + j) * rows;
            for c in 0..shape.channels {
                for kh in 0..k {
                    row(
                        patch + (c * k + kh) * k,
                        (c * h + i * s + kh) * w + j * s,
                        k,
                    );
                }
            }
        }
    }
}

fn gather<const K: usize>(shape: &ConvShape, x: &[f32], patches: &mut [f32]) {
    for_each_row::<K>(shape, |p, at, k| {
        patches[p..p + k].copy_from_slice(&x[at..at + k]);
    });
}

fn scatter<const K: usize>(shape: &ConvShape, patches: &[f32], dx: &mut [f32]) {
    for_each_row::<K>(shape, |p, at, k| {
        for (d, v) in dx[at..at + k].iter_mut().zip(&patches[p..p + k]) {
            *d += v;
        }
    });
}

fn matrix(data: &[f32], rows: usize, cols: usize) -> MatRef<'_, f32> {
    MatRef::from_row_major_slice(data, rows, cols)
}

fn matrix_mut(data: &mut [f32], rows: usize, cols: usize) -> MatMut<'_, f32> {
    MatMut::from_row_major_slice_mut(data, rows, cols)
}

fn check_lengths(shape: &ConvShape, x: &[f32], weight: &[f32]) {
    let padded = shape.padded();
    assert!(
        shape.kernel > 0
            && shape.stride > 0
            && padded.height >= shape.kernel
            && padded.width >= shape.kernel,
        "convolution {shape:?}: the kernel must fit the input"
    );
    assert_eq!(x.len(), shape.batch * shape.sample_len(), "input length");
    assert_eq!(
        weight.len(),
        shape.out * shape.patch_rows(),
        "weight length"
    );
}

/// `y = conv(x, weight) + bias`, `[batch, out, OH, OW]` into `y`.
///
/// # Panics
/// If a slice's length does not match `shape`.
pub fn forward(shape: &ConvShape, x: &[f32], weight: &[f32], bias: &[f32], y: &mut [f32]) {
    check_lengths(shape, x, weight);
    let (rows, l, o) = (shape.patch_rows(), shape.positions(), shape.out);
    assert_eq!(bias.len(), o, "bias length");
    assert_eq!(y.len(), shape.batch * o * l, "output length");
    let w = matrix(weight, o, rows);
    y.par_chunks_mut(o * l)
        .zip(x.par_chunks(shape.sample_len()))
        .for_each_init(
            || Scratch::new(shape),
            |scratch, (y, x)| {
                scratch.gather(shape, x);
                for (y_row, b) in y.chunks_exact_mut(l).zip(bias) {
                    y_row.fill(*b);
                }
                matmul(
                    matrix_mut(y, o, l),
                    Accum::Add,
                    w,
                    matrix(&scratch.patches, l, rows).transpose(),
                    1.0,
                    Par::Seq,
                );
            },
        );
}

/// The gradients of [`forward`] given the output's gradient `dy`.
#[derive(Debug)]
pub struct ConvGrads {
    /// `[batch, channels, height, width]`, when asked for.
    pub x: Option<Vec<f32>>,
    /// `[out, channels, kernel, kernel]`.
    pub weight: Vec<f32>,
    /// `[out]`.
    pub bias: Vec<f32>,
}

/// Groups of samples whose weight and bias gradients are summed apart (more than the cores
/// of any machine this runs on, fixed so that results do not depend on the core count).
const GRADIENT_GROUPS: usize = 16;

/// Per-group partial sums of the weight and bias gradients, and the scratch.
struct Partial {
    scratch: Scratch,
    weight: Vec<f32>,
    bias: Vec<f32>,
}

impl Partial {
    fn new(shape: &ConvShape) -> Self {
        Partial {
            scratch: Scratch::new(shape),
            weight: vec![0.0; shape.out * shape.patch_rows()],
            bias: vec![0.0; shape.out],
        }
    }

    fn add(mut self, other: Partial) -> Partial {
        for (a, b) in self.weight.iter_mut().zip(&other.weight) {
            *a += b;
        }
        for (a, b) in self.bias.iter_mut().zip(&other.bias) {
            *a += b;
        }
        self
    }
}

/// Gradients of the input (if `input_grad`), the weight and the bias.
///
/// # Panics
/// If a slice's length does not match `shape`.
pub fn backward(
    shape: &ConvShape,
    x: &[f32],
    weight: &[f32],
    dy: &[f32],
    input_grad: bool,
) -> ConvGrads {
    check_lengths(shape, x, weight);
    let (rows, l, o) = (shape.patch_rows(), shape.positions(), shape.out);
    assert_eq!(dy.len(), shape.batch * o * l, "output gradient length");
    let w = matrix(weight, o, rows);
    // One sample: accumulate ∂W and ∂b, and, with `dx`, scatter Wᵀ·∂Y onto it.
    let sample = |mut acc: Partial, x: &[f32], dy: &[f32], dx: Option<&mut [f32]>| {
        let dy_m = matrix(dy, o, l);
        for (b, row) in acc.bias.iter_mut().zip(dy.chunks_exact(l)) {
            *b += row.iter().sum::<f32>();
        }
        acc.scratch.gather(shape, x);
        matmul(
            matrix_mut(&mut acc.weight, o, rows),
            Accum::Add,
            dy_m,
            matrix(&acc.scratch.patches, l, rows),
            1.0,
            Par::Seq,
        );
        if let Some(dx) = dx {
            matmul(
                matrix_mut(&mut acc.scratch.patches, l, rows),
                Accum::Replace,
                dy_m.transpose(),
                w,
                1.0,
                Par::Seq,
            );
            acc.scratch.scatter(shape, dx);
        }
        acc
    };
    // Samples are summed in fixed groups, and the groups in order, so the gradients do not
    // depend on how rayon happens to split the work: training stays bit-for-bit repeatable.
    let group = shape.batch.div_ceil(GRADIENT_GROUPS).max(1);
    let mut dx = input_grad.then(|| vec![0.0f32; x.len()]);
    let groups = x
        .par_chunks(group * shape.sample_len())
        .zip(dy.par_chunks(group * o * l));
    let partials: Vec<Partial> = match dx.as_mut() {
        Some(dx) => groups
            .zip(dx.par_chunks_mut(group * shape.sample_len()))
            .map(|((x, dy), dx)| {
                let samples = x
                    .chunks_exact(shape.sample_len())
                    .zip(dy.chunks_exact(o * l))
                    .zip(dx.chunks_exact_mut(shape.sample_len()));
                samples.fold(Partial::new(shape), |acc, ((x, dy), dx)| {
                    sample(acc, x, dy, Some(dx))
                })
            })
            .collect(),
        None => groups
            .map(|(x, dy)| {
                let samples = x
                    .chunks_exact(shape.sample_len())
                    .zip(dy.chunks_exact(o * l));
                samples.fold(Partial::new(shape), |acc, (x, dy)| sample(acc, x, dy, None))
            })
            .collect(),
    };
    let total = partials
        .into_iter()
        .reduce(Partial::add)
        .unwrap_or_else(|| Partial::new(shape));
    ConvGrads {
        x: dx,
        weight: total.weight,
        bias: total.bias,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The definition, one output at a time.
    fn naive(shape: &ConvShape, x: &[f32], w: &[f32], b: &[f32]) -> Vec<f32> {
        let [oh, ow] = shape.out_hw();
        let (c, h, wd, k, s, p) = (
            shape.channels,
            shape.height,
            shape.width,
            shape.kernel,
            shape.stride,
            shape.padding as isize,
        );
        let mut y = vec![0.0; shape.batch * shape.out * oh * ow];
        for n in 0..shape.batch {
            for o in 0..shape.out {
                for i in 0..oh {
                    for j in 0..ow {
                        let mut acc = b[o];
                        for ci in 0..c {
                            for kh in 0..k {
                                for kw in 0..k {
                                    // Input pixel (row, col) of the unbordered image; outside
                                    // it, the padding's zeros.
                                    let row = (i * s + kh) as isize - p;
                                    let col = (j * s + kw) as isize - p;
                                    if row < 0 || col < 0 || row >= h as isize || col >= wd as isize
                                    {
                                        continue;
                                    }
                                    let (row, col) = (row as usize, col as usize);
                                    acc += w[((o * c + ci) * k + kh) * k + kw]
                                        * x[((n * c + ci) * h + row) * wd + col];
                                }
                            }
                        }
                        y[((n * shape.out + o) * oh + i) * ow + j] = acc;
                    }
                }
            }
        }
        y
    }

    fn values(n: usize, seed: f32) -> Vec<f32> {
        (0..n).map(|i| ((i as f32 + seed) * 0.618).sin()).collect()
    }

    fn shapes() -> [ConvShape; 5] {
        let s = |batch, channels, height, width, out, kernel, stride, padding| ConvShape {
            batch,
            channels,
            height,
            width,
            out,
            kernel,
            stride,
            padding,
        };
        // conv1 and conv2 of SimpleCNN, smaller; a kernel that is no multiple of its stride;
        // a residual block's padded 3×3; a padding wider than the image is tall.
        [
            s(3, 1, 22, 31, 4, 8, 4, 0),
            s(2, 5, 20, 37, 6, 4, 2, 0),
            s(2, 3, 9, 11, 2, 3, 2, 0),
            s(2, 4, 7, 10, 3, 3, 1, 1),
            s(1, 2, 1, 5, 2, 3, 2, 2),
        ]
    }

    #[test]
    fn forward_equals_the_definition() {
        for shape in shapes() {
            let x = values(shape.batch * shape.sample_len(), 1.0);
            let w = values(shape.out * shape.patch_rows(), 2.0);
            let b = values(shape.out, 3.0);
            let mut y = vec![f32::NAN; shape.out_dims().iter().product()];
            forward(&shape, &x, &w, &b, &mut y);
            let want = naive(&shape, &x, &w, &b);
            let d = y
                .iter()
                .zip(&want)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f32::max);
            assert!(d < 1e-4, "{shape:?}: {d}");
        }
    }

    /// The loss `Σ g·y` is linear, so its gradients are exact sums that the naive forward
    /// checks through finite differences of size 1 (no rounding from a small step).
    #[test]
    fn backward_equals_the_adjoint_of_the_definition() {
        for shape in shapes() {
            let x = values(shape.batch * shape.sample_len(), 1.0);
            let w = values(shape.out * shape.patch_rows(), 2.0);
            let b = values(shape.out, 3.0);
            let g = values(shape.out_dims().iter().product(), 4.0);
            let loss = |x: &[f32], w: &[f32], b: &[f32]| -> f64 {
                naive(&shape, x, w, b)
                    .iter()
                    .zip(&g)
                    .map(|(y, g)| f64::from(y * g))
                    .sum()
            };
            let grads = backward(&shape, &x, &w, &g, true);
            let base = loss(&x, &w, &b);
            // ∂loss/∂v = loss(v + 1) − loss(v) − (terms that do not depend on v), and the
            // loss is affine in each single input, weight or bias, so this is exact.
            let check = |got: &[f32], which: usize| {
                for (i, got) in got.iter().enumerate().step_by(7) {
                    let (mut x1, mut w1, mut b1) = (x.clone(), w.clone(), b.clone());
                    match which {
                        0 => x1[i] += 1.0,
                        1 => w1[i] += 1.0,
                        _ => b1[i] += 1.0,
                    }
                    let want = loss(&x1, &w1, &b1) - base;
                    assert!(
                        (f64::from(*got) - want).abs() < 1e-3,
                        "{shape:?} grad {which}[{i}]: {got} vs {want}"
                    );
                }
            };
            check(grads.x.as_ref().unwrap(), 0);
            check(&grads.weight, 1);
            check(&grads.bias, 2);
            let without = backward(&shape, &x, &w, &g, false);
            assert!(without.x.is_none());
            assert_eq!(without.weight, grads.weight);
        }
    }
}
