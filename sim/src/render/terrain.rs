//! The relief as each pixel sees it, built on the CPU a pixel column at a time.
//!
//! All rays of a column lie in one vertical plane, so the ground they can hit is the relief's
//! profile along that plane (the voxel-space idea). Each row's hit lies no nearer than the hit
//! of the row below it, so one front-to-back march along the profile serves the whole column:
//! rows are handed out from the bottom up as the march passes under them, O(samples + rows).
//! The crossing between two samples is found by linear interpolation, exact on flat ground.
//!
//! Eight columns are marched together, one a SIMD lane (`GROUP`): each lane keeps its own
//! distances and rows, but every lane takes one sample a step, so the waves of all eight
//! advance as vectors (the march cost 579k instructions a frame one column at a time, 451k
//! in lanes).
//!
//! Samples are an eighth of an octave apart (0.25 to 0.5, 0.5 to 1, ... up to 512 units),
//! so far hills, a row or less high, cost few samples. Every wave's phase advances by a
//! rotation (a complex multiplication), so a sample calls no trigonometric function. Rows
//! that meet the ground inside the flat clearing round the origin are solved in closed form.
//!
//! Output: per column, the rows that see the flat plane in the clearing (the shader solves
//! those itself) and the band of rows above them that see relief or far ground; per pixel of
//! that band only, the distance parameter of the hit as an f16 (low half) and the Lambert
//! shade times 128 (bits 16 to 23). Pixels outside the band are left as they are.

use glam::{Vec2, Vec3};
use multiversion::multiversion;

use super::columns::{ColumnHead, ColumnView};
use super::math::{round_positive, sin_cos};
use crate::scene::{Relief, RELIEF_WAVES};

/// Samples per doubling of the distance.
pub const SAMPLES_PER_OCTAVE: usize = 8;
/// Distance of the first sample.
pub const FIRST_SAMPLE: f32 = 0.25;
/// Farthest sample: hills beyond are under a row high.
pub const FAR: f32 = 512.0;
/// Shade is stored times this, in 8 bits.
pub const SHADE_SCALE: f32 = 128.0;

/// Packs a ground hit as the shader reads it.
pub fn encode(t: f32, shade: f32) -> u32 {
    let t = u32::from(half::f16::from_f32(t.max(1e-3)).to_bits());
    let shade = round_positive((shade * SHADE_SCALE).max(0.0)).min(255.0) as u32;
    t | shade << 16
}

/// Unpacks a ground hit: distance parameter and shade, or `None` where no ground is seen.
#[cfg(test)]
pub fn decode(word: u32) -> Option<(f32, f32)> {
    (word != 0).then(|| {
        (
            half::f16::from_bits(word as u16).to_f32(),
            ((word >> 16) & 0xff) as f32 / SHADE_SCALE,
        )
    })
}

/// The relief's constants, per wave.
struct WaveSet {
    /// Half of each amplitude (height = sum of half amplitude times (sin + 1)).
    half_amplitude: [f32; RELIEF_WAVES],
    /// Sum of the half amplitudes.
    base: f32,
    /// Wave vectors, x and z, times the half amplitude (the gradient's terms).
    grad_x: [f32; RELIEF_WAVES],
    grad_z: [f32; RELIEF_WAVES],
}

impl WaveSet {
    fn new(relief: &Relief) -> WaveSet {
        let mut w = WaveSet {
            half_amplitude: [0.0; RELIEF_WAVES],
            base: 0.0,
            grad_x: [0.0; RELIEF_WAVES],
            grad_z: [0.0; RELIEF_WAVES],
        };
        for i in 0..RELIEF_WAVES {
            let half = 0.5 * relief.amplitudes[i];
            w.half_amplitude[i] = half;
            w.base += half;
            w.grad_x[i] = relief.wave_vectors[i].x * half;
            w.grad_z[i] = relief.wave_vectors[i].y * half;
        }
        w
    }
}

/// Where the horizontal ray `eye + t d2` leaves the disc of `radius` round the origin, for an
/// eye inside it.
fn flat_exit(eye: Vec2, d2: Vec2, radius: f32) -> f32 {
    let (a, b, c) = (
        d2.length_squared(),
        eye.dot(d2),
        eye.length_squared() - radius * radius,
    );
    (-b + (b * b - a * c).max(0.0).sqrt()) / a
}

/// Columns marched together, one a lane: every lane takes a sample each step (its own
/// distances, the same count), so the waves of eight columns advance as vectors.
const GROUP: usize = 8;

/// The waves along `GROUP` columns' rays, wave-major: `sin[w][lane]`.
struct LaneWaves {
    sin: [[f32; GROUP]; RELIEF_WAVES],
    cos: [[f32; GROUP]; RELIEF_WAVES],
    step_sin: [[f32; GROUP]; RELIEF_WAVES],
    step_cos: [[f32; GROUP]; RELIEF_WAVES],
}

impl LaneWaves {
    #[inline(always)]
    fn advance(&mut self) {
        for w in 0..RELIEF_WAVES {
            let (s, c) = (self.sin[w], self.cos[w]);
            let (ss, sc) = (&self.step_sin[w], &self.step_cos[w]);
            for l in 0..GROUP {
                self.sin[w][l] = s[l] * sc[l] + c[l] * ss[l];
                self.cos[w][l] = c[l] * sc[l] - s[l] * ss[l];
            }
        }
    }

    fn double_step(&mut self) {
        for w in 0..RELIEF_WAVES {
            for l in 0..GROUP {
                let (s, c) = (self.step_sin[w][l], self.step_cos[w][l]);
                self.step_sin[w][l] = 2.0 * s * c;
                self.step_cos[w][l] = c * c - s * s;
            }
        }
    }
}

/// Fills one arena's ground words (`height x width`, row-major) for the view, and each
/// column's `ground_rows`; `heads` give each column's wall distance, beyond which no ground
/// is seen. Returns the rows any column's band covers: only those words were written.
// Lanes are indexed alike across several arrays: index loops say so plainest.
#[allow(clippy::needless_range_loop)]
#[multiversion(targets("x86_64+avx2+fma"))]
pub fn build(
    relief: &Relief,
    view: &ColumnView,
    heads: &mut [ColumnHead],
    out: &mut [u32],
) -> std::ops::Range<usize> {
    let width = view.column_u.len();
    let rows = view.height as usize;
    debug_assert_eq!(out.len(), width * rows);
    let peak: f32 = relief.amplitudes.iter().sum();
    let set = WaveSet::new(relief);
    let eye2 = Vec2::new(view.eye.x, view.eye.z);
    let ground_under_eye = relief.height_at(eye2.x, eye2.y);
    // Each row's rise per unit of t, from the scene's table: computing it (a division) per
    // row and column was half the cost of this function.
    let slopes = view.row_v;
    debug_assert_eq!(slopes.len(), rows);
    let slope = |row: usize| slopes[row];
    let shade = |grad: Vec2| {
        let n = Vec3::new(-grad.x, 1.0, -grad.y).normalize();
        view.light.ambient + view.light.intensity * n.dot(view.light.sun).max(0.0)
    };
    let flat_shade = shade(Vec2::ZERO);
    let fade_span = (relief.full_radius - relief.flat_radius).max(f32::EPSILON);
    let mut written = rows..0;

    for first_column in (0..width).step_by(GROUP) {
        let lanes = (width - first_column).min(GROUP);
        // Per lane: the column's ray, where it ends, the next row to resolve from the bottom
        // up and its slope, the previous sample and the step. Lanes past the last column
        // start done.
        let mut d2 = [Vec2::ZERO; GROUP];
        let mut t_end = [0.0f32; GROUP];
        let mut row = [-1isize; GROUP];
        let mut v = [0.0f32; GROUP];
        let mut flat_from = [0u32; GROUP];
        let (mut t_a, mut h_a) = ([0.0f32; GROUP], [0.0f32; GROUP]);
        let (mut t_b, mut dt) = ([0.0f32; GROUP], [0.0f32; GROUP]);
        let mut done = [true; GROUP];
        let mut waves = LaneWaves {
            sin: [[0.0; GROUP]; RELIEF_WAVES],
            cos: [[1.0; GROUP]; RELIEF_WAVES],
            step_sin: [[0.0; GROUP]; RELIEF_WAVES],
            step_cos: [[1.0; GROUP]; RELIEF_WAVES],
        };
        for l in 0..lanes {
            let column = first_column + l;
            d2[l] = view.forward + view.right * view.column_u[column];
            t_end[l] = heads[column].wall_t.min(FAR);
            row[l] = rows as isize - 1;
            v[l] = slope(rows - 1);
            // Inside the flat clearing the ground is the plane y = 0: rows that meet it
            // before the ray leaves the clearing need no march.
            let t_flat_end = if ground_under_eye == 0.0 {
                flat_exit(eye2, d2[l], relief.flat_radius).min(t_end[l])
            } else {
                0.0
            };
            // The rows whose rays meet the plane within the clearing, -eye.y / v <=
            // t_flat_end with v < 0, are the bottom ones (v falls from row to row): found by
            // bisection.
            let v_flat = -view.eye.y / t_flat_end;
            let first_flat = slopes[..rows].partition_point(|&v| !(v < 0.0 && v <= v_flat));
            if first_flat < rows {
                row[l] = first_flat as isize - 1;
                v[l] = slope(row[l].max(0) as usize);
            }
            flat_from[l] = (row[l] + 1) as u32;
            // The previous sample: the clearing's edge, or the ground under the eye.
            (t_a[l], h_a[l]) = if t_flat_end > 0.0 {
                (t_flat_end, 0.0)
            } else {
                (0.0, ground_under_eye)
            };
            dt[l] = t_a[l].max(FIRST_SAMPLE) / SAMPLES_PER_OCTAVE as f32;
            t_b[l] = t_a[l] + dt[l];
            done[l] = row[l] < 0;
            // The waves' phases at the first sample, and their rotation of one step.
            let p = eye2 + d2[l] * t_b[l].min(t_end[l]);
            for w in 0..RELIEF_WAVES {
                let k = relief.wave_vectors[w];
                (waves.sin[w][l], waves.cos[w][l]) = sin_cos(k.dot(p) + relief.phases[w]);
                (waves.step_sin[w][l], waves.step_cos[w][l]) = sin_cos(k.dot(d2[l]) * dt[l]);
            }
        }
        let mut in_octave = 0;
        while done.iter().any(|d| !d) {
            // Every lane's sample: its distance, the fade there and the relief's height.
            let mut t = [0.0f32; GROUP];
            let mut fade = [0.0f32; GROUP];
            let mut h_b = [set.base; GROUP];
            for l in 0..GROUP {
                t[l] = t_b[l].min(t_end[l]);
                let p = eye2 + d2[l] * t[l];
                // `Relief::fade_at`: a smoothstep from the flat radius to the full one, with
                // no branch, so that the lanes compute it as one vector.
                let x = ((p.length() - relief.flat_radius) / fade_span).clamp(0.0, 1.0);
                fade[l] = x * x * (3.0 - 2.0 * x);
            }
            for w in 0..RELIEF_WAVES {
                for l in 0..GROUP {
                    h_b[l] += set.half_amplitude[w] * waves.sin[w][l];
                }
            }
            for l in 0..GROUP {
                h_b[l] *= fade[l];
            }
            for l in 0..lanes {
                if done[l] {
                    continue;
                }
                let column = first_column + l;
                // Hand out every row whose ray passes under this sample.
                while row[l] >= 0 {
                    let y_b = view.eye.y + t[l] * v[l];
                    if h_b[l] < y_b {
                        break;
                    }
                    let g_a = h_a[l] - (view.eye.y + t_a[l] * v[l]);
                    let g_b = h_b[l] - y_b;
                    let alpha = if g_a < g_b { g_a / (g_a - g_b) } else { 1.0 };
                    let t_hit = t_a[l] + alpha.clamp(0.0, 1.0) * (t[l] - t_a[l]);
                    let (mut gx, mut gz) = (0.0, 0.0);
                    for w in 0..RELIEF_WAVES {
                        gx += set.grad_x[w] * waves.cos[w][l];
                        gz += set.grad_z[w] * waves.cos[w][l];
                    }
                    let s = shade(Vec2::new(gx, gz) * fade[l]);
                    out[row[l] as usize * width + column] = encode(t_hit, s);
                    row[l] -= 1;
                    if row[l] >= 0 {
                        v[l] = slope(row[l] as usize);
                    }
                }
                // Rows from here up climb away above the highest hill, or the wall ends the
                // column.
                if row[l] < 0
                    || t[l] >= t_end[l]
                    || (v[l] >= 0.0 && view.eye.y + t[l] * v[l] > peak)
                {
                    done[l] = true;
                    continue;
                }
                (t_a[l], h_a[l]) = (t[l], h_b[l]);
            }
            for l in 0..GROUP {
                t_b[l] += dt[l];
            }
            waves.advance();
            in_octave += 1;
            if in_octave == SAMPLES_PER_OCTAVE {
                in_octave = 0;
                for d in &mut dt {
                    *d *= 2.0;
                }
                waves.double_step();
            }
        }
        for l in 0..lanes {
            let column = first_column + l;
            let mut r = row[l];
            // Rows below the horizon that reached no sample see ground at the end of the
            // march; rows above it see sky or wall.
            while r >= 0 && slope(r as usize) < 0.0 {
                out[r as usize * width + column] = encode(t_end[l], flat_shade);
                r -= 1;
            }
            heads[column].ground_rows = (r + 1) as u32 | flat_from[l] << 8;
            written = written.start.min((r + 1) as usize)..written.end.max(flat_from[l] as usize);
        }
    }
    if written.is_empty() {
        0..0
    } else {
        written
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::columns::tests::{column_u, row_v};
    use crate::render::columns::Light;
    use bytemuck::Zeroable;

    fn view<'a>(column_u: &'a [f32], row_v: &'a [f32], eye: Vec3) -> ColumnView<'a> {
        ColumnView {
            eye,
            forward: Vec2::X,
            right: Vec2::Y,
            tan_h: 0.53,
            tan_v: 0.294,
            near: 0.3,
            height: 86,
            column_u,
            row_v,
            walls: [-2000.0, 2000.0, -2000.0, 2000.0],
            light: Light {
                sun: Vec3::new(0.3, 0.9, 0.3).normalize(),
                intensity: 0.8,
                ambient: 0.45,
            },
        }
    }

    /// A pixel's ground as the shader reads it.
    fn ground(
        v: &ColumnView,
        heads: &[ColumnHead],
        out: &[u32],
        row: usize,
        column: usize,
    ) -> Option<(f32, f32)> {
        let (first, end) = (
            heads[column].ground_rows & 0xff,
            heads[column].ground_rows >> 8,
        );
        let slope = (1.0 - (row as f32 + 0.5) / 86.0 * 2.0) * v.tan_v;
        if row as u32 >= end {
            Some((-v.eye.y / slope, 0.45 + 0.8 * v.light.sun.y))
        } else if row as u32 >= first {
            decode(out[row * 155 + column])
        } else {
            None
        }
    }

    fn heads(t: f32) -> Vec<ColumnHead> {
        let mut h = vec![ColumnHead::zeroed(); 155];
        for head in &mut h {
            head.wall_t = t;
        }
        h
    }

    fn flat() -> Relief {
        Relief {
            wave_vectors: [Vec2::X; RELIEF_WAVES],
            phases: [0.0; RELIEF_WAVES],
            amplitudes: [0.0; RELIEF_WAVES],
            flat_radius: 15.0,
            full_radius: 45.0,
        }
    }

    /// One wave along x, 2 high, flat within `flat_radius` and full beyond `full_radius`.
    fn hills(flat_radius: f32, full_radius: f32) -> Relief {
        let mut amplitudes = [0.0; RELIEF_WAVES];
        amplitudes[0] = 2.0;
        let mut wave_vectors = [Vec2::X; RELIEF_WAVES];
        wave_vectors[0] = Vec2::new(std::f32::consts::TAU / 40.0, 0.0);
        Relief {
            wave_vectors,
            phases: [0.0; RELIEF_WAVES],
            amplitudes,
            flat_radius,
            full_radius,
        }
    }

    /// The first hit along a row's ray, by fine brute-force marching of the height function.
    fn brute_force(relief: &Relief, eye: Vec3, d2: Vec2, v: f32) -> Option<f32> {
        let mut t = 0.0;
        while t < FAR {
            let p = Vec2::new(eye.x, eye.z) + d2 * t;
            if relief.height_at(p.x, p.y) >= eye.y + v * t {
                return Some(t);
            }
            t += 0.005 * t.max(1.0);
        }
        None
    }

    #[test]
    fn flat_ground_is_hit_exactly_below_the_horizon_and_never_above() {
        let (u, r) = (column_u(), row_v());
        let v = view(&u, &r, Vec3::new(0.0, 0.5, 0.0));
        let mut out = vec![0u32; 86 * 155];
        let mut h = heads(1e9);
        build(&flat(), &v, &mut h, &mut out);
        for row in 0..86 {
            let slope = (1.0 - (row as f32 + 0.5) / 86.0 * 2.0) * 0.294;
            let got = ground(&v, &h, &out, row, 77);
            if slope < 0.0 {
                let (t, shade) = got.expect("ground below the horizon");
                let exact = (-0.5 / slope).min(FAR);
                assert!(
                    (t - exact).abs() <= 2e-3 * exact,
                    "row {row}: {t} vs {exact}"
                );
                assert!((shade - (0.45 + 0.8 * v.light.sun.y)).abs() < 0.01);
            } else {
                assert_eq!(got, None, "row {row} above the horizon");
            }
        }
    }

    #[test]
    fn hills_are_hit_where_a_fine_march_finds_them() {
        // Hills everywhere (the march from the eye), and round a flat clearing the eye stands
        // in (rows solved in closed form, then the march from the clearing's edge).
        for (relief, eye_x) in [(hills(0.0, 0.0), 3.0), (hills(8.0, 20.0), 3.0)] {
            hills_match_a_fine_march(&relief, eye_x);
        }
    }

    fn hills_match_a_fine_march(relief: &Relief, eye_x: f32) {
        let (u, r) = (column_u(), row_v());
        let eye = Vec3::new(eye_x, relief.height_at(eye_x, 0.0) + 0.5, 0.0);
        let v = view(&u, &r, eye);
        let mut out = vec![0u32; 86 * 155];
        let mut h = heads(1e9);
        build(relief, &v, &mut h, &mut out);
        let mut above_horizon_hits = 0;
        for column in [0, 40, 77, 120, 154] {
            let d2 = v.forward + v.right * u[column];
            for row in 0..86 {
                let slope = (1.0 - (row as f32 + 0.5) / 86.0 * 2.0) * 0.294;
                let got = ground(&v, &h, &out, row, column).map(|(t, _)| t);
                let want = brute_force(relief, eye, d2, slope);
                match (got, want) {
                    (Some(t), Some(w)) => {
                        // Samples are 1/8 of an octave apart; hits agree within a step.
                        assert!(
                            (t - w).abs() <= 0.13 * w + 0.05,
                            "{column}/{row}: {t} vs {w}"
                        );
                        above_horizon_hits += usize::from(slope > 0.0);
                    }
                    (None, None) => {}
                    (got, want) => {
                        // Grazing rays may differ at the crest; only near the horizon.
                        assert!(slope.abs() < 0.02, "{column}/{row}: {got:?} vs {want:?}");
                    }
                }
            }
        }
        // The hills rise above the eye: some rows above the horizon see ground.
        assert!(above_horizon_hits > 0);
    }

    #[test]
    fn a_near_wall_ends_the_ground() {
        let (u, r) = (column_u(), row_v());
        let v = view(&u, &r, Vec3::new(0.0, 0.5, 0.0));
        let mut out = vec![0u32; 86 * 155];
        let mut h = heads(5.0);
        build(&flat(), &v, &mut h, &mut out);
        let ts: Vec<f32> = (0..86)
            .filter_map(|row| ground(&v, &h, &out, row, 77).map(|(t, _)| t))
            .collect();
        assert!(ts.iter().all(|&t| t <= 5.0 + 1e-2), "{ts:?}");
    }

    #[test]
    fn encoding_round_trips() {
        let (t, s) = decode(encode(12.5, 1.1)).unwrap();
        assert!((t - 12.5).abs() < 0.01 && (s - 1.1).abs() < 0.01);
        assert_eq!(decode(0), None);
    }
}
