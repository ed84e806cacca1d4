//! The optimiser: Adam over the policy's parameters, through burn's module adaptor (what
//! training steps and checkpoints save and load).

use burn::optim::adaptor::OptimizerAdaptor;
use burn::optim::{Adam, AdamConfig};
use burn::tensor::backend::AutodiffBackend;

use crate::model::Policy;
use crate::ppo::PpoConfig;

/// Adam over a [`Policy`]'s parameters.
pub type PolicyAdam<B> = OptimizerAdaptor<Adam, Policy<B>, B>;

/// A fresh [`PolicyAdam`] with `ppo`'s ε (β₁ 0.9, β₂ 0.999: burn's and ML-Agents' defaults).
pub fn policy_adam<B: AutodiffBackend>(ppo: &PpoConfig) -> PolicyAdam<B> {
    AdamConfig::new()
        .with_epsilon(ppo.adam_epsilon as f32)
        .init::<B, Policy<B>>()
}
