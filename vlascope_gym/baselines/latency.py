"""Scoring latency of a fitted baseline at fixed steps (CPU, warm, one rollout, in memory).

Two ways to score step ``k``, both from inputs already in memory (model loading, file
access, simulation and the policy's forward pass are excluded, as in the paper):

- ``"stream"``: the ``k``-th ``session.update`` after ``k - 1`` untimed ones, the way
  ``RiskMonitorWrapper`` runs a scorer; it stays flat in ``k``.
- ``"recompute"``: score the length-``k`` prefix from scratch (``predict_rollout``),
  the paper's protocol for its neural baselines ("recompute recurrent states"); it grows
  with ``k``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import time
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from vlascope_gym.baselines.session import MethodScorer  # noqa: F401  (its home; kept here)
from vlascope_gym.scoring.rollout import Rollout

MODES = ("stream", "recompute")


def session_for(model, rollout: Rollout, ood_type: str | None = None):
    """A fresh session of ``model`` for ``rollout`` (instruction and type passed along)."""
    return model.session(instruction=rollout.instruction, ood_type=ood_type)


def feed(session, rollout: Rollout, i: int) -> float:
    """Pass step ``i`` (0-based) of ``rollout`` to ``session``; returns its score."""
    action = None if rollout.actions is None else rollout.actions[i]
    return session.update(rollout.commands[i], rollout.representations[i], action=action)


def prefix(rollout: Rollout, k: int) -> Rollout:
    """The rollout cut after its first ``k`` actions."""
    return dataclasses.replace(
        rollout,
        commands=rollout.commands[:k],
        representations=rollout.representations[:k],
        actions=None if rollout.actions is None else rollout.actions[:k],
    )


def pick_cases(rollouts: Sequence[Rollout], n: int) -> list[Rollout]:
    """``n`` rollouts chosen by a fixed hash of their ids (reproducible, outcome-blind)."""
    ranked = sorted(rollouts, key=lambda r: hashlib.sha1(r.rollout_id.encode()).hexdigest())
    return ranked[:n]


def measure_latency(
    model,
    rollouts: Sequence[Rollout],
    steps: Sequence[int] = (30, 60),
    *,
    mode: str = "stream",
    warmup: int = 10,
    repeats: int = 10,
    ood_types: Mapping[str, str] | None = None,
) -> dict[int, dict]:
    """Median milliseconds to score step ``k`` of one rollout, for each ``k`` in ``steps``.

    For each step, every rollout still active there (``T > k``) gets ``warmup`` untimed
    calls and then ``repeats`` timed ones; the result is the median over all timed calls,
    with the 10th/90th percentiles and the counts (``None`` timings where no rollout
    reaches the step). ``ood_types`` maps rollout ids to the type a type-conditioned
    baseline receives. torch uses its current thread count (``torch.set_num_threads``).

    Returns:
        ``{k: {"mode", "median_ms", "p10_ms", "p90_ms", "n_rollouts", "n_calls"}}``.
    """
    return {
        k: summarise(
            latency_samples(
                model, rollouts, k, mode=mode, warmup=warmup, repeats=repeats, ood_types=ood_types
            ),
            mode,
            n_rollouts=sum(r.T > k for r in rollouts),
        )
        for k in steps
    }


def latency_samples(
    model,
    rollouts: Sequence[Rollout],
    k: int,
    *,
    mode: str = "stream",
    warmup: int = 10,
    repeats: int = 10,
    ood_types: Mapping[str, str] | None = None,
    clock: Callable[[], float] = time.perf_counter,
) -> list[float]:
    """The timed calls (seconds) behind :func:`measure_latency` for one step ``k``."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if warmup < 0 or repeats < 1:
        raise ValueError(f"need warmup >= 0 and repeats >= 1, got {warmup} and {repeats}")
    if k < 1:
        raise ValueError(f"steps are counted from 1, got {k}")
    types = dict(ood_types or {})
    timed = _time_stream if mode == "stream" else _time_recompute
    times: list[float] = []
    for r in rollouts:
        if r.T > k:
            times.extend(timed(model, r, k, types.get(r.rollout_id), warmup, repeats, clock))
    return times


def summarise(times: Sequence[float], mode: str, n_rollouts: int) -> dict:
    """Median and 10th/90th percentiles in milliseconds of timed calls in seconds."""
    ms = np.asarray(times, dtype=np.float64) * 1e3
    some = len(ms) > 0
    return {
        "mode": mode,
        "median_ms": float(np.median(ms)) if some else None,
        "p10_ms": float(np.percentile(ms, 10)) if some else None,
        "p90_ms": float(np.percentile(ms, 90)) if some else None,
        "n_rollouts": int(n_rollouts),
        "n_calls": len(ms),
    }


def _time_stream(model, r, k, ood_type, warmup, repeats, clock) -> list[float]:
    times = []
    for rep in range(warmup + repeats):
        session = session_for(model, r, ood_type)
        for i in range(k - 1):
            feed(session, r, i)
        t0 = clock()
        feed(session, r, k - 1)
        if rep >= warmup:
            times.append(clock() - t0)
    return times


def _time_recompute(model, r, k, ood_type, warmup, repeats, clock) -> list[float]:
    cut = prefix(r, k)
    times = []
    for rep in range(warmup + repeats):
        t0 = clock()
        model.predict_rollout(cut, ood_type=ood_type)[-1]
        if rep >= warmup:
            times.append(clock() - t0)
    return times
