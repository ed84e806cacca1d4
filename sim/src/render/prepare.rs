//! The scene description both backends draw from, and the per-frame preparation of each arena
//! on the CPU: culling, the column spans of its trees, the ground its pixels see, the clutter
//! blobs and its uniforms.
//!
//! The two `#[repr(C)]` uniform structs are laid out as `shaders/render.wgsl` reads them
//! (`Globals` after its dispatch header, and `Arena`); the CPU backend reads their fields by
//! name.

use bytemuck::{Pod, Zeroable};
use glam::{Vec2, Vec3};

use super::clutter;
use super::columns::{self, ArenaColumns, ColumnHead, ColumnView, Light, Span, TreeShape};
use super::terrain;
use super::RenderConfig;
use crate::camera::{forward, right};
use crate::{ArenaBatch, Condition};

/// What every frame of a batch shares: lens, light, walls and the perturbations' settings
/// (the shader's `Globals` from `tan_h` on).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct SceneUniforms {
    /// tan of half the horizontal field of view.
    pub tan_h: f32,
    /// tan of half the vertical field of view.
    pub tan_v: f32,
    /// Near plane.
    pub near: f32,
    /// Far plane: the depth of sky.
    pub far: f32,
    /// Unit direction towards the sun.
    pub sun: [f32; 3],
    /// Sun intensity.
    pub sun_intensity: f32,
    /// Wall planes: min x, max x, min z, max z.
    pub walls: [f32; 4],
    /// Wall height.
    pub wall_height: f32,
    /// Ambient light.
    pub ambient: f32,
    /// Fog extinction per unit of path at strength 1.
    pub fog_density: f32,
    /// Clutter strength (the blobs are placed with it; the shader does not read it).
    pub clutter_strength: f32,
    /// Contrast strength.
    pub contrast_strength: f32,
    /// RDK strength.
    pub rdk_strength: f32,
    /// Share of RDK dots that move together.
    pub rdk_coherence: f32,
    /// Share of RDK cells holding a dot at strength 1.
    pub rdk_density: f32,
    /// Centre of the fog box.
    pub fog_centre: [f32; 3],
    /// Fog strength.
    pub fog_strength: f32,
    /// Half extents of the fog box.
    pub fog_half: [f32; 3],
    /// Simulated seconds per decision (the perturbations' clock).
    pub seconds_per_decision: f32,
    /// The grey fog scatters towards.
    pub fog_grey: f32,
    /// The fog puffs' spatial frequency, per unit.
    pub fog_puff_frequency: f32,
    /// The fog puffs' drift along +z, units a second.
    pub fog_drift: f32,
    /// 1 where contrast arenas keep a flat ground plane, 0 where the walls reach below the
    /// horizon instead.
    pub contrast_keeps_ground: f32,
    /// Contrast's `mod` at noise 0 and at noise 1.
    pub contrast_mod: [f32; 2],
    /// Contrast's noise cell, pixels wide and high.
    pub contrast_cell: [f32; 2],
    /// Contrast's noise slices a second.
    pub contrast_frames_per_second: f32,
    /// View depth where the distance fog begins.
    pub distance_fog_start: f32,
    /// View depth where it hides everything.
    pub distance_fog_end: f32,
    /// The distance fog's grey.
    pub distance_fog_grey: f32,
    /// The target's material: colour, smoothness, reflected grey, unused.
    pub target_material: [f32; 4],
}

/// One arena's frame as the pixels see it (the shader's `Arena`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct ArenaUniforms {
    /// The eye.
    pub eye: [f32; 3],
    /// x of the forward direction (cos of the yaw).
    pub forward_x: f32,
    /// Centre of the target.
    pub target: [f32; 3],
    /// Its radius.
    pub target_radius: f32,
    /// The trial's start, at eye height.
    pub start: [f32; 3],
    /// z of the forward direction (sin of the yaw).
    pub forward_z: f32,
    /// Condition code.
    pub condition: u32,
    /// Decisions so far (the perturbations' clock).
    pub decisions: u32,
    /// Low 32 bits of the arena's seed.
    pub seed: u32,
    /// Unused.
    pub pad: u32,
}

impl ArenaUniforms {
    /// Simulated seconds of the arena's clock, as the shader computes them.
    pub fn seconds(&self, scene: &SceneUniforms) -> f32 {
        self.decisions as f32 * scene.seconds_per_decision
    }
}

/// The scene of a batch, made once: its uniforms, every map's trees and the lens per column.
pub struct Scene {
    /// The uniforms.
    pub uniforms: SceneUniforms,
    /// Every map's trees, one after the other.
    pub shapes: Vec<TreeShape>,
    /// Per map: where its trees start in `shapes`, and how many there are.
    pub layout_trees: Vec<(u32, u32)>,
    /// Per pixel column: ndc_x times tan of half the horizontal field of view.
    pub column_u: Vec<f32>,
    /// Per pixel row: ndc_y times tan of half the vertical field of view (the shader's
    /// `ndc_y * lens.y`): the rise of the row's rays per unit of forward distance.
    pub row_v: Vec<f32>,
    /// Frame width and height in pixels.
    pub width: usize,
    /// See `width`.
    pub height: usize,
    light: Light,
    /// sin and cos of half the horizontal field of view (the culling wedge).
    half_fov_sin_cos: (f32, f32),
    max_visible_trees: usize,
    tree_view_distance: f32,
}

/// One arena's outputs of its preparation.
pub struct ArenaOut<'a> {
    /// Its uniforms.
    pub uniforms: &'a mut ArenaUniforms,
    /// One head per pixel column.
    pub heads: &'a mut [ColumnHead],
    /// Its spans, `COLUMN_SPANS` per column, span-major.
    pub spans: &'a mut [Span],
    /// Per pixel: the ground it sees (`terrain::encode`), within each column's band.
    pub ground: &'a mut [u32],
    /// The rows of `ground` written this frame.
    pub ground_band: &'a mut std::ops::Range<usize>,
    /// Its clutter blobs (written for clutter arenas only).
    pub blobs: &'a mut [[f32; 4]],
    /// Scratch: its trees in view.
    pub candidates: &'a mut Vec<(f32, u32)>,
}

impl Scene {
    /// The scene of `batch` drawn with `config`.
    pub fn new(config: &RenderConfig, batch: &ArenaBatch) -> Scene {
        let task = &batch.config().task;
        let camera = &task.camera;
        let walls = &batch.config().scene;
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
        let tan_h = camera.half_horizontal_fov().tan();
        let look = &config.perturbations;
        let (fog, contrast) = (&look.fog, &look.contrast);
        let uniforms = SceneUniforms {
            tan_h,
            tan_v: (camera.vertical_fov_deg.to_radians() * 0.5).tan(),
            near: camera.near,
            far: camera.far,
            sun: config.sun_direction.to_array(),
            sun_intensity: config.sun_intensity,
            walls: [
                walls.wall_x.x,
                walls.wall_x.y,
                walls.wall_z.x,
                walls.wall_z.y,
            ],
            wall_height: walls.wall_height,
            ambient: config.ambient,
            fog_density: fog.density,
            clutter_strength: config.strength.clutter,
            contrast_strength: config.strength.contrast,
            rdk_strength: config.strength.rdk,
            rdk_coherence: look.rdk.coherence,
            rdk_density: look.rdk.density,
            fog_centre: fog.centre.to_array(),
            fog_strength: config.strength.fog,
            fog_half: fog.half_extents.to_array(),
            seconds_per_decision: task.tick_seconds * task.decision_period as f32,
            fog_grey: fog.grey,
            fog_puff_frequency: fog.puff_frequency,
            fog_drift: fog.drift,
            contrast_keeps_ground: if contrast.keep_ground { 1.0 } else { 0.0 },
            contrast_mod: [contrast.mod_low, contrast.mod_high],
            contrast_cell: contrast.cell_px,
            contrast_frames_per_second: contrast.frames_per_second,
            distance_fog_start: config.distance_fog.start,
            distance_fog_end: config.distance_fog.end,
            distance_fog_grey: config.distance_fog.grey,
            target_material: [
                config.target.grey,
                config.target.smoothness,
                config.target.reflected,
                0.0,
            ],
        };
        let width = camera.width as usize;
        Scene {
            uniforms,
            shapes,
            layout_trees,
            column_u: (0..width)
                .map(|c| ((c as f32 + 0.5) / width as f32 * 2.0 - 1.0) * tan_h)
                .collect(),
            row_v: (0..camera.height)
                .map(|r| (1.0 - (r as f32 + 0.5) / camera.height as f32 * 2.0) * uniforms.tan_v)
                .collect(),
            width,
            height: camera.height as usize,
            light: Light {
                sun: config.sun_direction,
                intensity: config.sun_intensity,
                ambient: config.ambient,
            },
            half_fov_sin_cos: camera.half_horizontal_fov().sin_cos(),
            max_visible_trees: config.max_visible_trees,
            tree_view_distance: config.tree_view_distance,
        }
    }

    /// Pixels of one frame.
    pub fn frame_pixels(&self) -> usize {
        self.width * self.height
    }

    /// Culls `arena`'s trees, builds its columns and ground, places its blobs and fills its
    /// uniforms.
    pub fn prepare_arena(&self, batch: &ArenaBatch, arena: &crate::Arena, out: ArenaOut) {
        let task = &batch.config().task;
        let camera = &task.camera;
        let (sin_h, cos_h) = self.half_fov_sin_cos;
        let view_distance = self.tree_view_distance;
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
        let count = candidates.len().min(self.max_visible_trees);
        let view = ColumnView {
            eye,
            forward: fwd2,
            right: side2,
            tan_h: self.uniforms.tan_h,
            tan_v: self.uniforms.tan_v,
            near: camera.near,
            height: camera.height,
            column_u: &self.column_u,
            row_v: &self.row_v,
            walls: self.uniforms.walls,
            light: self.light,
        };
        let mut columns = ArenaColumns {
            heads: out.heads,
            spans: out.spans,
        };
        columns::build(&view, &candidates[..count], &self.shapes, &mut columns);
        // Contrast without a ground plane draws no ground on either backend: no march.
        let groundless =
            arena.condition() == Condition::Contrast && self.uniforms.contrast_keeps_ground == 0.0;
        *out.ground_band = if groundless {
            0..0
        } else {
            terrain::build(
                &batch.layouts()[arena.layout()].relief,
                &view,
                &mut *columns.heads,
                out.ground,
            )
        };
        let start = Vec3::new(start.x, camera.eye_height, start.y);
        let uniforms = ArenaUniforms {
            eye: eye.to_array(),
            forward_x: fwd.x,
            target: target.to_array(),
            target_radius: task.body.target_radius,
            start: start.to_array(),
            forward_z: fwd.z,
            condition: u32::from(arena.condition().code()),
            decisions: arena.decisions() as u32,
            seed: arena.seed() as u32,
            pad: 0,
        };
        if arena.condition() == Condition::Clutter {
            let seconds = uniforms.seconds(&self.uniforms);
            clutter::place(
                arena,
                start,
                seconds,
                self.uniforms.clutter_strength,
                out.blobs,
            );
        }
        *out.uniforms = uniforms;
    }
}
