//! The batched observation renderer: every arena's frame in one wgpu compute dispatch.
//!
//! Why a compute ray-caster and not a raster pass: the scene is analytic (ground plane, sky,
//! vertical cylinders and cones, one sphere, four planes), so one dispatch can write packed u8
//! pixels of all N arenas straight into the buffer that is read back, frame-major and
//! unpadded, as the IPC layer wants them: no atlas, no un-tiling, no per-tile viewports, and
//! no vertex work. Trees are culled and sorted per arena on the CPU (a few microseconds for
//! 64 arenas), so a ray tests only what its camera can see, nearest first.
//!
//! The shader is `shaders/render.wgsl`; its layouts are mirrored here in `#[repr(C)]` structs.

mod columns;
mod context;
mod grass;
mod terrain;

use bytemuck::{Pod, Zeroable};
use glam::{Vec2, Vec3};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::camera::{forward, right};
use crate::{ArenaBatch, Condition};
use columns::{ArenaColumns, ColumnHead, ColumnView, Light, Span, TreeShape, COLUMN_SPANS};

pub use context::{list_adapters, AdapterSummary, BackendChoice, GpuContext};

const SHADER: &str = include_str!("../../../shaders/render.wgsl");
/// Output words one workgroup writes (256 pixels, one an invocation).
const WORDS_PER_GROUP: u32 = 64;
const MAX_GROUPS_X: u32 = 65_535;
/// Stride of the per-dispatch uniforms: the dynamic-offset alignment every adapter accepts.
const PART_STRIDE: u64 = 256;
/// Fewest arenas one preparation task takes: below, hand-offs cost more than they save.
const ARENAS_PER_PREPARE_TASK: usize = 4;

/// Why rendering could not start or a frame could not be made.
#[derive(Debug, Error)]
pub enum RenderError {
    /// No adapter offers the asked-for backend.
    #[error(
        "no graphics adapter found for backend {backend:?}: install a Vulkan driver \
         (`apt-get install -y mesa-vulkan-drivers libvulkan1`, lavapipe runs on any CPU) or \
         the GL one (`apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri`), or pick \
         another `--backend`"
    )]
    NoAdapter {
        /// The backend choice that found nothing.
        backend: BackendChoice,
    },
    /// The adapter refused to open a device.
    #[error("adapter {adapter} refused a device: {reason}")]
    Device {
        /// Adapter name.
        adapter: String,
        /// wgpu's message.
        reason: String,
    },
    /// The frame buffer handed in does not fit the batch.
    #[error("frame buffer holds {got} bytes, expected {expected} (arenas x height x width)")]
    FrameBuffer {
        /// Its length.
        got: usize,
        /// Arenas times frame bytes.
        expected: usize,
    },
    /// The batch has another arena count than the renderer was built for.
    #[error("batch has {got} arenas, the renderer was built for {expected}")]
    ArenaCount {
        /// Arenas in the batch.
        got: usize,
        /// Arenas the renderer holds buffers for.
        expected: usize,
    },
    /// `shaders/render.wgsl` or its pipelines failed validation on this adapter.
    #[error("the render shader failed validation: {0}")]
    Shader(String),
    /// Reading the frames back failed.
    #[error("reading frames back failed: {0}")]
    Readback(String),
    /// The preparation threads could not start.
    #[error("could not start the renderer's preparation threads: {0}")]
    Threads(String),
}

/// The fog perturbation (condition 1).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FogConfig {
    /// Centre of the fog box. Default (4, 1.5, 0).
    pub centre: Vec3,
    /// Half extents of the box. Default (7.5, 2, 15): 15 x 4 x 30 units.
    pub half_extents: Vec3,
    /// Extinction per unit of path at strength 1. Default 0.35.
    pub density: f32,
}

impl Default for FogConfig {
    fn default() -> Self {
        Self {
            centre: Vec3::new(4.0, 1.5, 0.0),
            half_extents: Vec3::new(7.5, 2.0, 15.0),
            density: 0.35,
        }
    }
}

/// How strong each perturbation is: 1 is the evaluation's look, 0 removes it (training-time
/// domain randomisation varies these).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PerturbationStrength {
    /// Scales the fog's density. Default 1.
    pub fog: f32,
    /// Share of the 10 blobs drawn. Default 1.
    pub clutter: f32,
    /// Blend towards the noise-modulated frame. Default 1.
    pub contrast: f32,
    /// Scales the dot density. Default 1.
    pub rdk: f32,
}

impl Default for PerturbationStrength {
    fn default() -> Self {
        Self {
            fog: 1.0,
            clutter: 1.0,
            contrast: 1.0,
            rdk: 1.0,
        }
    }
}

/// Renderer settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RenderConfig {
    /// Adapter choice. Default `Auto`.
    #[serde(skip)]
    pub backend: BackendChoice,
    /// Most trees one arena's rays test, nearest first. Default 48.
    pub max_visible_trees: usize,
    /// Trees farther than this are not drawn. Default 250.
    pub tree_view_distance: f32,
    /// Direction towards the sun. Default (-0.4, 0.8, 0.3), normalised.
    pub sun_direction: Vec3,
    /// Sun intensity. Default 0.8.
    pub sun_intensity: f32,
    /// Ambient light. Default 0.45.
    pub ambient: f32,
    /// The fog box. Default [`FogConfig::default`].
    pub fog: FogConfig,
    /// Perturbation strengths. Default all 1.
    pub strength: PerturbationStrength,
    /// Share of RDK dots that move coherently. Default 0.5.
    pub rdk_coherence: f32,
    /// Share of RDK lattice cells holding a dot at strength 1. Default 0.15.
    pub rdk_density: f32,
    /// Threads that build every arena's columns and ground before a pass (the pass waits on
    /// them, so they never compete with the rasteriser's; 0 also means every core). Default:
    /// every core.
    pub prepare_threads: usize,
}

impl Default for RenderConfig {
    fn default() -> Self {
        Self {
            backend: BackendChoice::Auto,
            max_visible_trees: 48,
            tree_view_distance: 250.0,
            sun_direction: Vec3::new(-0.4, 0.8, 0.3).normalize(),
            sun_intensity: 0.8,
            ambient: 0.45,
            fog: FogConfig::default(),
            strength: PerturbationStrength::default(),
            rdk_coherence: 0.5,
            rdk_density: 0.15,
            prepare_threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
        }
    }
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct GlobalsGpu {
    width: u32,
    height: u32,
    arena_count: u32,
    total_bytes: u32,
    groups_per_row: u32,
    _pad: [u32; 3],
    lens: [f32; 4],
    sun: [f32; 4],
    walls: [f32; 4],
    misc: [f32; 4],
    knobs: [f32; 4],
    fog_centre: [f32; 4],
    fog_half: [f32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct ArenaGpu {
    eye_cos: [f32; 4],
    goal: [f32; 4],
    start_sin: [f32; 4],
    info: [u32; 4],
}

/// Blobs of the clutter perturbation per arena (`CLUTTER_BLOBS` in the shader).
const CLUTTER_BLOBS: usize = 10;

/// Places the clutter blobs of an arena's trial: spread between the trial's start and its
/// target, up to 0.8 aside and 0.15 to 0.95 high, radius 0.05 to 0.15, fixed for the trial
/// (drawn from the arena's seed and trial count) and bobbing 5 cm at 1.3 rad/s. `strength`
/// is the share of the blobs drawn.
fn clutter_blobs(
    arena: &crate::Arena,
    start: Vec3,
    seconds: f32,
    strength: f32,
    out: &mut [[f32; 4]],
) {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_pcg::Pcg32::seed_from_u64(
        arena.seed() ^ arena.trials().wrapping_mul(0x9e37_79b9_7f4a_7c15),
    );
    let span = arena.target() - start;
    let across = Vec3::new(-span.z, 0.0, span.x).normalize_or(Vec3::Z);
    let drawn = (out.len() as f32 * strength.clamp(0.0, 1.0)).round() as usize;
    for (i, blob) in out.iter_mut().enumerate() {
        let (u, side, lift, radius, phase): (f32, f32, f32, f32, f32) = (
            rng.random(),
            rng.random(),
            rng.random(),
            rng.random(),
            rng.random(),
        );
        let centre = start
            + span * (0.15 + 0.7 * u)
            + across * ((side - 0.5) * 1.6)
            + Vec3::Y
                * (0.15 + 0.8 * lift - start.y
                    + 0.05 * (seconds * 1.3 + phase * std::f32::consts::TAU).sin());
        let radius = if i < drawn { 0.05 + 0.1 * radius } else { 0.0 };
        *blob = [centre.x, centre.y, centre.z, radius];
    }
}

/// What every arena's preparation reads.
struct PrepareShared<'a> {
    batch: &'a ArenaBatch,
    config: &'a RenderConfig,
    shapes: &'a [TreeShape],
    layout_trees: &'a [(u32, u32)],
    column_u: &'a [f32],
    walls: [f32; 4],
    light: Light,
    /// sin and cos of half the horizontal field of view (the culling wedge).
    half_fov_sin_cos: (f32, f32),
    /// tan of half the horizontal and of half the vertical field of view.
    tan_h: f32,
    tan_v: f32,
}

/// One arena's slices of the buffers the pass reads, and its scratch.
struct ArenaOut<'a> {
    data: &'a mut ArenaGpu,
    heads: &'a mut [ColumnHead],
    spans: &'a mut [Span],
    ground: &'a mut [u32],
    /// The rows of `ground` written this frame (only those are uploaded).
    ground_band: &'a mut std::ops::Range<usize>,
    blobs: &'a mut [[f32; 4]],
    candidates: &'a mut Vec<(f32, u32)>,
}

impl PrepareShared<'_> {
    fn prepare_arena(&self, arena: &crate::Arena, out: ArenaOut) {
        let task = &self.batch.config().task;
        let camera = &task.camera;
        let (sin_h, cos_h) = self.half_fov_sin_cos;
        let view_distance = self.config.tree_view_distance;
        let start = task.start;
        let eye = arena.position();
        let target = arena.target();
        let (offset, count) = self.layout_trees[arena.layout()];
        let bounds = &self.shapes[offset as usize..][..count as usize];
        let (fwd, side) = (forward(arena.yaw()), right(arena.yaw()));
        let (fwd2, side2) = (Vec2::new(fwd.x, fwd.z), Vec2::new(side.x, side.z));
        let candidates = out.candidates;
        candidates.clear();
        for (j, t) in bounds.iter().enumerate() {
            let rel = t.centre - Vec2::new(eye.x, eye.z);
            let (ahead, aside) = (rel.dot(fwd2), rel.dot(side2).abs());
            let dist = rel.length();
            // In the 2D view wedge, widened by the tree's reach.
            if dist - t.reach < view_distance
                && ahead > -t.reach
                && aside * cos_h - ahead * sin_h <= t.reach
            {
                // Sorted by the nearest a ray can meet the tree, so that a pixel may stop at
                // the first tree that cannot beat what it already hit.
                candidates.push((dist - t.reach, offset + j as u32));
            }
        }
        candidates.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
        let count = candidates.len().min(self.config.max_visible_trees);
        let view = ColumnView {
            eye,
            forward: fwd2,
            right: side2,
            tan_h: self.tan_h,
            tan_v: self.tan_v,
            near: camera.near,
            height: camera.height,
            column_u: self.column_u,
            walls: self.walls,
            light: self.light,
        };
        let mut columns = ArenaColumns {
            heads: out.heads,
            spans: out.spans,
        };
        columns::build(&view, &candidates[..count], self.shapes, &mut columns);
        *out.ground_band = terrain::build(
            &self.batch.layouts()[arena.layout()].relief,
            &view,
            &mut *columns.heads,
            out.ground,
        );
        if arena.condition() == Condition::Clutter {
            let seconds =
                arena.decisions() as f32 * task.tick_seconds * task.decision_period as f32;
            let start = Vec3::new(start.x, camera.eye_height, start.y);
            clutter_blobs(
                arena,
                start,
                seconds,
                self.config.strength.clutter,
                out.blobs,
            );
        }
        *out.data = ArenaGpu {
            eye_cos: [eye.x, eye.y, eye.z, fwd.x],
            goal: [target.x, target.y, target.z, task.body.target_radius],
            start_sin: [start.x, camera.eye_height, start.y, fwd.z],
            info: [
                u32::from(arena.condition().code()),
                arena.decisions() as u32,
                arena.seed() as u32,
                0,
            ],
        };
    }
}

/// Renders the observation of every arena of a batch.
pub struct Renderer {
    ctx: GpuContext,
    config: RenderConfig,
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
    /// Every map's trees, one after the other.
    shapes: Vec<TreeShape>,
    /// Per map: where its trees start in `shapes`, and how many there are.
    layout_trees: Vec<(u32, u32)>,
    // Scratch, reused every frame.
    arena_data: Vec<ArenaGpu>,
    column_heads: Vec<ColumnHead>,
    column_spans: Vec<Span>,
    ground: Vec<u32>,
    /// Per arena: the rows of `ground` its last frame wrote.
    ground_bands: Vec<std::ops::Range<usize>>,
    /// Per pixel column: ndc_x times tan of half the horizontal field of view.
    column_u: Vec<f32>,
    /// Per arena, its trees in view (scratch).
    candidates: Vec<Vec<(f32, u32)>>,
    /// Builds the arenas' columns and ground before each pass.
    pool: rayon::ThreadPool,
}

impl Renderer {
    /// Opens the adapter, uploads the maps of `batch` and makes every buffer frames need.
    pub fn new(config: RenderConfig, batch: &ArenaBatch) -> Result<Renderer, RenderError> {
        Renderer::with_context(GpuContext::new(config.backend)?, config, batch)
    }

    /// Like [`Renderer::new`], on a device already open (`config.backend` is not looked at):
    /// split mode renders its two halves with two renderers on one device.
    pub fn with_context(
        ctx: GpuContext,
        config: RenderConfig,
        batch: &ArenaBatch,
    ) -> Result<Renderer, RenderError> {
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

        let mut shapes = Vec::new();
        let mut layout_trees = Vec::new();
        for layout in batch.layouts() {
            let offset = shapes.len() as u32;
            for (i, t) in layout.trees.iter().enumerate() {
                let crown_base = t.base.y + 0.6 * t.trunk_height;
                shapes.push(TreeShape {
                    centre: Vec2::new(t.base.x, t.base.z),
                    reach: t.crown_radius.max(t.trunk_radius),
                    trunk_radius: t.trunk_radius,
                    trunk_top: t.base.y + t.trunk_height,
                    crown_base,
                    crown_radius: t.crown_radius,
                    apex: crown_base + t.crown_height,
                    tint: ((i as u32).wrapping_mul(2_654_435_761) >> 8) as f32 / 16_777_216.0,
                });
            }
            layout_trees.push((offset, layout.trees.len() as u32));
        }

        let walls = &batch.config().scene;
        let fog = &config.fog;
        let globals = GlobalsGpu {
            width: width as u32,
            height: height as u32,
            arena_count: arena_count as u32,
            total_bytes: total_bytes as u32,
            groups_per_row: groups_x,
            _pad: [0; 3],
            lens: [
                camera.half_horizontal_fov().tan(),
                (camera.vertical_fov_deg.to_radians() * 0.5).tan(),
                camera.near,
                camera.far,
            ],
            sun: [
                config.sun_direction.x,
                config.sun_direction.y,
                config.sun_direction.z,
                config.sun_intensity,
            ],
            walls: [
                walls.wall_x.x,
                walls.wall_x.y,
                walls.wall_z.x,
                walls.wall_z.y,
            ],
            misc: [
                walls.wall_height,
                config.ambient,
                fog.density,
                config.strength.clutter,
            ],
            knobs: [
                config.strength.contrast,
                config.strength.rdk,
                config.rdk_coherence,
                config.rdk_density,
            ],
            fog_centre: [
                fog.centre.x,
                fog.centre.y,
                fog.centre.z,
                config.strength.fog,
            ],
            fog_half: [
                fog.half_extents.x,
                fog.half_extents.y,
                fog.half_extents.z,
                task.tick_seconds * task.decision_period as f32,
            ],
        };

        use wgpu::util::DeviceExt;
        let globals_buffer = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("globals"),
            contents: bytemuck::bytes_of(&globals),
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let arena_buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("arenas"),
            size: (arena_count * std::mem::size_of::<ArenaGpu>()) as u64,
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
            .num_threads(config.prepare_threads)
            .thread_name(|i| format!("forage-render-{i}"))
            .build()
            .map_err(|e| RenderError::Threads(e.to_string()))?;
        Ok(Renderer {
            arena_data: vec![ArenaGpu::zeroed(); arena_count],
            column_heads: vec![ColumnHead::zeroed(); column_count],
            column_spans: vec![[0; 2]; column_count * COLUMN_SPANS],
            ground: vec![0; total_bytes],
            ground_bands: vec![0..0; arena_count],
            column_u: (0..width)
                .map(|c| {
                    ((c as f32 + 0.5) / width as f32 * 2.0 - 1.0)
                        * camera.half_horizontal_fov().tan()
                })
                .collect(),
            ctx,
            config,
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
            candidates: vec![Vec::with_capacity(shapes.len()); arena_count],
            pool,
            shapes,
            layout_trees,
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

    /// Renders every arena's current view into `frames` (arena-major, row-major, one byte a
    /// pixel, `arenas x height x width` bytes).
    pub fn render(&mut self, batch: &ArenaBatch, frames: &mut [u8]) -> Result<(), RenderError> {
        self.check(batch.len(), frames.len())?;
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
        let width = self.column_u.len();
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
        self.check(self.arena_count, frames.len())?;
        self.dispatch(true, frames)
    }

    fn check(&self, arenas: usize, bytes: usize) -> Result<(), RenderError> {
        if arenas != self.arena_count {
            return Err(RenderError::ArenaCount {
                got: arenas,
                expected: self.arena_count,
            });
        }
        let expected = self.arena_count * self.frame_bytes;
        if bytes != expected {
            return Err(RenderError::FrameBuffer {
                got: bytes,
                expected,
            });
        }
        Ok(())
    }

    /// Camera and target of every arena, the trees of each of its pixel columns and the
    /// ground each pixel sees: arenas are independent, so they are spread over the pool.
    fn prepare(&mut self, batch: &ArenaBatch) {
        let task = &batch.config().task;
        let camera = &task.camera;
        let scene = &batch.config().scene;
        let width = camera.width as usize;
        let frame_pixels = width * camera.height as usize;
        let shared = PrepareShared {
            batch,
            config: &self.config,
            shapes: &self.shapes,
            layout_trees: &self.layout_trees,
            column_u: &self.column_u,
            walls: [
                scene.wall_x.x,
                scene.wall_x.y,
                scene.wall_z.x,
                scene.wall_z.y,
            ],
            light: Light {
                sun: self.config.sun_direction,
                intensity: self.config.sun_intensity,
                ambient: self.config.ambient,
            },
            half_fov_sin_cos: camera.half_horizontal_fov().sin_cos(),
            tan_h: camera.half_horizontal_fov().tan(),
            tan_v: (camera.vertical_fov_deg.to_radians() * 0.5).tan(),
        };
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
                        data,
                        heads,
                        spans,
                        ground,
                        ground_band,
                        blobs,
                        candidates,
                    };
                    shared.prepare_arena(arena, out);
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
