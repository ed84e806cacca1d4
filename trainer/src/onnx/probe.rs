//! A probe file beside an export: frames rendered by forage and the policy's own outputs on
//! them, so that any ONNX runtime can be checked against burn (`python/tests`).

use std::path::{Path, PathBuf};

use burn::prelude::*;
use forage_sim::render::RenderConfig;
use forage_sim::{BatchConfig, Condition, ConditionSchedule};
use ndarray::{Array1, Array2, Array4};
use ndarray_npy::NpzWriter;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

use crate::env::{EnvError, InProcessEnv, VecEnv};
use crate::eval::{ensemble_log_std, ensemble_mean, Member};

/// Decisions of random walking before the probe's frames are taken (so they show the arena
/// from many places, not only the start).
const WALK: usize = 12;

/// Why a probe could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ProbeError {
    /// The arenas or the renderer failed.
    #[error("rendering the probe frames: {0}")]
    Env(#[from] EnvError),
    /// The file could not be written.
    #[error("{path}: {reason}")]
    Write {
        /// The file.
        path: PathBuf,
        /// What failed.
        reason: String,
    },
}

/// Writes `path` (`.npz`): `frames` u8 `[n, 1, h, w]` rendered by forage in `n` arenas of all
/// five conditions after a seeded random walk, the policy's action `mean` f32 `[n, 3]` on
/// them (before any clipping) and its `log_std` f32 `[3]`; for an ensemble of `members`,
/// the average of their means and the log of their deviations' average, as `eval --with`
/// acts.
pub fn write_probe<B: Backend>(
    path: &Path,
    members: &[Member<'_, B>],
    n: usize,
    seed: u64,
    render: RenderConfig,
    device: &B::Device,
) -> Result<(), ProbeError> {
    let mut env = InProcessEnv::new(
        BatchConfig {
            num_arenas: n,
            seed,
            conditions: ConditionSchedule::PerArena(Condition::ALL.to_vec()),
            ..BatchConfig::default()
        },
        render,
    )?;
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let mut actions = vec![[0.0f32; 3]; n];
    for _ in 0..WALK {
        for a in &mut actions {
            *a = [0; 3].map(|_| rng.random_range(-1.0..=1.0));
        }
        env.step(&actions)?;
    }
    let [h, w] = env.frame_size();
    let frames = env.observe().frames.to_vec();
    let mut mean = Vec::new();
    ensemble_mean(members, &frames, [h, w], device, &mut mean);
    let policies: Vec<_> = members.iter().map(|(p, _)| *p).collect();
    let log_std = ensemble_log_std(&policies);

    let failed = |reason: String| ProbeError::Write {
        path: path.to_path_buf(),
        reason,
    };
    let frames = Array4::from_shape_vec((n, 1, h, w), frames).expect("n frames of h·w");
    let mean = Array2::from_shape_vec((n, log_std.len()), mean).expect("a mean per frame");
    let file = std::fs::File::create(path).map_err(|e| failed(e.to_string()))?;
    let mut npz = NpzWriter::new(file);
    npz.add_array("frames", &frames)
        .and_then(|_| npz.add_array("mean", &mean))
        .and_then(|_| npz.add_array("log_std", &Array1::from(log_std)))
        .map_err(|e| failed(e.to_string()))?;
    npz.finish().map_err(|e| failed(e.to_string()))?;
    Ok(())
}
