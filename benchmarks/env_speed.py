"""Steps per second of the built-in LIBERO-Spatial scene: rendering off, 128 px and 256 px,
``visual_quality="fast"`` (the default: low-poly visual meshes) against ``"full"``.

Each configuration is one env (task ``--task``) stepped with zero actions from a fixed initial
state: ``--repeats`` runs of ``--steps`` steps, the configurations interleaved step by step
(one step of each in turn), so that a busy machine's load, which drifts by the second, slows
them alike. Reported: the median time of a step of each (over all its steps) and its ratio
to the rendering-off configuration with distractors (the baseline, measured in the same run).
The distractor rows give the cost of keeping robosuite's six objects parked in the model, the
controller row the cost of robosuite's own controller substep (``fast_control=False``, same
trajectories as the scene's :class:`~vlascope_gym.envs.control.FastArmControl`); the last
lines give the issue's two ratios: the fast 256 px step over the rendering-off step, and
the full 256 px step over the fast one.

    python benchmarks/env_speed.py [--task 0] [--steps 60] [--repeats 5] [--json F]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import vlascope_gym  # noqa: F401  (registers the env id)

CONFIGS = {
    "rendering off": {"camera_size": None},
    "rendering off, robosuite's controller path": {"camera_size": None, "fast_control": False},
    "rendering off, no distractors": {"camera_size": None, "distractors": ()},
    "128 px, fast": {"camera_size": 128},
    "256 px, fast": {"camera_size": 256},
    "256 px, full": {"camera_size": 256, "visual_quality": "full"},
    "256 px + wrist, fast": {"camera_size": 256, "wrist_image": True},
    "256 px + wrist, full": {"camera_size": 256, "wrist_image": True, "visual_quality": "full"},
}
BASELINE = "rendering off"


def _run(envs: dict, steps: int, times: dict[str, list[float]]) -> None:
    for env in envs.values():
        env.reset(seed=0, options={"init_state_id": 0})
    action = np.zeros(7)
    for _ in range(steps):
        for name, env in envs.items():
            start = time.perf_counter()
            env.step(action)
            times[name].append(time.perf_counter() - start)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", type=int, default=0)
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", help="also write the figures to this JSON file")
    args = parser.parse_args(argv)
    if args.steps < 1 or args.repeats < 1:
        parser.error("--steps and --repeats must be at least 1")

    envs = {}
    for name, kw in CONFIGS.items():
        kw = dict(kw)
        fast_control = kw.pop("fast_control", True)
        env = gym.make("vlascope/LiberoSpatial-v0", task_id=args.task, max_steps=10**6, **kw)
        env.unwrapped.scene.fast_control = fast_control  # applies from the next reset
        envs[name] = env
    times: dict[str, list[float]] = {name: [] for name in CONFIGS}
    for _ in tqdm(range(args.repeats), desc="runs", unit="run"):
        _run(envs, args.steps, times)
    rates = {name: [1 / t for t in ts] for name, ts in times.items()}
    for env in envs.values():
        env.close()

    base = statistics.median(rates[BASELINE])
    rows = []
    n = args.repeats * args.steps
    print(f"\n| configuration | steps/s (median of {n} steps) | ms/step | ratio to baseline |")
    print("|---|---:|---:|---:|")
    for name in CONFIGS:
        median = statistics.median(rates[name])
        rows.append({"config": name, "steps_per_s": median, "step_rates": rates[name]})
        print(f"| {name} | {median:.1f} | {1000 / median:.1f} | {median / base:.2f} |")
    ms = {name: 1000 / statistics.median(rates[name]) for name in CONFIGS}
    fast_over_off = ms["256 px, fast"] / ms[BASELINE]
    full_over_fast = ms["256 px, full"] / ms["256 px, fast"]
    print(f"\nbaseline: {BASELINE}; task {args.task}; {args.steps} steps per run")
    print(f"256 px fast step / rendering-off step: {fast_over_off:.2f}x (target <= 2.5)")
    print(f"256 px full step / fast step: {full_over_fast:.2f}x (target >= 2.5)")
    control = ms["rendering off, robosuite's controller path"] / ms[BASELINE]
    print(f"rendering off, robosuite's controller path / FastArmControl: {control:.2f}x")
    if args.json:
        with open(args.json, "w") as f:
            summary = {"fast_over_off": fast_over_off, "full_over_fast": full_over_fast}
            json.dump(
                {"task": args.task, "steps": args.steps, "rows": rows, **summary}, f, indent=2
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
