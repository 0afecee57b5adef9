"""Reproduce the paper's evaluation on a rollout store: tables (Markdown, JSON) and plots.

Cross-validates VLA-Scope leave-one-task-out on DATA, retrains its ablations and other
representation aggregations on the same folds, runs the ID-only cosine 1-NN OOD
baseline, calibrates the conformal alarm, and writes into REPORT:

  report.md         the seven table groups in the paper's form, with the figures linked
  report.json       the same numbers (and the data behind every plot)
  predictions.json  every rollout's pooled held-out outputs (OOD score, type, risks)
  timing.json       seconds per stage (the only file that differs between reruns)
  *.png             ROC curves at steps 30 and 60, ROC-AUC against step, per-type
                    failure rates, example risk curves per type, step-60 reliability

With ``--baselines actprobe,safe-mlp,safe-lstm`` (or ``all``) it also retrains the
baselines on the same folds and adds the paper's Table risk_baselines (ROC-AUC at steps 30
and 60, mean ± std over seeds, and streaming latency, which differs between reruns) and a
line per baseline in the ROC-AUC plot.

Beyond the paper (unless ``--no-selection``): the selection grid (PCA sizes x the one-hot or
probability type input) on the same folds, the predictor chosen by a nested inner
leave-one-task-out with a cross-fitted Platt recalibration, its early abort at conformal
alpha 0.05 / 0.1 / 0.2 and its calibration error, paired bootstrap intervals, and
``report.json["headline"]`` (``--id-fpr`` adds the in-distribution false-positive rate
that ``benchmarks/id_false_positives.py --json`` measured on fresh seeds).

Example:
    vlascope evaluate rollouts/ --out report/
    vlascope evaluate rollouts/ --out report/ --baselines all --baseline-epochs 50
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from vlascope_gym.commands import baseline_options, fitting


def add_arguments(parser: argparse.ArgumentParser) -> None:
    fitting.add_arguments(parser, "report directory to write", "REPORT")
    parser.add_argument(
        "--memory-budget-mb",
        type=int,
        default=768,
        help="MiB of projected representations held at once (default 768); lower it to "
        "trade memory for more passes over the store",
    )
    parser.add_argument(
        "--header",
        type=Path,
        default=None,
        metavar="FILE",
        help="Markdown to put at the top of report.md (e.g. how the data was collected)",
    )
    parser.add_argument(
        "--no-selection",
        action="store_true",
        help="skip the selection grid and the nested selection (the paper's tables only)",
    )
    parser.add_argument(
        "--id-fpr",
        type=Path,
        default=None,
        metavar="FILE",
        help="JSON written by benchmarks/id_false_positives.py --json: its 'fpr' becomes "
        "the headline's id_fpr_fresh_seeds",
    )
    baseline_options.add_arguments(parser)


def read_id_fpr(path: Path | None) -> float | None:
    """The ``fpr`` of a ``benchmarks/id_false_positives.py --json`` file, checked."""
    from vlascope_gym.commands.store_checks import InputError

    if path is None:
        return None
    try:
        value = json.loads(path.read_text()).get("fpr")
    except (OSError, UnicodeDecodeError, ValueError, AttributeError) as err:
        raise InputError(f"--id-fpr {path}: not a readable JSON object ({err})") from None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value <= 1:
        raise InputError(f"--id-fpr {path}: 'fpr' must be a rate in [0, 1], got {value!r}")
    return float(value)


def holds_report(path: Path) -> bool:
    """Whether directory ``path`` holds a report of this command (to be replaced)."""
    return (path / "report.json").is_file() or (path / "report.md").is_file()


def write_report(out: Path, ev, header: str = "") -> None:
    """Write the report files of an :class:`~vlascope_gym.report.evaluation.Evaluation`.

    The folder is written as a whole (:func:`vlascope_gym.atomic.replace_directory`):
    it is the old report or the new one at every instant, never a mix.
    """
    from vlascope_gym import atomic
    from vlascope_gym.report import plots, tables

    write_text = atomic.atomic_write_text

    def write(tmp: Path) -> None:
        figures = plots.write_figures(ev.results, ev.method.predictions, ev.method.k_min, tmp)
        write_text(tmp / "report.json", tables.to_json(ev.results))
        write_text(tmp / "report.md", tables.to_markdown(ev.results, figures, header))
        predictions = [p.to_dict() for p in ev.method.predictions]
        write_text(tmp / "predictions.json", json.dumps(predictions, allow_nan=False) + "\n")
        write_text(tmp / "timing.json", json.dumps(ev.timing, indent=1) + "\n")

    # The old report's own files (the four above and the figures its report.md links)
    # go; anything else in the folder (a header.md, notes) is kept.
    fixed = {"report.json", "report.md", "predictions.json", "timing.json"}
    try:
        old_md = (out / "report.md").read_text()
    except (OSError, UnicodeDecodeError):
        old_md = ""

    def keep(p: Path) -> bool:
        return p.name not in fixed and f"]({p.name})" not in old_md

    atomic.replace_directory(out, write, is_ours=holds_report, what="report", keep=keep)


def run(args: argparse.Namespace) -> int:
    from vlascope_gym.atomic import check_target
    from vlascope_gym.baselines import harness
    from vlascope_gym.baselines.cosine_nn import cosine_nn_loto
    from vlascope_gym.commands.store_checks import InputError
    from vlascope_gym.report import beyond, evaluation, tables

    try:
        s = fitting.setup("evaluate", args)
        if args.memory_budget_mb < 1:
            raise InputError(f"--memory-budget-mb must be >= 1, got {args.memory_budget_mb}")
        header = args.header.read_text() if args.header is not None else ""
        baselines = baseline_options.check_arguments(args)
        id_fpr = read_id_fpr(args.id_fpr)
        check_target(args.out, holds_report, "report")  # before hours of work, not after
    except (InputError, ValueError, OSError) as err:
        return fitting.fail("evaluate", str(err))

    def work(ds):
        ev = evaluation.run_evaluation(
            ds,
            s.model,
            alpha=s.alpha,
            alarm_steps=s.alarm_steps,
            progress=True,
            memory_budget=args.memory_budget_mb << 20,
            n_jobs=args.jobs,
            ood_baselines={"cosine_nn": cosine_nn_loto},
            select=not args.no_selection,
        )
        done = ()
        if baselines is not None:
            report = harness.run(ds, baselines, ev.results, ev.timing, method_template=s.model)
            done = tuple(report.results.values())
            evaluation.add_baselines(ev.results, done)
        ev.results["data"] = {"n_rollouts": len(ds)}
        agent = ds.manifest.agent.get("name") or "unknown"
        head, intervals = beyond.headline(ev, done, agent=agent, id_fpr_fresh_seeds=id_fpr)
        ev.results["headline"] = head
        ev.results.setdefault("beyond", {})["intervals"] = intervals
        return ev

    try:
        ev = fitting.fit_on_store(s, work)
    except (InputError, ValueError) as err:
        return s.fail(str(err))
    ds = s.dataset
    ev.results["data"] = {
        "path": str(args.data),
        "n_rollouts": len(ds),
        "tasks": sorted(set(ds.task_ids.tolist())),
        "skipped": [str(x) for x in s.skipped],
    }
    try:
        write_report(args.out, ev, header)
    except OSError as err:  # a full disk: the old report folder, if any, is intact
        return s.fail(f"could not write the report to {args.out}: {err}")

    r = ev.results
    risk = {x["step"]: x for x in r["risk"]}
    print(
        f"OOD ROC-AUC {tables.auc(r['ood']['roc_auc'])}, type accuracy "
        f"{tables.pct(r['ood']['type_accuracy'])} %, risk ROC-AUC @30 "
        f"{tables.auc(risk.get(30, {}).get('roc_auc'))}, @60 "
        f"{tables.auc(risk.get(60, {}).get('roc_auc'))}; conformal alarm held-out "
        f"false-alarm rate {tables.pct(r['conformal']['held_out']['false_alarm_rate'])} %"
    )
    print(f"wrote {args.out / 'report.md'} ({ev.timing['total']:.0f} s)")
    return 0
