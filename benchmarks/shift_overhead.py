"""Step- and reset-time overhead of each shift wrapper over the bare built-in scene.

Every configuration (the bare env, then each shift type at ``--level``, noise once per
family) runs the same short episode (task, initial state, seed, a fixed action sequence)
``--repeats`` times, interleaved round by round (each round starting at another
configuration) so that a busy machine slows all of them alike. Reported per
configuration: the median step time and its ratio to the bare env's median from the same
run; the wrapper's own cost per step, measured directly (wrapped step minus the inner step
it contains, timed by a thin wrapper between the two) as a fraction of the bare step; and
the median reset time and its ratio. Scene-editing shifts act only
inside reset, so their step ratio should be 1; noise and language act on every step.

Last, the per-step cost of the ``info["shift"]`` record alone, for each type's record of
the last episode: handing out the record frozen at reset (``perturb.record.annotate``, what
the wrappers do since issue 16) against deep-copying it first (what they did before),
medians of ``--record-reps`` calls, same run.

    python benchmarks/shift_overhead.py [--camera-size 256] [--steps 30] [--repeats 5]
        [--level 3] [--json F]
"""

from __future__ import annotations

import argparse
import copy
import json
import statistics
import time

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import vlascope_gym  # noqa: F401  (registers the env id)
from vlascope_gym.perturb import SHIFT_TYPES, make_shift
from vlascope_gym.perturb.levels import NOISE_FAMILIES
from vlascope_gym.perturb.record import annotate


class InnerTimer(gym.Wrapper):
    """Times the inner step and reset, so that a wrapper's own share is total minus this."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.step_s = 0.0

    def step(self, action):
        start = time.perf_counter()
        out = self.env.step(action)
        self.step_s = time.perf_counter() - start
        return out


def configurations() -> list[tuple[str, str | None, dict]]:
    configs: list[tuple[str, str | None, dict]] = [("bare", None, {})]
    for shift in SHIFT_TYPES:
        if shift == "noise":
            configs += [(f"noise/{f}", "noise", {"families": (f,)}) for f in NOISE_FAMILIES]
        else:
            configs.append((shift, shift, {}))
    return configs


def episode(env, timer: InnerTimer, actions: np.ndarray, seed: int):
    """Reset time, step times, the wrappers' own step times, the last step's shift record."""
    start = time.perf_counter()
    env.reset(seed=seed, options={"init_state_id": 0})
    reset_s = time.perf_counter() - start
    steps, own = [], []
    for action in actions:
        start = time.perf_counter()
        *_, info = env.step(action)
        total = time.perf_counter() - start
        steps.append(total)
        own.append(total - timer.step_s)
    return reset_s, steps, own, info.get("shift")


def record_cost(record, reps: int) -> tuple[float, float]:
    """Median seconds per step to annotate ``info`` with ``record``: frozen, deep-copied."""
    frozen, copied = [], []
    for _ in range(reps):
        start = time.perf_counter()
        annotate({}, record)
        middle = time.perf_counter()
        annotate({}, copy.deepcopy(record))
        copied.append(time.perf_counter() - middle)
        frozen.append(middle - start)
    return statistics.median(frozen), statistics.median(copied)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--camera-size", type=int, default=256)
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--level", type=int, default=3)
    parser.add_argument("--task", type=int, default=0)
    parser.add_argument("--record-reps", type=int, default=20000)
    parser.add_argument("--json", help="also write the results to this JSON file")
    args = parser.parse_args()

    base = gym.make("vlascope/LiberoSpatial-v0", task_id=args.task, camera_size=args.camera_size)
    timer = InnerTimer(base)
    actions = np.random.default_rng(0).uniform(-0.3, 0.3, (args.steps, 7)).astype(np.float32)
    actions[:, 6] = -1.0
    configs = configurations()
    results = {name: {"reset": [], "step": [], "own": []} for name, _, _ in configs}
    records = {}
    for round_ in tqdm(range(args.repeats), desc="rounds"):
        # Each round starts at another configuration, so none always runs first or last.
        offset = round_ % len(configs)
        for name, shift, kwargs in configs[offset:] + configs[:offset]:
            env = timer if shift is None else make_shift(timer, shift, args.level, **kwargs)
            reset_s, steps, own, record = episode(env, timer, actions, seed=1)
            if record is not None:
                records[name] = record
            results[name]["reset"].append(reset_s)
            results[name]["step"] += steps
            results[name]["own"] += own
            if hasattr(env, "detach"):
                env.detach()
    base.close()

    bare_step = statistics.median(results["bare"]["step"])
    bare_reset = statistics.median(results["bare"]["reset"])
    rows = []
    for name, _, _ in configs:
        r = results[name]
        step, reset = statistics.median(r["step"]), statistics.median(r["reset"])
        own = 0.0 if name == "bare" else statistics.median(r["own"])
        rows.append(
            {
                "config": name,
                "step_ms": 1e3 * step,
                "step_ratio": step / bare_step,
                "own_step_ms": 1e3 * own,
                "own_step_fraction": own / bare_step,
                "reset_ms": 1e3 * reset,
                "reset_ratio": reset / bare_reset,
            }
        )
    print(
        f"\nshift overhead at level {args.level}, {args.camera_size} px, task {args.task}, "
        f"{args.steps} steps x {args.repeats} rounds (medians)\n"
    )
    print(
        "| config | step ms | step ratio | own step ms | own / bare step | reset ms | reset ratio |"
    )
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for row in rows:
        print(
            f"| {row['config']} | {row['step_ms']:.1f} | {row['step_ratio']:.3f} | "
            f"{row['own_step_ms']:.2f} | {100 * row['own_step_fraction']:.1f} % | "
            f"{row['reset_ms']:.0f} | {row['reset_ratio']:.2f} |"
        )
    print("\n| record of | frozen us / step | deep-copied us / step |")
    print("| --- | ---: | ---: |")
    record_rows = []
    for name, record in records.items():
        frozen, copied = record_cost(record, args.record_reps)
        record_rows.append({"config": name, "frozen_us": 1e6 * frozen, "copied_us": 1e6 * copied})
        print(f"| {name} | {1e6 * frozen:.2f} | {1e6 * copied:.2f} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"args": vars(args), "rows": rows, "record": record_rows}, f, indent=2)


if __name__ == "__main__":
    main()
