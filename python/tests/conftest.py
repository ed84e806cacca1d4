"""Fixtures: the release binaries (built by `cargo build --release` or the Rust tests) and
checkpoints made with `forage-train init`."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from forage._binaries import binary


@pytest.fixture(scope="session")
def sim() -> str:
    return binary("forage-sim")


@pytest.fixture(scope="session")
def train() -> str:
    return binary("forage-train")


def run(*command: str) -> subprocess.CompletedProcess:
    """Runs a forage binary; its output is in the assertion message when it fails."""
    done = subprocess.run(command, capture_output=True, text=True)
    assert done.returncode == 0, f"{command}: {done.stderr}"
    return done


@pytest.fixture(scope="session")
def checkpoints(train: str, tmp_path_factory) -> dict[str, Path]:
    """Untrained checkpoints whose actions move (policy head gain 2): one per model."""
    folder = tmp_path_factory.mktemp("checkpoints")
    made = {}
    for model in ["simple", "simple-norm", "simple-glu", "simple-glu-norm", "resnet-glu", "nature"]:
        path = folder / f"{model}.ckpt"
        run(train, "init", "--model", model, "--seed", "3", "--policy-head-gain", "2", "--out", str(path))
        made[model] = path
    # The seed's model with each frame standardised by its own statistics (--obs-norm frame),
    # and with each pixel standardised by its neighbourhood's (--obs-norm local).
    for scope in ["frame", "local"]:
        path = folder / f"simple-glu-norm+{scope}.ckpt"
        run(train, "init", "--model", "simple-glu-norm", "--obs-norm", scope, "--seed", "3",
            "--policy-head-gain", "2", "--out", str(path))
        made[f"simple-glu-norm+{scope}"] = path
    return made
