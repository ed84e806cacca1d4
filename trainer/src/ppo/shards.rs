//! A minibatch in shards: its samples split into a fixed number of near-equal parts whose
//! gradients are computed side by side, each on its own autodiff graph, and summed.
//!
//! Why: burn-ndarray runs most of a train step's operations (the elementwise ones, the
//! dense layer's products and their transposes, the loss) on one thread; only the
//! convolutions use both cores. With the minibatch in two shards, each on its own copy of the
//! network's leaves (same values, same parameter ids, separate graphs, so that neither
//! backward waits on the other's lock), those serial parts of one shard run beside those of
//! the other. Each shard's loss is weighted by its share of the samples, so the summed
//! gradient is the whole minibatch's (up to the order of floating-point sums).
//!
//! The number of shards is a setting ([`PpoConfig::minibatch_shards`](super::PpoConfig)),
//! never the machine's core count: a run gives the same bits on any machine.

use std::ops::Range;

use burn::module::{AutodiffModule, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::prelude::*;
use burn::tensor::backend::AutodiffBackend;

/// The shards `forage-train` splits minibatches into unless told otherwise (its
/// `--minibatch-shards`): on 2 cores the train step of the Track 1 models takes ~26% less time
/// with 2 than with 1, and more with 4 than with 2 (README, "Speed of the train step").
pub const DEFAULT_MINIBATCH_SHARDS: usize = 2;

/// The sample ranges of `shards` near-equal parts of a minibatch of `batch` (earlier parts
/// are the shorter when it does not divide; never an empty part: at most `batch` parts).
pub fn shard_ranges(batch: usize, shards: usize) -> Vec<Range<usize>> {
    let shards = shards.clamp(1, batch.max(1));
    (0..shards)
        .map(|s| s * batch / shards..(s + 1) * batch / shards)
        .collect()
}

struct AddInto<'a> {
    sum: &'a mut GradientsParams,
    part: &'a mut GradientsParams,
}

impl<B: AutodiffBackend> ModuleVisitor<B> for AddInto<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<B, D>>) {
        let Some(part) = self.part.remove::<B::InnerBackend, D>(param.id) else {
            return;
        };
        let sum = match self.sum.remove::<B::InnerBackend, D>(param.id) {
            Some(sum) => sum + part,
            None => part,
        };
        self.sum.register(param.id, sum);
    }
}

/// The shards' gradients of `module`'s parameters summed, in the order given (a fixed order:
/// the same bits every time).
pub fn sum_gradients<B: AutodiffBackend, M: AutodiffModule<B>>(
    module: &M,
    parts: Vec<GradientsParams>,
) -> GradientsParams {
    let mut parts = parts.into_iter();
    let mut sum = parts.next().unwrap_or_default();
    for mut part in parts {
        module.visit(&mut AddInto {
            sum: &mut sum,
            part: &mut part,
        });
    }
    sum
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::backend::{Autodiff, NdArray};
    use burn::nn::{Linear, LinearConfig};
    use burn::tensor::Tolerance;

    type B = Autodiff<NdArray>;

    #[test]
    fn shards_cover_the_minibatch_once_in_order() {
        assert_eq!(shard_ranges(128, 1), vec![0..128]);
        assert_eq!(shard_ranges(128, 2), vec![0..64, 64..128]);
        assert_eq!(shard_ranges(7, 3), vec![0..2, 2..4, 4..7]);
        assert_eq!(shard_ranges(2, 5), vec![0..1, 1..2]);
    }

    fn grads_of(layer: &Linear<B>, rows: &[[f32; 3]], weight: f32) -> GradientsParams {
        let flat: Vec<f32> = rows.iter().flatten().copied().collect();
        let x = Tensor::<B, 1>::from_floats(flat.as_slice(), &Default::default())
            .reshape([rows.len(), 3]);
        let loss = layer.forward(x).powi_scalar(2).mean().mul_scalar(weight);
        GradientsParams::from_grads(loss.backward(), layer)
    }

    #[test]
    fn weighted_shards_on_separate_leaves_sum_to_the_whole_batch_gradient() {
        let layer = LinearConfig::new(3, 2).init::<B>(&Default::default());
        let rows = [[1.0, -2.0, 0.5], [0.3, 0.1, -1.0], [2.0, 0.0, 1.5]];
        let whole = grads_of(&layer, &rows, 1.0);
        // The second shard on a copy of the leaves: its own graph, the same parameter ids.
        let copy = Linear::<B>::from_inner(layer.valid());
        let parts = vec![
            grads_of(&layer, &rows[..1], 1.0 / 3.0),
            grads_of(&copy, &rows[1..], 2.0 / 3.0),
        ];
        let sum = sum_gradients(&layer, parts);
        let tolerance = Tolerance::absolute(1e-6);
        let weight = layer.weight.id;
        let (w, s) = (
            whole.get::<NdArray, 2>(weight),
            sum.get::<NdArray, 2>(weight),
        );
        w.unwrap()
            .into_data()
            .assert_approx_eq::<f32>(&s.unwrap().into_data(), tolerance);
        let bias = layer.bias.as_ref().unwrap().id;
        let (w, s) = (whole.get::<NdArray, 1>(bias), sum.get::<NdArray, 1>(bias));
        w.unwrap()
            .into_data()
            .assert_approx_eq::<f32>(&s.unwrap().into_data(), tolerance);
    }
}
