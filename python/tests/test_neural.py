"""`forage-train neural` against the organisers' procedure in numpy + scikit-learn, on synthetic
sessions from `forage-train neural synth`; the layer features for the reference come from the
exported ONNX file's intermediate outputs (by ML-Agents' node names), run with onnxruntime."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from conftest import run
from forage.neural_reference import SIMPLE_NODES, kept, layer_r, onnx_features

SMALL = ["dense.0", "dense.1", "_body_endoder"]


@pytest.fixture(scope="module")
def model(train, checkpoints, tmp_path_factory):
    folder = tmp_path_factory.mktemp("neural")
    ckpt = checkpoints["simple-glu-norm"]
    session = folder / "session.npz"
    run(train, "neural", "synth", "--checkpoint", str(ckpt), "--out", str(session), "--neurons", "60",
        "--bins", "1200", "--seed", "5", "--layer", "dense.1")
    agent = folder / "agent.onnx"
    run(train, "export", "--checkpoint", str(ckpt), "--out", str(agent))
    return ckpt, session, agent


def onnx_layers(agent, frames):
    return onnx_features(agent, frames, list(SIMPLE_NODES))


def forage_scores(train, ckpt, session, *flags) -> dict:
    out = run(train, "neural", "--checkpoint", str(ckpt), "--data", str(session), "--json", *flags).stdout
    return json.loads(out)


def test_without_projection_every_neurons_r_is_the_references(train, model):
    ckpt, session, agent = model
    frames, spikes = kept(session)
    features = onnx_layers(agent, frames)
    got = forage_scores(train, ckpt, session, "--no-projection", "--layers", ",".join(SMALL))
    (s,) = got["sessions"]
    assert [l["layer"] for l in s["layers"]] == SMALL
    for layer in s["layers"]:
        reference = layer_r(features[layer["layer"]], spikes, project=False)
        np.testing.assert_allclose(layer["per_neuron"], reference, atol=1e-4, err_msg=layer["layer"])


def test_with_projection_the_pooled_score_is_the_references(train, model):
    ckpt, session, agent = model
    frames, spikes = kept(session)
    features = onnx_layers(agent, frames)
    got = forage_scores(train, ckpt, session)
    (s,) = got["sessions"]
    # The random projections differ (other generators), so forage's projection is one more
    # draw: each layer's r lies within 0.02 of the range of three of the reference's draws.
    draws = {
        name: [layer_r(f, spikes, project=True, seed=seed).mean() for seed in (0, 100, 200)]
        for name, f in features.items()
    }
    for layer in s["layers"]:
        lo, hi = min(draws[layer["layer"]]), max(draws[layer["layer"]])
        assert lo - 0.02 < layer["mean_r"] < hi + 0.02, (layer["layer"], layer["mean_r"], draws)
    # The pooled score is the best layer's, so it lies within 0.02 of the best of the draws.
    lo = max(min(d) for d in draws.values())
    hi = max(max(d) for d in draws.values())
    assert lo - 0.02 < got["score"] < hi + 0.02, (got["score"], draws)


@pytest.fixture(scope="module")
def long_session(train, model, tmp_path_factory):
    """4,000 bins: folds of 800, where the generating layer stands out from its neighbours."""
    ckpt, _, _ = model
    session = tmp_path_factory.mktemp("neural-long") / "long.npz"
    run(train, "neural", "synth", "--checkpoint", str(ckpt), "--out", str(session), "--neurons", "60",
        "--bins", "4000", "--seed", "6", "--layer", "dense.1")
    return session


def test_the_generating_layer_scores_highest_and_shuffled_spikes_far_lower(train, model, long_session, tmp_path):
    ckpt, _, _ = model
    got = forage_scores(train, ckpt, long_session)
    (s,) = got["sessions"]
    layers = {l["layer"]: l["mean_r"] for l in s["layers"]}
    assert s["best_layer"] == "dense.1", layers
    assert layers["dense.1"] > 0.6 and layers["dense.1"] > layers["conv_layers.0"] + 0.05, layers
    # Spikes shuffled in time: no frame predicts them. What remains is the metric's own floor:
    # np.convolve's "same" mode pads with zeros, so both smoothed series dip at each fold's
    # ends and correlate there (the organisers' metric; 0.27 at folds of 240 bins, ~0.13 at
    # 940 here).
    data = dict(np.load(long_session))
    rng = np.random.default_rng(0)
    data["spikes"] = data["spikes"][:, rng.permutation(data["spikes"].shape[1])]
    shuffled = tmp_path / "shuffled.npz"
    np.savez(shuffled, **data)
    null = forage_scores(train, ckpt, shuffled)["score"]
    assert null < 0.25 and null < layers["dense.1"] / 4, (null, layers["dense.1"])


def test_blacked_out_bins_never_reach_the_fit(train, model, tmp_path):
    ckpt, session, _ = model
    before = forage_scores(train, ckpt, session, "--layers", "dense.1")
    data = dict(np.load(session))
    out = data["blackouts"].reshape(-1) == 1
    assert out.sum() > 0
    data["spikes"][:, out] = 1e6
    data["frames"][out] = np.float16(1.0)
    poisoned = tmp_path / "poisoned.npz"
    np.savez(poisoned, **data)
    after = forage_scores(train, ckpt, poisoned, "--layers", "dense.1")
    assert after["score"] == before["score"]


@pytest.mark.parametrize(
    "change, expected",
    [
        (lambda d: d.pop("spikes"), 'key "spikes"'),
        (lambda d: d.update(spikes=d["spikes"][:, :-1]), 'key "spikes" has shape'),
        (lambda d: d.update(time=d["time"][:-3]), 'key "time" has shape'),
        (lambda d: d["spikes"].__setitem__((0, 5), np.nan), 'key "spikes": NaN at index 5'),
        (lambda d: d.update(frames=d["frames"].astype(np.float32)), 'key "frames"'),
        (lambda d: d.update(blackouts=np.full_like(d["blackouts"], 3)), 'key "blackouts": 3'),
        (lambda d: d["blackouts"].__setitem__((0, slice(50, None)), 1), "kept bins (of 1200), expected at least 100"),
    ],
)
def test_bad_files_are_refused_with_the_key(train, model, tmp_path, change, expected):
    ckpt, session, _ = model
    data = dict(np.load(session))
    change(data)
    bad = tmp_path / "bad.npz"
    np.savez(bad, **data)
    done = subprocess.run([train, "neural", "--checkpoint", str(ckpt), "--data", str(bad)], capture_output=True, text=True)
    assert done.returncode != 0
    assert str(bad) in done.stderr and expected in done.stderr, done.stderr
