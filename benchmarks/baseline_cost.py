"""Project the wall time of `vlascope evaluate --baselines ...` on a store before running it.

Times a few training epochs of each neural baseline on one inner split of the store's OOD
rollouts (eight tasks train, one validates, as in the protocol), on one thread as the
protocol's workers do, and extrapolates to the whole protocol: per seed, ten outer folds,
each with every selection candidate trained on eight tasks plus the refit on nine
(ActProbe: one candidate with early stopping, an upper bound at its full epochs; SAFE:
the 12-point lr x lambda grid). The first fit in a process pays a warm-up, not counted.

    python benchmarks/baseline_cost.py vlascope_out/benchmark \\
        --epochs actprobe=100,safe-mlp=10,safe-lstm=1 --seeds 1 --jobs 2
"""

from __future__ import annotations

import argparse
import time

from vlascope_gym.baselines.protocol import one_thread
from vlascope_gym.baselines.registry import get_baseline
from vlascope_gym.commands.baseline_options import parse_epochs
from vlascope_gym.data import RolloutDataset

FULL = {"actprobe": 400, "safe-mlp": 1000, "safe-lstm": 1000}


def epoch_seconds(name: str, inner, val, action_source: str, n: int = 3) -> float:
    """CPU seconds per epoch of ``name`` on ``inner`` (timed over ``n`` epochs)."""
    spec = get_baseline(name)
    extra = {"action_source": action_source} if name == "actprobe" else {}
    kwargs = {**spec.grid[0], **extra, **({"patience": 10**6} if name == "actprobe" else {})}
    spec.build(kwargs, epochs=1).fit(inner, **({"validation": val} if extra else {}))
    model = spec.build(kwargs, epochs=n)
    t = time.process_time()
    model.fit(inner, **({"validation": val} if extra else {}))
    return (time.process_time() - t) / n


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("store", help="rollout store directory")
    p.add_argument("--epochs", type=parse_epochs, default=None, help="as --baseline-epochs")
    p.add_argument("--seeds", type=int, default=3, help="how many seeds (default 3)")
    p.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--baselines", default="actprobe,safe-mlp,safe-lstm")
    a = p.parse_args()
    ds = RolloutDataset(a.store)
    ood = [ds[i] for i, c in enumerate(ds.categories) if c != "id"]
    tasks = sorted({r.task_id for r in ood})
    inner = [r for r in ood if r.task_id not in tasks[:2]]
    val = [r for r in ood if r.task_id == tasks[1]]
    scale = (len(ood) - len(ood) / len(tasks)) / len(inner)  # refit on nine tasks
    source = "actions" if all(r.actions is not None for r in ood) else "commands"
    total = 0.0
    with one_thread():
        for name in a.baselines.split(","):
            epochs = a.epochs.get(name) if isinstance(a.epochs, dict) else a.epochs
            epochs = epochs or FULL[name]
            per_epoch = epoch_seconds(name, inner, val, source)
            fits = len(get_baseline(name).grid) + scale  # candidates + the refit
            cpu = a.seeds * len(tasks) * fits * per_epoch * epochs
            total += cpu
            print(
                f"{name}: {per_epoch:.3f} CPU s/epoch on {len(inner)} rollouts; {epochs} "
                f"epochs x {fits:.2f} fits x {len(tasks)} folds x {a.seeds} seeds = "
                f"{cpu:,.0f} CPU s"
            )
    print(f"total {total:,.0f} CPU s: about {total / a.jobs / 60:,.1f} min on {a.jobs} workers")


if __name__ == "__main__":
    main()
