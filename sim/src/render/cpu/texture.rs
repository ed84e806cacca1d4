//! The lookups and hashes the CPU renderer shares with the shader, written to give the same
//! values: each function names its twin in `shaders/render.wgsl`.

use crate::render::grass;
use crate::render::math::floor_i32;

/// The grass texture as the shader's `texel` reads it: one byte a texel, tiling; and for the
/// bilinear lookups the same texels as f32 in [0, 1] with the first row and column repeated
/// after the last, so that a lookup's four texels are at fixed offsets from one index.
pub struct Grass {
    texels: Vec<u8>,
    padded: Vec<f32>,
}

const MASK: i32 = grass::SIZE as i32 - 1;
/// Row length of the padded copy.
const PADDED: usize = grass::SIZE + 1;

impl Grass {
    /// The texture of `grass::texture`.
    pub fn new() -> Grass {
        let texels = grass::texture();
        let n = grass::SIZE;
        let padded = (0..PADDED * PADDED)
            .map(|i| f32::from(texels[(i % PADDED) % n + (i / PADDED) % n * n]) / 255.0)
            .collect();
        Grass { texels, padded }
    }

    /// The texel at integer coordinates, as a byte (`texel` times 255).
    #[inline(always)]
    pub fn byte(&self, x: i32, y: i32) -> u8 {
        let i = (x & MASK) as usize + (y & MASK) as usize * grass::SIZE;
        // The mask keeps `i` below SIZE * SIZE, the texture's length.
        self.texels[i]
    }

    /// `grass_smooth`: bilinear, in [0, 1].
    #[inline(always)]
    pub fn smooth(&self, x: f32, y: f32) -> f32 {
        let (cx, cy) = (floor_i32(x), floor_i32(y));
        let (fx, fy) = (x - cx as f32, y - cy as f32);
        let i = (cx & MASK) as usize + (cy & MASK) as usize * PADDED;
        // i + PADDED + 1 < PADDED * PADDED: the masks keep both coordinates below SIZE.
        let t = &self.padded[i..i + PADDED + 2];
        mix(mix(t[0], t[1], fx), mix(t[PADDED], t[PADDED + 1], fx), fy)
    }
}

/// WGSL's `mix`.
#[inline(always)]
pub fn mix(a: f32, b: f32, t: f32) -> f32 {
    a * (1.0 - t) + b * t
}

/// `hash`: lowbias32, an integer hash every adapter computes alike.
#[inline(always)]
pub fn hash(x: u32) -> u32 {
    let mut v = x;
    v ^= v >> 16;
    v = v.wrapping_mul(0x7feb_352d);
    v ^= v >> 15;
    v = v.wrapping_mul(0x846c_a68b);
    v ^= v >> 16;
    v
}

/// `hash3`: three words to a number in [0, 1).
#[inline(always)]
pub fn hash3(a: u32, b: u32, c: u32) -> f32 {
    (hash(a ^ hash(b ^ hash(c))) >> 8) as f32 / 16_777_216.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smooth_lookups_are_bilinear_over_the_tiling_texture() {
        let g = Grass::new();
        let texel = |x: i32, y: i32| f32::from(g.byte(x, y)) / 255.0;
        for (x, y) in [
            (0.0f32, 0.0f32),
            (3.25, 7.5),
            (255.5, 255.75),
            (-0.5, -1.25),
            (511.9, 3.0),
        ] {
            let (cx, cy) = (x.floor() as i32, y.floor() as i32);
            let (fx, fy) = (x - cx as f32, y - cy as f32);
            let want = mix(
                mix(texel(cx, cy), texel(cx + 1, cy), fx),
                mix(texel(cx, cy + 1), texel(cx + 1, cy + 1), fx),
                fy,
            );
            assert_eq!(g.smooth(x, y), want, "({x}, {y})");
        }
    }

    #[test]
    fn hash_is_lowbias32() {
        // lowbias32 computed independently (Python, arbitrary-precision integers masked to
        // 32 bits): the shader's `hash` gives the same.
        assert_eq!(hash(0), 0);
        assert_eq!(hash(1), 0x6889_90c0);
        assert_eq!(hash(0xdead_beef), 0xe628_c683);
    }
}
