//! The ground's grass texture: tileable fractal value noise, made once on the CPU.
//!
//! A lookup costs the shader one load where hashing noise per pixel cost two dozen integer
//! hashes (measured: the ground alone ran at 6,100 frames/s at N = 64 with hashed noise).

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// Side of the square texture, in texels (`GRASS_SIZE` in the shader).
pub const SIZE: usize = 256;

/// The texture, one byte a texel, row-major.
pub fn texture() -> Vec<u8> {
    let mut rng = Pcg64Mcg::seed_from_u64(0x67_7261_7373);
    let mut sum = vec![0.0f32; SIZE * SIZE];
    // Octaves with lattices of 64, 32, 16, 8 and 4 texels, each tiling the texture exactly.
    for (period, weight) in [
        (64usize, 1.0f32),
        (32, 0.6),
        (16, 0.45),
        (8, 0.35),
        (4, 0.3),
    ] {
        let cells = SIZE / period;
        let lattice: Vec<f32> = (0..cells * cells).map(|_| rng.random()).collect();
        let at = |x: usize, y: usize| lattice[(y % cells) * cells + (x % cells)];
        for y in 0..SIZE {
            for x in 0..SIZE {
                let (cx, cy) = (x / period, y / period);
                let fx = (x % period) as f32 / period as f32;
                let fy = (y % period) as f32 / period as f32;
                let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
                let top = at(cx, cy) + (at(cx + 1, cy) - at(cx, cy)) * sx;
                let bottom = at(cx, cy + 1) + (at(cx + 1, cy + 1) - at(cx, cy + 1)) * sx;
                sum[y * SIZE + x] += weight * (top + (bottom - top) * sy);
            }
        }
    }
    // Stretch to the full byte range so the shader's tints keep their meaning.
    let (lo, hi) = sum
        .iter()
        .fold((f32::MAX, f32::MIN), |(lo, hi), &v| (lo.min(v), hi.max(v)));
    sum.iter()
        .map(|v| (((v - lo) / (hi - lo)) * 255.0).round() as u8)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn texture_spans_the_byte_range_and_tiles() {
        let t = texture();
        assert_eq!(t.len(), SIZE * SIZE);
        assert_eq!(*t.iter().min().unwrap(), 0);
        assert_eq!(*t.iter().max().unwrap(), 255);
        // Neighbours across the wrap differ as little as neighbours inside.
        let wrap: i32 = (0..SIZE)
            .map(|y| (i32::from(t[y * SIZE]) - i32::from(t[y * SIZE + SIZE - 1])).abs())
            .max()
            .unwrap();
        assert!(wrap < 40, "seam of {wrap}");
        assert_eq!(t, texture(), "the texture is deterministic");
    }
}
