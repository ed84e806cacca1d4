//! Training-time frame augmentation, off unless a run asks for it: additive Gaussian pixel
//! noise ([`crate::ppo::PpoConfig::pixel_noise`]), impulse noise
//! ([`crate::ppo::PpoConfig::impulse_noise`]), random shifts
//! ([`crate::ppo::PpoConfig::random_shift`]), gain jitter
//! ([`crate::ppo::PpoConfig::gain_jitter`]) and cutout ([`crate::ppo::PpoConfig::cutout`]),
//! the sensor-noise, pad-and-crop, colour-jitter and cutout-color augmentations of
//! image-based RL (RAD, DrQ) and image corruption benchmarks (ImageNet-C's impulse noise).
//!
//! Noise: each frame of a rollout draws its own strength σ uniformly in `[0, max_sigma]` grey
//! levels (so the policy sees clean frames as well as noisy ones), and each pixel an
//! independent normal deviate of that σ; with a share below 1
//! ([`crate::ppo::PpoConfig::pixel_noise_share`]) each frame first draws whether it gets any.
//! Impulse noise: each frame draws its share `q` uniformly in `[0, max_share]`, then sets
//! `round(q · pixels)` pixels, at positions drawn uniformly (with replacement), to black or
//! white with even odds: single pixels, i.i.d. over the frame and over decisions; a share of
//! the frames as for the Gaussian noise.
//! Shift: each frame moves by its own whole-pixel offset in x and y, each uniform in
//! `[-max_shift, max_shift]`, the edge rows and columns repeated into the gap (DrQ's
//! replicate padding and random crop, without the resize).
//! Gain jitter: each frame draws a gain `g` uniformly in `[1 - q, 1]` and an offset `b`
//! uniformly in `[0, (1 - g)·255]`, and every pixel becomes `round(g·x + b)`: the whole
//! frame squeezed into a random sub-interval of the grey range, one affine map for the frame,
//! as a camera's exposure and black level would move it (RAD's and torchvision's brightness
//! and contrast jitter, kept inside the range instead of clipped).
//! Cutout: each frame gets one axis-aligned rectangle, its width and height each uniform from
//! a third of the largest side (rounded up) to it, placed uniformly where it fits whole, and
//! filled with one grey uniform in [0, 255] (RAD's cutout-color, whose sides run 10 to 30 on
//! 84-pixel frames): an occluder of the view, dark or light, that is not the target.
//! All draw from the trainer's own RNG, anew at every decision, and use none of the
//! generators of [`HELD_OUT_GENERATORS`], so Track 1's protocol holds (impulse noise is the
//! nearest to one of them, RDK's dots, and differs from it in what the dots are: single
//! pixels at i.i.d. positions redrawn every decision, against 3×3-pixel cells on a fixed
//! lattice at one density, half of them drifting together; gain jitter is the nearest to
//! contrast's post-process, and differs from it in having no modulation field: one gain and
//! one offset for the whole frame, no cells, no flicker, the scene as rendered, ground
//! included; cutout is the nearest to clutter's blobs and RDK's dots, and differs from both in
//! being one flat rectangle of at least a third of its largest side (10 × 10 pixels and up
//! at the 30 RAD uses) in screen space, at a new place every decision: no lattice, no
//! density of small dots, no motion, no lit 3-D blob between the start and the target).
//! Standardised frames (`frame`, `local`) would cancel a gain jitter on real
//! numbers; on 8-bit frames they do not (the variance floor and the rounding of a squeezed
//! frame: README, "What in the contrast look defeats the agent"), which is what the jitter
//! trains for.

use rand::Rng;
use rand_distr::StandardNormal;

/// What the held-out conditions draw, none of which the noise uses (Track 1's report quotes
/// this).
pub const HELD_OUT_GENERATORS: &str = "clutter's floating blobs, contrast's modulation field \
    in cells of 6 to 10 pixels, RDK's 3-pixel dots";

/// Adds noise to `frames` (`[frames, pixels]` u8, frame-major) in place: each frame with
/// probability `share` (in (0, 1]; at 1 no draw is spent on it), then per frame σ ~
/// U(0, `max_sigma`) grey levels, per pixel σ·z rounded, saturating at 0 and 255.
pub fn add_pixel_noise(
    frames: &mut [u8],
    pixels: usize,
    max_sigma: f32,
    share: f64,
    rng: &mut impl Rng,
) {
    for frame in frames.chunks_exact_mut(pixels) {
        if !drawn(share, rng) {
            continue;
        }
        let sigma = max_sigma * rng.random::<f32>();
        for g in frame {
            let z: f32 = rng.sample(StandardNormal);
            *g = (*g as f32 + sigma * z).round().clamp(0.0, 255.0) as u8;
        }
    }
}

/// Adds impulse noise to `frames` (`[frames, pixels]` u8, frame-major) in place: each frame
/// with probability `share` (as [`add_pixel_noise`]), then per frame q ~ U(0, `max_share`)
/// and `round(q · pixels)` uniform positions each set to 0 or 255.
pub fn add_impulse_noise(
    frames: &mut [u8],
    pixels: usize,
    max_share: f64,
    share: f64,
    rng: &mut impl Rng,
) {
    for frame in frames.chunks_exact_mut(pixels) {
        if !drawn(share, rng) {
            continue;
        }
        let count = (max_share * rng.random::<f64>() * pixels as f64).round() as usize;
        for _ in 0..count {
            frame[rng.random_range(0..pixels)] = if rng.random::<bool>() { 255 } else { 0 };
        }
    }
}

/// Squeezes `frames` (`[frames, pixels]` u8, frame-major) in place: each frame with
/// probability `share` (as [`add_pixel_noise`]), then per frame g ~ U(1 − `max_loss`, 1) and
/// b ~ U(0, (1 − g)·255), per pixel `round(g·x + b)`, through one 256-entry table per frame.
pub fn add_gain_jitter(
    frames: &mut [u8],
    pixels: usize,
    max_loss: f64,
    share: f64,
    rng: &mut impl Rng,
) {
    let mut table = [0u8; 256];
    for frame in frames.chunks_exact_mut(pixels) {
        if !drawn(share, rng) {
            continue;
        }
        let gain = 1.0 - max_loss * rng.random::<f64>();
        let offset = (1.0 - gain) * 255.0 * rng.random::<f64>();
        for (x, out) in table.iter_mut().enumerate() {
            // g·255 + b ≤ 255 by the offset's bound, so no clamp is needed beyond rounding.
            *out = (gain * x as f64 + offset).round().min(255.0) as u8;
        }
        for g in frame {
            *g = table[*g as usize];
        }
    }
}

/// The sides a cutout of largest side `max_side` draws from: a third of it, rounded up, to it.
pub fn cutout_sides(max_side: usize) -> std::ops::RangeInclusive<usize> {
    max_side.div_ceil(3).max(1)..=max_side
}

/// Covers one rectangle of each frame of `frames` (`[frames, h·w]` u8, frame-major, rows of
/// `w`) with one grey: each frame with probability `share` (as [`add_pixel_noise`]), then
/// width and height each uniform in [`cutout_sides`] (capped at the frame's),
/// the top-left corner uniform where the rectangle fits whole, the grey uniform in [0, 255].
pub fn add_cutout(
    frames: &mut [u8],
    [h, w]: [usize; 2],
    max_side: usize,
    share: f64,
    rng: &mut impl Rng,
) {
    for frame in frames.chunks_exact_mut(h * w) {
        if !drawn(share, rng) {
            continue;
        }
        let cw = rng.random_range(cutout_sides(max_side)).min(w);
        let ch = rng.random_range(cutout_sides(max_side)).min(h);
        let x0 = rng.random_range(0..=w - cw);
        let y0 = rng.random_range(0..=h - ch);
        let grey: u8 = rng.random();
        for row in frame.chunks_exact_mut(w).skip(y0).take(ch) {
            row[x0..x0 + cw].fill(grey);
        }
    }
}

/// Whether a frame gets a noise given to `share` of the frames (at 1 no draw is spent).
fn drawn(share: f64, rng: &mut impl Rng) -> bool {
    share >= 1.0 || rng.random::<f64>() < share
}

/// Shifts each frame of `frames` (`[frames, h·w]` u8, frame-major, rows of `w`) in place by
/// its own offset: `out[y][x] = in[y + dy][x + dx]`, dx and dy uniform in
/// `[-max_shift, max_shift]`, coordinates beyond the frame clamped to its edge. `scratch`
/// holds one frame's copy (grown once, then reused).
pub fn shift_randomly(
    frames: &mut [u8],
    [h, w]: [usize; 2],
    max_shift: usize,
    scratch: &mut Vec<u8>,
    rng: &mut impl Rng,
) {
    debug_assert!(
        h * w > 0 && frames.len().is_multiple_of(h * w),
        "{} bytes are not whole {h}×{w} frames",
        frames.len()
    );
    let reach = max_shift as i32;
    scratch.resize(h * w, 0);
    for frame in frames.chunks_exact_mut(h * w) {
        let dx = rng.random_range(-reach..=reach) as isize;
        let dy = rng.random_range(-reach..=reach) as isize;
        scratch.copy_from_slice(frame);
        shift_frame(scratch, frame, [h, w], [dx, dy]);
    }
}

/// `out[y][x] = src[y + dy][x + dx]` with coordinates clamped to the frame: per row one copy
/// of the part that stays inside and the edge pixel repeated beside it.
pub(crate) fn shift_frame(src: &[u8], out: &mut [u8], [h, w]: [usize; 2], [dx, dy]: [isize; 2]) {
    let clamp = |v: isize, n: usize| v.clamp(0, n as isize - 1) as usize;
    // Columns x with x + dx inside the frame: [inside_lo, inside_hi).
    let inside_lo = (-dx).clamp(0, w as isize) as usize;
    let inside_hi = (w as isize - dx).clamp(0, w as isize) as usize;
    for (y, row) in out.chunks_exact_mut(w).enumerate() {
        let sy = clamp(y as isize + dy, h);
        let src_row = &src[sy * w..(sy + 1) * w];
        if inside_lo >= inside_hi {
            // The shift is the frame's width or more: every column is an edge column.
            row.fill(src_row[if dx > 0 { w - 1 } else { 0 }]);
            continue;
        }
        row[..inside_lo].fill(src_row[0]);
        row[inside_lo..inside_hi].copy_from_slice(
            &src_row[(inside_lo as isize + dx) as usize..(inside_hi as isize + dx) as usize],
        );
        row[inside_hi..].fill(src_row[w - 1]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_pcg::Pcg64Mcg;

    fn noisy(frames: usize, grey: u8, max_sigma: f32, seed: u64) -> Vec<u8> {
        noisy_share(frames, grey, max_sigma, 1.0, seed)
    }

    fn noisy_share(frames: usize, grey: u8, max_sigma: f32, share: f64, seed: u64) -> Vec<u8> {
        let mut out = vec![grey; frames * 1000];
        add_pixel_noise(
            &mut out,
            1000,
            max_sigma,
            share,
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
    fn a_share_below_one_leaves_the_rest_of_the_frames_as_rendered() {
        let clean = |out: &[u8]| {
            out.chunks_exact(1000)
                .filter(|f| f.iter().all(|&g| g == 128))
                .count()
        };
        // σ ≥ 0.5 rounds some of a frame's 1,000 pixels away from the grey all but surely; only
        // frames drawn below that (1 in 24 of them at 12) stay clean by chance.
        let all = noisy_share(2000, 128, 12.0, 1.0, 3);
        assert!(
            clean(&all) < 2000 / 12,
            "{} clean of 2000 at share 1",
            clean(&all)
        );
        let quarter = noisy_share(2000, 128, 12.0, 0.25, 3);
        let expected = 2000.0 * (0.75 + 0.25 / 24.0);
        let got = clean(&quarter) as f64;
        assert!(
            (got - expected).abs() < 80.0,
            "{got} clean of 2000 at share 0.25, expected {expected}"
        );
        assert_eq!(quarter, noisy_share(2000, 128, 12.0, 0.25, 3));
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

    fn impulsive(frames: usize, grey: u8, max_share: f64, share: f64, seed: u64) -> Vec<u8> {
        let mut out = vec![grey; frames * 1000];
        add_impulse_noise(
            &mut out,
            1000,
            max_share,
            share,
            &mut Pcg64Mcg::seed_from_u64(seed),
        );
        out
    }

    #[test]
    fn impulse_noise_sets_each_frames_own_share_of_pixels_to_black_or_white() {
        let out = impulsive(400, 128, 0.2, 1.0, 1);
        let mut shares = Vec::new();
        for frame in out.chunks_exact(1000) {
            assert!(
                frame.iter().all(|&g| [0, 128, 255].contains(&g)),
                "a pixel neither kept, black nor white"
            );
            let (black, white) = (
                frame.iter().filter(|&&g| g == 0).count(),
                frame.iter().filter(|&&g| g == 255).count(),
            );
            // At most round(0.2 · 1000) positions, some drawn twice.
            assert!(black + white <= 200, "{black} + {white} of 1000");
            shares.push((black + white) as f64 / 1000.0);
        }
        // q uniform in [0, 0.2]: a mean near 0.1 (a little under it: repeated positions),
        // frames near clean and frames near the largest share.
        let mean = shares.iter().sum::<f64>() / shares.len() as f64;
        assert!((0.085..0.101).contains(&mean), "mean share {mean}");
        let (lo, hi) = shares
            .iter()
            .fold((f64::MAX, 0.0f64), |(l, h), &s| (l.min(s), h.max(s)));
        assert!(lo < 0.005 && hi > 0.18, "shares from {lo} to {hi}");
        // Black and white with even odds.
        let black = out.iter().filter(|&&g| g == 0).count() as f64;
        let white = out.iter().filter(|&&g| g == 255).count() as f64;
        assert!(
            (black / (black + white) - 0.5).abs() < 0.02,
            "{black} black, {white} white"
        );
        assert_eq!(out, impulsive(400, 128, 0.2, 1.0, 1));
        assert_ne!(out, impulsive(400, 128, 0.2, 1.0, 2));
    }

    #[test]
    fn impulse_noise_on_a_share_of_the_frames_leaves_the_rest_as_rendered() {
        let clean = |out: &[u8]| {
            out.chunks_exact(1000)
                .filter(|f| f.iter().all(|&g| g == 128))
                .count()
        };
        // q below 0.0005 rounds to no pixel: 1 frame in 400 at 0.2 stays clean by chance.
        let quarter = impulsive(2000, 128, 0.2, 0.25, 3);
        let expected = 2000.0 * (0.75 + 0.25 / 400.0);
        let got = clean(&quarter) as f64;
        assert!(
            (got - expected).abs() < 80.0,
            "{got} clean of 2000 at share 0.25, expected {expected}"
        );
        assert!(clean(&impulsive(2000, 128, 0.2, 1.0, 3)) < 20);
    }

    /// A frame whose every pixel tells where it is: 16·y + x.
    #[test]
    fn gain_jitter_maps_each_frame_affinely_into_the_range_and_spares_the_rest() {
        // Each frame a ramp 0..=255, so its image under the map shows the gain and offset.
        let ramp: Vec<u8> = (0..=255).collect();
        let jittered = |max_loss: f64, share: f64, seed: u64| {
            let mut frames = ramp.repeat(200);
            add_gain_jitter(
                &mut frames,
                256,
                max_loss,
                share,
                &mut Pcg64Mcg::seed_from_u64(seed),
            );
            frames
        };
        let frames = jittered(0.6, 1.0, 3);
        let mut widths = Vec::new();
        for frame in frames.chunks_exact(256) {
            // Monotone (an affine map of positive gain), within [0, 255] by construction,
            // and squeezed by at most 60% of the range.
            assert!(frame.windows(2).all(|p| p[0] <= p[1]), "{frame:?}");
            let width = (frame[255] - frame[0]) as f64;
            assert!((0.4 * 255.0 - 1.0..=255.0).contains(&width), "{width}");
            // Affine: the middle lies halfway between the ends, to rounding.
            let mid = (frame[0] as f64 + frame[255] as f64) / 2.0;
            assert!((frame[128] as f64 - mid).abs() <= 1.5, "{frame:?}");
            widths.push(width);
        }
        // Each frame draws its own gain, across the whole allowed interval.
        let (lo, hi) = widths
            .iter()
            .fold((255.0f64, 0.0f64), |(a, b), &w| (a.min(w), b.max(w)));
        assert!(lo < 0.45 * 255.0 && hi > 0.95 * 255.0, "{lo} {hi}");
        // Offsets spread too: some frames start well above black, some at it.
        let starts: Vec<u8> = frames.chunks_exact(256).map(|f| f[0]).collect();
        assert!(
            starts.iter().any(|&s| s > 60) && starts.contains(&0),
            "{starts:?}"
        );
        // The RNG fixes it; another seed gives other frames.
        assert_eq!(frames, jittered(0.6, 1.0, 3));
        assert_ne!(frames, jittered(0.6, 1.0, 4));
        // With a share, the frames not drawn stay as rendered, the drawn ones do not.
        let some = jittered(0.6, 0.3, 5);
        let untouched = some.chunks_exact(256).filter(|f| *f == &ramp[..]).count();
        assert!(
            (30..=100).contains(&(200 - untouched)),
            "{untouched} of 200 untouched"
        );
    }

    #[test]
    fn a_cutout_is_one_flat_rectangle_of_the_drawn_size_in_each_drawn_frame() {
        let [h, w] = [86, 155];
        // A ramp whose every pixel differs from its neighbours, so the cutout's extent shows.
        let frame: Vec<u8> = (0..h * w)
            .map(|i| ((i * 7 + i / w * 3) % 251) as u8)
            .collect();
        let cut = |share: f64, seed: u64| {
            let mut frames = frame.repeat(300);
            add_cutout(
                &mut frames,
                [h, w],
                30,
                share,
                &mut Pcg64Mcg::seed_from_u64(seed),
            );
            frames
        };
        let frames = cut(1.0, 7);
        let (mut sides, mut greys) = (Vec::new(), Vec::new());
        for out in frames.chunks_exact(h * w) {
            // The changed pixels' bounding box is the rectangle (a pixel of the ramp that
            // happens to equal the grey stays "unchanged", so the box is taken over all
            // pixels of that grey inside the changed ones' span).
            let changed: Vec<usize> = (0..h * w).filter(|&i| out[i] != frame[i]).collect();
            assert!(!changed.is_empty(), "a drawn frame left as it was");
            let grey = out[changed[0]];
            let (x0, x1) = changed
                .iter()
                .fold((w, 0), |(a, b), &i| (a.min(i % w), b.max(i % w)));
            let (y0, y1) = changed
                .iter()
                .fold((h, 0), |(a, b), &i| (a.min(i / w), b.max(i / w)));
            for y in 0..h {
                for x in 0..w {
                    let inside = (x0..=x1).contains(&x) && (y0..=y1).contains(&y);
                    let got = out[y * w + x];
                    if inside {
                        assert_eq!(got, grey, "({x}, {y}) inside the cutout");
                    } else {
                        assert_eq!(got, frame[y * w + x], "({x}, {y}) outside the cutout");
                    }
                }
            }
            let (cw, ch) = (x1 - x0 + 1, y1 - y0 + 1);
            // A ramp pixel equal to the grey on the rectangle's edge can shrink the box by a
            // row or a column, rarely; the sides stay within [10, 30] but for that.
            assert!(
                (9..=30).contains(&cw) && (9..=30).contains(&ch),
                "{cw} × {ch}"
            );
            sides.extend([cw, ch]);
            greys.push(grey);
        }
        // Sizes and greys spread over their ranges, dark and light both.
        assert!(sides.iter().any(|&s| s <= 12) && sides.iter().any(|&s| s >= 28));
        assert!(greys.iter().any(|&g| g < 40) && greys.iter().any(|&g| g > 215));
        assert_eq!(frames, cut(1.0, 7));
        assert_ne!(frames, cut(1.0, 8));
        // With a share, the frames not drawn stay as rendered.
        let some = cut(0.25, 9);
        let untouched = some
            .chunks_exact(h * w)
            .filter(|f| *f == &frame[..])
            .count();
        assert!(
            (195..=255).contains(&untouched),
            "{untouched} of 300 untouched"
        );
    }

    fn ramp([h, w]: [usize; 2]) -> Vec<u8> {
        (0..h * w).map(|i| (16 * (i / w) + i % w) as u8).collect()
    }

    #[test]
    fn a_shift_moves_the_content_and_repeats_the_edge_into_the_gap() {
        let [h, w] = [5, 7];
        let src = ramp([h, w]);
        for (dx, dy) in [(0, 0), (2, 1), (-3, -2), (1, -4), (7, 0), (-9, 6)] {
            let mut out = vec![0; h * w];
            shift_frame(&src, &mut out, [h, w], [dx, dy]);
            for y in 0..h {
                for x in 0..w {
                    let sy = (y as isize + dy).clamp(0, h as isize - 1) as usize;
                    let sx = (x as isize + dx).clamp(0, w as isize - 1) as usize;
                    assert_eq!(
                        out[y * w + x],
                        src[sy * w + sx],
                        "shift ({dx}, {dy}) at ({x}, {y})"
                    );
                }
            }
        }
    }

    #[test]
    fn each_frame_draws_its_own_shift_within_the_bound_and_the_rng_fixes_it() {
        let [h, w] = [9, 12];
        let frames = 400;
        let src = ramp([h, w]);
        let shifted = |seed| {
            let mut all: Vec<u8> = src.repeat(frames);
            let mut rng = Pcg64Mcg::seed_from_u64(seed);
            shift_randomly(&mut all, [h, w], 2, &mut Vec::new(), &mut rng);
            all
        };
        let out = shifted(1);
        // The centre pixel (x 6, y 4) of each frame names the offset it was read from.
        let mut seen = std::collections::BTreeSet::new();
        for frame in out.chunks_exact(h * w) {
            let centre = frame[4 * w + 6] as isize;
            let (dy, dx) = (centre / 16 - 4, centre % 16 - 6);
            assert!(dx.abs() <= 2 && dy.abs() <= 2, "offset ({dx}, {dy})");
            let mut expected = vec![0; h * w];
            shift_frame(&src, &mut expected, [h, w], [dx, dy]);
            assert_eq!(frame, &expected[..], "not one shift of the whole frame");
            seen.insert((dx, dy));
        }
        assert_eq!(seen.len(), 25, "offsets drawn: {seen:?}");
        assert_eq!(out, shifted(1));
        assert_ne!(out, shifted(2));
    }
}
