"""`python -m forage.eval`: an exported checkpoint gets the table `forage-train eval` gives it."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import run
from forage.agent import OnnxAgent
from forage.eval import evaluate

KEYS = ["conditions", "overall_rate", "min_rate", "worst_condition", "score", "all_conditions",
        "training_rate", "decisions", "distance"]


@pytest.fixture(scope="module")
def bang_bang(train, tmp_path_factory):
    """An untrained agent with a policy head gain of 10⁶: every action component is ±1, its
    sign set by the frame through the whole network. The two runtimes' float sums differ by
    ~1e-7 (ORT and burn add in other orders), which the u8 frames amplify over an episode into
    other trajectories; clipped to ±1 the actions are the same bits on both sides, so the
    tables must agree exactly. (A gain of 1000 left a mean inside (-1, 1) in 29 of this
    run's 1,905 decisions, e.g. 0.0016; since 2026-12-18 one of them sends an RDK episode
    another way, at 63ff457 too, which had passed: the change is outside the repository.
    `test_the_bang_bang_agent_acts_only_at_the_bounds` keeps the premise checked.)"""
    folder = tmp_path_factory.mktemp("eval")
    ckpt, agent = folder / "agent.ckpt", folder / "agent.onnx"
    run(train, "init", "--model", "simple-glu-norm", "--seed", "3", "--policy-head-gain", "1000000", "--out", str(ckpt))
    run(train, "export", "--checkpoint", str(ckpt), "--out", str(agent))
    return ckpt, agent


FLAGS = ["--episodes", "6", "--arenas-per-condition", "3", "--actions", "mean", "--seed", "4"]


def test_the_python_table_is_forage_train_evals(train, bang_bang):
    ckpt, agent = bang_bang
    rust = json.loads(run(train, "eval", "--checkpoint", str(ckpt), *FLAGS, "--json").stdout)
    python = json.loads(run(sys.executable, "-m", "forage.eval", str(agent), *FLAGS, "--json").stdout)
    for key in KEYS:
        assert python[key] == rust[key], key
    # Some episodes succeed and some do not: the tally is not of a trivial run.
    successes = [c["successes"] for c in rust["conditions"]]
    assert 0 < sum(successes) < sum(c["episodes"] for c in rust["conditions"]), successes
    # The printed tables agree line for line.
    rust_table = run(train, "eval", "--checkpoint", str(ckpt), *FLAGS).stdout.splitlines()[1:]
    python_table = run(sys.executable, "-m", "forage.eval", str(agent), *FLAGS).stdout.splitlines()[1:]
    assert python_table == rust_table


def test_the_bang_bang_agent_acts_only_at_the_bounds(bang_bang):
    """The premise of the comparison above: were a mean inside (-1, 1), the runtimes' last
    bits would enter the physics and the tables could part for no fault of either."""
    _, agent = bang_bang
    onnx_agent = OnnxAgent(agent, deterministic=True)
    inside = []

    def act(frames):
        actions = onnx_agent.act(frames)
        inside.extend(actions[np.abs(actions) != 1.0].tolist())
        return actions

    evaluate(act, episodes=6, arenas_per_condition=3, seed=4)
    assert inside == [], f"{len(inside)} action components inside (-1, 1): {inside[:5]}"


def test_a_file_that_is_not_an_agent_is_refused(tmp_path):
    bad = tmp_path / "agent.onnx"
    bad.write_bytes(b"nonsense")
    done = subprocess.run([sys.executable, "-m", "forage.eval", str(bad)], capture_output=True, text=True)
    assert done.returncode == 2
    assert "not an ONNX model" in done.stderr and str(bad) in done.stderr
