//! One arena's frame: the scene's layers, back to front, each where it can be seen.

use super::perturb;
use super::texture::{floor_i32, mix, Grass};
use super::Scratch;
use crate::render::columns::COLUMN_SPANS;
use crate::render::prepare::{ArenaUniforms, Scene, SceneUniforms};
use crate::Condition;

/// What every frame reads and no frame changes: the grass, the sky, the rows' ray slopes.
pub struct Tables {
    pub grass: Grass,
    /// Per pixel: the sky's grey (it depends on the pixel alone: the camera never pitches).
    sky: Vec<f32>,
    /// Per row: the vertical component of its rays (ndc_y times tan of half the vertical
    /// field of view), for rays whose forward component is 1.
    pub row_v: Vec<f32>,
}

impl Tables {
    /// The tables of `scene`'s lens.
    pub fn new(scene: &Scene) -> Tables {
        let (w, h) = (scene.width, scene.height);
        let row_v: Vec<f32> = (0..h)
            .map(|r| (1.0 - (r as f32 + 0.5) / h as f32 * 2.0) * scene.uniforms.tan_v)
            .collect();
        let mut sky = Vec::with_capacity(w * h);
        for &v in &row_v {
            for &u in &scene.column_u {
                // The shader's `sky`: up = dir.y / length(dir), |dir|^2 = 1 + u^2 + v^2.
                let up = v / (1.0 + u * u + v * v).sqrt();
                sky.push(mix(0.78, 0.95, (up * 3.0).clamp(0.0, 1.0)));
            }
        }
        Tables {
            grass: Grass::new(),
            sky,
            row_v,
        }
    }
}

/// The shader's `lambert`.
#[inline(always)]
pub fn lambert(s: &SceneUniforms, n: [f32; 3]) -> f32 {
    let d = n[0] * s.sun[0] + n[1] * s.sun[1] + n[2] * s.sun[2];
    s.ambient + s.sun_intensity * d.max(0.0)
}

/// Draws the prepared arena in `scratch` into `out` (one frame, row-major).
pub fn draw(scene: &Scene, tables: &Tables, s: &mut Scratch, out: &mut [u8]) {
    let u = s.uniforms;
    let condition = u.condition;
    let hidden_terrain = condition == u32::from(Condition::Contrast.code());
    for ((dx, dz), &cu) in s.dir_x.iter_mut().zip(s.dir_z.iter_mut()).zip(&scene.column_u) {
        // The shader's `column_dir`: forward + right * u, right = (-forward.z, forward.x).
        *dx = u.forward_x + -u.forward_z * cu;
        *dz = u.forward_z + u.forward_x * cu;
    }
    background(scene, tables, s, hidden_terrain);
    walls(scene, tables, s);
    if !hidden_terrain {
        trees(scene, s);
    }
    let target = u.target;
    sphere(scene, tables, s, target, u.target_radius, 0.8);
    if condition == u32::from(Condition::Clutter.code()) {
        perturb::clutter(scene, tables, s);
    } else if condition == u32::from(Condition::Fog.code()) {
        perturb::fog(scene, tables, s);
    } else if condition == u32::from(Condition::Contrast.code()) {
        perturb::contrast(scene, tables, s);
    } else if condition == u32::from(Condition::Rdk.code()) {
        perturb::rdk(scene, s);
    }
    for (o, &g) in out.iter_mut().zip(&s.grey) {
        *o = (g.clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
    }
}

/// The shader's `ground`: grass at the hit, two octaves, the fine one faded with distance.
#[inline(always)]
fn ground_grey(grass: &Grass, x: f32, z: f32, t: f32, shade: f32) -> f32 {
    let fine = f32::from(grass.nearest(x * 16.0, z * 16.0)) / 255.0;
    let coarse = f32::from(grass.nearest(x * 2.0 + 97.0, z * 2.0 + 31.0)) / 255.0;
    let fade = (t / 25.0).clamp(0.0, 1.0);
    let g = mix(fine, 0.5, fade) * 0.45 + coarse * 0.55;
    (0.30 + 0.22 * g) * shade
}

/// Sky and ground, a row at a time: rows below a column's ground band see the clearing's flat
/// plane (one distance per row), rows in it the ground `terrain.rs` found, rows above sky.
fn background(scene: &Scene, tables: &Tables, s: &mut Scratch, hidden_terrain: bool) {
    let su = &scene.uniforms;
    let u = &s.uniforms;
    let (w, h) = (scene.width, scene.height);
    let [ex, ey, ez] = u.eye;
    let flat_shade = su.ambient + su.sun_intensity * su.sun[1].max(0.0);
    let grass = &tables.grass;
    for row in 0..h {
        let v = tables.row_v[row];
        let t_flat = -ey / v;
        let r = row as u32;
        let base = row * w;
        let grey = &mut s.grey[base..base + w];
        let depth = &mut s.depth[base..base + w];
        let words = &s.ground[base..base + w];
        let sky = &tables.sky[base..base + w];
        for col in 0..w {
            let rows = s.heads[col].ground_rows;
            let (first, end) = (rows & 0xff, rows >> 8);
            let (t, shade) = if r >= end {
                (t_flat, flat_shade)
            } else if r >= first && words[col] != 0 {
                let word = words[col];
                (
                    half::f16::from_bits(word as u16).to_f32(),
                    (word >> 16) as f32 / 128.0,
                )
            } else {
                grey[col] = sky[col];
                depth[col] = su.far;
                continue;
            };
            depth[col] = t;
            grey[col] = if hidden_terrain {
                0.5
            } else {
                ground_grey(grass, ex + s.dir_x[col] * t, ez + s.dir_z[col] * t, t, shade)
            };
        }
    }
}

/// The continuous row at which rays of vertical component `v` pass.
#[inline(always)]
fn row_of(su: &SceneUniforms, v: f32, height: usize) -> f32 {
    (1.0 - v / su.tan_v) * 0.5 * height as f32 - 0.5
}

/// The far walls, a column at a time: the rows whose ray meets the wall between its foot and
/// its top, where nothing nearer was seen.
fn walls(scene: &Scene, tables: &Tables, s: &mut Scratch) {
    let su = &scene.uniforms;
    let ey = s.uniforms.eye[1];
    let (w, h) = (scene.width, scene.height);
    for col in 0..w {
        let head = s.heads[col];
        let t = head.wall_t;
        // Rows from the wall's top to its foot, a row of margin each side; tested exactly.
        let top = row_of(su, (su.wall_height - ey) / t, h);
        let foot = row_of(su, -ey / t, h);
        let r0 = (floor_i32(top) - 1).clamp(0, h as i32) as usize;
        let r1 = (floor_i32(foot) + 2).clamp(0, h as i32) as usize;
        for row in r0..r1 {
            let i = row * w + col;
            let y = ey + t * tables.row_v[row];
            if t < s.depth[i] && y >= 0.0 && y <= su.wall_height {
                s.depth[i] = t;
                s.grey[i] = head.wall_grey;
            }
        }
    }
}

/// The trees' spans, a column at a time, the depth stepped linearly down each span.
fn trees(scene: &Scene, s: &mut Scratch) {
    let w = scene.width;
    for col in 0..w {
        let count = (s.heads[col].count as usize).min(COLUMN_SPANS);
        for k in 0..count {
            let [depth, rows] = s.spans[k * w + col];
            let (first, last) = ((rows & 0xff) as usize, ((rows >> 8) & 0xff) as usize);
            let grey = (rows >> 16) as f32 / 255.0;
            let t0 = half::f16::from_bits(depth as u16).to_f32();
            let step = half::f16::from_bits((depth >> 16) as u16).to_f32();
            for row in first..=last.min(scene.height - 1) {
                let i = row * w + col;
                let t = t0 + (row - first) as f32 * step;
                if t < s.depth[i] {
                    s.depth[i] = t;
                    s.grey[i] = grey;
                }
            }
        }
    }
}

/// The pixel box a sphere can cover: columns and rows, end exclusive; the whole frame when
/// the sphere reaches the eye's plane.
fn sphere_box(
    scene: &Scene,
    u: &ArenaUniforms,
    centre: [f32; 3],
    radius: f32,
) -> Option<(std::ops::Range<usize>, std::ops::Range<usize>)> {
    let su = &scene.uniforms;
    let (w, h) = (scene.width, scene.height);
    let rel = [
        centre[0] - u.eye[0],
        centre[1] - u.eye[1],
        centre[2] - u.eye[2],
    ];
    // Camera coordinates: ahead, right, up.
    let ahead = rel[0] * u.forward_x + rel[2] * u.forward_z;
    let aside = -rel[0] * u.forward_z + rel[2] * u.forward_x;
    let up = rel[1];
    if ahead + radius < 0.0 {
        return None;
    }
    if ahead - radius <= 0.05 {
        return Some((0..w, 0..h));
    }
    // Every point of the sphere lies in the cube round it, in front of the eye: its
    // projection lies within the corners' projections.
    let (near, far) = (ahead - radius, ahead + radius);
    let span = |c: f32| {
        let q = [(c - radius) / near, (c - radius) / far, (c + radius) / near, (c + radius) / far];
        q.iter()
            .fold((f32::MAX, f32::MIN), |(lo, hi), &x| (lo.min(x), hi.max(x)))
    };
    let (u_lo, u_hi) = span(aside);
    let (v_lo, v_hi) = span(up);
    let col_of = |x: f32| (x / su.tan_h + 1.0) * 0.5 * w as f32 - 0.5;
    let c0 = (floor_i32(col_of(u_lo)) - 1).clamp(0, w as i32) as usize;
    let c1 = (floor_i32(col_of(u_hi)) + 2).clamp(0, w as i32) as usize;
    let r0 = (floor_i32(row_of(su, v_hi, h)) - 1).clamp(0, h as i32) as usize;
    let r1 = (floor_i32(row_of(su, v_lo, h)) + 2).clamp(0, h as i32) as usize;
    Some((c0..c1, r0..r1))
}

/// The shader's `sphere_t`: the nearest hit beyond the near plane, if any.
#[inline(always)]
fn sphere_t(su: &SceneUniforms, oc: [f32; 3], dir: [f32; 3], radius: f32) -> Option<f32> {
    let a = dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2];
    let b = oc[0] * dir[0] + oc[1] * dir[1] + oc[2] * dir[2];
    let c = oc[0] * oc[0] + oc[1] * oc[1] + oc[2] * oc[2] - radius * radius;
    let disc = b * b - a * c;
    if disc < 0.0 {
        return None;
    }
    let t = (-b - disc.sqrt()) / a;
    (t >= su.near).then_some(t)
}

/// A lit sphere (the target, a clutter blob) wherever it is nearer than what a pixel saw;
/// its grey is `albedo` times the light at the hit (the shader's `sphere_t` and `lambert`).
pub fn sphere(
    scene: &Scene,
    tables: &Tables,
    s: &mut Scratch,
    centre: [f32; 3],
    radius: f32,
    albedo: f32,
) {
    let su = &scene.uniforms;
    let u = s.uniforms;
    let Some((cols, rows)) = sphere_box(scene, &u, centre, radius) else {
        return;
    };
    let w = scene.width;
    let oc = [
        u.eye[0] - centre[0],
        u.eye[1] - centre[1],
        u.eye[2] - centre[2],
    ];
    for row in rows {
        let v = tables.row_v[row];
        for col in cols.clone() {
            let dir = [s.dir_x[col], v, s.dir_z[col]];
            let Some(t) = sphere_t(su, oc, dir, radius) else {
                continue;
            };
            let i = row * w + col;
            if t < s.depth[i] {
                let n = [
                    oc[0] + dir[0] * t,
                    oc[1] + dir[1] * t,
                    oc[2] + dir[2] * t,
                ];
                let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
                s.depth[i] = t;
                s.grey[i] = albedo * lambert(su, [n[0] / len, n[1] / len, n[2] / len]);
            }
        }
    }
}
