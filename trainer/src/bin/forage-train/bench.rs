//! `forage-train bench`: forward of a batch of 64 and a train step (forward, PPO loss,
//! backward, global-norm clipping, Adam) of a batch of 128 per model, and the split of one
//! PPO iteration.

use std::time::Instant;

use anyhow::Result;
use burn::module::AutodiffModule;
use burn::optim::{AdamConfig, GradientsParams, Optimizer};
use burn::tensor::backend::AutodiffBackend;
use burn::tensor::Tensor;
use forage_sim::render::RenderConfig;
use forage_sim::BatchConfig;
use forage_train::env::InProcessEnv;
use forage_train::model::{ModelKind, ObsNorm, PolicyConfig};
use forage_train::ppo::clip::clip_global_norm;
use forage_train::ppo::loss::{gaussian_entropy, gaussian_log_prob, ppo_loss, LossInputs};
use forage_train::ppo::PpoConfig;
use forage_train::train::{frames_tensor, Trainer};

#[derive(clap::Args)]
pub struct BenchArgs {
    /// Models, comma-separated.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "simple,simple-glu-norm,nature"
    )]
    models: Vec<ModelKind>,
    /// Timed repetitions of each measurement (after one untimed).
    #[arg(long, default_value_t = 5)]
    reps: usize,
    /// Also time one PPO iteration end to end (16 arenas, buffer 1024, batch 128, 1 epoch).
    #[arg(long)]
    e2e: bool,
    /// One JSON object per line (shared/DESIGN.md §6) and nothing else on stdout.
    #[arg(long)]
    json: bool,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

pub fn run<B: AutodiffBackend>(args: &BenchArgs) -> Result<()> {
    let device = B::Device::default();
    let [h, w] = [86, 155];
    let norm = ObsNorm::new(false);
    let frames = |n: usize| -> Vec<u8> { (0..n * h * w).map(|i| (i * 31 % 251) as u8).collect() };
    if !args.json {
        println!(
            "{:<16} {:>14} {:>16}",
            "model", "forward 64 ms", "train step 128 ms"
        );
    }
    for &kind in &args.models {
        let model = PolicyConfig::new(kind).init::<B>(&device);
        let inference = model.valid();
        let f64s = frames(64);
        let mut forward = Vec::new();
        for rep in 0..=args.reps {
            let t = Instant::now();
            let x = frames_tensor::<B::InnerBackend>(&norm, &f64s, [h, w], &device);
            let (mean, _) = inference.forward(x);
            let _ = mean.into_data();
            if rep > 0 {
                forward.push(t.elapsed().as_secs_f64() * 1e3);
            }
        }
        let f128 = frames(128);
        let ppo = PpoConfig::new();
        let actions = Tensor::<B, 2>::zeros([128, 3], &device);
        let mut optim = AdamConfig::new().with_epsilon(1e-5).init::<B, _>();
        let mut model = model;
        let mut step = Vec::new();
        for rep in 0..=args.reps.clamp(1, 3) {
            let t = Instant::now();
            let x = frames_tensor::<B>(&norm, &f128, [h, w], &device);
            // The PPO minibatch step as `Trainer::iterate` takes it, on made-up targets.
            let (mean, values) = model.forward(x);
            let log_std = model.log_std.val();
            let column = |v: f32| Tensor::<B, 1>::full([128], v, &device);
            let loss = ppo_loss(
                LossInputs {
                    new_log_prob: gaussian_log_prob(mean, log_std.clone(), actions.clone()),
                    old_log_prob: column(-3.0),
                    advantages: column(0.5),
                    new_values: values,
                    old_values: column(0.1),
                    returns: column(1.0),
                    entropy: gaussian_entropy(log_std),
                },
                ppo.epsilon,
                ppo.clip_value_loss,
                ppo.value_coef,
                ppo.beta,
            );
            let mut grads = GradientsParams::from_grads(loss.total.backward(), &model);
            clip_global_norm(&model, &mut grads, ppo.max_grad_norm);
            model = optim.step(ppo.learning_rate, model, grads);
            let _ = model.log_std.val().into_data();
            if rep > 0 {
                step.push(t.elapsed().as_secs_f64() * 1e3);
            }
        }
        let (fwd, train) = (median(forward), median(step));
        if args.json {
            println!(
                "{}",
                serde_json::json!({"bench": "forward", "model": kind.name(), "batch": 64, "ms": fwd, "sps": 64e3 / fwd})
            );
            println!(
                "{}",
                serde_json::json!({"bench": "train-step", "model": kind.name(), "batch": 128, "ms": train, "sps": 128e3 / train})
            );
        } else {
            println!("{:<16} {:>14.1} {:>16.1}", kind.name(), fwd, train);
        }
    }
    if args.e2e {
        let kind = ModelKind::SimpleGluNorm;
        let mut env = InProcessEnv::new(
            BatchConfig {
                num_arenas: 16,
                ..BatchConfig::default()
            },
            RenderConfig::default(),
        )?;
        let ppo = PpoConfig::new()
            .with_buffer_size(1024)
            .with_num_epoch(1)
            .with_max_steps(1 << 20);
        let mut trainer = Trainer::<B>::new(PolicyConfig::new(kind), ppo, 16, [h, w], 0, &device)?;
        let s = trainer.iterate(&mut env)?;
        let collect = s.env_seconds + s.infer_seconds;
        if args.json {
            println!(
                "{}",
                serde_json::json!({"bench": "e2e", "model": kind.name(), "envs": 16, "buffer": 1024,
                "sps": s.steps_per_second, "ms": s.wall_seconds * 1e3, "env_s": s.env_seconds,
                "infer_s": s.infer_seconds, "update_s": s.update_seconds})
            );
        } else {
            println!(
                "e2e ({}, 16 arenas, buffer 1024, 1 epoch): {:.1} s = env {:.1} + infer {:.1} + update {:.1}; {:.0} decisions/s (collect alone {:.0}/s)",
                kind.name(), s.wall_seconds, s.env_seconds, s.infer_seconds, s.update_seconds,
                s.steps_per_second, 1024.0 / collect
            );
        }
    }
    Ok(())
}
