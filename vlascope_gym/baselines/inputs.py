"""Input checks shared by the baselines (one place, so every error reads the same)."""

from __future__ import annotations

import numpy as np

from vlascope_gym.scoring.rollout import Rollout


def check_vector(value, name: str, dim: int, hint: str = "") -> np.ndarray:
    """``value`` as a finite float64 ``(dim,)`` vector, else a ValueError naming ``name``."""
    if value is None:
        raise ValueError(f"{name} is required: expected a ({dim},) array{hint}")
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (dim,):
        raise ValueError(f"{name} must have shape ({dim},), got {arr.shape}{hint}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or inf: {arr}")
    return arr


def check_rollouts(rollouts, name: str = "rollouts", *, both_outcomes: bool = True) -> list:
    """``rollouts`` as a non-empty list of Rollout records (with both outcomes, if asked)."""
    rollouts = list(rollouts)
    if not rollouts:
        raise ValueError(f"{name} is empty; pass a non-empty sequence of Rollout records")
    bad = [type(r).__name__ for r in rollouts if not isinstance(r, Rollout)]
    if bad:
        raise TypeError(f"{name} must hold scoring.Rollout records, got {bad[0]}")
    failed = {r.failed for r in rollouts}
    if both_outcomes and len(failed) < 2:
        only = "failures" if failed == {True} else "successes"
        raise ValueError(
            f"{name} holds only {only}; a failure predictor needs both outcomes to train"
        )
    return rollouts
