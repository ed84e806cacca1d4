"""The organisers' Track 2 procedure written with numpy and scikit-learn, as a reference for
`forage-train neural` (shared/DESIGN.md, "Neural alignment"): blackouts dropped first, 5
contiguous folds (the last takes the remainder), per fold a SparseRandomProjection to
k = ceil(4 ln(n_train) / 0.2²) (scikit-learn's default density) or none, Ridge(alpha=1) with an
intercept, a 20-bin boxcar (`np.convolve(..., mode="same")`) on predictions and held-out
spikes, Pearson r per neuron (+1e-9, NaN → 0), the mean over folds."""

from __future__ import annotations

import math

import numpy as np
from sklearn.linear_model import Ridge
from sklearn.random_projection import SparseRandomProjection


def smooth(x: np.ndarray, width: int = 20) -> np.ndarray:
    kernel = np.ones(width) / width
    return np.stack([np.convolve(x[:, j], kernel, mode="same") for j in range(x.shape[1])], axis=1)


def pearson(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = a - a.mean(axis=0)
    b = b - b.mean(axis=0)
    r = (a * b).sum(axis=0) / (np.sqrt((a * a).sum(axis=0)) * np.sqrt((b * b).sum(axis=0)) + 1e-9)
    return np.nan_to_num(r, nan=0.0)


def layer_r(features: np.ndarray, spikes: np.ndarray, project: bool, folds: int = 5, seed: int = 0) -> np.ndarray:
    """Per-neuron r of one layer. `features` [T_kept, d], `spikes` [T_kept, N]."""
    t = features.shape[0]
    size = t // folds
    total = np.zeros(spikes.shape[1])
    for f in range(folds):
        lo, hi = f * size, (t if f == folds - 1 else (f + 1) * size)
        test = np.arange(lo, hi)
        train = np.concatenate([np.arange(0, lo), np.arange(hi, t)])
        x_train, x_test = features[train], features[test]
        if project:
            k = math.ceil(4 * math.log(len(train)) / 0.2**2)
            srp = SparseRandomProjection(n_components=k, random_state=seed + f)
            x_train = srp.fit_transform(x_train)
            x_test = srp.transform(x_test)
        model = Ridge(alpha=1.0).fit(x_train, spikes[train])
        total += pearson(smooth(model.predict(x_test)), smooth(spikes[test]))
    return total / folds
