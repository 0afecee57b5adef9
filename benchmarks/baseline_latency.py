"""Scoring latency of each baseline and of the method at steps 30 and 60.

The paper's Table risk_baselines times "warmed-up batch-one calls with inputs and models in
memory" on a CPU. This script does the same, in one run on one machine, for:

- the method's streaming ``RiskSession`` (the reference every ratio is taken against);
- each baseline's streaming session (``mode="stream"``: the ``k``-th update after
  ``k - 1`` untimed ones) and its recompute-from-scratch scoring of the length-``k`` prefix
  (``mode="recompute"``: the paper's protocol for its neural baselines).

Models are fitted on a small synthetic set with ``d_h = 4096`` (latency does not depend on
how well they are trained, so the neural ones train for two epochs). Each cell is the
median over ``--runs`` runs of the median over every timed call of that run.

    python benchmarks/baseline_latency.py              # d_h = 4096, 1 torch thread
    python benchmarks/baseline_latency.py --threads 4  # the paper's four PyTorch threads
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time

import numpy as np


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--d-h", type=int, default=4096, help="representation dimension")
    parser.add_argument("--cases", type=int, default=6, help="rollouts timed per run")
    parser.add_argument("--runs", type=int, default=3, help="independent timing runs")
    parser.add_argument("--warmup", type=int, default=10, help="untimed calls per case")
    parser.add_argument("--repeats", type=int, default=10, help="timed calls per case")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--steps", type=int, nargs="+", default=[30, 60])
    parser.add_argument("--json", help="also write the table here")
    args = parser.parse_args(argv)

    import torch

    from vlascope_gym.baselines.actprobe import ActProbe
    from vlascope_gym.baselines.latency import MethodScorer, measure_latency, pick_cases
    from vlascope_gym.baselines.logistic import ContextLogistic
    from vlascope_gym.baselines.safe import SafeLSTM, SafeMLP
    from vlascope_gym.scoring.model import VLAScope
    from vlascope_gym.scoring.synthetic import make_synthetic_rollouts

    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    rollouts = make_synthetic_rollouts(
        n_tasks=3, n_id=3, n_ood=2, d_model=64, d_h=args.d_h, budget=220, seed=0
    ).materialize()
    ood = [r for r in rollouts if r.is_ood]
    cases = pick_cases([r for r in ood if r.T > max(args.steps)], args.cases)
    types = {r.rollout_id: r.category for r in ood}
    models = {
        "VLA-Scope (method)": MethodScorer(VLAScope(n_components=8).fit(rollouts)),
        "ActProbe": ActProbe(epochs=2, action_source="commands").fit(ood),
        "SAFE-MLP": SafeMLP(epochs=2).fit(ood),
        "SAFE-LSTM": SafeLSTM(epochs=2).fit(ood),
        "Logistic: actions": ContextLogistic(None).fit(ood),
        "Logistic: actions + instruction": ContextLogistic("instruction").fit(ood),
        "Logistic: actions + type": ContextLogistic("type").fit(ood),
    }
    print(
        f"fitted {len(models)} models on {len(ood)} OOD rollouts (d_h = {args.d_h}) in "
        f"{time.perf_counter() - t0:.1f} s; timing {len(cases)} rollouts x "
        f"{args.repeats} calls x {args.runs} runs, torch threads = {args.threads}",
        file=sys.stderr,
    )
    table: dict[str, dict[str, float | None]] = {}
    for name, model in models.items():
        modes = ("stream",) if isinstance(model, MethodScorer) else ("stream", "recompute")
        row: dict[str, float | None] = {}
        for mode in modes:
            runs = [
                measure_latency(
                    model,
                    cases,
                    args.steps,
                    mode=mode,
                    warmup=args.warmup,
                    repeats=args.repeats,
                    ood_types=types,
                )
                for _ in range(args.runs)
            ]
            for k in args.steps:
                row[f"{mode}@{k}"] = float(np.median([r[k]["median_ms"] for r in runs]))
        table[name] = row

    ref = table["VLA-Scope (method)"]
    cols = [f"{m}@{k}" for m in ("stream", "recompute") for k in args.steps]
    print(f"\nmedian ms per scoring call (CPU: {platform.processor() or platform.machine()})\n")
    print("| Method | " + " | ".join(cols) + f" | stream@{args.steps[-1]} / method |")
    print("|---" + "|---:" * (len(cols) + 1) + "|")
    last = f"stream@{args.steps[-1]}"
    for name, row in table.items():
        cells = [f"{row[c]:.3f}" if c in row else "-" for c in cols]
        ratio = row[last] / ref[last]
        print(f"| {name} | " + " | ".join(cells) + f" | {ratio:.1f}x |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"settings": vars(args), "median_ms": table}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
