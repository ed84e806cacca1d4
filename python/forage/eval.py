"""`python -m forage.eval agent.onnx`: the Track 1 table of any ML-Agents ONNX agent on forage's
arenas, as `forage-train eval` computes it for a checkpoint.

The batch is the one `forage-train eval` builds: `arenas_per_condition` arenas of each condition
in turn (arena k has condition k mod 5), seeded `seed + k`, every target at `distance`; each arena
counts its first ceil(episodes / arenas_per_condition) episodes. ASR is the mean of the
conditions' success rates, MSR the lowest, score ½·ASR + ½·MSR (the leaderboard's rule).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np

from .agent import OnnxAgent
from .vector_env import CONDITIONS, VectorEnv

HELD_OUT = {"clutter", "contrast", "rdk"}
ALL = ["normal", "fog", "clutter", "contrast", "rdk"]


@dataclass
class ConditionScore:
    condition: str
    held_out: bool
    episodes: int
    successes: int
    success_rate: float
    mean_return: float
    mean_length: float


def evaluate(
    act: Callable[[np.ndarray], np.ndarray],
    conditions: list[str] = ALL,
    episodes: int = 100,
    arenas_per_condition: int = 10,
    distance: float = 5.0,
    seed: int = 0,
    sim_args: list[str] = (),
) -> dict:
    """Runs `act` (uint8 frames `[n, 1, h, w]` → float32 actions `[n, 3]`) and returns the
    report with `forage-train eval --json`'s fields."""
    for c in conditions:
        if c not in CONDITIONS:
            raise ValueError(f"condition {c!r} is unknown: expected one of {ALL}")
    if episodes < 1 or arenas_per_condition < 1:
        raise ValueError(f"{episodes} episodes, {arenas_per_condition} arenas per condition: expected at least 1 each")
    c = len(conditions)
    arenas = c * arenas_per_condition
    per_arena = math.ceil(episodes / arenas_per_condition)
    counted = np.zeros(arenas, np.int64)
    successes = np.zeros(arenas, np.int64)
    return_sum = np.zeros(arenas, np.float64)
    length_sum = np.zeros(arenas, np.int64)
    running = np.zeros(arenas, np.int64)
    decisions = 0
    env = VectorEnv(
        num_envs=arenas,
        condition=",".join(conditions) if c > 1 else conditions[0],
        distance=distance,
        seed=seed,
        sim_args=list(sim_args),
        final_obs=False,  # not needed for the tallies: no extra render
    )
    try:
        obs, _ = env.reset()
        while (counted < per_arena).any():
            obs, _, terminated, truncated, infos = env.step(act(obs))
            decisions += arenas
            running += 1
            done = terminated | truncated
            take = done & (counted < per_arena)
            if take.any():
                counted[take] += 1
                ended = infos["final_info"]
                successes[take] += ended["success"][take]
                return_sum[take] += ended["episode"]["r"][take].astype(np.float64)
                length_sum[take] += running[take]
            running[done] = 0
    finally:
        env.close()
    rows = []
    for k, name in enumerate(conditions):
        mine = slice(k, None, c)
        n = int(counted[mine].sum())
        s = int(successes[mine].sum())
        rows.append(
            ConditionScore(
                condition=name,
                held_out=name in HELD_OUT,
                episodes=n,
                successes=s,
                success_rate=s / n,
                mean_return=float(return_sum[mine].sum()) / n,
                mean_length=float(length_sum[mine].sum()) / n,
            )
        )
    rates = [r.success_rate for r in rows]
    worst = min(range(c), key=lambda i: (rates[i], i))
    overall, minimum = sum(rates) / c, rates[worst]
    training = [r.success_rate for r in rows if not r.held_out]
    return {
        "distance": distance,
        "conditions": [asdict(r) for r in rows],
        "overall_rate": overall,
        "min_rate": minimum,
        "worst_condition": conditions[worst],
        "score": 0.5 * overall + 0.5 * minimum,
        "all_conditions": set(conditions) == set(ALL),
        "training_rate": sum(training) / len(training) if training else None,
        "decisions": decisions,
    }


def table(report: dict, actions: str) -> str:
    """The table `forage-train eval` prints."""
    s = f"{'condition':<10} {'episodes':>9} {'successes':>9} {'success':>8} {'mean return':>12} {'mean length':>12}\n"
    for c in report["conditions"]:
        s += (
            f"{c['condition']:<10} {c['episodes']:>9} {c['successes']:>9} {100 * c['success_rate']:>7.1f}% "
            f"{c['mean_return']:>12.2f} {c['mean_length']:>12.1f}{'  (held out)' if c['held_out'] else ''}\n"
        )
    s += (
        f"{'Track 1' if report['all_conditions'] else 'over these conditions only, not Track 1'} "
        f"({actions} actions): ASR {100 * report['overall_rate']:.1f}%   MSR {100 * report['min_rate']:.1f}% "
        f"({report['worst_condition']})   score ½·ASR + ½·MSR {report['score']:.4f}\n"
    )
    if report["training_rate"] is not None:
        s += f"training pair (normal, fog) mean {100 * report['training_rate']:.1f}%\n"
    return s


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m forage.eval", description=__doc__.split("\n\n")[0])
    p.add_argument("agent", help="an ML-Agents ONNX file (obs_0 → continuous_actions)")
    p.add_argument("--episodes", type=int, default=100, help="episodes per condition (default 100)")
    p.add_argument("--conditions", default="all", help="all, or a comma-separated list of " + ", ".join(ALL))
    p.add_argument("--arenas-per-condition", type=int, default=10)
    p.add_argument("--distance", type=float, default=5.0, help="target distance (the competition scores at 5)")
    p.add_argument("--seed", type=int, default=0, help="arena seeds are seed + arena id")
    p.add_argument(
        "--actions",
        choices=["sampled", "mean"],
        default="sampled",
        help="continuous_actions (sampled in the graph, as the build acts) or deterministic_continuous_actions",
    )
    p.add_argument("--threads", type=int, default=0, help="onnxruntime threads (0: its default)")
    p.add_argument("--json", action="store_true", help="one JSON object, forage-train eval --json's fields")
    p.add_argument("--sim-arg", action="append", default=[], help="an extra forage-sim serve flag (repeatable)")
    args = p.parse_args(argv)
    conditions = ALL if args.conditions.strip().lower() == "all" else [c.strip().lower() for c in args.conditions.split(",")]
    try:
        agent = OnnxAgent(args.agent, deterministic=args.actions == "mean", threads=args.threads)
        report = evaluate(
            agent.act,
            conditions=conditions,
            episodes=args.episodes,
            arenas_per_condition=args.arenas_per_condition,
            distance=args.distance,
            seed=args.seed,
            sim_args=args.sim_arg,
        )
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    report["actions"] = args.actions
    report["agent"] = args.agent
    if args.json:
        print(json.dumps(report))
    else:
        print(
            f"{args.agent}, d = {args.distance}, {report['conditions'][0]['episodes']} episodes per condition, "
            f"{args.actions} actions, seed {args.seed}:"
        )
        print(table(report, args.actions), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
