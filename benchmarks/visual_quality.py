"""How much ``visual_quality="fast"`` changes what the agents see: first frames, full vs fast.

For each of the ten tasks, the first observation (reset seed 0, initial state ``--init``) of
the built-in scene rendered with robosuite's meshes (``"full"``) and with the low-poly ones
(``"fast"``, the default), and their mean absolute difference in grey levels per pixel and
channel (target: <= 2 on every task). Writes a figure: full frames on top, fast below, and the
absolute difference (amplified ``--gain`` times) underneath, and prints the table.

    python benchmarks/visual_quality.py [--size 256] [--init 0] [--out docs/visual_quality.png]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import gymnasium as gym
import numpy as np

import vlascope_gym  # noqa: F401  (registers the env id)
from vlascope_gym.envs import LIBERO_SPATIAL_TASKS

TARGET = 2.0


def first_frame(task_id: int, quality: str, size: int, init: int) -> np.ndarray:
    env = gym.make(
        "vlascope/LiberoSpatial-v0",
        task_id=task_id,
        camera_size=size,
        visual_quality=quality,
        render_mode="rgb_array",
    )
    try:
        env.reset(seed=0, options={"init_state_id": init})
        return env.render()  # upright
    finally:
        env.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--init", type=int, default=0, help="initial state of every task")
    parser.add_argument("--gain", type=float, default=4.0, help="amplification of |diff|")
    parser.add_argument("--out", type=Path, default=Path("docs/visual_quality.png"))
    parser.add_argument("--json", type=Path, help="also write the differences here")
    args = parser.parse_args(argv)
    if args.gain <= 0:
        parser.error("--gain must be positive")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = range(len(LIBERO_SPATIAL_TASKS))
    frames = {
        t: {q: first_frame(t, q, args.size, args.init) for q in ("full", "fast")} for t in tasks
    }
    mad = {
        t: float(np.abs(f["full"].astype(float) - f["fast"].astype(float)).mean())
        for t, f in frames.items()
    }

    fig, axes = plt.subplots(3, len(tasks), figsize=(2.0 * len(tasks), 6.6), squeeze=False)
    for col, t in enumerate(tasks):
        full, fast = frames[t]["full"], frames[t]["fast"]
        diff = np.abs(full.astype(float) - fast.astype(float)).mean(-1)
        axes[0, col].imshow(full)
        axes[1, col].imshow(fast)
        axes[2, col].imshow(np.clip(diff * args.gain, 0, 255), cmap="gray", vmin=0, vmax=255)
        axes[0, col].set_title(f"task {t}", fontsize=9)
        axes[2, col].set_title(f"mean |diff| {mad[t]:.2f}", fontsize=8)
    for row, label in enumerate(("full", "fast", f"|full - fast| x{args.gain:g}")):
        axes[row, 0].set_ylabel(label, fontsize=9)
    for ax in axes.flat:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(
        f"First frames of the ten tasks at {args.size} px (reset seed 0, initial state "
        f"{args.init}): visual_quality='full' vs 'fast'; mean |diff| in grey levels per pixel",
        fontsize=10,
    )
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=100)
    plt.close(fig)

    print("\n| task | mean abs difference (grey levels) |")
    print("|---|---:|")
    for t in tasks:
        print(f"| {t} | {mad[t]:.2f} |")
    worst = max(mad.values())
    verdict = "holds" if worst <= TARGET else "does not hold"
    print(f"\nworst task {worst:.2f}; the target <= {TARGET:g} {verdict}; figure {args.out}")
    if args.json:
        args.json.write_text(json.dumps({"size": args.size, "init": args.init, "mad": mad}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
