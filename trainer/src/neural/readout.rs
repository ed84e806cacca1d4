//! The organisers' neural readout, step by step: folds, a sparse random projection, ridge
//! regression, boxcar smoothing, Pearson r.
//!
//! Layers arrive as the encoder makes them, a batch of frames at a time ([`LayerReadout::feed`]):
//! each fold projects the batch at once and keeps only what its ridge fit needs (the Gram
//! matrix and cross products of its training bins, its test bins' projected features), so no
//! `[T, features]` matrix of a layer is ever held.

use std::ops::Range;

use faer::linalg::matmul::matmul;
use faer::linalg::solvers::Solve;
use faer::{Accum, Mat, MatRef, Par, Side};
use ndarray::Array2;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use rayon::prelude::*;

/// The readout's settings; the defaults are the organisers'.
#[derive(Clone, Debug, PartialEq)]
pub struct ReadoutConfig {
    /// Contiguous folds of the kept bins (the last takes the remainder). Default 5.
    pub folds: usize,
    /// Ridge penalty α (the intercept is not penalised). Default 1.
    pub alpha: f64,
    /// Width in bins of the boxcar both predictions and spikes are smoothed with. Default 20.
    pub smoothing: usize,
    /// ε of the projection's size k = ceil(4·ln(n_train) / ε²). Default 0.2.
    pub epsilon: f64,
    /// Project the features (Li's very sparse projection, density 1/√features) or fit on them
    /// as they are. Default true.
    pub project: bool,
    /// Fold f's projection is seeded `seed + f`. Default 0.
    pub seed: u64,
}

impl Default for ReadoutConfig {
    fn default() -> Self {
        ReadoutConfig {
            folds: 5,
            alpha: 1.0,
            smoothing: 20,
            epsilon: 0.2,
            project: true,
            seed: 0,
        }
    }
}

/// Fold `f` of `bins` kept bins: `bins / folds` each, the last taking the remainder.
pub fn fold_range(bins: usize, folds: usize, f: usize) -> Range<usize> {
    let size = bins / folds;
    let start = f * size;
    start..if f + 1 == folds { bins } else { start + size }
}

/// k = ceil(4·ln(n) / ε²), the projection's size for `n` training bins.
pub fn projection_dims(n_train: usize, epsilon: f64) -> usize {
    (4.0 * (n_train as f64).ln() / (epsilon * epsilon)).ceil() as usize
}

/// Li, Hastie and Church's very sparse random projection, as scikit-learn's
/// `SparseRandomProjection` draws it: each entry is ±√(1/density)/√k with probability
/// density/2 each, 0 otherwise, density = 1/√features. Held by input column: the nonzero
/// outputs of each input feature.
pub struct SparseProjection {
    k: usize,
    columns: Vec<Vec<(u32, f32)>>,
}

impl SparseProjection {
    /// A `features → k` projection seeded by `seed`.
    pub fn new(features: usize, k: usize, seed: u64) -> SparseProjection {
        let density = 1.0 / (features as f64).sqrt();
        let value = ((1.0 / density).sqrt() / (k as f64).sqrt()) as f32;
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let columns = (0..features)
            .map(|_| {
                let mut nonzero = Vec::new();
                for i in 0..k {
                    let u: f64 = rng.random();
                    if u < density / 2.0 {
                        nonzero.push((i as u32, -value));
                    } else if u < density {
                        nonzero.push((i as u32, value));
                    }
                }
                nonzero
            })
            .collect();
        SparseProjection { k, columns }
    }

    /// Rows `x` `[rows, features]` projected into `out` `[rows, k]` (row-major).
    fn apply(&self, x: &[f32], features: usize, out: &mut [f64]) {
        out.par_chunks_mut(self.k)
            .zip(x.par_chunks(features))
            .for_each(|(o, row)| {
                o.fill(0.0);
                for (&v, column) in row.iter().zip(&self.columns) {
                    if v != 0.0 {
                        for &(i, w) in column {
                            o[i as usize] += f64::from(w * v);
                        }
                    }
                }
            });
    }
}

/// One fold's share of a layer: its projection and what its ridge fit needs.
struct FoldState {
    test: Range<usize>,
    projection: Option<SparseProjection>,
    /// Σ xxᵀ over training bins `[k, k]`.
    gram: Mat<f64>,
    /// Σ x yᵀ over training bins `[k, N]`.
    cross: Mat<f64>,
    /// Σ x over training bins.
    sum: Vec<f64>,
    /// The test bins' features `[n_test, k]`.
    test_rows: Mat<f64>,
}

/// One layer's readout over a session, fed a batch of bins at a time.
pub struct LayerReadout {
    /// The layer's name.
    pub name: String,
    /// Its flattened width.
    pub features: usize,
    folds: Vec<FoldState>,
    config: ReadoutConfig,
    scratch: Vec<f64>,
    /// Seconds spent in this layer's projections, fits and scoring (not the shared forward).
    seconds: f64,
}

/// A layer's result: Pearson r per neuron, averaged over folds.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct LayerScore {
    /// The layer.
    pub layer: String,
    /// Its flattened width.
    pub features: usize,
    /// The projection's size (the width itself without projection), fold 0's.
    pub dims: usize,
    /// The mean r over neurons.
    pub mean_r: f64,
    /// r per neuron.
    pub per_neuron: Vec<f64>,
    /// Seconds of this layer's readout (projections, normal equations, solves, scoring; the
    /// forward pass that makes every layer is timed apart).
    pub seconds: f64,
}

impl LayerReadout {
    /// A layer of `features` columns over `bins` kept bins and `neurons` neurons.
    pub fn new(
        name: &str,
        features: usize,
        bins: usize,
        neurons: usize,
        config: &ReadoutConfig,
    ) -> Self {
        let folds = (0..config.folds)
            .map(|f| {
                let test = fold_range(bins, config.folds, f);
                let n_train = bins - test.len();
                let (projection, k) = if config.project {
                    let k = projection_dims(n_train, config.epsilon);
                    (
                        Some(SparseProjection::new(features, k, config.seed + f as u64)),
                        k,
                    )
                } else {
                    (None, features)
                };
                FoldState {
                    projection,
                    gram: Mat::zeros(k, k),
                    cross: Mat::zeros(k, neurons),
                    sum: vec![0.0; k],
                    test_rows: Mat::zeros(test.len(), k),
                    test,
                }
            })
            .collect();
        LayerReadout {
            name: name.to_string(),
            features,
            folds,
            config: config.clone(),
            scratch: Vec::new(),
            seconds: 0.0,
        }
    }

    /// Takes the layer's features `x` `[rows.len(), features]` of kept bins `rows`; `spikes`
    /// is the session's `[T_kept, N]`.
    pub fn feed(&mut self, rows: Range<usize>, x: &[f32], spikes: &Array2<f64>) {
        let started = std::time::Instant::now();
        let (b, d) = (rows.len(), self.features);
        assert_eq!(x.len(), b * d, "{}: {} rows of {d}", self.name, b);
        let neurons = spikes.ncols();
        let y = spikes.as_slice().expect("row-major spikes");
        for fold in &mut self.folds {
            let k = fold.sum.len();
            // This batch's features in the fold's space: [b, k].
            self.scratch.resize(b * k, 0.0);
            match &fold.projection {
                Some(p) => p.apply(x, d, &mut self.scratch),
                None => {
                    for (o, &v) in self.scratch.iter_mut().zip(x) {
                        *o = f64::from(v);
                    }
                }
            }
            let p = MatRef::from_row_major_slice(&self.scratch, b, k);
            // The batch's rows split into training (before and after the test range) and test.
            let test_lo = fold.test.start.clamp(rows.start, rows.end) - rows.start;
            let test_hi = fold.test.end.clamp(rows.start, rows.end) - rows.start;
            for train in [0..test_lo, test_hi..b] {
                if train.is_empty() {
                    continue;
                }
                let pt = p.subrows(train.start, train.len());
                let yt = MatRef::from_row_major_slice(
                    &y[(rows.start + train.start) * neurons..(rows.start + train.end) * neurons],
                    train.len(),
                    neurons,
                );
                matmul(
                    fold.gram.as_mut(),
                    Accum::Add,
                    pt.transpose(),
                    pt,
                    1.0,
                    Par::rayon(0),
                );
                matmul(
                    fold.cross.as_mut(),
                    Accum::Add,
                    pt.transpose(),
                    yt,
                    1.0,
                    Par::rayon(0),
                );
                for r in 0..pt.nrows() {
                    for (i, s) in fold.sum.iter_mut().enumerate() {
                        *s += pt[(r, i)];
                    }
                }
            }
            if test_hi > test_lo {
                let at = rows.start + test_lo - fold.test.start;
                fold.test_rows
                    .as_mut()
                    .subrows_mut(at, test_hi - test_lo)
                    .copy_from(p.subrows(test_lo, test_hi - test_lo));
            }
        }
        self.seconds += started.elapsed().as_secs_f64();
    }

    /// Fits each fold's ridge, predicts its test bins and scores them against `spikes`
    /// `[T_kept, N]`.
    pub fn finish(self, spikes: &Array2<f64>) -> LayerScore {
        let started = std::time::Instant::now();
        let (bins, neurons) = spikes.dim();
        let mut total = vec![0.0; neurons];
        let dims = self.folds.first().map_or(0, |f| f.sum.len());
        for fold in self.folds {
            let k = fold.sum.len();
            let n_train = (bins - fold.test.len()) as f64;
            let mean_x: Vec<f64> = fold.sum.iter().map(|s| s / n_train).collect();
            let mut mean_y = vec![0.0; neurons];
            for t in (0..bins).filter(|t| !fold.test.contains(t)) {
                for (m, &v) in mean_y.iter_mut().zip(spikes.row(t)) {
                    *m += v;
                }
            }
            mean_y.iter_mut().for_each(|m| *m /= n_train);
            // Centred normal equations: (Xᶜᵀ Xᶜ + αI) W = Xᶜᵀ Yᶜ.
            let mut gram = fold.gram;
            let mut cross = fold.cross;
            for i in 0..k {
                for j in 0..k {
                    gram[(i, j)] -= n_train * mean_x[i] * mean_x[j];
                }
                gram[(i, i)] += self.config.alpha;
                for j in 0..neurons {
                    cross[(i, j)] -= n_train * mean_x[i] * mean_y[j];
                }
            }
            let weights = gram
                .llt(Side::Lower)
                .expect("XᵀX + αI is positive definite for α > 0")
                .solve(&cross); // [k, N]
            let intercept: Vec<f64> = (0..neurons)
                .map(|j| mean_y[j] - (0..k).map(|i| mean_x[i] * weights[(i, j)]).sum::<f64>())
                .collect();
            let mut predicted = &fold.test_rows * &weights; // [n_test, N]
            for r in 0..predicted.nrows() {
                for (j, b) in intercept.iter().enumerate() {
                    predicted[(r, j)] += b;
                }
            }
            let w = self.config.smoothing;
            for j in 0..neurons {
                let pred: Vec<f64> = (0..predicted.nrows()).map(|r| predicted[(r, j)]).collect();
                let truth: Vec<f64> = fold.test.clone().map(|t| spikes[(t, j)]).collect();
                total[j] += pearson(&boxcar_same(&pred, w), &boxcar_same(&truth, w));
            }
        }
        let folds = self.config.folds as f64;
        let per_neuron: Vec<f64> = total.iter().map(|r| r / folds).collect();
        LayerScore {
            layer: self.name,
            features: self.features,
            dims,
            mean_r: per_neuron.iter().sum::<f64>() / per_neuron.len().max(1) as f64,
            per_neuron,
            seconds: self.seconds + started.elapsed().as_secs_f64(),
        }
    }
}

/// `np.convolve(x, np.ones(w) / w, mode="same")`: output t averages inputs t − w/2 .. t +
/// (w − 1)/2 ... as numpy centres an even window, zeros outside.
pub fn boxcar_same(x: &[f64], w: usize) -> Vec<f64> {
    let n = x.len() as isize;
    // numpy's "same" keeps the full convolution from index (w − 1) / 2.
    let offset = ((w - 1) / 2) as isize;
    let mut prefix = vec![0.0; x.len() + 1];
    for (i, v) in x.iter().enumerate() {
        prefix[i + 1] = prefix[i] + v;
    }
    (0..n)
        .map(|t| {
            let hi = (t + offset).min(n - 1);
            let lo = (t + offset - w as isize + 1).max(0);
            if hi < lo {
                0.0
            } else {
                (prefix[hi as usize + 1] - prefix[lo as usize]) / w as f64
            }
        })
        .collect()
}

/// Pearson r with 1e-9 added to the denominator; NaN becomes 0 (the organisers' metric).
pub fn pearson(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let (mut cov, mut va, mut vb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        cov += (x - ma) * (y - mb);
        va += (x - ma) * (x - ma);
        vb += (y - mb) * (y - mb);
    }
    let r = cov / (va.sqrt() * vb.sqrt() + 1e-9);
    if r.is_nan() {
        0.0
    } else {
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn folds_are_contiguous_and_the_last_takes_the_remainder() {
        let ranges: Vec<_> = (0..5).map(|f| fold_range(23, 5, f)).collect();
        assert_eq!(ranges, [0..4, 4..8, 8..12, 12..16, 16..23]);
        assert_eq!(projection_dims(16000, 0.2), 969);
    }

    #[test]
    fn the_boxcar_is_numpys_same_mode() {
        // np.convolve([1, 2, 3, 4, 5, 6], np.ones(4) / 4, mode="same")
        // = [1.5, 2.5, 3.5, 4.5, 3.75] ... computed by hand: full = [1,3,6,10,14,18,15,11,6]/4,
        // "same" keeps 6 values from index (4 - 1) // 2 = 1.
        let got = boxcar_same(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], 4);
        let want = [3.0, 6.0, 10.0, 14.0, 18.0, 15.0].map(|v| v / 4.0);
        assert_eq!(got, want);
    }

    #[test]
    fn pearson_is_one_for_a_line_and_zero_for_a_constant() {
        assert!((pearson(&[1.0, 2.0, 3.0], &[2.0, 4.0, 6.0]) - 1.0).abs() < 1e-9);
        assert_eq!(pearson(&[1.0, 1.0, 1.0], &[2.0, 4.0, 6.0]), 0.0);
    }
}
