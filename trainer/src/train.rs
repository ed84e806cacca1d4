//! The PPO loop, top to bottom: collect a rollout, compute advantages, update for a few
//! epochs of shuffled minibatches, log, checkpoint.

use std::time::Instant;

use burn::module::AutodiffModule;
use burn::optim::{GradientsParams, Optimizer};
use burn::prelude::*;
use burn::tensor::backend::AutodiffBackend;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use rand_pcg::Pcg64Mcg;
use rayon::prelude::*;
use serde::Serialize;

use crate::augment::{
    add_cutout, add_gain_jitter, add_impulse_noise, add_pixel_noise, shift_randomly,
};
use crate::checkpoint::{self, CheckpointError, CheckpointMeta};
use crate::env::{EnvError, VecEnv};
use crate::model::{GluStart, NormScope, ObsNorm, Policy, PolicyConfig};
use crate::ppo::clip::clip_global_norm;
use crate::ppo::gae::{gae, Discount, StepRecord};
use crate::ppo::loss::{gaussian_entropy, gaussian_log_prob, ppo_loss, LossInputs};
use crate::ppo::shards::{shard_ranges, sum_gradients};
use crate::ppo::{policy_adam, PolicyAdam, PpoConfig};

/// ln(2π), for the log-probability of sampled actions.
const LN_2PI: f64 = 1.837_877_066_409_345_5;
/// Episodes the mean return and success rate are taken over.
const EPISODE_WINDOW: usize = 100;

/// What one PPO iteration measured (a row of `progress.csv`).
#[derive(Clone, Debug, Default, Serialize)]
pub struct IterationStats {
    /// Decisions so far.
    pub step: u64,
    /// Updates so far.
    pub iteration: u64,
    /// Seconds of training so far.
    pub wall_seconds: f64,
    /// Decisions per second of this iteration, end to end.
    pub steps_per_second: f64,
    /// Mean return of the last 100 episodes.
    pub mean_return: f64,
    /// Success rate of the last 100 episodes.
    pub success_rate: f64,
    /// Episodes finished so far.
    pub episodes: u64,
    /// Mean curriculum distance over the arenas (the step's distance column, in-process and
    /// over IPC alike).
    pub curriculum_distance: f64,
    /// Learning rate used.
    pub learning_rate: f64,
    /// Mean clipped surrogate loss.
    pub policy_loss: f64,
    /// Mean value loss.
    pub value_loss: f64,
    /// Policy entropy.
    pub entropy: f64,
    /// Mean approximate KL to the rollout policy.
    pub approx_kl: f64,
    /// Mean share of clipped ratios.
    pub clip_fraction: f64,
    /// 1 − Var(returns − values) / Var(returns) over the rollout.
    pub explained_variance: f64,
    /// Mean global gradient norm before clipping.
    pub grad_norm: f64,
    /// Seconds stepping the environment.
    pub env_seconds: f64,
    /// Seconds of policy inference while collecting (with the copy of the frames into the
    /// rollout and, with `random_shift`, `pixel_noise` or `impulse_noise`, their augmentation).
    pub infer_seconds: f64,
    /// Seconds of the update.
    pub update_seconds: f64,
}

impl IterationStats {
    /// The learning scalars, tagged for TensorBoard (`forage/...`).
    pub fn scalars(&self) -> [(&'static str, f64); 12] {
        [
            ("forage/steps_per_second", self.steps_per_second),
            ("forage/mean_return", self.mean_return),
            ("forage/success_rate", self.success_rate),
            ("forage/curriculum_distance", self.curriculum_distance),
            ("forage/learning_rate", self.learning_rate),
            ("losses/policy", self.policy_loss),
            ("losses/value", self.value_loss),
            ("losses/entropy", self.entropy),
            ("losses/approx_kl", self.approx_kl),
            ("losses/clip_fraction", self.clip_fraction),
            ("losses/explained_variance", self.explained_variance),
            ("losses/grad_norm", self.grad_norm),
        ]
    }
}

/// The learner: network, optimiser, observation statistics, RNG and the rollout storage.
pub struct Trainer<B: AutodiffBackend> {
    /// The network.
    pub model: Policy<B>,
    optimizer: PolicyAdam<B>,
    /// Observation statistics.
    pub norm: ObsNorm,
    rng: Pcg64Mcg,
    /// The network's settings.
    pub model_config: PolicyConfig,
    /// PPO settings.
    pub ppo: PpoConfig,
    /// Decisions so far.
    pub step: u64,
    /// Updates so far.
    pub iteration: u64,
    wall_seconds: f64,
    device: B::Device,
    arenas: usize,
    frame: [usize; 2],
    // Rollout storage, time-major `[steps, arenas]`, reused every iteration.
    frames: Vec<u8>,
    actions: Vec<[f32; 3]>,
    log_probs: Vec<f32>,
    records: Vec<StepRecord>,
    advantages: Vec<f32>,
    returns: Vec<f32>,
    /// The clipped actions sent to the environment (scratch).
    env_actions: Vec<[f32; 3]>,
    /// One frame's copy for `random_shift` (scratch).
    shift_scratch: Vec<u8>,
    episodes: std::collections::VecDeque<(f32, bool)>,
    episode_count: u64,
}

/// What one minibatch step measured (summed over an update, then averaged).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MinibatchStats {
    /// Clipped surrogate loss.
    pub policy_loss: f64,
    /// Value loss.
    pub value_loss: f64,
    /// Mean entropy of the policy.
    pub entropy: f64,
    /// Approximate KL divergence from the rollout's policy.
    pub approx_kl: f64,
    /// Share of samples whose ratio was clipped.
    pub clip_fraction: f64,
    /// Gradient norm before clipping.
    pub grad_norm: f64,
}

impl MinibatchStats {
    fn add(&mut self, o: &MinibatchStats) {
        self.policy_loss += o.policy_loss;
        self.value_loss += o.value_loss;
        self.entropy += o.entropy;
        self.approx_kl += o.approx_kl;
        self.clip_fraction += o.clip_fraction;
        self.grad_norm += o.grad_norm;
    }

    /// These sums divided by `count` (at least 1).
    fn mean_over(&self, count: usize) -> MinibatchStats {
        let k = count.max(1) as f64;
        MinibatchStats {
            policy_loss: self.policy_loss / k,
            value_loss: self.value_loss / k,
            entropy: self.entropy / k,
            approx_kl: self.approx_kl / k,
            clip_fraction: self.clip_fraction / k,
            grad_norm: self.grad_norm / k,
        }
    }
}

/// Why training stopped.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A setting is out of range.
    #[error("bad setting: {0}")]
    Config(String),
    /// The environment failed.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// A checkpoint could not be written or read.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// The network produced a non-finite action mean.
    #[error("the policy produced a non-finite action mean at step {0}: training diverged")]
    Diverged(u64),
}

/// What a minibatch's gradient reads of a trainer: the rollout and the settings, shared by
/// its shards ([`crate::ppo::shards`]).
struct RolloutView<'a, B: AutodiffBackend> {
    norm: &'a ObsNorm,
    frames: &'a [u8],
    frame: [usize; 2],
    actions: &'a [[f32; 3]],
    log_probs: &'a [f32],
    records: &'a [StepRecord],
    returns: &'a [f32],
    ppo: &'a PpoConfig,
    device: &'a B::Device,
}

impl<B: AutodiffBackend> RolloutView<'_, B> {
    /// The PPO loss's gradient over rollout samples `picks` (with their normalised
    /// `advantages`) through `model`, and the loss's parts. A shard's loss is weighted by
    /// `share`, its part of the minibatch, and so are its statistics (so that the shards'
    /// sum is the minibatch's); `None` for the whole minibatch, unweighted. The gradient
    /// norm is left at 0: it is the summed gradient's.
    fn shard_gradients(
        &self,
        model: &Policy<B>,
        picks: &[usize],
        advantages: &[f32],
        share: Option<f64>,
    ) -> (GradientsParams, MinibatchStats) {
        let batch = picks.len();
        let device = self.device;
        let x = self
            .norm
            .picked_frames_tensor::<B>(self.frames, picks, self.frame, device);
        let pick = |v: &dyn Fn(usize) -> f32| -> Vec<f32> { picks.iter().map(|&i| v(i)).collect() };
        let t1 = |v: Vec<f32>| Tensor::<B, 1>::from_floats(v.as_slice(), device);
        let actions: Vec<f32> = picks.iter().flat_map(|&i| self.actions[i]).collect();
        // [batch, 3]
        let actions = Tensor::<B, 1>::from_floats(actions.as_slice(), device).reshape([batch, 3]);
        let (mean, values) = model.forward(x);
        let log_std = model.log_std.val();
        let loss = ppo_loss(
            LossInputs {
                new_log_prob: gaussian_log_prob(mean, log_std.clone(), actions),
                old_log_prob: t1(pick(&|i| self.log_probs[i])),
                advantages: t1(advantages.to_vec()),
                new_values: values,
                old_values: t1(pick(&|i| self.records[i].value)),
                returns: t1(pick(&|i| self.returns[i])),
                entropy: gaussian_entropy(log_std),
            },
            self.ppo.epsilon,
            self.ppo.clip_value_loss,
            self.ppo.value_coef,
            self.ppo.beta,
        );
        let (total, w) = match share {
            Some(w) => (loss.total.mul_scalar(w), w),
            None => (loss.total, 1.0),
        };
        let grads = GradientsParams::from_grads(total.backward(), model);
        let stats = MinibatchStats {
            policy_loss: loss.policy * w,
            value_loss: loss.value * w,
            entropy: loss.entropy * w,
            approx_kl: loss.approx_kl * w,
            clip_fraction: loss.clip_fraction * w,
            grad_norm: 0.0,
        };
        (grads, stats)
    }
}

impl<B: AutodiffBackend> Trainer<B> {
    /// A fresh learner for `arenas` arenas of `frame` frames, seeded by `seed`.
    pub fn new(
        model_config: PolicyConfig,
        ppo: PpoConfig,
        arenas: usize,
        frame: [usize; 2],
        seed: u64,
        device: &B::Device,
    ) -> Result<Self, TrainError> {
        ppo.validate(arenas).map_err(TrainError::Config)?;
        let model = model_config.clone().with_seed(seed).init::<B>(device);
        let norm = ObsNorm::new(model_config.kind.normalises());
        Ok(Self::assemble(
            model,
            policy_adam(&ppo),
            norm,
            Pcg64Mcg::seed_from_u64(seed),
            model_config,
            ppo,
            arenas,
            frame,
            device,
        ))
    }

    #[allow(clippy::too_many_arguments)]
    fn assemble(
        model: Policy<B>,
        optimizer: PolicyAdam<B>,
        norm: ObsNorm,
        rng: Pcg64Mcg,
        model_config: PolicyConfig,
        ppo: PpoConfig,
        arenas: usize,
        frame: [usize; 2],
        device: &B::Device,
    ) -> Self {
        let n = ppo.buffer_size;
        let pixels = frame[0] * frame[1];
        Trainer {
            model,
            optimizer,
            norm,
            rng,
            model_config,
            step: 0,
            iteration: 0,
            wall_seconds: 0.0,
            device: device.clone(),
            arenas,
            frame,
            frames: vec![0; n * pixels],
            shift_scratch: Vec::with_capacity(pixels),
            actions: vec![[0.0; 3]; n],
            log_probs: vec![0.0; n],
            records: vec![StepRecord::default(); n],
            advantages: vec![0.0; n],
            returns: vec![0.0; n],
            env_actions: Vec::with_capacity(arenas),
            episodes: Default::default(),
            episode_count: 0,
            ppo,
        }
    }

    /// Continues from a checkpoint (weights, optimiser state, statistics, counters, RNG,
    /// and the arenas' state where `env` owns it).
    pub fn resume(
        path: &std::path::Path,
        env: &mut dyn VecEnv,
        device: &B::Device,
    ) -> Result<Self, TrainError> {
        let (trainer, state) =
            Self::from_checkpoint(path, env.num_envs(), env.frame_size(), device)?;
        if let Some(state) = &state {
            env.restore_state(state)?;
        }
        Ok(trainer)
    }

    /// The learner of a checkpoint, and the arena state saved with it (if any).
    pub fn from_checkpoint(
        path: &std::path::Path,
        arenas: usize,
        frame: [usize; 2],
        device: &B::Device,
    ) -> Result<(Self, Option<String>), TrainError> {
        let loaded = checkpoint::load::<B>(path, None, true, device)?;
        let ppo = loaded.meta.ppo.clone();
        ppo.validate(arenas).map_err(TrainError::Config)?;
        let meta = loaded.meta;
        let mut t = Self::assemble(
            loaded.model,
            loaded.optimizer.expect("an optimiser was given"),
            meta.norm,
            meta.rng,
            meta.model,
            ppo,
            arenas,
            frame,
            device,
        );
        t.step = meta.step;
        t.iteration = meta.iteration;
        t.wall_seconds = meta.wall_seconds;
        t.episodes = meta.episodes.into_iter().collect();
        t.episode_count = meta.episode_count;
        Ok((t, meta.env))
    }

    /// Standardises frames by `scope` (a fresh learner's choice; checkpoints keep it).
    /// [`NormScope::Frame`] and [`NormScope::Local`] need a model that normalises.
    pub fn with_norm_scope(mut self, scope: NormScope) -> Result<Self, TrainError> {
        if scope != NormScope::Running && !self.norm.enabled {
            return Err(TrainError::Config(format!(
                "observation normalisation {}: {} does not normalise its frames (expected \
                 simple-norm or simple-glu-norm)",
                scope.name(),
                self.model_config.kind.name()
            )));
        }
        self.norm.scope = scope;
        Ok(self)
    }

    /// Starts this (fresh) learner from the weights of checkpoint `path` where the networks
    /// share parts ([`Policy::adopt`]), and from its normalisation statistics when both
    /// models normalise. Optimiser state, counters and the learning-rate schedule start anew.
    /// Returns the parts taken.
    pub fn init_from(
        &mut self,
        path: &std::path::Path,
        glu_start: GluStart,
    ) -> Result<Vec<&'static str>, TrainError> {
        let loaded = checkpoint::load::<B>(path, None, false, &self.device)?;
        let fresh = self.model.clone();
        let (model, mut taken) = fresh
            .adopt(
                &self.model_config,
                loaded.model,
                &loaded.meta.model,
                glu_start,
            )
            .map_err(|e| TrainError::Config(format!("--init-from {}: {e}", path.display())))?;
        self.model = model;
        // Frame-scoped normalisation keeps no statistics, and running statistics mean
        // nothing to a frame-scoped learner: only like takes from like.
        if self.model_config.kind.normalises()
            && loaded.meta.model.kind.normalises()
            && self.norm.scope == loaded.meta.norm.scope
        {
            self.norm = loaded.meta.norm;
            taken.push("normalisation statistics");
        }
        Ok(taken)
    }

    /// Scales the policy head's weights by `factor` (see [`Policy::scale_policy_head`]).
    pub fn scale_policy_head(&mut self, factor: f64) {
        self.model = self.model.clone().scale_policy_head(factor);
    }

    /// Writes a checkpoint of the learner and of the arenas' state `env` (from
    /// [`VecEnv::save_state`]) to `path`.
    pub fn save(&self, path: &std::path::Path, env: Option<String>) -> Result<(), CheckpointError> {
        let meta = CheckpointMeta {
            model: self.model_config.clone(),
            ppo: self.ppo.clone(),
            step: self.step,
            iteration: self.iteration,
            norm: self.norm.clone(),
            rng: self.rng.clone(),
            wall_seconds: self.wall_seconds,
            episodes: self.episodes.iter().copied().collect(),
            episode_count: self.episode_count,
            env,
        };
        checkpoint::save(path, &meta, &self.model, &self.optimizer)
    }

    /// One minibatch of the update, the same step training and `forage-train bench` time:
    /// the rollout samples `picks` (indices into the last rollout, `batch_size` of them)
    /// gathered into tensors, their advantages normalised (when `normalize_advantages`), the
    /// PPO loss, backward, global-norm clipping and an Adam step at `learning_rate`.
    pub fn minibatch_step(&mut self, picks: &[usize], learning_rate: f64) -> MinibatchStats {
        let batch = picks.len();
        let mut adv: Vec<f32> = picks.iter().map(|&i| self.advantages[i]).collect();
        // Over the whole minibatch, before any split into shards.
        if self.ppo.normalize_advantages {
            let m = adv.iter().sum::<f32>() / batch as f32;
            let s = (adv.iter().map(|a| (a - m).powi(2)).sum::<f32>() / batch as f32).sqrt();
            adv.iter_mut().for_each(|a| *a = (*a - m) / (s + 1e-8));
        }
        let rollout = RolloutView {
            norm: &self.norm,
            frames: &self.frames,
            frame: self.frame,
            actions: &self.actions,
            log_probs: &self.log_probs,
            records: &self.records,
            returns: &self.returns,
            ppo: &self.ppo,
            device: &self.device,
        };
        let ranges = shard_ranges(batch, self.ppo.minibatch_shards.unwrap_or(1));
        let (mut grads, mut stats) = if let [_] = ranges.as_slice() {
            rollout.shard_gradients(&self.model, picks, &adv, None)
        } else {
            // The first shard on the network itself, the others on copies of its leaves
            // (their own autodiff graphs); in parallel, summed in shard order.
            let models: Vec<Policy<B>> = (0..ranges.len())
                .map(|s| match s {
                    0 => self.model.clone(),
                    _ => Policy::from_inner(self.model.valid()),
                })
                .collect();
            let parts: Vec<(GradientsParams, MinibatchStats)> = ranges
                .into_par_iter()
                .zip(models)
                .map(|(range, model)| {
                    let share = range.len() as f64 / batch as f64;
                    rollout.shard_gradients(&model, &picks[range.clone()], &adv[range], Some(share))
                })
                .collect();
            let mut stats = MinibatchStats::default();
            parts.iter().for_each(|(_, part)| stats.add(part));
            let grads = sum_gradients(&self.model, parts.into_iter().map(|(g, _)| g).collect());
            (grads, stats)
        };
        stats.grad_norm = clip_global_norm(&self.model, &mut grads, self.ppo.max_grad_norm);
        self.model = self
            .optimizer
            .step(learning_rate, self.model.clone(), grads);
        stats
    }

    /// One PPO iteration: a rollout of `buffer_size` decisions from `env`, then the update.
    pub fn iterate(&mut self, env: &mut dyn VecEnv) -> Result<IterationStats, TrainError> {
        let started = Instant::now();
        let n = self.arenas;
        let steps = self.ppo.buffer_size / n;
        let pixels = self.frame[0] * self.frame[1];
        let policy = self.model.valid();
        let inner = self.device.clone();
        let log_std: Vec<f32> = policy.log_std.val().into_data().to_vec().unwrap();
        let std: Vec<f32> = log_std.iter().map(|l| l.exp()).collect();
        let log_norm: f64 = log_std.iter().map(|&l| l as f64).sum::<f64>() + 1.5 * LN_2PI;
        let (mut env_s, mut infer_s) = (0.0, 0.0);

        // 1. Collect.
        for t in 0..steps {
            let at = t * n;
            let infer_start = Instant::now();
            // Read in place (shared memory over IPC) once, into the rollout the update trains
            // on; the policy acts on that copy, so it sees what the update will (with
            // an augmentation, the augmented frame).
            let frames = &mut self.frames[at * pixels..(at + n) * pixels];
            frames.copy_from_slice(env.observe().frames);
            if let Some(shift) = self.ppo.random_shift {
                shift_randomly(
                    frames,
                    self.frame,
                    shift as usize,
                    &mut self.shift_scratch,
                    &mut self.rng,
                );
            }
            // An occluder is part of the scene the camera sees: after the shift (which moves
            // the view), before the gain and the noises (which act on the camera's image).
            if let Some(side) = self.ppo.cutout {
                let share = self.ppo.cutout_share.unwrap_or(1.0);
                add_cutout(frames, self.frame, side as usize, share, &mut self.rng);
            }
            // The gain before the noises: exposure acts on the light, sensor noise after it.
            if let Some(max_loss) = self.ppo.gain_jitter {
                let share = self.ppo.gain_jitter_share.unwrap_or(1.0);
                add_gain_jitter(frames, pixels, max_loss, share, &mut self.rng);
            }
            if let Some(sigma) = self.ppo.pixel_noise {
                let share = self.ppo.pixel_noise_share.unwrap_or(1.0);
                add_pixel_noise(frames, pixels, sigma as f32, share, &mut self.rng);
            }
            if let Some(max_share) = self.ppo.impulse_noise {
                let share = self.ppo.impulse_noise_share.unwrap_or(1.0);
                add_impulse_noise(frames, pixels, max_share, share, &mut self.rng);
            }
            let x = self
                .norm
                .frames_tensor::<B::InnerBackend>(frames, self.frame, &inner);
            let (mean, value) = policy.forward(x);
            let mean: Vec<f32> = mean.into_data().to_vec().unwrap();
            let value: Vec<f32> = value.into_data().to_vec().unwrap();
            if mean.iter().any(|m| !m.is_finite()) {
                return Err(TrainError::Diverged(self.step));
            }
            self.env_actions.clear();
            for i in 0..n {
                let mut a = [0.0f32; 3];
                let mut sq = 0.0f64;
                for d in 0..3 {
                    let z: f32 = self.rng.sample(StandardNormal);
                    a[d] = mean[i * 3 + d] + std[d] * z;
                    sq += (z as f64) * (z as f64);
                }
                self.actions[at + i] = a;
                self.log_probs[at + i] = (-0.5 * sq - log_norm) as f32;
                self.records[at + i].value = value[i];
                // Clipped only at the environment's boundary.
                self.env_actions.push(a.map(|v| v.clamp(-1.0, 1.0)));
            }
            infer_s += infer_start.elapsed().as_secs_f64();
            let env_start = Instant::now();
            env.step(&self.env_actions)?;
            env_s += env_start.elapsed().as_secs_f64();
            let obs = env.observe().columns;
            for i in 0..n {
                let r = &mut self.records[at + i];
                r.reward = obs.rewards[i] * self.ppo.reward_scale as f32;
                r.truncated = obs.truncated[i] != 0;
                r.done = obs.terminated[i] != 0 || r.truncated;
                if r.done {
                    self.episodes
                        .push_back((obs.episode_return[i], obs.success[i] != 0));
                    if self.episodes.len() > EPISODE_WINDOW {
                        self.episodes.pop_front();
                    }
                    self.episode_count += 1;
                }
            }
        }
        self.step += (steps * n) as u64;

        // 2. Advantages, bootstrapped from the values of the observations after the rollout
        // (as rendered: noise would only add variance to the value estimate).
        let infer_start = Instant::now();
        let x =
            self.norm
                .frames_tensor::<B::InnerBackend>(env.observe().frames, self.frame, &inner);
        let last_values: Vec<f32> = policy.forward(x).1.into_data().to_vec().unwrap();
        infer_s += infer_start.elapsed().as_secs_f64();
        gae(
            &self.records,
            &last_values,
            n,
            Discount {
                gamma: self.ppo.gamma as f32,
                lambda: self.ppo.lambd as f32,
                time_horizon: self.ppo.time_horizon,
            },
            &mut self.advantages,
            &mut self.returns,
        );
        let explained_variance = explained_variance(&self.records, &self.returns);

        // 3. Update.
        let update_start = Instant::now();
        let lr = self.ppo.learning_rate_at(self.step);
        let mut sums = MinibatchStats::default();
        let mut minibatches = 0usize;
        let total = steps * n;
        let mut order: Vec<usize> = (0..total).collect();
        let batch = self.ppo.batch_size;
        for _ in 0..self.ppo.num_epoch {
            order.shuffle(&mut self.rng);
            for chunk in order.chunks_exact(batch) {
                sums.add(&self.minibatch_step(chunk, lr));
                minibatches += 1;
            }
        }
        // The statistics move after the update, so the update saw the rollout's own.
        self.norm.update(&self.frames);
        self.iteration += 1;
        let update_s = update_start.elapsed().as_secs_f64();
        let seconds = started.elapsed().as_secs_f64();
        self.wall_seconds += seconds;
        let m = sums.mean_over(minibatches);
        let (ret, succ) = if self.episodes.is_empty() {
            (f64::NAN, f64::NAN)
        } else {
            let k = self.episodes.len() as f64;
            (
                self.episodes.iter().map(|e| e.0 as f64).sum::<f64>() / k,
                self.episodes.iter().filter(|e| e.1).count() as f64 / k,
            )
        };
        Ok(IterationStats {
            step: self.step,
            iteration: self.iteration,
            wall_seconds: self.wall_seconds,
            steps_per_second: total as f64 / seconds,
            mean_return: ret,
            success_rate: succ,
            episodes: self.episode_count,
            curriculum_distance: f64::from(env.curriculum_distance()),
            learning_rate: lr,
            policy_loss: m.policy_loss,
            value_loss: m.value_loss,
            entropy: m.entropy,
            approx_kl: m.approx_kl,
            clip_fraction: m.clip_fraction,
            explained_variance,
            grad_norm: m.grad_norm,
            env_seconds: env_s,
            infer_seconds: infer_s,
            update_seconds: update_s,
        })
    }
}

/// 1 − Var(R − V) / Var(R) (NaN when the returns do not vary).
fn explained_variance(records: &[StepRecord], returns: &[f32]) -> f64 {
    let n = returns.len() as f64;
    let mean = |f: &dyn Fn(usize) -> f64| (0..returns.len()).map(f).sum::<f64>() / n;
    let mr = mean(&|i| returns[i] as f64);
    let var_r = mean(&|i| (returns[i] as f64 - mr).powi(2));
    let md = mean(&|i| (returns[i] - records[i].value) as f64);
    let var_d = mean(&|i| ((returns[i] - records[i].value) as f64 - md).powi(2));
    if var_r == 0.0 {
        f64::NAN
    } else {
        1.0 - var_d / var_r
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::InProcessEnv;
    use crate::model::ModelKind;
    use burn::backend::{Autodiff, NdArray};
    use forage_sim::render::{RenderConfig, RendererChoice};
    use forage_sim::BatchConfig;

    #[test]
    fn frame_scoped_normalisation_needs_a_normalising_model_and_passes_only_to_its_like() {
        let fresh = |kind, scope| {
            Trainer::<Autodiff<NdArray>>::new(
                PolicyConfig::new(kind),
                PpoConfig::new().with_buffer_size(8).with_batch_size(8),
                1,
                [86, 155],
                0,
                &Default::default(),
            )
            .unwrap()
            .with_norm_scope(scope)
        };
        let err = fresh(ModelKind::SimpleGlu, NormScope::Frame)
            .err()
            .unwrap()
            .to_string();
        assert!(
            err.contains("frame") && err.contains("simple-glu does not"),
            "{err}"
        );
        assert!(fresh(ModelKind::SimpleGlu, NormScope::Running).is_ok());

        let dir = std::env::temp_dir().join(format!("forage-scope-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("running.ckpt");
        let mut running = fresh(ModelKind::SimpleNorm, NormScope::Running).unwrap();
        running.norm.update(&[10, 200, 30, 90]);
        running.save(&path, None).unwrap();
        let mut framed = fresh(ModelKind::SimpleGluNorm, NormScope::Frame).unwrap();
        let taken = framed.init_from(&path, GluStart::Fresh).unwrap();
        assert!(!taken.contains(&"normalisation statistics"), "{taken:?}");
        assert_eq!(framed.norm.scope, NormScope::Frame);
        let mut like = fresh(ModelKind::SimpleGluNorm, NormScope::Running).unwrap();
        assert!(like
            .init_from(&path, GluStart::Fresh)
            .unwrap()
            .contains(&"normalisation statistics"));
        assert_eq!(like.norm, running.norm);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_first_minibatch_sees_the_rollouts_own_policy() {
        // One minibatch of the whole rollout, one epoch: the update's log-probabilities are
        // those the rollout recorded (its hand formula against `loss.rs`), so every ratio is
        // 1: no clipping, approx-KL 0.
        let device = Default::default();
        let mut env = cpu_env(4);
        let ppo = PpoConfig::new()
            .with_buffer_size(32)
            .with_batch_size(32)
            .with_num_epoch(1);
        let frame = env.frame_size();
        let mut trainer = Trainer::<Autodiff<NdArray>>::new(
            PolicyConfig::new(ModelKind::Simple),
            ppo,
            4,
            frame,
            3,
            &device,
        )
        .unwrap();
        let stats = trainer.iterate(&mut env).unwrap();
        assert!(
            stats.approx_kl.abs() < 1e-5,
            "approx-KL {}",
            stats.approx_kl
        );
        assert_eq!(stats.clip_fraction, 0.0);
    }

    #[test]
    fn a_minibatch_in_two_shards_takes_the_whole_minibatchs_step() {
        // One minibatch of the whole rollout: the same rollout (same seeds, same policy) is
        // updated with the minibatch whole and in two shards; the losses, the gradient's norm
        // and the parameters after Adam agree (to the order of floating-point sums), and two
        // runs in shards agree bit for bit.
        let run = |shards: usize| {
            let mut env = cpu_env(4);
            let ppo = PpoConfig::new()
                .with_buffer_size(32)
                .with_batch_size(32)
                .with_num_epoch(1)
                .with_minibatch_shards(Some(shards));
            let frame = env.frame_size();
            let mut trainer = Trainer::<Autodiff<NdArray>>::new(
                PolicyConfig::new(ModelKind::SimpleNorm),
                ppo,
                4,
                frame,
                3,
                &Default::default(),
            )
            .unwrap()
            .with_norm_scope(NormScope::Local)
            .unwrap();
            let stats = trainer.iterate(&mut env).unwrap();
            let weights: Vec<f32> = trainer.model.log_std.val().into_data().to_vec().unwrap();
            (stats, weights, trainer.model)
        };
        let (whole, whole_log_std, whole_model) = run(1);
        let (sharded, sharded_log_std, sharded_model) = run(2);
        for (name, a, b) in [
            ("policy loss", whole.policy_loss, sharded.policy_loss),
            ("value loss", whole.value_loss, sharded.value_loss),
            ("entropy", whole.entropy, sharded.entropy),
            ("approx-KL", whole.approx_kl, sharded.approx_kl),
            ("gradient norm", whole.grad_norm, sharded.grad_norm),
        ] {
            assert!(
                (a - b).abs() <= 1e-4 * a.abs().max(1e-3),
                "{name}: whole {a}, in shards {b}"
            );
        }
        for (a, b) in whole_log_std.iter().zip(&sharded_log_std) {
            assert!((a - b).abs() < 1e-6, "log-std {a} against {b}");
        }
        let features = |model: &Policy<Autodiff<NdArray>>| -> Vec<f32> {
            let x = Tensor::<NdArray, 4>::ones([1, 1, 86, 155], &Default::default());
            model.valid().forward(x).1.into_data().to_vec().unwrap()
        };
        let (a, b) = (features(&whole_model)[0], features(&sharded_model)[0]);
        assert!(
            (a - b).abs() <= 1e-4 * a.abs().max(1e-3),
            "value {a} against {b}"
        );
        let (again, again_log_std, again_model) = run(2);
        assert_eq!(again.grad_norm.to_bits(), sharded.grad_norm.to_bits());
        assert_eq!(again_log_std, sharded_log_std);
        assert_eq!(features(&again_model), features(&sharded_model));
    }

    /// `arenas` arenas of the default task on the CPU renderer.
    fn cpu_env(arenas: usize) -> InProcessEnv {
        InProcessEnv::new(
            BatchConfig {
                num_arenas: arenas,
                ..BatchConfig::default()
            },
            RenderConfig {
                renderer: RendererChoice::Cpu,
                ..RenderConfig::default()
            },
        )
        .unwrap()
    }

    /// The frames two arenas render first, and the first rollout's copy of them after a
    /// trainer with `ppo`'s augmentations took them in; checks that the policy acted on that
    /// copy.
    fn first_rollout_frames(ppo: PpoConfig) -> (Vec<u8>, Vec<u8>) {
        let mut env = cpu_env(2);
        let rendered = env.observe().frames.to_vec();
        let ppo = ppo.with_buffer_size(8).with_batch_size(8).with_num_epoch(1);
        let frame = env.frame_size();
        let device = Default::default();
        // Local standardisation keeps no statistics, so the rollout's input is recomputable
        // after the update.
        let mut trainer = Trainer::<Autodiff<NdArray>>::new(
            PolicyConfig::new(ModelKind::SimpleNorm),
            ppo,
            2,
            frame,
            5,
            &device,
        )
        .unwrap()
        .with_norm_scope(NormScope::Local)
        .unwrap();
        let acting = trainer.model.valid();
        trainer.iterate(&mut env).unwrap();
        let stored = trainer.frames[..rendered.len()].to_vec();
        // The policy acted on the stored copy: its values on it are the recorded ones.
        let x = trainer
            .norm
            .frames_tensor::<NdArray>(&stored, frame, &device);
        let values: Vec<f32> = acting.forward(x).1.into_data().to_vec().unwrap();
        for (i, v) in values.iter().enumerate() {
            let recorded = trainer.records[i].value;
            assert!(
                (v - recorded).abs() < 1e-6,
                "arena {i}: {v} against {recorded}"
            );
        }
        (rendered, stored)
    }

    #[test]
    fn pixel_noise_reaches_the_rollout_and_only_when_asked() {
        let (rendered, trained) = first_rollout_frames(PpoConfig::new());
        assert_eq!(rendered, trained, "frames changed without augmentation");
        let (rendered, trained) =
            first_rollout_frames(PpoConfig::new().with_pixel_noise(Some(16.0)));
        let changed = rendered
            .iter()
            .zip(&trained)
            .filter(|(a, b)| a != b)
            .count();
        assert!(
            changed > rendered.len() / 4,
            "{changed} of {} pixels noisy",
            rendered.len()
        );
        // The share reaches it too: at a share near 0 no frame draws the noise.
        let (rendered, trained) = first_rollout_frames(
            PpoConfig::new()
                .with_pixel_noise(Some(16.0))
                .with_pixel_noise_share(Some(1e-9)),
        );
        assert_eq!(rendered, trained, "frames noisy at a share of 1e-9");
    }

    #[test]
    fn impulse_noise_reaches_the_rollout_and_only_when_asked() {
        let (rendered, trained) =
            first_rollout_frames(PpoConfig::new().with_impulse_noise(Some(0.2)));
        let (mut black_or_white, mut other) = (0, 0);
        for (&a, &b) in rendered.iter().zip(&trained) {
            if a != b {
                match b {
                    0 | 255 => black_or_white += 1,
                    _ => other += 1,
                }
            }
        }
        assert_eq!(
            other, 0,
            "pixels changed to a grey that is not black or white"
        );
        assert!(
            black_or_white > rendered.len() / 50,
            "{black_or_white} of {} pixels impulsive",
            rendered.len()
        );
        let (rendered, trained) = first_rollout_frames(
            PpoConfig::new()
                .with_impulse_noise(Some(0.2))
                .with_impulse_noise_share(Some(1e-9)),
        );
        assert_eq!(rendered, trained, "frames impulsive at a share of 1e-9");
    }

    #[test]
    fn gain_jitter_reaches_the_rollout_and_only_when_asked() {
        let (rendered, trained) =
            first_rollout_frames(PpoConfig::new().with_gain_jitter(Some(0.8)));
        // One affine map per frame keeps the order of its pixels; both arenas' frames change.
        let pixels = rendered.len() / 2;
        let mut changed_frames = 0;
        for (a, b) in rendered
            .chunks_exact(pixels)
            .zip(trained.chunks_exact(pixels))
        {
            changed_frames += usize::from(a != b);
            for (i, j) in [(0, pixels / 2), (pixels / 3, pixels - 1)] {
                if a[i] < a[j] {
                    assert!(b[i] <= b[j], "a gain jitter reordered two pixels");
                }
            }
        }
        assert_eq!(changed_frames, 2, "{changed_frames} of 2 frames jittered");
        let (rendered, trained) = first_rollout_frames(
            PpoConfig::new()
                .with_gain_jitter(Some(0.8))
                .with_gain_jitter_share(Some(1e-9)),
        );
        assert_eq!(rendered, trained, "frames jittered at a share of 1e-9");
    }

    #[test]
    fn a_cutout_reaches_the_rollout_and_only_when_asked() {
        let (rendered, trained) = first_rollout_frames(PpoConfig::new().with_cutout(Some(30)));
        let pixels = rendered.len() / 2;
        for (a, b) in rendered
            .chunks_exact(pixels)
            .zip(trained.chunks_exact(pixels))
        {
            // One rectangle of at least 10 × 10 pixels of one grey: at least 100 pixels
            // change, all to the same value, and most of the frame stays as rendered.
            let changed: Vec<u8> = a
                .iter()
                .zip(b)
                .filter(|(x, y)| x != y)
                .map(|(_, &y)| y)
                .collect();
            assert!(changed.len() >= 50, "{} pixels cut out", changed.len());
            assert!(changed.len() <= 900, "{} pixels cut out", changed.len());
            assert!(
                changed.iter().all(|&g| g == changed[0]),
                "more than one grey"
            );
        }
        let (rendered, trained) = first_rollout_frames(
            PpoConfig::new()
                .with_cutout(Some(30))
                .with_cutout_share(Some(1e-9)),
        );
        assert_eq!(rendered, trained, "frames cut out at a share of 1e-9");
    }

    #[test]
    fn a_random_shift_reaches_the_rollout_as_one_whole_frame_shift_per_arena() {
        let (rendered, trained) = first_rollout_frames(PpoConfig::new().with_random_shift(Some(3)));
        let frame_size = cpu_env(1).frame_size();
        let pixels = frame_size[0] * frame_size[1];
        let mut moved = 0;
        for (arena, (before, after)) in rendered
            .chunks_exact(pixels)
            .zip(trained.chunks_exact(pixels))
            .enumerate()
        {
            let offsets: Vec<[isize; 2]> = (-3..=3)
                .flat_map(|dx| (-3..=3).map(move |dy| [dx, dy]))
                .filter(|&offset| {
                    let mut expected = vec![0; pixels];
                    crate::augment::shift_frame(before, &mut expected, frame_size, offset);
                    expected == after
                })
                .collect();
            assert!(
                !offsets.is_empty(),
                "arena {arena}: not a shift of its frame"
            );
            moved += usize::from(!offsets.contains(&[0, 0]));
        }
        assert!(moved > 0, "no arena's frame moved");
    }
}
