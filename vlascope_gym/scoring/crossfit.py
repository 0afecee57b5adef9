"""Leave-one-task-out fitting of several model variants at once, sharing their common work.

An evaluation retrains ablations and alternative aggregations of the method on the same
folds. Fitted one after another, every variant would refit the characterizer of every
fold and read every rollout's ``d_h``-dimensional representations once per fold. Here
the variants share:

* one pass over the collection for everything but the per-step projections
  (:class:`~vlascope_gym.scoring.prepared.PreparedRollouts`, with the PCA-fitting rows
  of every aggregation in use);
* per fold, Module 1 (binary classifier, type classifier, training-side types), which
  is the same for variants that agree on its parameters (required, see
  :data:`SHARED_PARAMS`);
* the inner type classifiers between folds: the one fitted without tasks ``a`` and
  ``b`` serves fold ``a``'s inner split ``b`` and fold ``b``'s inner split ``a``;
* the projection of the per-step representations: one pass over the rollouts projects
  each one's steps through the representation transforms of many (fold, variant) jobs
  in a single matrix product, as many jobs per pass as fit in ``memory_budget`` bytes.

The independent fits (inner type classifiers, Module 1 per fold, risk classifiers) run
in ``n_jobs`` forked worker processes, which read the prepared collection from the
parent's memory and send back only fitted estimators; BLAS runs single-threaded inside
them. The PCA fits stay in the parent (each copies its fold's PCA rows once, about 330 MB
at the paper's scale, and BLAS already spreads them over the cores), as does the
projection pass.

Each fold model is the model ``clone(variant).fit_prepared(prep, train)`` produces: the
same estimators fitted on the same rows in the same order (tested against a direct fit).
The one difference is rounding: BLAS chooses its kernels by matrix shape (and thread
count), so a block of the bulk product can differ from the product with one projection
in the last bit, and risks agree to about 1e-15 rather than bit for bit. A rerun with the
same ``n_jobs`` gives the same bits.
"""

from __future__ import annotations

import multiprocessing
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from itertools import combinations

import numpy as np
from sklearn.base import clone
from threadpoolctl import threadpool_limits
from tqdm.auto import tqdm

from vlascope_gym.scoring.characterizer import type_probabilities
from vlascope_gym.scoring.model import VLAScope, convergence_log
from vlascope_gym.scoring.prepared import PreparedRollouts
from vlascope_gym.scoring.risk import RiskFeatures

SHARED_PARAMS = (
    "k_min",
    "n_pca_prefixes",
    "training_types",
    "tol",
    "ood_C",
    "ood_max_iter",
    "type_C",
    "type_max_iter",
    "text_weight",
    "ood_inputs",
    "ood_threshold",
    "type_gates",
    "type_gate_fpr",
    "random_state",
)
"""Parameters that variants fitted together must share (they define Module 1 and the
prepared collection); the risk predictor's parameters may differ."""

DEFAULT_MEMORY_BUDGET = 768 << 20
"""Bytes of projected steps held at once. At the paper's scale (1,900 rollouts, d_h 4096,
every ablation; ``benchmarks/evaluate_paper_scale.py``) `vlascope evaluate`'s process tree
peaked at 2.03 GiB with 1 GiB and at 1.89 GiB with 768 MiB, which took 490 s against 470 s
(one more pass over the store); the report was the same."""
_MODULE1_ATTRIBUTES = ("ood_classifier_", "type_classifier_", "type_gates_", "training_types_")


def check_shared_params(variants: Mapping[str, VLAScope]) -> VLAScope:
    """Raise unless every variant agrees on :data:`SHARED_PARAMS`; return the first."""
    if not variants:
        raise ValueError("no model variants given; pass e.g. {'full': VLAScope()}")
    items = list(variants.items())
    for name, model in items:
        if not isinstance(model, VLAScope):
            raise TypeError(f"variant {name!r} is a {type(model).__name__}, expected VLAScope")
    first_name, first = items[0]
    base = first.get_params()
    for name, model in items[1:]:
        params = model.get_params()
        differ = [p for p in SHARED_PARAMS if params[p] != base[p]]
        if differ:
            raise ValueError(
                f"variants {first_name!r} and {name!r} differ in {', '.join(differ)}; variants "
                "cross-validated together share the characterizer, so only the risk "
                "predictor's parameters may differ (cross-validate the others separately)"
            )
    return first


def check_n_jobs(n_jobs) -> int:
    if isinstance(n_jobs, bool) or not isinstance(n_jobs, int) or n_jobs < 1:
        raise ValueError(f"n_jobs must be a positive integer (worker processes), got {n_jobs!r}")
    return n_jobs


@dataclass
class FoldFit:
    """One variant's model for one held-out task, with its held-out outputs.

    Attributes:
        test: indices (into the prepared collection) of the held-out rollouts.
        ood_scores, type_probs: Module 1's outputs on them.
        risks: per held-out rollout, ``(T,)`` risks (entry ``k - 1`` after ``k``
            actions, NaN unscored) or None when not scored (in distribution).
    """

    task: int
    n_train: int
    model: VLAScope
    test: np.ndarray
    ood_scores: np.ndarray
    type_probs: np.ndarray
    risks: list[np.ndarray | None]
    seconds: float


@dataclass
class _Fold:
    task: int
    train: np.ndarray
    test: np.ndarray
    module1: VLAScope
    rows: np.ndarray  # the OOD training rollouts (with in_distribution, all of them)
    types: np.ndarray  # their characterizations, as VLAScope._fit_characterizer's
    in_distribution: bool
    scores: np.ndarray
    probs: np.ndarray
    caught: list[str]
    seconds: float


@dataclass
class _Job:
    name: str
    fold: _Fold
    model: VLAScope
    ct: object = None
    features: RiskFeatures | None = None
    elig: np.ndarray | None = None
    elig_types: np.ndarray | None = None
    seconds: float = 0.0

    @property
    def uses_representation(self) -> bool:
        return self.features.layout.use_representation


@dataclass
class _RiskFit:
    """What a worker sends back for one job: the risk half of the model, and its scores."""

    pipeline: object
    params: object
    n_prefixes: int
    caught: list[str]
    risks: list[np.ndarray | None]
    seconds: float


# -- parallel map over forked workers ------------------------------------------------------

# What the workers read: set by the parent right before it forks them (copy-on-write).
SHARED: dict = {}


def _init_worker() -> None:
    # One BLAS / OpenMP thread per worker: n_jobs workers already occupy the cores.
    threadpool_limits(limits=1)


def _call(args):
    fn, item = args
    return fn(item)


def parallel_map(fn: Callable, items: Sequence, n_jobs: int, bar, shared: dict) -> list:
    """``[fn(x) for x in items]`` in order, on ``n_jobs`` forked processes (in-process for
    one); ``shared`` is what ``fn`` reads from ``SHARED``."""
    SHARED.clear()
    SHARED.update(shared)
    try:
        if n_jobs == 1 or len(items) <= 1:
            out = []
            for x in items:
                out.append(fn(x))
                bar.update()
            return out
        ctx = multiprocessing.get_context("fork")
        with ctx.Pool(min(n_jobs, len(items)), initializer=_init_worker) as pool:
            out = []
            for result in pool.imap(_call, [(fn, x) for x in items]):
                out.append(result)
                bar.update()
            return out
    finally:
        SHARED.clear()


# -- the stages ----------------------------------------------------------------------------


def cross_fit(
    prep: PreparedRollouts,
    variants: Mapping[str, VLAScope],
    *,
    score_id: bool = False,
    progress: bool = False,
    memory_budget: int = DEFAULT_MEMORY_BUDGET,
    n_jobs: int = 1,
    release_subsets: bool = False,
) -> dict[str, list[FoldFit]]:
    """Fit every variant on every leave-one-task-out fold of ``prep``.

    Args:
        prep: the collection, prepared with the aggregations of every variant.
        variants: unfitted templates by name; they must share :data:`SHARED_PARAMS`.
        score_id: also compute held-out risks of in-distribution rollouts.
        progress: progress bars over the stages.
        memory_budget: bytes of projected steps held at once; more passes over the
            representations when the jobs need more.
        n_jobs: worker processes for the independent fits.
        release_subsets: drop ``prep``'s PCA-fitting rows once the representation
            transforms are fitted (frees memory; ``prep`` cannot fit them again).

    Returns:
        Per variant, its :class:`FoldFit` for each task in ascending order.
    """
    base = check_shared_params(variants)
    n_jobs = check_n_jobs(n_jobs)
    tasks = np.unique(prep.tasks)
    if len(tasks) < 2:
        raise ValueError(
            f"leave-one-task-out needs rollouts of at least two tasks, got {tasks.tolist()}"
        )
    # S_h and the PCA first (they do not depend on Module 1), so that the prepared PCA rows
    # are released before the characterizer's workers copy z0 to float64.
    representations = _fit_representations(prep, base, tasks, variants, progress)
    if release_subsets:
        prep.subsets.clear()
    with_scores = any(v.type_encoding == "joint" for v in variants.values())
    with_id = any(v._risk_learns_in_distribution for v in variants.values())
    folds = _fit_characterizers(prep, base, tasks, progress, n_jobs, with_scores, with_id)
    jobs = _jobs(prep, folds, variants, representations)
    # Risk models trained on in-distribution rollouts read their projected steps too.
    project_id = score_id or with_id

    done: dict[int, FoldFit] = {}
    rep_jobs = [j for j in jobs if j.uses_representation]
    plain = [j for j in jobs if not j.uses_representation]
    bar = tqdm(total=len(jobs), desc="risk fits", disable=not progress)
    shared = {"prep": prep, "jobs": plain, "projected": None, "score_id": score_id}
    fits = parallel_map(_risk_job, range(len(plain)), n_jobs, bar, shared)
    for job, fit in zip(plain, fits, strict=True):
        done[id(job)] = _assemble(prep, job, fit)
    chunks = _chunks(prep, rep_jobs, project_id, memory_budget)
    for n, chunk in enumerate(chunks, 1):
        projected = _project(prep, chunk, project_id, progress, f"projecting {n}/{len(chunks)}")
        shared = {"prep": prep, "jobs": chunk, "projected": projected, "score_id": score_id}
        fits = parallel_map(_risk_job, range(len(chunk)), n_jobs, bar, shared)
        for job, fit in zip(chunk, fits, strict=True):
            done[id(job)] = _assemble(prep, job, fit)
        del projected, shared
    bar.close()
    results: dict[str, list[FoldFit]] = {name: [] for name in variants}
    for job in jobs:
        results[job.name].append(done[id(job)])
    return results


def _inner_rows(prep: PreparedRollouts, tasks) -> np.ndarray:
    """The OOD rollouts of every task but ``tasks``, ascending: an inner split's rows."""
    return np.flatnonzero(prep.is_ood & ~np.isin(prep.tasks, list(tasks)))


def _inner_job(pair):
    prep, base = SHARED["prep"], SHARED["base"]
    with convergence_log("VLAScope.fit (inner type classifier)") as caught:
        clf = base._fit_inner_type_classifier(prep, _inner_rows(prep, pair))
    return clf, caught


def _characterizer_job(task):
    prep, base, cache = SHARED["prep"], SHARED["base"], SHARED["cache"]
    start = time.perf_counter()
    train = np.flatnonzero(prep.tasks != task)
    test = np.flatnonzero(prep.tasks == task)
    module1 = clone(base)
    with_id = SHARED["with_id"]
    with convergence_log("VLAScope.fit (characterizer)") as caught:
        rows, types = module1._fit_characterizer(
            prep, train, cache, SHARED["with_scores"], with_in_distribution=with_id
        )
    # What predict_ood / predict_type_proba compute, before the risk model exists.
    Z = prep.z0_rows(test)
    scores = module1.ood_classifier_.predict_proba(Z)[:, 1]
    probs = type_probabilities(module1.type_classifier_, Z)
    seconds = time.perf_counter() - start
    return _Fold(
        int(task), train, test, module1, rows, types, with_id, scores, probs, caught, seconds
    )


def _fit_characterizers(
    prep,
    base: VLAScope,
    tasks,
    progress: bool,
    n_jobs: int,
    with_scores: bool = False,
    with_id: bool = False,
) -> list:
    """Module 1 of every fold; the inner type classifiers first, each once (and, when a
    variant reads them, the held-out OOD scores of the training rollouts; with
    ``with_id``, the characterizations of the in-distribution training rollouts too)."""
    cache: dict = {}
    pairs = list(combinations(tasks.tolist(), 2)) if base.training_types == "predicted" else []
    shared = {"prep": prep, "base": base}
    bar = tqdm(total=len(pairs) + len(tasks), desc="characterizer fits", disable=not progress)
    inner_caught: list[str] = []
    # A pair whose inner split cannot be fitted (one shift type) is left to the fold,
    # which raises the model's own error for it.
    fittable = [p for p in pairs if len(set(prep.categories[_inner_rows(prep, p)])) >= 2]
    bar.update(len(pairs) - len(fittable))
    for pair, (clf, caught) in zip(
        fittable, parallel_map(_inner_job, fittable, n_jobs, bar, shared), strict=True
    ):
        cache[_inner_rows(prep, pair).tobytes()] = clf
        inner_caught += caught
    shared = {
        "prep": prep,
        "base": base,
        "cache": cache,
        "with_scores": with_scores,
        "with_id": with_id,
    }
    folds = parallel_map(_characterizer_job, tasks.tolist(), n_jobs, bar, shared)
    bar.close()
    for fold in folds:
        fold.caught = sorted(set(fold.caught + inner_caught))
    return folds


def _fit_representations(prep, base: VLAScope, tasks, variants, progress: bool) -> dict:
    """Per (task, variant name): the unfitted model, its fitted ``S_h``/PCA stage and
    feature definition, and the seconds taken."""
    out = {}
    bar = tqdm(total=len(tasks) * len(variants), desc="representation fits", disable=not progress)
    for task in tasks.tolist():
        train = np.flatnonzero(prep.tasks != task)
        ood, _ = base._ood_training_set(prep, train)
        for name, template in variants.items():
            start = time.perf_counter()
            model = clone(template)
            pool = model._risk_pool(train, ood)
            elig, _ = model._risk_training_set(prep, pool, np.zeros((len(pool), 0)))
            ct, features = model._fit_representation(prep, elig)
            out[task, name] = (model, ct, features, time.perf_counter() - start)
            bar.update()
    bar.close()
    return out


def _jobs(prep, folds, variants, representations: dict) -> list[_Job]:
    """Per (fold, variant): the model with the fold's Module 1 and its ``S_h``/PCA."""
    jobs = []
    for fold in folds:
        for name in variants:
            model, ct, features, seconds = representations[fold.task, name]
            for attr in _MODULE1_ATTRIBUTES:
                setattr(model, attr, getattr(fold.module1, attr))
            job = _Job(name, fold, model, ct, features, seconds=seconds)
            rows, types = fold.rows, fold.types
            if fold.in_distribution and not model._risk_learns_in_distribution:
                keep = prep.is_ood[rows]
                rows, types = rows[keep], types[keep]
            job.elig, job.elig_types = model._risk_training_set(prep, rows, types)
            jobs.append(job)
    return jobs


def _scored(prep: PreparedRollouts, i: int, score_id: bool) -> bool:
    return bool(prep.is_ood[i] or score_id)


def _scored_rows(prep: PreparedRollouts, k_min: int, score_id: bool) -> np.ndarray:
    """The rollouts whose steps are projected: the OOD ones (with ``score_id``, every one)
    that run past ``k_min``."""
    return np.array(
        [i for i in range(len(prep)) if _scored(prep, i, score_id) and prep.lengths[i] > k_min],
        dtype=np.int64,
    )


def _chunks(prep, jobs: list[_Job], score_id: bool, budget: int) -> list[list[_Job]]:
    """Consecutive groups of jobs whose projected steps fit in ``budget`` bytes together."""
    if not jobs:
        return []
    k_min = jobs[0].model.k_min
    rows = _scored_rows(prep, k_min, score_id)
    n_steps = int((prep.lengths[rows] - k_min + 1).sum())
    chunks: list[list[_Job]] = [[]]
    used = 0
    for job in jobs:
        size = n_steps * job.features.layout.n_components * 8
        if chunks[-1] and used + size > budget:
            chunks.append([])
            used = 0
        chunks[-1].append(job)
        used += size
    return chunks


def _project(prep, chunk: list[_Job], score_id: bool, progress: bool, desc: str):
    """Per job, ``{rollout index: project_steps}`` for every scored rollout, in one pass."""
    k_min = chunk[0].model.k_min
    matrices = [j.features.projection.matrix for j in chunk]
    stacked = np.vstack(matrices)
    bounds = np.cumsum([0] + [len(m) for m in matrices])
    out: list[dict[int, np.ndarray]] = [{} for _ in chunk]
    for i in tqdm(_scored_rows(prep, k_min, score_id), desc=desc, disable=not progress):
        T = int(prep.lengths[i])
        H = np.asarray(prep.rollouts[i].representations[k_min - 1 : T], dtype=np.float64)
        # One product for every job; each block is H @ matrix.T of that job (to rounding).
        P = H @ stacked.T
        for j in range(len(chunk)):
            out[j][int(i)] = np.ascontiguousarray(P[:, bounds[j] : bounds[j + 1]])
    return out


def _risk_job(j: int) -> _RiskFit:
    """Fit job ``j``'s risk classifier and score its held-out rollouts (in a worker)."""
    prep, job, score_id = SHARED["prep"], SHARED["jobs"][j], SHARED["score_id"]
    projected = SHARED["projected"][j] if SHARED["projected"] is not None else None
    start = time.perf_counter()
    model, fold = job.model, job.fold
    with convergence_log("VLAScope.fit") as caught:
        n_prefixes = model._fit_risk_classifier(
            prep, job.ct, job.features, job.elig, job.elig_types, projected
        )
    features = model.risk_params_.features
    k_min = model.k_min
    risks: list[np.ndarray | None] = []
    for jj, i in enumerate(fold.test):
        if not _scored(prep, i, score_id):
            risks.append(None)
            continue
        T = int(prep.lengths[i])
        r = np.full(T, np.nan)
        if T > k_min:
            P = projected[int(i)] if features.layout.use_representation else None
            type_row = features.layout.type_rows(fold.probs[jj : jj + 1], fold.scores[jj : jj + 1])[
                0
            ]
            X = features.from_projected_steps(type_row, prep.actions[i], P)
            r[k_min - 1 : T - 1] = model.predict_risk_features(X)[:-1]
        risks.append(r)
    return _RiskFit(
        model.risk_pipeline_,
        model.risk_params_,
        n_prefixes,
        caught,
        risks,
        time.perf_counter() - start,
    )


def _assemble(prep, job: _Job, fit: _RiskFit) -> FoldFit:
    """Complete the job's model with the worker's risk half."""
    model, fold = job.model, job.fold
    model.risk_pipeline_, model.risk_params_ = fit.pipeline, fit.params
    seconds = fold.seconds + job.seconds + fit.seconds
    caught = fold.caught + fit.caught
    ood = fold.train[prep.is_ood[fold.train]]
    model._finish_fit(prep, fold.train, ood, fit.n_prefixes, caught, time.perf_counter())
    model.training_summary_["fit_seconds"] = round(seconds, 3)
    return FoldFit(
        task=fold.task,
        n_train=len(fold.train),
        model=model,
        test=fold.test,
        ood_scores=fold.scores,
        type_probs=fold.probs,
        risks=fit.risks,
        seconds=seconds,
    )
