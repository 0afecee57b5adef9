"""The ID-only cosine 1-nearest-neighbour OOD detector (the paper's distance baseline)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from sklearn.base import BaseEstimator
from sklearn.metrics import roc_auc_score

from vlascope_gym.scoring import metrics
from vlascope_gym.scoring.rollout import Rollout
from vlascope_gym.taxonomy import IN_DISTRIBUTION


class CosineNearestNeighbourOOD(BaseEstimator):
    """OOD score ``1 - max_i cos(z0, z0_i)`` over the in-distribution training inputs.

    As in the paper: the reference set is the training tasks' in-distribution ``z0``
    vectors only (no OOD examples, unlike the supervised characterizer), each
    L2-normalised in the original ``2 * d_model``-dimensional space with no standardisation
    and no text weighting. Higher means more out of distribution; the score is in [0, 2].

    Args:
        chunk_size: inputs scored per matrix product (bounds memory at
            ``chunk_size * n_reference`` floats).

    Example:
        >>> import numpy as np
        >>> rng = np.random.default_rng(0)
        >>> ref = rng.normal(size=(50, 16)) + 3.0
        >>> det = CosineNearestNeighbourOOD().fit(ref)
        >>> near, far = ref[0] + 0.01, -ref[0]
        >>> bool(det.decision_function(np.stack([near, far]))[0] < 0.01)
        True
    """

    def __init__(self, chunk_size: int = 1024) -> None:
        self.chunk_size = chunk_size

    def fit(self, X, y=None) -> CosineNearestNeighbourOOD:
        """Store the L2-normalised reference inputs.

        Args:
            X: ``(n, D)`` in-distribution ``z0`` vectors, or a sequence of
                :class:`~vlascope_gym.scoring.Rollout` (its ``"id"`` rollouts are used).
        """
        if not isinstance(self.chunk_size, int) or self.chunk_size < 1:
            raise ValueError(f"chunk_size must be a positive integer, got {self.chunk_size!r}")
        if _is_rollouts(X):
            ids = [r for r in X if r.category == IN_DISTRIBUTION]
            if not ids:
                raise ValueError(
                    "CosineNearestNeighbourOOD.fit: none of the rollouts is in-distribution "
                    f"(category {IN_DISTRIBUTION!r}); the reference set needs ID inputs"
                )
            X = np.stack([r.z0 for r in ids])
        X = _check_matrix(X, "X")
        self.reference_ = _normalise(X)
        self.n_features_in_ = X.shape[1]
        return self

    def decision_function(self, X) -> np.ndarray:
        """``(n,)`` OOD scores of ``(n, D)`` inputs (or of rollouts' ``z0``)."""
        if not hasattr(self, "reference_"):
            raise RuntimeError("CosineNearestNeighbourOOD is not fitted; call fit(X) first")
        if _is_rollouts(X):
            X = np.stack([r.z0 for r in X])
        X = _check_matrix(X, "X")
        if X.shape[1] != self.n_features_in_:
            raise ValueError(
                f"X has {X.shape[1]} features, but the reference set has {self.n_features_in_}"
            )
        Xn = _normalise(X)
        out = np.empty(len(Xn))
        for start in range(0, len(Xn), self.chunk_size):
            sims = Xn[start : start + self.chunk_size] @ self.reference_.T
            out[start : start + self.chunk_size] = 1.0 - sims.max(axis=1)
        return out

    def ood_score(self, z0) -> float:
        """The OOD score of one ``(D,)`` input."""
        z0 = np.asarray(z0)
        if z0.ndim != 1:
            raise ValueError(f"z0 must be 1-D (D,), got shape {z0.shape}")
        return float(self.decision_function(z0[None])[0])


def cosine_nn_cross_validate(rollouts: Sequence[Rollout]) -> dict:
    """Leave-one-task-out evaluation of the cosine 1-NN detector on every initial input.

    For each task, the reference set is the in-distribution ``z0`` of the other tasks; the
    held-out task's inputs (ID and OOD) are scored. Returns the pooled ROC-AUC (OOD is the
    positive class; ``None`` when the pooled inputs hold one class only), the per-rollout
    scores and the reference-set size of each fold.
    """
    rollouts = list(rollouts)
    tasks = sorted({r.task_id for r in rollouts})
    if len(tasks) < 2:
        raise ValueError(
            f"leave-one-task-out needs rollouts from at least two tasks, got tasks {tasks}"
        )
    scores: dict[str, float] = {}
    n_reference: dict[int, int] = {}
    for task in tasks:
        train = [r for r in rollouts if r.task_id != task and r.category == IN_DISTRIBUTION]
        test = [r for r in rollouts if r.task_id == task]
        if not train:
            raise ValueError(f"fold holding out task {task}: the other tasks have no ID rollouts")
        det = CosineNearestNeighbourOOD().fit(train)
        n_reference[task] = len(train)
        for r, s in zip(test, det.decision_function(test), strict=True):
            scores[r.rollout_id] = float(s)
    y = np.array([r.is_ood for r in rollouts], dtype=int)
    s = np.array([scores[r.rollout_id] for r in rollouts])
    auc = float(roc_auc_score(y, s)) if 0 < y.sum() < len(y) else None
    return {"roc_auc": auc, "scores": scores, "n_reference": n_reference}


def cosine_nn_loto(z0: np.ndarray, tasks: np.ndarray, categories: np.ndarray) -> dict:
    """The ID-only cosine 1-NN detector, leave-one-task-out on every initial input.

    Per fold, the reference set is the other tasks' in-distribution ``z0``; the held-out
    task's inputs (in distribution and shifted) are scored. Pooled ROC-AUC, OOD positive.
    """
    is_id = categories == IN_DISTRIBUTION
    scores = np.empty(len(z0))
    n_reference = {}
    for task in np.unique(tasks):
        ref = z0[(tasks != task) & is_id]
        test = tasks == task
        if len(ref) == 0:
            note = f"undefined: only task {task} has in-distribution rollouts"
            return {"roc_auc": None, "n": int(len(z0)), "note": note}
        scores[test] = CosineNearestNeighbourOOD().fit(ref).decision_function(z0[test])
        n_reference[str(int(task))] = int(len(ref))
    return {
        "roc_auc": metrics.roc_auc((~is_id).astype(int), scores),
        "n": int(len(z0)),
        "n_reference": n_reference,
    }


def _is_rollouts(X) -> bool:
    return isinstance(X, Sequence) and len(X) > 0 and isinstance(X[0], Rollout)


def _check_matrix(X, name: str) -> np.ndarray:
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2 or X.shape[0] == 0:
        raise ValueError(f"{name} must be a non-empty (n, D) array, got shape {X.shape}")
    if not np.isfinite(X).all():
        raise ValueError(f"{name} contains NaN or inf")
    return X


def _normalise(X: np.ndarray) -> np.ndarray:
    norms = np.linalg.norm(X, axis=1, keepdims=True)
    # A zero vector has no direction; it is kept at zero (cosine 0 with everything).
    return X / np.where(norms > 0, norms, 1.0)
