"""Aggregation of the execution-step representations ``h_i`` over a rollout.

The paper's predictor uses the cumulative mean of the representations from step ``k_min``
(10) through the current step ``k`` (Eq. cumulative_representation). The alternatives here
exist for the paper's comparison with a current-step predictor and for ablations:

* ``"cumulative"``: ``mean(h_kmin .. h_k)`` (the paper's choice);
* ``"current"``: ``h_k`` alone;
* ``"ema"``: exponential moving average ``e_k = a h_k + (1 - a) e_{k-1}``, ``e_kmin = h_kmin``;
* ``"window"``: mean of the last ``window`` representations, never reaching before ``k_min``.

Every aggregation is linear in the ``h_i``; training exploits that by aggregating the
32-dimensional projections instead of the 4096-dimensional vectors. Streams keep O(1)
state: a running sum (plus, for the window, a ring buffer of ``window`` vectors).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg.blas import daxpy
from scipy.signal import lfilter

AGGREGATIONS: tuple[str, ...] = ("cumulative", "current", "ema", "window")


def check_aggregation(kind: str, ema_alpha: float, window: int) -> None:
    """Raise a ValueError unless ``kind`` and its parameter are valid."""
    if kind not in AGGREGATIONS:
        raise ValueError(f"aggregation must be one of {', '.join(AGGREGATIONS)}, got {kind!r}")
    if kind == "ema" and not 0.0 < float(ema_alpha) <= 1.0:
        raise ValueError(f"ema_alpha must be in (0, 1], got {ema_alpha!r}")
    if kind == "window" and (int(window) != window or window < 1):
        raise ValueError(f"window must be a positive integer, got {window!r}")


def aggregate_prefixes(
    X: np.ndarray, kind: str = "cumulative", *, ema_alpha: float = 0.1, window: int = 10
) -> np.ndarray:
    """Aggregate a sequence at every prefix.

    Args:
        X: ``(n, d)`` representations (or their projections) of steps ``k_min`` ..
            ``k_min + n - 1``.
        kind: one of :data:`AGGREGATIONS`.

    Returns:
        ``(n, d)`` float64; row ``i`` is the aggregate at step ``k_min + i``.
    """
    check_aggregation(kind, ema_alpha, window)
    X = np.asarray(X, dtype=np.float64)
    if kind == "current" or len(X) == 0:
        return X.copy()
    if kind == "ema":
        a = float(ema_alpha)
        out, _ = lfilter([a], [1.0, a - 1.0], X, axis=0, zi=(1.0 - a) * X[:1])
        return out
    sums = np.cumsum(X, axis=0)
    counts = np.arange(1, len(X) + 1, dtype=np.float64)
    if kind == "window":
        w = int(window)
        sums[w:] = sums[w:] - sums[:-w]
        counts = np.minimum(counts, w)
    return sums / counts[:, None]


class RepresentationStream:
    """Streaming aggregate of representations: ``update(h)`` in O(1), ``value`` any time.

    The aggregate is ``total * scale``. Each update writes the new total into a second
    buffer and swaps the two, so the previous step's aggregate stays readable
    (:attr:`previous_value`) without a copy per step. ``dim = 1`` streams aggregate
    scalars (the session aggregates ``u . h`` that way).
    """

    kind = ""

    def __init__(self, dim: int) -> None:
        self.dim = int(dim)
        self.n = 0
        self.total = np.zeros(self.dim)
        self.scale = 0.0
        self._previous = np.zeros(self.dim)
        self._previous_scale = 0.0

    def _combine(self, old: np.ndarray, h, out: np.ndarray) -> float:
        """Write the new total into ``out``; return the new scale (``n`` not yet counted)."""
        raise NotImplementedError

    def update(self, h) -> None:
        """Add the representation of the next step (a checked ``(dim,)`` float array; a
        float32 one is read as it is, without a float64 copy)."""
        out = self._previous
        scale = self._combine(self.total, h, out)
        self._previous, self.total = self.total, out
        self._previous_scale, self.scale = self.scale, scale
        self.n += 1

    @property
    def value(self) -> np.ndarray:
        """The current aggregate (NaN before the first update)."""
        if self.n == 0:
            return np.full(self.dim, np.nan)
        return self.total * self.scale

    @property
    def previous_value(self) -> np.ndarray:
        """The aggregate before the last update (NaN before the second update)."""
        if self.n < 2:
            return np.full(self.dim, np.nan)
        return self._previous * self._previous_scale

    def snapshot(self) -> tuple[np.ndarray, float]:
        """``(total, scale)`` copied: ``total * scale`` is the current aggregate."""
        return self.total.copy(), self.scale


class CumulativeMean(RepresentationStream):
    """Mean of every representation seen, kept as a running sum (never recomputed).

    Example:
        >>> import numpy as np
        >>> s = CumulativeMean(2)
        >>> s.update(np.array([1.0, 0.0])); s.update(np.array([3.0, 2.0]))
        >>> s.value.tolist(), s.previous_value.tolist()
        ([2.0, 1.0], [1.0, 0.0])
    """

    kind = "cumulative"

    def _combine(self, old, h, out) -> float:
        np.add(old, h, out=out)
        return 1.0 / (self.n + 1)

    def update(self, h) -> None:
        # RepresentationStream.update with _combine written in: the session's default path.
        # The exact float64 copy of h, then one BLAS add: total + h bit for bit, and for a
        # float32 h a third faster than NumPy's mixed add, which casts through a buffer.
        out = self._previous
        np.copyto(out, h)
        if self.n:  # the first total is h itself (0 + h, exactly), read at step k_min
            out = daxpy(self.total, out)
        self._previous, self.total = self.total, out
        self._previous_scale, self.scale = self.scale, 1.0 / (self.n + 1)
        self.n += 1


class CurrentValue(RepresentationStream):
    """The latest representation only."""

    kind = "current"

    def _combine(self, old, h, out) -> float:
        np.copyto(out, h)
        return 1.0


class ExponentialMean(RepresentationStream):
    """Exponential moving average, started at the first representation."""

    kind = "ema"

    def __init__(self, dim: int, alpha: float) -> None:
        super().__init__(dim)
        check_aggregation("ema", alpha, 1)
        self.alpha = float(alpha)

    def _combine(self, old, h, out) -> float:
        if self.n == 0:
            np.copyto(out, h)
        else:
            np.multiply(old, 1.0 - self.alpha, out=out)
            out += self.alpha * np.asarray(h, dtype=np.float64)  # float32 x float stays float32
        return 1.0


class WindowMean(RepresentationStream):
    """Mean of the last ``window`` representations (a running sum and a ring buffer)."""

    kind = "window"

    def __init__(self, dim: int, window: int) -> None:
        super().__init__(dim)
        check_aggregation("window", 0.1, window)
        self.window = int(window)
        self._ring = np.zeros((self.window, self.dim))

    def _combine(self, old, h, out) -> float:
        slot = self.n % self.window
        np.add(old, h, out=out)
        if self.n >= self.window:
            out -= self._ring[slot]
        self._ring[slot] = h
        return 1.0 / min(self.n + 1, self.window)


def make_stream(
    kind: str, dim: int, *, ema_alpha: float = 0.1, window: int = 10
) -> RepresentationStream:
    """A fresh stream for aggregation ``kind``."""
    check_aggregation(kind, ema_alpha, window)
    if kind == "cumulative":
        return CumulativeMean(dim)
    if kind == "current":
        return CurrentValue(dim)
    if kind == "ema":
        return ExponentialMean(dim, ema_alpha)
    return WindowMean(dim, window)


@dataclass(frozen=True)
class Aggregation:
    """An aggregation and its parameter, as one value (``kind`` in :data:`AGGREGATIONS`)."""

    kind: str = "cumulative"
    ema_alpha: float = 0.1
    window: int = 10

    def __post_init__(self) -> None:
        check_aggregation(self.kind, self.ema_alpha, self.window)

    def prefixes(self, X: np.ndarray) -> np.ndarray:
        """:func:`aggregate_prefixes` with these settings."""
        return aggregate_prefixes(X, self.kind, ema_alpha=self.ema_alpha, window=self.window)

    def of(self, X: np.ndarray) -> np.ndarray:
        """The aggregate at the last row of ``X`` only, computed directly from its rows."""
        X = np.asarray(X)
        if self.kind == "cumulative":
            return X.mean(axis=0, dtype=np.float64)
        if self.kind == "current":
            return X[-1].astype(np.float64)
        if self.kind == "window":
            return X[-self.window :].mean(axis=0, dtype=np.float64)
        X = X.astype(np.float64)  # a float32 row times a Python float stays float32
        e = X[0]
        for x in X[1:]:
            e = self.ema_alpha * x + (1.0 - self.ema_alpha) * e
        return e

    def stream(self, dim: int) -> RepresentationStream:
        """A fresh streaming aggregate of ``dim``-vectors."""
        return make_stream(self.kind, dim, ema_alpha=self.ema_alpha, window=self.window)

    def to_dict(self) -> dict:
        return {"kind": self.kind, "ema_alpha": float(self.ema_alpha), "window": int(self.window)}
