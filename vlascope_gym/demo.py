"""Run the built-in LIBERO-Spatial scene with the oracle agent and report what happened.

For each task: the instruction, how many actions the oracle needed and whether it succeeded;
a PNG of a few agentview frames of every episode goes to ``--out``. (This is the demo's first
version; the monitored demo with OOD and failure-risk scores builds on it.)
"""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["add_arguments", "run"]

DEFAULT_TASKS = (0, 4, 7)
DEFAULT_OUT = Path("vlascope_out") / "demo"


def _task_list(text: str) -> list[int]:
    from vlascope_gym.envs import LIBERO_SPATIAL_TASKS

    valid = [t.task_id for t in LIBERO_SPATIAL_TASKS]
    if text.strip() == "all":
        return valid
    try:
        tasks = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        tasks = []
    if not tasks or any(t not in valid for t in tasks):
        raise argparse.ArgumentTypeError(
            f"expected comma-separated task ids from {valid} (e.g. 0,4,7) or 'all'; got {text!r}"
        )
    return tasks


def _init_state(text: str) -> int:
    from vlascope_gym.envs import NUM_INIT_STATES

    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value < NUM_INIT_STATES:
        raise argparse.ArgumentTypeError(
            f"expected an initial state id in 0..{NUM_INIT_STATES - 1}; got {text!r}"
        )
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--tasks",
        type=_task_list,
        default=list(DEFAULT_TASKS),
        help="comma-separated LIBERO-Spatial task ids, or 'all' (default: 0,4,7)",
    )
    parser.add_argument(
        "--init-state", type=_init_state, default=0, help="fixed initial state 0-49 (default: 0)"
    )
    parser.add_argument("--seed", type=int, default=0, help="reset seed (default: 0)")
    parser.add_argument(
        "--frames", type=int, default=4, help="frames per episode in the PNG (default: 4)"
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=DEFAULT_OUT,
        help=f"output folder (default: ./{DEFAULT_OUT})",
    )


def run(args: argparse.Namespace) -> int:
    import gymnasium as gym
    import numpy as np
    from tqdm import tqdm

    import vlascope_gym  # noqa: F401  (registers the env ids)
    from vlascope_gym.agents.oracle import OracleAgent

    if not 1 <= args.frames <= 12:
        raise SystemExit(f"vlascope demo: --frames must be in 1..12; got {args.frames}")
    args.out.mkdir(parents=True, exist_ok=True)
    results = []
    for task_id in tqdm(args.tasks, desc="episodes", unit="episode"):
        # No per-step images (the oracle reads the simulator); frames are rendered on demand.
        env = gym.make(
            "vlascope/LiberoSpatial-v0",
            task_id=task_id,
            camera_size=None,
            render_mode="rgb_array",
        )
        try:
            agent = OracleAgent(env)
            obs, info = env.reset(seed=args.seed, options={"init_state_id": args.init_state})
            agent.reset()
            frames = [(0, env.render())]
            done = False
            while not done:
                obs, _, terminated, truncated, info = env.step(agent.act(obs).action)
                done = terminated or truncated
                if info["step"] % 10 == 0 or done:
                    frames.append((info["step"], env.render()))
        finally:
            env.close()
        picks = np.unique(np.linspace(0, len(frames) - 1, args.frames).round().astype(int))
        results.append(
            {
                "task_id": task_id,
                "instruction": info["instruction"],
                "steps": info["step"],
                "success": info["success"],
                "frames": [frames[i] for i in picks],
            }
        )

    width = max(len(r["instruction"]) for r in results)
    print(f"\n{'task':>4}  {'instruction':<{width}}  {'steps':>5}  success")
    for r in results:
        mark = "yes" if r["success"] else "NO"
        print(f"{r['task_id']:>4}  {r['instruction']:<{width}}  {r['steps']:>5}  {mark}")
    png = args.out / "oracle_frames.png"
    _save_frames(results, png)
    solved = sum(r["success"] for r in results)
    print(f"\n{solved}/{len(results)} episodes succeeded within the 220-action budget.")
    print(f"Frames: {png.resolve()}")
    return 0 if solved == len(results) else 1


def _save_frames(results: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    cols = max(len(r["frames"]) for r in results)
    fig = plt.figure(figsize=(2.4 * cols, 2.9 * len(results)), layout="constrained")
    for sub, r in zip(np.atleast_1d(fig.subfigures(len(results), 1)), results, strict=True):
        outcome = "success" if r["success"] else "failure"
        sub.suptitle(
            f"task {r['task_id']}: {r['instruction']} ({outcome}, {r['steps']} steps)",
            fontsize=8,
        )
        axes = np.atleast_1d(sub.subplots(1, cols))
        for ax in axes:
            ax.axis("off")
        for ax, (step, frame) in zip(axes, r["frames"], strict=False):
            ax.imshow(frame)
            ax.set_title(f"step {step}", fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)
