//! Gradient clipping by the norm of all gradients together, as CleanRL and PyTorch's
//! `clip_grad_norm_` do (burn's own clipping bounds each tensor on its own).

use burn::module::{AutodiffModule, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::prelude::*;
use burn::tensor::backend::AutodiffBackend;

struct SquaredNorm<'a> {
    grads: &'a GradientsParams,
    sum: f64,
}

impl<B: AutodiffBackend> ModuleVisitor<B> for SquaredNorm<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<B, D>>) {
        if let Some(g) = self.grads.get::<B::InnerBackend, D>(param.id) {
            self.sum += g.powi_scalar(2).sum().into_scalar().elem::<f64>();
        }
    }
}

struct Scale<'a> {
    grads: &'a mut GradientsParams,
    factor: f64,
}

impl<B: AutodiffBackend> ModuleVisitor<B> for Scale<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<B, D>>) {
        if let Some(g) = self.grads.remove::<B::InnerBackend, D>(param.id) {
            self.grads.register(param.id, g.mul_scalar(self.factor));
        }
    }
}

/// The global norm of `module`'s gradients in `grads`.
pub fn global_norm<B: AutodiffBackend, M: AutodiffModule<B>>(
    module: &M,
    grads: &GradientsParams,
) -> f64 {
    let mut v = SquaredNorm { grads, sum: 0.0 };
    module.visit(&mut v);
    v.sum.sqrt()
}

/// Scales every gradient by one factor so that their global norm is at most `max_norm`
/// (0: no clipping). Returns the norm before clipping.
pub fn clip_global_norm<B: AutodiffBackend, M: AutodiffModule<B>>(
    module: &M,
    grads: &mut GradientsParams,
    max_norm: f64,
) -> f64 {
    let norm = global_norm(module, grads);
    if max_norm > 0.0 && norm > max_norm {
        let mut v = Scale {
            grads,
            factor: max_norm / (norm + 1e-6),
        };
        module.visit(&mut v);
    }
    norm
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::backend::{Autodiff, NdArray};
    use burn::nn::LinearConfig;

    type B = Autodiff<NdArray>;

    #[test]
    fn all_gradients_shrink_by_one_factor_to_the_bound() {
        let device = Default::default();
        let layer = LinearConfig::new(4, 3).init::<B>(&device);
        let x = Tensor::<B, 2>::ones([2, 4], &device).mul_scalar(10.0);
        let loss = layer.forward(x).powi_scalar(2).sum();
        let mut grads = GradientsParams::from_grads(loss.backward(), &layer);
        let weight_before = grads
            .get::<NdArray, 2>(layer.weight.id)
            .unwrap()
            .into_data()
            .to_vec::<f32>()
            .unwrap();
        let before = clip_global_norm(&layer, &mut grads, 0.5);
        assert!(before > 0.5);
        let after = global_norm(&layer, &grads);
        assert!((after - 0.5).abs() < 1e-4, "{after}");
        // Direction kept: the weight gradient is the old one times one factor.
        let weight_after = grads
            .get::<NdArray, 2>(layer.weight.id)
            .unwrap()
            .into_data()
            .to_vec::<f32>()
            .unwrap();
        let factor = 0.5 / before;
        for (a, b) in weight_after.iter().zip(&weight_before) {
            assert!((*a as f64 - *b as f64 * factor).abs() < 1e-4);
        }
        // Under the bound nothing changes.
        let again = clip_global_norm(&layer, &mut grads, 10.0);
        assert!((again - 0.5).abs() < 1e-4);
        assert!((global_norm(&layer, &grads) - 0.5).abs() < 1e-4);
    }
}
