"""`python -m forage.bench`: steps/s of a random policy through `forage.VectorEnv`, beside the
Rust client (`forage-sim client --random`) on a simulator of the same size, in the same run.

Each case starts its own simulator, connects the Rust client for `--seconds`, then the Python
env for as long twice, with actions drawn fresh each step (numpy's uniform on [-1, 1]): without
final observations (the same work as the Rust client, which asks for none) and with them (the
env's default, one more render on steps where a trial ends).
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import time
import uuid

import numpy as np

from ._binaries import binary
from .vector_env import VectorEnv


def rust_client(sim: str, run: str, envs: int, seconds: float) -> float:
    out = subprocess.run(
        [sim, "client", "--random", "--run", run, "--envs", str(envs), "--seconds", str(seconds), "--json"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    return float(json.loads(out.strip().splitlines()[-1])["sps"])


def python_env(run: str, envs: int, seconds: float, final_obs: bool) -> float:
    env = VectorEnv(num_envs=envs, run=run, final_obs=final_obs)
    rng = np.random.default_rng(0)
    try:
        env.reset()
        for _ in range(5):  # warm-up
            env.step(rng.uniform(-1, 1, (envs, 3)).astype(np.float32))
        steps, started = 0, time.perf_counter()
        while time.perf_counter() - started < seconds:
            env.step(rng.uniform(-1, 1, (envs, 3)).astype(np.float32))
            steps += 1
        return steps * envs / (time.perf_counter() - started)
    finally:
        env.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m forage.bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--envs", default="16,64,256", help="comma-separated arena counts")
    p.add_argument("--seconds", type=float, default=3.0, help="seconds per client per case")
    p.add_argument("--json", action="store_true", help="one JSON object per case")
    p.add_argument("--sim-arg", action="append", default=[], help="an extra forage-sim serve flag")
    args = p.parse_args(argv)
    sim = binary("forage-sim")
    if not args.json:
        print(f"{'envs':>6} {'rust sps':>10} {'python sps':>11} {'python/rust':>12} {'+final_obs sps':>15}")
    for envs in [int(n) for n in args.envs.split(",")]:
        run = f"bench-{uuid.uuid4().hex[:8]}"
        server = subprocess.Popen(
            [sim, "serve", "--quiet", "--run", run, "--envs", str(envs), *args.sim_arg],
            stderr=subprocess.DEVNULL,
        )
        try:
            rust = rust_client(sim, run, envs, args.seconds)
            python = python_env(run, envs, args.seconds, final_obs=False)
            with_final = python_env(run, envs, args.seconds, final_obs=True)
        finally:
            server.send_signal(signal.SIGTERM)
            server.wait(timeout=10)
        if args.json:
            print(json.dumps({"bench": "python-env", "envs": envs, "rust_sps": rust, "sps": python,
                              "ratio": python / rust, "final_obs_sps": with_final}))
        else:
            print(f"{envs:>6} {rust:>10.0f} {python:>11.0f} {python / rust:>12.2f} {with_final:>15.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
