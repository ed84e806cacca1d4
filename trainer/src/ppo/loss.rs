//! The Gaussian policy's log-probability and entropy, and PPO's clipped objective.

use burn::prelude::*;

/// ln(2π).
const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// Log-probability `[batch]` of `actions` `[batch, dims]` under N(`mean`, exp(`log_std`)²),
/// summed over the action dimensions (actions as sampled, before any clipping).
pub fn gaussian_log_prob<B: Backend>(
    mean: Tensor<B, 2>,
    log_std: Tensor<B, 1>,
    actions: Tensor<B, 2>,
) -> Tensor<B, 1> {
    let log_std = log_std.unsqueeze::<2>(); // [1, dims]
    let z = (actions - mean) / log_std.clone().exp();
    let per_dim = z.powi_scalar(2).mul_scalar(-0.5) - log_std - LN_2PI * 0.5;
    per_dim.sum_dim(1).squeeze_dim::<1>(1)
}

/// Entropy of the Gaussian (the same for every state): Σ log σ + ½(1 + ln 2π), shape `[1]`.
pub fn gaussian_entropy<B: Backend>(log_std: Tensor<B, 1>) -> Tensor<B, 1> {
    let dims = log_std.dims()[0] as f64;
    log_std.sum().add_scalar(dims * 0.5 * (1.0 + LN_2PI))
}

/// The parts of one minibatch's loss.
pub struct PpoLoss<B: Backend> {
    /// What is minimised: policy + value_coef·value − β·entropy, shape `[1]`.
    pub total: Tensor<B, 1>,
    /// The clipped surrogate (negated).
    pub policy: f64,
    /// The (clipped) value loss, ½ mean squared error.
    pub value: f64,
    /// Policy entropy.
    pub entropy: f64,
    /// Approximate KL divergence from the rollout policy, mean((r − 1) − ln r).
    pub approx_kl: f64,
    /// Share of samples whose ratio was clipped.
    pub clip_fraction: f64,
}

/// The inputs of [`ppo_loss`], one value per sample (`[batch]`).
pub struct LossInputs<B: Backend> {
    /// Log-probabilities under the current policy.
    pub new_log_prob: Tensor<B, 1>,
    /// Under the rollout's policy.
    pub old_log_prob: Tensor<B, 1>,
    /// Advantages (already normalised if asked).
    pub advantages: Tensor<B, 1>,
    /// Current value estimates.
    pub new_values: Tensor<B, 1>,
    /// The rollout's value estimates.
    pub old_values: Tensor<B, 1>,
    /// GAE returns.
    pub returns: Tensor<B, 1>,
    /// Policy entropy, `[1]`.
    pub entropy: Tensor<B, 1>,
}

/// PPO's clipped objective with an optionally clipped value loss and an entropy bonus.
pub fn ppo_loss<B: Backend>(
    x: LossInputs<B>,
    epsilon: f64,
    clip_value_loss: bool,
    value_coef: f64,
    beta: f64,
) -> PpoLoss<B> {
    let log_ratio = x.new_log_prob - x.old_log_prob;
    let ratio = log_ratio.clone().exp();
    let unclipped = ratio.clone() * x.advantages.clone();
    let clipped = ratio.clone().clamp(1.0 - epsilon, 1.0 + epsilon) * x.advantages;
    let policy = unclipped.min_pair(clipped).mean().neg();
    let value_error = (x.new_values.clone() - x.returns.clone()).powi_scalar(2);
    let value = if clip_value_loss {
        let moved = x.old_values.clone() + (x.new_values - x.old_values).clamp(-epsilon, epsilon);
        let clipped_error = (moved - x.returns).powi_scalar(2);
        value_error.max_pair(clipped_error).mean().mul_scalar(0.5)
    } else {
        value_error.mean().mul_scalar(0.5)
    };
    let total =
        policy.clone() + value.clone().mul_scalar(value_coef) - x.entropy.clone().mul_scalar(beta);
    let scalar = |t: Tensor<B, 1>| t.into_scalar().elem::<f64>();
    let approx_kl = scalar(((ratio.clone() - 1.0) - log_ratio).mean().detach());
    let clip_fraction = scalar(
        (ratio - 1.0)
            .abs()
            .greater_elem(epsilon)
            .float()
            .mean()
            .detach(),
    );
    PpoLoss {
        policy: scalar(policy.detach()),
        value: scalar(value.detach()),
        entropy: scalar(x.entropy.detach()),
        approx_kl,
        clip_fraction,
        total,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::backend::NdArray;

    type B = NdArray;

    fn t(v: &[f32]) -> Tensor<B, 1> {
        Tensor::from_floats(v, &Default::default())
    }

    #[test]
    fn log_prob_and_entropy_of_the_gaussian_match_the_formula() {
        let device = Default::default();
        let mean = Tensor::<B, 2>::from_floats([[0.0, 1.0]], &device);
        let actions = Tensor::<B, 2>::from_floats([[0.5, 1.0]], &device);
        let log_std = t(&[0.0, (2.0f32).ln()]);
        let lp = gaussian_log_prob(mean, log_std.clone(), actions).into_scalar();
        // N(0,1) at 0.5 and N(1, 2²) at 1.
        let want = (-0.125 - 0.5 * LN_2PI) + (-(2.0f64).ln() - 0.5 * LN_2PI);
        assert!((lp as f64 - want).abs() < 1e-5, "{lp} {want}");
        let h = gaussian_entropy(log_std).into_scalar() as f64;
        assert!((h - ((2.0f64).ln() + 1.0 + LN_2PI)).abs() < 1e-5);
    }

    #[test]
    fn the_surrogate_is_clipped_on_the_side_the_advantage_favours() {
        // Ratios 1.5 (A > 0: clipped at 1.2) and 0.5 (A < 0: clipped at 0.8, the min keeps
        // the clipped −0.8·... no: min(0.5·−1, 0.8·−1) = −0.8).
        let inputs = LossInputs {
            new_log_prob: t(&[(1.5f32).ln(), (0.5f32).ln()]),
            old_log_prob: t(&[0.0, 0.0]),
            advantages: t(&[1.0, -1.0]),
            new_values: t(&[1.0, 1.0]),
            old_values: t(&[1.0, 1.0]),
            returns: t(&[1.0, 1.0]),
            entropy: t(&[0.0]),
        };
        let loss = ppo_loss(inputs, 0.2, true, 0.5, 0.0);
        // mean(min(1.5, 1.2), min(−0.5, −0.8)) = (1.2 − 0.8) / 2 = 0.2, negated.
        assert!((loss.policy + 0.2).abs() < 1e-6, "{}", loss.policy);
        assert_eq!(loss.clip_fraction, 1.0);
        assert_eq!(loss.value, 0.0);
    }

    #[test]
    fn the_value_loss_takes_the_worse_of_clipped_and_unclipped() {
        let inputs = LossInputs {
            new_log_prob: t(&[0.0]),
            old_log_prob: t(&[0.0]),
            advantages: t(&[0.0]),
            new_values: t(&[2.0]),
            old_values: t(&[0.0]),
            returns: t(&[2.0]),
            entropy: t(&[1.0]),
        };
        // Unclipped error 0; clipped: the value may move 0.2 only, error (0.2 − 2)² = 3.24.
        let clipped = ppo_loss(inputs, 0.2, true, 0.5, 0.01);
        assert!((clipped.value - 0.5 * 3.24).abs() < 1e-5);
        let total = clipped.total.into_scalar() as f64;
        assert!((total - (0.5 * 0.5 * 3.24 - 0.01)).abs() < 1e-5);
    }
}
