"""The numbers of ``vlascope evaluate``: the paper's evaluation, computed from one store.

:func:`run_evaluation` cross-validates the method and its variants (ablations, other
aggregations) on the same leave-one-task-out folds, runs the OOD baselines it is given
(``vlascope evaluate``: the ID-only cosine 1-NN) on the same inputs, calibrates the
conformal alarm, and returns a JSON-ready ``results`` dict with the paper's seven table
groups and the data behind every plot. Everything in ``results`` is a deterministic
function of the store and the settings; timings are kept apart (``Evaluation.timing``).

Choices where the paper is silent:

* Ablations and aggregations are evaluated at step 60 (the paper's ablation step) and
  the aggregation table adds step 30. "Actions + Type" is the same model as "w/o
  cumulative representation" and is fitted once.
* The example risk curves per type are not picked by eye: for each shift type and
  outcome, the rollout with the smallest SHA-256 of its id.
* The reliability curve bins the step-60 risks of the active shifted rollouts into ten
  equal-width bins (scikit-learn's ``calibration_curve``, empty bins left out).
* The conformal alarm stored by ``vlascope train`` is calibrated on all pooled held-out
  successes; its held-out rates here come from thresholds calibrated on the other tasks
  (:func:`~vlascope_gym.scoring.conformal.cross_conformal_rates`).
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from vlascope_gym.report import beyond
from vlascope_gym.scoring.conformal import (
    alarm_scores,
    calibrate_alarm,
    cross_conformal_rates,
)
from vlascope_gym.scoring.features import ACTION_FEATURE_GROUPS
from vlascope_gym.scoring.model import VLAScope
from vlascope_gym.scoring.selection import default_grid
from vlascope_gym.scoring.validation import (
    PAPER_CHECKPOINTS,
    PAPER_PROGRESS,
    CVReport,
    cross_validate_variants,
    prepare_variants,
)
from vlascope_gym.taxonomy import CATEGORIES, SHIFT_TYPES

FORMAT = "vlascope-evaluation"
FORMAT_VERSION = 1
METHOD = "full"
ABLATION_STEP = 60
AGGREGATION_STEPS = (30, 60)
ROC_STEPS = (30, 60)


def _without(group: str) -> tuple[str, ...]:
    return tuple(g for g in ACTION_FEATURE_GROUPS if g != group)


@dataclass(frozen=True)
class Variant:
    """A model variant of the evaluation: its name, table label, group and parameters."""

    name: str
    label: str
    group: str
    params: dict = field(default_factory=dict)
    same_as: str | None = None  # reported from this variant's fit instead of its own


ABLATIONS: tuple[Variant, ...] = (
    Variant(
        "no_representation",
        "w/o Cumulative representation",
        "Failure Risk Predictor",
        {"features": ("type", "actions")},
    ),
    Variant(
        "no_actions",
        "w/o Action features",
        "Failure Risk Predictor",
        {"features": ("type", "representation")},
    ),
    Variant(METHOD, "Full model (VLA-Scope)", "Failure Risk Predictor"),
    Variant("actions_only", "Actions only", "Action/type predictor", {"features": ("actions",)}),
    Variant("type_only", "Type only", "Action/type predictor", {"features": ("type",)}),
    Variant(
        "no_translation_magnitude",
        "w/o Translation magnitude",
        "Action/type predictor",
        {"features": ("type", "actions"), "action_groups": _without("translation_magnitude")},
    ),
    Variant(
        "no_translation_change",
        "w/o Translation change",
        "Action/type predictor",
        {"features": ("type", "actions"), "action_groups": _without("translation_change")},
    ),
    Variant(
        "no_gripper",
        "w/o Gripper features",
        "Action/type predictor",
        {"features": ("type", "actions"), "action_groups": _without("gripper")},
    ),
    Variant(
        "actions_type",
        "Actions + Type",
        "Action/type predictor",
        {"features": ("type", "actions")},
        same_as="no_representation",
    ),
)
"""The paper's Table risk_ablation, in its order."""


def aggregation_variants(model: VLAScope) -> tuple[Variant, ...]:
    """The aggregation comparison: the method's cumulative mean and three alternatives."""
    return (
        Variant(
            "cumulative",
            f"Cumulative mean from step {model.k_min} (VLA-Scope)",
            "aggregation",
            same_as=METHOD,
        ),
        Variant("current", "Current step only", "aggregation", {"aggregation": "current"}),
        Variant(
            "ema",
            f"Exponential moving average (alpha = {model.ema_alpha})",
            "aggregation",
            {"aggregation": "ema"},
        ),
        Variant(
            "window",
            f"Window mean (last {model.window} steps)",
            "aggregation",
            {"aggregation": "window"},
        ),
    )


@dataclass
class Evaluation:
    """What :func:`run_evaluation` computed.

    Attributes:
        results: the JSON-ready tables and plot data (deterministic).
        method: the method's cross-validation report (its predictions feed the plots).
        reports: every fitted variant's report, by variant name.
        timing: seconds per stage (not deterministic, kept out of ``results``).
        selected: the pooled held-out report of the predictor chosen by the nested
            selection, recalibrated (None without selection).
    """

    results: dict
    method: CVReport
    reports: dict[str, CVReport]
    timing: dict
    selected: CVReport | None = None


def fitted_variants(model: VLAScope) -> dict[str, VLAScope]:
    """The distinct models to cross-validate, by variant name (the method first)."""
    base = model.get_params()
    out = {METHOD: model}
    for v in (*ABLATIONS, *aggregation_variants(model)):
        if v.same_as is None and v.name != METHOD:
            out[v.name] = VLAScope(**{**base, **v.params})
    return out


def run_evaluation(
    rollouts,
    model: VLAScope | None = None,
    *,
    alpha: float = 0.1,
    alarm_steps: tuple[int, int] | None = None,
    checkpoints: Iterable[int] = PAPER_CHECKPOINTS,
    progress_fractions: Iterable[float] = PAPER_PROGRESS,
    gated_step: int = 60,
    progress: bool = False,
    memory_budget: int | None = None,
    n_jobs: int = 1,
    ood_baselines: Mapping[str, Callable[[np.ndarray, np.ndarray, np.ndarray], dict]] | None = None,
    select: bool = True,
) -> Evaluation:
    """Cross-validate the method and its variants on ``rollouts`` and tabulate the results.

    Args:
        rollouts: the store (a lazy Sequence of rollouts, e.g. a ``RolloutDataset``).
        model: the method's template (default ``VLAScope()``); the variants change only
            its risk predictor.
        alpha, alarm_steps: the conformal alarm (``alarm_steps`` defaults to
            ``(k_min, 60)``).
        memory_budget: bytes of projected representations held at once.
        n_jobs: worker processes for the independent fits.
        ood_baselines: OOD detectors to compare, by name: ``f(z0, tasks, categories)``
            returns the detector's leave-one-task-out entry (``roc_auc``, ``n``, ...) for
            ``results["ood"][name]`` (``vlascope evaluate`` passes
            :func:`vlascope_gym.baselines.cosine_nn.cosine_nn_loto` as ``"cosine_nn"``).
        select: beyond the paper, also cross-validate the selection grid around ``model``
            (PCA sizes x type encodings, :mod:`vlascope_gym.report.beyond`), evaluate the
            nested inner leave-one-task-out selection with a cross-fitted Platt
            recalibration, early abort and calibration error (``results["beyond"]``).
    """
    model = VLAScope() if model is None else model
    alarm_steps = tuple(alarm_steps or (model.k_min, 60))
    timing: dict = {}
    start = time.perf_counter()
    variants = fitted_variants(model)
    grid, same_as = (default_grid(model) if select else {}), {}
    for name, candidate in grid.items():
        params = candidate.get_params()
        twin = next((n for n, v in variants.items() if v.get_params() == params), None)
        if twin is None:
            variants[name] = candidate
        same_as[name] = twin or name
    prep = prepare_variants(rollouts, variants, progress=progress)
    timing["read"] = time.perf_counter() - start
    kw = {} if memory_budget is None else {"memory_budget": memory_budget}
    reports = cross_validate_variants(
        prep,
        variants,
        checkpoints=checkpoints,
        progress_fractions=progress_fractions,
        gated_step=gated_step,
        progress=progress,
        n_jobs=n_jobs,
        release_prepared=True,
        **kw,
    )
    timing["cross_validation"] = time.perf_counter() - start - timing["read"]
    detectors = {}
    for name, detect in (ood_baselines or {}).items():
        t = time.perf_counter()
        detectors[name] = detect(prep.z0, prep.tasks, prep.categories)
        timing[f"{name}_baseline"] = time.perf_counter() - t
    method = reports[METHOD]
    selected = None
    if select:
        t = time.perf_counter()
        outer = {**{n: reports[same_as[n]] for n in grid}, METHOD: method}
        section, selected = beyond.beyond_section(
            rollouts,
            METHOD,
            outer,
            grid,
            alarm_steps=alarm_steps,
            n_jobs=n_jobs,
            progress=progress,
        )
        timing["nested_selection"] = time.perf_counter() - t
    results = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "settings": {
            "model": method.params,
            "checkpoints": list(method.checkpoints),
            "progress_fractions": list(method.progress_fractions),
            "gated_step": gated_step,
            "ablation_step": ABLATION_STEP,
            "alarm": {"alpha": alpha, "steps": list(alarm_steps)},
            "folds": [{k: f[k] for k in ("task_id", "n_train", "n_test")} for f in method.folds],
        },
        "ood": {**method.ood, **detectors},
        "risk": [method.risk_at(k) for k in method.checkpoints],
        "progress": [method.progress_at(f) for f in method.progress_fractions],
        "alarms": alarm_section(method, gated_step),
        "ablations": ablation_section(reports, ABLATION_STEP),
        "aggregations": aggregation_section(reports, aggregation_variants(model)),
        "failure_rates": failure_rates(method),
        "conformal": conformal_section(method, alpha, alarm_steps),
        "curves": curves(method),
        "baselines": [],
    }
    if select:
        results["beyond"] = {**section, "same_as": {n: same_as[n] for n in grid}}
    timing["total"] = time.perf_counter() - start
    timing["folds"] = {name: r.folds for name, r in reports.items()}
    return Evaluation(results, method, reports, timing, selected)


# -- sections ----------------------------------------------------------------------------


def alarm_section(report: CVReport, step: int) -> dict:
    """Ever-alarm by ``step``, the current-step decision, and the gate's effect there."""
    current = report.risk_at(step)
    gated = report.risk_at(step, gated=True)
    active = [p for p in report.predictions if p.is_ood and p.T > step]
    excluded = [p for p in active if not p.gate]
    return {
        "step": step,
        "ever": report.alarms_by(step),
        "current": {k: current[k] for k in ("tpr", "fpr", "n_success", "n_failure")},
        "all": current,
        "gated": gated,
        "excluded": {
            "n": len(excluded),
            "n_failure": sum(p.label for p in excluded),
            "n_success": sum(1 - p.label for p in excluded),
        },
    }


def _variant_row(v: Variant, report: CVReport, step: int) -> dict:
    r = report.risk_at(step)
    return {
        "name": v.name,
        "label": v.label,
        "group": v.group,
        "fitted_as": v.same_as or v.name,
        **{k: r[k] for k in ("roc_auc", "tpr", "fpr", "f1", "n_success", "n_failure")},
    }


def ablation_section(reports: dict[str, CVReport], step: int) -> list[dict]:
    return [_variant_row(v, reports[v.same_as or v.name], step) for v in ABLATIONS]


def aggregation_section(reports: dict[str, CVReport], variants: Sequence[Variant]) -> list:
    rows = []
    for v in variants:
        report = reports[v.same_as or v.name]
        row = _variant_row(v, report, ABLATION_STEP)
        row["roc_auc_by_step"] = {str(k): report.risk_at(k)["roc_auc"] for k in AGGREGATION_STEPS}
        change = report.risk_change()
        row["mean_abs_risk_change"] = change
        rows.append(row)
    return rows


def failure_rates(report: CVReport) -> dict:
    """Rollouts, failures and failure rate per category (in distribution included)."""
    out = {}
    for c in CATEGORIES:
        members = [p for p in report.predictions if p.category == c]
        if members:
            n_fail = sum(p.label for p in members)
            out[c] = {"n": len(members), "n_failure": n_fail, "failure_rate": n_fail / len(members)}
    return out


def conformal_section(report: CVReport, alpha: float, steps) -> dict:
    """The alarm ``vlascope train`` would store, and its held-out and in-sample rates."""
    first, last = steps
    held_out = cross_conformal_rates(report.predictions, alpha=alpha, steps=steps)
    try:
        alarm = calibrate_alarm(report.predictions, alpha=alpha, steps=steps)
    except ValueError as err:
        return {"threshold": None, "note": str(err), "held_out": held_out}
    scored = [p for p in report.predictions if p.risks is not None]
    fired = alarm.alarms(alarm_scores(scored, first, last))
    success = np.array([p.success for p in scored], dtype=bool)
    return {
        "alpha": alarm.alpha,
        "steps": list(alarm.steps),
        "threshold": alarm.threshold_,
        "n": alarm.n_,
        "in_sample": {
            "false_alarm_rate": float(fired[success].mean()) if success.any() else None,
            "recall": float(fired[~success].mean()) if (~success).any() else None,
            "n_success_alarmed": int(fired[success].sum()),
            "n_success": int(success.sum()),
            "n_failure_alarmed": int(fired[~success].sum()),
            "n_failure": int((~success).sum()),
        },
        "held_out": held_out,
    }


def _hash(rollout_id: str) -> str:
    return hashlib.sha256(rollout_id.encode()).hexdigest()


def curves(report: CVReport) -> dict:
    """The data behind the plots that is not a table already."""
    ood = [p for p in report.predictions if p.is_ood]
    last = max((p.T - 1 for p in ood), default=report.k_min)
    by_step = [report.risk_at(k) for k in range(report.k_min, last + 1)]
    examples = []
    for t in SHIFT_TYPES:
        for success in (True, False):
            members = [p for p in ood if p.category == t and p.success == success]
            members = [p for p in members if p.T > report.k_min]
            if members:
                p = min(members, key=lambda p: _hash(p.rollout_id))
                examples.append(
                    {
                        "category": t,
                        "success": success,
                        "rollout_id": p.rollout_id,
                        "task_id": p.task_id,
                        "T": p.T,
                        "risks": [None if not np.isfinite(x) else float(x) for x in p.risks],
                    }
                )
    return {
        "roc_auc_by_step": {
            "steps": [r["step"] for r in by_step],
            "roc_auc": [r["roc_auc"] for r in by_step],
            "n_success": [r["n_success"] for r in by_step],
            "n_failure": [r["n_failure"] for r in by_step],
        },
        "examples": examples,
        "reliability": beyond.reliability_curve(report, ABLATION_STEP),
    }


# -- baselines (extension point) ---------------------------------------------------------


def add_baselines(results: dict, baselines: Iterable) -> None:
    """Add failure-risk baselines to ``results`` (a table and lines in ROC-AUC vs step).

    Each baseline needs ``name``, ``label`` and ``roc_auc_at(step) -> {"mean", "std",
    ...}`` (a :class:`vlascope_gym.baselines.protocol.BaselineResult` has them); its
    optional ``latency`` (``{mode: {step: {"median_ms": ...}}}``) fills the latency
    columns. The steps are the ones the method's curve has.
    """
    steps = results["curves"]["roc_auc_by_step"]["steps"]
    for b in baselines:
        at = {k: b.roc_auc_at(k) for k in sorted({*steps, *ROC_STEPS})}
        latency = getattr(b, "latency", None) or {}
        stream = latency.get("stream", {})
        results["baselines"].append(
            {
                "name": b.name,
                "label": b.label,
                "roc_auc": {str(k): at[k]["mean"] for k in ROC_STEPS},
                "roc_auc_std": {str(k): at[k].get("std") for k in ROC_STEPS},
                "latency_ms": {str(k): (stream.get(k) or {}).get("median_ms") for k in ROC_STEPS},
                "curve": [at[k]["mean"] for k in steps],
            }
        )
