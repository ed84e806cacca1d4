//! The per-column tree lists, built on the CPU.
//!
//! The camera never pitches or rolls, so all rays of a pixel column lie in one vertical plane
//! and cross the same tree circles and the same wall. For each (arena, column) this finds, in
//! closed form, the trees whose circle the column's plane cuts (nearest first, at most
//! [`COLUMN_HITS`]), the rows each can cover, and the wall the column ends on. The shader's
//! pixels then test only those few trees, and skip them outside their rows.
//!
//! Measured at N = 64 on lavapipe: doing this in a compute dispatch of its own cost 3.9 ms a
//! batch; here it is a fraction of a millisecond of one core.

use bytemuck::{Pod, Zeroable};
use glam::{Vec2, Vec3};

/// Trees one pixel column remembers (`COLUMN_HITS` in the shader).
pub const COLUMN_HITS: usize = 8;

/// The shader's `Column`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
pub struct ColumnGpu {
    /// Distance parameter of the wall the column ends on.
    pub wall_t: f32,
    /// Hits in use.
    pub count: u32,
    pub(crate) _pad: [u32; 2],
    /// Per hit, the first and last row it can cover, a byte each, two hits a word.
    pub rows: [u32; 4],
    /// Per hit: tree index (bits), closest approach `tc`, squared miss distance `b2`, and a
    /// lower bound of the hit parameter that grows along the list.
    pub hits: [[f32; 4]; COLUMN_HITS],
}

/// A tree as culling and column building see it.
#[derive(Clone, Copy, Debug)]
pub struct TreeBounds {
    /// Centre of the trunk, on the ground plane.
    pub centre: Vec2,
    /// Largest horizontal radius (crown or trunk).
    pub reach: f32,
    /// Height of the crown's apex.
    pub top: f32,
}

/// What one arena's columns depend on.
pub struct ColumnView<'a> {
    /// The eye.
    pub eye: Vec3,
    /// Heading: forward and right on the ground plane.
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
    /// Per column: its horizontal offset (ndc_x times tan of half the horizontal fov).
    pub column_u: &'a [f32],
    /// Walls: min x, max x, min z, max z.
    pub walls: [f32; 4],
}

/// Fills `columns` (one per pixel column) from `trees`, which are `(lower bound of distance,
/// global index)` pairs sorted by that bound, looked up in `bounds` by `index - offset`.
pub fn build(
    view: &ColumnView,
    trees: &[(f32, u32)],
    bounds: &[TreeBounds],
    offset: u32,
    columns: &mut [ColumnGpu],
) {
    let width = columns.len() as f32;
    let tan_h = view.tan_h;
    for (column, &u) in columns.iter_mut().zip(view.column_u) {
        column.count = 0;
        column.rows = [0; 4];
        column.wall_t = wall_t(view, view.forward + view.right * u);
    }
    let last = columns.len() as i64 - 1;
    let rows_last = view.height as f32 - 1.0;
    for &(lower, index) in trees {
        let tree = &bounds[(index - offset) as usize];
        let rel = tree.centre - Vec2::new(view.eye.x, view.eye.z);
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
            let to_col = |u: f32| ((u / tan_h + 1.0) * 0.5 * width - 0.5) as f64;
            (
                to_col((s * f - root) / a).ceil() as i64,
                to_col((s * f + root) / a).floor() as i64,
            )
        } else {
            (0, last)
        };
        for c in c0.max(0)..=c1.min(last) {
            let column = &mut columns[c as usize];
            let n = column.count as usize;
            if n == COLUMN_HITS {
                continue;
            }
            let u = view.column_u[c as usize];
            let len2 = 1.0 + u * u;
            let d2 = view.forward + view.right * u;
            let tc = rel.dot(d2) / len2;
            let b2 = rel.length_squared() - tc * tc * len2;
            if b2 > r2 {
                continue;
            }
            let half = ((r2 - b2) / len2).sqrt();
            let (t_enter, t_exit) = (tc - half, tc + half);
            if t_exit <= view.near {
                continue;
            }
            // Heights 0 to `top`, at parameters from the entry (or the near plane) to the exit.
            let te = t_enter.max(view.near);
            let rise = tree.top - view.eye.y;
            let ndc_top = rise / (if rise > 0.0 { te } else { t_exit }) / view.tan_v;
            let ndc_bottom = -view.eye.y / te / view.tan_v;
            let to_row = |ndc: f32| (1.0 - ndc) * 0.5 * view.height as f32 - 0.5;
            let row_lo = to_row(ndc_top).floor().clamp(0.0, rows_last) as u32;
            let row_hi = to_row(ndc_bottom).ceil().clamp(0.0, rows_last) as u32;
            column.rows[n / 2] |= (row_lo | row_hi << 8) << (16 * (n % 2));
            column.hits[n] = [f32::from_bits(index), tc, b2, lower / len2.sqrt()];
            column.count += 1;
        }
    }
}

fn wall_t(view: &ColumnView, d2: Vec2) -> f32 {
    let [x0, x1, z0, z1] = view.walls;
    let tx = if d2.x > 0.0 {
        (x1 - view.eye.x) / d2.x
    } else if d2.x < 0.0 {
        (x0 - view.eye.x) / d2.x
    } else {
        f32::MAX
    };
    let tz = if d2.y > 0.0 {
        (z1 - view.eye.z) / d2.y
    } else if d2.y < 0.0 {
        (z0 - view.eye.z) / d2.y
    } else {
        f32::MAX
    };
    tx.min(tz)
}
