//! The per-column tree spans, built on the CPU.
//!
//! The camera never pitches or rolls, so all rays of a pixel column lie in one vertical plane.
//! A trunk (a vertical cylinder) meets that plane at one distance for every row, and a conical
//! crown meets it in a region bounded by its apex line and its base: so each tree a column's
//! plane cuts becomes up to three *spans*, a range of rows with a depth (linear from its first
//! row to its last) and a grey level. The shader's pixels only pick the nearest span covering
//! their row, against ground, target and sky.
//!
//! Trunks are exact (depth, outline and Lambert shading); crowns are exact in outline at the
//! apex line and base, with depth interpolated in between and shading constant along a
//! column, as a cone's is along its generators. Measured at N = 64 on lavapipe: exact
//! per-pixel cone intersection cost 37% of a frame.

use bytemuck::{Pod, Zeroable};
use glam::{Vec2, Vec3};
use multiversion::multiversion;

use super::math::{ceil_i32, floor_i32, round_positive};

/// Spans one pixel column holds, nearest trees first (`COLUMN_SPANS` in the shader).
pub const COLUMN_SPANS: usize = 16;

/// The shader's `ColumnHead`: what a pixel column ends on and how many spans it holds.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
pub struct ColumnHead {
    /// Distance parameter of the wall the column ends on.
    pub wall_t: f32,
    /// Spans in use.
    pub count: u32,
    /// Grey of the wall the column ends on.
    pub wall_grey: f32,
    /// The rows whose ground comes from the per-pixel ground words: first | end << 8
    /// (rows from `end` down see the flat plane y = 0; see `terrain.rs`).
    pub ground_rows: u32,
}

/// One span: depth at its first row and depth change a row (two f16, as WGSL's
/// `unpack2x16float` reads them), then first row | last row << 8 | grey << 16. Half floats
/// keep 0.05% of a depth, far finer than any two surfaces here are apart, and halve the loads
/// a pixel makes per span.
pub type Span = [u32; 2];

/// One arena's columns as the shader reads them: a head per column, and the spans laid out
/// span-major (`spans[i * width + column]` is span `i` of `column`), so that the SIMD lanes of
/// a row, which shade neighbouring columns, read neighbouring memory.
pub struct ArenaColumns<'a> {
    /// One head per pixel column.
    pub heads: &'a mut [ColumnHead],
    /// `COLUMN_SPANS` times the column count.
    pub spans: &'a mut [Span],
}

/// A tree as culling and span building see it.
#[derive(Clone, Copy, Debug)]
pub struct TreeShape {
    /// Centre of the trunk, on the ground plane.
    pub centre: Vec2,
    /// Largest horizontal radius (crown or trunk).
    pub reach: f32,
    /// Trunk radius.
    pub trunk_radius: f32,
    /// Height of the trunk's top.
    pub trunk_top: f32,
    /// Height of the crown's base.
    pub crown_base: f32,
    /// Radius of the crown's base.
    pub crown_radius: f32,
    /// Height of the crown's apex.
    pub apex: f32,
    /// Grey tint in [0, 1], so that neighbours do not merge into one silhouette.
    pub tint: f32,
}

/// Sun and sky light, as the shader uses them.
#[derive(Clone, Copy, Debug)]
pub struct Light {
    /// Unit direction towards the sun.
    pub sun: Vec3,
    /// Sun intensity.
    pub intensity: f32,
    /// Ambient light.
    pub ambient: f32,
}

impl Light {
    fn lambert(&self, n: Vec3) -> f32 {
        self.ambient + self.intensity * n.dot(self.sun).max(0.0)
    }
}

/// What one arena's columns depend on.
pub struct ColumnView<'a> {
    /// The eye.
    pub eye: Vec3,
    /// Forward on the ground plane.
    pub forward: Vec2,
    /// Right-hand direction on the ground plane.
    pub right: Vec2,
    /// tan of half the horizontal field of view.
    pub tan_h: f32,
    /// tan of half the vertical field of view.
    pub tan_v: f32,
    /// Near plane.
    pub near: f32,
    /// Frame height in rows.
    pub height: u32,
    /// Per column: its horizontal offset (ndc_x times `tan_h`).
    pub column_u: &'a [f32],
    /// Per row: its vertical offset (ndc_y times `tan_v`), the rise of its rays per unit of
    /// forward distance.
    pub row_v: &'a [f32],
    /// Walls: min x, max x, min z, max z.
    pub walls: [f32; 4],
    /// The light.
    pub light: Light,
}

impl ColumnView<'_> {
    /// The continuous row at which a point `rise` above the eye, at distance parameter `t`,
    /// is seen (row r covers [r - 0.5, r + 0.5]).
    fn row_of(&self, rise: f32, t: f32) -> f32 {
        (1.0 - rise / (t * self.tan_v)) * 0.5 * self.height as f32 - 0.5
    }
}

#[allow(clippy::too_many_arguments)]
fn push(
    out: &mut ArenaColumns,
    column: usize,
    t0: f32,
    t1: f32,
    first: f32,
    last: f32,
    grey: f32,
    rows_last: f32,
) {
    let width = out.heads.len();
    let n = out.heads[column].count as usize;
    let (mut r0, mut r1) = (
        (ceil_i32(first) as f32).max(0.0),
        (floor_i32(last) as f32).min(rows_last),
    );
    if n == COLUMN_SPANS || r0 > r1 {
        return;
    }
    // Depth is linear in the row from `first` to `last`.
    let slope = if last > first {
        (t1 - t0) / (last - first)
    } else {
        0.0
    };
    let depth_at = |row: f32| t0 + (row - first) * slope;
    // Drop the rows a span already in the column hides (nearer over all of them): a pixel pays
    // for every span of its column, seen or not.
    for j in 0..n {
        let e = decode(out.spans[j * width + column]);
        let nearer =
            |a: f32, b: f32| e.depth_at(a).max(e.depth_at(b)) < depth_at(a).min(depth_at(b));
        if e.first <= r0 && e.last >= r1 && nearer(r0, r1) {
            return;
        }
        if e.first > r0 && e.first <= r1 && e.last >= r1 && nearer(e.first, r1) {
            r1 = e.first - 1.0;
        } else if e.first <= r0 && e.last >= r0 && e.last < r1 && nearer(r0, e.last) {
            r0 = e.last + 1.0;
        }
        if r0 > r1 {
            return;
        }
    }
    let grey = round_positive(grey.clamp(0.0, 1.0) * 255.0) as u32;
    // The shader steps the depth from the first row covered.
    let depth = u32::from(half::f16::from_f32(depth_at(r0)).to_bits())
        | u32::from(half::f16::from_f32(slope).to_bits()) << 16;
    out.spans[n * width + column] = [depth, r0 as u32 | (r1 as u32) << 8 | grey << 16];
    out.heads[column].count += 1;
}

/// A packed span, unpacked.
struct Unpacked {
    first: f32,
    last: f32,
    depth: f32,
    slope: f32,
}

impl Unpacked {
    fn depth_at(&self, row: f32) -> f32 {
        self.depth + (row - self.first) * self.slope
    }
}

fn decode(span: Span) -> Unpacked {
    Unpacked {
        first: (span[1] & 0xff) as f32,
        last: ((span[1] >> 8) & 0xff) as f32,
        depth: half::f16::from_bits(span[0] as u16).to_f32(),
        slope: half::f16::from_bits((span[0] >> 16) as u16).to_f32(),
    }
}

/// Fills one arena's columns from `trees`: `(lower bound of distance, index)`
/// pairs sorted by that bound, `index` into `shapes`.
#[multiversion(targets("x86_64+avx2+fma"))]
pub fn build(
    view: &ColumnView,
    trees: &[(f32, u32)],
    shapes: &[TreeShape],
    out: &mut ArenaColumns,
) {
    let width = out.heads.len() as f32;
    for (head, &u) in out.heads.iter_mut().zip(view.column_u) {
        let (t, normal) = wall_hit(view, view.forward + view.right * u);
        *head = ColumnHead {
            wall_t: t,
            count: 0,
            wall_grey: 0.42 * view.light.lambert(normal),
            ground_rows: 0,
        };
    }
    let last = out.heads.len() as i64 - 1;
    let rows_last = view.height as f32 - 1.0;
    let eye2 = Vec2::new(view.eye.x, view.eye.z);
    for &(_, index) in trees {
        let tree = &shapes[index as usize];
        let rel = tree.centre - eye2;
        let (f, s, r2) = (
            rel.dot(view.forward),
            rel.dot(view.right),
            tree.reach * tree.reach,
        );
        // Columns u where the line t (forward + u right) passes within reach of the centre:
        // (f^2 - r^2) u^2 - 2 s f u + (s^2 - r^2) <= 0.
        let a = f * f - r2;
        let (c0, c1) = if a > 1e-6 {
            if f <= 0.0 {
                continue; // wholly behind the eye
            }
            let disc = s * s * f * f - a * (s * s - r2);
            if disc < 0.0 {
                continue;
            }
            let root = disc.sqrt();
            let to_col = |u: f32| f64::from((u / view.tan_h + 1.0) * 0.5 * width - 0.5);
            (
                to_col((s * f - root) / a).ceil() as i64,
                to_col((s * f + root) / a).floor() as i64,
            )
        } else {
            (0, last)
        };
        let k = tree.crown_radius / (tree.apex - tree.crown_base);
        for c in c0.max(0)..=c1.min(last) {
            let column = c as usize;
            let u = view.column_u[c as usize];
            let len2 = 1.0 + u * u;
            let d2 = view.forward + view.right * u;
            let tc = rel.dot(d2) / len2;
            let b2 = (rel.length_squared() - tc * tc * len2).max(0.0);
            let hit_point = |t: f32| eye2 + d2 * t - tree.centre;

            // Trunk: one depth for the whole column, from its top down to the ground.
            let rt2 = tree.trunk_radius * tree.trunk_radius;
            if b2 < rt2 {
                let t = tc - ((rt2 - b2) / len2).sqrt();
                if t > view.near {
                    let p = hit_point(t) / tree.trunk_radius;
                    let grey =
                        (0.20 + 0.06 * tree.tint) * view.light.lambert(Vec3::new(p.x, 0.0, p.y));
                    let top = view.row_of(tree.trunk_top - view.eye.y, t);
                    push(out, column, t, t, top, rows_last, grey, rows_last);
                }
            }

            // Crown: from the apex line (where the cone's radius equals the miss distance, at
            // the closest approach) down to the base (at the entry through the base circle).
            let rc2 = tree.crown_radius * tree.crown_radius;
            if b2 < rc2 && tc > view.near {
                let y_top = tree.apex - b2.sqrt() / k;
                let half = ((rc2 - b2) / len2).sqrt();
                let (t_in, t_out) = ((tc - half).max(view.near), tc + half);
                let p = hit_point(t_in).normalize_or_zero();
                let n = Vec3::new(p.x, k, p.y).normalize();
                let grey = (0.16 + 0.08 * tree.tint) * view.light.lambert(n);
                let (rise_top, rise_base) = (y_top - view.eye.y, tree.crown_base - view.eye.y);
                let (row_top, row_base) = (view.row_of(rise_top, tc), view.row_of(rise_base, t_in));
                push(out, column, tc, t_in, row_top, row_base, grey, rows_last);
                // The crown's underside, seen from below: the base disc from entry to exit.
                if rise_base > 0.0 {
                    let row_far = view.row_of(rise_base, t_out);
                    push(
                        out,
                        column,
                        t_in,
                        t_out,
                        row_base,
                        row_far,
                        0.12 + 0.04 * tree.tint,
                        rows_last,
                    );
                }
            }
        }
    }
}

/// The wall a column ends on: its distance parameter and inward normal.
fn wall_hit(view: &ColumnView, d2: Vec2) -> (f32, Vec3) {
    let [x0, x1, z0, z1] = view.walls;
    let (tx, nx) = if d2.x > 0.0 {
        ((x1 - view.eye.x) / d2.x, -Vec3::X)
    } else if d2.x < 0.0 {
        ((x0 - view.eye.x) / d2.x, Vec3::X)
    } else {
        (f32::MAX, Vec3::X)
    };
    let (tz, nz) = if d2.y > 0.0 {
        ((z1 - view.eye.z) / d2.y, -Vec3::Z)
    } else if d2.y < 0.0 {
        ((z0 - view.eye.z) / d2.y, Vec3::Z)
    } else {
        (f32::MAX, Vec3::Z)
    };
    if tx < tz {
        (tx, nx)
    } else {
        (tz, nz)
    }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;

    fn view<'a>(column_u: &'a [f32], row_v: &'a [f32]) -> ColumnView<'a> {
        ColumnView {
            eye: Vec3::new(0.0, 0.5, 0.0),
            forward: Vec2::X,
            right: Vec2::Y,
            tan_h: 0.53,
            tan_v: 0.294,
            near: 0.3,
            height: 86,
            column_u,
            row_v,
            walls: [-100.0, 100.0, -100.0, 100.0],
            light: Light {
                sun: Vec3::Y,
                intensity: 0.8,
                ambient: 0.45,
            },
        }
    }

    /// Per column of a 155-wide frame: its horizontal offset at tan(half fov) = 0.53.
    pub(in crate::render) fn column_u() -> Vec<f32> {
        (0..155)
            .map(|c| ((c as f32 + 0.5) / 155.0 * 2.0 - 1.0) * 0.53)
            .collect()
    }

    /// Per row of an 86-high frame: its vertical offset at tan(half fov) = 0.294.
    pub(in crate::render) fn row_v() -> Vec<f32> {
        (0..86)
            .map(|r| (1.0 - (r as f32 + 0.5) / 86.0 * 2.0) * 0.294)
            .collect()
    }

    /// A tree on the x axis: trunk of 0.2 up to 3, crown of radius 1 from 1.8 to 6.
    fn tree_at(x: f32) -> TreeShape {
        TreeShape {
            centre: Vec2::new(x, 0.0),
            reach: 1.0,
            trunk_radius: 0.2,
            trunk_top: 3.0,
            crown_base: 1.8,
            crown_radius: 1.0,
            apex: 6.0,
            tint: 0.5,
        }
    }

    #[test]
    fn a_tree_ahead_fills_its_columns_and_only_those() {
        let (u, r) = (column_u(), row_v());
        let v = view(&u, &r);
        let tree = tree_at(10.0);
        let mut heads = vec![ColumnHead::zeroed(); 155];
        let mut spans = vec![[0u32; 2]; 155 * COLUMN_SPANS];
        let mut out = ArenaColumns {
            heads: &mut heads,
            spans: &mut spans,
        };
        build(&v, &[(9.0, 0)], &[tree], &mut out);
        // The centre column holds trunk, crown side and underside; far columns nothing.
        assert_eq!(heads[77].count, 3);
        assert_eq!(heads[0].count, 0);
        assert_eq!(heads[154].count, 0);
        // The trunk's depth is the distance to its face; it is span 0 of column 77.
        let depth = half::f16::from_bits(spans[77][0] as u16).to_f32();
        assert!((depth - 9.8).abs() < 0.01, "{depth}");
        // The crown is 1 unit of radius at 10 units: about 1 / (10 * 0.53) * 77.5 = 14.6
        // columns either side.
        let covered = heads.iter().filter(|c| c.count > 0).count();
        assert!((27..=31).contains(&covered), "{covered} columns");
    }

    #[test]
    fn spans_hidden_by_a_nearer_trunk_are_dropped() {
        let (u, r) = (column_u(), row_v());
        let v = view(&u, &r);

        let mut heads = vec![ColumnHead::zeroed(); 155];
        let mut spans = vec![[0u32; 2]; 155 * COLUMN_SPANS];
        let mut out = ArenaColumns {
            heads: &mut heads,
            spans: &mut spans,
        };
        build(
            &v,
            &[(4.0, 0), (9.0, 1)],
            &[tree_at(5.0), tree_at(10.0)],
            &mut out,
        );
        // In the centre column the far trunk (at 9.8) lies wholly behind the near one (4.8).
        let depths: Vec<f32> = (0..heads[77].count as usize)
            .map(|i| decode(spans[i * 155 + 77]).depth)
            .collect();
        assert!(depths.iter().any(|d| (d - 4.8).abs() < 0.01), "{depths:?}");
        assert!(
            !depths.iter().any(|d| (d - 9.8).abs() < 0.02),
            "hidden trunk kept: {depths:?}"
        );
    }
}
