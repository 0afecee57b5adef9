"""``vlascope evaluate --baselines ...``: the baselines' options and their run on a store.

:func:`add_arguments` adds the options, :func:`check_arguments` validates them before any
work starts (a bad name or a missing torch fails at once, with a clear message), and
:func:`run` retrains the chosen baselines on the store's OOD rollouts with the paper's
protocol (:func:`~vlascope_gym.baselines.protocol.evaluate_baselines`), adds them to the
evaluation's results through its extension point
(:func:`vlascope_gym.report.evaluation.add_baselines`: the baseline table and a line each
in the ROC-AUC-against-step plot) and times the method's own streaming session on the
same cases, so the table compares like with like.

The (baseline, seed, fold) fits run in ``--jobs`` forked workers, one thread each. Cost on
one core (2 GHz Xeon, 140 OOD rollouts of up to 220 steps, d_h = 256), per seed over ten
folds: ActProbe at most 3.2 s x epochs (early stopping cuts it), SAFE-MLP 31 s x epochs and
SAFE-LSTM 300 s x epochs (12 grid candidates plus the refit per fold). The full budgets
(ActProbe 400, SAFE 1000) with three seeds are days of CPU; ``--baseline-epochs`` takes a
budget per baseline, and ``benchmarks/baseline_cost.py`` projects a run on a given store.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from dataclasses import dataclass

from vlascope_gym.baselines.registry import BASELINES, BaselineSpec, parse_baselines

LATENCY_STEPS = (30, 60)
CASES_PER_FOLD = 7
"""Rollouts timed per held-out task (70 over ten folds, as the paper's 70 cases)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("baselines (the paper's Table risk_baselines)")
    g.add_argument(
        "--baselines",
        default=None,
        metavar="NAMES",
        help="comma-separated baselines to retrain on the same folds and compare: "
        f"{', '.join(BASELINES)}, or 'all' (default: none)",
    )
    g.add_argument(
        "--baseline-seeds",
        type=int,
        nargs="+",
        default=[0, 1, 2],
        metavar="SEED",
        help="seeds of the neural baselines; the table shows mean ± std (default 0 1 2)",
    )
    g.add_argument(
        "--baseline-epochs",
        type=parse_epochs,
        default=None,
        metavar="N|NAME=N,...",
        help="training epochs of the neural baselines: one N for all, or per baseline, "
        "e.g. actprobe=100,safe-mlp=50,safe-lstm=5 (unnamed ones keep their default). "
        "Default: their full budgets, ActProbe 400 with early stopping, SAFE 1000; on a "
        "CPU those take hours (see docs/benchmark), lower them for a quick comparison",
    )
    g.add_argument(
        "--no-baseline-latency",
        action="store_true",
        help="skip the latency columns (they are the only non-deterministic numbers)",
    )


@dataclass(frozen=True)
class BaselineOptions:
    specs: tuple[BaselineSpec, ...]
    seeds: tuple[int, ...]
    epochs: int | dict[str, int] | None
    latency: bool
    n_jobs: int = 1


def parse_epochs(text: str) -> int | dict[str, int]:
    """``--baseline-epochs``: ``"50"`` (all neural baselines) or ``"actprobe=100,safe-lstm=5"``."""
    from vlascope_gym.baselines.registry import NEURAL_BASELINES

    def positive(value: str, what: str) -> int:
        try:
            n = int(value)
        except ValueError:
            n = 0
        if n < 1:
            raise argparse.ArgumentTypeError(f"{what} must be a positive integer, got {value!r}")
        return n

    if "=" not in text:
        return positive(text.strip(), "epochs")
    out: dict[str, int] = {}
    for item in filter(None, (x.strip() for x in text.split(","))):
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or name not in NEURAL_BASELINES:
            raise argparse.ArgumentTypeError(
                f"{item!r}: expected NAME=N with NAME one of {', '.join(NEURAL_BASELINES)}"
            )
        if name in out:
            raise argparse.ArgumentTypeError(f"{name} is given twice in {text!r}")
        out[name] = positive(value.strip(), f"epochs of {name}")
    return out


def check_arguments(args: argparse.Namespace) -> BaselineOptions | None:
    """The validated options, or None without ``--baselines``; ValueError on bad ones."""
    if not getattr(args, "baselines", None):
        return None
    specs = tuple(parse_baselines(args.baselines))
    seeds = tuple(args.baseline_seeds)
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"--baseline-seeds repeats a seed: {list(seeds)}")
    epochs = args.baseline_epochs
    if isinstance(epochs, str):  # set programmatically rather than through the parser
        epochs = parse_epochs(epochs)
    if isinstance(epochs, int) and epochs < 1:
        raise ValueError(f"--baseline-epochs must be >= 1, got {epochs}")
    if any(s.neural for s in specs):
        try:
            import vlascope_gym.baselines.neural  # noqa: F401
        except ImportError as err:
            raise ValueError(str(err)) from None
    n_jobs = getattr(args, "jobs", 1) or 1
    return BaselineOptions(specs, seeds, epochs, not args.no_baseline_latency, n_jobs)


def run(
    rollouts: Sequence,
    options: BaselineOptions,
    results: dict,
    timing: dict,
    *,
    method_template=None,
    progress: bool = True,
):
    """Retrain the baselines on ``rollouts``' OOD rollouts and add them to ``results``.

    Besides the table rows, ``results["baseline_protocol"]`` gets the settings, each
    baseline's per-seed ROC-AUC at the paper's checkpoints and every fold's selection
    record; with latency on and a ``method_template`` (the method's unfitted
    ``VLAScope``), ``results["method_latency_ms"]`` gets the method's streaming latency
    on the same cases (fitted once on the whole store: latency does not depend on the
    fold). Returns the :class:`~vlascope_gym.baselines.protocol.BaselineReport`.
    """
    from vlascope_gym.baselines.latency import MethodScorer, measure_latency, pick_cases
    from vlascope_gym.baselines.protocol import evaluate_baselines
    from vlascope_gym.report.evaluation import add_baselines

    start = time.perf_counter()
    categories = getattr(rollouts, "categories", None)
    if categories is not None:  # a RolloutDataset: read only the OOD rollouts
        ood = [rollouts[i] for i, c in enumerate(categories) if c != "id"]
    else:
        ood = [r for r in rollouts if r.is_ood]
    report = evaluate_baselines(
        ood,
        options.specs,
        seeds=options.seeds,
        epochs=options.epochs,
        latency=options.latency,
        latency_steps=LATENCY_STEPS,
        latency_cases_per_fold=CASES_PER_FOLD,
        progress=progress,
        n_jobs=options.n_jobs,
    )
    add_baselines(results, report.results.values())
    protocol = report.to_dict()
    for entry in protocol["baselines"].values():
        entry.pop("latency", None)  # timings are in the table rows, not repeated here
    results["baseline_protocol"] = protocol
    timing["baselines"] = time.perf_counter() - start
    if options.latency and method_template is not None:
        t = time.perf_counter()
        from sklearn.base import clone

        method = MethodScorer(clone(method_template).fit(rollouts))
        folds = sorted({r.task_id for r in ood})
        cases = [
            c
            for task in folds
            for c in pick_cases([r for r in ood if r.task_id == task], CASES_PER_FOLD)
        ]
        types = {r.rollout_id: method.model.characterize(r.z0).type for r in cases}
        lat = measure_latency(method, cases, LATENCY_STEPS, ood_types=types)
        results["method_latency_ms"] = {str(k): v["median_ms"] for k, v in lat.items()}
        timing["method_latency"] = time.perf_counter() - t
    return report
