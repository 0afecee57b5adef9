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
from pathlib import Path

from vlascope_gym.commands.options import (
    add_scene_arguments,
    bounded_int,
    count,
    gpu_share,
    parse_shard,
    parse_tasks,
    parse_types,
    positive_int,
)

__all__ = ["add_arguments", "run"]

DEFAULT_OUT = Path("vlascope_out") / "rollouts"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from vlascope_gym import agents  # light: the registry, no agent module

    parser.add_argument(
        "--agent", choices=agents.available(), default="scripted", help="the policy"
    )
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
    add_scene_arguments(parser)
    parser.add_argument("--seed", type=count, default=0, help="protocol (and scripted agent) seed")
    parser.add_argument(
        "--limit", type=count, default=None, help="record at most this many, then stop"
    )
    parser.add_argument("--frames", action="store_true", help="store JPEG frames too")


def run(args: argparse.Namespace) -> int:
    from vlascope_gym import agents
    from vlascope_gym.commands import UsageError

    takes = [n for n in agents.available() if "checkpoint" in agents.registry.options(n)]
    agent = agents.registry.entry(args.agent)
    if "checkpoint" in agent.required and args.checkpoint is None:
        raise UsageError(
            f"--agent {args.agent} needs --checkpoint PATH: a local OpenVLA checkpoint "
            "directory, or a TinyVLA one made by TinyVLA(...).save_pretrained(PATH)"
        )
    if args.agent not in takes and args.checkpoint is not None:
        raise UsageError(
            f"--checkpoint is for --agent {' or '.join(takes)}, not --agent {args.agent}"
        )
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

    from vlascope_gym.commands.recording import finish, record
    from vlascope_gym.perturb import ShiftSampler
    from vlascope_gym.runs.collection import collect, rollout_id, summary_table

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
    result = record(
        "collect",
        collect,
        protocol,
        args,
        agent=args.agent,
        checkpoint=args.checkpoint,
        unnorm_key=args.unnorm_key,
        trust_remote_code=args.trust_remote_code,
        shard=args.shard,
        record_frames=args.frames,
        ray=args.ray,
        gpus_per_worker=args.gpus_per_worker,
        attempts=args.attempts,
    )
    if result is None:
        return 2
    print(
        f"\n{result.already} already stored, {len(result.recorded)} recorded now, "
        f"{len(result.planned) - result.already - len(result.recorded)} left\n"
    )
    for spec, reason in result.failed:
        print(f"failed: {rollout_id(spec)} ({spec}): {reason}")
    print(summary_table(result.out, result.planned))
    print()
    return finish(result)
