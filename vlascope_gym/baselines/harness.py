"""The baselines' run on a store, for ``vlascope evaluate --baselines ...``.

:func:`run` retrains the chosen baselines (:class:`BaselineOptions`; the command's flags
are parsed in :mod:`vlascope_gym.commands.baseline_options`) on the store's OOD rollouts
with the paper's protocol (:func:`~vlascope_gym.baselines.protocol.evaluate_baselines`),
records the protocol in the evaluation's results, times the method's own streaming
session on the same cases, so the table compares like with like, and returns the
:class:`~vlascope_gym.baselines.protocol.BaselineReport`. The command then adds it to the
report (:func:`vlascope_gym.report.evaluation.add_baselines`: the baseline table and a
line each in the ROC-AUC-against-step plot); this package does not import the report.

The (baseline, seed, fold) fits run in ``--jobs`` forked workers, one thread each. Cost on
one core (2 GHz Xeon, 140 OOD rollouts of up to 220 steps, d_h = 256), per seed over ten
folds: ActProbe at most 3.2 s x epochs (early stopping cuts it), SAFE-MLP 31 s x epochs and
SAFE-LSTM 300 s x epochs (12 grid candidates plus the refit per fold). The full budgets
(ActProbe 400, SAFE 1000) with three seeds are days of CPU; ``--baseline-epochs`` takes a
budget per baseline, and ``benchmarks/baseline_cost.py`` projects a run on a given store.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

from vlascope_gym.baselines.registry import BaselineSpec

LATENCY_STEPS = (30, 60)
CASES_PER_FOLD = 7
"""Rollouts timed per held-out task (70 over ten folds, as the paper's 70 cases)."""


@dataclass(frozen=True)
class BaselineOptions:
    specs: tuple[BaselineSpec, ...]
    seeds: tuple[int, ...]
    epochs: int | dict[str, int] | None
    latency: bool
    n_jobs: int = 1


def run(
    rollouts: Sequence,
    options: BaselineOptions,
    results: dict,
    timing: dict,
    *,
    method_template=None,
    progress: bool = True,
):
    """Retrain the baselines on ``rollouts``' OOD rollouts; return their report.

    ``results["baseline_protocol"]`` gets the settings, each
    baseline's per-seed ROC-AUC at the paper's checkpoints and every fold's selection
    record; with latency on and a ``method_template`` (the method's unfitted
    ``VLAScope``), ``results["method_latency_ms"]`` gets the method's streaming latency
    on the same cases (fitted once on the whole store: latency does not depend on the
    fold). Returns the :class:`~vlascope_gym.baselines.protocol.BaselineReport`.
    """
    from vlascope_gym.baselines.latency import MethodScorer, measure_latency, pick_cases
    from vlascope_gym.baselines.protocol import evaluate_baselines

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
