"""What the commands that record episodes into a resumable store share (``collect`` and
``demos``): running the recording with a store that does not match reported as an error
instead of a traceback, and the closing line that says whether the store is complete."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

__all__ = ["finish", "record"]


def record(command: str, job: Callable[..., Any], protocol, args, /, **kwargs) -> Any | None:
    """``job(protocol, args.out, **kwargs)`` with the options every recording command has
    (``--workers``, ``--limit`` and the scene options) passed on from ``args``; None after
    printing ``vlascope COMMAND: why`` when the store belongs to another protocol or the job
    rejects an argument (exit status 2 for the caller). The store is left as it was: the
    jobs check before they write."""
    from vlascope_gym.commands.options import scene_kwargs
    from vlascope_gym.data.errors import StoreMismatchError

    shared = {"workers": args.workers, "limit": args.limit, **scene_kwargs(args)}
    try:
        return job(protocol, args.out, **shared, **kwargs)
    except (StoreMismatchError, ValueError) as err:
        print(f"vlascope {command}: {err}")
        return None


def finish(result) -> int:
    """Print where the store is and whether it is complete; the command's exit status (0
    complete, 1 if a rerun of the same command has episodes left to record)."""
    state = "complete" if result.complete else "incomplete: run the same command again to resume"
    print(f"store: {result.out.resolve()} ({state})")
    return 0 if result.complete else 1
