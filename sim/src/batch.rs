//! A batch of arenas stepped together: EnvPool's `send`/`recv` folded into one `step`.

use rayon::prelude::*;

use crate::arena::{Arena, DecisionResult, StepContext};
use crate::config::{BatchConfig, LayoutMode};
use crate::error::{BatchError, StepError};
use crate::outputs::StepOutputs;
use crate::physics::StaticWorld;
use crate::scene::SceneLayout;

/// Fewest arenas one pool task steps: finer splitting costs more in hand-offs than it gains.
const MIN_ARENAS_PER_TASK: usize = 16;

/// The pool a step of `arenas` arenas hands them to, if any.
fn step_pool(pool: &Option<rayon::ThreadPool>, arenas: usize) -> Option<&rayon::ThreadPool> {
    // Handing a step to the pool costs ~16 us: below two chunks' worth of arenas it is
    // faster on the caller's thread (forage-sim bench: N = 16 at 754k decisions/s inline,
    // 685k pooled).
    pool.as_ref().filter(|_| arenas >= 2 * MIN_ARENAS_PER_TASK)
}

/// The changing part of an [`ArenaBatch`] ([`ArenaBatch::state`]), serialisable.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BatchState {
    arenas: Vec<Arena>,
}

/// N arenas of the foraging task, stepped in parallel, auto-resetting.
///
/// ```
/// use forage_sim::{ArenaBatch, BatchConfig, StepBuffers};
/// let mut batch = ArenaBatch::new(BatchConfig { num_arenas: 4, ..BatchConfig::default() })?;
/// let mut out = StepBuffers::new(4);
/// batch.step(&[[0.0, 1.0, 0.0]; 4], &mut out.as_outputs())?;
/// assert_eq!(out.rewards, vec![-1.0; 4]);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub struct ArenaBatch {
    config: BatchConfig,
    layouts: Vec<SceneLayout>,
    worlds: Vec<StaticWorld>,
    arenas: Vec<Arena>,
    /// `None` with one thread: stepping then runs on the caller's thread, with no hand-off
    /// and no allocation at all (rayon's job queue allocates a block every 63 hand-offs).
    pool: Option<rayon::ThreadPool>,
}

impl ArenaBatch {
    /// Builds the maps, their collision worlds, the arenas and the stepping threads.
    pub fn new(config: BatchConfig) -> Result<ArenaBatch, BatchError> {
        config.validate()?;
        let map_count = match config.layout {
            LayoutMode::Shared => 1,
            LayoutMode::PerArena => config.num_arenas,
        };
        let first_map = match config.layout {
            LayoutMode::Shared => 0,
            LayoutMode::PerArena => config.first_arena,
        };
        let layouts: Vec<SceneLayout> = (first_map..first_map + map_count)
            .map(|i| SceneLayout::generate(&config.scene, i as u64))
            .collect();
        let worlds = layouts
            .iter()
            .map(|layout| StaticWorld::new(layout, &config.task.body))
            .collect();
        let pool = if config.threads > 1 {
            Some(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(config.threads)
                    .thread_name(|i| format!("forage-sim-step-{i}"))
                    .build()
                    .map_err(|e| BatchError::ThreadPool {
                        threads: config.threads,
                        reason: e.to_string(),
                    })?,
            )
        } else {
            None
        };
        let mut batch = ArenaBatch {
            config,
            layouts,
            worlds,
            arenas: Vec::new(),
            pool,
        };
        batch.reset();
        Ok(batch)
    }

    /// Returns every arena to its first trial: seeds, curricula and clocks as at construction.
    pub fn reset(&mut self) {
        let ctx = context(&self.config, &self.layouts, &self.worlds);
        let (seed, first) = (self.config.seed, self.config.first_arena);
        let layout_of = |i: usize| match self.config.layout {
            LayoutMode::Shared => 0,
            LayoutMode::PerArena => i,
        };
        self.arenas = (0..self.config.num_arenas)
            .map(|i| {
                let id = first + i;
                Arena::new(id, seed.wrapping_add(id as u64), layout_of(i), &ctx)
            })
            .collect();
    }

    /// Every arena's state (poses, targets, clocks, RNGs, curricula): with the config, all
    /// a batch needs to continue exactly where it was.
    pub fn state(&self) -> BatchState {
        BatchState {
            arenas: self.arenas.clone(),
        }
    }

    /// Puts back a [`BatchState`] taken from a batch of the same config.
    pub fn restore(&mut self, state: BatchState) -> Result<(), BatchError> {
        if state.arenas.len() != self.arenas.len() {
            return Err(BatchError::StateMismatch {
                why: format!(
                    "{} arenas saved, {} in the batch",
                    state.arenas.len(),
                    self.arenas.len()
                ),
            });
        }
        for (saved, ours) in state.arenas.iter().zip(&self.arenas) {
            if (saved.index(), saved.seed(), saved.layout())
                != (ours.index(), ours.seed(), ours.layout())
            {
                return Err(BatchError::StateMismatch {
                    why: format!(
                        "arena {} was saved with seed {} and map {}, here it has seed {} and map {}",
                        ours.index(),
                        saved.seed(),
                        saved.layout(),
                        ours.seed(),
                        ours.layout()
                    ),
                });
            }
        }
        self.arenas = state.arenas;
        Ok(())
    }

    /// Number of arenas.
    pub fn len(&self) -> usize {
        self.arenas.len()
    }

    /// Always false: a batch holds at least one arena.
    pub fn is_empty(&self) -> bool {
        self.arenas.is_empty()
    }

    /// The configuration the batch was built from.
    pub fn config(&self) -> &BatchConfig {
        &self.config
    }

    /// The arenas' states (poses, targets, conditions) for the renderer and evaluation.
    pub fn arenas(&self) -> &[Arena] {
        &self.arenas
    }

    /// The maps: one, or one per arena ([`Arena::layout`] indexes this).
    pub fn layouts(&self) -> &[SceneLayout] {
        &self.layouts
    }

    /// Moves arena `arena`'s agent to (x, z) on the ground, heading `yaw` (radians), without
    /// touching its trial clock or target: for scripted scenarios and tests.
    ///
    /// # Panics
    /// If `arena` is out of range.
    pub fn place_agent(&mut self, arena: usize, x: f32, z: f32, yaw: f32) {
        let ctx = context(&self.config, &self.layouts, &self.worlds);
        self.arenas[arena].place_agent(&ctx, x, z, yaw);
    }

    /// Threads a [`step`](Self::step) of this batch runs on: the pool's when it has one and
    /// the batch is large enough to split (two tasks of at least 16 arenas), else 1.
    pub fn threads_used(&self) -> usize {
        step_pool(&self.pool, self.arenas.len()).map_or(1, |p| p.current_num_threads())
    }

    /// Applies one action per arena for one decision and writes the results into `out`.
    /// Arenas whose trial ends reset themselves.
    ///
    /// The inputs are checked before any arena moves: a refused step changes nothing.
    pub fn step(&mut self, actions: &[[f32; 3]], out: &mut StepOutputs) -> Result<(), StepError> {
        let n = self.arenas.len();
        if actions.len() != n {
            return Err(StepError::ActionCount {
                got: actions.len(),
                expected: n,
            });
        }
        out.check_len(n)?;
        if let Some(arena) = actions
            .iter()
            .position(|a| !a.iter().all(|v| v.is_finite()))
        {
            return Err(StepError::NonFiniteAction {
                arena,
                action: actions[arena],
            });
        }

        let ctx = context(&self.config, &self.layouts, &self.worlds);
        let step_one =
            |(arena, action, reward, terminated, truncated, success, condition, ret, len): (
                &mut Arena,
                &[f32; 3],
                &mut f32,
                &mut u8,
                &mut u8,
                &mut u8,
                &mut u8,
                &mut f32,
                &mut u32,
            )| {
                let r: DecisionResult = arena.decide(&ctx, *action);
                *reward = r.reward;
                *terminated = u8::from(r.terminated);
                *truncated = u8::from(r.truncated);
                *success = u8::from(r.success);
                *condition = arena.condition().code();
                (*ret, *len) = r.finished.unwrap_or((0.0, 0));
            };
        match step_pool(&self.pool, n) {
            None => self
                .arenas
                .iter_mut()
                .zip(actions)
                .zip(out.rewards.iter_mut())
                .zip(out.terminated.iter_mut())
                .zip(out.truncated.iter_mut())
                .zip(out.success.iter_mut())
                .zip(out.condition.iter_mut())
                .zip(out.episode_return.iter_mut())
                .zip(out.episode_length.iter_mut())
                .for_each(|((((((((a, b), c), d), e), f), g), h), i)| {
                    step_one((a, b, c, d, e, f, g, h, i))
                }),
            Some(pool) => pool.install(|| {
                (
                    self.arenas.par_iter_mut(),
                    actions.par_iter(),
                    out.rewards.par_iter_mut(),
                    out.terminated.par_iter_mut(),
                    out.truncated.par_iter_mut(),
                    out.success.par_iter_mut(),
                    out.condition.par_iter_mut(),
                    out.episode_return.par_iter_mut(),
                    out.episode_length.par_iter_mut(),
                )
                    .into_par_iter()
                    .with_min_len(MIN_ARENAS_PER_TASK)
                    .for_each(step_one)
            }),
        }
        Ok(())
    }
}

fn context<'a>(
    config: &'a BatchConfig,
    layouts: &'a [SceneLayout],
    worlds: &'a [StaticWorld],
) -> StepContext<'a> {
    StepContext {
        task: &config.task,
        curriculum: &config.curriculum,
        conditions: &config.conditions,
        layouts,
        worlds,
    }
}
