//! The wgpu backend: every arena's frame in one compute dispatch.
//!
//! Why a compute ray-caster and not a raster pass: the scene is analytic (ground plane, sky,
//! vertical cylinders and cones, one sphere, four planes), so one dispatch can write packed u8
//! pixels of all N arenas straight into the buffer that is read back, frame-major and
//! unpadded, as the IPC layer wants them: no atlas, no un-tiling, no per-tile viewports, and
//! no vertex work. Trees are culled and sorted per arena on the CPU (`prepare.rs`), so a ray
//! tests only what its camera can see, nearest first.
//!
//! The shader is `shaders/render.wgsl`; its layouts are the `#[repr(C)]` structs here and in
//! `prepare.rs`.

mod context;

use bytemuck::{Pod, Zeroable};

use super::clutter::CLUTTER_BLOBS;
use super::columns::{ColumnHead, Span, COLUMN_SPANS};
use super::grass;
use super::prepare::{ArenaOut, ArenaUniforms, Scene, SceneUniforms};
use super::{RenderConfig, RenderError};
use crate::{ArenaBatch, Condition};

pub use context::{list_adapters, quiet_headless_mesa, AdapterSummary, BackendChoice, GpuContext};

const SHADER: &str = include_str!("../../../../shaders/render.wgsl");
/// Output words one workgroup writes (256 pixels, one an invocation).
const WORDS_PER_GROUP: u32 = 64;
const MAX_GROUPS_X: u32 = 65_535;
/// Stride of the per-dispatch uniforms: the dynamic-offset alignment every adapter accepts.
const PART_STRIDE: u64 = 256;
/// Fewest arenas one preparation task takes: below, hand-offs cost more than they save.
const ARENAS_PER_PREPARE_TASK: usize = 4;

/// The shader's `Globals`: the dispatch's sizes, then the scene.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct GlobalsGpu {
    width: u32,
    height: u32,
    arena_count: u32,
    total_bytes: u32,
    groups_per_row: u32,
    _pad: [u32; 3],
    scene: SceneUniforms,
}

/// Renders the observation of every arena of a batch through wgpu.
pub struct WgpuRenderer {
    ctx: GpuContext,
    scene: Scene,
    /// One pipeline per condition, in [`Condition::ALL`] order.
    pipelines: [wgpu::ComputePipeline; 5],
    empty_pipeline: wgpu::ComputePipeline,
    part_buffer: wgpu::Buffer,
    part_group: wgpu::BindGroup,
    order_buffer: wgpu::Buffer,
    /// Arena indices grouped by condition, and each group's (first, count) in it.
    order: Vec<u32>,
    parts: [(u32, u32); 5],
    bind_group: wgpu::BindGroup,
    arena_buffer: wgpu::Buffer,
    column_buffer: wgpu::Buffer,
    /// Per pixel: the ground it sees (`terrain::encode`).
    ground_buffer: wgpu::Buffer,
    blob_buffer: wgpu::Buffer,
    /// Per arena, its clutter blobs: centre and radius (0: none).
    blob_data: Vec<[f32; 4]>,
    frame_buffer: wgpu::Buffer,
    /// A separate mappable copy target where storage buffers cannot be mapped.
    readback: Option<wgpu::Buffer>,
    arena_count: usize,
    frame_bytes: usize,
    padded_bytes: u64,
    groups: (u32, u32),
    scene_groups: (u32, u32),
    // Scratch, reused every frame.
    arena_data: Vec<ArenaUniforms>,
    column_heads: Vec<ColumnHead>,
    column_spans: Vec<Span>,
    ground: Vec<u32>,
    /// Per arena: the rows of `ground` its last frame wrote.
    ground_bands: Vec<std::ops::Range<usize>>,
    /// Per arena, its trees in view (scratch).
    candidates: Vec<Vec<(f32, u32)>>,
    /// Builds the arenas' columns and ground before each pass.
    pool: rayon::ThreadPool,
}

impl WgpuRenderer {
    /// Opens the adapter, uploads the maps of `batch` and makes every buffer frames need.
    pub fn new(config: &RenderConfig, batch: &ArenaBatch) -> Result<WgpuRenderer, RenderError> {
        WgpuRenderer::with_context(GpuContext::new(config.backend)?, config, batch)
    }

    /// Like [`WgpuRenderer::new`], on a device already open (`config.backend` is not looked
    /// at): split mode renders its two halves with two renderers on one device.
    pub fn with_context(
        ctx: GpuContext,
        config: &RenderConfig,
        batch: &ArenaBatch,
    ) -> Result<WgpuRenderer, RenderError> {
        let device = &ctx.device;
        let task = &batch.config().task;
        let camera = &task.camera;
        let (width, height) = (camera.width as usize, camera.height as usize);
        let arena_count = batch.len();
        let frame_bytes = width * height;
        let total_bytes = arena_count * frame_bytes;
        let padded_bytes = (total_bytes as u64).div_ceil(4) * 4;
        let words = (padded_bytes / 4) as u32;
        let groups_total = words.div_ceil(WORDS_PER_GROUP);
        let groups_x = groups_total.clamp(1, MAX_GROUPS_X);
        let groups_y = groups_total.div_ceil(groups_x);
        // The scene pass: one workgroup per 256 pixels of a frame, one row of groups per arena.
        let scene_groups = (
            (frame_bytes as u32 / 4 + 2).div_ceil(64),
            arena_count as u32,
        );
        let column_count = arena_count * width;

        let scene = Scene::new(config, batch);
        let globals = GlobalsGpu {
            width: width as u32,
            height: height as u32,
            arena_count: arena_count as u32,
            total_bytes: total_bytes as u32,
            groups_per_row: groups_x,
            _pad: [0; 3],
            scene: scene.uniforms,
        };

        use wgpu::util::DeviceExt;
        let globals_buffer = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("globals"),
            contents: bytemuck::bytes_of(&globals),
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let arena_buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("arenas"),
            size: (arena_count * std::mem::size_of::<ArenaUniforms>()) as u64,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let blob_buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("clutter blobs"),
            size: (arena_count * CLUTTER_BLOBS * 16) as u64,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let column_buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("columns"),
            size: (column_count * (std::mem::size_of::<ColumnHead>() + COLUMN_SPANS * 8)) as u64,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let ground_buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("ground"),
            size: (total_bytes * 4) as u64,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let grass_buffer = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("grass"),
            contents: &grass::texture(),
            usage: wgpu::BufferUsages::STORAGE,
        });
        let frame_usage = if ctx.mappable_storage {
            wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::MAP_READ
                | wgpu::BufferUsages::COPY_DST
        } else {
            wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_SRC
                | wgpu::BufferUsages::COPY_DST
        };
        let frame_buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("frames"),
            size: padded_bytes,
            usage: frame_usage,
            mapped_at_creation: false,
        });
        let readback = (!ctx.mappable_storage).then(|| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("frames readback"),
                size: padded_bytes,
                usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            })
        });

        let storage = |binding, read_only| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Storage { read_only },
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        };
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("render"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                },
                storage(1, true),
                storage(2, true),
                storage(3, true),
                storage(4, false),
                storage(5, true),
                storage(6, true),
                storage(7, true),
            ],
        });
        let part_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("render part"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: true,
                    min_binding_size: wgpu::BufferSize::new(16),
                },
                count: None,
            }],
        });
        let part_buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("render parts"),
            size: PART_STRIDE * Condition::ALL.len() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let part_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("render parts"),
            layout: &part_layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: &part_buffer,
                    offset: 0,
                    size: wgpu::BufferSize::new(16),
                }),
            }],
        });
        let order_buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("arena order"),
            size: (arena_count * 4) as u64,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("render"),
            layout: &layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: globals_buffer.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: arena_buffer.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: blob_buffer.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 3,
                    resource: column_buffer.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 4,
                    resource: frame_buffer.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 5,
                    resource: grass_buffer.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 6,
                    resource: order_buffer.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 7,
                    resource: ground_buffer.as_entire_binding(),
                },
            ],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("render"),
            bind_group_layouts: &[Some(&layout), Some(&part_layout)],
            immediate_size: 0,
        });
        // Shader and pipeline errors come back as a RenderError, not as wgpu's default panic.
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("render.wgsl"),
            source: wgpu::ShaderSource::Wgsl(SHADER.into()),
        });
        let make = |entry: &str, condition: Condition| {
            let constants = [("CONDITION", f64::from(condition.code()))];
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: Some(&pipeline_layout),
                module: &module,
                entry_point: Some(entry),
                compilation_options: wgpu::PipelineCompilationOptions {
                    constants: &constants,
                    ..Default::default()
                },
                cache: None,
            })
        };
        let pipelines = Condition::ALL.map(|c| make("render", c));
        let empty_pipeline = make("render_empty", Condition::Normal);
        if let Some(error) = pollster::block_on(scope.pop()) {
            return Err(RenderError::Shader(error.to_string()));
        }

        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(config.threads)
            .thread_name(|i| format!("forage-render-{i}"))
            .build()
            .map_err(|e| RenderError::Threads(e.to_string()))?;
        Ok(WgpuRenderer {
            arena_data: vec![ArenaUniforms::zeroed(); arena_count],
            column_heads: vec![ColumnHead::zeroed(); column_count],
            column_spans: vec![[0; 2]; column_count * COLUMN_SPANS],
            ground: vec![0; total_bytes],
            ground_bands: vec![0..0; arena_count],
            ctx,
            pipelines,
            empty_pipeline,
            part_buffer,
            part_group,
            order_buffer,
            order: Vec::with_capacity(arena_count),
            parts: [(0, 0); 5],
            bind_group,
            arena_buffer,
            column_buffer,
            ground_buffer,
            blob_buffer,
            blob_data: vec![[0.0; 4]; arena_count * CLUTTER_BLOBS],
            frame_buffer,
            readback,
            arena_count,
            frame_bytes,
            padded_bytes,
            groups: (groups_x, groups_y),
            scene_groups,
            candidates: vec![Vec::with_capacity(scene.shapes.len()); arena_count],
            pool,
            scene,
        })
    }

    /// The adapter frames are rendered on.
    pub fn adapter(&self) -> &wgpu::AdapterInfo {
        &self.ctx.info
    }

    /// The device and queue (to open another renderer on them).
    pub fn context(&self) -> &GpuContext {
        &self.ctx
    }

    /// Bytes of one frame (height x width).
    pub fn frame_bytes(&self) -> usize {
        self.frame_bytes
    }

    /// Arenas it draws.
    pub fn arena_count(&self) -> usize {
        self.arena_count
    }

    /// Renders every arena's current view into `frames` (sizes checked by the caller).
    pub fn render(&mut self, batch: &ArenaBatch, frames: &mut [u8]) -> Result<(), RenderError> {
        self.prepare(batch);
        let queue = &self.ctx.queue;
        queue.write_buffer(
            &self.arena_buffer,
            0,
            bytemuck::cast_slice(&self.arena_data),
        );
        // One buffer: every head, then every arena's spans.
        let heads: &[u8] = bytemuck::cast_slice(&self.column_heads);
        queue.write_buffer(&self.column_buffer, 0, heads);
        queue.write_buffer(
            &self.column_buffer,
            heads.len() as u64,
            bytemuck::cast_slice(&self.column_spans),
        );
        // Only the rows of each arena's ground band hold words the shader reads.
        let frame_pixels = self.frame_bytes;
        let width = self.scene.width;
        for (i, band) in self.ground_bands.iter().enumerate() {
            if !band.is_empty() {
                let words =
                    i * frame_pixels + band.start * width..i * frame_pixels + band.end * width;
                queue.write_buffer(
                    &self.ground_buffer,
                    (words.start * 4) as u64,
                    bytemuck::cast_slice(&self.ground[words]),
                );
            }
        }
        queue.write_buffer(&self.order_buffer, 0, bytemuck::cast_slice(&self.order));
        queue.write_buffer(&self.blob_buffer, 0, bytemuck::cast_slice(&self.blob_data));
        for (k, &(first, count)) in self.parts.iter().enumerate() {
            queue.write_buffer(
                &self.part_buffer,
                k as u64 * PART_STRIDE,
                bytemuck::cast_slice(&[first, count, 0, 0]),
            );
        }
        self.dispatch(false, frames)
    }

    /// The floor cost of this machine: the same dispatch and readback, a constant frame.
    pub fn render_empty(&mut self, frames: &mut [u8]) -> Result<(), RenderError> {
        self.dispatch(true, frames)
    }

    /// Camera and target of every arena, the trees of each of its pixel columns and the
    /// ground each pixel sees: arenas are independent, so they are spread over the pool.
    fn prepare(&mut self, batch: &ArenaBatch) {
        let width = self.scene.width;
        let frame_pixels = self.scene.frame_pixels();
        let scene = &self.scene;
        use rayon::prelude::*;
        let work = batch
            .arenas()
            .par_iter()
            .zip(self.arena_data.par_iter_mut())
            .zip(self.column_heads.par_chunks_mut(width))
            .zip(self.column_spans.par_chunks_mut(width * COLUMN_SPANS))
            .zip(self.ground.par_chunks_mut(frame_pixels))
            .zip(self.ground_bands.par_iter_mut())
            .zip(self.blob_data.par_chunks_mut(CLUTTER_BLOBS))
            .zip(self.candidates.par_iter_mut())
            .with_min_len(ARENAS_PER_PREPARE_TASK);
        self.pool.install(|| {
            work.for_each(
                |(
                    ((((((arena, data), heads), spans), ground), ground_band), blobs),
                    candidates,
                )| {
                    let out = ArenaOut {
                        uniforms: data,
                        heads,
                        spans,
                        ground,
                        ground_band,
                        blobs,
                        candidates,
                    };
                    scene.prepare_arena(batch, arena, out);
                },
            )
        });
        // Group the arenas by condition, one dispatch (and pipeline) per group.
        self.order.clear();
        for (k, condition) in Condition::ALL.into_iter().enumerate() {
            let first = self.order.len() as u32;
            self.order.extend(
                batch
                    .arenas()
                    .iter()
                    .enumerate()
                    .filter(|(_, a)| a.condition() == condition)
                    .map(|(i, _)| i as u32),
            );
            self.parts[k] = (first, self.order.len() as u32 - first);
        }
    }

    fn dispatch(&mut self, empty: bool, frames: &mut [u8]) -> Result<(), RenderError> {
        let device = &self.ctx.device;
        let mut encoder = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("render"),
        });
        // Words shared by two frames or two workgroups are OR-ed into: start from zero.
        encoder.clear_buffer(&self.frame_buffer, 0, None);
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("render"),
                timestamp_writes: None,
            });
            pass.set_bind_group(0, &self.bind_group, &[]);
            if empty {
                pass.set_bind_group(1, &self.part_group, &[0]);
                pass.set_pipeline(&self.empty_pipeline);
                pass.dispatch_workgroups(self.groups.0, self.groups.1, 1);
            } else {
                for (k, &(_, count)) in self.parts.iter().enumerate() {
                    if count == 0 {
                        continue;
                    }
                    pass.set_bind_group(1, &self.part_group, &[(k as u64 * PART_STRIDE) as u32]);
                    pass.set_pipeline(&self.pipelines[k]);
                    pass.dispatch_workgroups(self.scene_groups.0, count, 1);
                }
            }
        }
        if let Some(readback) = &self.readback {
            encoder.copy_buffer_to_buffer(&self.frame_buffer, 0, readback, 0, self.padded_bytes);
        }
        self.ctx.queue.submit([encoder.finish()]);
        let source = self.readback.as_ref().unwrap_or(&self.frame_buffer);
        let slice = source.slice(..);
        slice.map_async(wgpu::MapMode::Read, |_| {});
        device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| RenderError::Readback(e.to_string()))?;
        {
            let mapped = slice
                .get_mapped_range()
                .map_err(|e| RenderError::Readback(e.to_string()))?;
            frames.copy_from_slice(&mapped[..frames.len()]);
        }
        source.unmap();
        Ok(())
    }
}
