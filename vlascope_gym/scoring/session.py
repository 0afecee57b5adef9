"""Per-rollout streaming risk state: ``session.update(command, representation)`` in O(1).

A :class:`RiskSession` keeps the running sums of the action features and of the
representation aggregate; each update adds one command and one ``d_h`` vector to them and
evaluates the folded logistic model (:class:`~vlascope_gym.scoring.risk.RiskParameters`):
one ``d_h`` dot product and a few 7-element ones, no ``32 x d_h`` projection. The
projection is only formed on demand, by :meth:`RiskSession.contributions`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vlascope_gym.scoring.bounds import TrainingRanges
from vlascope_gym.scoring.features import (
    ACTION_FEATURE_NAMES,
    ActionFeatureStream,
    features_from_sums,
)
from vlascope_gym.scoring.risk import RiskParameters
from vlascope_gym.taxonomy import SHIFT_TYPES, check_shift_type


def sigmoid(x: float) -> float:
    """The logistic function, without overflow for large ``|x|``."""
    if x >= 0:
        return 1.0 / (1.0 + math.exp(-x))
    e = math.exp(x)
    return e / (1.0 + e)


@dataclass(frozen=True)
class SessionSnapshot:
    """The state of a session after a scored step, for :meth:`RiskSession.contributions`."""

    step: int
    logit: float
    action_features: np.ndarray
    representation: np.ndarray | None


@dataclass(frozen=True)
class RiskContributions:
    """The paper's Eq. (logit_difference) between two scored steps of one rollout.

    ``logit_to - logit_from == sum(actions.values()) + representation.sum()`` (the type,
    the intercept and the preprocessing are fixed within a rollout).

    Attributes:
        step_from, step_to: the steps ``u`` and ``v``.
        logit_from, logit_to: ``l_u`` and ``l_v``.
        actions: ``w_j / sigma_j (s_vj - s_uj)`` for each action feature the model uses.
        representation: ``w_j / sigma_j (r_vj - r_uj)`` for each principal component.
    """

    step_from: int
    step_to: int
    logit_from: float
    logit_to: float
    actions: dict[str, float]
    representation: np.ndarray

    @property
    def action_total(self) -> float:
        return float(sum(self.actions.values()))

    @property
    def representation_total(self) -> float:
        return float(self.representation.sum())

    @property
    def total(self) -> float:
        return self.action_total + self.representation_total

    def to_dict(self) -> dict:
        return {
            "step_from": self.step_from,
            "step_to": self.step_to,
            "logit_from": self.logit_from,
            "logit_to": self.logit_to,
            "actions": dict(self.actions),
            "representation": self.representation.tolist(),
            "action_total": self.action_total,
            "representation_total": self.representation_total,
        }


class RiskSession:
    """Streaming failure risk of one rollout, for a fixed predicted shift type.

    Call :meth:`update` once per executed policy action, in order, with the decoded command
    and the representation of the forward pass that produced it. Steps count from 1; the
    return value is NaN while ``step < k_min`` and the failure probability afterwards.
    A rejected update (wrong shape, NaN or inf, or an element far outside the model's
    training range: see :mod:`vlascope_gym.scoring.bounds`) raises a ValueError and changes
    nothing, so the next valid update continues as if the rejected one had not been made.

    Per step: the action sums (7 + 7 floats), one ``d_h`` dot product ``u . h`` whose
    aggregate is the whole representation term of the logit, and one ``d_h`` addition to
    the aggregate itself (kept for :meth:`contributions`). Sessions are independent:
    create one per rollout with ``scorer.session(ood_type)``.

    Example:
        >>> from vlascope_gym import scoring
        >>> rollouts = scoring.make_synthetic_rollouts(n_tasks=3, n_id=4, n_ood=2,
        ...     d_model=8, d_h=16, budget=40, seed=0)
        >>> model = scoring.VLAScope(n_components=4).fit(rollouts)
        >>> r = rollouts[5]
        >>> session = model.session(model.characterize(r.z0).type)
        >>> risks = [session.update(c, h) for c, h in zip(r.commands, r.representations)]
        >>> bool(np.isnan(risks[8])), 0.0 <= risks[9] <= 1.0
        (True, True)
    """

    def __init__(
        self, params: RiskParameters, ood_type: str | None, ranges: TrainingRanges | None = None
    ) -> None:
        if ood_type is None:
            if params.layout.use_type:
                raise ValueError(
                    f"this risk model uses the shift type: pass one of {', '.join(SHIFT_TYPES)}"
                )
            type_index = 0
        else:
            type_index = SHIFT_TYPES.index(check_shift_type(ood_type))
        self.params = params
        # Without training ranges, only the bound below which no sum can overflow applies.
        self.ranges = ranges if ranges is not None else TrainingRanges.unbounded()
        self.type = ood_type
        self.k_min = params.k_min
        self.d_h = params.d_h
        self._offset = float(params.type_offsets[type_index]) - params.rep_offset
        self._w_sums = params.action_weights[:7].tolist()
        self._w_pairs = params.action_weights[7:].tolist()
        self._u = params.u
        self._needs_rep = params.layout.use_representation
        self._actions = ActionFeatureStream()
        aggregation = params.features.aggregation
        self._reps = aggregation.stream(self.d_h)
        self._score = aggregation.stream(1)  # the same aggregate of u . h_i
        self.step = 0
        self.risk = math.nan
        self.logit = math.nan
        self._previous: tuple | None = None  # (step, logit, action state) of the last step

    def check_representation(self, representation) -> tuple[np.ndarray, float]:
        """``(h, u . h)`` for a valid ``(d_h,)`` representation, else a ValueError.

        The elements are checked against the training range before the dot product, so
        an absurd one is named instead of overflowing it.
        """
        h = np.asarray(representation, dtype=np.float64)
        if h.shape != (self.d_h,):
            raise ValueError(
                f"representation must have shape ({self.d_h},) (the final-layer hidden state "
                f"at the last prompt token), got {h.shape}"
            )
        self.ranges.check_representation(h)
        d = float(self._u @ h)
        if not math.isfinite(d):
            bad = np.flatnonzero(~np.isfinite(h))
            if len(bad):
                raise ValueError(f"representation must be finite; element {bad[0]} is {h[bad[0]]}")
            raise ValueError("representation is too large: its weighted sum overflows")
        return h, d

    def check(self, command, representation=None) -> tuple[list[float], np.ndarray | None, float]:
        """Validate the next step's inputs without changing the session.

        Returns ``(command, h, u . h)`` as :meth:`update` uses them (``h`` None and the
        dot product NaN without a representation); a ValueError names what is wrong.
        """
        c = ActionFeatureStream.check_command(command)
        self.ranges.check_command(c)
        k = self.step + 1
        if representation is not None:
            h, d = self.check_representation(representation)
            return c, h, d
        if self._needs_rep and k >= self.k_min:
            raise ValueError(
                f"representation is required from step k_min = {self.k_min}: pass the "
                f"({self.d_h},) hidden state of step {k}"
            )
        return c, None, math.nan

    def update(self, command, representation=None) -> float:
        """Add step ``k = step + 1``; return its failure risk (NaN while ``k < k_min``).

        Args:
            command: ``(7,)`` decoded command ``[tx, ty, tz, rx, ry, rz, g]``.
            representation: ``(d_h,)`` hidden state; may be None before step ``k_min`` and
                for models that do not use the representation.
        """
        c, h, d = self.check(command, representation)
        k = self.step + 1
        actions = self._actions
        if k > self.k_min:
            self._previous = (self.step, self.logit, actions.state())
        actions.push(c)
        self.step = k
        if k < self.k_min:
            return math.nan
        sums, pairs, w_s, w_p = actions.sums, actions.pairs, self._w_sums, self._w_pairs
        logit = self._offset
        logit += sum([w_s[j] * sums[j] for j in range(7)]) / k
        logit += sum([w_p[j] * pairs[j] for j in range(7)]) / (k - 1)
        if self._needs_rep:
            self._reps.update(h)
            self._score.update(d)
            logit += float(self._score.total[0]) * self._score.scale
        self.logit = logit
        self.risk = sigmoid(logit)
        return self.risk

    @property
    def action_features(self) -> np.ndarray:
        """The ``(14,)`` action features of the prefix so far."""
        return self._actions.features

    def snapshot(self) -> SessionSnapshot:
        """The current state, to compare a later step against in :meth:`contributions`."""
        rep = self._reps.value if self._needs_rep and self._reps.n else None
        return SessionSnapshot(self.step, self.logit, self._actions.features, rep)

    def _previous_snapshot(self) -> SessionSnapshot | None:
        if self._previous is None:
            return None
        step, logit, state = self._previous
        rep = self._reps.previous_value if self._needs_rep else None
        return SessionSnapshot(step, logit, features_from_sums(*state), rep)

    def _model_space(self, snap: SessionSnapshot) -> tuple[np.ndarray, np.ndarray]:
        s = snap.action_features
        if not self._needs_rep:
            return s, np.zeros(0)
        return s, self.params.features.projection(snap.representation[None])[0]

    def feature_vector(self) -> np.ndarray:
        """The model-space features ``x_k`` of the current step (before ``S_x``)."""
        if self.step < self.k_min:
            raise ValueError(f"no features before step k_min = {self.k_min}")
        s, r = self._model_space(self.snapshot())
        type_index = SHIFT_TYPES.index(self.type) if self.type else None
        return self.params.layout.model_features(
            type_index, s[None], r[None] if self._needs_rep else None
        )[0]

    def contributions(self, since: SessionSnapshot | None = None) -> RiskContributions:
        """Decompose the logit change from an earlier scored step to the current one.

        Args:
            since: a :meth:`snapshot` taken at a scored step of this session; by default the
                previous step.
        """
        ref = since if since is not None else self._previous_snapshot()
        if self.step < self.k_min or ref is None:
            raise ValueError(
                f"contributions need two scored steps (k >= k_min = {self.k_min}); "
                f"this session is at step {self.step}"
            )
        if not self.k_min <= ref.step <= self.step:
            raise ValueError(
                f"since must be a snapshot of a scored step between {self.k_min} and "
                f"{self.step}, got step {ref.step}"
            )
        s_u, r_u = self._model_space(ref)
        s_v, r_v = self._model_space(self.snapshot())
        p = self.params
        beta_s = p.action_weights
        actions = {
            ACTION_FEATURE_NAMES[j]: float(beta_s[j] * (s_v[j] - s_u[j]))
            for j in p.layout.action_columns
        }
        return RiskContributions(
            step_from=ref.step,
            step_to=self.step,
            logit_from=ref.logit,
            logit_to=self.logit,
            actions=actions,
            representation=p.rep_weights * (r_v - r_u),
        )
