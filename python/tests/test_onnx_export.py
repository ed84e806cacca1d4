"""`forage-train export`: the file the competition's build loads, checked with onnx and run with
onnxruntime against forage's own actions on frames forage rendered."""

from __future__ import annotations

import subprocess

import numpy as np
import onnx
import onnxruntime as ort
import pytest

from conftest import run

OUTPUTS = [
    "version_number",
    "memory_size",
    "continuous_actions",
    "continuous_action_output_shape",
    "deterministic_continuous_actions",
]
MODELS = ["simple", "simple-norm", "simple-glu", "simple-glu-norm", "simple-glu-norm+frame",
          "simple-glu-norm+local", "resnet-glu", "nature"]


@pytest.fixture(scope="module")
def exported(train, checkpoints, tmp_path_factory):
    folder = tmp_path_factory.mktemp("onnx")
    files = {}
    for model in MODELS:
        onnx_path, probe = folder / f"{model}.onnx", folder / f"{model}.npz"
        run(train, "export", "--checkpoint", str(checkpoints[model]), "--out", str(onnx_path),
            "--probe", str(probe), "--probe-frames", "64")
        files[model] = (onnx_path, np.load(probe))
    return files


@pytest.mark.parametrize("model", MODELS)
def test_the_file_passes_the_checker_at_opset_9(exported, model):
    path, _ = exported[model]
    m = onnx.load(path)
    onnx.checker.check_model(m, full_check=True)
    assert m.ir_version == 4
    assert [(o.domain, o.version) for o in m.opset_import] == [("", 9)]
    inferred = onnx.shape_inference.infer_shapes(m, strict_mode=True)
    dims = {
        o.name: [d.dim_param or d.dim_value for d in o.type.tensor_type.shape.dim]
        for o in inferred.graph.output
    }
    assert list(dims) == OUTPUTS
    assert dims["continuous_actions"] == ["batch", 3]
    assert dims["deterministic_continuous_actions"] == ["batch", 3]
    (obs,) = m.graph.input
    assert obs.name == "obs_0"
    assert [d.dim_param or d.dim_value for d in obs.type.tensor_type.shape.dim] == ["batch", 1, 86, 155]


@pytest.mark.parametrize("model", MODELS)
def test_onnxruntime_acts_as_forage_does_on_forage_frames(exported, model):
    path, probe = exported[model]
    frames, mean = probe["frames"], probe["mean"]
    assert frames.shape == (64, 1, 86, 155) and frames.dtype == np.uint8
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    outs = dict(zip(OUTPUTS, session.run(OUTPUTS, {"obs_0": frames.astype(np.float32) / 255})))
    expected = np.clip(mean, -1, 1)
    # The actions vary from frame to frame and some are clipped: the comparison is not of zeros.
    assert np.abs(mean).max() > 0.05, np.abs(mean).max()
    assert expected.std(axis=0).min() > 1e-3
    # Standardising a dim frame (deviation 0.02) or a flat patch scales f32 rounding by 50
    # or more: a looser bound.
    atol = 1e-3 if model.endswith(("+frame", "+local")) else 1e-4
    np.testing.assert_allclose(outs["deterministic_continuous_actions"], expected, atol=atol, rtol=0)
    assert outs["version_number"].tolist() == [3.0]
    assert outs["memory_size"].tolist() == [0.0]
    assert outs["continuous_action_output_shape"].tolist() == [3.0]
    assert outs["continuous_actions"].shape == (64, 3)


def test_sampled_actions_have_the_policys_mean_and_spread(exported):
    path, probe = exported["simple-glu-norm"]
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    frame = probe["frames"][:1].astype(np.float32) / 255
    (samples,) = session.run(["continuous_actions"], {"obs_0": np.repeat(frame, 20000, axis=0)})
    mu, sigma = probe["mean"][0], np.exp(probe["log_std"])
    # What the build's agent gets: clip(mu + sigma·z, -1, 1), z standard normal.
    reference = np.clip(mu + sigma * np.random.default_rng(0).standard_normal((200000, 3)), -1, 1)
    np.testing.assert_allclose(samples.mean(axis=0), reference.mean(axis=0), atol=0.02)
    np.testing.assert_allclose(samples.std(axis=0), reference.std(axis=0), atol=0.02)
    assert samples.min() == -1.0 and samples.max() == 1.0, "the clip applies"


def test_a_frame_standardising_agent_acts_alike_at_any_brightness_and_contrast(exported):
    """--obs-norm frame: the file's first operators standardise each frame, so a frame at half
    its contrast and brighter (what the held-out contrast condition does to the whole image)
    gets the actions of the frame itself; the seed's running normalisation does not."""
    frames = exported["simple-glu-norm"][1]["frames"].astype(np.float32) / 255
    faded = 0.5 * frames + 0.4
    # The variance floor (0.01²) damps frames whose deviation comes near 0.01: compare those
    # whose faded deviation is 0.04 or more (the floor then moves the scale under 3%).
    kept = faded.reshape(len(faded), -1).std(axis=1) >= 0.04
    assert kept.sum() >= 40, kept.sum()
    frames, faded = frames[kept], faded[kept]

    def actions(model, obs):
        session = ort.InferenceSession(str(exported[model][0]), providers=["CPUExecutionProvider"])
        return session.run(["deterministic_continuous_actions"], {"obs_0": obs})[0]

    framed = "simple-glu-norm+frame"
    np.testing.assert_allclose(actions(framed, faded), actions(framed, frames), atol=0.02, rtol=0)
    running = "simple-glu-norm"
    assert np.abs(actions(running, faded) - actions(running, frames)).max() > 0.1


def test_names_follow_ml_agents_export(exported):
    m = onnx.load(exported["simple-glu-norm"][0])
    weights = {t.name for t in m.graph.initializer}
    assert "network_body.observation_encoder.processors.0.conv_layers.0.weight" in weights
    assert "network_body._body_endoder.seq_layers.0.weight" in weights
    assert "action_model._continuous_distribution.mu.weight" in weights
    nodes = [n.name for n in m.graph.node]
    assert "/network_body/observation_encoder/processors.0/conv_layers/conv_layers.0/Conv" in nodes


@pytest.mark.parametrize(
    "content, expected",
    [
        (b"not a checkpoint at all", "is not a forage checkpoint"),
        (b"FORAGECK\x01\x00\x00\x00" + b"\x00" * 4, "truncated or corrupt"),
    ],
)
def test_a_corrupt_or_unknown_checkpoint_is_refused(train, tmp_path, content, expected):
    bad = tmp_path / "bad.ckpt"
    bad.write_bytes(content)
    out = tmp_path / "agent.onnx"
    done = subprocess.run([train, "export", "--checkpoint", str(bad), "--out", str(out)], capture_output=True, text=True)
    assert done.returncode != 0
    assert expected in done.stderr and str(bad) in done.stderr, done.stderr
    assert not out.exists()


def test_a_missing_checkpoint_is_refused_by_name(train, tmp_path):
    missing = tmp_path / "nowhere.ckpt"
    done = subprocess.run([train, "export", "--checkpoint", str(missing), "--out", str(tmp_path / "a.onnx")],
                          capture_output=True, text=True)
    assert done.returncode != 0
    assert f"{missing}: no such file or folder" in done.stderr, done.stderr


def test_a_truncated_checkpoint_is_refused(train, checkpoints, tmp_path):
    whole = checkpoints["simple"].read_bytes()
    cut = tmp_path / "cut.ckpt"
    cut.write_bytes(whole[: len(whole) // 2])
    done = subprocess.run([train, "export", "--checkpoint", str(cut), "--out", str(tmp_path / "a.onnx")],
                          capture_output=True, text=True)
    assert done.returncode != 0 and "truncated or corrupt" in done.stderr, done.stderr


@pytest.fixture(scope="module")
def ensemble(train, checkpoints, tmp_path_factory):
    """`export --with`: two members of other models and normalisations in one file."""
    folder = tmp_path_factory.mktemp("ensemble")
    onnx_path, probe = folder / "ensemble.onnx", folder / "ensemble.npz"
    run(train, "export", "--checkpoint", str(checkpoints["simple-norm"]),
        "--with", str(checkpoints["simple-glu-norm+local"]), "--out", str(onnx_path),
        "--probe", str(probe), "--probe-frames", "64")
    return onnx_path, np.load(probe)


def test_an_ensemble_file_acts_on_its_members_average_mean(exported, ensemble):
    path, probe = ensemble
    m = onnx.load(path)
    onnx.checker.check_model(m, full_check=True)
    assert [o.name for o in m.graph.output] == OUTPUTS
    names = [i.name for i in m.graph.initializer]
    assert len(names) == len(set(names)), "two members' weights share a name"
    assert any(n.startswith("ensemble.1.") for n in names)
    # The probe's frames are the members' own probes' (same seed): its mean is their average.
    a, b = exported["simple-norm"][1], exported["simple-glu-norm+local"][1]
    assert (probe["frames"] == a["frames"]).all() and (probe["frames"] == b["frames"]).all()
    np.testing.assert_allclose(probe["mean"], (a["mean"] + b["mean"]) / 2, atol=1e-6, rtol=0)
    assert np.abs(a["mean"] - b["mean"]).max() > 0.05, "the members act alike: no test"
    np.testing.assert_allclose(
        np.exp(probe["log_std"]), (np.exp(a["log_std"]) + np.exp(b["log_std"])) / 2, rtol=1e-6)
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    outs = dict(zip(OUTPUTS, session.run(OUTPUTS, {"obs_0": probe["frames"].astype(np.float32) / 255})))
    np.testing.assert_allclose(outs["deterministic_continuous_actions"], np.clip(probe["mean"], -1, 1),
                               atol=1e-3, rtol=0)
    assert outs["continuous_actions"].shape == (64, 3)
