"""How far from its training data a model accepts input: ``manifest["training_ranges"]``.

A linear model extrapolates without complaint, so one finite but absurd value (a command of
``1e20``, a representation of ``1e200``) would pin a running risk at 0 or 1 for the rest of
an episode, or overflow the running sums into NaN. Every input is therefore checked against
the ranges the model was fitted on, before it touches any state:

* each command element ``j`` must satisfy ``|c_j| <= BOUND_FACTOR * max(|min_j|, |max_j|)``
  over the training commands;
* every representation element, and every ``z0`` element, must lie within
  ``BOUND_FACTOR`` times the largest magnitude seen in training (one range per array: its
  elements share a scale).

``BOUND_FACTOR`` is 100: generous for real shifted input (the shifts of the built-in
benchmark stay within a few times the in-distribution range) and far below anything that
can overflow: ranges above :data:`MAX_RANGE` are refused at load, so an accepted element is
at most ``1e102`` and the sums of up to ``1e200`` steps, and their dot products with
finite weights, stay finite (the session also checks the dot product itself).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

BOUND_FACTOR = 100.0
MAX_RANGE = 1e100
COMMAND_DIM = 7


def _number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


@dataclass(frozen=True)
class TrainingRanges:
    """Elementwise command ranges and overall representation / ``z0`` ranges of a fit.

    Example:
        >>> r = TrainingRanges.from_dict({"command": {"min": [-1] * 7, "max": [1] * 7},
        ...     "representation": {"min": -2.0, "max": 3.0}, "z0": {"min": 0, "max": 1}})
        >>> r.representation_limit, r.check_representation(np.full(4, 299.0)) is None
        (300.0, True)
    """

    command_min: tuple[float, ...]
    command_max: tuple[float, ...]
    representation_min: float
    representation_max: float
    z0_min: float
    z0_max: float
    source: str = "measured on the training rollouts"

    # Cached: the session checks every step against them (recomputing cost 20 us a step).
    @cached_property
    def command_limits(self) -> np.ndarray:
        lo, hi = np.abs(self.command_min), np.abs(self.command_max)
        return BOUND_FACTOR * np.maximum(lo, hi)

    @cached_property
    def command_limit_values(self) -> tuple[float, ...]:
        """:attr:`command_limits` as Python floats: seven fast comparisons per step."""
        return tuple(self.command_limits.tolist())

    @cached_property
    def representation_limit(self) -> float:
        return BOUND_FACTOR * max(abs(self.representation_min), abs(self.representation_max))

    @cached_property
    def z0_limit(self) -> float:
        return BOUND_FACTOR * max(abs(self.z0_min), abs(self.z0_max))

    @classmethod
    def unbounded(cls) -> TrainingRanges:
        """No training ranges: only the bound below which nothing can overflow."""
        m = MAX_RANGE
        return cls((-m,) * COMMAND_DIM, (m,) * COMMAND_DIM, -m, m, -m, m, "none (overflow bound)")

    @classmethod
    def measure(cls, commands, representations, z0) -> TrainingRanges:
        """The ranges of training arrays: ``(n, 7)`` commands, any representations, z0."""
        c = np.asarray(commands, dtype=np.float64).reshape(-1, COMMAND_DIM)
        h = np.asarray(representations, dtype=np.float64)
        z = np.asarray(z0, dtype=np.float64)
        return cls(
            tuple(c.min(axis=0).tolist()),
            tuple(c.max(axis=0).tolist()),
            float(h.min()) if h.size else 0.0,
            float(h.max()) if h.size else 0.0,
            float(z.min()),
            float(z.max()),
        )

    def to_dict(self) -> dict:
        return {
            "source": self.source,
            "bound_factor": BOUND_FACTOR,
            "command": {"min": list(self.command_min), "max": list(self.command_max)},
            "representation": {"min": self.representation_min, "max": self.representation_max},
            "z0": {"min": self.z0_min, "max": self.z0_max},
        }

    @classmethod
    def from_dict(cls, d) -> TrainingRanges:
        """Parse and validate a manifest entry; a ValueError names the bad field."""
        if not isinstance(d, dict):
            raise ValueError(f"must be an object, got {type(d).__name__}")

        def pair(key: str, n: int | None):
            entry = d.get(key)
            if not isinstance(entry, dict):
                raise ValueError(f"{key!r} must be an object with 'min' and 'max'")
            lo, hi = entry.get("min"), entry.get("max")
            if n is None:
                lo, hi = [lo], [hi]
            for name, v in (("min", lo), ("max", hi)):
                if not isinstance(v, list) or len(v) != (n or 1) or not all(map(_number, v)):
                    what = f"a list of {n} finite numbers" if n else "a finite number"
                    raise ValueError(f"{key}.{name} is {v!r}, expected {what}")
                if any(abs(x) > MAX_RANGE for x in v):
                    raise ValueError(f"{key}.{name} is {v!r}, expected magnitudes <= {MAX_RANGE}")
            if any(a > b for a, b in zip(lo, hi, strict=True)):
                raise ValueError(f"{key}: min {lo} exceeds max {hi}")
            return (tuple(map(float, lo)), tuple(map(float, hi))) if n else (lo[0], hi[0])

        c_lo, c_hi = pair("command", COMMAND_DIM)
        h_lo, h_hi = pair("representation", None)
        z_lo, z_hi = pair("z0", None)
        source = d.get("source", cls.source)
        if not isinstance(source, str):
            raise ValueError(f"source is {source!r}, expected a string")
        return cls(c_lo, c_hi, float(h_lo), float(h_hi), float(z_lo), float(z_hi), source)

    # -- checks (None when the input is acceptable; messages name element and bound) ----

    def _outside(self, what: str, x: float, lo: float, hi: float, limit: float) -> ValueError:
        if self.command_max[0] >= MAX_RANGE:  # unbounded(): no training range is known
            why = "beyond that the running sums could overflow"
        else:
            why = f"{BOUND_FACTOR:g} x the largest magnitude the model was trained on"
        return ValueError(
            f"{what} is {x:.6g}, far outside the training range [{lo:.4g}, {hi:.4g}]: "
            f"expected |value| <= {limit:.4g} ({why})"
        )

    def check_command(self, c: list[float]) -> None:
        limits = self.command_limit_values
        for j, x in enumerate(c):
            if abs(x) > limits[j]:
                lo, hi = self.command_min[j], self.command_max[j]
                raise self._outside(f"command element {j}", x, lo, hi, limits[j])

    def check_representation(self, h: np.ndarray) -> None:
        lo, hi = self.representation_min, self.representation_max
        self._check_array("representation", h, self.representation_limit, lo, hi)

    def check_z0(self, z: np.ndarray) -> None:
        self._check_array("z0", z, self.z0_limit, self.z0_min, self.z0_max)

    def _check_array(self, name: str, x: np.ndarray, limit: float, lo: float, hi: float) -> None:
        # min/max propagate NaN, and the comparisons are False for NaN: two cheap reductions
        # catch non-finite and absurd elements alike.
        if not x.size or (-limit <= x.min() and x.max() <= limit):
            return
        flat = x.reshape(-1)
        bad = np.flatnonzero(~np.isfinite(flat))
        if len(bad):
            raise ValueError(f"{name} must be finite; element {bad[0]} is {flat[bad[0]]}")
        j = int(np.argmax(np.abs(flat)))
        raise self._outside(f"{name} element {j}", flat[j], lo, hi, limit)
