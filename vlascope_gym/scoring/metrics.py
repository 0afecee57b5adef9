"""Evaluation metrics, from scikit-learn, with undefined values reported as ``None``.

A metric is undefined when its denominator class is absent: ROC-AUC with a single class,
TPR without positives, FPR without negatives, F1 without positives and without predicted
positives. Those come back as ``None``, never as a number.
"""

from __future__ import annotations

import numpy as np
from sklearn.metrics import accuracy_score, f1_score, recall_score, roc_auc_score


def _none_if_nan(x) -> float | None:
    x = float(x)
    return None if np.isnan(x) else x


def roc_auc(y: np.ndarray, score: np.ndarray) -> float | None:
    """ROC-AUC, or None when ``y`` holds a single class (or nothing)."""
    y = np.asarray(y)
    if len(np.unique(y)) < 2:
        return None
    return float(roc_auc_score(y, score))


def tpr(y: np.ndarray, pred: np.ndarray) -> float | None:
    """True-positive rate (recall of class 1), None without positives."""
    y = np.asarray(y)
    if not (y == 1).any():
        return None
    return float(recall_score(y, pred, pos_label=1, zero_division=np.nan))


def fpr(y: np.ndarray, pred: np.ndarray) -> float | None:
    """False-positive rate, ``1 - recall of class 0``; None without negatives."""
    y = np.asarray(y)
    if not (y == 0).any():
        return None
    return 1.0 - float(recall_score(y, pred, pos_label=0, zero_division=np.nan))


def f1(y: np.ndarray, pred: np.ndarray) -> float | None:
    """F1 of class 1; None when there are neither positives nor predicted positives."""
    y, pred = np.asarray(y), np.asarray(pred)
    if len(y) == 0 or not ((y == 1).any() or (pred == 1).any()):
        return None
    return _none_if_nan(f1_score(y, pred, pos_label=1, zero_division=np.nan))


def binary_report(y: np.ndarray, score: np.ndarray, pred: np.ndarray) -> dict:
    """``roc_auc``, ``tpr``, ``fpr``, ``f1`` of one binary decision."""
    y = np.asarray(y).astype(np.int64)
    pred = np.asarray(pred).astype(np.int64)
    return {
        "roc_auc": roc_auc(y, score),
        "tpr": tpr(y, pred),
        "fpr": fpr(y, pred),
        "f1": f1(y, pred),
    }


def type_report(true: list[str], pred: list[str], types: tuple[str, ...]) -> dict:
    """Accuracy, macro-F1 over the types present, and per-type accuracy (recall) and F1."""
    true, pred = np.asarray(true, dtype=object), np.asarray(pred, dtype=object)
    present = [t for t in types if (true == t).any()]
    if not present:
        return {"type_accuracy": None, "type_macro_f1": None, "per_type": {}}
    per_type = {}
    recalls = recall_score(true, pred, labels=present, average=None, zero_division=np.nan)
    f1s = f1_score(true, pred, labels=present, average=None, zero_division=0.0)
    for t, r, f in zip(present, recalls, f1s, strict=True):
        per_type[t] = {"type_accuracy": _none_if_nan(r), "type_f1": float(f)}
    return {
        "type_accuracy": float(accuracy_score(true, pred)),
        "type_macro_f1": float(
            f1_score(true, pred, labels=present, average="macro", zero_division=0.0)
        ),
        "per_type": per_type,
    }


def paired_bootstrap_auc(
    y: np.ndarray, scores: dict[str, np.ndarray], *, n_boot: int = 2000, seed: int = 0
) -> dict[str, tuple[float, float] | None]:
    """Percentile 95 % intervals of each scorer's ROC-AUC from one shared resampling.

    The same ``n_boot`` resamples of the rollouts (with replacement, seeded by ``seed``)
    serve every scorer, so the intervals are paired: a difference between two scorers
    is judged on the same draws (see :func:`paired_bootstrap_difference`). Resamples
    with a single class are redrawn. None for a scorer with non-finite scores or when
    ``y`` has one class.
    """
    y = np.asarray(y).astype(np.int64)
    draws = _bootstrap_indices(y, n_boot, seed)
    out: dict[str, tuple[float, float] | None] = {}
    for name, s in scores.items():
        s = np.asarray(s, dtype=np.float64)
        if draws is None or len(s) != len(y) or not np.isfinite(s).all():
            out[name] = None
            continue
        aucs = _auc_rows(y[draws], s[draws])
        out[name] = (float(np.percentile(aucs, 2.5)), float(np.percentile(aucs, 97.5)))
    return out


def paired_bootstrap_difference(
    y: np.ndarray, a: np.ndarray, b: np.ndarray, *, n_boot: int = 2000, seed: int = 0
) -> tuple[float, float] | None:
    """95 % interval of ``AUC(a) - AUC(b)`` over the same resamples of the rollouts."""
    y = np.asarray(y).astype(np.int64)
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    draws = _bootstrap_indices(y, n_boot, seed)
    if draws is None or not (np.isfinite(a).all() and np.isfinite(b).all()):
        return None
    diffs = _auc_rows(y[draws], a[draws]) - _auc_rows(y[draws], b[draws])
    return float(np.percentile(diffs, 2.5)), float(np.percentile(diffs, 97.5))


def _auc_rows(Y: np.ndarray, S: np.ndarray) -> np.ndarray:
    """ROC-AUC of every row at once (Mann-Whitney with average ranks for ties), equal to
    ``roc_auc_score`` row by row; every row must hold both classes."""
    from scipy.stats import rankdata

    ranks = rankdata(S, axis=1)
    n1 = Y.sum(axis=1)
    n0 = Y.shape[1] - n1
    return ((ranks * Y).sum(axis=1) - n1 * (n1 + 1) / 2) / (n1 * n0)


def _bootstrap_indices(y: np.ndarray, n_boot: int, seed: int) -> np.ndarray | None:
    """``(n_boot, n)`` resampled indices, each row with both classes (rows without are
    redrawn)."""
    if isinstance(n_boot, bool) or not isinstance(n_boot, int) or n_boot < 10:
        raise ValueError(f"n_boot must be an integer >= 10, got {n_boot!r}")
    if len(np.unique(y)) < 2:
        return None
    rng = np.random.default_rng(seed)
    draws = []
    while len(draws) < n_boot:
        d = rng.integers(0, len(y), len(y))
        if 0 < y[d].sum() < len(d):
            draws.append(d)
    return np.stack(draws)
