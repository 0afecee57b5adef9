"""``VLAScope``: the paper's two modules as one scikit-learn-style estimator."""

from __future__ import annotations

import math
import time
import warnings
from collections import Counter
from collections.abc import Iterable
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from sklearn.base import BaseEstimator
from sklearn.compose import ColumnTransformer
from sklearn.exceptions import ConvergenceWarning
from sklearn.pipeline import Pipeline
from tqdm.auto import tqdm

from vlascope_gym.scoring.aggregation import Aggregation
from vlascope_gym.scoring.characterizer import (
    Characterization,
    calibrate_type_gates,
    check_type_gate_fpr,
    check_type_gates,
    check_z0,
    check_z0_batch,
    check_z0_parts,
    make_binary_classifier,
    make_type_classifier,
    type_indices,
    type_probabilities,
)
from vlascope_gym.scoring.features import ACTION_FEATURE_GROUPS, action_feature_prefixes
from vlascope_gym.scoring.prepared import PreparedRollouts
from vlascope_gym.scoring.risk import (
    HEAD_DIM,
    N_TYPES,
    RISK_FEATURE_GROUPS,
    RepresentationProjection,
    RiskFeatures,
    RiskLayout,
    RiskParameters,
    fit_risk_classifier,
)
from vlascope_gym.scoring.rollout import Rollout
from vlascope_gym.scoring.session import RiskSession
from vlascope_gym.taxonomy import SHIFT_TYPES

TRAINING_TYPES = ("predicted", "true")
RISK_ROLLOUTS = ("ood", "all")
"""Which training rollouts the risk predictor learns from: the shifted ones (the paper) or
every one, in-distribution included (beyond the paper)."""


@contextmanager
def convergence_log(where: str = "VLAScope.fit"):
    """Collect scikit-learn ConvergenceWarnings inside the block into the yielded list (one
    line each, deduplicated), re-raise them as one warning, pass other warnings through."""
    caught: list[str] = []
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always", ConvergenceWarning)
        yield caught
    caught.extend(
        sorted(
            {str(x.message).split(".")[0] for x in w if issubclass(x.category, ConvergenceWarning)}
        )
    )
    for x in w:
        if not issubclass(x.category, ConvergenceWarning):
            warnings.warn_explicit(x.message, x.category, x.filename, x.lineno)
    if caught:
        warnings.warn(FitConvergenceWarning(where, caught), stacklevel=4)


class FitConvergenceWarning(ConvergenceWarning):
    """The ConvergenceWarnings of one fit as one warning, with its parts as data: ``where``
    (the fit) and ``notes`` (one line per distinct warning), so that callers need not parse
    the message."""

    def __init__(self, where: str, notes: list[str]):
        self.where, self.notes = where, list(notes)
        super().__init__(
            f"{where}: {'; '.join(self.notes)} (also in training_summary_['warnings'])"
        )

    def __reduce__(self):  # pickles with its data, not only the text
        return type(self), (self.where, self.notes)


class VLAScope(BaseEstimator):
    """OOD characterizer and streaming failure-risk predictor, fitted on rollouts.

    Reproduces the paper's method with its hyperparameters as defaults; the other
    parameters exist so that ablations and alternative aggregations run through the same
    code (and the same :func:`~vlascope_gym.scoring.cross_validate`). Fitted, it follows
    :class:`~vlascope_gym.scoring.ScorerLike`, as a loaded bundle does.

    Args:
        k_min: first scored step; representations are aggregated from this step on and the
            risk classifier trains on prefixes ``k_min .. T-1``, each weighted
            ``1 / (T - k_min)``.
        n_components: PCA components of the standardised representation aggregate.
        averaged_components: beyond the paper, smaller PCA sizes whose risk classifiers are
            averaged with the full one: for each ``n`` here (each below ``n_components``)
            one more classifier reads the first ``n`` components only, and the risk's logit
            is the mean of all the logits. That mean is one linear model on the same
            features, so the pipeline, the bundle and the session are unchanged; on the
            built-in benchmark it varies less from task to task than either size alone.
        C: inverse L2 strength of the risk classifier (L-BFGS).
        features: the risk input groups, a subset of ``("type", "actions",
            "representation")``; e.g. ``("type", "actions")`` is the paper's "w/o cumulative
            representation" and ``("actions",)`` its "actions only".
        action_groups: the action-feature groups kept (keys of
            :data:`~vlascope_gym.scoring.features.ACTION_FEATURE_GROUPS`); the paper's
            "w/o gripper features" drops ``"gripper"`` (the mean and the switching rate).
        aggregation: ``"cumulative"`` (the paper), ``"current"`` (current step only),
            ``"ema"`` (with ``ema_alpha``) or ``"window"`` (mean of the last ``window``).
            It applies to the representation; the action features are always prefix
            statistics.
        n_pca_prefixes: at most this many evenly spaced eligible prefixes per training
            rollout are used to fit the representation standardiser and PCA.
        type_encoding: how the predicted type enters the risk input: ``"onehot"`` (the
            paper: the most probable type), ``"proba"`` (beyond the paper: the type
            classifier's seven probabilities, at training time those of the inner
            leave-one-task-out; a session then needs ``type_probs``) or ``"joint"`` (the
            probabilities times the OOD score ``d(z0)``, at training time the inner
            leave-one-task-out's; a session needs ``type_probs`` and ``ood_score``).
        risk_rollouts: ``"ood"`` (the paper: the risk predictor, its standardiser and PCA
            learn from the shifted training rollouts) or ``"all"`` (beyond the paper: from
            the in-distribution ones too, whose types and OOD scores come from the same
            inner leave-one-task-out as the shifted ones'; needs ``training_types =
            "predicted"``). The in-distribution rollouts show the PCA and the classifier
            what an unshifted rollout of a task looks like at every step; on the built-in
            benchmark that raised the held-out ROC-AUC by 0.013-0.030 at step 10 and by
            0.005-0.014 at step 60, depending on the PCA size.
        training_types: ``"predicted"`` (the paper: the one-hot type of each training
            rollout comes from a type classifier fitted in a further leave-one-task-out
            over the training tasks) or ``"true"`` (the recorded category).
        tol, max_iter: tolerance and iteration cap of the risk classifier.
        ood_C, ood_max_iter: the binary ID/OOD classifier (LIBLINEAR).
        type_C, type_max_iter: the type classifier (L-BFGS).
        text_weight: factor on the standardised text half of ``z0`` in the binary classifier.
        ood_inputs: the halves of ``z0`` the characterizer reads, ``("image", "text")`` or one.
        ood_threshold: the gate ``d(z0) > ood_threshold``.
        type_gates: beyond the paper, shift types whose predicted probability also opens
            the gate above a threshold, e.g. ``{"language": 0.5}`` (the binary classifier
            weights the text by ``text_weight``, so a language shift never passes
            ``d(z0)``); None (the paper) or ``{}``: ``d(z0)`` alone.
        type_gate_fpr: beyond the paper, calibrate a type gate for every shift type on the
            training set's in-distribution rollouts, which the type classifier never trains
            on: each at the conformal ``1 - type_gate_fpr / 7`` quantile of that type's
            predicted probability on them, so that together they admit at most this share
            of in-distribution inputs like those (e.g. 0.1); entries of ``type_gates`` take
            precedence. The fitted gates are ``type_gates_``. None: ``type_gates`` alone.
        random_state: seed of the randomized PCA and of LIBLINEAR.
        verbose: show progress bars while fitting.

    Choices where the paper is silent, also tested: the PCA prefixes are
    ``unique(round(linspace(k_min, T-1, min(n, T-k_min))))``; rollouts with ``T <= k_min``
    have no eligible prefix and are left out of risk training; the PCA uses scikit-learn's
    default solver choice (randomized for paper-scale inputs, seeded by ``random_state``).

    Example:
        >>> from vlascope_gym import scoring
        >>> rollouts = scoring.make_synthetic_rollouts(n_tasks=3, n_id=4, n_ood=2,
        ...     d_model=8, d_h=16, budget=40, seed=0)
        >>> model = scoring.VLAScope(n_components=4).fit(rollouts)
        >>> ood = model.characterize(rollouts[0].z0)
        >>> ood.type in scoring.SHIFT_TYPES, 0.0 <= ood.score <= 1.0
        (True, True)
        >>> len(model.risk_params_.layout.names)
        25
    """

    def __init__(
        self,
        k_min: int = 10,
        n_components: int = 32,
        C: float = 1.0,
        *,
        averaged_components: tuple[int, ...] = (),
        features: tuple[str, ...] = RISK_FEATURE_GROUPS,
        action_groups: tuple[str, ...] = tuple(ACTION_FEATURE_GROUPS),
        aggregation: str = "cumulative",
        ema_alpha: float = 0.1,
        window: int = 10,
        n_pca_prefixes: int = 8,
        type_encoding: str = "onehot",
        risk_rollouts: str = "ood",
        training_types: str = "predicted",
        tol: float = 1e-4,
        max_iter: int = 3000,
        ood_C: float = 1.0,
        ood_max_iter: int = 4000,
        type_C: float = 1.0,
        type_max_iter: int = 3000,
        text_weight: float = 0.005,
        ood_inputs: tuple[str, ...] = ("image", "text"),
        ood_threshold: float = 0.5,
        type_gates: dict[str, float] | None = None,
        type_gate_fpr: float | None = None,
        random_state: int | None = 0,
        verbose: bool = False,
    ) -> None:
        self.k_min = k_min
        self.n_components = n_components
        self.averaged_components = averaged_components
        self.C = C
        self.features = features
        self.action_groups = action_groups
        self.aggregation = aggregation
        self.ema_alpha = ema_alpha
        self.window = window
        self.n_pca_prefixes = n_pca_prefixes
        self.type_encoding = type_encoding
        self.risk_rollouts = risk_rollouts
        self.training_types = training_types
        self.tol = tol
        self.max_iter = max_iter
        self.ood_C = ood_C
        self.ood_max_iter = ood_max_iter
        self.type_C = type_C
        self.type_max_iter = type_max_iter
        self.text_weight = text_weight
        self.ood_inputs = ood_inputs
        self.ood_threshold = ood_threshold
        self.type_gates = type_gates
        self.type_gate_fpr = type_gate_fpr
        self.random_state = random_state
        self.verbose = verbose
        self._check_params()

    # -- parameters ---------------------------------------------------------------------

    def _check_params(self) -> None:
        def positive_int(name, low):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {v!r}")

        def positive(name):
            v = getattr(self, name)
            if not isinstance(v, (int, float, np.number)) or not v > 0 or not math.isfinite(v):
                raise ValueError(f"{name} must be a positive number, got {v!r}")

        positive_int("k_min", 2)
        positive_int("n_components", 1)
        positive_int("n_pca_prefixes", 1)
        for name in ("max_iter", "ood_max_iter", "type_max_iter"):
            positive_int(name, 1)
        for name in ("C", "ood_C", "type_C", "tol", "text_weight"):
            positive(name)
        RiskLayout.from_params(
            self.features, self.action_groups, 1, self.n_components, self.type_encoding
        )
        self._check_averaged_components()
        Aggregation(self.aggregation, self.ema_alpha, self.window)
        check_z0_parts(self.ood_inputs)
        if self.training_types not in TRAINING_TYPES:
            raise ValueError(
                f"training_types must be one of {TRAINING_TYPES}, got {self.training_types!r}"
            )
        if self.risk_rollouts not in RISK_ROLLOUTS:
            raise ValueError(
                f"risk_rollouts must be one of {RISK_ROLLOUTS}, got {self.risk_rollouts!r}"
            )
        if self.risk_rollouts == "all" and self.training_types != "predicted":
            raise ValueError(
                "risk_rollouts='all' needs training_types='predicted' (an in-distribution "
                "rollout has no recorded shift type to train on); pass risk_rollouts='ood' "
                "to train on the recorded types"
            )
        if not 0.0 <= float(self.ood_threshold) <= 1.0:
            raise ValueError(f"ood_threshold must be in [0, 1], got {self.ood_threshold!r}")
        check_type_gates(self.type_gates)
        check_type_gate_fpr(self.type_gate_fpr)

    def _check_averaged_components(self) -> None:
        sizes = self.averaged_components
        expected = (
            f"a tuple of distinct integers in [1, n_components - 1 = {self.n_components - 1}]"
        )
        if not isinstance(sizes, (tuple, list)) or any(
            isinstance(n, bool) or not isinstance(n, (int, np.integer)) for n in sizes
        ):
            raise ValueError(f"averaged_components must be {expected}, got {sizes!r}")
        if len(set(sizes)) != len(sizes) or any(not 1 <= n < self.n_components for n in sizes):
            raise ValueError(f"averaged_components must be {expected}, got {sizes!r}")
        if sizes and not self._uses_representation:
            raise ValueError(
                "averaged_components needs the representation among the features; pass () "
                f"for features={self.features!r}"
            )

    @property
    def _aggregation(self) -> Aggregation:
        return Aggregation(self.aggregation, self.ema_alpha, self.window)

    @property
    def _uses_representation(self) -> bool:
        return "representation" in self.features

    def _type_classifier(self, d_model: int) -> Pipeline:
        return make_type_classifier(
            d_model,
            parts=self.ood_inputs,
            C=self.type_C,
            tol=self.tol,
            max_iter=self.type_max_iter,
        )

    # -- fitting -----------------------------------------------------------------------

    def prepare(self, rollouts: Iterable[Rollout]) -> PreparedRollouts:
        """Read a collection once into the form :meth:`fit` and cross-validation reuse."""
        self._check_params()
        return PreparedRollouts.build(
            rollouts,
            k_min=self.k_min,
            aggregations=(self._aggregation,) if self._uses_representation else (),
            n_pca_prefixes=self.n_pca_prefixes,
            pca_in_distribution=self._risk_learns_in_distribution,
            progress=self.verbose,
        )

    @property
    def _risk_learns_in_distribution(self) -> bool:
        return self.risk_rollouts == "all"

    def _risk_pool(self, idx: np.ndarray, ood: np.ndarray) -> np.ndarray:
        """The training rollouts the risk predictor may learn from (before the length
        filter): ``ood`` or, with ``risk_rollouts="all"``, every one of ``idx``."""
        return idx if self._risk_learns_in_distribution else ood

    def fit(self, rollouts: Iterable[Rollout]) -> VLAScope:
        """Fit both modules on ``rollouts`` (a Sequence is read lazily, item by item).

        Needs in-distribution and OOD rollouts, at least two shift types, OOD rollouts of
        at least two tasks (for the inner leave-one-task-out of ``training_types =
        "predicted"``) and both outcomes among the OOD rollouts that run past ``k_min``.
        """
        start = time.perf_counter()
        prep = self.prepare(rollouts)
        read = time.perf_counter() - start
        # The collection was read for this fit alone: its PCA rows go as they are used.
        self._fit(prep, np.arange(len(prep)), consume=True)
        # fit_seconds covers the whole fit here, the first pass over the rollouts included
        self.training_summary_["read_seconds"] = round(read, 3)
        self.training_summary_["fit_seconds"] = round(time.perf_counter() - start, 3)
        return self

    def fit_prepared(self, prep: PreparedRollouts, indices) -> VLAScope:
        """Fit on the rollouts ``indices`` of a :meth:`prepare`-d collection."""
        return self._fit(prep, indices, consume=False)

    def _fit(self, prep: PreparedRollouts, indices, consume: bool) -> VLAScope:
        """The stages of a fit, in the order that keeps the fewest large arrays alive.

        ``S_h`` and the PCA do not depend on Module 1 (the type columns of their input are
        passthrough), so they are fitted first: their rows (and with ``consume``, the
        prepared copy of them) are gone before the characterizer's float64 copies of
        ``z0`` exist. The checks keep their order: training set of Module 1, then of the
        risk predictor.
        """
        self._check_params()
        start = time.perf_counter()
        idx = np.asarray(indices, dtype=np.int64)
        stages = {}
        with convergence_log() as caught:
            ood, _ = self._ood_training_set(prep, idx)
            pool = self._risk_pool(idx, ood)
            elig, _ = self._risk_training_set(prep, pool, np.zeros((len(pool), 0)))
            t = time.perf_counter()
            ct, features = self._fit_representation(prep, elig, consume)
            stages["representation_transform"] = time.perf_counter() - t
            t = time.perf_counter()
            rows, train_types = self._fit_characterizer(
                prep,
                idx,
                with_scores=self.type_encoding == "joint",
                with_in_distribution=self._risk_learns_in_distribution,
            )
            stages["characterizer"] = time.perf_counter() - t
            t = time.perf_counter()
            elig, elig_types = self._risk_training_set(prep, rows, train_types)
            n_prefixes = self._fit_risk_classifier(prep, ct, features, elig, elig_types)
            stages["risk_classifier"] = time.perf_counter() - t
        self._finish_fit(prep, idx, ood, n_prefixes, caught, start)
        self.training_summary_["stage_seconds"] = {k: round(v, 3) for k, v in stages.items()}
        return self

    # The stages of fit_prepared, also run one by one by cross-validation, which shares
    # the characterizer between model variants and projects representations in bulk.

    def _fit_characterizer(
        self,
        prep: PreparedRollouts,
        idx: np.ndarray,
        inner_cache: dict | None = None,
        with_scores: bool = False,
        with_in_distribution: bool = False,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Module 1 and the training-side characterizations; returns the OOD indices (with
        ``with_in_distribution``, every index of ``idx``, in its order) and an ``(n, 8)``
        array: their types as 7 probabilities (one-hot for ``training_types="true"``), then
        their held-out OOD scores (inner leave-one-task-out; NaN unless ``with_scores``,
        which ``type_encoding="joint"`` needs). An in-distribution rollout's come from the
        same inner classifiers as the OOD rollouts of its task. Each risk model turns them
        into its own type block (:meth:`RiskLayout.type_rows`).

        ``inner_cache`` (a dict owned by the caller) keeps the inner classifiers by
        training set, so that folds whose inner splits coincide fit each one once.
        """
        d_model = prep.z0_dim // 2
        ood, true_types = self._ood_training_set(prep, idx)
        self.ood_classifier_ = self._binary_classifier(d_model).fit(
            prep.z0_rows(idx), prep.is_ood[idx].astype(np.int64)
        )
        clf = self._type_classifier(d_model)
        self.type_classifier_ = clf.fit(prep.z0_rows(ood), true_types)
        self.type_gates_ = self._fitted_type_gates(prep, idx)
        train_types = self._training_types(prep, ood, true_types, inner_cache)
        self.training_types_ = {
            prep.ids[i]: SHIFT_TYPES[t]
            for i, t in zip(ood, train_types.argmax(axis=1), strict=True)
        }
        scores = np.full(len(ood), np.nan)
        if with_scores:
            scores = self._training_scores(prep, idx, ood, inner_cache)
        chars = np.column_stack([train_types, scores])
        if not with_in_distribution:
            return ood, chars
        # The in-distribution rows separately, so that the OOD rows' numbers are the same
        # bits as without them (BLAS picks its kernels by batch shape).
        in_dist = idx[~prep.is_ood[idx]]
        id_chars = np.full((len(in_dist), chars.shape[1]), np.nan)
        id_chars[:, : len(SHIFT_TYPES)] = self._inner_type_probs(
            prep, ood, true_types, in_dist, inner_cache
        )
        if with_scores:
            id_chars[:, -1] = self._training_scores(prep, idx, in_dist, inner_cache)
        out = np.empty((len(idx), chars.shape[1]))
        is_ood = prep.is_ood[idx]
        out[is_ood], out[~is_ood] = chars, id_chars
        return idx, out

    def _fitted_type_gates(self, prep: PreparedRollouts, idx: np.ndarray) -> dict[str, float]:
        explicit = check_type_gates(self.type_gates)
        fpr = check_type_gate_fpr(self.type_gate_fpr)
        if fpr is None:
            return explicit
        in_dist = idx[~prep.is_ood[idx]]
        probs = type_probabilities(self.type_classifier_, prep.z0_rows(in_dist))
        return check_type_gates({**calibrate_type_gates(probs, fpr), **explicit})

    def _binary_classifier(self, d_model: int) -> Pipeline:
        return make_binary_classifier(
            d_model,
            parts=self.ood_inputs,
            text_weight=self.text_weight,
            C=self.ood_C,
            tol=self.tol,
            max_iter=self.ood_max_iter,
            random_state=self.random_state,
        )

    def _training_scores(
        self, prep: PreparedRollouts, idx: np.ndarray, ood: np.ndarray, cache: dict | None
    ) -> np.ndarray:
        """Held-out OOD scores of the training rollouts ``ood`` (the OOD ones, or the
        in-distribution ones for ``risk_rollouts="all"``): each task's from the binary
        classifier fitted on the other training tasks (as the risk model will see a new
        task's scores, not the ones its own classifier gives its training set)."""
        tasks = prep.tasks[idx]
        ood_tasks = prep.tasks[ood]
        out = np.empty(len(ood))
        for task in np.unique(ood_tasks):
            rows = idx[tasks != task]
            key = b"ood-score" + rows.tobytes()
            clf = None if cache is None else cache.get(key)
            if clf is None:
                if prep.is_ood[rows].all() or not prep.is_ood[rows].any():
                    raise ValueError(
                        f"type_encoding='joint': the inner fold without task {task} has "
                        "rollouts of one kind only; its OOD detector needs in-distribution "
                        "and OOD rollouts"
                    )
                clf = self._binary_classifier(prep.z0_dim // 2).fit(
                    prep.z0_rows(rows), prep.is_ood[rows].astype(np.int64)
                )
                if cache is not None:
                    cache[key] = clf
            held = ood_tasks == task
            out[held] = clf.predict_proba(prep.z0_rows(ood[held]))[:, 1]
        return out

    @staticmethod
    def _ood_training_set(prep: PreparedRollouts, idx: np.ndarray):
        """The OOD rollouts among ``idx`` and their recorded types, checked for Module 1."""
        is_ood = prep.is_ood[idx]
        if is_ood.all() or not is_ood.any():
            kind = "OOD" if is_ood.all() else "in-distribution"
            raise ValueError(
                "the OOD characterizer needs in-distribution and OOD rollouts; the training "
                f"rollouts are all {kind}"
            )
        ood = idx[is_ood]
        true_types = type_indices(prep.categories[ood])
        if len(np.unique(true_types)) < 2:
            raise ValueError(
                "the type classifier needs OOD rollouts of at least two shift types; "
                f"got only {SHIFT_TYPES[true_types[0]]!r}"
            )
        return ood, true_types

    def _training_types(
        self,
        prep: PreparedRollouts,
        ood: np.ndarray,
        true: np.ndarray,
        cache: dict | None = None,
    ):
        if self.training_types == "true":
            return np.eye(len(SHIFT_TYPES))[true]
        return self._inner_type_probs(prep, ood, true, ood, cache)

    def _inner_type_probs(
        self,
        prep: PreparedRollouts,
        ood: np.ndarray,
        true: np.ndarray,
        targets: np.ndarray,
        cache: dict | None = None,
    ) -> np.ndarray:
        """Type probabilities of the training rollouts ``targets``, each task's from the
        type classifier fitted on the OOD rollouts ``ood`` (recorded types ``true``) of the
        other tasks."""
        groups = np.unique(prep.tasks[ood])
        if len(groups) < 2:
            raise ValueError(
                "training_types='predicted' needs OOD rollouts of at least two tasks for the "
                f"inner leave-one-task-out, got task {groups.tolist()}; pass "
                "training_types='true' to train on the recorded types"
            )
        ood_tasks, target_tasks = prep.tasks[ood], prep.tasks[targets]
        predicted = np.empty((len(targets), len(SHIFT_TYPES)))
        bar = tqdm(
            np.unique(target_tasks), desc="inner type folds", disable=not self.verbose, leave=False
        )
        for task in bar:
            train = ood_tasks != task
            if len(np.unique(true[train])) < 2:
                raise ValueError(
                    f"inner fold without task {task}: its OOD rollouts have a single shift "
                    "type, the type classifier needs two"
                )
            rows = ood[train]
            clf = None if cache is None else cache.get(rows.tobytes())
            if clf is None:
                clf = self._fit_inner_type_classifier(prep, rows)
                if cache is not None:
                    cache[rows.tobytes()] = clf
            held = target_tasks == task
            predicted[held] = type_probabilities(clf, prep.z0_rows(targets[held]))
        return predicted

    def _fit_inner_type_classifier(self, prep: PreparedRollouts, rows: np.ndarray) -> Pipeline:
        """The type classifier of an inner split, on the OOD rollouts ``rows`` (ascending
        indices; ``rows.tobytes()`` is its key in an inner cache)."""
        labels = type_indices(prep.categories[rows])
        return self._type_classifier(prep.z0_dim // 2).fit(prep.z0_rows(rows), labels)

    def _risk_layout(self, d_h: int) -> RiskLayout:
        return RiskLayout.from_params(
            self.features, self.action_groups, d_h, self.n_components, self.type_encoding
        )

    def _risk_training_set(self, prep: PreparedRollouts, pool: np.ndarray, types: np.ndarray):
        """The rollouts of ``pool`` (the risk predictor's training rollouts, see
        :meth:`_risk_pool`) that run past ``k_min``, and their types."""
        eligible = prep.lengths[pool] > self.k_min
        elig, elig_types = pool[eligible], types[eligible]
        what = "training" if self._risk_learns_in_distribution else "OOD training"
        if len(elig) == 0:
            raise ValueError(f"no {what} rollout runs past k_min = {self.k_min} actions")
        if len(np.unique(prep.failed[elig])) < 2:
            raise ValueError(
                f"the risk predictor needs failed and successful {what} rollouts longer "
                f"than k_min = {self.k_min}; all {len(elig)} have the same outcome"
            )
        return elig, elig_types

    def _fit_representation(
        self, prep, elig, consume: bool = False
    ) -> tuple[ColumnTransformer, RiskFeatures]:
        """``S_h`` and the PCA on the prepared prefixes: the pipeline's fitted first stage
        and the feature definition it implies.

        The rows of ``elig`` are copied once into one float64 matrix, which ``S_h`` and the
        PCA then standardise and centre in place (``copy=False`` while fitting, reset to
        the default ``True`` after, so the fitted pipeline never writes into its input);
        ``consume`` drops ``prep``'s rows as they are copied (see :class:`PcaRows`).
        """
        layout = self._risk_layout(prep.d_h)
        projection = None
        if layout.use_representation:
            if self._risk_learns_in_distribution and not prep.pca_in_distribution:
                raise ValueError(
                    "risk_rollouts='all' fits its PCA on the in-distribution rollouts too, "
                    "but these prepared rollouts have PCA rows for the OOD ones only; "
                    "prepare them with this model's prepare() (or prepare_variants)"
                )
            rows = prep.subset(self._aggregation)
            n_rows = int(rows.counts[elig].sum())
            if self.n_components > min(n_rows, prep.d_h):
                raise ValueError(
                    f"n_components = {self.n_components} exceeds what the representation fit "
                    f"allows: {n_rows} prefixes of dimension {prep.d_h}"
                )
            X_sub = rows.matrix(elig, HEAD_DIM, consume=consume)
            ct = layout.column_transformer(self.random_state, copy=False)
            ct.fit(X_sub)
            del X_sub
            copies = {"representation__scale__copy": True, "representation__pca__copy": True}
            ct.set_params(**copies)
            rep = ct.named_transformers_["representation"]
            rep.set_params(scale__copy=True, pca__copy=True)
            projection = RepresentationProjection.from_pipeline(rep)
        else:
            ct = layout.column_transformer(self.random_state)
            ct.fit(np.zeros((1, layout.input_dim)))
        return ct, RiskFeatures(self.k_min, layout, self._aggregation, projection)

    def _fit_risk_classifier(
        self,
        prep: PreparedRollouts,
        ct: ColumnTransformer,
        features: RiskFeatures,
        elig: np.ndarray,
        elig_types: np.ndarray,
        projected: dict[int, np.ndarray] | None = None,
    ) -> int:
        """``S_x`` and the classifier on every prefix; ``projected`` maps a rollout index to
        its :meth:`RiskFeatures.project_steps` when they were computed in bulk."""
        use_rep = features.layout.use_representation
        # Every prefix k_min .. T - 1 of every rollout, written into one preallocated matrix
        counts = prep.lengths[elig] - self.k_min
        ends = np.cumsum(counts)
        X = np.empty((int(ends[-1]), len(features.layout.names)))
        y = np.repeat(prep.failed[elig].astype(np.int64), counts)
        w = np.repeat(1.0 / counts, counts)
        type_rows = features.layout.type_rows(elig_types[:, :N_TYPES], elig_types[:, N_TYPES])
        pairs = zip(elig, type_rows, ends - counts, ends, strict=True)
        for i, t, lo, hi in tqdm(
            pairs, total=len(elig), desc="risk features", disable=not self.verbose, leave=False
        ):
            P = None
            if use_rep:
                if projected is not None:
                    P = projected[i]
                else:
                    P = features.project_steps(prep.rollouts[i].representations, prep.lengths[i])
            X[lo:hi] = features.from_projected_steps(t, prep.actions[i], P)[:-1]
        layout = features.layout
        scale, clf = fit_risk_classifier(
            X,
            y,
            w,
            C=self.C,
            tol=self.tol,
            max_iter=self.max_iter,
            overwrite=True,
            averaged_columns=[
                layout.columns_with_components(int(n)) for n in self.averaged_components
            ],
        )
        self.risk_pipeline_ = Pipeline([("features", ct), ("scale", scale), ("classifier", clf)])
        self.risk_params_ = RiskParameters.from_pipeline(
            self.risk_pipeline_,
            k_min=self.k_min,
            aggregation=self._aggregation,
            type_encoding=self.type_encoding,
        )
        return len(X)

    def _finish_fit(self, prep, idx, ood, n_prefixes, caught, start) -> None:
        self.d_model_ = prep.z0_dim // 2
        self.z0_dim_ = prep.z0_dim
        self.d_h_ = prep.d_h
        self.training_ranges_ = prep.training_ranges(idx)
        self.training_summary_ = self._summary(prep, idx, ood, n_prefixes, caught, start)

    def _summary(self, prep, idx, ood, n_prefixes, caught, start) -> dict:
        import sklearn

        ood_lengths = prep.lengths[ood]
        return {
            "n_rollouts": int(len(idx)),
            "n_ood": int(len(ood)),
            "tasks": sorted(int(t) for t in np.unique(prep.tasks[idx])),
            "categories": dict(Counter(str(c) for c in prep.categories[idx])),
            "ood_success": int(prep.success[ood].sum()),
            "ood_failure": int((~prep.success[ood]).sum()),
            "ood_length": {
                "min": int(ood_lengths.min()),
                "median": float(np.median(ood_lengths)),
                "max": int(ood_lengths.max()),
            },
            "risk_prefixes": int(n_prefixes),
            "risk_rollouts_skipped_short": int((ood_lengths <= self.k_min).sum()),
            # the rollouts the risk predictor learned from (risk_rollouts="all": ID ones too)
            "risk_rollouts_used": int(
                (prep.lengths[self._risk_pool(np.asarray(idx), ood)] > self.k_min).sum()
            ),
            "n_iter": {
                "ood_binary": int(np.max(self.ood_classifier_[-1].n_iter_)),
                "ood_type": int(np.max(self.type_classifier_[-1].n_iter_)),
                "risk": int(np.max(self.risk_pipeline_[-1].n_iter_)),
            },
            "warnings": caught,
            "fit_seconds": round(time.perf_counter() - start, 3),
            "sklearn_version": sklearn.__version__,
        }

    # -- prediction ----------------------------------------------------------------------

    def _check_fitted(self) -> None:
        if not hasattr(self, "risk_params_"):
            raise ValueError("this VLAScope is not fitted yet: call fit(rollouts) first")

    @property
    def d_model(self) -> int:
        """Half the ``z0`` length (the policy's hidden size)."""
        self._check_fitted()
        return self.d_model_

    @property
    def z0_dim(self) -> int:
        self._check_fitted()
        return self.z0_dim_

    @property
    def d_h(self) -> int:
        """Length of the per-step representation."""
        self._check_fitted()
        return self.d_h_

    def _check_z0_batch(self, Z0) -> np.ndarray:
        self._check_fitted()
        return check_z0_batch(Z0, self.z0_dim_, self.training_ranges_)

    def predict_ood(self, Z0) -> np.ndarray:
        """OOD scores ``d(z0)`` of an ``(n, 2 * d_model)`` batch."""
        return self.ood_classifier_.predict_proba(self._check_z0_batch(Z0))[:, 1]

    def predict_type_proba(self, Z0) -> np.ndarray:
        """``(n, 7)`` type probabilities in :data:`SHIFT_TYPES` order."""
        return type_probabilities(self.type_classifier_, self._check_z0_batch(Z0))

    def characterize(self, z0) -> Characterization:
        """Module 1 on one rollout's initial representation."""
        self._check_fitted()
        Z = check_z0(z0, self.z0_dim_, self.training_ranges_)[None]
        return Characterization.from_outputs(
            self.predict_ood(Z)[0],
            self.predict_type_proba(Z)[0],
            float(self.ood_threshold),
            self.type_gates_,
        )

    def session(self, ood_type: str | None, type_probs=None, ood_score=None) -> RiskSession:
        """A fresh streaming risk session for a rollout of predicted type ``ood_type``
        (``type_probs``, ``ood_score``: the characterization's probabilities and OOD score,
        which a model fitted with ``type_encoding="proba"`` or ``"joint"`` reads instead of
        the one-hot). ``ood_type`` may be the :class:`Characterization` itself."""
        self._check_fitted()
        return RiskSession(
            self.risk_params_, ood_type, self.training_ranges_, type_probs, ood_score
        )

    def predict_risk_features(self, X: np.ndarray) -> np.ndarray:
        """Failure probabilities of model-space rows, through the fitted ``S_x`` + classifier."""
        self._check_fitted()
        return self.risk_pipeline_[1:].predict_proba(X)[:, 1]

    def predict_risk(
        self, rollout: Rollout, ood_type: str | None = None, type_probs=None, ood_score=None
    ) -> np.ndarray:
        """Risks of a whole rollout at once: ``(T,)``, entry ``k - 1`` after ``k`` actions.

        NaN for ``k < k_min``. ``ood_type``, ``type_probs`` and ``ood_score`` default to
        the characterizer's outputs on ``rollout.z0``.
        """
        self._check_fitted()
        if ood_type is None and type_probs is None and ood_score is None:
            ood = self.characterize(rollout.z0)
            ood_type, type_probs, ood_score = ood.type, ood.type_probs, ood.score
        params = self.risk_params_
        type_row = params.layout.type_row(ood_type, type_probs, ood_score)
        out = np.full(rollout.T, np.nan)
        if rollout.T >= self.k_min:
            H = rollout.representations if params.layout.use_representation else None
            X = params.features.prefix_features(
                type_row, action_feature_prefixes(rollout.commands), H
            )
            out[self.k_min - 1 :] = self.predict_risk_features(X)
        return out

    def recompute_risk(
        self, ood_type: str | None, commands, representations, type_probs=None, ood_score=None
    ) -> float:
        """The paper's scorer: the risk at ``k = len(commands)``, recomputed from scratch.

        Forms the raw input (type block, action features over actions ``1..k``, aggregate
        of the representations ``k_min..k``) and runs the whole scikit-learn pipeline,
        including ``S_h`` and the PCA. Slow by design: the reference for the session.
        """
        self._check_fitted()
        params = self.risk_params_
        type_row = params.layout.type_row(ood_type, type_probs, ood_score)
        row = params.features.raw_row(type_row, commands, representations)
        return float(self.risk_pipeline_.predict_proba(row[None])[0, 1])

    # -- export ------------------------------------------------------------------------

    @property
    def manifest(self) -> dict:
        """The manifest :meth:`export` writes, without the file hashes."""
        from vlascope_gym.scoring.export import build_manifest

        self._check_fitted()
        return build_manifest(self)

    def export(
        self,
        path: str | Path,
        *,
        metadata: dict | None = None,
        alarm: dict | None = None,
        agent: dict | None = None,
    ) -> Path:
        """Write the ONNX bundle (see :func:`vlascope_gym.scoring.export.export_bundle`)."""
        from vlascope_gym.scoring.export import export_bundle

        self._check_fitted()
        return export_bundle(self, path, metadata=metadata, alarm=alarm, agent=agent)
