"""A rollout store as the input of ``vlascope train`` and ``vlascope evaluate``.

Both commands fit the method with leave-one-task-out folds, which asks more of a store
than reading it does. Everything that would otherwise fail deep inside scikit-learn is
checked here, up front, and reported in words (:class:`InputError`): an empty store, too
few tasks, a single outcome, a missing in-distribution or shifted part. Invalid files
(corrupt, or with dimensions other than the store's ``dataset.json`` says) are skipped
with one warning that names each of them and why, as long as the rest is usable.
"""

from __future__ import annotations

import warnings
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import numpy as np

from vlascope_gym.data import (
    InvalidRolloutFile,
    RolloutDataset,
    RolloutStoreError,
    SkippedRolloutWarning,
)
from vlascope_gym.taxonomy import CATEGORIES, IN_DISTRIBUTION, SHIFT_TYPES

T = TypeVar("T")

# A fold trains on all tasks but one, and the training-side types need a further
# leave-one-task-out inside those: three tasks is the least that works.
MIN_TASKS_CV = 3
MIN_TASKS_FIT = 2
_LISTED = 5


class InputError(ValueError):
    """The store cannot serve the command; the message says what is wrong and what to do."""


@dataclass
class SkippedFile:
    path: Path
    reason: str

    def __str__(self) -> str:
        return f"{self.path.name}: {self.reason}"


def describe_skipped(skipped: list[SkippedFile]) -> str:
    """One line naming the skipped files (the first few) and why."""
    shown = "; ".join(str(s) for s in skipped[:_LISTED])
    more = f"; and {len(skipped) - _LISTED} more" if len(skipped) > _LISTED else ""
    return f"skipped {len(skipped)} invalid rollout file(s): {shown}{more}"


def open_store(path: str | Path, *, strict: bool = False) -> tuple[RolloutDataset, list]:
    """Open ``path`` as a rollout store; return the dataset and the files it skipped.

    Raises:
        InputError: no such directory, no ``dataset.json``, an invalid ``dataset.json``,
            or (with ``strict``) the first invalid rollout file.
    """
    path = Path(path)
    if not path.is_dir():
        raise InputError(
            f"{path}: no such directory; DATA is a rollout store written by `vlascope collect`"
        )
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SkippedRolloutWarning)
            ds = RolloutDataset(path, strict=strict)
    except FileNotFoundError as err:
        raise InputError(str(err)) from None
    except RolloutStoreError as err:
        raise InputError(f"{err}" + ("" if not strict else " (drop --strict to skip it)")) from None
    skipped = [SkippedFile(bad.path, bad.reason) for bad in ds.skipped]
    return ds, skipped


@dataclass(frozen=True)
class StoreSummary:
    """Counts of a store: per task and category, and the outcomes of each."""

    n_rollouts: int
    tasks: tuple[int, ...]
    counts: dict[tuple[int, str], int]
    successes: dict[tuple[int, str], int]

    @classmethod
    def of(cls, ds: RolloutDataset) -> StoreSummary:
        keys = list(zip(ds.task_ids.tolist(), ds.categories.tolist(), strict=True))
        succ = Counter(k for k, s in zip(keys, ds.successes.tolist(), strict=True) if s)
        return cls(len(ds), tuple(sorted(set(ds.task_ids.tolist()))), Counter(keys), succ)

    def categories(self) -> list[str]:
        present = {c for _, c in self.counts}
        return [c for c in CATEGORIES if c in present]

    def total(self, category: str | None = None, task: int | None = None) -> tuple[int, int]:
        """``(rollouts, successes)`` over the cells matching ``category`` and ``task``."""
        n = s = 0
        for (t, c), count in self.counts.items():
            if (category is None or c == category) and (task is None or t == task):
                n += count
                s += self.successes.get((t, c), 0)
        return n, s

    def table(self) -> str:
        """A plain-text table: rollouts (successes) per task and category."""
        cats = self.categories()
        width = max(9, *(len(c) + 2 for c in cats))
        head = "task".ljust(6) + "".join(c.rjust(width) for c in cats) + "total".rjust(width)
        lines = [head]
        for t in self.tasks:
            cells = []
            for c in cats:
                n = self.counts.get((t, c), 0)
                cells.append((f"{n} ({self.successes.get((t, c), 0)})" if n else "-").rjust(width))
            n, s = self.total(task=t)
            lines.append(str(t).ljust(6) + "".join(cells) + f"{n} ({s})".rjust(width))
        cells = []
        for c in cats:
            n, s = self.total(category=c)
            cells.append(f"{n} ({s})".rjust(width))
        n, s = self.total()
        lines.append("all".ljust(6) + "".join(cells) + f"{n} ({s})".rjust(width))
        return "\n".join(lines)

    def success_rates(self) -> str:
        """One line: the success rate in distribution and under shift."""
        parts = []
        for label, cats in (("in-distribution", [IN_DISTRIBUTION]), ("shifted", SHIFT_TYPES)):
            n = sum(self.total(category=c)[0] for c in cats)
            s = sum(self.total(category=c)[1] for c in cats)
            parts.append(f"{label} {s}/{n} ({100 * s / n:.1f} %)" if n else f"{label} none")
        return "success rate: " + ", ".join(parts)


def check_fittable(ds: RolloutDataset, *, k_min: int, min_tasks: int, skipped: list) -> None:
    """Raise :class:`InputError` unless ``ds`` has what fitting (and ``min_tasks`` for the
    leave-one-task-out) needs: in-distribution and shifted rollouts, two shift types, and
    both outcomes among the shifted rollouts that run past ``k_min``."""
    note = f" ({describe_skipped(skipped)})" if skipped else ""
    if len(ds) == 0:
        raise InputError(f"{ds.path} holds no valid rollouts{note}; collect some first")
    tasks = sorted(set(ds.task_ids.tolist()))
    if len(tasks) < min_tasks:
        raise InputError(
            f"{ds.path} holds rollouts of {len(tasks)} task(s) ({tasks}); the leave-one-task-"
            f"out fitting of this command needs at least {min_tasks} tasks (each fold trains "
            "on the other tasks, and the training-side types hold out one task more)"
        )
    cats = ds.categories
    ood = cats != IN_DISTRIBUTION
    if not ood.any() or ood.all():
        missing = "shifted" if not ood.any() else "in-distribution"
        raise InputError(
            f"{ds.path} has no {missing} rollouts; the OOD characterizer learns from both "
            "(collect with in-distribution episodes and at least two shift types)"
        )
    types = sorted(set(cats[ood].tolist()))
    if len(types) < 2:
        raise InputError(
            f"{ds.path} has shifted rollouts of one type only ({types[0]}); the type "
            "classifier needs at least two shift types"
        )
    long = ood & (ds.lengths > k_min)
    outcomes = set(ds.successes[long].tolist())
    if len(outcomes) < 2:
        what = "succeeded" if outcomes == {True} else "failed"
        raise InputError(
            f"all {int(long.sum())} shifted rollouts longer than k_min = {k_min} actions "
            f"{what}; the risk predictor needs both outcomes (ROC-AUC is undefined otherwise)"
        )
    for task in tasks:
        rest = long & (ds.task_ids != task)
        if len(set(ds.successes[rest].tolist())) < 2:
            raise InputError(
                f"without task {task}, the shifted rollouts longer than k_min = {k_min} have "
                f"a single outcome, so the fold that holds out task {task} cannot train the "
                "risk predictor; collect more rollouts of the other tasks"
            )


def skipping_damaged(
    ds: RolloutDataset, work: Callable[[RolloutDataset], T], warn, skipped: list
) -> T:
    """Run ``work(ds)``; a rollout file found damaged while reading is dropped (appended
    to ``skipped``, with ``warn(message)``) and the work restarts on the rest.

    The store checks array checksums only when an array is read, so a damaged file can
    surface after the dataset was opened; the first pass over the data reads every array,
    so a restart costs at most that pass.
    """
    while True:
        try:
            return work(ds)
        except InvalidRolloutFile as bad:
            keep = np.array([info.path != bad.path for info in ds.info])
            if keep.all():
                raise
            warn(f"skipping {bad.path.name}: {bad.reason}; starting over without it")
            skipped.append(SkippedFile(bad.path, bad.reason))
            ds = ds.select(keep)
