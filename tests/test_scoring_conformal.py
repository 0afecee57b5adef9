"""The split-conformal alarm threshold: its coverage guarantee, its edge cases, its rates."""

import math

import numpy as np
import pytest

from vlascope_gym.scoring.conformal import (
    ConformalThreshold,
    calibrate_alarm,
    conformal_rank,
    cross_conformal_rates,
    running_max_risk,
)
from vlascope_gym.scoring.validation import RolloutPrediction


@pytest.mark.parametrize("n", [19, 48, 200])
def test_false_alarm_rate_is_at_most_alpha_on_exchangeable_data(n):
    # Calibration scores and a fresh score from one distribution: the fresh one exceeds
    # the threshold with probability 1 - ceil((n + 1)(1 - alpha)) / (n + 1), which is in
    # [alpha - 1 / (n + 1), alpha]. Checked over many independent draws.
    alpha, trials = 0.1, 2000
    rng = np.random.default_rng(n)
    exceed = 0
    for _ in range(trials):
        scores = rng.beta(2, 5, size=n + 1)
        alarm = ConformalThreshold(alpha, (10, 60)).fit(scores[:n])
        exceed += bool(alarm.alarms(scores[n:])[0])
    rate = exceed / trials
    expected = 1 - conformal_rank(n, alpha) / (n + 1)
    assert alpha - 1 / (n + 1) - 1e-12 <= expected <= alpha + 1e-12
    tolerance = 4 * math.sqrt(expected * (1 - expected) / trials)
    assert abs(rate - expected) < tolerance, (rate, expected)


def test_threshold_is_the_conformal_order_statistic():
    scores = np.arange(1, 100) / 100.0  # 0.01 .. 0.99, n = 99
    alarm = ConformalThreshold(0.1).fit(scores[::-1])
    assert alarm.n_ == 99 and alarm.threshold_ == pytest.approx(0.90)  # the 90th smallest
    assert conformal_rank(9, 0.1) == 9  # (9 + 1) * 0.9 = 9 exactly, not 10 by rounding
    assert conformal_rank(10, 0.1) == 10
    # ties: the strict comparison keeps every calibration score at the threshold quiet
    tied = ConformalThreshold(0.5).fit([0.3] * 10)
    assert not tied.alarms([0.3]).any() and tied.alarms([0.31]).all()


def test_too_few_scores_and_bad_arguments_raise_clearly():
    with pytest.raises(
        ValueError, match="too few for alpha = 0.1: split conformal needs at least 9"
    ):
        ConformalThreshold(0.1).fit(np.linspace(0, 1, 8))
    ConformalThreshold(0.1).fit(np.linspace(0, 1, 9))
    scores = np.linspace(0, 1, 20)
    with pytest.raises(ValueError, match=r"alpha must be in \(0, 1\)"):
        ConformalThreshold(1.5).fit(scores)  # a scikit-learn estimator: checked in fit
    with pytest.raises(ValueError, match="first <= last"):
        ConformalThreshold(0.1, (60, 10)).fit(scores)
    with pytest.raises(ValueError, match="finite"):
        ConformalThreshold(0.1).fit([0.1, np.nan] * 10)
    with pytest.raises(ValueError, match="not fitted"):
        ConformalThreshold(0.1).alarms([0.5])


def test_running_max_covers_the_scored_steps_in_the_range():
    risks = np.full(30, np.nan)
    risks[9:29] = np.linspace(0.1, 0.9, 20)  # scored k = 10 .. 29 (T = 30)
    assert running_max_risk(risks, 30, 10, 15) == pytest.approx(risks[14])
    assert running_max_risk(risks, 30, 10, 100) == pytest.approx(risks[28])  # ends at T - 1
    assert running_max_risk(risks, 30, 12, 12) == pytest.approx(risks[11])
    assert running_max_risk(risks, 30, 40, 60) == 0.0  # ended before the range: never alarms


def _prediction(task, success, risks, i):
    T = len(risks)
    return RolloutPrediction(
        rollout_id=f"r{i}",
        task_id=task,
        category="camera",
        level=3,
        success=success,
        T=T,
        ood_score=0.9,
        gate=True,
        predicted_type="camera",
        type_probs=np.full(7, 1 / 7),
        risks=np.asarray(risks, dtype=float),
    )


def test_calibration_and_held_out_rates_from_predictions():
    rng = np.random.default_rng(0)
    preds = []
    for i in range(300):
        task, success = i % 3, bool(i % 2)
        level = rng.uniform(0.0, 0.6) if success else rng.uniform(0.3, 1.0)
        r = np.full(80, np.nan)
        r[9:79] = level
        preds.append(_prediction(task, success, r, i))
    preds.append(
        RolloutPrediction(
            "id0", 0, "id", None, True, 50, 0.1, False, "camera", np.ones(7) / 7, None
        )
    )
    alarm = calibrate_alarm(preds, alpha=0.2, steps=(10, 60))
    assert alarm.n_ == 150  # the successes with risks; the in-distribution one is not scored
    succ = np.sort([p.risks[9] for p in preds if p.risks is not None and p.success])
    assert alarm.threshold_ == succ[conformal_rank(150, 0.2) - 1]
    rates = cross_conformal_rates(preds, alpha=0.2, steps=(10, 60))
    assert rates["n_success"] == 150 and rates["n_failure"] == 150
    assert set(rates["thresholds"]) == {"0", "1", "2"} and not rates["skipped"]
    assert rates["false_alarm_rate"] == rates["n_success_alarmed"] / 150
    assert rates["false_alarm_rate"] <= 0.2 + 0.08  # alpha, up to sampling noise
    assert rates["recall"] > 0.5
    entry = alarm.to_manifest()
    assert entry["method"] == "conformal" and entry["steps"] == [10, 60]
    assert entry["n"] == 150 and entry["alpha"] == 0.2 and entry["threshold"] == alarm.threshold_
