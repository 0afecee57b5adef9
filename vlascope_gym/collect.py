"""Run the paper's collection protocol with an agent and record every rollout into a store.

Lays out the ShiftSampler protocol (per task: in-distribution episodes and episodes of every
shift type at levels 1-5), runs each episode on the built-in scene under its shift, and
records it with RolloutRecorder (one atomic HDF5 file per rollout).

Resuming: a rollout's id is a function of its episode spec alone, so re-running the same
command skips what the store already holds and completes the set; a run killed at any
moment (even kill -9) loses only the episodes in flight. Sharding: --shard I/N (I = 1..N)
takes every N-th episode of the protocol from the I-th, so N machines (or runs) partition
it; they may write to one directory. Workers: --workers N runs N processes, each with its
own envs and agent. Every episode depends only on its spec (reset seed, initial state,
shift level; the agent is reset before it and the shift detached from the reused env after
it), so the store's contents are the same whatever the worker count or episode order.

On a Ray cluster: --ray HEAD:6379 (after `ray start` on each machine), or --ray local for a
Ray runtime on this machine alone; --workers is then the number of actors in all, each a
long-lived episode runner (envs and agent kept warm; --gpus-per-worker for a VLA on a GPU).
The actors send each rollout back and this process writes it, so no shared file system is
needed; resume and --shard mean the same. An episode whose actor dies is retried on another,
--attempts times at most, then reported as failed (a later run tries it again).
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

__all__ = [
    "add_arguments",
    "bounded_int",
    "count",
    "gpu_share",
    "parse_shard",
    "parse_tasks",
    "parse_types",
    "positive_int",
    "run",
]

DEFAULT_OUT = Path("vlascope_out") / "rollouts"
# vlascope_gym.data.collection.AGENTS, spelled out: importing the data package here would
# load h5py and the scoring stack on every `vlascope --help`.
AGENT_CHOICES = ("scripted", "oracle", "openvla")


def parse_tasks(text: str) -> list[int]:
    """``"0-9"``, ``"0,3,5"`` or ``"0-4,7"`` to a sorted list of distinct task ids (0-9)."""
    from vlascope_gym.envs import LIBERO_SPATIAL_TASKS

    valid = {t.task_id for t in LIBERO_SPATIAL_TASKS}
    tasks: set[int] = set()
    for part in str(text).split(","):
        m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
        if not m or (m[2] is not None and int(m[2]) < int(m[1])):
            raise argparse.ArgumentTypeError(
                f"tasks must be ids or ranges like 0-9, 0,3,5 or 0-4,7; got {text!r}"
            )
        tasks.update(range(int(m[1]), int(m[2] or m[1]) + 1))
    if not tasks <= valid:
        bad = sorted(tasks - valid)
        shown = ", ".join(map(str, bad[:3])) + (
            f", ... ({len(bad)} in all)" if len(bad) > 3 else ""
        )
        raise argparse.ArgumentTypeError(
            f"task ids must be in {min(valid)}-{max(valid)} (the built-in scene's "
            f"{len(valid)} LIBERO-Spatial tasks); {text!r} has {shown}"
        )
    return sorted(tasks)


def bounded_int(low: int, high: int, what: str):
    """An argparse ``type`` that takes an int in ``[low, high]`` and names the range."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{what} must be an int in {low}-{high}; got {text!r}")
        return value

    return parse


def parse_shard(text: str) -> tuple[int, int]:
    """``"I/N"`` (I counts from 1) to ``(I, N)``."""
    m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", str(text))
    if not m or not 1 <= int(m[1]) <= int(m[2]):
        raise argparse.ArgumentTypeError(
            f"shard must be I/N with 1 <= I <= N (e.g. 1/4 for the first of four); got {text!r}"
        )
    return int(m[1]), int(m[2])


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


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an int >= 1; got {text!r}")
    return value


def gpu_share(text: str) -> float:
    """A GPU count per actor in 0-16; fractions share a GPU (0.5: two actors each)."""
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not 0 <= value <= 16:  # also false for nan
        raise argparse.ArgumentTypeError(
            f"expected a number of GPUs in 0-16 (e.g. 1, or 0.5 to share one); got {text!r}"
        )
    return value


def count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an int >= 0; got {text!r}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--agent", choices=AGENT_CHOICES, default="scripted", help="the policy")
    parser.add_argument(
        "--checkpoint", type=Path, help="OpenVLA or TinyVLA checkpoint directory (--agent openvla)"
    )
    parser.add_argument("--unnorm-key", default="libero_spatial", help="OpenVLA action statistics")
    parser.add_argument(
        "--trust-remote-code",
        action="store_true",
        help="run an OpenVLA checkpoint's own model code (needed for the real checkpoints)",
    )
    parser.add_argument(
        "--tasks", type=parse_tasks, default="0-9", help="task ids, e.g. 0-9 or 0,3,5"
    )
    parser.add_argument(
        "--id-per-task", type=count, default=50, help="in-distribution episodes per task"
    )
    parser.add_argument(
        "--ood-per-type", type=count, default=20, help="episodes per shift type per task"
    )
    parser.add_argument(
        "--types", type=parse_types, default="all", help="shift types, e.g. camera,light, or all"
    )
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="store directory")
    parser.add_argument(
        "--workers",
        type=positive_int,
        default=1,
        help="processes; with --ray, actors in all (over the cluster's nodes)",
    )
    parser.add_argument(
        "--ray",
        metavar="ADDRESS",
        help="run on a Ray cluster: its address (HEAD:6379), or 'local' for this machine "
        "(needs the [ray] extra)",
    )
    parser.add_argument(
        "--gpus-per-worker",
        type=gpu_share,
        default=0.0,
        help="with --ray: GPUs per actor (1 for OpenVLA; 0.5 puts two on a GPU)",
    )
    parser.add_argument(
        "--attempts",
        type=bounded_int(1, 100, "--attempts"),
        default=3,
        help="with --ray: actors that may die on one episode before it is reported failed",
    )
    parser.add_argument(
        "--shard", type=parse_shard, default="1/1", help="I/N: take the I-th of N shares"
    )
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
    parser.add_argument("--seed", type=count, default=0, help="protocol (and scripted agent) seed")
    parser.add_argument(
        "--limit", type=count, default=None, help="record at most this many, then stop"
    )
    parser.add_argument("--frames", action="store_true", help="store JPEG frames too")


def run(args: argparse.Namespace) -> int:
    from vlascope_gym.cli import UsageError

    if args.agent == "openvla" and args.checkpoint is None:
        raise UsageError(
            "--agent openvla needs --checkpoint PATH: a local OpenVLA checkpoint directory, "
            "or a TinyVLA one made by TinyVLA(...).save_pretrained(PATH)"
        )
    if args.agent != "openvla" and args.checkpoint is not None:
        raise UsageError(f"--checkpoint is for --agent openvla, not --agent {args.agent}")
    if args.ray is None and args.gpus_per_worker:
        raise UsageError("--gpus-per-worker is for --ray; local workers use the GPU they see")
    if args.ray is not None:
        import importlib.util

        if not args.ray.strip():
            raise UsageError("--ray needs a cluster address like HEAD:6379, or 'local'")
        if importlib.util.find_spec("ray") is None:
            raise UsageError(
                "--ray needs Ray, which is not installed: pip install 'vlascope-gym[ray]' "
                '(or pip install -e ".[ray]" in a checkout)'
            )

    from vlascope_gym.data.collection import collect, rollout_id, summary_table
    from vlascope_gym.data.errors import StoreMismatchError
    from vlascope_gym.perturb import ShiftSampler

    protocol = ShiftSampler(
        args.tasks,
        id_per_task=args.id_per_task,
        ood_per_type=args.ood_per_type,
        seed=args.seed,
        types=args.types,
    )
    where = "worker(s)" if args.ray is None else f"Ray actor(s) on {args.ray}"
    shard_note = f", shard {args.shard[0]}/{args.shard[1]}" if args.shard[1] > 1 else ""
    print(
        f"protocol: {len(protocol)} episodes ({len(args.tasks)} task(s) x ({args.id_per_task} "
        f"in-distribution + {len(args.types)} shift type(s) x {args.ood_per_type})){shard_note}; "
        f"agent {args.agent}; {args.workers} {where}; store {args.out}"
    )
    try:
        result = collect(
            protocol,
            args.out,
            agent=args.agent,
            checkpoint=args.checkpoint,
            unnorm_key=args.unnorm_key,
            trust_remote_code=args.trust_remote_code,
            camera_size=args.camera_size,
            max_steps=args.max_steps,
            visual_quality=args.visual_quality,
            workers=args.workers,
            shard=args.shard,
            limit=args.limit,
            record_frames=args.frames,
            ray=args.ray,
            gpus_per_worker=args.gpus_per_worker,
            attempts=args.attempts,
        )
    except (StoreMismatchError, ValueError) as err:
        print(f"vlascope collect: {err}")
        return 2
    print(
        f"\n{result.already} already stored, {len(result.recorded)} recorded now, "
        f"{len(result.planned) - result.already - len(result.recorded)} left\n"
    )
    for spec, reason in result.failed:
        print(f"failed: {rollout_id(spec)} ({spec}): {reason}")
    print(summary_table(result.out, result.planned))
    state = "complete" if result.complete else "incomplete: run the same command again to resume"
    print(f"\nstore: {result.out.resolve()} ({state})")
    return 0 if result.complete else 1
