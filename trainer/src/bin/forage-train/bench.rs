//! `forage-train bench`: forward of a batch of 64 and a train step of a batch of 128 per
//! model (`Trainer::minibatch_step`, the step training takes: gather, advantage
//! normalisation, PPO loss, backward, global-norm clipping, Adam), and the split of one PPO
//! iteration; the observation normalisation's conversion of 64 frames per scope, and the
//! training-time augmentations of 64 frames.

use std::time::Instant;

use anyhow::Result;
use burn::module::AutodiffModule;
use burn::tensor::backend::AutodiffBackend;
use forage_sim::render::RenderConfig;
use forage_sim::BatchConfig;
use forage_train::augment::{
    add_cutout, add_gain_jitter, add_impulse_noise, add_pixel_noise, shift_randomly,
};
use forage_train::env::InProcessEnv;
use forage_train::model::{ModelKind, NormScope, ObsNorm, PolicyConfig};
use forage_train::ppo::shards::DEFAULT_MINIBATCH_SHARDS;
use forage_train::ppo::PpoConfig;
use forage_train::train::Trainer;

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
    /// Shard counts to time the train step with (`forage_minibatch_shards`: the minibatch's
    /// gradient in that many parts side by side), comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "1,2")]
    minibatch_shards: Vec<usize>,
    /// Also time one PPO iteration end to end (16 arenas, buffer 1024, batch 128, 1 epoch,
    /// `forage-train`'s default shards).
    #[arg(long)]
    e2e: bool,
    /// One JSON object per line (shared/DESIGN.md §6) and nothing else on stdout.
    #[arg(long)]
    json: bool,
}

/// The median, in milliseconds, of `reps` timed calls of `timed` after one untimed call;
/// before each call `setup` readies the state they share, outside the clock.
fn median_ms_after<S>(
    reps: usize,
    state: &mut S,
    mut setup: impl FnMut(&mut S),
    mut timed: impl FnMut(&mut S),
) -> f64 {
    let mut times: Vec<f64> = (0..=reps)
        .map(|_| {
            setup(state);
            let t = Instant::now();
            timed(state);
            t.elapsed().as_secs_f64() * 1e3
        })
        .skip(1)
        .collect();
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

/// [`median_ms_after`] with nothing to ready.
fn median_ms(reps: usize, mut timed: impl FnMut()) -> f64 {
    median_ms_after(reps, &mut (), |_| {}, |_| timed())
}

pub fn run<B: AutodiffBackend>(args: &BenchArgs) -> Result<()> {
    let device = B::Device::default();
    let [h, w] = [86, 155];
    let norm = ObsNorm::new(false);
    let frames = |n: usize| -> Vec<u8> { (0..n * h * w).map(|i| (i * 31 % 251) as u8).collect() };
    if let Some(bad) = args
        .minibatch_shards
        .iter()
        .find(|&&k| !(1..=128).contains(&k))
    {
        anyhow::bail!("--minibatch-shards {bad}: expected shard counts from 1 to 128 (the batch)");
    }
    if !args.json {
        print!("{:<16} {:>14}", "model", "forward 64 ms");
        for shards in &args.minibatch_shards {
            print!(" {:>24}", format!("train step 128 ms, {shards} sh."));
        }
        println!();
    }
    for &kind in &args.models {
        let model = PolicyConfig::new(kind).init::<B>(&device);
        let inference = model.valid();
        let f64s = frames(64);
        let fwd = median_ms(args.reps, || {
            let x = norm.frames_tensor::<B::InnerBackend>(&f64s, [h, w], &device);
            let (mean, _) = inference.forward(x);
            let _ = mean.into_data();
        });
        // The minibatch step training takes (`Trainer::minibatch_step`: gather from the
        // rollout, advantage normalisation, loss, backward, clipping, Adam), on a rollout of
        // 1,024 blank samples, once per shard count.
        let mut trains = Vec::new();
        for &shards in &args.minibatch_shards {
            let ppo = PpoConfig::new()
                .with_buffer_size(1024)
                .with_minibatch_shards(Some(shards));
            let learning_rate = ppo.learning_rate;
            let mut trainer =
                Trainer::<B>::new(PolicyConfig::new(kind), ppo, 16, [h, w], 0, &device)?;
            let picks: Vec<usize> = (0..128).map(|i| i * 7 % 1024).collect();
            let mut losses_finite = true;
            let train = median_ms(args.reps.clamp(1, 10), || {
                let stats = trainer.minibatch_step(&picks, learning_rate);
                losses_finite &= stats.policy_loss.is_finite();
            });
            anyhow::ensure!(losses_finite, "the bench's loss is not finite");
            trains.push((shards, train));
        }
        if args.json {
            println!(
                "{}",
                serde_json::json!({"bench": "forward", "model": kind.name(), "batch": 64, "ms": fwd, "sps": 64e3 / fwd})
            );
            for (shards, train) in trains {
                println!(
                    "{}",
                    serde_json::json!({"bench": "train-step", "model": kind.name(), "batch": 128, "minibatch_shards": shards, "ms": train, "sps": 128e3 / train})
                );
            }
        } else {
            print!("{:<16} {:>14.1}", kind.name(), fwd);
            for (_, train) in trains {
                print!(" {train:>24.1}");
            }
            println!();
        }
    }
    // The u8 → f32 conversion of 64 frames under each normalisation scope: training does it
    // once a decision and once a sample in every epoch.
    let f64s = frames(64);
    let mut out = vec![0.0f32; f64s.len()];
    for scope in [NormScope::Running, NormScope::Frame, NormScope::Local] {
        let norm = ObsNorm::new(true).with_scope(scope);
        let ms = median_ms(args.reps, || norm.convert(&f64s, [h, w], &mut out));
        if args.json {
            println!(
                "{}",
                serde_json::json!({"bench": "obs-norm", "scope": scope.name(), "batch": 64, "ms": ms, "sps": 64e3 / ms})
            );
        } else {
            println!("obs-norm {:<8} convert 64 frames: {ms:.2} ms", scope.name());
        }
    }
    // The augmentations a rollout's frames may get, once a decision (`pixel_noise` 16,
    // `random_shift` 4, `impulse_noise` 0.15, `gain_jitter` 0.5, `cutout` 30), on a copy so that every repetition starts from the same frames.
    let rng = <rand_pcg::Pcg64Mcg as rand::SeedableRng>::seed_from_u64(0);
    let mut state = (f64s.clone(), Vec::new(), rng);
    for name in [
        "random-shift",
        "pixel-noise",
        "impulse-noise",
        "gain-jitter",
        "cutout",
    ] {
        let ms = median_ms_after(
            args.reps,
            &mut state,
            |(work, _, _)| work.copy_from_slice(&f64s),
            |(work, scratch, rng)| match name {
                "random-shift" => shift_randomly(work, [h, w], 4, scratch, rng),
                "pixel-noise" => add_pixel_noise(work, h * w, 16.0, 1.0, rng),
                "gain-jitter" => add_gain_jitter(work, h * w, 0.5, 1.0, rng),
                "cutout" => add_cutout(work, [h, w], 30, 1.0, rng),
                _ => add_impulse_noise(work, h * w, 0.15, 1.0, rng),
            },
        );
        if args.json {
            println!(
                "{}",
                serde_json::json!({"bench": "augment", "augmentation": name, "batch": 64, "ms": ms, "sps": 64e3 / ms})
            );
        } else {
            println!("augment {name:<13} 64 frames: {ms:.2} ms");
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
            .with_max_steps(1 << 20)
            .with_minibatch_shards(Some(DEFAULT_MINIBATCH_SHARDS));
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
