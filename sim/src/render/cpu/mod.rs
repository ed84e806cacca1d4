//! The native CPU backend: every arena's frame filled by Rust code, straight into the
//! caller's buffer, arenas spread over a thread pool.
//!
//! It draws what the shader draws, from the same preparation (`prepare.rs`), in the order a
//! column-and-row renderer would (Doom's, voxel space): the sky and ground a row at a time
//! (`frame::background`), walls and tree spans a column at a time with a linear depth step
//! down the column (`frame::walls`, `frame::trees`), the target and the clutter blobs inside
//! their screen boxes only (`frame::spheres`), then the perturbation of the arena's condition
//! over the frame (`perturb`). A frame is one arena's work on one thread: its grey levels and
//! depths stay in that thread's cache.

mod frame;
mod perturb;
mod texture;

use bytemuck::Zeroable;

use super::clutter::CLUTTER_BLOBS;
use super::columns::{ColumnHead, Span, COLUMN_SPANS};
use super::prepare::{ArenaOut, ArenaUniforms, Scene};
use super::{RenderConfig, RenderError};
use crate::ArenaBatch;

pub use frame::Tables;

/// Work items per thread: arenas are handed out in this many chunks a thread, so that a
/// thread that finishes early takes another.
const TASKS_PER_THREAD: usize = 4;

/// One frame's working memory: the arena's preparation and its grey and depth buffers.
pub struct Scratch {
    uniforms: ArenaUniforms,
    heads: Vec<ColumnHead>,
    spans: Vec<Span>,
    ground: Vec<u32>,
    ground_band: std::ops::Range<usize>,
    blobs: Vec<[f32; 4]>,
    candidates: Vec<(f32, u32)>,
    /// Per pixel: grey level in [0, 1] before the final clamp and rounding.
    grey: Vec<f32>,
    /// Per pixel: distance parameter of what it sees (the far plane for sky).
    depth: Vec<f32>,
    /// Per column: the horizontal direction of its rays (forward component 1).
    dir_x: Vec<f32>,
    dir_z: Vec<f32>,
    /// Per column: the distance to the far wall its rays meet, and the wall's grey (the
    /// heads' fields as rows of their own, so that the walls are drawn a row at a time).
    wall_t: Vec<f32>,
    wall_grey: Vec<f32>,
    /// Per column: the first row of its ground band and the first row of flat ground below.
    band_first: Vec<u32>,
    band_end: Vec<u32>,
    /// Per column, for the perturbations: where its rays enter and leave the fog box's x and
    /// z slabs (fog), or its noise coordinate (contrast).
    column_near: Vec<f32>,
    column_far: Vec<f32>,
    /// Per column of one row: a perturbation's intermediate values.
    row_a: Vec<f32>,
    row_b: Vec<f32>,
    row_c: Vec<f32>,
    /// The pool thread that drew with this scratch in the last call (`usize::MAX`: the
    /// caller's thread), so that tests can see the pool really ran.
    drawn_on: Option<usize>,
}

impl Scratch {
    fn new(scene: &Scene) -> Scratch {
        let (w, pixels) = (scene.width, scene.frame_pixels());
        Scratch {
            uniforms: ArenaUniforms::zeroed(),
            heads: vec![ColumnHead::zeroed(); w],
            spans: vec![[0; 2]; w * COLUMN_SPANS],
            ground: vec![0; pixels],
            ground_band: 0..0,
            blobs: vec![[0.0; 4]; CLUTTER_BLOBS],
            candidates: Vec::with_capacity(scene.shapes.len()),
            grey: vec![0.0; pixels],
            depth: vec![0.0; pixels],
            dir_x: vec![0.0; w],
            dir_z: vec![0.0; w],
            band_first: vec![0; w],
            band_end: vec![0; w],
            column_near: vec![0.0; w],
            column_far: vec![0.0; w],
            row_a: vec![0.0; w],
            row_b: vec![0.0; w],
            row_c: vec![0.0; w],
            wall_t: vec![0.0; w],
            wall_grey: vec![0.0; w],
            drawn_on: None,
        }
    }

    /// Prepares `arena` and draws its frame into `out`.
    fn draw(
        &mut self,
        scene: &Scene,
        tables: &Tables,
        batch: &ArenaBatch,
        arena: &crate::Arena,
        out: &mut [u8],
    ) {
        scene.prepare_arena(
            batch,
            arena,
            ArenaOut {
                uniforms: &mut self.uniforms,
                heads: &mut self.heads,
                spans: &mut self.spans,
                ground: &mut self.ground,
                ground_band: &mut self.ground_band,
                blobs: &mut self.blobs,
                candidates: &mut self.candidates,
            },
        );
        frame::draw(scene, tables, self, out);
        self.drawn_on = Some(rayon::current_thread_index().unwrap_or(usize::MAX));
    }
}

/// Renders the observation of every arena of a batch on the CPU.
pub struct CpuRenderer {
    scene: Scene,
    tables: Tables,
    /// One per work item.
    scratch: Vec<Scratch>,
    /// None for a single work item: the frames are drawn on the caller's thread.
    pool: Option<rayon::ThreadPool>,
    threads: usize,
}

impl CpuRenderer {
    /// Makes the scene of `batch`, its tables and the working memory of its frames.
    pub fn new(config: &RenderConfig, batch: &ArenaBatch) -> Result<CpuRenderer, RenderError> {
        let threads = match config.threads {
            0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
            n => n,
        };
        let scene = Scene::new(config, batch);
        let tasks = if threads == 1 {
            1
        } else {
            batch.len().min(threads * TASKS_PER_THREAD)
        };
        // One work item (one thread, or one arena) is drawn on the caller's thread: waking a
        // pool thread for a single frame cost more than the frame (N = 1: 4,000 frames/s on 2
        // threads against 5,200 on one).
        let pool = if tasks > 1 {
            Some(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .thread_name(|i| format!("forage-cpu-render-{i}"))
                    .build()
                    .map_err(|e| RenderError::Threads(e.to_string()))?,
            )
        } else {
            None
        };
        Ok(CpuRenderer {
            tables: Tables::new(&scene),
            scratch: (0..tasks).map(|_| Scratch::new(&scene)).collect(),
            scene,
            pool,
            threads,
        })
    }

    /// Bytes of one frame.
    pub fn frame_bytes(&self) -> usize {
        self.scene.frame_pixels()
    }

    /// Threads and instruction set, for logs.
    pub fn describe(&self) -> String {
        format!(
            "native CPU renderer, {} thread{}",
            self.threads,
            if self.threads == 1 { "" } else { "s" }
        )
    }

    /// Draws every arena of `batch` into `frames` (sizes checked by the caller).
    pub fn render(&mut self, batch: &ArenaBatch, frames: &mut [u8]) {
        for scratch in &mut self.scratch {
            scratch.drawn_on = None;
        }
        let (scene, tables) = (&self.scene, &self.tables);
        let pixels = scene.frame_pixels();
        match &self.pool {
            None => {
                let scratch = &mut self.scratch[0];
                for (arena, out) in batch.arenas().iter().zip(frames.chunks_exact_mut(pixels)) {
                    scratch.draw(scene, tables, batch, arena, out);
                }
            }
            Some(pool) => {
                use rayon::prelude::*;
                let per_task = batch.len().div_ceil(self.scratch.len());
                let work = batch
                    .arenas()
                    .par_chunks(per_task)
                    .zip(frames.par_chunks_mut(per_task * pixels))
                    .zip(self.scratch.par_iter_mut());
                pool.install(|| {
                    work.for_each(|((arenas, frames), scratch)| {
                        for (arena, out) in arenas.iter().zip(frames.chunks_exact_mut(pixels)) {
                            scratch.draw(scene, tables, batch, arena, out);
                        }
                    })
                });
            }
        }
    }

    /// How many threads drew the frames of the last [`CpuRenderer::render`].
    pub fn threads_used(&self) -> usize {
        let mut seen: Vec<usize> = self.scratch.iter().filter_map(|s| s.drawn_on).collect();
        seen.sort_unstable();
        seen.dedup();
        seen.len()
    }

    /// The floor cost: a constant frame written to every byte.
    pub fn render_empty(&mut self, frames: &mut [u8]) {
        frames.fill(0x80);
    }
}
