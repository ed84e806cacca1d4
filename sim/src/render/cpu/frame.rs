//! One arena's frame: the scene's layers, back to front, each where it can be seen.

use super::perturb;
use super::texture::{mix, Grass};
use super::Scratch;
use crate::render::columns::COLUMN_SPANS;
use crate::render::math::floor_i32;
use crate::render::prepare::{ArenaUniforms, Scene, SceneUniforms};
use crate::Condition;
use multiversion::multiversion;

/// What every frame reads and no frame changes: the grass and the sky.
pub struct Tables {
    pub grass: Grass,
    /// Per pixel: the sky's grey (it depends on the pixel alone: the camera never pitches).
    sky: Vec<f32>,
}

impl Tables {
    /// The tables of `scene`'s lens.
    pub fn new(scene: &Scene) -> Tables {
        let (w, h) = (scene.width, scene.height);
        let mut sky = Vec::with_capacity(w * h);
        for &v in &scene.row_v {
            for &u in &scene.column_u {
                // The shader's `sky`: up = dir.y / length(dir), |dir|^2 = 1 + u^2 + v^2.
                let up = v / (1.0 + u * u + v * v).sqrt();
                sky.push(mix(0.78, 0.95, (up * 3.0).clamp(0.0, 1.0)));
            }
        }
        Tables {
            grass: Grass::new(),
            sky,
        }
    }
}

/// The shader's `lambert`.
#[inline(always)]
pub fn lambert(s: &SceneUniforms, n: [f32; 3]) -> f32 {
    let d = n[0] * s.sun[0] + n[1] * s.sun[1] + n[2] * s.sun[2];
    s.ambient + s.sun_intensity * d.max(0.0)
}

#[inline(always)]
fn pow5(x: f32) -> f32 {
    let x2 = x * x;
    x2 * x2 * x
}

/// The shader's `metal`: the target's grey where its unit normal is `n` and the unit
/// direction towards the eye `v` (Unity's Standard BRDF at metallic 1, in gamma space).
#[inline(always)]
pub fn metal(s: &SceneUniforms, n: [f32; 3], v: [f32; 3]) -> f32 {
    let dot = |a: [f32; 3], b: [f32; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let [f0, smoothness, reflected_grey, _] = s.target_material;
    let perceptual = 1.0 - smoothness;
    // Unity's floor on the roughness, so that a smoothness of 1 keeps a highlight.
    let r = (perceptual * perceptual).max(0.002);
    let nv = dot(n, v).clamp(0.0, 1.0);
    let nl = dot(n, s.sun).clamp(0.0, 1.0);
    let h = [s.sun[0] + v[0], s.sun[1] + v[1], s.sun[2] + v[2]];
    // Unity's safe normalisation (the sun straight behind the eye).
    let inv_h = 1.0 / dot(h, h).max(0.001).sqrt();
    let h = [h[0] * inv_h, h[1] * inv_h, h[2] * inv_h];
    let nh = dot(n, h).clamp(0.0, 1.0);
    let lh = dot(s.sun, h).clamp(0.0, 1.0);
    // Smith-GGX visibility times the GGX distribution times π, in one division.
    let lambda_sum = nl * (nv * (1.0 - r) + r) + nv * (nl * (1.0 - r) + r) + 1e-5;
    let r2 = r * r;
    let d = nh * nh * (r2 - 1.0) + 1.0;
    let vdp = 0.5 * r2 / (lambda_sum * (d * d + 1e-7));
    let specular = vdp.max(1e-4).sqrt() * nl;
    let fresnel = f0 + (1.0 - f0) * pow5(1.0 - lh);
    let grazing = (smoothness + 1.0).clamp(0.0, 1.0);
    let reduction = 1.0 - 0.28 * r * perceptual;
    let reflected = reduction * reflected_grey * mix(f0, grazing, pow5(1.0 - nv));
    s.sun_intensity * specular * fresnel + reflected
}

/// How a sphere is shaded.
#[derive(Clone, Copy)]
pub enum Material {
    /// Diffuse, this albedo times [`lambert`] (the clutter blobs).
    Lambert(f32),
    /// The target's [`metal`].
    Metal,
}

/// Draws the prepared arena in `scratch` into `out` (one frame, row-major).
pub fn draw(scene: &Scene, tables: &Tables, s: &mut Scratch, out: &mut [u8]) {
    let u = s.uniforms;
    let condition = u.condition;
    let hidden_terrain = condition == u32::from(Condition::Contrast.code());
    // Contrast without a ground plane (the build disables its terrain): sky everywhere, and
    // the walls reach below the horizon.
    let groundless = hidden_terrain && scene.uniforms.contrast_keeps_ground == 0.0;
    for ((dx, dz), &cu) in s
        .dir_x
        .iter_mut()
        .zip(s.dir_z.iter_mut())
        .zip(&scene.column_u)
    {
        // The shader's `column_dir`: forward + right * u, right = (-forward.z, forward.x).
        *dx = u.forward_x + -u.forward_z * cu;
        *dz = u.forward_z + u.forward_x * cu;
    }
    if groundless {
        s.grey.copy_from_slice(&tables.sky);
        s.depth.fill(scene.uniforms.far);
    } else {
        background(scene, tables, s, hidden_terrain);
    }
    walls(scene, s, groundless);
    if !hidden_terrain {
        trees(scene, s);
    }
    let target = u.target;
    sphere(scene, s, target, u.target_radius, Material::Metal);
    if condition == u32::from(Condition::Clutter.code()) {
        perturb::clutter(scene, s);
    }
    distance_fog(&scene.uniforms, s);
    if condition == u32::from(Condition::Fog.code()) {
        perturb::fog(scene, tables, s);
    } else if condition == u32::from(Condition::Contrast.code()) {
        perturb::contrast(scene, tables, s);
    } else if condition == u32::from(Condition::Rdk.code()) {
        perturb::rdk(scene, s);
    }
    to_bytes(&s.grey, out);
}

/// The shader's `distance_fog` over the frame: every pixel nearer than the far plane (the
/// sky) is mixed towards the fog's grey by its depth.
// A phase a frame calls once, out of line (profiles show its cost) and compiled for AVX2
// too (picked at run time).
#[multiversion(targets("x86_64+avx2+fma"))]
fn distance_fog(su: &SceneUniforms, s: &mut Scratch) {
    let (start, end, fog) = (
        su.distance_fog_start,
        su.distance_fog_end,
        su.distance_fog_grey,
    );
    let span = end - start;
    for (grey, &t) in s.grey.iter_mut().zip(&s.depth) {
        let keep = ((end - t) / span).clamp(0.0, 1.0);
        let fogged = mix(fog, *grey, keep);
        *grey = if t >= su.far { *grey } else { fogged };
    }
}

/// The shader's final `u32(clamp(grey, 0, 1) * 255 + 0.5)`, in a form that vectorises.
// A phase a frame calls once, out of line (profiles show its cost) and compiled for AVX2
// too (picked at run time).
#[multiversion(targets("x86_64+avx2+fma"))]
fn to_bytes(grey: &[f32], out: &mut [u8]) {
    for (o, &g) in out.iter_mut().zip(grey) {
        // max before min maps NaN to 0 (`clamp` keeps NaN); the value is then in [0.5, 255.5].
        #[allow(clippy::manual_clamp)]
        let x = g.max(0.0).min(1.0) * 255.0 + 0.5;
        // SAFETY: x is finite and within i32's range (see above).
        *o = unsafe { x.to_int_unchecked::<i32>() } as u8;
    }
}

/// The shader's `ground`: grass at the hit `(x, z)`, two octaves, the fine one faded with
/// distance. The coarse octave's texel, `floor(2 x + 97)`, is `(floor(16 x) + 776) >> 3`: one
/// floor per axis serves both.
#[inline(always)]
fn ground_grey(grass: &Grass, x: f32, z: f32, t: f32, shade: f32) -> f32 {
    let (ix, iz) = (floor_i32(x * 16.0), floor_i32(z * 16.0));
    let fine = grass.texel(ix, iz);
    let coarse = grass.texel((ix + 97 * 8) >> 3, (iz + 31 * 8) >> 3);
    let fade = (t * (1.0 / 25.0)).clamp(0.0, 1.0);
    let g = mix(fine, 0.5, fade) * 0.45 + coarse * 0.55;
    (0.30 + 0.22 * g) * shade
}

// A phase a frame calls once, out of line (profiles show its cost) and compiled for AVX2
// too (picked at run time).
#[multiversion(targets("x86_64+avx2+fma"))]
fn background(scene: &Scene, tables: &Tables, s: &mut Scratch, hidden_terrain: bool) {
    let su = &scene.uniforms;
    let u = &s.uniforms;
    let (w, h) = (scene.width, scene.height);
    let [ex, ey, ez] = u.eye;
    let flat_shade = su.ambient + su.sun_intensity * su.sun[1].max(0.0);
    let grass = &tables.grass;
    // Each column's band (see `terrain.rs`), out of the heads once.
    for ((first, end), head) in s
        .band_first
        .iter_mut()
        .zip(s.band_end.iter_mut())
        .zip(&s.heads)
    {
        (*first, *end) = (head.ground_rows & 0xff, head.ground_rows >> 8);
    }
    // Rows above every column's band are all sky; rows below every band all flat ground.
    let sky_rows = s.band_first.iter().copied().min().unwrap_or(0) as usize;
    let flat_rows = s.band_end.iter().copied().max().unwrap_or(0) as usize;
    for row in 0..h {
        let v = scene.row_v[row];
        let t_flat = -ey / v;
        let r = row as u32;
        let base = row * w;
        if row < sky_rows {
            s.grey[base..base + w].copy_from_slice(&tables.sky[base..base + w]);
            s.depth[base..base + w].fill(su.far);
            continue;
        }
        if row >= flat_rows {
            // One distance for the whole row.
            s.depth[base..base + w].fill(t_flat);
            let pixels = s.grey[base..base + w]
                .iter_mut()
                .zip(s.dir_x.iter().zip(&s.dir_z));
            for (grey, (&dx, &dz)) in pixels {
                *grey = if hidden_terrain {
                    0.5
                } else {
                    ground_grey(
                        grass,
                        ex + dx * t_flat,
                        ez + dz * t_flat,
                        t_flat,
                        flat_shade,
                    )
                };
            }
            continue;
        }
        let pixels = s.grey[base..base + w]
            .iter_mut()
            .zip(&mut s.depth[base..base + w])
            .zip(&s.ground[base..base + w])
            .zip(&tables.sky[base..base + w])
            .zip(s.band_first.iter().zip(&s.band_end))
            .zip(s.dir_x.iter().zip(&s.dir_z));
        // One pass, branching per pixel: measured against three passes that vectorise all but
        // the texture lookups (as `perturb::fog` does), this one ran faster (callgrind: 642k
        // against 799k instructions a frame for the whole background).
        for (((((grey, depth), &word), &sky), (&first, &end)), (&dx, &dz)) in pixels {
            let (t, shade) = if r >= end {
                (t_flat, flat_shade)
            } else if r >= first && word != 0 {
                (ground_distance(word), (word >> 16) as f32 * (1.0 / 128.0))
            } else {
                *grey = sky;
                *depth = su.far;
                continue;
            };
            *depth = t;
            *grey = if hidden_terrain {
                0.5
            } else {
                ground_grey(grass, ex + dx * t, ez + dz * t, t, shade)
            };
        }
    }
}

/// The distance half of a ground word (`terrain::encode`): an f16 that is always a positive
/// normal number (at least 1e-3, at most the march's end), so its bits widen to an f32's by a
/// shift and a re-biased exponent.
#[inline(always)]
fn ground_distance(word: u32) -> f32 {
    f32::from_bits(((word & 0x7fff) << 13) + ((127 - 15) << 23))
}

/// The continuous row at which rays of vertical component `v` pass.
#[inline(always)]
fn row_of(su: &SceneUniforms, v: f32, height: usize) -> f32 {
    (1.0 - v / su.tan_v) * 0.5 * height as f32 - 0.5
}

/// The far walls, a row at a time: each pixel between the rows where some column's ray can
/// meet its wall, tested exactly (the wall between its foot and its top, nearer than what the
/// pixel saw), so that a row's columns are drawn as vectors. `bottomless` walls reach below
/// the ground (the shader's `walls_hit` with `wall_floor` below every ray).
// A phase a frame calls once, out of line (profiles show its cost) and compiled for AVX2
// too (picked at run time).
#[multiversion(targets("x86_64+avx2+fma"))]
fn walls(scene: &Scene, s: &mut Scratch, bottomless: bool) {
    let su = &scene.uniforms;
    let ey = s.uniforms.eye[1];
    let (w, h) = (scene.width, scene.height);
    let floor = if bottomless { f32::MIN } else { 0.0 };
    let (mut first, mut end) = (h, 0);
    for ((t, grey), head) in s.wall_t.iter_mut().zip(&mut s.wall_grey).zip(&s.heads) {
        (*t, *grey) = (head.wall_t, head.wall_grey);
        // Rows from the wall's top to its foot, a row of margin each side.
        let top = row_of(su, (su.wall_height - ey) / head.wall_t, h);
        first = first.min((floor_i32(top) - 1).clamp(0, h as i32) as usize);
        end = end.max(if bottomless {
            h
        } else {
            let foot = row_of(su, -ey / head.wall_t, h);
            (floor_i32(foot) + 2).clamp(0, h as i32) as usize
        });
    }
    for row in first..end {
        let v = scene.row_v[row];
        let base = row * w;
        let pixels = s.depth[base..base + w]
            .iter_mut()
            .zip(&mut s.grey[base..base + w])
            .zip(s.wall_t.iter().zip(&s.wall_grey));
        for ((depth, grey), (&t, &wall_grey)) in pixels {
            let y = ey + t * v;
            let hit = t < *depth && y >= floor && y <= su.wall_height;
            *depth = if hit { t } else { *depth };
            *grey = if hit { wall_grey } else { *grey };
        }
    }
}

/// The trees' spans, a column at a time, the depth stepped linearly down each span.
// A phase a frame calls once, out of line (profiles show its cost) and compiled for AVX2
// too (picked at run time).
#[multiversion(targets("x86_64+avx2+fma"))]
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
        let q = [
            (c - radius) / near,
            (c - radius) / far,
            (c + radius) / near,
            (c + radius) / far,
        ];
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

/// A lit sphere (the target, a clutter blob) wherever it is nearer than what a pixel saw;
/// its grey is `albedo` times the light at the hit (the shader's `sphere_t` and `lambert`).
// A phase a frame calls once, out of line (profiles show its cost) and compiled for AVX2
// too (picked at run time).
#[multiversion(targets("x86_64+avx2+fma"))]
pub fn sphere(scene: &Scene, s: &mut Scratch, centre: [f32; 3], radius: f32, material: Material) {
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
    // Along a row, dir = F + R u + (0, v, 0), F = forward, R = right: the discriminant of the
    // ray-sphere equation is a quadratic in u, so each row's hits lie between two columns.
    let (fx, fz) = (u.forward_x, u.forward_z);
    let b_forward = oc[0] * fx + oc[2] * fz;
    let b_right = -oc[0] * fz + oc[2] * fx;
    let c = oc[0] * oc[0] + oc[1] * oc[1] + oc[2] * oc[2] - radius * radius;
    let qa = b_right * b_right - c;
    let col_of = |x: f32| (x / su.tan_h + 1.0) * 0.5 * w as f32 - 0.5;
    for row in rows {
        let v = scene.row_v[row];
        let mut row_cols = cols.clone();
        if c > 0.0 && qa < 0.0 {
            let b0 = b_forward + v * oc[1];
            let a0 = 1.0 + v * v;
            let (qb, qc) = (b0 * b_right, b0 * b0 - a0 * c);
            let q = qb * qb - qa * qc;
            if q < 0.0 {
                continue;
            }
            let root = q.sqrt();
            // qa < 0: the hits lie between the roots; a column of margin each side.
            let (u0, u1) = ((-qb + root) / qa, (-qb - root) / qa);
            let c0 = (floor_i32(col_of(u0)) - 1).max(cols.start as i32);
            let c1 = (floor_i32(col_of(u1)) + 2).min(cols.end as i32);
            if c0 >= c1 {
                continue;
            }
            row_cols = c0 as usize..c1 as usize;
        }
        // The shader's `sphere_t` and shading for every pixel of the interval, without a
        // branch (a miss keeps the pixel), so that the interval is drawn as vectors; one loop
        // per material, so that neither carries the other's branch.
        let (c0, c1) = (row_cols.start, row_cols.end);
        let base = row * w;
        let pixels = Interval {
            depth: &mut s.depth[base + c0..base + c1],
            grey: &mut s.grey[base + c0..base + c1],
            dir_x: &s.dir_x[c0..c1],
            dir_z: &s.dir_z[c0..c1],
            v,
            oc,
            radius,
            near: su.near,
        };
        match material {
            Material::Lambert(albedo) => pixels.shade(|n, _, _| albedo * lambert(su, n)),
            Material::Metal => pixels.shade(|n, dir, a| {
                let inv_len = 1.0 / a.sqrt();
                metal(
                    su,
                    n,
                    [-dir[0] * inv_len, -dir[1] * inv_len, -dir[2] * inv_len],
                )
            }),
        }
    }
}

/// One row's interval of pixels a sphere may cover.
struct Interval<'a> {
    depth: &'a mut [f32],
    grey: &'a mut [f32],
    dir_x: &'a [f32],
    dir_z: &'a [f32],
    /// The row's vertical ray component.
    v: f32,
    /// Eye minus the sphere's centre.
    oc: [f32; 3],
    radius: f32,
    near: f32,
}

impl Interval<'_> {
    /// Draws the sphere where its ray hits are nearer than what the pixels saw, its grey
    /// `shade(normal, ray direction, |direction|²)`.
    #[inline(always)]
    fn shade(self, shade: impl Fn([f32; 3], [f32; 3], f32) -> f32) {
        let (oc, v) = (self.oc, self.v);
        let (r2, inv) = (self.radius * self.radius, 1.0 / self.radius);
        let pixels = self
            .depth
            .iter_mut()
            .zip(self.grey.iter_mut())
            .zip(self.dir_x.iter().zip(self.dir_z));
        for ((depth, grey), (&dx, &dz)) in pixels {
            let a = dx * dx + v * v + dz * dz;
            let b = oc[0] * dx + oc[1] * v + oc[2] * dz;
            let c = oc[0] * oc[0] + oc[1] * oc[1] + oc[2] * oc[2] - r2;
            let disc = b * b - a * c;
            let t = (-b - disc.max(0.0).sqrt()) / a;
            let hit = disc >= 0.0 && t >= self.near && t < *depth;
            // The hit lies on the sphere: its offset from the centre has length `radius`
            // (the shader normalises; the two agree to float rounding).
            let n = [
                (oc[0] + dx * t) * inv,
                (oc[1] + v * t) * inv,
                (oc[2] + dz * t) * inv,
            ];
            let shaded = shade(n, [dx, v, dz], a);
            *depth = if hit { t } else { *depth };
            *grey = if hit { shaded } else { *grey };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bytemuck::Zeroable;

    /// Unity's Standard BRDF worked by hand for `targetnew.mat` (metallic 1, grey 0.5,
    /// smoothness 0.388; roughness 0.612² = 0.3745, the reflection reduced by
    /// 1 − 0.28 · 0.3745 · 0.612 = 0.9358) under a sun of 0.8.
    #[test]
    fn the_metal_is_unitys_standard_brdf_at_metallic_one() {
        let mut s = SceneUniforms::zeroed();
        s.sun_intensity = 0.8;
        s.target_material = [0.5, 0.388, 0.72, 0.0];
        let close =
            |got: f32, want: f32| assert!((got - want).abs() < 1e-4, "{got} against {want}");
        // Facing the eye, the sun at 90 degrees: no highlight, the reflection at F0.
        s.sun = [0.0, 1.0, 0.0];
        close(
            metal(&s, [1.0, 0.0, 0.0], [1.0, 0.0, 0.0]),
            0.9358 * 0.72 * 0.5,
        );
        // At grazing the reflection rises to 1 (Schlick's term at nv = 0).
        close(metal(&s, [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]), 0.9358 * 0.72);
        // Sun, eye and normal aligned: V = 1/4, D = 1/(π r²), sqrt(V D π) = 1.335 in gamma
        // space, times the sun and F0.
        close(
            metal(&s, [0.0, 1.0, 0.0], [0.0, 1.0, 0.0]),
            0.8 * 1.33497 * 0.5 + 0.9358 * 0.72 * 0.5,
        );
        // Off the peak (nv 0.643, nl 0.926, nh 0.959, lh 0.818): Unity's functions written
        // out in f64 give 0.74578.
        let (sin, cos) = (
            |deg: f32| deg.to_radians().sin(),
            |deg: f32| deg.to_radians().cos(),
        );
        let sun = [-sin(20.0), cos(20.0), sin(10.0)];
        let len = (sun[0] * sun[0] + sun[1] * sun[1] + sun[2] * sun[2]).sqrt();
        s.sun = [sun[0] / len, sun[1] / len, sun[2] / len];
        close(
            metal(&s, [0.0, 1.0, 0.0], [sin(50.0), cos(50.0), 0.0]),
            0.74578,
        );
    }
}
