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

from vlascope_gym.scoring.features import ACTION_FEATURE_NAMES, ActionFeatureStream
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
    A rejected update (wrong shape, NaN or inf) raises a ValueError and changes nothing.

    Sessions are independent: create one per rollout with ``scorer.session(ood_type)``.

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

    def __init__(self, params: RiskParameters, ood_type: str | None) -> None:
        if ood_type is None:
            if params.layout.use_type:
                raise ValueError(
                    f"this risk model uses the shift type: pass one of {', '.join(SHIFT_TYPES)}"
                )
            type_index = 0
        else:
            type_index = SHIFT_TYPES.index(check_shift_type(ood_type))
        self.params = params
        self.type = ood_type
        self.k_min = params.k_min
        self.d_h = params.d_h
        self._offset = float(params.type_offsets[type_index]) - params.rep_offset
        self._w_sums = params.action_weights[:7].copy()
        self._w_pairs = params.action_weights[7:].copy()
        self._u = params.u
        self._needs_rep = params.layout.use_representation
        self._actions = ActionFeatureStream()
        self._reps = params.features.aggregation.stream(self.d_h)
        self.step = 0
        self.risk = math.nan
        self.logit = math.nan
        self._previous: SessionSnapshot | None = None

    def check_representation(self, representation) -> np.ndarray:
        """``representation`` as float64 ``(d_h,)``, or a ValueError naming the problem."""
        h = np.asarray(representation, dtype=np.float64)
        if h.shape != (self.d_h,):
            raise ValueError(
                f"representation must have shape ({self.d_h},) (the final-layer hidden state "
                f"at the last prompt token), got {h.shape}"
            )
        if not np.isfinite(h).all():
            bad = int(np.flatnonzero(~np.isfinite(h))[0])
            raise ValueError(f"representation must be finite; element {bad} is {h[bad]}")
        return h

    def update(self, command, representation=None) -> float:
        """Add step ``k = step + 1``; return its failure risk (NaN while ``k < k_min``).

        Args:
            command: ``(7,)`` decoded command ``[tx, ty, tz, rx, ry, rz, g]``.
            representation: ``(d_h,)`` hidden state; may be None before step ``k_min`` and
                for models that do not use the representation.
        """
        c = ActionFeatureStream.check_command(command)
        k = self.step + 1
        h = None
        if representation is not None:
            h = self.check_representation(representation)
        elif self._needs_rep and k >= self.k_min:
            raise ValueError(
                f"representation is required from step k_min = {self.k_min}: pass the "
                f"({self.d_h},) hidden state of step {k}"
            )
        if k > self.k_min:
            self._previous = self.snapshot()
        self._actions.push(c)
        self.step = k
        if k < self.k_min:
            return math.nan
        if self._needs_rep:
            self._reps.update(h)
        sums, pairs = self._actions.sums
        logit = self._offset + float(self._w_sums @ sums) / k
        logit += float(self._w_pairs @ pairs) / (k - 1)
        if self._needs_rep:
            logit += self._reps.dot(self._u)
        self.logit = logit
        self.risk = sigmoid(logit)
        return self.risk

    @property
    def action_features(self) -> np.ndarray:
        """The ``(14,)`` action features of the prefix so far."""
        return self._actions.features

    def snapshot(self) -> SessionSnapshot:
        """The current state, to compare a later step against in :meth:`contributions`."""
        rep = None
        if self._needs_rep and self._reps.n:
            rep = self._reps.value
        return SessionSnapshot(self.step, self.logit, self._actions.features, rep)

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
        ref = since if since is not None else self._previous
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
        cols = p.layout.action_columns
        beta_s = p.action_weights
        actions = {ACTION_FEATURE_NAMES[j]: float(beta_s[j] * (s_v[j] - s_u[j])) for j in cols}
        return RiskContributions(
            step_from=ref.step,
            step_to=self.step,
            logit_from=ref.logit,
            logit_to=self.logit,
            actions=actions,
            representation=p.rep_weights * (r_v - r_u),
        )
