"""A random policy, then an ONNX agent, over `forage.VectorEnv`, printing steps/s and
finished trials.

    python python/examples/vector_env_policies.py [agent.onnx] [--envs 64] [--seconds 5]

Without an agent file only the random policy runs. Make one with
`forage-train export --checkpoint runs/forage --out agent.onnx` (or use any ML-Agents agent
for the competition's build).
"""

import argparse
import time

import numpy as np

import forage
from forage.agent import OnnxAgent


def run(env: forage.VectorEnv, act, seconds: float, label: str) -> None:
    obs, _ = env.reset()
    steps, trials, successes = 0, 0, 0
    started = time.perf_counter()
    while time.perf_counter() - started < seconds:
        # `obs` is a view of shared memory, valid until the next step: act on it now.
        obs, rewards, terminated, truncated, infos = env.step(act(obs))
        steps += env.num_envs
        if "final_info" in infos:
            ended = infos["_final_info"]
            trials += int(ended.sum())
            successes += int(infos["final_info"]["success"][ended].sum())
    sps = steps / (time.perf_counter() - started)
    print(f"{label}: {sps:,.0f} steps/s, {trials} trials ended, {successes} at the target")


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("agent", nargs="?", help="an ML-Agents ONNX file")
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--seconds", type=float, default=5.0)
    args = p.parse_args()
    env = forage.VectorEnv(num_envs=args.envs, condition="normal", distance=5.0, seed=0)
    try:
        rng = np.random.default_rng(0)
        run(env, lambda obs: rng.uniform(-1, 1, (args.envs, 3)).astype(np.float32), args.seconds, "random policy")
        if args.agent:
            agent = OnnxAgent(args.agent)  # sampled actions, as the competition's build acts
            run(env, agent.act, args.seconds, f"onnxruntime {args.agent}")
    finally:
        env.close()


if __name__ == "__main__":
    main()
