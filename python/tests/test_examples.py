"""The example and the benchmark run as a user would run them."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from conftest import run

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def test_the_example_runs_both_policies(train, checkpoints, tmp_path):
    agent = tmp_path / "agent.onnx"
    run(train, "export", "--checkpoint", str(checkpoints["simple"]), "--out", str(agent))
    out = run(sys.executable, str(EXAMPLES / "vector_env_policies.py"), str(agent), "--envs", "4", "--seconds", "0.5").stdout
    assert "random policy:" in out and "onnxruntime" in out and "steps/s" in out, out


def test_the_benchmark_prints_both_clients(sim):
    out = run(sys.executable, "-m", "forage.bench", "--envs", "4", "--seconds", "0.3", "--json").stdout
    (case,) = [json.loads(line) for line in out.splitlines()]
    assert case["envs"] == 4 and case["sps"] > 0 and case["rust_sps"] > 0
