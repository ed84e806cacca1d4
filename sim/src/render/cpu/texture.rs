//! The lookups and hashes the CPU renderer shares with the shader, written to give the same
//! values: each function names its twin in `shaders/render.wgsl`.

use crate::render::grass;
use crate::render::math::floor_i32;

/// The grass texture as the shader's `texel` reads it (`byte / 255`), tiling; and for the
/// bilinear lookups the same texels with the first row and column repeated after the last,
/// so that a lookup's four texels are at fixed offsets from one index. Both are fixed-size
/// arrays of f32: a masked index needs no bounds check, and a lookup no byte conversion.
pub struct Grass {
    texels: Box<[f32; TEXELS]>,
    padded: Box<[f32; PADDED * PADDED]>,
}

const MASK: i32 = grass::SIZE as i32 - 1;
const TEXELS: usize = grass::SIZE * grass::SIZE;
/// Row length of the padded copy.
const PADDED: usize = grass::SIZE + 1;

impl Grass {
    /// The texture of `grass::texture`.
    pub fn new() -> Grass {
        let bytes = grass::texture();
        let n = grass::SIZE;
        let value = |x: usize, y: usize| f32::from(bytes[x % n + y % n * n]) / 255.0;
        let mut texels = Box::new([0.0; TEXELS]);
        for (i, t) in texels.iter_mut().enumerate() {
            *t = value(i % n, i / n);
        }
        let mut padded = Box::new([0.0; PADDED * PADDED]);
        for (i, t) in padded.iter_mut().enumerate() {
            *t = value(i % PADDED, i / PADDED);
        }
        Grass { texels, padded }
    }

    /// `texel`: the texel at integer coordinates, in [0, 1].
    #[inline(always)]
    pub fn texel(&self, x: i32, y: i32) -> f32 {
        self.texels[(x & MASK) as usize + (y & MASK) as usize * grass::SIZE]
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
        let bytes = grass::texture();
        let texel = |x: i32, y: i32| {
            f32::from(bytes[(x & MASK) as usize + (y & MASK) as usize * grass::SIZE]) / 255.0
        };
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
