"""A split-conformal alarm threshold on the failure risk.

The alarm rule: a rollout raises an alarm at the first step ``k`` in ``[first, last]``
whose risk exceeds the threshold, ``p_k > threshold``. Its score is therefore the running
maximum of the risk over that range, ``m = max(p_k : first <= k <= min(last, T - 1))``
(the scored prefixes end at ``T - 1``), and it alarms iff ``m > threshold``.

Calibration (split conformal, with successes as the "normal" class): given the scores
``m_1 .. m_n`` of ``n`` successful rollouts that the risk model did not train on, the
threshold is the ``ceil((n + 1)(1 - alpha))``-th smallest of them, i.e. the
``ceil((n + 1)(1 - alpha)) / n`` empirical quantile. For a new successful rollout
exchangeable with the calibration ones, ``P(m > threshold) <= alpha``: at most a fraction
``alpha`` of successful rollouts ever raise an alarm in the step range, in expectation.

Choices the method leaves open, made here:

* A successful rollout that ends before ``first`` (no scored step in the range) can never
  alarm; its score is 0.0, so it still counts in ``n`` and the guarantee covers it.
* The comparison is strict (``>``), which is what makes the ``ceil`` rank valid with ties.
* ``ceil((n + 1)(1 - alpha)) > n`` means ``n`` is too small for ``alpha``; that raises
  (it needs ``n >= ceil(1 / alpha) - 1``, 9 rollouts for ``alpha = 0.1``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np
from sklearn.base import BaseEstimator

ALARM_METHOD = "conformal"


def running_max_risk(risks: np.ndarray, T: int, first: int, last: int) -> float:
    """The alarm score of one rollout: ``max p_k`` over ``first <= k <= min(last, T - 1)``.

    Args:
        risks: ``(T,)`` per-step risks, entry ``k - 1`` after ``k`` actions (NaN unscored).
        T: the rollout's length.

    Returns:
        The maximum, or 0.0 when no scored step falls in the range.
    """
    window = np.asarray(risks, dtype=np.float64)[first - 1 : min(last, T - 1)]
    window = window[np.isfinite(window)]
    return float(window.max()) if len(window) else 0.0


def conformal_rank(n: int, alpha: float) -> int:
    """``ceil((n + 1)(1 - alpha))``, the 1-based rank of the threshold among ``n`` scores."""
    # round() first: (n + 1) * (1 - alpha) lands a hair above an integer in floating point
    # for e.g. n = 9, alpha = 0.1, which ceil would push one rank too high.
    return math.ceil(round((n + 1) * (1.0 - alpha), 9))


def check_alpha(alpha) -> float:
    if isinstance(alpha, bool) or not isinstance(alpha, (int, float, np.floating)):
        raise ValueError(f"alpha must be a number in (0, 1), e.g. 0.1; got {alpha!r}")
    if not 0.0 < float(alpha) < 1.0:
        raise ValueError(f"alpha must be in (0, 1), e.g. 0.1; got {alpha!r}")
    return float(alpha)


def check_steps(steps, k_min: int = 1) -> tuple[int, int]:
    """Validate a step range ``(first, last)`` with ``k_min <= first <= last``."""
    try:
        first, last = (int(s) for s in steps)
    except (TypeError, ValueError):
        raise ValueError(f"steps must be two integers (first, last), got {steps!r}") from None
    if not k_min <= first <= last:
        raise ValueError(
            f"steps must satisfy k_min = {k_min} <= first <= last, got ({first}, {last})"
        )
    return first, last


def alarm_problems(alarm, k_min: int = 1, reach: int | None = None) -> list[str]:
    """What is wrong with a conformal alarm entry (``manifest["alarm"]``); empty if valid.

    ``reach``: the longest training rollout; an alarm whose first step lies beyond it
    could never fire.
    """
    if not isinstance(alarm, dict):
        return [f"it is a {type(alarm).__name__}, not an object"]
    problems = []
    if alarm.get("method") != ALARM_METHOD:
        problems.append(f"method is {alarm.get('method')!r}, expected {ALARM_METHOD!r}")

    def number(x) -> bool:
        return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)

    t = alarm.get("threshold")
    if not number(t) or not 0.0 <= t <= 1.0:
        problems.append(f"threshold is {t!r}, expected a number in [0, 1]")
    a = alarm.get("alpha")
    if not number(a) or not 0.0 < a < 1.0:
        problems.append(f"alpha is {a!r}, expected a number in (0, 1)")
    n = alarm.get("n")
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        problems.append(f"n is {n!r}, expected an int >= 1")
    s = alarm.get("steps")
    last = reach if reach is not None else math.inf
    if (
        not isinstance(s, (list, tuple))
        or len(s) != 2
        or any(isinstance(v, bool) or not isinstance(v, int) for v in s)
        or not k_min <= s[0] <= min(s[1], last)
    ):
        beyond = f" and first <= {reach} (the longest training rollout)" if reach else ""
        problems.append(
            f"steps is {s!r}, expected [first, last] with {k_min} <= first <= last{beyond}"
        )
    return problems


class ConformalThreshold(BaseEstimator):
    """Split-conformal threshold on the running-maximum risk of successful rollouts.

    A scikit-learn estimator: the parameters are stored as given and validated by
    :meth:`fit`; :meth:`from_manifest` rebuilds a fitted one from a bundle's ``"alarm"``
    entry (what :meth:`to_manifest` wrote), refusing an entry that is not one.

    Args:
        alpha: the tolerated fraction of successful rollouts that ever alarm.
        steps: ``(first, last)``, the steps in which the alarm may fire.

    Attributes (after :meth:`fit`):
        threshold_: alarm when the risk exceeds it.
        n_: the number of calibration scores.
        steps_: ``(first, last)`` as validated ints.

    Example:
        >>> import numpy as np
        >>> rng = np.random.default_rng(0)
        >>> alarm = ConformalThreshold(alpha=0.1, steps=(10, 60)).fit(rng.uniform(size=99))
        >>> alarm.n_, round(alarm.threshold_, 3)      # the 90th of the 99 sorted scores
        (99, 0.942)
        >>> bool(alarm.alarms(np.array([0.95, 0.2]))[0])
        True
        >>> ConformalThreshold.from_manifest(alarm.to_manifest()).threshold_ == alarm.threshold_
        True
    """

    def __init__(self, alpha: float = 0.1, steps: tuple[int, int] = (10, 60)) -> None:
        self.alpha = alpha
        self.steps = steps

    def fit(self, scores: Iterable[float]) -> ConformalThreshold:
        """Calibrate on the running-maximum risks of successful held-out rollouts."""
        alpha = check_alpha(self.alpha)
        steps = check_steps(self.steps)
        s = np.sort(np.asarray(list(scores), dtype=np.float64))
        if s.ndim != 1 or not np.isfinite(s).all():
            raise ValueError("scores must be a 1-D sequence of finite risks")
        n = len(s)
        rank = conformal_rank(n, alpha)
        if rank > n:
            need = math.ceil(1.0 / alpha) - 1
            raise ValueError(
                f"{n} successful calibration rollouts are too few for alpha = {alpha}: "
                f"split conformal needs at least {need}; collect more or raise alpha"
            )
        self.threshold_ = float(s[rank - 1])
        self.n_ = n
        self.steps_ = steps
        return self

    @classmethod
    def from_manifest(
        cls, entry, *, k_min: int = 1, reach: int | None = None, where: str = "the bundle"
    ) -> ConformalThreshold:
        """The fitted threshold a bundle's ``manifest["alarm"]`` entry describes.

        Args:
            entry: the entry (``None`` when the manifest has none).
            k_min: the bundle's first scored step: the alarm may not start before it.
            reach: the longest training rollout, when known: an alarm that starts after it
                could never fire.
            where: names the bundle in the messages.

        A ValueError says what is missing or wrong: no entry at all (with what to run to
        get one), or each bad field with what was expected.
        """
        if entry is None:
            raise ValueError(
                f"{where} has no conformal alarm threshold (manifest.json has no 'alarm' "
                "entry): fit one with `vlascope train DATA --out MODELS`, or pass "
                "alarm=<a risk threshold in [0, 1]>, or alarm=None"
            )
        problems = alarm_problems(entry, k_min, reach)
        if problems:
            raise ValueError(f"{where}: manifest.json 'alarm' is invalid: " + "; ".join(problems))
        alarm = cls(float(entry["alpha"]), tuple(entry["steps"]))
        alarm.threshold_ = float(entry["threshold"])
        alarm.n_ = int(entry["n"])
        alarm.steps_ = check_steps(alarm.steps, k_min)
        return alarm

    def _check_fitted(self) -> None:
        if not hasattr(self, "threshold_"):
            raise ValueError("this ConformalThreshold is not fitted yet: call fit(scores) first")

    def alarms(self, scores) -> np.ndarray:
        """Which rollouts, given their running-maximum risks, raise an alarm."""
        self._check_fitted()
        return np.asarray(scores, dtype=np.float64) > self.threshold_

    def to_manifest(self) -> dict:
        """The bundle manifest's ``"alarm"`` entry (read back by :meth:`from_manifest`)."""
        self._check_fitted()
        return {
            "method": ALARM_METHOD,
            "threshold": self.threshold_,
            "alpha": float(self.alpha),
            "n": self.n_,
            "steps": list(self.steps_),
            "rule": "alarm at the first step k in [steps[0], steps[1]] with failure_risk > "
            "threshold",
        }


def alarm_scores(predictions: Sequence, first: int, last: int) -> np.ndarray:
    """Running-maximum risks of :class:`~vlascope_gym.scoring.RolloutPrediction` records."""
    return np.array([running_max_risk(p.risks, p.T, first, last) for p in predictions])


def calibrate_alarm(
    predictions: Sequence, *, alpha: float = 0.1, steps: tuple[int, int] = (10, 60)
) -> ConformalThreshold:
    """The conformal threshold from pooled held-out predictions (``CVReport.predictions``).

    Calibrates on the successful rollouts that have risks (the OOD ones, which the risk
    predictor is evaluated on), each scored by a model that did not train on its task.
    """
    preds = [p for p in predictions if p.risks is not None and p.success]
    first, last = check_steps(steps)
    return ConformalThreshold(alpha, (first, last)).fit(alarm_scores(preds, first, last))


def cross_conformal_rates(predictions: Sequence, *, alpha: float, steps: tuple[int, int]) -> dict:
    """Held-out false-alarm rate and recall of the conformal alarm, one task at a time.

    For each task, the threshold is calibrated on the other tasks' successful rollouts and
    applied to this task's rollouts; the counts are pooled over tasks. ``predictions``
    are the pooled leave-one-task-out predictions of scored (OOD) rollouts.

    Returns:
        ``false_alarm_rate`` (successes alarmed / successes), ``recall`` (failures
        alarmed / failures), the counts, and each task's threshold; a task whose
        calibration set is too small for ``alpha`` is skipped and named in ``skipped``.
    """
    alpha = check_alpha(alpha)
    first, last = check_steps(steps)
    preds = [p for p in predictions if p.risks is not None]
    scores = alarm_scores(preds, first, last)
    success = np.array([p.success for p in preds], dtype=bool)
    tasks = np.array([p.task_id for p in preds])
    counts = {"n_success": 0, "n_success_alarmed": 0, "n_failure": 0, "n_failure_alarmed": 0}
    thresholds, skipped = {}, []
    for task in np.unique(tasks):
        held = tasks == task
        calib = scores[~held & success]
        try:
            alarm = ConformalThreshold(alpha, (first, last)).fit(calib)
        except ValueError as err:
            skipped.append({"task_id": int(task), "reason": str(err)})
            continue
        thresholds[int(task)] = alarm.threshold_
        fired = alarm.alarms(scores[held])
        counts["n_success"] += int((success[held]).sum())
        counts["n_success_alarmed"] += int((fired & success[held]).sum())
        counts["n_failure"] += int((~success[held]).sum())
        counts["n_failure_alarmed"] += int((fired & ~success[held]).sum())
    return {
        "alpha": alpha,
        "steps": [first, last],
        "false_alarm_rate": _ratio(counts["n_success_alarmed"], counts["n_success"]),
        "recall": _ratio(counts["n_failure_alarmed"], counts["n_failure"]),
        **counts,
        "thresholds": {str(t): v for t, v in thresholds.items()},
        "skipped": skipped,
    }


def _ratio(a: int, b: int) -> float | None:
    return a / b if b else None
