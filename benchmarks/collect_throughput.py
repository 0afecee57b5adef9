"""Rollouts per hour of ``vlascope collect``: 1 and 2 workers, ``--visual-quality`` full vs fast.

Each configuration runs the real command (``python -m vlascope_gym.cli collect``, a fresh
process and a fresh store each time) on ``--rollouts`` in-distribution episodes of one task
at ``--camera-size`` px with ``--agent``; the wall time includes starting the processes and
building the scene, as a user's collection does. Configurations are interleaved run by run so
that a busy machine slows them alike; reported: the median rollouts per hour of each, and the
fast/full ratio at each worker count (target: >= 3x at 256 px).

    python benchmarks/collect_throughput.py [--rollouts 4] [--repeats 2] [--agent scripted]
        [--camera-size 256] [--task 0] [--json F]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CONFIGS = [(workers, quality) for workers in (1, 2) for quality in ("full", "fast")]


def run_once(args, workers: int, quality: str) -> float:
    """Rollouts per hour of one collection into a fresh store."""
    with tempfile.TemporaryDirectory(prefix="collect-throughput-") as tmp:
        cmd = [
            sys.executable,
            "-m",
            "vlascope_gym.cli",
            "collect",
            "--agent",
            args.agent,
            "--tasks",
            str(args.task),
            "--id-per-task",
            str(args.rollouts),
            "--ood-per-type",
            "0",
            "--workers",
            str(workers),
            "--camera-size",
            str(args.camera_size),
            "--visual-quality",
            quality,
            "--out",
            str(Path(tmp) / "store"),
        ]
        start = time.perf_counter()
        done = subprocess.run(cmd, capture_output=True, text=True)
        elapsed = time.perf_counter() - start
        if done.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stdout}")
    return args.rollouts * 3600.0 / elapsed


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rollouts", type=int, default=4, help="episodes per collection")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--agent", default="scripted", choices=("scripted", "oracle"))
    parser.add_argument("--camera-size", type=int, default=256)
    parser.add_argument("--task", type=int, default=0)
    parser.add_argument("--json", help="also write the figures to this JSON file")
    args = parser.parse_args(argv)
    if args.rollouts < 2 or args.repeats < 1:
        parser.error("--rollouts must be at least 2 (one per worker) and --repeats at least 1")

    rates: dict[tuple[int, str], list[float]] = {c: [] for c in CONFIGS}
    for r in range(args.repeats):
        for workers, quality in CONFIGS:
            rate = run_once(args, workers, quality)
            rates[(workers, quality)].append(rate)
            print(f"run {r + 1}: {workers} worker(s), {quality}: {rate:.0f} rollouts/h", flush=True)

    med = {c: statistics.median(v) for c, v in rates.items()}
    print(f"\n| workers | visual quality | rollouts/h (median of {args.repeats}) | fast / full |")
    print("|---:|---|---:|---:|")
    for workers, quality in CONFIGS:
        ratio = med[(workers, "fast")] / med[(workers, "full")]
        cell = f"{ratio:.2f}x" if quality == "fast" else ""
        print(f"| {workers} | {quality} | {med[(workers, quality)]:.0f} | {cell} |")
    print(
        f"\n{args.rollouts} in-distribution rollouts of task {args.task} per collection, "
        f"{args.camera_size} px, agent {args.agent}; wall time includes process start and scene "
        f"build"
    )
    if args.json:
        rows = [
            {"workers": w, "visual_quality": q, "rollouts_per_hour": rates[(w, q)]}
            for w, q in CONFIGS
        ]
        with open(args.json, "w") as f:
            json.dump({"args": vars(args), "rows": rows}, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
