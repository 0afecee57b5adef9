"""The logistic context baselines: the method's action features plus one kind of context.

The paper compares three shared logistic regressions with ``C`` selected from
{0.1, 1, 10}: actions alone, actions with the instruction embedding, and actions with the
predicted shift type (its "selected-C context comparison"). They are the method's risk
predictor without the cumulative representation, so they reuse its action features
(:mod:`vlascope_gym.scoring.features`) and its weighted classifier fit
(:func:`vlascope_gym.scoring.risk.fit_risk_classifier`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import KW_ONLY, dataclass

import numpy as np
from sklearn.base import BaseEstimator

from vlascope_gym.baselines.inputs import check_rollouts, check_vector
from vlascope_gym.baselines.text import DEFAULT_DIM, InstructionEncoder
from vlascope_gym.scoring.features import (
    N_ACTION_FEATURES,
    ActionFeatureStream,
    action_feature_prefixes,
)
from vlascope_gym.scoring.risk import fit_risk_classifier
from vlascope_gym.scoring.rollout import Rollout
from vlascope_gym.scoring.session import sigmoid
from vlascope_gym.taxonomy import SHIFT_TYPES, check_shift_type

CONTEXTS = (None, "instruction", "type")


# The parameters as dataclass fields: the generated __init__ stores them (scikit-learn's
# get_params reads them from its signature); equality and repr stay BaseEstimator's.
@dataclass(eq=False, repr=False)
class ContextLogistic(BaseEstimator):
    """A shared logistic regression on ``[action features (14), context]``.

    Trained like the method's risk predictor: every prefix ``k = k_min .. T-1`` of every
    rollout longer than ``k_min``, supervised by the rollout's outcome and weighted
    ``1 / (T - k_min)``; the inputs standardised with those weights; L2 logistic
    regression with L-BFGS (``tol``, ``max_iter``). Scores are NaN before step ``k_min``.

    Args:
        context: None (actions only), ``"instruction"`` (the 1,024-dimensional
            :class:`~vlascope_gym.baselines.text.InstructionEncoder` embedding, the one
            ActProbe uses) or ``"type"`` (one-hot shift type in ``SHIFT_TYPES`` order).
        C: inverse L2 strength (selected from {0.1, 1, 10} by the protocol).

    Example:
        >>> model = ContextLogistic("type", C=1.0).fit(rollouts, types=predicted)  # doctest: +SKIP
        >>> s = model.session(ood_type="camera")                               # doctest: +SKIP
        >>> risk = s.update(step.command, step.representation)                 # doctest: +SKIP
    """

    context: str | None = None
    C: float = 1.0
    _: KW_ONLY
    k_min: int = 10
    tol: float = 1e-4
    max_iter: int = 3000
    embedding_dim: int = DEFAULT_DIM

    def __post_init__(self) -> None:
        self._validate_params()

    def _validate_params(self) -> None:
        if self.context not in CONTEXTS:
            raise ValueError(f"context must be one of {CONTEXTS}, got {self.context!r}")
        if not (isinstance(self.C, int | float) and self.C > 0 and math.isfinite(self.C)):
            raise ValueError(f"C must be a positive number, got {self.C!r}")
        if not isinstance(self.k_min, int) or self.k_min < 2:
            raise ValueError(
                f"k_min must be an integer >= 2 (features need k >= 2), got {self.k_min!r}"
            )

    # -- context -----------------------------------------------------------------------

    @property
    def context_dim(self) -> int:
        return {None: 0, "instruction": self.embedding_dim, "type": len(SHIFT_TYPES)}[self.context]

    def _context_vector(self, instruction: str | None, ood_type: str | None) -> np.ndarray:
        if self.context == "instruction":
            if instruction is None:
                raise ValueError("this baseline conditions on the instruction: pass instruction=")
            return self.encoder_.encode(instruction).astype(np.float64)
        if self.context == "type":
            if ood_type is None:
                raise ValueError(
                    "this baseline conditions on the predicted OOD type: pass ood_type="
                )
            return np.eye(len(SHIFT_TYPES))[SHIFT_TYPES.index(check_shift_type(ood_type))]
        return np.zeros(0)

    # -- fitting and offline scoring ---------------------------------------------------

    def fit(self, rollouts: Sequence[Rollout], types: Sequence[str] | None = None):
        """Fit on ``rollouts``; ``types`` are the types the type context sees in training
        (the protocol passes predicted ones; None uses each rollout's recorded category)."""
        self._validate_params()
        rollouts = check_rollouts(rollouts)
        types = _types_for(rollouts, types)
        self.encoder_ = InstructionEncoder(dim=self.embedding_dim)
        X, y, w = [], [], []
        for r, t in zip(rollouts, types, strict=True):
            if r.T <= self.k_min:
                continue
            feats = action_feature_prefixes(r.commands)[self.k_min - 1 : r.T - 1]
            ctx = np.broadcast_to(
                self._context_vector(r.instruction, t), (len(feats), self.context_dim)
            )
            X.append(np.hstack([feats, ctx]))
            y.append(np.full(len(feats), int(r.failed)))
            w.append(np.full(len(feats), 1.0 / len(feats)))
        if not X or len(np.unique(np.concatenate(y))) < 2:
            raise ValueError(
                f"ContextLogistic needs failed and successful rollouts longer than k_min = "
                f"{self.k_min} actions"
            )
        self.scaler_, self.classifier_ = fit_risk_classifier(
            np.vstack(X),
            np.concatenate(y),
            np.concatenate(w),
            C=self.C,
            tol=self.tol,
            max_iter=self.max_iter,
        )
        # The standardiser folded into the linear map, for O(1) streaming:
        # logit = b + w . (x - mean) / scale = intercept_ + coef_ . x
        coef = self.classifier_.coef_[0] / self.scaler_.scale_
        self.coef_ = coef
        self.intercept_ = float(self.classifier_.intercept_[0] - coef @ self.scaler_.mean_)
        return self

    def _check_fitted(self) -> None:
        if not hasattr(self, "classifier_"):
            raise RuntimeError("ContextLogistic is not fitted; call fit(rollouts) first")

    def predict_rollout(self, rollout: Rollout, *, ood_type: str | None = None) -> np.ndarray:
        """``(T,)`` failure probabilities after each action (NaN before ``k_min``), from the
        fitted scikit-learn pipeline. ``ood_type`` defaults to the recorded category."""
        self._check_fitted()
        out = np.full(rollout.T, np.nan)
        if rollout.T < self.k_min:
            return out
        if self.context == "type" and ood_type is None:
            ood_type = rollout.category
        feats = action_feature_prefixes(rollout.commands)[self.k_min - 1 :]
        ctx = self._context_vector(rollout.instruction, ood_type)
        X = np.hstack([feats, np.broadcast_to(ctx, (len(feats), self.context_dim))])
        out[self.k_min - 1 :] = self.classifier_.predict_proba(self.scaler_.transform(X))[:, 1]
        return out

    def predict_rollouts(self, rollouts: Sequence[Rollout], *, ood_types=None) -> list:
        types = [None] * len(rollouts) if ood_types is None else list(ood_types)
        return [self.predict_rollout(r, ood_type=t) for r, t in zip(rollouts, types, strict=True)]

    def session(self, *, instruction: str | None = None, ood_type: str | None = None):
        """Streaming state for one rollout: the context is fixed here, at its start."""
        self._check_fitted()
        return ContextLogisticSession(self, self._context_vector(instruction, ood_type))


class ContextLogisticSession:
    """O(1) streaming scores: running action sums and a constant context offset."""

    def __init__(self, model: ContextLogistic, context: np.ndarray) -> None:
        self._model = model
        self._stream = ActionFeatureStream()
        self._offset = model.intercept_ + model.coef_[N_ACTION_FEATURES:] @ context
        self._coef = model.coef_[:N_ACTION_FEATURES]

    @property
    def step(self) -> int:
        """Number of accepted updates (executed actions seen)."""
        return self._stream.k

    def update(self, command, representation=None, action=None) -> float:
        c = check_vector(command, "command", 7)
        feats = self._stream.update(c)
        if self._stream.k < self._model.k_min:
            return math.nan
        return sigmoid(self._offset + float(self._coef @ feats))


def _types_for(rollouts: list[Rollout], types) -> list[str]:
    if types is None:
        return [r.category for r in rollouts]
    types = list(types)
    if len(types) != len(rollouts):
        raise ValueError(f"types has {len(types)} entries for {len(rollouts)} rollouts")
    return types
