//! Orthogonal initialisation (Saxe et al. 2014), seeded, as PyTorch's `orthogonal_` does it.
//!
//! burn's own `Initializer::Orthogonal` runs its QR decomposition through tensor operations
//! and takes minutes for the 4,096 × 1,024 GLU layer of `resnet-glu`; this is a modified
//! Gram-Schmidt on plain vectors, and seeded by the caller, so the same seed builds the same
//! network.

use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use rand_pcg::Pcg64Mcg;

/// A `[rows, cols]` row-major matrix whose rows (if `rows ≤ cols`) or columns (otherwise) are
/// orthonormal, times `gain`.
pub fn orthogonal_matrix(rows: usize, cols: usize, gain: f64, rng: &mut Pcg64Mcg) -> Vec<f32> {
    // Orthonormalise the shorter side: `k` vectors of length `n`.
    let (k, n) = (rows.min(cols), rows.max(cols));
    let mut vectors: Vec<Vec<f64>> = (0..k)
        .map(|_| {
            (0..n)
                .map(|_| rng.sample::<f64, _>(StandardNormal))
                .collect()
        })
        .collect();
    for j in 0..k {
        let (done, rest) = vectors.split_at_mut(j);
        let v = &mut rest[0];
        for q in done.iter() {
            let dot: f64 = q.iter().zip(v.iter()).map(|(a, b)| a * b).sum();
            for (x, qx) in v.iter_mut().zip(q) {
                *x -= dot * qx;
            }
        }
        let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt().max(1e-12);
        for x in v.iter_mut() {
            *x /= norm;
        }
    }
    let mut out = vec![0.0f32; rows * cols];
    for (i, v) in vectors.iter().enumerate() {
        for (j, &x) in v.iter().enumerate() {
            // Vector i is row i when rows ≤ cols, else column i.
            let at = if rows <= cols {
                i * cols + j
            } else {
                j * cols + i
            };
            out[at] = (x * gain) as f32;
        }
    }
    out
}

/// A generator for the layers of one network, from its seed.
pub fn rng(seed: u64) -> Pcg64Mcg {
    Pcg64Mcg::seed_from_u64(seed ^ 0x0b5e_55ed)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gram(m: &[f32], rows: usize, cols: usize, of_rows: bool) -> Vec<f64> {
        let k = if of_rows { rows } else { cols };
        let get = |v: usize, e: usize| {
            if of_rows {
                m[v * cols + e] as f64
            } else {
                m[e * cols + v] as f64
            }
        };
        let len = if of_rows { cols } else { rows };
        let mut g = vec![0.0; k * k];
        for a in 0..k {
            for b in 0..k {
                g[a * k + b] = (0..len).map(|e| get(a, e) * get(b, e)).sum();
            }
        }
        g
    }

    #[test]
    fn the_short_side_is_orthonormal_times_the_gain() {
        for (rows, cols, of_rows) in [(3, 10, true), (10, 3, false), (5, 5, true)] {
            let m = orthogonal_matrix(rows, cols, 2.0, &mut rng(1));
            let g = gram(&m, rows, cols, of_rows);
            let k = rows.min(cols);
            for a in 0..k {
                for b in 0..k {
                    let want = if a == b { 4.0 } else { 0.0 };
                    assert!((g[a * k + b] - want).abs() < 1e-4, "{rows}x{cols}");
                }
            }
        }
        assert_eq!(
            orthogonal_matrix(4, 6, 1.0, &mut rng(9)),
            orthogonal_matrix(4, 6, 1.0, &mut rng(9))
        );
    }
}
