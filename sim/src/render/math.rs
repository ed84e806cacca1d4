//! Scalar math without libm calls, for the per-column and per-pixel loops of the preparation
//! and the CPU renderer: baseline x86-64 (SSE2) has no rounding instruction, so `f32::floor`,
//! `round` and `ceil` become calls there, and `sin_cos` and `exp` always are. Each function
//! says how far it is from the standard one; the tests check it.

/// Beyond this magnitude an f32 holds only integers; `x` is clamped to it (and NaN to its
/// negative), so that the conversion needs no saturation check (Rust's `as i32` costs five
/// instructions where the unchecked one costs one: a fifth of the fog's texture lookups).
const INTEGRAL: f32 = 8_388_608.0;

/// `x` clamped to ±`INTEGRAL`, NaN to its negative (`f32::clamp` would keep NaN).
#[inline(always)]
#[allow(clippy::manual_clamp)]
fn integral_range(x: f32) -> f32 {
    x.max(-INTEGRAL).min(INTEGRAL)
}

/// `x` as an integer, towards zero, for `x` already clamped to ±`INTEGRAL`.
#[inline(always)]
fn truncate(x: f32) -> i32 {
    // SAFETY: the callers clamp x to [-2^23, 2^23], within i32's range and finite.
    unsafe { x.to_int_unchecked::<i32>() }
}

/// `floor(x)` as an integer (exact for |x| < 2^23; beyond, ±2^23; NaN gives -2^23).
#[inline(always)]
pub fn floor_i32(x: f32) -> i32 {
    let x = integral_range(x);
    let t = truncate(x);
    t - i32::from(x < t as f32)
}

/// `ceil(x)` as an integer (exact for |x| < 2^23; beyond, ±2^23; NaN gives -2^23).
#[inline(always)]
pub fn ceil_i32(x: f32) -> i32 {
    let x = integral_range(x);
    let t = truncate(x);
    t + i32::from(x > t as f32)
}

/// `x.round()` for x >= 0 (halves round up, as `round` does for positive numbers).
#[inline(always)]
pub fn round_positive(x: f32) -> f32 {
    floor_i32(x + 0.5) as f32
}

/// `exp(x)` for x <= 0: Cody-Waite reduction to [-ln 2 / 2, ln 2 / 2] and a degree-6
/// polynomial (relative error under 2e-6, far below a grey level).
#[inline(always)]
pub fn exp_neg(x: f32) -> f32 {
    let x = x.max(-87.0);
    let n = floor_i32(x * std::f32::consts::LOG2_E + 0.5);
    let nf = n as f32;
    let r = x - nf * 0.693_145_75 - nf * 1.428_606_8e-6;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    p * f32::from_bits(((n + 127) as u32) << 23)
}

/// `x.sin_cos()`: reduction by pi/2 in three parts and minimax polynomials on [-pi/4, pi/4]
/// (absolute error under 1e-6 for |x| < 1e4).
#[inline(always)]
pub fn sin_cos(x: f32) -> (f32, f32) {
    let q = floor_i32(x * std::f32::consts::FRAC_2_PI + 0.5);
    let qf = q as f32;
    let r = x - qf * 1.570_312_5 - qf * 4.837_513e-4 - qf * 7.549_789_4e-8;
    let r2 = r * r;
    let s = r + r * r2 * (-1.666_665_5e-1 + r2 * (8.332_161e-3 + r2 * -1.951_529_6e-4));
    let c =
        1.0 - 0.5 * r2 + r2 * r2 * (4.166_664_6e-2 + r2 * (-1.388_731_6e-3 + r2 * 2.443_315_7e-5));
    match q & 3 {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rounding_matches_the_standard_functions() {
        for x in [
            -3.5f32,
            -3.0,
            -0.25,
            -0.0,
            0.0,
            0.25,
            2.0,
            2.999,
            1e6 + 0.5,
            -1e6 - 0.5,
        ] {
            assert_eq!(floor_i32(x), x.floor() as i32, "floor {x}");
            assert_eq!(ceil_i32(x), x.ceil() as i32, "ceil {x}");
        }
        for x in [0.0f32, 0.49, 0.5, 1.5, 2.5001, 254.6] {
            assert_eq!(round_positive(x), x.round(), "round {x}");
        }
        // Out of range and NaN clamp instead of being undefined.
        assert_eq!(floor_i32(1e30), 8_388_608);
        assert_eq!(floor_i32(f32::NEG_INFINITY), -8_388_608);
        assert_eq!(ceil_i32(f32::NAN), -8_388_608);
    }

    #[test]
    fn exp_neg_matches_the_standard_exp() {
        let mut x = 0.0f32;
        while x > -80.0 {
            let (got, want) = (exp_neg(x), x.exp());
            assert!((got - want).abs() <= 2e-6 * want, "{x}: {got} vs {want}");
            x -= 0.0137;
        }
    }

    #[test]
    fn sin_cos_matches_the_standard_one() {
        let mut x = -2000.0f32;
        while x < 2000.0 {
            let (s, c) = sin_cos(x);
            let (ws, wc) = x.sin_cos();
            assert!(
                (s - ws).abs() < 1e-6 && (c - wc).abs() < 1e-6,
                "{x}: {s} {c} vs {ws} {wc}"
            );
            x += 0.0731;
        }
    }
}
