//! Running observation normalisation (the seed's "Norm"): one mean and standard deviation
//! over every pixel (the frames have one channel), folded into the u8 → f32 conversion.

use burn::prelude::*;
use serde::{Deserialize, Serialize};

/// Added to the standard deviation (the seed's ε).
pub const NORM_EPSILON: f64 = 1e-8;

/// Running mean and variance of pixel values scaled to [0, 1] (Chan et al.'s parallel
/// update, as ML-Agents and Stable-Baselines keep them). Saved with checkpoints; frozen at
/// evaluation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObsNorm {
    /// Whether the statistics are applied (and updated); off, frames are only scaled to [0, 1].
    pub enabled: bool,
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
            count: 0.0,
            mean: 0.0,
            var: 1.0,
        }
    }

    /// `(a, b)` such that a pixel `p` becomes `a·p + b`.
    pub fn affine(&self) -> (f32, f32) {
        if !self.enabled {
            return (1.0 / 255.0, 0.0);
        }
        let inv = 1.0 / (self.var.sqrt() + NORM_EPSILON);
        ((inv / 255.0) as f32, (-self.mean * inv) as f32)
    }

    /// Writes `frames` (u8) as normalised f32 into `out`: the one pass over the pixels.
    pub fn convert(&self, frames: &[u8], out: &mut [f32]) {
        let (a, b) = self.affine();
        for (o, &p) in out.iter_mut().zip(frames) {
            *o = a * p as f32 + b;
        }
    }

    /// Folds the pixels of `frames` into the statistics (nothing when disabled).
    pub fn update(&mut self, frames: &[u8]) {
        if !self.enabled || frames.is_empty() {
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
        self.convert(frames, &mut data);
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
            self.convert(&store[i * pixels..(i + 1) * pixels], out);
        }
        Tensor::from_data(TensorData::new(data, [picks.len(), 1, h, w]), device)
    }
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
        norm.convert(&frames, &mut out);
        let m = out.iter().map(|&x| x as f64).sum::<f64>() / 1000.0;
        let v = out.iter().map(|&x| (x as f64 - m).powi(2)).sum::<f64>() / 1000.0;
        assert!(m.abs() < 1e-5 && (v - 1.0).abs() < 1e-4, "{m} {v}");
    }

    #[test]
    fn disabled_it_only_scales_to_the_unit_interval() {
        let mut norm = ObsNorm::new(false);
        norm.update(&[0, 255]);
        let mut out = [0.0; 2];
        norm.convert(&[0, 255], &mut out);
        assert_eq!(out, [0.0, 1.0]);
        assert_eq!(norm.count, 0.0);
    }
}
