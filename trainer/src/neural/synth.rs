//! Synthetic sessions in the competition's format: the real recordings are not available
//! offline, and a session whose spikes are a known function of one layer makes the scorer
//! testable.
//!
//! Frames: one forage arena on a seeded random walk (smooth turns, mostly forward), one frame
//! per 100 ms bin. Spikes: neuron n fires Poisson(r₀ · exp(g·zₙ(t) − g²/2)) where
//! zₙ(t) = wₙ · x̂(t), x̂ the chosen layer's features standardised over the session and wₙ
//! Gaussian with variance 1/features (so zₙ has unit variance and the mean rate is r₀). A few
//! stretches of bins are marked as blackouts.

use std::path::PathBuf;

use burn::prelude::*;
use forage_sim::render::RenderConfig;
use forage_sim::BatchConfig;
use ndarray::{Array1, Array2, Array4};
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal, Poisson};
use rand_pcg::Pcg64Mcg;

use super::{Session, BATCH};
use crate::env::{EnvError, InProcessEnv, VecEnv};
use crate::model::{ObsNorm, Policy};

/// What to synthesise.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthConfig {
    /// Where the `.npz` goes.
    pub out: PathBuf,
    /// Neurons. Default 200.
    pub neurons: usize,
    /// 100 ms bins. Default 2,000.
    pub bins: usize,
    /// Seed of the walk, the weights, the spikes and the blackouts. Default 0.
    pub seed: u64,
    /// The layer whose features drive the spikes (a name `forage-train neural` lists).
    /// Default `dense.1`.
    pub layer: String,
    /// Mean spikes per bin r₀. Default 2.
    pub rate: f64,
    /// Gain g of the exponential nonlinearity. Default 0.5.
    pub gain: f64,
    /// Blackout stretches, each bins / 50 long. Default 3.
    pub blackouts: usize,
}

impl Default for SynthConfig {
    fn default() -> Self {
        SynthConfig {
            out: PathBuf::from("synthetic.npz"),
            neurons: 200,
            bins: 2000,
            seed: 0,
            layer: "dense.1".into(),
            rate: 2.0,
            gain: 0.5,
            blackouts: 3,
        }
    }
}

/// Why a synthetic session could not be made.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// A setting out of range.
    #[error("bad synthetic-session setting: {0}")]
    Config(String),
    /// The model has no such layer.
    #[error("the model has no layer {layer:?}: expected one of {known:?}")]
    Layer {
        /// The name given.
        layer: String,
        /// The model's layers.
        known: Vec<String>,
    },
    /// The arena or the renderer failed.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// The file could not be written.
    #[error(transparent)]
    Session(#[from] super::SessionError),
}

/// Renders the walk, computes the spikes from `policy`'s layer and writes the session.
pub fn synthesize<B: Backend>(
    policy: &Policy<B>,
    norm: &ObsNorm,
    config: &SynthConfig,
    render: RenderConfig,
    device: &B::Device,
) -> Result<Session, SynthError> {
    if config.bins < 100 || config.neurons == 0 {
        return Err(SynthError::Config(format!(
            "{} bins, {} neurons: expected at least 100 bins and 1 neuron",
            config.bins, config.neurons
        )));
    }
    if !(config.rate > 0.0 && config.rate.is_finite() && config.gain.is_finite()) {
        return Err(SynthError::Config(format!(
            "rate {}, gain {}: expected a positive rate and a finite gain",
            config.rate, config.gain
        )));
    }
    let mut rng = Pcg64Mcg::seed_from_u64(config.seed);
    // The walk: one arena, a new action every bin, turning smoothly.
    let mut env = InProcessEnv::new(
        BatchConfig {
            num_arenas: 1,
            seed: config.seed,
            ..BatchConfig::default()
        },
        render,
    )?;
    let [h, w] = env.frame_size();
    let mut pixels = Vec::with_capacity(config.bins * h * w);
    let mut turn = 0.0f32;
    for _ in 0..config.bins {
        pixels.extend_from_slice(env.observe().frames);
        turn = (0.9 * turn + 0.3 * rng.random_range(-1.0..=1.0f32)).clamp(-1.0, 1.0);
        let action = [
            rng.random_range(-0.3..=0.3),
            rng.random_range(0.2..=1.0),
            turn,
        ];
        env.step(&[action])?;
    }

    // The chosen layer's features, batch by batch.
    let mut features: Vec<f32> = Vec::new();
    let mut width = 0;
    let mut known = Vec::new();
    for chunk in pixels.chunks(BATCH * h * w) {
        let x = norm.frames_tensor::<B>(chunk, [h, w], device);
        let mut tap = |name: &str, t: Tensor<B, 2>| {
            if known.len() < 64 && !known.iter().any(|k: &String| k == name) {
                known.push(name.to_string());
            }
            if name == config.layer {
                width = t.dims()[1];
                features.extend(t.into_data().convert::<f32>().to_vec::<f32>().expect("f32"));
            }
        };
        let _ = policy.features(x, &mut Some(&mut tap));
    }
    if width == 0 {
        return Err(SynthError::Layer {
            layer: config.layer.clone(),
            known,
        });
    }
    let t = config.bins;
    // Standardise each feature over the session (constant features stay 0).
    let mut x = Array2::from_shape_vec((t, width), features).expect("bins × width");
    for mut column in x.columns_mut() {
        let mean = column.iter().map(|&v| f64::from(v)).sum::<f64>() / t as f64;
        let var = column
            .iter()
            .map(|&v| (f64::from(v) - mean).powi(2))
            .sum::<f64>()
            / t as f64;
        let sd = var.sqrt();
        column.mapv_inplace(|v| {
            if sd > 1e-12 {
                ((f64::from(v) - mean) / sd) as f32
            } else {
                0.0
            }
        });
    }
    let normal = Normal::new(0.0, 1.0 / (width as f64).sqrt()).expect("finite");
    let weights =
        Array2::from_shape_fn((width, config.neurons), |_| normal.sample(&mut rng) as f32);
    let drive = x.dot(&weights); // [T, N]
    let g = config.gain;
    let mut spikes = Array2::<f32>::zeros((config.neurons, t));
    for ((bin, n), &z) in drive.indexed_iter() {
        let lambda = config.rate * (g * f64::from(z) - g * g / 2.0).exp();
        spikes[(n, bin)] = Poisson::new(lambda.max(1e-9))
            .expect("positive rate")
            .sample(&mut rng) as f32;
    }
    let mut blackouts = Array1::<u8>::zeros(t);
    let stretch = (t / 50).max(1);
    for _ in 0..config.blackouts {
        let start = rng.random_range(0..t - stretch);
        blackouts
            .slice_mut(ndarray::s![start..start + stretch])
            .fill(1);
    }
    let frames = Array4::from_shape_vec(
        (t, 1, h, w),
        pixels.iter().map(|&p| f32::from(p) / 255.0).collect(),
    )
    .expect("bins frames");
    let session = Session {
        path: config.out.clone(),
        frames,
        spikes,
        blackouts,
        time: Array1::from_iter((0..t).map(|i| i as f64 * 0.1)),
        cellarea: Array1::from_elem(config.neurons, 1.0),
    };
    session.save()?;
    Ok(session)
}
