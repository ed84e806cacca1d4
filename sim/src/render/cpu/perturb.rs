//! The four perturbations of Track 1, drawn over an arena's frame: each function is the CPU
//! twin of the shader function of the same name in `shaders/render.wgsl`.

use super::frame::{sphere, Tables};
use super::texture::{hash, hash3, mix};
use super::Scratch;
use crate::render::math::exp_neg;
use crate::render::prepare::Scene;

/// Clutter (condition 2): the trial's floating blobs (placed by `render::clutter`), each a
/// lit sphere drawn where it is nearer than the scene.
#[inline(never)]
pub fn clutter(scene: &Scene, tables: &Tables, s: &mut Scratch) {
    for i in 0..s.blobs.len() {
        let [x, y, z, radius] = s.blobs[i];
        if radius > 0.0 {
            sphere(scene, tables, s, [x, y, z], radius, 0.15 + 0.05 * i as f32);
        }
    }
}

/// Fog (condition 1): the light the ray's path through the fog box scatters towards white,
/// in puffs 2 to 3 units across drifting along +z. The box's slabs in x and z depend on the
/// column alone, the slab in y on the row alone.
#[inline(never)]
pub fn fog(scene: &Scene, tables: &Tables, s: &mut Scratch) {
    let su = &scene.uniforms;
    let u = &s.uniforms;
    let (w, h) = (scene.width, scene.height);
    let eye = u.eye;
    let seconds = u.seconds(su);
    let lo: [f32; 3] = std::array::from_fn(|k| su.fog_centre[k] - su.fog_half[k]);
    let hi: [f32; 3] = std::array::from_fn(|k| su.fog_centre[k] + su.fog_half[k]);
    let slab = |k: usize, d: f32| {
        let inv = 1.0 / d;
        let (a, b) = ((lo[k] - eye[k]) * inv, (hi[k] - eye[k]) * inv);
        (a.min(b), a.max(b))
    };
    let extinction = su.fog_density * su.fog_strength;
    for row in 0..h {
        let v = tables.row_v[row];
        let (y_near, y_far) = slab(1, v);
        for col in 0..w {
            let (dx, dz) = (s.dir_x[col], s.dir_z[col]);
            let (x_near, x_far) = slab(0, dx);
            let (z_near, z_far) = slab(2, dz);
            let i = row * w + col;
            let t_near = x_near.max(y_near).max(z_near.max(0.0));
            let t_far = x_far.min(y_far).min(z_far.min(s.depth[i]));
            if t_far <= t_near {
                continue;
            }
            let t_mid = 0.5 * (t_near + t_far);
            let (mx, mz) = (eye[0] + dx * t_mid, eye[2] + dz * t_mid);
            let puff = tables.grass.smooth(mx * 1.6, mz * 1.6 + seconds * 0.5);
            let path = (t_far - t_near) * (dx * dx + v * v + dz * dz).sqrt();
            let amount = 1.0 - exp_neg(-extinction * path * (0.5 + puff));
            s.grey[i] = mix(s.grey[i], 0.96, amount);
        }
    }
}

/// Contrast reduction (condition 4): `out = (noise - 0.5) * image + 0.5`, the noise in cells
/// of 6 pixels and re-drawn 5 times a second (the terrain was already hidden).
#[inline(never)]
pub fn contrast(scene: &Scene, tables: &Tables, s: &mut Scratch) {
    let su = &scene.uniforms;
    let u = &s.uniforms;
    let w = scene.width;
    let tick = (u.seconds(su) * 5.0) as u32;
    let shift = hash(u.seed ^ tick.wrapping_mul(0x9e37_79b9));
    let (sx, sy) = ((shift & 255) as f32, ((shift >> 8) & 255) as f32);
    let strength = su.contrast_strength;
    for (row, greys) in s.grey.chunks_exact_mut(w).enumerate() {
        let y = row as f32 / 6.0 + sy;
        for (col, g) in greys.iter_mut().enumerate() {
            let n = tables.grass.smooth(col as f32 / 6.0 + sx, y);
            *g = mix(*g, (n - 0.5) * *g + 0.5, strength);
        }
    }
}

/// Random-dot kinematogram (condition 5): dots on a 3-pixel lattice; a `rdk_coherence`
/// share of the cells drifts right one cell a decision, the rest jump at random every
/// decision. One hash per cell, not per pixel.
#[inline(never)]
pub fn rdk(scene: &Scene, s: &mut Scratch) {
    let su = &scene.uniforms;
    let u = &s.uniforms;
    let (w, h) = (scene.width, scene.height);
    let (decision, seed) = (u.decisions, u.seed);
    let density = su.rdk_density * su.rdk_strength;
    for cell_y in 0..h.div_ceil(3) as u32 {
        for cell_x in 0..w.div_ceil(3) as u32 {
            let moves_together = hash3(cell_x, cell_y, seed ^ 0x51) < su.rdk_coherence;
            let key = if moves_together {
                hash(
                    (cell_y.wrapping_mul(1031))
                        .wrapping_add(((cell_x + 1024 - decision % 1024) % 1024).wrapping_mul(7))
                        .wrapping_add(seed),
                )
            } else {
                hash(
                    cell_y
                        .wrapping_mul(1031)
                        .wrapping_add(cell_x.wrapping_mul(7))
                        .wrapping_add(decision.wrapping_mul(92821))
                        .wrapping_add(seed),
                )
            };
            if ((key >> 8) as f32 / 16_777_216.0) < density {
                let grey = if key & 1 == 1 { 1.0 } else { 0.0 };
                let (c0, r0) = (cell_x as usize * 3, cell_y as usize * 3);
                for row in r0..(r0 + 3).min(h) {
                    s.grey[row * w + c0..row * w + (c0 + 3).min(w)].fill(grey);
                }
            }
        }
    }
}
