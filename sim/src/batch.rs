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
    /// Scratch: each arena's result of the step in progress.
    decisions: Vec<DecisionResult>,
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
            decisions: Vec::new(),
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
        self.decisions = vec![DecisionResult::default(); self.arenas.len()];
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
        self.step_holding_ends(actions, out)?;
        self.start_held_trials(out);
        Ok(())
    }

    /// [`step`](Self::step) in two halves, for a caller that renders the view an ended trial
    /// ended on (Gymnasium's `final_obs`): this half steps every arena and writes the results,
    /// but an arena whose trial ended stays where it ended (its `condition` and `distance`
    /// columns still the ended trial's) until [`start_held_trials`](Self::start_held_trials).
    /// Returns whether any trial ended.
    pub fn step_holding_ends(
        &mut self,
        actions: &[[f32; 3]],
        out: &mut StepOutputs,
    ) -> Result<bool, StepError> {
        let n = self.arenas.len();
        if actions.len() != n {
            return Err(StepError::ActionCount {
                got: actions.len(),
                expected: n,
            });
        }
        check_len(out, n)?;
        if let Some(arena) = actions
            .iter()
            .position(|a| !a.iter().all(|v| v.is_finite()))
        {
            return Err(StepError::NonFiniteAction {
                arena,
                action: actions[arena],
            });
        }

        // Phase 1: every arena decides, on the pool where the batch is large enough.
        let ctx = context(&self.config, &self.layouts, &self.worlds);
        let decide = |((arena, action), result): ((&mut Arena, &[f32; 3]), &mut DecisionResult)| {
            *result = arena.decide(&ctx, *action);
        };
        match step_pool(&self.pool, n) {
            None => self
                .arenas
                .iter_mut()
                .zip(actions)
                .zip(self.decisions.iter_mut())
                .for_each(decide),
            Some(pool) => pool.install(|| {
                self.arenas
                    .par_iter_mut()
                    .zip(actions.par_iter())
                    .zip(self.decisions.par_iter_mut())
                    .with_min_len(MIN_ARENAS_PER_TASK)
                    .for_each(decide)
            }),
        }

        // Phase 2: the results into the caller's columns.
        let mut ended = false;
        for (i, (arena, r)) in self.arenas.iter().zip(&self.decisions).enumerate() {
            out.rewards[i] = r.reward;
            (out.episode_return[i], out.episode_length[i]) = r.finished.unwrap_or((0.0, 0));
            out.terminated[i] = u8::from(r.terminated);
            out.truncated[i] = u8::from(r.truncated);
            out.success[i] = u8::from(r.success);
            write_trial(arena, i, out);
            ended |= r.finished.is_some();
        }
        Ok(ended)
    }

    /// Starts the next trial of every arena whose trial the last
    /// [`step_holding_ends`](Self::step_holding_ends) ended, and writes their new trials'
    /// `condition` and `distance` into `out`. Nothing for the others (a second call does
    /// nothing).
    pub fn start_held_trials(&mut self, out: &mut StepOutputs) {
        let ctx = context(&self.config, &self.layouts, &self.worlds);
        for (i, (arena, r)) in self.arenas.iter_mut().zip(&mut self.decisions).enumerate() {
            if r.finished.take().is_some() {
                arena.start_trial(&ctx);
                write_trial(arena, i, out);
            }
        }
    }

    /// The columns of the first observation, before any step: zero results, each arena's
    /// condition and target distance.
    pub fn observe(&self, out: &mut StepOutputs) -> Result<(), StepError> {
        check_len(out, self.arenas.len())?;
        for (i, arena) in self.arenas.iter().enumerate() {
            out.rewards[i] = 0.0;
            (out.episode_return[i], out.episode_length[i]) = (0.0, 0);
            out.terminated[i] = 0;
            out.truncated[i] = 0;
            out.success[i] = 0;
            write_trial(arena, i, out);
        }
        Ok(())
    }
}

/// The columns that describe arena `i`'s current trial.
fn write_trial(arena: &Arena, i: usize, out: &mut StepOutputs) {
    out.condition[i] = arena.condition().code();
    out.distance[i] = arena.curriculum().distance();
}

fn check_len(out: &StepOutputs, expected: usize) -> Result<(), StepError> {
    match out.columns().wrong_length(expected) {
        None => Ok(()),
        Some((buffer, got)) => Err(StepError::OutputLength {
            buffer,
            got,
            expected,
        }),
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
