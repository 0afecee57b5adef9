"""The report's sections beyond the paper: the predictor chosen by an inner leave-one-task-out,
paired bootstrap intervals, early abort with the conformal alarm, calibration error, and the
``headline`` object others compare against.

Everything here reads pooled held-out predictions (:class:`~vlascope_gym.scoring.CVReport`)
that :func:`~vlascope_gym.report.evaluation.run_evaluation` computed; the only fits are the
inner cross-validations of :func:`~vlascope_gym.scoring.selection.nested_selection`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import numpy as np

from vlascope_gym.scoring.conformal import ConformalThreshold, alarm_scores
from vlascope_gym.scoring.metrics import (
    paired_bootstrap_auc,
    paired_bootstrap_difference,
    roc_auc,
)
from vlascope_gym.scoring.recalibration import fit_platt, recalibrate_prediction
from vlascope_gym.scoring.selection import SELECTION_STEPS, held_out_auc, nested_selection
from vlascope_gym.scoring.validation import CVReport

HEADLINE_STEPS: tuple[int, ...] = (10, 30, 60)
ABORT_ALPHAS: tuple[float, ...] = (0.05, 0.1, 0.2)
RELIABILITY_STEP = 60
N_BOOT = 2000


def _active(report: CVReport, step: int):
    return [p for p in report.predictions if p.is_ood and p.T > step]


def risk_scores(report: CVReport, step: int) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Labels, risks and rollout ids at ``step`` of the shifted rollouts active there."""
    active = _active(report, step)
    y = np.array([p.label for p in active], dtype=np.int64)
    s = np.array([p.risk_at(step) for p in active])
    return y, s, [p.rollout_id for p in active]


def interval_table(
    reports: Mapping[str, CVReport],
    extra: Mapping[str, Mapping[str, np.ndarray]] | None = None,
    *,
    steps: Sequence[int] = HEADLINE_STEPS,
    reference: str | None = None,
    seed: int = 0,
) -> dict:
    """ROC-AUC with paired 95 % bootstrap intervals at ``steps`` for every scorer.

    ``reports`` are cross-validation reports by name; ``extra`` are other scorers' risks by
    name and rollout id (a baseline's ``predictions[seed]``). At each step the rollouts are
    those active in the first report, resampled identically for every scorer. With
    ``reference``, each other scorer also gets the interval of its AUC minus the
    reference's (above zero: better on these rollouts beyond resampling noise).
    """
    extra = extra or {}
    first = next(iter(reports.values()))
    out: dict = {"steps": list(steps), "n_boot": N_BOOT, "seed": seed, "scorers": {}}
    for k in steps:
        y, _, ids = risk_scores(first, k)
        scores = {}
        for name, rep in reports.items():
            by_id = {p.rollout_id: p.risk_at(k) for p in _active(rep, k)}
            scores[name] = np.array([by_id[i] for i in ids])
        for name, preds in extra.items():
            scores[name] = np.array([preds[i][k - 1] for i in ids], dtype=np.float64)
        cis = paired_bootstrap_auc(y, scores, n_boot=N_BOOT, seed=seed)
        for name, s in scores.items():
            row = out["scorers"].setdefault(name, {})
            auc = _auc(y, s)
            entry = {"roc_auc": auc, "ci95": None if cis[name] is None else list(cis[name])}
            if reference is not None and name != reference:
                diff = paired_bootstrap_difference(
                    y, s, scores[reference], n_boot=N_BOOT, seed=seed
                )
                entry["minus_reference_ci95"] = None if diff is None else list(diff)
            row[str(k)] = entry
    if reference is not None:
        out["reference"] = reference
    return out


def _auc(y, s) -> float | None:
    return roc_auc(y, s) if np.isfinite(s).all() else None


def early_abort(
    report: CVReport, *, alphas: Sequence[float] = ABORT_ALPHAS, steps: tuple[int, int]
) -> dict:
    """What ``on_alarm="truncate"`` saves on held-out tasks, per conformal ``alpha``.

    For each task the threshold is calibrated on the other tasks' successful shifted
    rollouts (as :func:`~vlascope_gym.scoring.conformal.cross_conformal_rates`); a
    rollout of that task is truncated at the first step in ``steps`` whose risk exceeds
    it. ``failed_steps_saved`` is the share of the failed rollouts' steps not simulated;
    ``all_steps_saved`` the share of every shifted rollout's steps (what the wall-clock
    time of the evaluation's shifted rollouts shrinks by, at a constant cost per step);
    ``false_alarm_rate`` the successes truncated; ``recall`` the failures caught.
    """
    first, last = steps
    preds = [p for p in report.predictions if p.is_ood and p.risks is not None]
    scores = alarm_scores(preds, first, last)
    success = np.array([p.success for p in preds], dtype=bool)
    tasks = np.array([p.task_id for p in preds])
    T = np.array([p.T for p in preds], dtype=np.int64)
    out = {}
    for alpha in alphas:
        stop = T.copy()  # the step each rollout ends at under truncation
        fired = np.zeros(len(preds), dtype=bool)
        skipped = []
        for task in np.unique(tasks):
            held = np.flatnonzero(tasks == task)
            try:
                alarm = ConformalThreshold(alpha, (first, last)).fit(
                    scores[(tasks != task) & success]
                )
            except ValueError as err:  # too few successes elsewhere for this alpha
                skipped.append({"task_id": int(task), "reason": str(err)})
                continue
            for i in held:
                window = np.asarray(preds[i].risks[first - 1 : min(last, T[i] - 1)])
                over = np.flatnonzero(np.isfinite(window) & (window > alarm.threshold_))
                if len(over):
                    fired[i], stop[i] = True, first + int(over[0])
        saved = T - stop
        fail = ~success
        out[str(alpha)] = {
            "failed_steps_saved": float(saved[fail].sum() / T[fail].sum()) if fail.any() else None,
            "all_steps_saved": float(saved.sum() / T.sum()),
            "false_alarm_rate": float(fired[success].mean()) if success.any() else None,
            "recall": float(fired[fail].mean()) if fail.any() else None,
            "n_failure": int(fail.sum()),
            "n_success": int(success.sum()),
            "skipped": skipped,
        }
        if skipped:  # rates over the tasks that had a threshold only
            kept = ~np.isin(tasks, [x["task_id"] for x in skipped])
            if not kept.any():
                out[str(alpha)].update(
                    failed_steps_saved=None,
                    all_steps_saved=None,
                    false_alarm_rate=None,
                    recall=None,
                )
                continue
            f, sk = fail & kept, success & kept
            out[str(alpha)].update(
                failed_steps_saved=float(saved[f].sum() / T[f].sum()) if f.any() else None,
                all_steps_saved=float(saved[kept].sum() / T[kept].sum()),
                false_alarm_rate=float(fired[sk].mean()) if sk.any() else None,
                recall=float(fired[f].mean()) if f.any() else None,
                n_failure=int(f.sum()),
                n_success=int(sk.sum()),
            )
    return {"steps": [first, last], "by_alpha": out}


def expected_calibration_error(y: np.ndarray, s: np.ndarray, n_bins: int = 10) -> float:
    """ECE over ``n_bins`` equal-width bins: the bins' |mean risk - failure rate| weighted
    by their share of the rollouts."""
    y, s = np.asarray(y, dtype=np.float64), np.asarray(s, dtype=np.float64)
    edges = np.linspace(0.0, 1.0, n_bins + 1)
    which = np.clip(np.digitize(s, edges[1:-1]), 0, n_bins - 1)
    ece = 0.0
    for b in range(n_bins):
        m = which == b
        if m.any():
            ece += m.mean() * abs(s[m].mean() - y[m].mean())
    return float(ece)


def reliability_curve(report: CVReport, step: int) -> dict | None:
    """The reliability curve of the held-out risks at ``step`` (shifted rollouts active
    there, ten equal-width bins, empty ones left out); None with a single outcome."""
    from sklearn.calibration import calibration_curve

    active = [p for p in report.predictions if p.is_ood and p.T > step]
    if len({p.label for p in active}) != 2:
        return None
    y = np.array([p.label for p in active])
    s = np.array([p.risk_at(step) for p in active])
    edges = np.linspace(0.0, 1.0, 11)
    frac_pos, mean_pred = calibration_curve(y, s, n_bins=10, strategy="uniform")
    counts = np.histogram(s, bins=edges)[0]
    return {
        "step": step,
        "mean_predicted": mean_pred.tolist(),
        "fraction_failed": frac_pos.tolist(),
        "bin_counts": counts.tolist(),
        "bin_edges": edges.tolist(),
        "brier": float(np.mean((s - y) ** 2)),
    }


def calibration(report: CVReport, steps: Sequence[int] = (30, 60)) -> dict:
    """ECE at ``steps`` of the held-out risks (shifted rollouts active there)."""
    out = {}
    for k in steps:
        y, s, _ = risk_scores(report, k)
        out[str(k)] = {"ece": expected_calibration_error(y, s), "n": int(len(y))}
    return out


def recalibrated(report: CVReport, last_step: int | None = None) -> tuple[CVReport, dict]:
    """Cross-fitted Platt recalibration of held-out risks: each task's risks go through the
    :class:`~vlascope_gym.scoring.recalibration.PlattScaling` fitted on the other tasks'
    held-out predictions up to ``last_step`` (what a bundle recalibrated on its training
    store's leave-one-task-out predictions would do on a new task). Returns the new report
    and each task's ``(a, b)``."""
    tasks = sorted({p.task_id for p in report.predictions})
    params, out = {}, list(report.predictions)
    others = [[p for p in report.predictions if p.task_id != t] for t in tasks]
    for task, rest in zip(tasks, others, strict=True):
        platt = fit_platt(rest, report.k_min, last_step)
        params[str(task)] = [platt.a_, platt.b_]
        for i, p in enumerate(report.predictions):
            if p.task_id == task:
                out[i] = recalibrate_prediction(p, platt)
    return dataclasses.replace(report, predictions=out, _cache={}), params


SELECTED = "selected"
"""The report's name for the predictor chosen by the nested inner leave-one-task-out."""


def beyond_section(
    rollouts,
    method_name: str,
    reports: Mapping[str, CVReport],
    grid: Mapping,
    *,
    alarm_steps: tuple[int, int],
    n_jobs: int = 1,
    progress: bool = False,
) -> tuple[dict, CVReport | None]:
    """The selected predictor's held-out results beside the method and every candidate.

    ``reports`` holds the outer cross-validation of the method (``method_name``) and of
    every candidate of ``grid``. Returns the section and the selected predictor's pooled
    report (recalibrated, cross-fitted, if that lowers no step's ROC-AUC), or None where
    the store has fewer than four tasks (an inner leave-one-task-out needs three).
    """
    first = reports[method_name]
    tasks = sorted({p.task_id for p in first.predictions})
    section: dict = {
        "candidates": {
            n: {str(k): held_out_auc(reports[n], k) for k in SELECTION_STEPS} for n in grid
        },
        "selection_steps": list(SELECTION_STEPS),
    }
    if len(tasks) < 4:
        section["note"] = (
            f"nested selection needs at least four tasks (an inner leave-one-task-out over "
            f"three); the store has {len(tasks)}"
        )
        return section, None
    selected, choices = nested_selection(
        rollouts, grid, reports, steps=SELECTION_STEPS, n_jobs=n_jobs, progress=progress
    )
    calibrated, platt = recalibrated(selected, last_step=alarm_steps[1])
    raw_auc = {str(k): held_out_auc(selected, k) for k in SELECTION_STEPS}
    auc_after = {str(k): held_out_auc(calibrated, k) for k in SELECTION_STEPS}
    # Adopted only if no step's AUC drops: one Platt map per task is monotone within the
    # task, but pooling tasks recalibrated differently can reorder rollouts across them.
    adopted = all(
        b is not None and a is not None and a >= b - 1e-12
        for a, b in ((auc_after[k], raw_auc[k]) for k in raw_auc)
    )
    chosen = calibrated if adopted else selected
    section.update(
        {
            "choices": {str(t): c.best for t, c in choices.items()},
            "inner_scores": {str(t): c.scores for t, c in choices.items()},
            "selected": raw_auc,
            "recalibration": {"method": "platt", "by_task": platt, "adopted": adopted},
            "calibration": {
                "before": calibration(selected),
                "after": calibration(calibrated),
                "auc_after": auc_after,
                "reliability": {
                    "selected": reliability_curve(selected, RELIABILITY_STEP),
                    "recalibrated": reliability_curve(calibrated, RELIABILITY_STEP),
                },
            },
            "early_abort": {
                method_name: early_abort(first, steps=alarm_steps),
                SELECTED: early_abort(chosen, steps=alarm_steps),
            },
        }
    )
    return section, chosen


METHOD_HEADLINE = "vla-scope"


def best_scorer(risk_auc: Mapping[str, Mapping[str, float | None]], eligible) -> str:
    """The eligible scorer with the highest mean ROC-AUC over :data:`HEADLINE_STEPS` (one
    with an undefined step ranks last). The grid's fixed candidates are not eligible: each
    is an honest evaluation of its own configuration, but naming the best of them after
    seeing the held-out tasks would select on the test set, which the nested selection
    (``"selected"``) avoids."""

    def mean_auc(name):
        v = [risk_auc[name].get(str(k)) for k in HEADLINE_STEPS]
        return float(np.mean(v)) if all(x is not None for x in v) else -1.0

    names = [n for n in eligible if n in risk_auc]
    if not names:
        raise ValueError(f"no eligible scorer among {list(eligible)} has ROC-AUCs")
    return max(names, key=mean_auc)


def headline(
    ev, baselines: Sequence = (), *, agent: str, id_fpr_fresh_seeds: float | None = None
) -> tuple[dict, dict]:
    """The report's ``headline`` object (fixed keys, so that others can compare), and the
    interval table behind it (:func:`interval_table`, with the differences to the method).

    ``risk_auc`` holds the method (``"vla-scope"``), every selection candidate, the
    selected predictor and each baseline (mean over its seeds, as its table row);
    ``risk_auc_ci95`` paired bootstrap intervals over the same resampled rollouts (a
    baseline's from its first seed). ``best`` is :func:`best_scorer` among the method,
    the selected predictor and the baselines. ``early_abort`` and ``ece`` are the selected
    predictor's (recalibrated if adopted; the method's when there is no selection).
    """
    results = ev.results
    reports = {METHOD_HEADLINE: ev.method}
    beyond = results.get("beyond") or {}
    for name, twin in beyond.get("same_as", {}).items():
        reports[name] = ev.reports[twin]
    if ev.selected is not None:
        reports[SELECTED] = ev.selected
    extra = {b.name: b.predictions[b.seeds[0]] for b in baselines}
    table = interval_table(reports, extra, reference=METHOD_HEADLINE)
    risk_auc = {n: {k: e["roc_auc"] for k, e in d.items()} for n, d in table["scorers"].items()}
    for b in baselines:  # the table's number for a baseline is its mean over seeds
        risk_auc[b.name] = {str(k): b.roc_auc_at(k)["mean"] for k in HEADLINE_STEPS}
    ci = {n: {k: e["ci95"] for k, e in d.items()} for n, d in table["scorers"].items()}

    eligible = [METHOD_HEADLINE, *([SELECTED] if ev.selected is not None else [])]
    best = best_scorer(risk_auc, eligible + [b.name for b in baselines])
    chosen = SELECTED if ev.selected is not None else METHOD_HEADLINE
    abort = beyond.get("early_abort", {}).get(SELECTED)
    if abort is None:
        steps = results["settings"]["alarm"]["steps"]
        abort = early_abort(ev.method, steps=tuple(steps))
    cal = beyond.get("calibration")
    if cal is None:
        calib = calibration(ev.method)
    else:
        calib = cal["after"] if beyond["recalibration"]["adopted"] else cal["before"]
    ood = results["ood"]
    return {
        "rollouts": int(results["data"]["n_rollouts"])
        if "data" in results
        else len(ev.method.predictions),
        "agent": agent,
        "risk_auc": risk_auc,
        "risk_auc_ci95": ci,
        "best": best,
        "early_abort": {
            a: {k: v[k] for k in ("failed_steps_saved", "false_alarm_rate", "recall")}
            for a, v in abort["by_alpha"].items()
        },
        "ece": {k: v["ece"] for k, v in calib.items()},
        "ood_auc": ood["roc_auc"],
        "type_accuracy": ood["type_accuracy"],
        "ood_tpr_by_type": {t: ood["per_type"][t]["detection_tpr"] for t in ood["per_type"]},
        "id_fpr_fresh_seeds": id_fpr_fresh_seeds,
    }, {**table, "early_abort_scorer": chosen}
