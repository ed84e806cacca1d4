"""The organisers' Track 2 procedure written with numpy and scikit-learn, as a reference for
`forage-train neural` (shared/DESIGN.md, "Neural alignment"): blackouts dropped first, 5
contiguous folds (the last takes the remainder), per fold a SparseRandomProjection to
k = ceil(4 ln(n_train) / 0.2²) (scikit-learn's default density) or none, Ridge(alpha=1) with an
intercept, a 20-bin boxcar (`np.convolve(..., mode="same")`) on predictions and held-out
spikes, Pearson r per neuron (+1e-9, NaN → 0), the mean over folds."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from sklearn.linear_model import Ridge
from sklearn.random_projection import SparseRandomProjection

_SCOPE = "/network_body/observation_encoder/processors.0"
#: forage's layer names of the simple family and the ONNX node outputs that hold them.
SIMPLE_NODES = {
    "conv_layers.0": f"{_SCOPE}/conv_layers/conv_layers.0/Conv_output_0",
    "conv_layers.1": f"{_SCOPE}/conv_layers/conv_layers.1/LeakyRelu_output_0",
    "conv_layers.2": f"{_SCOPE}/conv_layers/conv_layers.2/Conv_output_0",
    "conv_layers.3": f"{_SCOPE}/conv_layers/conv_layers.3/LeakyRelu_output_0",
    "dense.0": f"{_SCOPE}/dense/dense.0/Gemm_output_0",
    "dense.1": f"{_SCOPE}/dense/dense.1/LeakyRelu_output_0",
    "_body_endoder": "/network_body/_body_endoder/seq_layers/seq_layers.4/Gemm_output_0",
}


def onnx_features(agent: Path, frames: np.ndarray, names: list[str]) -> dict[str, np.ndarray]:
    """Layers `names` of an exported simple-family agent on float frames `[T, 1, h, w]` in
    [0, 1] (obs_0), by ML-Agents' node names, with onnxruntime: `[T, features]` each."""
    import onnx
    import onnxruntime as ort

    m = onnx.load(agent)
    nodes = [SIMPLE_NODES[n] for n in names]
    m.graph.output.extend(onnx.ValueInfoProto(name=n) for n in nodes)
    session = ort.InferenceSession(m.SerializeToString(), providers=["CPUExecutionProvider"])
    parts = [session.run(nodes, {"obs_0": frames[i : i + 128]}) for i in range(0, len(frames), 128)]
    return {n: np.concatenate([p[j] for p in parts]).reshape(len(frames), -1) for j, n in enumerate(names)}


def onnx_forward_seconds(agent: Path, frames: np.ndarray) -> float:
    """Seconds onnxruntime takes to run an exported agent over float frames `[T, 1, h, w]` in
    batches of 128, to its deterministic actions (the whole encoder): the reference's feature
    extraction, timed on its own."""
    import time

    import onnxruntime as ort

    session = ort.InferenceSession(str(agent), providers=["CPUExecutionProvider"])
    started = time.perf_counter()
    for i in range(0, len(frames), 128):
        session.run(["deterministic_continuous_actions"], {"obs_0": frames[i : i + 128]})
    return time.perf_counter() - started


def kept(session: Path) -> tuple[np.ndarray, np.ndarray]:
    """The kept bins' frames (float32 `[T_kept, 1, h, w]`) and spikes (float64 `[T_kept, N]`)
    of a session file: blackouts dropped first."""
    data = np.load(session)
    keep = data["blackouts"].reshape(-1) == 0
    return data["frames"][keep].astype(np.float32), data["spikes"][:, keep].T.astype(np.float64)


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
