"""Argument types the commands share: task lists, shift types, shards, bounded numbers.

Each is an argparse ``type``: it turns the text into a value or raises
``argparse.ArgumentTypeError`` with a message that names what was expected, so a bad flag
is refused before any work starts.
"""

from __future__ import annotations

import argparse
import math
import re

__all__ = [
    "bounded_int",
    "count",
    "gpu_share",
    "int_at_least",
    "parse_shard",
    "parse_tasks",
    "parse_types",
    "positive_int",
]


def parse_tasks(text: str) -> list[int]:
    """``"0-9"``, ``"0,3,5"`` or ``"0-4,7"`` to a sorted list of distinct task ids (0-9)."""
    from vlascope_gym.envs.tasks import LIBERO_SPATIAL_TASKS

    valid = {t.task_id for t in LIBERO_SPATIAL_TASKS}
    where = f"the built-in scene's {len(valid)} LIBERO-Spatial tasks"
    return parse_id_ranges(text, valid, "task ids", where)


def parse_init_states(text: str) -> list[int]:
    """``"0-39"`` or ``"0,5,7"`` to a sorted list of distinct initial-state ids (0-49)."""
    from vlascope_gym.runs.demos import N_INIT_STATES

    valid = set(range(N_INIT_STATES))
    return parse_id_ranges(text, valid, "init states", f"each task's {N_INIT_STATES} fixed states")


def parse_id_ranges(text: str, valid: set[int], what: str, where: str) -> list[int]:
    """Ids and ranges (``"0-4,7"``) to a sorted list of distinct ids, each in ``valid``."""
    ids: set[int] = set()
    for part in str(text).split(","):
        m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
        if not m or (m[2] is not None and int(m[2]) < int(m[1])):
            raise argparse.ArgumentTypeError(
                f"{what} must be ids or ranges like 0-9, 0,3,5 or 0-4,7; got {text!r}"
            )
        ids.update(range(int(m[1]), int(m[2] or m[1]) + 1))
    if not ids <= valid:
        bad = sorted(ids - valid)
        shown = ", ".join(map(str, bad[:3])) + (
            f", ... ({len(bad)} in all)" if len(bad) > 3 else ""
        )
        raise argparse.ArgumentTypeError(
            f"{what} must be in {min(valid)}-{max(valid)} ({where}); {text!r} has {shown}"
        )
    return sorted(ids)


def parse_types(text: str) -> tuple[str, ...]:
    """``"camera,light"`` to shift types in the package order; ``"all"`` for every one."""
    from vlascope_gym.taxonomy import SHIFT_TYPES

    if str(text).strip() == "all":
        return SHIFT_TYPES
    names = [t.strip() for t in str(text).split(",") if t.strip()]
    unknown = [t for t in names if t not in SHIFT_TYPES]
    if not names or unknown:
        raise argparse.ArgumentTypeError(
            f"types must be 'all' or a comma-separated list of {', '.join(SHIFT_TYPES)}; "
            f"got {text!r}"
        )
    return tuple(t for t in SHIFT_TYPES if t in names)


def parse_shard(text: str) -> tuple[int, int]:
    """``"I/N"`` (I counts from 1) to ``(I, N)``."""
    m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", str(text))
    if not m or not 1 <= int(m[1]) <= int(m[2]):
        raise argparse.ArgumentTypeError(
            f"shard must be I/N with 1 <= I <= N (e.g. 1/4 for the first of four); got {text!r}"
        )
    return int(m[1]), int(m[2])


def _as_int(text: str) -> int | None:
    try:
        return int(text)
    except ValueError:
        return None


def bounded_int(low: int, high: int, what: str):
    """An argparse ``type`` that takes an int in ``[low, high]`` and names the range."""

    def parse(text: str) -> int:
        value = _as_int(text)
        if value is None or not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{what} must be an int in {low}-{high}; got {text!r}")
        return value

    return parse


def int_at_least(low: int, what: str | None = None):
    """An argparse ``type`` that takes an int ``>= low``; ``what`` is the message's start."""
    message = what or f"expected an int >= {low}"

    def parse(text: str) -> int:
        value = _as_int(text)
        if value is None or value < low:
            raise argparse.ArgumentTypeError(f"{message}; got {text!r}")
        return value

    return parse


def float_in(low: float, high: float, what: str):
    """An argparse ``type`` that takes a number in ``(low, high]`` and names the range."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not low < value <= high:  # also false for nan
            raise argparse.ArgumentTypeError(
                f"{what} must be a number above {low:g} and at most {high:g}; got {text!r}"
            )
        return value

    return parse


positive_int = int_at_least(1)
count = int_at_least(0)


def gpu_share(text: str) -> float:
    """A GPU count per actor in 0-16; fractions share a GPU (0.5: two actors each)."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0 <= value <= 16:  # also false for nan
        raise argparse.ArgumentTypeError(
            f"expected a number of GPUs in 0-16 (e.g. 1, or 0.5 to share one); got {text!r}"
        )
    return value


def add_scene_arguments(parser: argparse.ArgumentParser) -> None:
    """``--camera-size``, ``--visual-quality`` and ``--max-steps``: the built-in scene's
    settings, as every command that runs episodes takes them (see :func:`scene_kwargs`)."""
    parser.add_argument("--camera-size", type=positive_int, default=256, help="render side (px)")
    parser.add_argument(
        "--visual-quality",
        choices=("fast", "full"),
        default="fast",
        help="fast: low-poly visual meshes (same physics); full: robosuite's meshes",
    )
    parser.add_argument(
        "--max-steps", type=positive_int, default=220, help="action budget (LIBERO's is 220)"
    )


def scene_kwargs(args: argparse.Namespace) -> dict:
    """The keyword arguments of :func:`add_scene_arguments`' options."""
    return {
        "camera_size": args.camera_size,
        "max_steps": args.max_steps,
        "visual_quality": args.visual_quality,
    }
