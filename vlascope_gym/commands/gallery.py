"""Draw every shift type at every level on one task, as one picture.

A row per shift type, a column per level (and a first column without any shift); each
cell is the first agent-view frame of an episode (upright), the language row with the
instruction the policy reads under each frame. Every cell shows the same initial state;
the cell of level ``l`` resets with seed ``seed + l``, so a row shows different draws
(camera modes, noise families) at growing strength rather than one draw scaled.
"""

from __future__ import annotations

import argparse
import textwrap


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from vlascope_gym.commands.options import bounded_int

    parser.add_argument("--task", type=_task, default=0, help="LIBERO-Spatial task id, 0-9")
    parser.add_argument("--out", type=_png_path, default="gallery.png", help="PNG file to write")
    parser.add_argument(
        "--size", type=bounded_int(32, 1024, "--size"), default=256, help="frame size in pixels"
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="base reset seed (the level-l cells use seed + l)"
    )
    parser.add_argument("--init-state", type=_init_state, default=0, help="initial state id, 0-49")
    parser.add_argument(
        "--levels", action="store_true", help="also print the table of what each level means"
    )


def _task(text: str) -> int:
    from vlascope_gym.commands.options import parse_tasks

    if not str(text).strip().isdigit():
        raise argparse.ArgumentTypeError(f"--task must be one task id, e.g. 3; got {text!r}")
    return parse_tasks(text)[0]  # the range check, with the valid range in its message


def _init_state(text: str) -> int:
    from vlascope_gym.commands.options import bounded_int
    from vlascope_gym.envs.tasks import NUM_INIT_STATES

    return bounded_int(0, NUM_INIT_STATES - 1, "--init-state")(text)


def _png_path(text: str) -> str:
    if not str(text).lower().endswith(".png"):
        raise argparse.ArgumentTypeError(f"--out must name a .png file; got {text!r}")
    return str(text)


def frames(task: int, size: int, seed: int, init_state: int, progress: bool = True):
    """``{(type, level): (upright frame, instruction)}``, with ``("id", 0)`` unshifted."""
    import gymnasium as gym
    from tqdm import tqdm

    import vlascope_gym  # noqa: F401  (registers the env id)
    from vlascope_gym.perturb import LEVELS, SHIFT_TYPES, make_shift

    env = gym.make("vlascope/LiberoSpatial-v0", task_id=task, camera_size=size)
    cells = [("id", None)] + [(t, lv) for t in SHIFT_TYPES for lv in LEVELS]
    out = {}
    try:
        for shift, level in tqdm(cells, desc="gallery", unit="cell", disable=not progress):
            wrapped = make_shift(env, shift, level)
            obs, _ = wrapped.reset(seed=seed + (level or 0), options={"init_state_id": init_state})
            # Observations are upside down, as LIBERO's are (vlascope_gym.envs.adapter).
            out[(shift, level or 0)] = (obs["agentview_image"][::-1].copy(), obs["instruction"])
            detach = getattr(wrapped, "detach", None)
            if detach is not None:  # leave the scene unshifted for the next cell
                detach()
    finally:
        env.close()
    return out


def draw(cells, path: str, task: int) -> None:
    """Lay ``cells`` (from :func:`frames`) out as a grid and save it as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vlascope_gym.perturb import LEVELS, SHIFT_TYPES

    cols = [0, *LEVELS]
    fig, axes = plt.subplots(
        len(SHIFT_TYPES),
        len(cols),
        figsize=(2.2 * len(cols), 2.45 * len(SHIFT_TYPES) + 0.6),
        gridspec_kw={"hspace": 0.32, "wspace": 0.04},
    )
    fig.subplots_adjust(left=0.04, right=0.99, top=0.95, bottom=0.03)
    for r, shift in enumerate(SHIFT_TYPES):
        for c, level in enumerate(cols):
            ax = axes[r, c]
            image, instruction = cells[("id", 0) if level == 0 else (shift, level)]
            ax.imshow(image)
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title("no shift" if level == 0 else f"level {level}", fontsize=10)
            if c == 0:
                ax.set_ylabel(shift, fontsize=11)
            if shift == "language":
                ax.set_xlabel(textwrap.fill(instruction, 34), fontsize=5.2, linespacing=1.0)
    title = f"vlascope-gym shifts, LIBERO-Spatial task {task}: {cells[('id', 0)][1]}"
    fig.suptitle(title, fontsize=9, y=0.985)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    cells = frames(args.task, args.size, args.seed, args.init_state)
    draw(cells, args.out, args.task)
    print(f"wrote {args.out}: 7 shift types x 5 levels on task {args.task}")
    if args.levels:
        from vlascope_gym.perturb.levels import level_table_markdown

        print(level_table_markdown())
    return 0
