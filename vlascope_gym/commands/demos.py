"""Record the oracle's demonstrations on the built-in scene, for behaviour cloning.

One episode per task and initial state (LIBERO's convention: demonstrations spread over a
task's fixed initial states), each with its agentview frames (JPEG), the instruction and
the oracle's commands in OpenVLA's 7-D convention (gripper 1 = open), in the rollout store
format. Initial states left out of --init-states are states a policy trained on the store
never saw: the default 0-39 leaves 40-49 for evaluation (`benchmarks/agent_rates.py`).

Resuming, --workers and the store are `vlascope collect`'s: running the same command again
completes the set. A failed demonstration stays in the store marked failed (so a resumed run
does not retry it); it is counted as dropped and `vlascope bc` trains on successes only.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from vlascope_gym.commands import options

__all__ = ["add_arguments", "run"]

DEFAULT_OUT = Path("vlascope_out") / "demos"
MAX_GAIN = 1000.0  # full scale at 1 mm of error: beyond it the controller is bang-bang


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--tasks", type=options.parse_tasks, default="0-9", help="task ids, e.g. 0-9 or 0,3,5"
    )
    parser.add_argument(
        "--init-states",
        type=options.parse_init_states,
        default="0-39",
        help="initial states to demonstrate from (0-49); the rest stay unseen",
    )
    parser.add_argument(
        "--per-task",
        type=options.count,
        default=None,
        help="demonstrations per task: the first N of --init-states (default: all of them)",
    )
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="store directory")
    parser.add_argument("--workers", type=options.positive_int, default=1, help="processes")
    options.add_scene_arguments(parser)
    parser.add_argument(
        "--gain",
        type=options.float_in(0, MAX_GAIN, "--gain"),
        default=None,
        help="the oracle's proportional gain (default 40); lower keeps commands off full scale",
    )
    parser.add_argument("--seed", type=options.count, default=0, help="the episodes' reset seeds")
    parser.add_argument(
        "--limit", type=options.count, default=None, help="record at most this many, then stop"
    )


def run(args: argparse.Namespace) -> int:
    from vlascope_gym.commands import UsageError
    from vlascope_gym.commands.recording import finish, record
    from vlascope_gym.runs.demos import DemoProtocol, demo_summary, record_demos

    init_states = args.init_states
    if args.per_task is not None:
        if not 1 <= args.per_task <= len(init_states):
            raise UsageError(
                f"--per-task {args.per_task}: must be 1..{len(init_states)}, the number of "
                f"--init-states ({len(init_states)}); pass more --init-states (0-49) for more"
            )
        init_states = init_states[: args.per_task]
    protocol = DemoProtocol(args.tasks, init_states, seed=args.seed)
    unseen = 50 - len(init_states)
    print(
        f"demonstrations: {len(protocol)} episodes ({len(args.tasks)} task(s) x "
        f"{len(init_states)} initial states; {unseen} per task left unseen); oracle; "
        f"{args.workers} worker(s); store {args.out}"
    )
    result = record("demos", record_demos, protocol, args, gain=args.gain)
    if result is None:
        return 2
    summary = demo_summary(result.out, result.planned)
    print(f"\n{result.already} already stored, {len(result.recorded)} recorded now")
    print(summary.table())
    print(
        f"\nkept {sum(summary.kept.values())} successful demonstrations ({summary.frames} "
        f"steps); dropped {sum(summary.dropped.values())} failed ones (left in the store, "
        "marked failed; `vlascope bc` skips them)"
    )
    return finish(result)
