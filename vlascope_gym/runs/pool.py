"""Episodes in spawned worker processes, each with one long-lived runner.

Collection and the demo both run a list of episode specs in N processes: each process
builds one runner (its scene envs, its agent) and calls it on the specs it is handed.
Specs are handed out in submission order, which is by task, so a worker mostly reuses its
scene env. ``spawn``, not ``fork``: MuJoCo's GL contexts and torch's threads do not
survive a fork.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

__all__ = ["run_in_processes"]

_RUNNER: Any = None


def _init(factory: Callable, args: tuple) -> None:
    global _RUNNER
    import vlascope_gym  # noqa: F401  (registers the env id in this process)

    _RUNNER = factory(*args)


def _call(spec: Any) -> Any:
    return _RUNNER(spec)


def run_in_processes(
    factory: Callable[..., Callable[[Any], Any]],
    args: tuple,
    specs: Sequence[Any],
    workers: int,
    on_result: Callable[[int, Any], None],
) -> None:
    """``factory(*args)`` once per process (a picklable, module-level callable), then
    ``runner(spec)`` for every spec; ``on_result(index, result)`` as each finishes. A
    worker's exception cancels what has not started and is raised here."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    from vlascope_gym.envs.rendering import set_gl_threads

    set_gl_threads(workers)  # the workers inherit it: llvmpipe threads share the cores
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(
        workers, mp_context=context, initializer=_init, initargs=(factory, args)
    ) as pool:
        # One spec per call, so results are reported as each episode ends.
        futures = {pool.submit(_call, spec): i for i, spec in enumerate(specs)}
        try:
            for future in as_completed(futures):
                on_result(futures[future], future.result())
        except BaseException:
            for future in futures:
                future.cancel()
            raise
