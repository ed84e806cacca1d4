//! Observation normalisation, folded into the u8 → f32 conversion: the seed's "Norm" (one
//! running mean and standard deviation over every pixel seen; the frames have one channel),
//! each frame standardised by its own mean and standard deviation ([`NormScope::Frame`]), or
//! each pixel by its neighbourhood's ([`NormScope::Local`]).

use std::cell::RefCell;

use burn::prelude::*;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Added to the standard deviation (the seed's ε).
pub const NORM_EPSILON: f64 = 1e-8;

/// Added to a frame's (or a neighbourhood's) variance (in [0, 1] units) before its square
/// root under [`NormScope::Frame`] and [`NormScope::Local`], so that a flat frame (a wall filling the view) is not blown up:
/// 0.01², under a tenth of the standard deviation of the dimmest evaluation frames.
pub const FRAME_VARIANCE_FLOOR: f64 = 1e-4;

/// Side in pixels of the square neighbourhood that standardises a pixel under
/// [`NormScope::Local`] (clipped at the frame's border): the 9×9 of local contrast
/// normalisation in Jarrett et al. (2009) and Pinto et al. (2008), not tuned to any
/// evaluation condition.
pub const LOCAL_WINDOW: usize = 9;

/// Whose statistics standardise a frame (`forage-train --obs-norm`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum NormScope {
    /// Running statistics over every pixel trained on (the seed's, and ML-Agents'
    /// `normalize: true`): one affine map for all frames, frozen at evaluation.
    #[default]
    Running,
    /// Each frame by its own mean and standard deviation: a frame and any brightness or
    /// contrast change of it (`g·frame + c`, g > 0) look the same to the network.
    Frame,
    /// Each pixel by the mean and standard deviation of its [`LOCAL_WINDOW`]² neighbourhood
    /// (local contrast normalisation, as a retina's gain control works): brightness and
    /// contrast that change across the frame, slower than the window, look the same too.
    Local,
}

impl NormScope {
    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            NormScope::Running => "running",
            NormScope::Frame => "frame",
            NormScope::Local => "local",
        }
    }
}

/// Running mean and variance of pixel values scaled to [0, 1] (Chan et al.'s parallel
/// update, as ML-Agents and Stable-Baselines keep them), or per-frame standardisation.
/// Saved with checkpoints; frozen at evaluation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObsNorm {
    /// Whether frames are standardised; off, they are only scaled to [0, 1].
    pub enabled: bool,
    /// Whose statistics standardise a frame (checkpoints from before it are `Running`).
    #[serde(default)]
    pub scope: NormScope,
    /// Pixels seen.
    pub count: f64,
    /// Their mean.
    pub mean: f64,
    /// Their variance.
    pub var: f64,
}

impl ObsNorm {
    /// No pixels seen yet: mean 0, variance 1 (so the first rollout sees frames / 255).
    pub fn new(enabled: bool) -> Self {
        ObsNorm {
            enabled,
            scope: NormScope::Running,
            count: 0.0,
            mean: 0.0,
            var: 1.0,
        }
    }

    /// Scoped with `scope` (a builder step).
    pub fn with_scope(mut self, scope: NormScope) -> Self {
        self.scope = scope;
        self
    }

    /// `(a, b)` such that a pixel `p` (0..=255) of one frame becomes `a·p + b`;
    /// `frame_stats` gives that frame's mean and variance in [0, 1] units, and is called
    /// only under [`NormScope::Frame`]. Not for [`NormScope::Local`], whose map is not one
    /// per frame ([`Self::convert`] and [`Self::convert_unit`] take it apart).
    pub fn frame_affine(&self, frame_stats: impl FnOnce() -> (f64, f64)) -> (f32, f32) {
        if !self.enabled {
            return (1.0 / 255.0, 0.0);
        }
        let (mean, inv) = match self.scope {
            NormScope::Running => (self.mean, 1.0 / (self.var.sqrt() + NORM_EPSILON)),
            NormScope::Frame => {
                let (mean, var) = frame_stats();
                (mean, 1.0 / (var + FRAME_VARIANCE_FLOOR).sqrt())
            }
            NormScope::Local => unreachable!("local standardisation is per pixel, not per frame"),
        };
        ((inv / 255.0) as f32, (-mean * inv) as f32)
    }

    /// Writes `frames` (u8, frames of `h·w` pixels each) as normalised f32 into `out`: the
    /// one pass over the pixels (two under [`NormScope::Frame`]: the frame's sums first;
    /// under [`NormScope::Local`] a pass for the neighbourhood sums, another to standardise).
    /// Frames are converted in parallel on rayon's pool: each frame's pixels depend on that
    /// frame alone, so the result is the same bits however the frames are shared out.
    pub fn convert(&self, frames: &[u8], [h, w]: [usize; 2], out: &mut [f32]) {
        let pixels = h * w;
        out.par_chunks_exact_mut(pixels)
            .zip(frames.par_chunks_exact(pixels))
            .for_each(|(out, frame)| self.convert_frame(frame, [h, w], out));
    }

    /// [`Self::convert`] of one frame.
    fn convert_frame(&self, frame: &[u8], [h, w]: [usize; 2], out: &mut [f32]) {
        if self.enabled && self.scope == NormScope::Local {
            standardise_locally(frame, [h, w], out);
            return;
        }
        let (a, b) = self.frame_affine(|| pixel_stats(frame));
        for (o, &p) in out.iter_mut().zip(frame) {
            *o = a * p as f32 + b;
        }
    }

    /// Writes one frame already in [0, 1] units (`h·w`, as recorded sessions hold them)
    /// normalised into `out`, as [`Self::convert`] would the same frame in u8 (under
    /// [`NormScope::Local`] the frame is brought back to the 8 bits frames are rendered in).
    pub fn convert_unit(&self, frame: &[f32], [h, w]: [usize; 2], out: &mut [f32]) {
        if self.enabled && self.scope == NormScope::Local {
            UNIT_BYTES.with_borrow_mut(|bytes| {
                bytes.clear();
                bytes.extend(
                    frame
                        .iter()
                        .map(|&v| (v * 255.0).round().clamp(0.0, 255.0) as u8),
                );
                standardise_locally(bytes, [h, w], out);
            });
            return;
        }
        let (a, b) = self.frame_affine(|| unit_stats(frame.iter()));
        let scale = a * 255.0;
        for (o, &v) in out.iter_mut().zip(frame) {
            *o = scale * v + b;
        }
    }

    /// Folds the pixels of `frames` into the statistics (nothing when disabled or scoped
    /// to frames or neighbourhoods, which need none).
    pub fn update(&mut self, frames: &[u8]) {
        if !self.enabled || self.scope != NormScope::Running || frames.is_empty() {
            return;
        }
        let mut hist = [0u64; 256];
        for &p in frames {
            hist[p as usize] += 1;
        }
        let n = frames.len() as f64;
        let mean = hist
            .iter()
            .enumerate()
            .map(|(v, &c)| v as f64 / 255.0 * c as f64)
            .sum::<f64>()
            / n;
        let var = hist
            .iter()
            .enumerate()
            .map(|(v, &c)| (v as f64 / 255.0 - mean).powi(2) * c as f64)
            .sum::<f64>()
            / n;
        if self.count == 0.0 {
            (self.count, self.mean, self.var) = (n, mean, var);
            return;
        }
        let total = self.count + n;
        let delta = mean - self.mean;
        let m2 = self.var * self.count + var * n + delta * delta * self.count * n / total;
        self.mean += delta * n / total;
        self.var = m2 / total;
        self.count = total;
    }

    /// `frames` (u8, `[batch, h, w]`) as a normalised `[batch, 1, h, w]` tensor, converted
    /// straight into the tensor's buffer: the one pass over the pixels.
    pub fn frames_tensor<B: Backend>(
        &self,
        frames: &[u8],
        [h, w]: [usize; 2],
        device: &B::Device,
    ) -> Tensor<B, 4> {
        let mut data = vec![0.0f32; frames.len()];
        self.convert(frames, [h, w], &mut data);
        Tensor::from_data(
            TensorData::new(data, [frames.len() / (h * w), 1, h, w]),
            device,
        )
    }

    /// The frames of rollout samples `picks` (each `h·w` bytes at its index in `store`) as
    /// one normalised `[picks, 1, h, w]` tensor, converted from the rollout straight into the
    /// tensor's buffer (no gathered copy of the bytes first).
    pub fn picked_frames_tensor<B: Backend>(
        &self,
        store: &[u8],
        picks: &[usize],
        [h, w]: [usize; 2],
        device: &B::Device,
    ) -> Tensor<B, 4> {
        let pixels = h * w;
        let mut data = vec![0.0f32; picks.len() * pixels];
        data.par_chunks_exact_mut(pixels)
            .zip(picks.par_iter())
            .for_each(|(out, &i)| {
                self.convert_frame(&store[i * pixels..(i + 1) * pixels], [h, w], out)
            });
        Tensor::from_data(TensorData::new(data, [picks.len(), 1, h, w]), device)
    }
}

/// Mean and variance of one frame's pixels in [0, 1] units (integer sums: exact, and one
/// multiply-add a pixel).
pub fn pixel_stats(frame: &[u8]) -> (f64, f64) {
    let (sum, sum_sq) = frame.iter().fold((0u64, 0u64), |(s, q), &p| {
        let p = p as u64;
        (s + p, q + p * p)
    });
    let n = frame.len().max(1) as f64;
    let mean = sum as f64 / n;
    let var = (sum_sq as f64 / n - mean * mean).max(0.0);
    (mean / 255.0, var / (255.0 * 255.0))
}

thread_local! {
    /// Summed-area tables of the pixels and their squares, `(h + 1)·(w + 1)` each, and one
    /// output row's prefix sums of its windows' columns for each, kept between frames so that
    /// the conversion allocates once per thread and frame size.
    static AREA_SUMS: RefCell<LocalScratch> = RefCell::new(LocalScratch::default());
    /// A frame in [0, 1] units brought back to its 8 bits, for [`ObsNorm::convert_unit`].
    static UNIT_BYTES: RefCell<Vec<u8>> = const { RefCell::new(Vec::new()) };
}

#[derive(Default)]
struct LocalScratch {
    sums: Vec<u32>,
    squares: Vec<u32>,
    column_sums: Vec<u32>,
    column_squares: Vec<u32>,
}

/// Writes `frame` (`h·w` pixels, row by row) into `out` with each pixel standardised by the
/// mean and variance of the [`LOCAL_WINDOW`]² square around it, clipped at the border (the
/// pixels inside the frame count): `(v - mean) / sqrt(var + FRAME_VARIANCE_FLOOR)` in [0, 1]
/// units. The window sums come from summed-area tables of integers (exact: a frame's
/// squares sum to under 2³² up to 66,000 pixels): for each output row the table's
/// rows at the window's top and bottom are differenced once, then each window is two
/// lookups; across the frame's interior columns that is a vectorised pass of shifted slices.
pub fn standardise_locally(frame: &[u8], [h, w]: [usize; 2], out: &mut [f32]) {
    assert_eq!(frame.len(), h * w, "a frame of {h}×{w}");
    assert_eq!(out.len(), h * w, "an output of {h}×{w}");
    assert!(
        (h * w) as u64 * 255 * 255 <= u32::MAX as u64,
        "a frame of {h}×{w} is too large for 32-bit window sums"
    );
    AREA_SUMS.with_borrow_mut(|scratch| {
        let stride = w + 1;
        let LocalScratch {
            sums,
            squares,
            column_sums,
            column_squares,
        } = scratch;
        sums.clear();
        sums.resize(stride * (h + 1), 0);
        squares.clear();
        squares.resize(stride * (h + 1), 0);
        column_sums.resize(stride, 0);
        column_squares.resize(stride, 0);
        for (y, row) in frame.chunks_exact(w).enumerate() {
            let (mut row_sum, mut row_square) = (0u32, 0u32);
            for (x, &p) in row.iter().enumerate() {
                let p = p as u32;
                row_sum += p;
                row_square += p * p;
                let at = (y + 1) * stride + x + 1;
                sums[at] = sums[at - stride] + row_sum;
                squares[at] = squares[at - stride] + row_square;
            }
        }
        let half = LOCAL_WINDOW / 2;
        let floor = FRAME_VARIANCE_FLOOR as f32 * 255.0 * 255.0;
        // The columns whose windows the border does not clip.
        let inner = if w >= LOCAL_WINDOW {
            half..w - half
        } else {
            0..0
        };
        for (y, (row, out_row)) in frame
            .chunks_exact(w)
            .zip(out.chunks_exact_mut(w))
            .enumerate()
        {
            let (y0, y1) = (y.saturating_sub(half), (y + half + 1).min(h));
            let rows = (y1 - y0) as u32;
            // The table's rows at the window's bottom and top differenced: prefix sums along
            // the row of the window's rows, so that a window is the difference of two.
            for (table, column) in [
                (&*sums, &mut *column_sums),
                (&*squares, &mut *column_squares),
            ] {
                let (top, bottom) = (
                    &table[y0 * stride..][..stride],
                    &table[y1 * stride..][..stride],
                );
                for ((c, &b), &t) in column.iter_mut().zip(bottom).zip(top) {
                    *c = b - t;
                }
            }
            let standardise = |p: u8, sum: u32, square: u32, n: u32| {
                // n·Σp² - Σ² ≥ 0 (Cauchy-Schwarz) and under 2³² for a window of 81.
                let spread = (n * square - sum * sum) as f32;
                let centred = (n * p as u32) as f32 - sum as f32;
                let n = n as f32;
                centred / (spread + floor * n * n).sqrt()
            };
            // The interior columns, whose windows are all LOCAL_WINDOW wide.
            if !inner.is_empty() {
                let n = rows * LOCAL_WINDOW as u32;
                let span = inner.len();
                let sums_right = &column_sums[inner.start + half + 1..][..span];
                let sums_left = &column_sums[inner.start - half..][..span];
                let squares_right = &column_squares[inner.start + half + 1..][..span];
                let squares_left = &column_squares[inner.start - half..][..span];
                for ((((o, &p), (&sr, &sl)), &qr), &ql) in out_row[inner.clone()]
                    .iter_mut()
                    .zip(&row[inner.clone()])
                    .zip(sums_right.iter().zip(sums_left))
                    .zip(squares_right)
                    .zip(squares_left)
                {
                    *o = standardise(p, sr - sl, qr - ql, n);
                }
            }
            // The columns at the border, whose windows it clips.
            for x in (0..w).filter(|x| !inner.contains(x)) {
                let (x0, x1) = (x.saturating_sub(half), (x + half + 1).min(w));
                let sum = column_sums[x1] - column_sums[x0];
                let square = column_squares[x1] - column_squares[x0];
                out_row[x] = standardise(row[x], sum, square, rows * (x1 - x0) as u32);
            }
        }
    });
}

/// Mean and variance of one frame already in [0, 1] units.
pub fn unit_stats<'a>(frame: impl Iterator<Item = &'a f32> + Clone) -> (f64, f64) {
    let (mut n, mut sum) = (0usize, 0.0f64);
    for &v in frame.clone() {
        n += 1;
        sum += v as f64;
    }
    let mean = sum / n.max(1) as f64;
    let var = frame.map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n.max(1) as f64;
    (mean, var)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn running_statistics_equal_those_of_all_pixels_at_once() {
        let a: Vec<u8> = (0..1000).map(|i| (i * 7 % 256) as u8).collect();
        let b: Vec<u8> = (0..500).map(|i| (i * 13 % 200) as u8).collect();
        let mut parts = ObsNorm::new(true);
        parts.update(&a);
        parts.update(&b);
        let mut whole = ObsNorm::new(true);
        whole.update(&[a, b].concat());
        assert!((parts.mean - whole.mean).abs() < 1e-12);
        assert!((parts.var - whole.var).abs() < 1e-12);
        // Normalised pixels have mean 0 and variance 1.
        let frames: Vec<u8> = (0..1000).map(|i| (i * 7 % 256) as u8).collect();
        let mut norm = ObsNorm::new(true);
        norm.update(&frames);
        let mut out = vec![0.0; frames.len()];
        norm.convert(&frames, [1, frames.len()], &mut out);
        let m = out.iter().map(|&x| x as f64).sum::<f64>() / 1000.0;
        let v = out.iter().map(|&x| (x as f64 - m).powi(2)).sum::<f64>() / 1000.0;
        assert!(m.abs() < 1e-5 && (v - 1.0).abs() < 1e-4, "{m} {v}");
    }

    #[test]
    fn disabled_it_only_scales_to_the_unit_interval() {
        let mut norm = ObsNorm::new(false);
        norm.update(&[0, 255]);
        let mut out = [0.0; 2];
        norm.convert(&[0, 255], [1, 2], &mut out);
        assert_eq!(out, [0.0, 1.0]);
        assert_eq!(norm.count, 0.0);
    }

    #[test]
    fn frame_scope_standardises_each_frame_by_its_own_statistics() {
        let norm = ObsNorm::new(true).with_scope(NormScope::Frame);
        let frame: Vec<u8> = (0..1000).map(|i| (40 + i * 7 % 120) as u8).collect();
        // The same frame at a third of its contrast and brighter: (p - 100) / 3 + 200.
        let faded: Vec<u8> = frame.iter().map(|&p| (p as i32 / 3 + 167) as u8).collect();
        let frames = [frame.as_slice(), faded.as_slice()].concat();
        let mut out = vec![0.0; frames.len()];
        norm.convert(&frames, [20, 50], &mut out);
        for half in out.chunks_exact(1000) {
            let m = half.iter().map(|&x| x as f64).sum::<f64>() / 1000.0;
            let v = half.iter().map(|&x| (x as f64 - m).powi(2)).sum::<f64>() / 1000.0;
            assert!(
                m.abs() < 1e-4 && (v - 1.0).abs() < 0.06,
                "mean {m}, variance {v}"
            );
        }
        // Integer division by 3 rounds, so the two agree to a third of a grey level.
        let (plain, dim) = out.split_at(1000);
        let worst = plain
            .iter()
            .zip(dim)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max);
        assert!(worst < 0.1, "largest difference {worst}");
        // And the statistics of frames are not kept.
        let mut kept = norm.clone();
        kept.update(&frames);
        assert_eq!(kept, norm);
    }

    /// A 30×40 frame of checks and a ramp, and the same frame under a brightness and
    /// contrast that change slowly across it (gain 0.4 → 0.6 left to right, offset 0 → 0.3
    /// top to bottom): what local standardisation is for.
    fn frame_and_its_shaded_copy() -> (Vec<u8>, Vec<u8>) {
        let [h, w] = [30, 40];
        let frame: Vec<u8> = (0..h * w)
            .map(|i| {
                let (y, x) = (i / w, i % w);
                (60 + 100 * ((x / 3 + y / 4) % 2) + x) as u8
            })
            .collect();
        let shaded = frame
            .iter()
            .enumerate()
            .map(|(i, &p)| {
                let (y, x) = ((i / w) as f32, (i % w) as f32);
                let gain = 0.4 + 0.2 * x / w as f32;
                let offset = 0.3 * y / h as f32;
                ((gain * p as f32 / 255.0 + offset) * 255.0).round() as u8
            })
            .collect();
        (frame, shaded)
    }

    #[test]
    fn local_scope_undoes_brightness_and_contrast_that_change_across_the_frame() {
        let (frame, shaded) = frame_and_its_shaded_copy();
        let shape = [30, 40];
        let convert = |scope: NormScope, frame: &[u8]| {
            let mut out = vec![0.0; frame.len()];
            ObsNorm::new(true)
                .with_scope(scope)
                .convert(frame, shape, &mut out);
            out
        };
        let largest_difference = |scope| {
            let (a, b) = (convert(scope, &frame), convert(scope, &shaded));
            a.iter()
                .zip(&b)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f32::max)
        };
        let local = largest_difference(NormScope::Local);
        let whole = largest_difference(NormScope::Frame);
        // Nearly constant within a window, so nearly undone there (0.30 measured, in
        // deviations); over the whole frame, not at all (1.60).
        assert!(
            local < 0.4 && whole > 4.0 * local,
            "local {local}, frame {whole}"
        );
        // The frames' own structure survives: neighbourhoods are standardised, not flattened.
        let out = convert(NormScope::Local, &frame);
        let var = out.iter().map(|&v| (v as f64).powi(2)).sum::<f64>() / out.len() as f64;
        assert!(var > 0.5, "{var}");
        // A frame in [0, 1] units converts as the same frame in u8 does.
        let unit: Vec<f32> = frame.iter().map(|&p| p as f32 / 255.0).collect();
        let mut from_unit = vec![0.0; unit.len()];
        ObsNorm::new(true)
            .with_scope(NormScope::Local)
            .convert_unit(&unit, shape, &mut from_unit);
        assert_eq!(from_unit, out);
    }

    #[test]
    fn a_local_window_is_the_mean_and_deviation_of_its_pixels() {
        // Frames wider and taller than the window, one narrower than it, one row, and the
        // frame the arenas render.
        for [h, w] in [[12, 14], [12, 6], [1, 20], [86, 155]] {
            let frame: Vec<u8> = (0..h * w).map(|i| (i * 37 % 256) as u8).collect();
            let mut out = vec![0.0f32; h * w];
            ObsNorm::new(true)
                .with_scope(NormScope::Local)
                .convert(&frame, [h, w], &mut out);
            // Each pixel against its window summed directly, the border clipping it.
            let r = (LOCAL_WINDOW / 2) as i64;
            for y in 0..h as i64 {
                for x in 0..w as i64 {
                    let window: Vec<f64> = (y - r..=y + r)
                        .flat_map(|wy| (x - r..=x + r).map(move |wx| (wy, wx)))
                        .filter(|&(wy, wx)| {
                            (0..h as i64).contains(&wy) && (0..w as i64).contains(&wx)
                        })
                        .map(|(wy, wx)| frame[wy as usize * w + wx as usize] as f64 / 255.0)
                        .collect();
                    let n = window.len() as f64;
                    let mean = window.iter().sum::<f64>() / n;
                    let var = window.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
                    let v = frame[y as usize * w + x as usize] as f64 / 255.0;
                    let expected = (v - mean) / (var + FRAME_VARIANCE_FLOOR).sqrt();
                    let got = out[y as usize * w + x as usize] as f64;
                    assert!(
                        (got - expected).abs() < 1e-5,
                        "{h}×{w} at ({y}, {x}): {got} against {expected}"
                    );
                }
            }
        }
    }

    #[test]
    fn checkpoints_from_before_the_scope_read_as_running() {
        let old = r#"{"enabled":true,"count":5.0,"mean":0.5,"var":0.04}"#;
        let norm: ObsNorm = serde_json::from_str(old).unwrap();
        assert_eq!(norm.scope, NormScope::Running);
    }
}
