//! Training-time frame augmentation: additive Gaussian pixel noise, the sensor-noise
//! augmentation of image-based RL (RAD, DrQ), off unless a run asks for it
//! ([`crate::ppo::PpoConfig::pixel_noise`]).
//!
//! Each frame of a rollout draws its own strength σ uniformly in `[0, max_sigma]` grey levels
//! (so the policy sees clean frames as well as noisy ones), and each pixel an independent
//! normal deviate of that σ. The noise is i.i.d. per pixel and per decision, drawn from the
//! trainer's own RNG: it uses none of the generators of [`HELD_OUT_GENERATORS`], so Track 1's
//! protocol holds.
//! Standardised frames (`frame`, `local`) cancel any brightness or contrast jitter, which is
//! why noise is the one transformation offered.

use rand::Rng;
use rand_distr::StandardNormal;

/// What the held-out conditions draw, none of which the noise uses (Track 1's report quotes
/// this).
pub const HELD_OUT_GENERATORS: &str = "clutter's floating blobs, contrast's modulation field \
    in cells of 6 to 10 pixels, RDK's 3-pixel dots";

/// Adds noise to `frames` (`[frames, pixels]` u8, frame-major) in place: per frame σ ~
/// U(0, `max_sigma`) grey levels, per pixel σ·z rounded, saturating at 0 and 255.
pub fn add_pixel_noise(frames: &mut [u8], pixels: usize, max_sigma: f32, rng: &mut impl Rng) {
    for frame in frames.chunks_exact_mut(pixels) {
        let sigma = max_sigma * rng.random::<f32>();
        for g in frame {
            let z: f32 = rng.sample(StandardNormal);
            *g = (*g as f32 + sigma * z).round().clamp(0.0, 255.0) as u8;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_pcg::Pcg64Mcg;

    fn noisy(frames: usize, grey: u8, max_sigma: f32, seed: u64) -> Vec<u8> {
        let mut out = vec![grey; frames * 1000];
        add_pixel_noise(
            &mut out,
            1000,
            max_sigma,
            &mut Pcg64Mcg::seed_from_u64(seed),
        );
        out
    }

    fn deviation(frame: &[u8], grey: u8) -> f64 {
        let sq: f64 = frame
            .iter()
            .map(|&g| (g as f64 - grey as f64).powi(2))
            .sum();
        (sq / frame.len() as f64).sqrt()
    }

    #[test]
    fn each_frame_draws_its_own_strength_up_to_the_largest() {
        let max = 12.0;
        let out = noisy(400, 128, max, 1);
        let sigmas: Vec<f64> = out.chunks_exact(1000).map(|f| deviation(f, 128)).collect();
        // σ uniform in [0, 12]: E[σ²] = 48; each frame's own deviation estimates its σ.
        let mean_sq = sigmas.iter().map(|s| s * s).sum::<f64>() / sigmas.len() as f64;
        assert!(
            (mean_sq - max as f64 * max as f64 / 3.0).abs() < 6.0,
            "{mean_sq}"
        );
        let (lo, hi) = sigmas
            .iter()
            .fold((f64::MAX, 0.0f64), |(l, h), &s| (l.min(s), h.max(s)));
        assert!(lo < 1.0 && hi > 11.0 && hi < 12.8, "σ from {lo} to {hi}");
        // Unbiased: the frames' mean stays the grey.
        let mean = out.iter().map(|&g| g as f64).sum::<f64>() / out.len() as f64;
        assert!((mean - 128.0).abs() < 0.05, "{mean}");
    }

    #[test]
    fn noise_saturates_at_black_and_white_and_is_fixed_by_the_rng() {
        for grey in [0u8, 255] {
            // σ ≤ 20: a pixel 128 levels away could only have wrapped around.
            let out = noisy(20, grey, 20.0, 2);
            let far = out.iter().filter(|&&g| g.abs_diff(grey) > 128).count();
            assert_eq!(far, 0, "grey {grey}: {far} pixels wrapped around");
            // The deviates that point outside [0, 255] leave the pixel where it was.
            let kept = out.iter().filter(|&&g| g == grey).count() as f64 / out.len() as f64;
            assert!((0.5..0.7).contains(&kept), "grey {grey}: {kept} kept");
        }
        assert_eq!(noisy(3, 90, 8.0, 7), noisy(3, 90, 8.0, 7));
        assert_ne!(noisy(3, 90, 8.0, 7), noisy(3, 90, 8.0, 8));
    }
}
