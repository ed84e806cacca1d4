//! The four perturbations of Track 1, drawn over an arena's frame: each function is the CPU
//! twin of the shader function of the same name in `shaders/render.wgsl`.

use super::frame::{sphere, Material, Tables};
use super::texture::{hash, hash3, mix};
use super::Scratch;
use crate::render::math::exp_neg;
use crate::render::prepare::Scene;
use multiversion::multiversion;

/// Clutter (condition 2): the trial's floating blobs (placed by `render::clutter`), each a
/// lit sphere drawn where it is nearer than the scene.
#[inline(never)]
pub fn clutter(scene: &Scene, s: &mut Scratch) {
    for i in 0..s.blobs.len() {
        let [x, y, z, radius] = s.blobs[i];
        if radius > 0.0 {
            sphere(
                scene,
                s,
                [x, y, z],
                radius,
                Material::Lambert(0.15 + 0.05 * i as f32),
            );
        }
    }
}

/// Fog (condition 1): the light the ray's path through the fog box scatters towards the
/// fog's grey, in puffs (2 to 3 units across by default) drifting along +z. The box's slabs in x and z depend on the
/// column alone, the slab in y on the row alone.
#[multiversion(targets("x86_64+avx2+fma"))]
pub fn fog(scene: &Scene, tables: &Tables, s: &mut Scratch) {
    let su = &scene.uniforms;
    let u = &s.uniforms;
    let (w, h) = (scene.width, scene.height);
    let eye = u.eye;
    let seconds = u.seconds(su);
    let lo: [f32; 3] = std::array::from_fn(|k| su.fog_centre[k] - su.fog_half[k]);
    let hi: [f32; 3] = std::array::from_fn(|k| su.fog_centre[k] + su.fog_half[k]);
    // The shader's slab test: (lo - eye) * (1 / dir) and (hi - eye) * (1 / dir).
    let slab = |k: usize, d: f32| {
        let inv = 1.0 / d;
        let (a, b) = ((lo[k] - eye[k]) * inv, (hi[k] - eye[k]) * inv);
        (a.min(b), a.max(b))
    };
    // Per column: where its rays enter and leave the x and z slabs (and t >= 0).
    for col in 0..w {
        let (x_near, x_far) = slab(0, s.dir_x[col]);
        let (z_near, z_far) = slab(2, s.dir_z[col]);
        s.column_near[col] = x_near.max(z_near.max(0.0));
        s.column_far[col] = x_far.min(z_far);
    }
    let extinction = su.fog_density * su.fog_strength;
    let drift = seconds * su.fog_drift;
    let (frequency, fog_grey) = (su.fog_puff_frequency, su.fog_grey);
    let (mid_x, mid_z, path) = (&mut s.row_a, &mut s.row_b, &mut s.row_c);
    for row in 0..h {
        let v = scene.row_v[row];
        let (y_near, y_far) = slab(1, v);
        let base = row * w;
        let depth = &s.depth[base..base + w];
        // Three passes over the row, so that the two without texture lookups vectorise: the
        // path through the box and its midpoint; the puff there; the light scattered.
        let pass = depth
            .iter()
            .zip(s.column_near.iter().zip(&s.column_far))
            .zip(s.dir_x.iter().zip(&s.dir_z))
            .zip(mid_x.iter_mut().zip(mid_z.iter_mut()).zip(path.iter_mut()));
        for (((&depth, (&c_near, &c_far)), (&dx, &dz)), ((mx, mz), path)) in pass {
            let t_near = c_near.max(y_near);
            let t_far = c_far.min(y_far).min(depth);
            // A ray along an axis that misses the box has infinite slab bounds: its midpoint
            // (and so its puff) would be infinite too and turn the zero path into NaN, and
            // NaN into full fog. The shader returns early there; here the midpoint is the eye.
            let t_mid = if t_far > t_near {
                0.5 * (t_near + t_far)
            } else {
                0.0
            };
            (*mx, *mz) = (eye[0] + dx * t_mid, eye[2] + dz * t_mid);
            // A ray that misses the box scatters nothing: exp(0) = 1, mix(grey, _, 0) = grey.
            *path = (t_far - t_near).max(0.0) * (dx * dx + v * v + dz * dz).sqrt();
        }
        for (mx, &mz) in mid_x.iter_mut().zip(mid_z.iter()) {
            // The puff, written over the midpoint's x.
            *mx = tables.grass.smooth(*mx * frequency, mz * frequency + drift);
        }
        let greys = s.grey[base..base + w]
            .iter_mut()
            .zip(mid_x.iter().zip(path.iter()));
        for (grey, (&puff, &path)) in greys {
            let amount = 1.0 - exp_neg(-extinction * path * (0.5 + puff));
            *grey = mix(*grey, fog_grey, amount);
        }
    }
}

/// Contrast reduction (condition 4): `out = (mod - 0.5) * image + 0.5`, `mod` the grass
/// noise mapped onto `[mod_low, mod_high]`, one texel a cell of `contrast_cell` pixels, at
/// an offset redrawn `contrast_frames_per_second` times a second (the terrain was already
/// hidden; see `ContrastConfig`).
#[multiversion(targets("x86_64+avx2+fma"))]
pub fn contrast(scene: &Scene, tables: &Tables, s: &mut Scratch) {
    let su = &scene.uniforms;
    let u = &s.uniforms;
    let w = scene.width;
    let tick = (u.seconds(su) * su.contrast_frames_per_second) as u32;
    let shift = hash(u.seed ^ tick.wrapping_mul(0x9e37_79b9));
    let (sx, sy) = ((shift & 255) as f32, ((shift >> 8) & 255) as f32);
    let strength = su.contrast_strength;
    let [low, high] = su.contrast_mod;
    let [cell_w, cell_h] = su.contrast_cell;
    // The noise coordinates of each column, once (a division per pixel cost a fifth).
    for (col, x) in s.column_near.iter_mut().enumerate() {
        *x = col as f32 / cell_w + sx;
    }
    for (row, greys) in s.grey.chunks_exact_mut(w).enumerate() {
        let y = row as f32 / cell_h + sy;
        for (g, &x) in greys.iter_mut().zip(&s.column_near) {
            let m = low + (high - low) * tables.grass.smooth(x, y);
            *g = mix(*g, (m - 0.5) * *g + 0.5, strength);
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
