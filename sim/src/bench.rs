//! The physics-and-rules throughput benchmark behind `forage-sim bench` and `benches/physics.rs`.

use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::Serialize;

use crate::{ArenaBatch, BatchConfig, BatchError, StepBuffers};

/// Distinct action sets the benchmark cycles through, drawn before timing starts.
const ACTION_SETS: usize = 32;

/// One measurement: `envs` arenas on `threads` threads.
#[derive(Clone, Debug, Serialize)]
pub struct PhysicsBenchResult {
    /// Always `"physics"` (`shared/DESIGN.md` §6).
    pub bench: &'static str,
    /// Arenas in the batch.
    pub envs: usize,
    /// Stepping threads the steps ran on: a batch under 32 arenas steps on the caller's
    /// thread whatever was asked ([`ArenaBatch::threads_used`]).
    pub threads: usize,
    /// Stepping threads asked for.
    pub threads_requested: usize,
    /// Condition code name (physics ignores it; kept for the common line format).
    pub condition: &'static str,
    /// Decisions per second, summed over arenas.
    pub sps: f64,
    /// Batch steps per second.
    pub batch_steps_per_s: f64,
    /// Mean cost of one arena's decision on one thread, microseconds (`threads / sps`).
    pub us_per_decision_thread: f64,
    /// Decisions timed.
    pub decisions: u64,
    /// Seconds timed.
    pub seconds: f64,
    /// Trials that ended during the run.
    pub trials: u64,
}

/// Steps a default batch of `envs` arenas with seeded random actions for about `duration`
/// (after a tenth of it as warm-up) and reports decisions per second.
pub fn physics(
    envs: usize,
    threads: usize,
    duration: Duration,
) -> Result<PhysicsBenchResult, BatchError> {
    let mut batch = ArenaBatch::new(BatchConfig {
        num_arenas: envs,
        threads,
        ..BatchConfig::default()
    })?;
    let mut rng = Pcg64Mcg::seed_from_u64(12345);
    let actions: Vec<[f32; 3]> = (0..envs * ACTION_SETS)
        .map(|_| std::array::from_fn(|_| rng.random_range(-1.0..=1.0)))
        .collect();
    let mut out = StepBuffers::new(envs);
    let mut step = |k: usize, out: &mut StepBuffers| {
        let set = &actions[(k % ACTION_SETS) * envs..][..envs];
        batch
            .step(set, &mut out.as_outputs())
            .expect("benchmark actions are finite and sized to the batch");
    };

    let warmup = duration / 10;
    let start = Instant::now();
    let mut k = 0;
    while start.elapsed() < warmup {
        step(k, &mut out);
        k += 1;
    }
    let start = Instant::now();
    let mut steps = 0u64;
    let mut trials = 0u64;
    while start.elapsed() < duration || steps < 3 {
        step(k, &mut out);
        k += 1;
        steps += 1;
        trials += out
            .terminated
            .iter()
            .zip(&out.truncated)
            .filter(|(a, b)| **a + **b > 0)
            .count() as u64;
    }
    let seconds = start.elapsed().as_secs_f64();
    let decisions = steps * envs as u64;
    let sps = decisions as f64 / seconds;
    let threads_requested = threads;
    let threads = batch.threads_used();
    Ok(PhysicsBenchResult {
        bench: "physics",
        envs,
        threads,
        threads_requested,
        condition: "normal",
        sps,
        batch_steps_per_s: steps as f64 / seconds,
        us_per_decision_thread: threads as f64 * 1e6 / sps,
        decisions,
        seconds,
        trials,
    })
}

/// Which frames a render measurement draws.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RenderWork {
    /// The scene under one condition.
    Scene(crate::Condition),
    /// A constant frame: dispatch and readback alone.
    Empty,
}

/// One render (or render-empty, or step) measurement.
#[derive(Clone, Debug, Serialize)]
pub struct RenderBenchResult {
    /// `"render"`, `"render-empty"` or `"step"` (`shared/DESIGN.md` §6).
    pub bench: &'static str,
    /// Arenas in the batch.
    pub envs: usize,
    /// Physics threads the steps ran on (`step` only; 0 otherwise; see
    /// [`ArenaBatch::threads_used`]).
    pub threads: usize,
    /// Condition name (`"none"` for render-empty).
    pub condition: &'static str,
    /// Frames per second (decisions per second for `step`).
    pub sps: f64,
    /// Milliseconds per batch.
    pub ms: f64,
    /// `cpu` or `wgpu`.
    pub renderer: &'static str,
    /// `native` (the CPU renderer), `Vulkan` or `Gl`.
    pub backend: String,
    /// Adapter name (the CPU renderer: its threads).
    pub adapter: String,
}

/// Frames per second of rendering `envs` arenas (after random walks of a few decisions, so
/// the views differ), or decisions per second of the whole step (physics, then render and
/// readback) when `with_physics` is set.
pub fn render(
    envs: usize,
    threads: usize,
    work: RenderWork,
    with_physics: bool,
    render_config: crate::render::RenderConfig,
    duration: Duration,
) -> Result<RenderBenchResult, Box<dyn std::error::Error + Send + Sync>> {
    let condition = match work {
        RenderWork::Scene(c) => c,
        RenderWork::Empty => crate::Condition::Normal,
    };
    let mut batch = ArenaBatch::new(BatchConfig {
        num_arenas: envs,
        threads,
        conditions: crate::ConditionSchedule::Fixed(condition),
        ..BatchConfig::default()
    })?;
    let mut renderer = crate::render::Renderer::new(render_config, &batch)?;
    let mut frames = vec![0u8; envs * renderer.frame_bytes()];
    let mut out = StepBuffers::new(envs);
    let mut walker = crate::wanderer::Wanderer::new(envs, 1);
    for _ in 0..20 {
        batch.step(walker.actions(), &mut out.as_outputs())?;
    }
    let mut once = |batch: &mut ArenaBatch,
                    walker: &mut crate::wanderer::Wanderer|
     -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
        if with_physics {
            batch.step(walker.actions(), &mut out.as_outputs())?;
        }
        match work {
            RenderWork::Scene(_) => renderer.render(batch, &mut frames)?,
            RenderWork::Empty => renderer.render_empty(&mut frames)?,
        }
        Ok(())
    };
    let warm = Instant::now();
    while warm.elapsed() < duration / 10 {
        once(&mut batch, &mut walker)?;
    }
    let start = Instant::now();
    let mut batches = 0u64;
    while start.elapsed() < duration || batches < 3 {
        once(&mut batch, &mut walker)?;
        batches += 1;
    }
    let seconds = start.elapsed().as_secs_f64();
    let info = renderer.info().clone();
    Ok(RenderBenchResult {
        bench: match (work, with_physics) {
            (_, true) => "step",
            (RenderWork::Empty, false) => "render-empty",
            (RenderWork::Scene(_), false) => "render",
        },
        envs,
        threads: if with_physics {
            batch.threads_used()
        } else {
            0
        },
        condition: match work {
            RenderWork::Scene(c) => c.name(),
            RenderWork::Empty => "none",
        },
        sps: (batches * envs as u64) as f64 / seconds,
        ms: seconds * 1e3 / batches as f64,
        renderer: info.renderer,
        backend: info.backend,
        adapter: info.adapter,
    })
}
