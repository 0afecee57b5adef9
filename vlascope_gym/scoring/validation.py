"""Leave-one-task-out cross-validation with pooled held-out predictions (``CVReport``).

Per fold, a clone of the model is fitted on the other tasks' rollouts only: every
standardiser, the PCA, the three classifiers and the training-side type predictions (which
come from a further leave-one-task-out inside the training tasks). Held-out rollouts are
scored by that fold's model alone. The pooled predictions are kept per rollout, so every
metric, also at steps or progress fractions not asked for in advance, is computed from them.

Metric definitions (the paper's, with the choices it leaves open):

* OOD detection on every held-out rollout: the gate, ``d(z0) > ood_threshold`` or a type
  gate (``VLAScope(type_gates=...)``); type accuracy and
  macro-F1 on the OOD ones, independent of the gate.
* Risk at step ``k``: OOD rollouts still active (``T > k``), ``p_k >= 0.5``.
* Progress ``f``: each OOD rollout at ``floor(f (T - 1))``; a rollout for which that step is
  below ``k_min`` has no score there and is counted in ``n_unscored``.
* Ever-alarm by step ``k``: a rollout alarmed if any ``p_j >= 0.5`` for
  ``k_min <= j <= min(k, T - 1)``; recall over failures, false-alarm fraction over successes.
* Risk change: mean of ``|p_{j+1} - p_j|`` over all adjacent scored pairs of all OOD
  rollouts (pooled, in probability units).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, fields

import numpy as np
from sklearn.metrics import mean_absolute_error

from vlascope_gym.scoring import metrics
from vlascope_gym.scoring.characterizer import gate_opens
from vlascope_gym.scoring.crossfit import (
    DEFAULT_MEMORY_BUDGET,
    FoldFit,
    check_shared_params,
    cross_fit,
)
from vlascope_gym.scoring.model import VLAScope
from vlascope_gym.scoring.prepared import PreparedRollouts
from vlascope_gym.scoring.rollout import Rollout
from vlascope_gym.taxonomy import IN_DISTRIBUTION, SHIFT_TYPES

PAPER_CHECKPOINTS = (10, 30, 60, 90, 120, 160, 200, 219)
PAPER_PROGRESS = (0.25, 0.5, 0.75, 1.0)


def _json_float(x) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


@dataclass
class RolloutPrediction:
    """The pooled held-out prediction for one rollout.

    Attributes:
        risks: ``(T,)``; entry ``k - 1`` is the risk after ``k`` actions, NaN for
            ``k < k_min`` and for ``k = T`` (scored prefixes are ``k_min .. T-1``). None for
            in-distribution rollouts unless ``score_id`` was asked for.
    """

    rollout_id: str
    task_id: int
    category: str
    level: int | None
    success: bool
    T: int  # noqa: N815 - the paper's name
    ood_score: float
    gate: bool
    predicted_type: str
    type_probs: np.ndarray
    risks: np.ndarray | None

    @property
    def label(self) -> int:
        """``y = 1`` for failure."""
        return int(not self.success)

    @property
    def is_ood(self) -> bool:
        return self.category != IN_DISTRIBUTION

    def risk_at(self, step: int) -> float:
        """The risk after ``step`` actions (NaN where unscored)."""
        if self.risks is None or not 1 <= step <= self.T:
            return math.nan
        return float(self.risks[step - 1])

    def to_dict(self) -> dict:
        """Every field (the arrays JSON-ready: type probabilities by name, NaN as None)
        and the ``label``."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["type_probs"] = dict(zip(SHIFT_TYPES, map(float, self.type_probs), strict=True))
        if self.risks is not None:
            out["risks"] = [_json_float(x) for x in self.risks]
        out["label"] = self.label
        return out


@dataclass
class CVReport:
    """Pooled held-out results of :func:`cross_validate` and the metrics computed from them.

    Attributes:
        predictions: one :class:`RolloutPrediction` per rollout, in input order.
        folds: per held-out task: ``task_id``, ``n_train``, ``n_test``, ``fit_seconds``.
        models: the fitted model of each fold by held-out task (``return_models=True``).
    """

    predictions: list[RolloutPrediction]
    k_min: int
    ood_threshold: float
    checkpoints: tuple[int, ...]
    progress_fractions: tuple[float, ...]
    gated_step: int
    params: dict
    folds: list[dict]
    models: dict[int, VLAScope] | None = None
    _cache: dict = field(default_factory=dict, repr=False)

    # -- selections ---------------------------------------------------------------------

    def _ood(self) -> list[RolloutPrediction]:
        return [p for p in self.predictions if p.is_ood]

    def _check_step(self, step: int) -> int:
        if int(step) != step or step < self.k_min:
            raise ValueError(f"step must be an integer >= k_min = {self.k_min}, got {step!r}")
        return int(step)

    def _risk_report(self, preds: list[RolloutPrediction], steps: list[int]) -> dict:
        y = np.array([p.label for p in preds], dtype=np.int64)
        score = np.array([p.risk_at(k) for p, k in zip(preds, steps, strict=True)])
        return {
            "n_success": int((y == 0).sum()),
            "n_failure": int((y == 1).sum()),
            **metrics.binary_report(y, score, score >= 0.5),
        }

    # -- metrics -----------------------------------------------------------------------

    @property
    def ood(self) -> dict:
        """OOD detection (``roc_auc``, ``tpr``, ``fpr``) and type classification
        (``type_accuracy``, ``type_macro_f1``), overall and in ``per_type``."""
        if "ood" not in self._cache:
            preds = self.predictions
            y = np.array([int(p.is_ood) for p in preds])
            score = np.array([p.ood_score for p in preds])
            gate = np.array([p.gate for p in preds])
            det = metrics.binary_report(y, score, gate)
            ood = self._ood()
            types = metrics.type_report(
                [p.category for p in ood], [p.predicted_type for p in ood], SHIFT_TYPES
            )
            per_type = {}
            for t in SHIFT_TYPES:
                members = [p for p in ood if p.category == t]
                if members:
                    per_type[t] = {
                        "n": len(members),
                        "detection_tpr": float(np.mean([p.gate for p in members])),
                        **types["per_type"][t],
                    }
            self._cache["ood"] = {
                "n_id": int((y == 0).sum()),
                "n_ood": int((y == 1).sum()),
                "roc_auc": det["roc_auc"],
                "tpr": det["tpr"],
                "fpr": det["fpr"],
                "type_accuracy": types["type_accuracy"],
                "type_macro_f1": types["type_macro_f1"],
                "per_type": per_type,
            }
        return self._cache["ood"]

    def risk_at(self, step: int, *, gated: bool = False) -> dict:
        """Failure prediction after ``step`` actions on the OOD rollouts with ``T > step``.

        Returns ``step``, ``n_success``, ``n_failure``, ``roc_auc``, ``tpr``, ``fpr``,
        ``f1`` (None where undefined). ``gated=True`` keeps only gate-admitted rollouts.
        """
        step = self._check_step(step)
        preds = [p for p in self._ood() if p.T > step and (p.gate or not gated)]
        return {"step": step, **self._risk_report(preds, [step] * len(preds))}

    def progress_at(self, fraction: float) -> dict:
        """Failure prediction at ``floor(fraction * (T - 1))`` of every OOD rollout."""
        if not 0.0 < float(fraction) <= 1.0:
            raise ValueError(f"fraction must be in (0, 1], got {fraction!r}")
        steps, preds, unscored = [], [], 0
        for p in self._ood():
            k = math.floor(round(fraction * (p.T - 1), 9))
            if k < self.k_min:
                unscored += 1
                continue
            preds.append(p)
            steps.append(k)
        report = self._risk_report(preds, steps)
        return {"fraction": float(fraction), "n_unscored": unscored, **report}

    def alarms_by(self, step: int) -> dict:
        """Ever-alarm recall (failures) and false-alarm fraction (successes) by ``step``."""
        step = self._check_step(step)
        ood = self._ood()
        y = np.array([p.label for p in ood], dtype=np.int64)
        ever = np.zeros(len(ood), dtype=np.int64)
        for i, p in enumerate(ood):
            if p.risks is not None:
                window = p.risks[self.k_min - 1 : min(step, p.T - 1)]
                ever[i] = int(np.any(window >= 0.5))
        return {
            "step": step,
            "n_failure_alarmed": int(ever[y == 1].sum()),
            "n_failure": int((y == 1).sum()),
            "n_success_alarmed": int(ever[y == 0].sum()),
            "n_success": int((y == 0).sum()),
            "recall": metrics.tpr(y, ever),
            "false_alarm_fraction": metrics.fpr(y, ever),
        }

    def risk_change(self) -> float | None:
        """Mean absolute risk change between adjacent scored steps (pooled)."""
        before, after = [], []
        for p in self._ood():
            if p.risks is not None:
                r = p.risks[self.k_min - 1 : p.T - 1]
                before.append(r[:-1])
                after.append(r[1:])
        if not before or sum(len(b) for b in before) == 0:
            return None
        return float(mean_absolute_error(np.concatenate(before), np.concatenate(after)))

    def to_dict(self) -> dict:
        """Everything above at the report's checkpoints, plus the predictions; JSON-ready."""
        return {
            "k_min": self.k_min,
            "ood_threshold": self.ood_threshold,
            "params": self.params,
            "folds": self.folds,
            "ood": self.ood,
            "risk": [self.risk_at(k) for k in self.checkpoints],
            "progress": [self.progress_at(f) for f in self.progress_fractions],
            "alarms": [self.alarms_by(k) for k in self.checkpoints],
            "risk_change": self.risk_change(),
            "gated": self.risk_at(self.gated_step, gated=True),
            "predictions": [p.to_dict() for p in self.predictions],
        }


def _json_params(model: VLAScope) -> dict:
    out = {}
    for k, v in model.get_params().items():
        out[k] = list(v) if isinstance(v, tuple) else v
    return out


def _predictions(prep: PreparedRollouts, fits: list[FoldFit]) -> list[RolloutPrediction]:
    """The pooled held-out predictions, in the collection's order."""
    out: list[RolloutPrediction | None] = [None] * len(prep)
    for fit in fits:
        threshold = fit.model.ood_threshold
        type_gates = fit.model.type_gates_
        for j, i in enumerate(fit.test):
            score = float(fit.ood_scores[j])
            out[i] = RolloutPrediction(
                rollout_id=prep.ids[i],
                task_id=int(prep.tasks[i]),
                category=str(prep.categories[i]),
                level=prep.levels[i],
                success=bool(prep.success[i]),
                T=int(prep.lengths[i]),
                ood_score=score,
                gate=gate_opens(score, fit.type_probs[j], threshold, type_gates),
                predicted_type=SHIFT_TYPES[int(np.argmax(fit.type_probs[j]))],
                type_probs=fit.type_probs[j],
                risks=fit.risks[j],
            )
    return out


def _check_report_steps(k_min: int, checkpoints, progress_fractions, gated_step):
    checkpoints = tuple(int(k) for k in checkpoints)
    fractions = tuple(float(f) for f in progress_fractions)
    for k in (*checkpoints, gated_step):
        if k < k_min:
            raise ValueError(f"checkpoint steps must be >= k_min = {k_min}, got {k}")
    for f in fractions:
        if not 0.0 < f <= 1.0:
            raise ValueError(f"progress fractions must be in (0, 1], got {f}")
    return checkpoints, fractions


def cross_validate(
    rollouts: Iterable[Rollout],
    model: VLAScope | None = None,
    *,
    checkpoints: Iterable[int] = PAPER_CHECKPOINTS,
    progress_fractions: Iterable[float] = PAPER_PROGRESS,
    gated_step: int = 60,
    score_id: bool = False,
    return_models: bool = False,
    progress: bool = False,
    n_jobs: int = 1,
) -> CVReport:
    """Leave-one-task-out cross-validation of ``model`` (default: the paper's ``VLAScope()``).

    Args:
        rollouts: the collection (a Sequence is read lazily: once up front, then the
            representations once more, in as few passes as the memory budget allows).
        model: an unfitted template; each fold fits a ``clone`` of it.
        checkpoints: the steps ``to_dict`` reports (``risk_at`` accepts any step).
        progress_fractions: the progress checkpoints ``to_dict`` reports.
        gated_step: the step of the gate-admitted-only ROC-AUC.
        score_id: also compute per-step risks for in-distribution rollouts.
        return_models: keep each fold's fitted model in ``report.models``.
        progress: show progress bars over the stages.
        n_jobs: worker processes for the independent fits (see
            :mod:`vlascope_gym.scoring.crossfit`).
    """
    model = VLAScope() if model is None else model
    reports = cross_validate_variants(
        rollouts,
        {"model": model},
        checkpoints=checkpoints,
        progress_fractions=progress_fractions,
        gated_step=gated_step,
        score_id=score_id,
        return_models=return_models,
        progress=progress,
        n_jobs=n_jobs,
    )
    return reports["model"]


def prepare_variants(
    rollouts: Iterable[Rollout], variants: Mapping[str, VLAScope], *, progress: bool = False
) -> PreparedRollouts:
    """Read ``rollouts`` once for :func:`cross_validate_variants` of ``variants`` (to reuse
    the pass, e.g. for the ``z0`` of every rollout in ``.z0``)."""
    base = check_shared_params(variants)
    for template in variants.values():
        template._check_params()
    return PreparedRollouts.build(
        rollouts,
        k_min=base.k_min,
        aggregations=[m._aggregation for m in variants.values() if m._uses_representation],
        n_pca_prefixes=base.n_pca_prefixes,
        pca_in_distribution=any(m._risk_learns_in_distribution for m in variants.values()),
        progress=progress,
    )


def cross_validate_variants(
    rollouts: Iterable[Rollout] | PreparedRollouts,
    variants: Mapping[str, VLAScope],
    *,
    checkpoints: Iterable[int] = PAPER_CHECKPOINTS,
    progress_fractions: Iterable[float] = PAPER_PROGRESS,
    gated_step: int = 60,
    score_id: bool = False,
    return_models: bool = False,
    progress: bool = False,
    memory_budget: int = DEFAULT_MEMORY_BUDGET,
    n_jobs: int = 1,
    release_prepared: bool = False,
) -> dict[str, CVReport]:
    """:func:`cross_validate` of several variants of the model on the same folds.

    The variants (e.g. the paper's ablations: ``VLAScope(features=("type", "actions"))``,
    ``VLAScope(aggregation="current")``, ...) must agree on the characterizer's
    parameters (:data:`~vlascope_gym.scoring.crossfit.SHARED_PARAMS`); the work they have
    in common (reading the collection, Module 1 per fold, projecting representations) is
    done once (see :mod:`vlascope_gym.scoring.crossfit`). Each report is what
    ``cross_validate(rollouts, variant)`` returns.

    Args:
        rollouts: the collection, or the result of :func:`prepare_variants` on it.
        variants: unfitted templates by name; the result has the same keys.
        memory_budget: bytes of projected representations held at once.
        n_jobs: worker processes for the independent fits.
        release_prepared: when ``rollouts`` is prepared, free its PCA-fitting rows once
            used (it cannot serve another cross-validation then; always done when the
            rollouts are prepared here).
        Others: as for :func:`cross_validate`.
    """
    base = check_shared_params(variants)
    checkpoints, fractions = _check_report_steps(
        base.k_min, checkpoints, progress_fractions, gated_step
    )
    if isinstance(rollouts, PreparedRollouts):
        prep = rollouts
        missing = [
            name
            for name, m in variants.items()
            if m._uses_representation
            and (
                m._aggregation not in prep.subsets
                or (m._risk_learns_in_distribution and not prep.pca_in_distribution)
            )
        ]
        if prep.k_min != base.k_min or prep.n_pca_prefixes != base.n_pca_prefixes or missing:
            raise ValueError(
                "the prepared rollouts do not match these variants (k_min, n_pca_prefixes, "
                "aggregations or the in-distribution rows of risk_rollouts='all'); prepare "
                "them with prepare_variants(rollouts, variants)"
            )
    else:
        prep = prepare_variants(rollouts, variants, progress=progress)
        release_prepared = True
    fits = cross_fit(
        prep,
        variants,
        score_id=score_id,
        progress=progress,
        memory_budget=memory_budget,
        n_jobs=n_jobs,
        release_subsets=release_prepared,
    )
    reports = {}
    for name, template in variants.items():
        folds = [
            {
                "task_id": f.task,
                "n_train": f.n_train,
                "n_test": int(len(f.test)),
                "fit_seconds": round(f.seconds, 3),
            }
            for f in fits[name]
        ]
        reports[name] = CVReport(
            predictions=_predictions(prep, fits[name]),
            k_min=template.k_min,
            ood_threshold=float(template.ood_threshold),
            checkpoints=checkpoints,
            progress_fractions=fractions,
            gated_step=gated_step,
            params=_json_params(template),
            folds=folds,
            models={f.task: f.model for f in fits[name]} if return_models else None,
        )
    return reports
