"""``FastStandardScaler``: scikit-learn's StandardScaler with a faster ``fit``.

The risk predictor standardises twice: ``S_h`` on the PCA-fitting prefixes (about
10,000 x 4,096 at the paper's scale, once per fitted model) and ``S_x`` on every training
prefix with its weight (about 190,000 x 53). scikit-learn's ``fit`` goes through a
NaN-aware incremental mean/variance update that costs several times more than two
vectorised passes over such dense, finite inputs; a cross-validated evaluation fits
hundreds of these. This class computes the same quantities (weighted mean, biased
weighted variance, near-constant features scaled by 1 by scikit-learn's own criterion)
directly and leaves everything else, ``transform`` included, to StandardScaler, so the
ONNX converter of StandardScaler applies unchanged (registered in
:mod:`vlascope_gym.scoring.export`). Inputs must be finite (the scoring core checks them
where they enter); ``partial_fit`` is StandardScaler's own.

Memory: ``fit`` holds one temporary of :data:`CHUNK_ROWS` rows, not of ``X``'s size (the
unweighted variance adds the squared deviations row block by row block, in the same order
as ``np.mean(..., axis=0)``, so the result is bit-identical); the weighted variance, a
matrix-vector product, takes one temporary of ``X``'s size (``S_x``'s input is narrow).
"""

from __future__ import annotations

import numpy as np
from sklearn.preprocessing import StandardScaler

CHUNK_ROWS = 1024


class FastStandardScaler(StandardScaler):
    """StandardScaler whose ``fit`` takes two NumPy passes (see the module docstring).

    Example:
        >>> import numpy as np
        >>> X = np.array([[0.0, 1.0], [2.0, 1.0], [4.0, 1.0]])
        >>> s = FastStandardScaler().fit(X, sample_weight=[1.0, 1.0, 2.0])
        >>> s.mean_.tolist(), s.var_.tolist(), s.scale_.tolist()
        ([2.5, 1.0], [2.75, 0.0], [1.6583123951777, 1.0])
    """

    def fit(self, X, y=None, sample_weight=None) -> FastStandardScaler:
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or len(X) == 0:
            raise ValueError(f"X must be a non-empty 2-D array, got shape {X.shape}")
        if sample_weight is None:
            mean = X.mean(axis=0)
            var = _sum_squared_deviations(X, mean) / len(X)
            seen = len(X)
        else:
            w = np.asarray(sample_weight, dtype=np.float64)
            if w.shape != (len(X),) or not (w >= 0).all() or not w.sum() > 0:
                raise ValueError(
                    f"sample_weight must be {len(X)} non-negative weights with a positive sum"
                )
            seen = float(w.sum())
            mean = (w @ X) / seen
            deviations = X - mean
            deviations **= 2
            var = (w @ deviations) / seen
            del deviations
        if not (np.isfinite(mean).all() and np.isfinite(var).all()):
            raise ValueError("X must be finite (no NaN or inf)")
        self.n_features_in_ = X.shape[1]
        self.n_samples_seen_ = seen
        self.mean_ = mean if self.with_mean or self.with_std else None
        self.var_ = var if self.with_std else None
        if self.with_std:
            # scikit-learn's near-constant test (on the variance, before the square root)
            eps = np.finfo(np.float64).eps
            constant = var <= seen * eps * var + (seen * mean * eps) ** 2
            scale = np.sqrt(var)
            scale[constant] = 1.0
            self.scale_ = scale
        else:
            self.scale_ = None
        return self


def _sum_squared_deviations(X: np.ndarray, mean: np.ndarray) -> np.ndarray:
    """``((X - mean) ** 2).sum(axis=0)`` with one block of rows in memory at a time.

    NumPy reduces axis 0 of a 2-D array row after row; each block is reduced with the
    running total as its first row, which keeps that order, hence the same bits.
    """
    total = np.zeros(X.shape[1])
    buf = np.empty((min(CHUNK_ROWS, len(X)) + 1, X.shape[1]))
    for start in range(0, len(X), CHUNK_ROWS):
        block = X[start : start + CHUNK_ROWS]
        part = buf[: len(block) + 1]
        part[0] = total
        np.subtract(block, mean, out=part[1:])
        np.square(part[1:], out=part[1:])
        total = part.sum(axis=0)
    return total
