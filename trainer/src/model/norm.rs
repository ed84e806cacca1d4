//! Observation normalisation, folded into the u8 → f32 conversion: the seed's "Norm" (one
//! running mean and standard deviation over every pixel seen; the frames have one channel),
//! or each frame standardised by its own mean and standard deviation ([`NormScope::Frame`]).

use burn::prelude::*;
use serde::{Deserialize, Serialize};

/// Added to the standard deviation (the seed's ε).
pub const NORM_EPSILON: f64 = 1e-8;

/// Added to a frame's variance (in [0, 1] units) before its square root under
/// [`NormScope::Frame`], so that a flat frame (a wall filling the view) is not blown up:
/// 0.01², under a tenth of the standard deviation of the dimmest evaluation frames.
pub const FRAME_VARIANCE_FLOOR: f64 = 1e-4;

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
}

impl NormScope {
    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            NormScope::Running => "running",
            NormScope::Frame => "frame",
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
    /// only under [`NormScope::Frame`].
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
        };
        ((inv / 255.0) as f32, (-mean * inv) as f32)
    }

    /// Writes `frames` (u8, frames of `pixels` each) as normalised f32 into `out`: the one
    /// pass over the pixels (two under [`NormScope::Frame`]: the frame's sums first).
    pub fn convert(&self, frames: &[u8], pixels: usize, out: &mut [f32]) {
        for (out, frame) in out
            .chunks_exact_mut(pixels)
            .zip(frames.chunks_exact(pixels))
        {
            let (a, b) = self.frame_affine(|| pixel_stats(frame));
            for (o, &p) in out.iter_mut().zip(frame) {
                *o = a * p as f32 + b;
            }
        }
    }

    /// Folds the pixels of `frames` into the statistics (nothing when disabled or scoped
    /// to frames, which need none).
    pub fn update(&mut self, frames: &[u8]) {
        if !self.enabled || self.scope == NormScope::Frame || frames.is_empty() {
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
        self.convert(frames, h * w, &mut data);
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
        for (out, &i) in data.chunks_exact_mut(pixels).zip(picks) {
            self.convert(&store[i * pixels..(i + 1) * pixels], pixels, out);
        }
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
        norm.convert(&frames, frames.len(), &mut out);
        let m = out.iter().map(|&x| x as f64).sum::<f64>() / 1000.0;
        let v = out.iter().map(|&x| (x as f64 - m).powi(2)).sum::<f64>() / 1000.0;
        assert!(m.abs() < 1e-5 && (v - 1.0).abs() < 1e-4, "{m} {v}");
    }

    #[test]
    fn disabled_it_only_scales_to_the_unit_interval() {
        let mut norm = ObsNorm::new(false);
        norm.update(&[0, 255]);
        let mut out = [0.0; 2];
        norm.convert(&[0, 255], 2, &mut out);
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
        norm.convert(&frames, 1000, &mut out);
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

    #[test]
    fn checkpoints_from_before_the_scope_read_as_running() {
        let old = r#"{"enabled":true,"count":5.0,"mean":0.5,"var":0.04}"#;
        let norm: ObsNorm = serde_json::from_str(old).unwrap();
        assert_eq!(norm.scope, NormScope::Running);
    }
}
