"""Fit VLA-Scope on every task of a rollout store and export the ONNX bundle.

Fits the OOD characterizer and the failure-risk predictor on all rollouts of DATA, and
a split-conformal alarm threshold on held-out predictions: a leave-one-task-out
cross-validation scores every successful shifted rollout with a model that never saw its
task, and the threshold is the ceil((n+1)(1-alpha))/n quantile of their running-maximum
risk over the alarm's step range, so that at most a fraction alpha of successful
rollouts ever raise an alarm there. The bundle's manifest stores it under "alarm"
(read by RiskMonitorWrapper(alarm="conformal")).

Beyond the paper: ``--select`` cross-validates the selection grid (the PCA size, half and
a quarter of it, each with the one-hot or the probability type input;
:func:`vlascope_gym.scoring.selection.default_grid`) on the same folds and fits the
candidate with the best mean held-out risk ROC-AUC at steps 10, 30 and 60;
``--recalibrate`` fits a Platt map on the chosen model's held-out risks and folds it into
the risk classifier (the alarm is calibrated on the recalibrated risks). The manifest
records both under ``metadata``.

Example:
    vlascope train rollouts/ --out models/ --alpha 0.1 --alarm-steps 10 60
    vlascope train rollouts/ --out models/ --select --recalibrate
"""

from __future__ import annotations

import argparse
import dataclasses

from vlascope_gym.commands import fitting

_STAGES = ("cross-validating for the alarm", "fitting on every task", "exporting the bundle")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    fitting.add_arguments(parser, "bundle directory to write", "MODELS")
    parser.add_argument(
        "--select",
        action="store_true",
        help="choose the risk predictor's PCA size and type input by leave-one-task-out "
        "(best mean held-out ROC-AUC at steps 10, 30, 60) instead of taking the given ones",
    )
    parser.add_argument(
        "--recalibrate",
        action="store_true",
        help="fold a Platt recalibration fitted on the held-out risks into the bundle",
    )


def _percent(a: int, b: int) -> str:
    return f"{100 * a / b:.1f} % ({a}/{b})" if b else "undefined (0 rollouts)"


def _fmt(x) -> str:
    return "undefined" if x is None else f"{x:.4f}"


def _trained_agent(store_agent: dict) -> dict | None:
    """The bundle's ``agent`` record: the store's agent without its policy seed (which
    changes no embedding); None for a store whose agent entry names no agent."""
    if not isinstance(store_agent, dict) or not isinstance(store_agent.get("name"), str):
        return None
    return {k: v for k, v in store_agent.items() if k in ("name", "version", "config")}


def run(args: argparse.Namespace) -> int:
    from tqdm.auto import tqdm

    from vlascope_gym import scoring
    from vlascope_gym.atomic import check_target
    from vlascope_gym.commands.store_checks import InputError
    from vlascope_gym.scoring.conformal import calibrate_alarm, cross_conformal_rates
    from vlascope_gym.scoring.export import holds_bundle
    from vlascope_gym.scoring.recalibration import (
        fit_platt,
        fold_into,
        recalibrate_prediction,
    )
    from vlascope_gym.scoring.selection import SELECTION_STEPS, default_grid, rank_reports
    from vlascope_gym.scoring.validation import cross_validate_variants

    try:
        s = fitting.setup("train", args)
        # Refused now, not after the fit: --out must be new, empty or a bundle.
        check_target(args.out, holds_bundle, "bundle")
    except (InputError, ValueError) as err:
        return fitting.fail("train", str(err))
    model = s.model

    def work(ds):
        stages = tqdm(_STAGES, desc="train", unit="stage")
        stages.set_postfix_str(_STAGES[0])
        chosen, selection = model, None
        if args.select:
            grid = default_grid(model)
            reports = cross_validate_variants(
                ds, grid, checkpoints=SELECTION_STEPS, progress=True, n_jobs=args.jobs
            )
            selection = rank_reports(reports, SELECTION_STEPS)
            chosen, cv = grid[selection.best], reports[selection.best]
        else:
            cv = scoring.cross_validate(ds, model, progress=True, n_jobs=args.jobs)
        stages.update()
        stages.set_postfix_str(_STAGES[1])
        fitted = scoring.VLAScope(**{**chosen.get_params(), "verbose": True}).fit(ds)
        stages.update()
        return cv, fitted, stages, selection

    try:
        cv, fitted, stages, selection = fitting.fit_on_store(s, work)
    except (InputError, ValueError) as err:
        return s.fail(str(err))
    metadata = {"data": str(args.data), "n_rollouts": len(s.dataset)}
    if selection is not None:
        metadata["selection"] = selection.to_dict()
        print(
            f"selected {selection.best} (mean held-out ROC-AUC "
            f"{selection.scores[selection.best]:.4f} at steps {list(SELECTION_STEPS)})"
        )
    if args.recalibrate:
        try:
            platt = fit_platt(cv.predictions, fitted.k_min, last_step=s.alarm_steps[1])
        except ValueError as err:
            stages.close()
            return s.fail(f"--recalibrate: {err}")
        fold_into(fitted, platt)
        calibrated = [recalibrate_prediction(p, platt) for p in cv.predictions]
        cv = dataclasses.replace(cv, predictions=calibrated, _cache={})
        metadata["recalibration"] = fitted.recalibration_

    try:
        alarm = calibrate_alarm(cv.predictions, alpha=s.alpha, steps=s.alarm_steps)
    except ValueError as err:
        alarm = None
        s.warn(f"no conformal alarm in the bundle: {err}")
    rates = cross_conformal_rates(cv.predictions, alpha=s.alpha, steps=s.alarm_steps)

    stages.set_postfix_str(_STAGES[2])
    try:
        path = fitted.export(
            args.out,
            metadata=metadata,
            alarm=alarm and alarm.to_manifest(),
            agent=_trained_agent(s.dataset.manifest.agent),
        )
    except (OSError, ValueError) as err:  # a full disk: the old bundle, if any, is intact
        stages.close()
        return s.fail(f"could not write the bundle to {args.out}: {err}")
    stages.update()
    stages.close()

    t = fitted.training_summary_
    shifted = f"{t['n_ood']} shifted ({t['ood_success']} successes, {t['ood_failure']} failures)"
    if fitted.risk_rollouts == "all":
        shifted = f"{t['risk_rollouts_used']} rollouts, in-distribution included; {shifted}"
    print(
        f"fitted on {t['n_rollouts']} rollouts of tasks {t['tasks']}; risk predictor on "
        f"{shifted}, {t['risk_prefixes']} prefixes"
    )
    ood, r30, r60 = cv.ood, cv.risk_at(30), cv.risk_at(60)
    print(
        "held-out (leave-one-task-out): OOD ROC-AUC "
        f"{_fmt(ood['roc_auc'])}, type accuracy {_fmt(ood['type_accuracy'])}, "
        f"risk ROC-AUC @30 {_fmt(r30['roc_auc'])}, @60 {_fmt(r60['roc_auc'])}"
    )
    first, last = s.alarm_steps
    if alarm is not None:
        print(
            f"conformal alarm: threshold {alarm.threshold_:.4f} (alpha {s.alpha}, n = "
            f"{alarm.n_} successful held-out rollouts, steps {first}-{last})"
        )
    print(
        "  on held-out tasks (threshold from the other tasks): false-alarm rate "
        f"{_percent(rates['n_success_alarmed'], rates['n_success'])}, recall "
        f"{_percent(rates['n_failure_alarmed'], rates['n_failure'])}"
    )
    for item in rates["skipped"]:
        s.warn(f"conformal check skipped task {item['task_id']}: {item['reason']}")
    print(f"wrote {path}")
    return 0
