"""The paper's baseline protocol: leave-one-task-out, inner selection, refit, several seeds.

For each outer fold (one task held out), the nine training tasks are split once more:
eight train every candidate configuration and one, the *validation task*, selects the
configuration with the highest ROC-AUC at step 60 (``selection_step``); the chosen one
is refitted on all nine tasks and scores the held-out task. Pooled held-out scores give
ROC-AUC at each step on the rollouts still active there (``T > k``); neural baselines
repeat all of it for each seed and report the mean and the spread.

Choices where the paper is silent (documented here and tested):

- The validation task of the fold holding out task ``h`` is the first training task after
  ``h`` in cyclic task order whose rollouts active at the selection step include both
  outcomes (so ROC-AUC is defined). Across the ten folds every task serves once, as far
  as the outcomes allow. When no training task qualifies, selection is skipped: the first
  candidate is refitted and the fold's record says why.
- ActProbe's early stopping watches the validation task's loss while candidates train;
  the refit on nine tasks has no validation data, so it trains for the early-stopping
  epoch found there, on the same cosine schedule.
- ROC-AUC over seeds: the mean, the sample standard deviation (``ddof=1``, 0 for one
  seed), the minimum and the maximum of the per-seed pooled ROC-AUCs.
"""

from __future__ import annotations

import contextlib
import dataclasses
import sys
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits
from tqdm.auto import tqdm

from vlascope_gym.baselines.latency import MODES, latency_samples, pick_cases, summarise
from vlascope_gym.baselines.registry import BaselineSpec, get_baseline
from vlascope_gym.scoring import crossfit
from vlascope_gym.scoring.characterizer import (
    make_type_classifier,
    type_indices,
    type_probabilities,
)
from vlascope_gym.scoring.metrics import roc_auc
from vlascope_gym.scoring.rollout import Rollout
from vlascope_gym.taxonomy import SHIFT_TYPES

DEFAULT_STEPS: tuple[int, ...] = (10, 30, 60, 90, 120, 160, 200, 219)
"""The fixed checkpoints of the paper's Table risk_fixed_steps."""

TypePredictor = Callable[[Sequence[Rollout], Sequence[Rollout]], Sequence[str]]
"""``f(train, test) -> predicted OOD type of each test rollout``, fitted on ``train``."""


def scores_at_step(
    predictions: Mapping[str, np.ndarray], rollouts: Sequence[Rollout], step: int
) -> tuple[np.ndarray, np.ndarray]:
    """Labels and scores at ``step`` of the rollouts still active there (``T > step``)."""
    active = [r for r in rollouts if r.T > step]
    y = np.array([r.failed for r in active], dtype=int)
    s = np.array([predictions[r.rollout_id][step - 1] for r in active], dtype=np.float64)
    return y, s


def roc_auc_at_step(
    predictions: Mapping[str, np.ndarray], rollouts: Sequence[Rollout], step: int
) -> float | None:
    """ROC-AUC at ``step`` on the active rollouts; None where it is undefined (one class,
    or a baseline that does not score that early)."""
    y, s = scores_at_step(predictions, rollouts, step)
    if not np.isfinite(s).all():
        return None
    return roc_auc(y, s)


@dataclass
class Selection:
    """What the inner selection of one outer fold tried and chose."""

    held_out_task: int
    validation_task: int | None
    candidates: list[dict[str, Any]]
    chosen: dict[str, Any]
    refit_epochs: int | None = None
    note: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {
            "held_out_task": self.held_out_task,
            "validation_task": self.validation_task,
            "candidates": self.candidates,
            "chosen": self.chosen,
            "refit_epochs": self.refit_epochs,
            "note": self.note,
        }


def choose_validation_task(
    train: Sequence[Rollout], held_out_task: int, step: int = 60
) -> int | None:
    """The validation task of a fold (see the module notes), or None if none qualifies."""
    tasks = sorted({r.task_id for r in train})
    ordered = [t for t in tasks if t > held_out_task] + [t for t in tasks if t < held_out_task]
    for t in ordered:
        outcomes = {r.failed for r in train if r.task_id == t and r.T > step}
        if len(outcomes) == 2 and len(tasks) > 1:
            return t
    return None


def _fit(spec: BaselineSpec, model, rollouts, types, validation=None):
    kwargs: dict[str, Any] = {}
    if spec.context == "type":
        kwargs["types"] = [types[r.rollout_id] for r in rollouts]
    if spec.early_stopping and validation is not None:
        kwargs["validation"] = validation
    return model.fit(rollouts, **kwargs)


def _predict(spec: BaselineSpec, model, rollouts, types) -> dict[str, np.ndarray]:
    ood_types = [types[r.rollout_id] for r in rollouts] if spec.context == "type" else None
    preds = model.predict_rollouts(rollouts, ood_types=ood_types)
    return {r.rollout_id: p for r, p in zip(rollouts, preds, strict=True)}


def select_and_refit(
    spec: BaselineSpec | str,
    train: Sequence[Rollout],
    *,
    held_out_task: int,
    seed: int = 0,
    epochs: int | None = None,
    selection_step: int = 60,
    types: Mapping[str, str] | None = None,
):
    """The inner protocol of one outer fold. Returns ``(fitted model, Selection)``.

    ``types`` maps rollout ids to predicted OOD types (for the type-context baseline: the
    training-side predictions, made without each rollout's own task).
    """
    spec = get_baseline(spec) if isinstance(spec, str) else spec
    train = list(train)
    if spec.context == "type" and types is None:
        raise ValueError(f"{spec.name} conditions on the predicted type: pass types=")
    val_task = choose_validation_task(train, held_out_task, selection_step)
    candidates: list[dict[str, Any]] = []
    chosen, refit_epochs, note = dict(spec.grid[0]), None, ""
    needs_inner = len(spec.grid) > 1 or spec.early_stopping
    if val_task is None:
        note = (
            f"selection skipped: no training task has both outcomes among its rollouts "
            f"active at step {selection_step}; refitted the first candidate"
        )
    elif needs_inner:
        inner = [r for r in train if r.task_id != val_task]
        val = [r for r in train if r.task_id == val_task]
        best_auc = -np.inf
        for params in spec.grid:
            model = _fit(spec, spec.build(params, seed=seed, epochs=epochs), inner, types, val)
            auc = roc_auc_at_step(_predict(spec, model, val, types), val, selection_step)
            log = getattr(model, "training_log_", None)
            best_epoch = None if log is None else log.best_epoch
            candidates.append({"params": dict(params), "roc_auc": auc, "best_epoch": best_epoch})
            if auc is not None and auc > best_auc:
                best_auc, chosen = auc, dict(params)
                refit_epochs = best_epoch if spec.early_stopping else None
    final_params = dict(chosen)
    if refit_epochs is not None:
        final_params["train_epochs"] = refit_epochs
    model = _fit(spec, spec.build(final_params, seed=seed, epochs=epochs), train, types)
    return model, Selection(held_out_task, val_task, candidates, chosen, refit_epochs, note)


def characterizer_types(train: Sequence[Rollout], test: Sequence[Rollout]) -> list[str]:
    """The method's type classifier (standardised ``z0``, L-BFGS, class-balanced), fitted on
    the OOD rollouts of ``train``; the predicted type of each ``test`` rollout."""
    ood = [r for r in train if r.is_ood]
    if len({r.category for r in ood}) < 2:
        raise ValueError("the type classifier needs OOD training rollouts of two or more types")
    d_model = ood[0].z0.shape[0] // 2
    clf = make_type_classifier(d_model).fit(
        np.stack([r.z0 for r in ood]), type_indices([r.category for r in ood])
    )
    probs = type_probabilities(clf, np.stack([r.z0 for r in test]))
    return [SHIFT_TYPES[i] for i in probs.argmax(axis=1)]


def loto_types(rollouts: Sequence[Rollout], type_predictor: TypePredictor) -> dict[str, str]:
    """Each rollout's type as predicted by ``type_predictor`` fitted without its task."""
    out: dict[str, str] = {}
    for task in sorted({r.task_id for r in rollouts}):
        train = [r for r in rollouts if r.task_id != task]
        test = [r for r in rollouts if r.task_id == task]
        predicted = list(type_predictor(train, test))
        if len(predicted) != len(test):
            raise ValueError(
                f"type_predictor returned {len(predicted)} types for {len(test)} rollouts"
            )
        out.update({r.rollout_id: t for r, t in zip(test, predicted, strict=True)})
    return out


@dataclass
class BaselineResult:
    """The pooled held-out scores of one baseline, per seed, with what selection chose."""

    name: str
    label: str
    seeds: tuple[int, ...]
    predictions: dict[int, dict[str, np.ndarray]] = field(default_factory=dict)
    selections: dict[int, list[Selection]] = field(default_factory=dict)
    latency: dict[str, dict[int, dict]] | None = None
    rollouts: list[Rollout] = field(default_factory=list, repr=False)

    def roc_auc_at(self, step: int) -> dict[str, Any]:
        """ROC-AUC at ``step`` over seeds: mean, std, min, max, per seed, S/F counts."""
        per_seed = [roc_auc_at_step(self.predictions[s], self.rollouts, step) for s in self.seeds]
        y, _ = scores_at_step(self.predictions[self.seeds[0]], self.rollouts, step)
        defined = [v for v in per_seed if v is not None]
        full = len(defined) == len(per_seed) and defined
        return {
            "mean": float(np.mean(defined)) if full else None,
            "std": (float(np.std(defined, ddof=1)) if len(defined) > 1 else 0.0) if full else None,
            "min": float(min(defined)) if full else None,
            "max": float(max(defined)) if full else None,
            "per_seed": per_seed,
            "n_success": int((y == 0).sum()),
            "n_failure": int((y == 1).sum()),
        }

    def to_dict(self, steps: Sequence[int] = DEFAULT_STEPS) -> dict[str, Any]:
        return {
            "name": self.name,
            "label": self.label,
            "seeds": list(self.seeds),
            "roc_auc": {str(k): self.roc_auc_at(k) for k in steps},
            "selections": {
                str(s): [sel.to_dict() for sel in sels] for s, sels in self.selections.items()
            },
            "latency": None
            if self.latency is None
            else {m: {str(k): v for k, v in d.items()} for m, d in self.latency.items()},
        }


@dataclass
class BaselineReport:
    """The result of :func:`evaluate_baselines`: one :class:`BaselineResult` per baseline."""

    results: dict[str, BaselineResult]
    steps: tuple[int, ...]
    settings: dict[str, Any]

    def __getitem__(self, name: str) -> BaselineResult:
        return self.results[name]

    def to_dict(self) -> dict[str, Any]:
        return {
            "settings": self.settings,
            "steps": list(self.steps),
            "baselines": {n: r.to_dict(self.steps) for n, r in self.results.items()},
        }

    def to_markdown(
        self, steps: Sequence[int] = (30, 60), method: Mapping[str, Any] | None = None
    ) -> str:
        """The paper's Table risk_baselines: ROC-AUC (mean ± std over seeds) and latency.

        ``method`` adds the method's row: ``{"label": ..., "roc_auc": {k: float},
        "latency_ms": {k: float}}``.
        """
        head = "| Method | " + " | ".join(f"ROC-AUC @{k} | Latency @{k} (ms)" for k in steps)
        lines = [head + " |", "|---" + "|---:" * (2 * len(steps)) + "|"]
        for res in self.results.values():
            cells = []
            for k in steps:
                auc = res.roc_auc_at(k)
                if auc["mean"] is None:
                    cells.append("undefined")
                elif len(res.seeds) > 1:
                    cells.append(f"{auc['mean']:.4f} ± {auc['std']:.4f}")
                else:
                    cells.append(f"{auc['mean']:.4f}")
                cells.append(_fmt_ms(res.latency, k))
            lines.append(f"| {res.label} | " + " | ".join(cells) + " |")
        if method is not None:
            cells = []
            for k in steps:
                auc = method.get("roc_auc", {}).get(k)
                cells.append("undefined" if auc is None else f"{auc:.4f}")
                ms = method.get("latency_ms", {}).get(k)
                cells.append("n/a" if ms is None else f"{ms:.3f}")
            lines.append(f"| **{method.get('label', 'VLA-Scope')}** | " + " | ".join(cells) + " |")
        return "\n".join(lines)


def _fmt_ms(latency, k) -> str:
    if latency is None or "stream" not in latency:
        return "n/a"
    v = latency["stream"].get(k, {}).get("median_ms")
    return "n/a" if v is None else f"{v:.3f}"


def evaluate_baselines(
    rollouts: Sequence[Rollout],
    baselines: Sequence[str | BaselineSpec] = ("actprobe", "safe-mlp", "safe-lstm"),
    *,
    seeds: Sequence[int] = (0, 1, 2),
    epochs: int | Mapping[str, int] | None = None,
    steps: Sequence[int] = DEFAULT_STEPS,
    selection_step: int = 60,
    ood_only: bool = True,
    type_predictor: TypePredictor | None = None,
    latency: bool = True,
    latency_steps: Sequence[int] = (30, 60),
    latency_cases_per_fold: int = 7,
    progress: bool = True,
    n_jobs: int = 1,
) -> BaselineReport:
    """Run the baseline protocol on a rollout set (see the module notes).

    Args:
        rollouts: the store's rollouts; with ``ood_only`` (the paper's risk evaluation)
            only the OOD ones are used.
        baselines: names (see :data:`~vlascope_gym.baselines.registry.BASELINES`) or specs.
        seeds: neural baselines run once per seed; deterministic ones once.
        epochs: training budget of the neural baselines (an int for all, or per name);
            None keeps each one's full default (ActProbe 400, SAFE 1000).
        type_predictor: how the type-context baseline gets predicted types; the default
            is the method's type classifier (:func:`characterizer_types`). Held-out types
            come from a predictor fitted on the other tasks, training-side types from a
            further leave-one-task-out over the training tasks (as for the method).
        latency: measure streaming and recompute latency with the first seed's refitted
            models, on ``latency_cases_per_fold`` held-out rollouts per fold chosen by a
            fixed id hash.
    """
    specs = [get_baseline(b) if isinstance(b, str) else b for b in baselines]
    pool = [r for r in rollouts if r.is_ood] if ood_only else list(rollouts)
    specs = [_action_source_for(spec, pool) for spec in specs]
    tasks = sorted({r.task_id for r in pool})
    if len(tasks) < 3:
        raise ValueError(
            f"the baseline protocol needs rollouts from at least 3 tasks (one held out, one "
            f"to select on, one or more to train), got {len(tasks)} ({tasks})"
        )
    if len({r.failed for r in pool}) < 2:
        raise ValueError("the rollouts hold one outcome only; ROC-AUC needs both")
    n_jobs = crossfit.check_n_jobs(n_jobs)
    seeds = tuple(int(s) for s in seeds)
    if not seeds:
        raise ValueError("seeds is empty; pass at least one seed, e.g. seeds=(0,)")
    type_predictor = type_predictor or characterizer_types

    held_out_types: dict[str, str] = {}
    train_types: dict[int, dict[str, str]] = {}
    if any(s.context == "type" for s in specs):
        held_out_types = loto_types(pool, type_predictor)
        train_types = {
            task: loto_types([r for r in pool if r.task_id != task], type_predictor)
            for task in tasks
        }

    budgets = {
        spec.name: epochs.get(spec.name) if isinstance(epochs, Mapping) else epochs
        for spec in specs
    }
    units = [
        (i, seed, task)
        for i, spec in enumerate(specs)
        for seed in (seeds if spec.neural else seeds[:1])
        for task in tasks
    ]
    shared = {
        "pool": pool,
        "specs": specs,
        "budgets": budgets,
        "selection_step": selection_step,
        "train_types": train_types,
        "held_out_types": held_out_types,
        # The first seed's refitted models come back for the latency measurement.
        "keep_model": {(i, seeds[0]) for i in range(len(specs))} if latency else set(),
    }
    bar = tqdm(total=len(units), desc="baselines", disable=not progress)
    try:
        outputs = crossfit.parallel_map(_fold_unit, units, n_jobs, bar, shared)
    finally:
        bar.close()
    results: dict[str, BaselineResult] = {}
    for i, spec in enumerate(specs):
        run_seeds = seeds if spec.neural else seeds[:1]
        res = BaselineResult(spec.name, spec.label, run_seeds, rollouts=pool)
        lat_models: list[tuple[Any, list[Rollout]]] = []
        for seed in run_seeds:
            res.predictions[seed], res.selections[seed] = {}, []
        for (j, seed, task), (preds, sel, model) in zip(units, outputs, strict=True):
            if j != i:
                continue
            res.predictions[seed].update(preds)
            res.selections[seed].append(sel)
            # Latency depends on the architecture, not on which fold trained the weights:
            # one model per seed (its own held-out cases) keeps the timing a small share of
            # the run (every fold's model, replayed step by step, took longer than the fits).
            if model is not None and len(lat_models) < len(run_seeds):
                test = [r for r in pool if r.task_id == task]
                lat_models.append((model, pick_cases(test, latency_cases_per_fold)))
        if latency:
            res.latency = _fold_latency(lat_models, latency_steps, held_out_types)
        results[spec.name] = res
    settings = {
        "seeds": list(seeds),
        "epochs": {spec.name: budgets[spec.name] for spec in specs if spec.neural},
        "selection_step": selection_step,
        "ood_only": ood_only,
        "fixed": {spec.name: dict(spec.fixed or {}) for spec in specs},
        "n_rollouts": len(pool),
        "tasks": tasks,
    }
    return BaselineReport(results, tuple(steps), settings)


def _fold_unit(unit: tuple[int, int, int]):
    """One outer fold of one baseline and seed (run in a worker by :func:`evaluate_baselines`):
    the held-out task's predictions, the selection record and, if asked, the model."""
    i, seed, task = unit
    sh = crossfit.SHARED
    spec, pool = sh["specs"][i], sh["pool"]
    train = [r for r in pool if r.task_id != task]
    test = [r for r in pool if r.task_id == task]
    with one_thread():
        model, sel = select_and_refit(
            spec,
            train,
            held_out_task=task,
            seed=seed,
            epochs=sh["budgets"][spec.name],
            selection_step=sh["selection_step"],
            types=sh["train_types"].get(task),
        )
        preds = _predict(spec, model, test, sh["held_out_types"])
    return preds, sel, (model if (i, seed) in sh["keep_model"] else None)


@contextlib.contextmanager
def one_thread():
    """BLAS, OpenMP and (when loaded) torch on one thread for a block, restored after."""
    torch = sys.modules.get("torch")
    before = torch.get_num_threads() if torch is not None else None
    try:
        with threadpool_limits(limits=1):
            if torch is not None:
                torch.set_num_threads(1)
            yield
    finally:
        if torch is not None:
            torch.set_num_threads(before)


def _action_source_for(spec: BaselineSpec, pool: Sequence[Rollout]) -> BaselineSpec:
    """A spec reading env actions falls back to decoded commands when none were recorded."""
    if "action_source" not in spec.estimator_class._get_param_names():
        return spec
    missing = sum(r.actions is None for r in pool)
    if not missing:
        return spec
    warnings.warn(
        f"{spec.label}: {missing} of {len(pool)} rollouts have no recorded env actions "
        "(Rollout.actions); it reads the decoded commands instead (action_source='commands')",
        stacklevel=4,
    )
    return dataclasses.replace(spec, fixed={**(spec.fixed or {}), "action_source": "commands"})


def _fold_latency(models, steps, types) -> dict[str, dict[int, dict]]:
    """Latency pooled over the timed models: each times its own held-out cases."""
    out: dict[str, dict[int, dict]] = {}
    for mode in MODES:
        out[mode] = {}
        for k in steps:
            times: list[float] = []
            for model, cases in models:
                times += latency_samples(model, cases, k, mode=mode, ood_types=types)
            n = sum(r.T > k for _, cases in models for r in cases)
            out[mode][k] = summarise(times, mode, n_rollouts=n)
    return out
