"""Platt recalibration of the failure risk, fitted on held-out predictions and folded into
the risk classifier.

The risk classifier is fitted on the training tasks' prefixes, so on a new task it is
over-confident (on the built-in benchmark its held-out expected calibration error is about
0.25). :class:`PlattScaling` fits ``p' = sigmoid(a * logit(p) + b)`` on leave-one-task-out
predictions, every prefix of a rollout weighted ``1 / (T - k_min)`` as in training. Being
increasing in ``p`` it leaves the ranking of rollouts, hence every ROC-AUC computed on one
model's risks, unchanged; being affine in the logit it folds into the logistic regression
(:func:`fold_into`: the coefficients times ``a``, the intercept ``a * c + b``), so a bundle
carries it in its ordinary files and the streaming session needs nothing new.

Example:
    >>> import numpy as np
    >>> risks = np.array([0.9, 0.8, 0.95, 0.3, 0.99, 0.7])
    >>> failed = np.array([1, 0, 1, 0, 1, 0])
    >>> platt = PlattScaling().fit(risks, failed)
    >>> bool(platt.a_ > 0), np.all(np.diff(platt.transform([0.2, 0.5, 0.9])) > 0)
    (True, True)
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np
from sklearn.base import BaseEstimator
from sklearn.linear_model import LogisticRegression

_EPS = 1e-12


def _logit(p: np.ndarray) -> np.ndarray:
    p = np.clip(np.asarray(p, dtype=np.float64), _EPS, 1.0 - _EPS)
    return np.log(p) - np.log1p(-p)


class PlattScaling(BaseEstimator):
    """``sigmoid(a * logit(p) + b)`` fitted by weighted logistic regression on the logit.

    Args:
        C: inverse L2 strength on ``a`` (large: nearly unpenalised; the fit has two
            parameters and thousands of prefixes).
    """

    def __init__(self, C: float = 1e4) -> None:
        self.C = C

    def fit(self, risks, failed, sample_weight=None) -> PlattScaling:
        """Fit on risks in (0, 1) and their rollouts' outcomes (1 = failed)."""
        if not isinstance(self.C, (int, float)) or not self.C > 0 or not math.isfinite(self.C):
            raise ValueError(f"C must be a positive number, got {self.C!r}")
        r = np.asarray(risks, dtype=np.float64).ravel()
        y = np.asarray(failed).astype(np.int64).ravel()
        if len(r) != len(y) or not len(r):
            raise ValueError(
                f"risks and failed must have the same non-zero length, got {len(r)} and {len(y)}"
            )
        if not np.isfinite(r).all() or (r < 0).any() or (r > 1).any():
            raise ValueError("risks must be finite probabilities in [0, 1]")
        if len(np.unique(y)) < 2:
            raise ValueError("Platt scaling needs failed and successful rollouts")
        clf = LogisticRegression(C=self.C, solver="lbfgs", max_iter=1000)
        clf.fit(_logit(r)[:, None], y, sample_weight=sample_weight)
        self.a_, self.b_ = float(clf.coef_[0, 0]), float(clf.intercept_[0])
        if not self.a_ > 0:
            raise ValueError(
                f"the held-out risks do not rank failures above successes (slope {self.a_:.3g}): "
                "recalibrating would invert the risk; fit a better risk model first"
            )
        return self

    def transform(self, risks) -> np.ndarray:
        """Recalibrated risks (NaN stays NaN)."""
        if not hasattr(self, "a_"):
            raise ValueError("this PlattScaling is not fitted yet: call fit first")
        r = np.asarray(risks, dtype=np.float64)
        out = 1.0 / (1.0 + np.exp(-(self.a_ * _logit(r) + self.b_)))
        return np.where(np.isnan(r), np.nan, out)


def prefix_training_set(predictions: Sequence, k_min: int, last_step: int | None = None):
    """Every scored prefix ``k_min .. T-1`` (with ``last_step``, up to that step) of the
    shifted rollouts' held-out risks, with outcomes and the training weights (each
    rollout's prefixes together weigh 1)."""
    if last_step is not None and (
        isinstance(last_step, bool) or not isinstance(last_step, (int, np.integer))
    ):
        raise ValueError(f"last_step must be an integer step or None, got {last_step!r}")
    if last_step is not None and last_step < k_min:
        raise ValueError(f"last_step must be at least k_min = {k_min}, got {last_step}")
    R, Y, W = [], [], []
    for p in predictions:
        if not p.is_ood or p.risks is None or p.T <= k_min:
            continue
        end = p.T - 1 if last_step is None else min(p.T - 1, int(last_step))
        r = np.asarray(p.risks[k_min - 1 : end], dtype=np.float64)
        r = r[np.isfinite(r)]
        R.append(r)
        Y.append(np.full(len(r), p.label))
        W.append(np.full(len(r), 1.0 / max(len(r), 1)))
    if not R:
        raise ValueError(f"no shifted rollout with risks beyond k_min = {k_min}")
    return np.concatenate(R), np.concatenate(Y), np.concatenate(W)


def recalibrate_prediction(prediction, platt: PlattScaling):
    """A held-out prediction (``CVReport.predictions`` entry) with its risks through
    ``platt``; one without risks unchanged."""
    if prediction.risks is None:
        return prediction
    return dataclasses.replace(prediction, risks=platt.transform(prediction.risks))


def fit_platt(predictions: Sequence, k_min: int, last_step: int | None = None) -> PlattScaling:
    """:class:`PlattScaling` on held-out predictions (``CVReport.predictions``), on their
    prefixes up to ``last_step`` (None: every one).

    ``vlascope train --recalibrate`` and the report pass the last step of the alarm's
    window (60): the risk is read, and calibrated, where decisions are made. Fitted on
    every prefix instead, the map is dominated by the late prefixes of failures (a
    rollout that has failed for 150 steps is easy to call), whose logits need less
    shrinking than the early ones: on the built-in benchmark that left the step-30 ECE
    where it was or higher.
    """
    r, y, w = prefix_training_set(predictions, k_min, last_step)
    return PlattScaling().fit(r, y, sample_weight=w)


def fold_into(model, platt: PlattScaling):
    """Fold a fitted recalibration into a fitted :class:`VLAScope`'s risk classifier, in place.

    The classifier's logit ``c`` becomes ``a * c + b``; its streaming form is recomputed,
    so sessions, ``predict_risk`` and an exported bundle all give the recalibrated risk.
    Returns ``model``.
    """
    from vlascope_gym.scoring.risk import RiskParameters

    model._check_fitted()
    clf = model.risk_pipeline_.named_steps["classifier"]
    clf.coef_ = clf.coef_ * platt.a_
    clf.intercept_ = clf.intercept_ * platt.a_ + platt.b_
    model.risk_params_ = RiskParameters.from_pipeline(
        model.risk_pipeline_,
        k_min=model.k_min,
        aggregation=model.risk_params_.features.aggregation,
        type_encoding=model.risk_params_.layout.type_encoding,
    )
    model.recalibration_ = {"method": "platt", "a": platt.a_, "b": platt.b_}
    return model
