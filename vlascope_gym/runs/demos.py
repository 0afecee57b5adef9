"""Demonstrations: the oracle's in-distribution episodes over the tasks' initial states.

:class:`DemoProtocol` lists one episode per (task, initial state), in LIBERO's convention of
demonstrations spread over a task's fixed initial states; :func:`record_demos` runs it with
the oracle through :func:`~vlascope_gym.runs.collection.collect` (so resume, ``--workers``
and the store format are collection's), with the agentview frames stored. The oracle's
commands are OpenVLA's 7-D convention (translation and rotation deltas, gripper 1 = open),
so the store's ``commands`` are the behaviour-cloning targets as they stand.

A failed demonstration stays in the store, marked failed, so that resuming does not run it
again; :func:`demo_summary` counts it as dropped and the trainer
(:mod:`vlascope_gym.training`) reads successes only.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vlascope_gym.perturb.sampler import IN_DISTRIBUTION, EpisodeList, EpisodeSpec

__all__ = ["DemoProtocol", "DemoSummary", "demo_summary", "record_demos"]

N_INIT_STATES = 50  # the built-in scene's fixed initial states per task


class DemoProtocol(EpisodeList):
    """One in-distribution episode per task and initial state.

    Args:
        tasks: task ids.
        init_states: the initial-state ids to demonstrate from (each in 0..49). Leave some
            out to evaluate the trained policy on states it never saw.
        seed: seeds the episodes' reset seeds (the oracle itself is deterministic).

    Example:
        >>> from vlascope_gym.runs.demos import DemoProtocol
        >>> p = DemoProtocol([0, 1], init_states=range(3))
        >>> len(p), p[4].task_id, p[4].init_state_id, p[4].type
        (6, 1, 1, 'id')
    """

    def __init__(self, tasks: Iterable[int], init_states: Iterable[int], seed: int = 0) -> None:
        self.task_ids = _distinct_ints("tasks", tasks, low=0)
        self.init_states = _distinct_ints("init_states", init_states, low=0, high=N_INIT_STATES)
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"seed must be an int >= 0, got {seed!r}")
        self.seed = int(seed)
        self.specs: tuple[EpisodeSpec, ...] = tuple(self._generate())

    def _generate(self) -> Iterator[EpisodeSpec]:
        for task in self.task_ids:
            words = np.random.SeedSequence(self.seed, spawn_key=(task,)).generate_state(
                N_INIT_STATES, dtype=np.uint64
            )
            for init in self.init_states:
                yield EpisodeSpec(
                    task, init, IN_DISTRIBUTION, None, int(words[init] >> np.uint64(33))
                )

    def get_params(self) -> dict[str, Any]:
        return {
            "tasks": list(self.task_ids),
            "init_states": list(self.init_states),
            "seed": self.seed,
        }


def _distinct_ints(name: str, values: Iterable[Any], low: int, high: int | None = None) -> tuple:
    out = []
    for v in values:
        if isinstance(v, bool) or not isinstance(v, int | np.integer):
            raise ValueError(f"{name} must be ints, got {v!r}")
        if v < low or (high is not None and v >= high):
            bound = f"in {low}..{high - 1}" if high is not None else f">= {low}"
            raise ValueError(f"{name} must be {bound}, got {v}")
        out.append(int(v))
    if not out or len(set(out)) != len(out):
        raise ValueError(f"{name} must be a non-empty list of distinct ints, got {out}")
    return tuple(out)


@dataclass(frozen=True)
class DemoSummary:
    """What a demonstration store holds: per task, successes kept and failures dropped."""

    kept: dict[int, int]
    dropped: dict[int, int]
    frames: int

    def table(self) -> str:
        lines = ["| task | kept | dropped |", "|---:|---:|---:|"]
        for task in sorted(set(self.kept) | set(self.dropped)):
            lines.append(f"| {task} | {self.kept.get(task, 0)} | {self.dropped.get(task, 0)} |")
        lines.append(f"| all | {sum(self.kept.values())} | {sum(self.dropped.values())} |")
        return "\n".join(lines)


def demo_summary(store: str | Path, ids: Sequence[str] | None = None) -> DemoSummary:
    """Count a store's (or these rollouts') successful demonstrations and the dropped ones."""
    from vlascope_gym.data.dataset import RolloutDataset

    ds = RolloutDataset(store)
    wanted = None if ids is None else set(ids)
    kept: dict[int, int] = {}
    dropped: dict[int, int] = {}
    frames = 0
    for rid, task, ok, T in zip(ds.rollout_ids, ds.task_ids, ds.successes, ds.lengths, strict=True):
        if wanted is not None and rid not in wanted:
            continue
        bucket = kept if ok else dropped
        bucket[int(task)] = bucket.get(int(task), 0) + 1
        frames += int(T) if ok else 0
    return DemoSummary(kept, dropped, frames)


def record_demos(
    protocol: DemoProtocol,
    out: str | Path,
    *,
    gain: float | None = None,
    camera_size: int = 256,
    max_steps: int = 220,
    visual_quality: str = "fast",
    workers: int = 1,
    jpeg_quality: int = 95,
    progress: bool = True,
    limit: int | None = None,
):
    """Run the protocol with the oracle into ``out``, frames included (resumable).

    ``gain`` is the oracle's proportional gain (``None``: its default). A lower gain keeps
    more commands below full scale, so the targets vary smoothly with the scene instead of
    jumping between -1, 0 and +1; a store holds one gain (its agent record says which).
    """
    from vlascope_gym.runs.collection import collect

    return collect(
        protocol,
        out,
        agent="oracle",
        oracle_gain=gain,
        camera_size=camera_size,
        max_steps=max_steps,
        visual_quality=visual_quality,
        workers=workers,
        record_frames=True,
        jpeg_quality=jpeg_quality,
        progress=progress,
        limit=limit,
    )
