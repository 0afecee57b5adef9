"""The shipped bundle's in-distribution false-positive rate on episodes it never saw.

The leave-one-task-out figure in docs/benchmark/ holds out a task, but its in-distribution
rollouts still come from the training protocol (seed 0). This script asks the deployment
question instead: on *fresh* in-distribution episodes (LIBERO's init states that the
bundle's training protocol did not use, with a policy seed other than its own), how often
does the OOD gate open? Only the first frame matters (``ood_score`` is a function of the
agent's ``initial``), so each episode costs one reset and one ``act``.

    python benchmarks/id_false_positives.py [--bundle builtin] [--tasks 0-9] [--per-task 10]
        [--agent-seed 1] [--train-seed 0 --train-id-per-task 3] [--shift language ...]
        [--json F]

Prints the false-positive rate (gate open) with a Wilson 95 % interval, the score's
median and maximum, and the predicted types of the false positives. With ``--shift TYPE``
(repeatable, or ``all``) the same fresh episodes are also reset under each such shift, the
level cycling through 1-5 (episode i at level 1 + i mod 5), and the gate's true-positive
rate on them is printed the same way: the deployment question for a shift of the tasks the
bundle was trained on.
"""

from __future__ import annotations

import argparse
import json
import math
from collections import Counter

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import vlascope_gym  # noqa: F401  (registers the env id)
from vlascope_gym import scoring
from vlascope_gym.agents import ScriptedAgent
from vlascope_gym.commands.options import parse_tasks
from vlascope_gym.perturb import ShiftSampler, make_shift
from vlascope_gym.taxonomy import SHIFT_TYPES


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k / n."""
    if n == 0:
        return (math.nan, math.nan)
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def fresh_init_states(task: int, per_task: int, used: set[tuple[int, int]]) -> list[int]:
    """The first ``per_task`` of LIBERO's 50 init states the training protocol did not use."""
    return [s for s in range(50) if (task, s) not in used][:per_task]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--bundle", default="builtin")
    parser.add_argument("--tasks", type=parse_tasks, default="0-9")
    parser.add_argument("--per-task", type=int, default=10)
    parser.add_argument("--agent-seed", type=int, default=1)
    parser.add_argument("--train-seed", type=int, default=0)
    parser.add_argument("--train-id-per-task", type=int, default=3)
    parser.add_argument("--camera-size", type=int, default=256)
    parser.add_argument("--shift", choices=(*SHIFT_TYPES, "all"), action="append", default=[])
    parser.add_argument("--json", default=None)
    args = parser.parse_args()

    scorer = scoring.load(args.bundle)
    training = ShiftSampler(
        range(10), id_per_task=args.train_id_per_task, ood_per_type=0, seed=args.train_seed
    )
    used = {(s.task_id, s.init_state_id) for s in training.specs}
    agent = ScriptedAgent(seed=args.agent_seed)
    shift_types = list(SHIFT_TYPES) if "all" in args.shift else list(dict.fromkeys(args.shift))
    rows, shifted = [], {t: [] for t in shift_types}
    jobs = [(t, s) for t in args.tasks for s in fresh_init_states(t, args.per_task, used)]
    bar = tqdm(total=len(jobs), desc="first frames", unit="episode")

    def first_frame(env, seed: int, state: int):
        obs, _ = env.reset(seed=seed, options={"init_state_id": state})
        agent.reset()
        return scorer.characterize(agent.act(obs).initial)

    for task in args.tasks:
        env = gym.make("vlascope/LiberoSpatial-v0", task_id=task, camera_size=args.camera_size)
        for i, state in enumerate(fresh_init_states(task, args.per_task, used)):
            ood = first_frame(env, 1000 + state, state)
            rows.append(
                {
                    "task": task,
                    "init_state": state,
                    "score": ood.score,
                    "type": ood.type,
                    "gate": bool(ood.gate),
                }
            )
            for shift_type in shift_types:
                level = 1 + i % 5
                shifted_env = make_shift(env, shift_type, level)
                ood = first_frame(shifted_env, 2000 + state, state)
                if hasattr(shifted_env, "detach"):  # a scene shift's hook leaves the env
                    shifted_env.detach()
                shifted[shift_type].append(
                    {
                        "task": task,
                        "init_state": state,
                        "level": level,
                        "score": ood.score,
                        "type": ood.type,
                        "gate": bool(ood.gate),
                    }
                )
            bar.update()
        env.close()
    bar.close()
    scores = np.array([r["score"] for r in rows])
    k, n = sum(r["gate"] for r in rows), len(rows)
    lo, hi = wilson(k, n)
    types = Counter(r["type"] for r in rows if r["gate"])
    print(
        f"bundle {scorer.path}: {n} fresh in-distribution first frames (tasks {args.tasks}, "
        f"init states unused by the training protocol, agent seed {args.agent_seed})"
    )
    print(
        f"false positives (gate open at threshold {scorer.ood_threshold}): {k}/{n} = "
        f"{k / n:.1%} (Wilson 95 % {lo:.1%}-{hi:.1%}); score median {np.median(scores):.3f}, "
        f"max {scores.max():.3f}; typed as {dict(types) or '-'}"
    )
    summary = {"fpr": k / n, "ci95": [lo, hi], "k": k, "n": n, "rows": rows}
    if shift_types:
        summary["shifted"] = {}
    for shift_type, got in shifted.items():
        ks, ns = sum(r["gate"] for r in got), len(got)
        slo, shi = wilson(ks, ns)
        by_level = {
            lv: f"{sum(r['gate'] for r in got if r['level'] == lv)}/"
            f"{sum(r['level'] == lv for r in got)}"
            for lv in range(1, 6)
        }
        print(
            f"{shift_type} shift, the same episodes: admitted {ks}/{ns} = {ks / ns:.1%} "
            f"(Wilson 95 % {slo:.1%}-{shi:.1%}); by level {by_level}"
        )
        summary["shifted"][shift_type] = {
            "tpr": ks / ns,
            "ci95": [slo, shi],
            "k": ks,
            "n": ns,
            "rows": got,
        }
    if args.json:
        with open(args.json, "w") as f:
            json.dump(summary, f, indent=2)


if __name__ == "__main__":
    main()
