"""Choosing a risk predictor among :class:`VLAScope` variants by an inner leave-one-task-out.

Beyond the paper, whose risk predictor has fixed hyperparameters (32 PCA components, the
one-hot predicted type): :func:`select_variant` cross-validates a few candidates on the
training tasks only and keeps the one with the best mean held-out ROC-AUC over
:data:`SELECTION_STEPS`, so the choice never sees the task it is judged on. The
candidates differ only in the risk predictor (they share the characterizer), so one
cross-validation fits them all on shared folds (:func:`cross_validate_variants`).

:func:`nested_selection` is the honest evaluation of that procedure: for every outer
held-out task it selects on the other nine, then reports the chosen candidate's outer
held-out predictions for that task. The model it describes is what ``vlascope train
--select`` fits: selection on the whole store, then a refit of the winner.

Example:
    >>> from vlascope_gym import scoring
    >>> rollouts = scoring.make_synthetic_rollouts(n_tasks=4, n_id=4, n_ood=4,
    ...     d_model=8, d_h=16, budget=40, seed=0).materialize()
    >>> grid = candidate_grid(scoring.VLAScope(), n_components=(2, 4))
    >>> sorted(grid)
    ['joint-pc2', 'joint-pc4', 'onehot-pc2', 'onehot-pc4', 'proba-pc2', 'proba-pc4']
    >>> choice = select_variant(rollouts, grid, steps=(10, 20))
    >>> choice.best in grid
    True
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from vlascope_gym.scoring.metrics import roc_auc
from vlascope_gym.scoring.model import VLAScope
from vlascope_gym.scoring.risk import TYPE_ENCODINGS
from vlascope_gym.scoring.validation import CVReport, cross_validate_variants

SELECTION_STEPS: tuple[int, ...] = (10, 30, 60)
"""The steps whose held-out ROC-AUCs are averaged to rank candidates (the report's early,
middle and step-60 checkpoints)."""

DEFAULT_COMPONENTS: tuple[int, ...] = (8, 16, 32)
"""The PCA sizes :func:`candidate_grid` tries unless told otherwise."""


def candidate_grid(
    model: VLAScope,
    *,
    n_components: Sequence[int] = DEFAULT_COMPONENTS,
    type_encodings: Sequence[str] = TYPE_ENCODINGS,
    averaged_pairs: bool = False,
    risk_rollouts: Sequence[str] = ("ood",),
) -> dict[str, VLAScope]:
    """Variants of ``model`` over PCA sizes and type encodings, named ``"proba-pc16"``.

    With ``averaged_pairs``, also each pair of neighbouring sizes averaged
    (``VLAScope(n_components=16, averaged_components=(8,))``, named ``"proba-pc8+16"``).
    Each ``risk_rollouts`` value gives one copy of the grid; the copy for ``"all"`` (risk
    predictors that also learn from the in-distribution rollouts) has names ending in
    ``"-id"`` (``"proba-pc16-id"``). Every other parameter is ``model``'s; with its
    defaults the grid contains the paper's predictor (``"onehot-pc32"``).
    """
    base = {**model.get_params(), "averaged_components": ()}
    sizes = sorted({int(n) for n in n_components})
    out = {}
    for pool in dict.fromkeys(risk_rollouts):
        suffix = {"ood": "", "all": "-id"}.get(pool)
        if suffix is None:
            raise ValueError(f"risk_rollouts entries must be 'ood' or 'all', got {pool!r}")
        for encoding in type_encodings:
            settings = {**base, "type_encoding": encoding, "risk_rollouts": pool}
            for n in sizes:
                out[f"{encoding}-pc{n}{suffix}"] = VLAScope(**{**settings, "n_components": n})
            if averaged_pairs:
                for small, large in zip(sizes[:-1], sizes[1:], strict=True):
                    out[f"{encoding}-pc{small}+{large}{suffix}"] = VLAScope(
                        **{**settings, "n_components": large, "averaged_components": (small,)}
                    )
    if not out:
        raise ValueError("the candidate grid is empty: pass n_components and type_encodings")
    return out


DEFAULT_ENCODINGS: tuple[str, ...] = ("joint",)
"""The type inputs :func:`default_grid` tries. On the built-in benchmark the joint input (the
type probabilities times the OOD score) did better than the probabilities alone at every PCA
size and step in two reports (by 0.01-0.02 ROC-AUC), which did better than the paper's
one-hot; the paper's predictor is evaluated beside the grid anyway."""


def default_grid(model: VLAScope) -> dict[str, VLAScope]:
    """The grid ``vlascope evaluate`` and ``vlascope train --select`` search: ``model``'s
    PCA size, half and a quarter of it (the paper's 32: 8, 16, 32), and each neighbouring
    pair averaged (8+16, 16+32), with the type input of :data:`DEFAULT_ENCODINGS`, each
    trained on the shifted rollouts (the paper) and on every rollout (``"-id"``).

    The averaged pairs are there because the held-out tasks' risks carry a task-wide offset
    that differs from one PCA size to the next: on the built-in benchmark, selecting 8 for
    some held-out tasks and 16 for others pooled to a lower ROC-AUC (0.600 / 0.713 / 0.747 at
    steps 10 / 30 / 60) than either size alone (0.627-0.654 / 0.748-0.753 / 0.769-0.771),
    while their average pooled to 0.646 / 0.763 / 0.777.
    """
    n = int(model.n_components)
    sizes = sorted({max(1, n // 4), max(1, n // 2), n})
    return candidate_grid(
        model,
        n_components=sizes,
        type_encodings=DEFAULT_ENCODINGS,
        averaged_pairs=True,
        risk_rollouts=("ood", "all"),
    )


def held_out_auc(report: CVReport, step: int) -> float | None:
    """Held-out risk ROC-AUC at ``step`` over the shifted rollouts still active there."""
    active = [p for p in report.predictions if p.is_ood and p.T > step]
    y = np.array([p.label for p in active], dtype=np.int64)
    s = np.array([p.risk_at(step) for p in active])
    return roc_auc(y, s) if len(active) else None


@dataclass(frozen=True)
class Selection:
    """The outcome of :func:`select_variant`.

    Attributes:
        best: the chosen candidate's name (ties: the first in the grid's order).
        by_step: every candidate's held-out ROC-AUC at each selection step.
        scores: their means over ``steps_used``.
        steps_used: the selection steps where every candidate's ROC-AUC is defined.
    """

    best: str
    by_step: dict[str, dict[int, float | None]]
    scores: dict[str, float]
    steps_used: tuple[int, ...] = ()

    def to_dict(self) -> dict:
        return {
            "best": self.best,
            "steps_used": list(self.steps_used),
            "scores": dict(self.scores),
            "by_step": {n: {str(k): v for k, v in d.items()} for n, d in self.by_step.items()},
        }


def rank_reports(reports: Mapping[str, CVReport], steps: Sequence[int]) -> Selection:
    """The :class:`Selection` among candidates' leave-one-task-out reports.

    Candidates are ranked by their mean ROC-AUC over the steps where every candidate has
    one (a step is undefined for all alike when no failure or no success is still active
    there); a ValueError when no step is defined for all.
    """
    by_step = {n: {k: held_out_auc(r, k) for k in steps} for n, r in reports.items()}
    common = [k for k in steps if all(d[k] is not None for d in by_step.values())]
    if not common:
        raise ValueError(
            f"no step of {list(steps)} has a defined held-out ROC-AUC for every candidate "
            "(too few failures or successes still active there)"
        )
    scores = {n: float(np.mean([d[k] for k in common])) for n, d in by_step.items()}
    best = max(reports, key=lambda n: scores[n])  # max keeps the first of equals
    return Selection(best, by_step, scores, tuple(common))


def _check_steps(steps) -> tuple[int, ...]:
    steps = tuple(steps)
    if not steps or any(isinstance(k, bool) or not isinstance(k, int) or k < 1 for k in steps):
        raise ValueError(f"steps must be positive integers, got {steps!r}")
    return steps


def select_variant(
    rollouts,
    candidates: Mapping[str, VLAScope],
    *,
    steps: Sequence[int] = SELECTION_STEPS,
    n_jobs: int = 1,
    progress: bool = False,
) -> Selection:
    """The candidate with the best mean leave-one-task-out risk ROC-AUC over ``steps``.

    ``rollouts`` needs at least three tasks (each inner training set must hold two for the
    predicted training types). The steps must not precede the candidates' ``k_min``.
    """
    steps = _check_steps(steps)
    if not candidates:
        raise ValueError("select_variant needs at least one candidate")
    reports = cross_validate_variants(
        rollouts, candidates, checkpoints=steps, n_jobs=n_jobs, progress=progress
    )
    return rank_reports(reports, steps)


def _subset(rollouts, indices: np.ndarray):
    if hasattr(rollouts, "select"):  # a RolloutDataset: a lazy view, nothing read
        return rollouts.select(indices)
    return [rollouts[int(i)] for i in indices]


def nested_selection(
    rollouts,
    candidates: Mapping[str, VLAScope],
    outer: Mapping[str, CVReport],
    *,
    steps: Sequence[int] = SELECTION_STEPS,
    n_jobs: int = 1,
    progress: bool = False,
) -> tuple[CVReport, dict[int, Selection]]:
    """Selection evaluated without seeing the held-out task.

    Args:
        rollouts: the store the ``outer`` reports were cross-validated on.
        candidates: the grid; ``outer`` must hold each candidate's leave-one-task-out
            report on ``rollouts`` (same order of predictions).
        steps: the selection steps.

    Returns:
        The pooled held-out report of the procedure (for each task, the predictions of the
        candidate chosen on the other tasks) and each task's :class:`Selection`.
    """
    steps = _check_steps(steps)
    missing = [n for n in candidates if n not in outer]
    if missing:
        raise ValueError(f"outer reports missing for candidates {missing}")
    first = outer[next(iter(candidates))]
    tasks = np.array([p.task_id for p in first.predictions])
    choices: dict[int, Selection] = {}
    for task in np.unique(tasks):
        inner = _subset(rollouts, np.flatnonzero(tasks != task))
        choices[int(task)] = select_variant(
            inner, candidates, steps=steps, n_jobs=n_jobs, progress=progress
        )
    predictions = [outer[choices[int(t)].best].predictions[i] for i, t in enumerate(tasks.tolist())]
    folds = [
        {**f, "selected": choices[int(f["task_id"])].best}
        for f in first.folds
        if int(f["task_id"]) in choices
    ]
    report = dataclasses.replace(
        first,
        predictions=predictions,
        params={"selection": sorted(candidates), "steps": list(steps)},
        folds=folds,
        models=None,
        _cache={},
    )
    return report, choices
