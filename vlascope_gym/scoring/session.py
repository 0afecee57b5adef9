"""Per-rollout streaming risk state: ``session.update(command, representation)`` in O(1).

A :class:`RiskSession` keeps the running sums of the action features and of the
representation aggregate; each update adds one command and one ``d_h`` vector to them and
evaluates the folded logistic model (:class:`~vlascope_gym.scoring.risk.RiskParameters`):
one ``d_h`` dot product and a few 7-element ones, no ``32 x d_h`` projection. The
projection is only formed on demand, by :meth:`RiskSession.contributions`.

:meth:`RiskSession.check` validates a step without changing anything and
:meth:`RiskSession.commit` adds it (:meth:`RiskSession.skip` only counts it, for a rollout
no one scores): the session is where a step's inputs are checked.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg.blas import ddot, sdot

from vlascope_gym.scoring.bounds import TrainingRanges
from vlascope_gym.scoring.characterizer import Characterization
from vlascope_gym.scoring.features import (
    ACTION_FEATURE_NAMES,
    ActionFeatureStream,
    features_from_sums,
)
from vlascope_gym.scoring.risk import RiskParameters
from vlascope_gym.taxonomy import check_shift_type

# Native float32, the dtype a VLA's hidden state comes in: an identity test (a byte-swapped
# float32 is another dtype object, and goes the converting way).
_FLOAT32 = np.dtype(np.float32)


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


CheckedStep = tuple
"""What :meth:`RiskSession.check` returns and :meth:`RiskSession.commit` takes: opaque to
callers. It is ``(session, step, command, magnitudes, representation)``, the representation held by
reference (it must not change before the commit); a plain tuple, since a named one costs
more than a tenth of the update it serves."""


class RiskSession:
    """Streaming failure risk of one rollout, for a fixed predicted shift type.

    The type enters as the model was fitted to read it (``params.layout.type_encoding``):
    the one-hot of ``ood_type``, or the characterizer's ``type_probs`` (a model fitted
    with ``type_encoding="proba"`` refuses a session without them). Either way it is a
    constant of the rollout, folded into the logit's offset once, here. Passing the
    :class:`Characterization` itself (``scorer.session(scorer.characterize(z0))``) gives
    both and suits either model.

    Call :meth:`update` once per executed policy action, in order, with the decoded command
    and the representation of the forward pass that produced it. Steps count from 1; the
    return value is NaN while ``step < k_min`` and the failure probability afterwards.
    A rejected update (wrong shape, NaN or inf, or an element far outside the model's
    training range: see :mod:`vlascope_gym.scoring.bounds`) raises a ValueError and changes
    nothing, so the next valid update continues as if the rejected one had not been made.

    ``update`` is :meth:`check` then :meth:`commit`; a caller that must refuse a step
    before something else happens (``RiskMonitorWrapper`` before the env moves) calls the
    two itself, so the inputs are validated once, here and nowhere else.

    Per step: one pass over the seven command elements (range check, then the running
    sums and their weighted sums), ``h . h`` (which proves every element of ``h`` within
    the training range when it is small enough; the exact check runs only when it is
    not), one ``d_h`` addition to the aggregate and one ``d_h`` dot product ``u . agg``,
    the whole representation term of the logit. Float32 representations are read as they
    are, without a float64 copy. Sessions are independent: create one per rollout with
    ``scorer.session(ood_type, type_probs=...)``.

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
        >>> checked = session.check(r.commands[0], r.representations[0])  # changes nothing
        >>> session.step, 0.0 <= session.commit(checked) <= 1.0, session.step
        (40, True, 41)
    """

    def __init__(
        self,
        params: RiskParameters,
        ood_type: str | None,
        ranges: TrainingRanges | None = None,
        type_probs=None,
        ood_score=None,
    ) -> None:
        if isinstance(ood_type, Characterization):  # what characterize() returned, whole
            if type_probs is not None or ood_score is not None:
                raise ValueError(
                    "pass a Characterization or ood_type with type_probs and ood_score, not "
                    "both: the characterization already carries its probabilities and score"
                )
            ood_type, type_probs, ood_score = ood_type.type, ood_type.type_probs, ood_type.score
        if ood_type is not None:
            check_shift_type(ood_type)
        row = params.layout.type_row(ood_type, type_probs, ood_score)
        # Without a type every entry of type_offsets is the same base; with one, the one-hot
        # reads its entry (exactly) and probabilities mix them (they sum to 1).
        if row is None:
            type_offset = float(params.type_offsets[0])
        elif params.layout.type_encoding == "onehot":
            type_offset = float(params.type_offsets[int(row.argmax())])
        elif params.layout.type_encoding == "proba":
            type_offset = float(row @ params.type_offsets)
        else:  # "joint": the block sums to the OOD score, not to 1
            type_offset = params.type_base + float(row @ params.beta[: len(row)])
        self.params = params
        # Without training ranges, only the bound below which no sum can overflow applies.
        self.ranges = ranges if ranges is not None else TrainingRanges.unbounded()
        self.type = ood_type
        self.k_min = params.k_min
        self.d_h = params.d_h
        self._offset = type_offset - params.rep_offset
        self._w_sums = params.action_weights[:7].tolist()
        self._w_pairs = params.action_weights[7:].tolist()
        self._u = np.ascontiguousarray(params.u, dtype=np.float64)  # what ddot reads as is
        self._needs_rep = params.layout.use_representation
        # What the checks compare against, computed once (the ranges cache them per bundle).
        self._command_limits = self.ranges.command_limit_values
        self._h_shape = (self.d_h,)
        limit = self.ranges.representation_limit
        # h . h <= limit^2 proves |h_j| <= limit for every j; the margin covers the rounding
        # of a float32 dot product (relative error below d_h * 2^-24).
        self._h_square_limit = limit * limit * (1.0 - min(0.5, self.d_h * 2.0**-23))
        # The aggregate's elements stay below k * limit, so |u . agg| <= |u|_1 * k * limit:
        # with this bound the logit cannot overflow in any rollout of fewer than 1e20 steps.
        weight = float(np.abs(self._u).sum())
        if not weight * limit < 1e280:
            raise ValueError(
                f"the risk model's representation weights (sum |u| = {weight:.3g}) times the "
                f"representation bound {limit:.3g} could overflow the logit: the bundle's "
                "weights or training ranges are absurd; re-export it"
            )
        self._actions = ActionFeatureStream()
        self._dot_sums = 0.0  # the action weights times the running sums, kept as we go
        self._dot_pairs = 0.0
        self._reps = params.features.aggregation.stream(self.d_h)
        # What commit reads at every step, in one attribute (one lookup instead of eight).
        self._constants = (
            self.k_min,
            self._actions,
            self._w_sums,
            self._w_pairs,
            self._offset,
            self._needs_rep,
            self._reps,
            self._u,
        )
        self.step = 0
        self._skipped = False  # see skip()
        self.risk = math.nan
        self.logit = math.nan
        self._previous: tuple | None = None  # (step, logit, sums, pairs) of the last step

    # -- validation (the only place the monitor's inputs are checked) ----------------------

    def check(self, command, representation=None) -> CheckedStep:
        """Validate the next step's inputs without changing the session.

        Returns what :meth:`commit` takes; a ValueError names what is wrong (shape, NaN or
        inf, an element far outside the training range, a missing representation).
        """
        c, m, h = self._validate(command, representation)
        return (self, self.step, c, m, h)

    def _validate(self, command, representation) -> tuple:
        """:meth:`check`'s work: ``(command, magnitudes, representation)`` once valid."""
        # The hot path is inline (a float ndarray of the right shape); the rest is converted,
        # and every refusal is explained, in the methods below.
        if type(command) is np.ndarray and command.dtype.kind == "f" and command.shape == (7,):
            c = command.tolist()
        else:
            c = ActionFeatureStream.check_command(command)
        # Range and finiteness at once (abs(nan) <= x and abs(inf) <= x are False), written
        # out: a loop over the seven costs twice as much.
        # The magnitudes go on to commit, which adds them to the running sums.
        c0, c1, c2, c3, c4, c5, g = c
        m = m0, m1, m2, m3, m4, m5 = abs(c0), abs(c1), abs(c2), abs(c3), abs(c4), abs(c5)
        l0, l1, l2, l3, l4, l5, lg = self._command_limits
        if (
            not (m0 <= l0 and m1 <= l1 and m2 <= l2 and m3 <= l3 and m4 <= l4 and m5 <= l5)
            or not abs(g) <= lg
        ):
            self._refuse_command(c)
        h = representation
        if h is None:
            if self._needs_rep and self.step + 1 >= self.k_min:
                raise ValueError(
                    f"representation is required from step k_min = {self.k_min}: pass the "
                    f"({self.d_h},) hidden state of step {self.step + 1}"
                )
            return c, m, None
        # h . h (and u . aggregate in commit) through BLAS directly, the routines np.dot
        # calls for float32 and float64: np.dot's own overhead (0.5 us a call) is a tenth of
        # the update. A VLA's float32 hidden state is read as it is; anything else becomes
        # a native float64 array first (f2py would convert a byte-swapped one per call).
        if type(h) is np.ndarray and h.dtype is _FLOAT32 and h.shape == self._h_shape:
            hh = sdot(h, h)
        else:
            h = self._as_representation(h)
            hh = ddot(h, h)
        if not hh <= self._h_square_limit:  # False for NaN and inf too
            # The exact check names the bad element; a large but valid h passes it.
            self.ranges.check_representation(h)
        return c, m, h

    def _refuse_command(self, c: list[float]) -> None:
        if not all(map(math.isfinite, c)):
            raise ValueError(f"command must be finite, got {c}")
        self.ranges.check_command(c)

    def _as_representation(self, representation) -> np.ndarray:
        h = np.asarray(representation, dtype=np.float64)
        if h.shape != self._h_shape:
            raise ValueError(
                f"representation must have shape ({self.d_h},) (the final-layer hidden "
                f"state at the last prompt token), got {h.shape}"
            )
        return h

    def commit(self, checked: CheckedStep) -> float:
        """Add a step :meth:`check` accepted; return its failure risk (NaN before k_min).

        It cannot fail on the inputs: only a step checked by another session, or at
        another step of this one, is refused (a ValueError).
        """
        session, step, c, m, h = checked
        if session is not self or step != self.step or self._skipped:
            self._refuse_checked(session, step, "score it")
        return self._add(c, m, h)

    def _add(self, c: list[float], m: tuple, h) -> float:
        """:meth:`commit`'s work, on inputs :meth:`_validate` accepted at this step."""
        step = self.step
        k = step + 1
        k_min, actions, w_sums, w_pairs, offset, needs_rep, reps, u = self._constants
        if k > k_min:  # push_weighted replaces the lists: these stay as they are
            self._previous = (step, self.logit, actions.sums, actions.pairs)
        dot_s, dot_p = actions.push_weighted(c, m, w_sums, w_pairs)
        self._dot_sums = dot_sums = self._dot_sums + dot_s
        self._dot_pairs = dot_pairs = self._dot_pairs + dot_p
        self.step = k
        if k < k_min:
            return math.nan
        logit = offset + dot_sums / k + dot_pairs / (k - 1)
        if needs_rep:
            reps.update(h)
            logit += ddot(u, reps.total) * reps.scale  # both float64, contiguous
        self.logit = logit
        # sigmoid(logit), written in: a call is a hundredth of the update
        if logit >= 0.0:
            risk = 1.0 / (1.0 + math.exp(-logit))
        else:
            e = math.exp(logit)
            risk = e / (1.0 + e)
        self.risk = risk
        return risk

    def skip(self, checked: CheckedStep) -> float:
        """Count a step :meth:`check` accepted without scoring it; return NaN.

        For a rollout no one scores (``RiskMonitorWrapper`` when the OOD gate does not admit
        it): the session goes on validating each step as it would (a representation is still
        required from ``k_min``) at the cost of :meth:`check` alone. From the first skipped
        step on it scores nothing: :meth:`commit`, :meth:`update` and :meth:`contributions`
        raise a ValueError.
        """
        session, step = checked[0], checked[1]
        if session is not self or step != self.step:
            self._refuse_checked(session, step, "skip it")
        self.step = step + 1
        self._skipped = True
        return math.nan

    def _refuse_checked(self, session, step: int, what: str) -> None:
        if session is not self or step != self.step:
            raise ValueError(
                f"this step was checked at step {step + 1} of "
                f"{'another session' if session is not self else 'this session'}; this "
                f"session is at step {self.step + 1}: check it again"
            )
        raise ValueError(
            f"this session skipped a step (a rollout nobody scores: skip() counts steps "
            f"without scoring them), so it cannot {what}: open a new session to score a rollout"
        )

    def update(self, command, representation=None) -> float:
        """Add step ``k = step + 1``; return its failure risk (NaN while ``k < k_min``).

        Args:
            command: ``(7,)`` decoded command ``[tx, ty, tz, rx, ry, rz, g]``.
            representation: ``(d_h,)`` hidden state; may be None before step ``k_min`` and
                for models that do not use the representation.
        """
        # check() then commit() without the checked step's round trip (a twentieth of it)
        if self._skipped:
            self._refuse_checked(self, self.step, "score it")
        c, m, h = self._validate(command, representation)
        return self._add(c, m, h)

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
        step, logit, sums, pairs = self._previous
        rep = self._reps.previous_value if self._needs_rep else None
        return SessionSnapshot(step, logit, features_from_sums(step, sums, pairs), rep)

    def _model_space(self, snap: SessionSnapshot) -> tuple[np.ndarray, np.ndarray]:
        s = snap.action_features
        if not self._needs_rep:
            return s, np.zeros(0)
        return s, self.params.features.projection(snap.representation[None])[0]

    def contributions(self, since: SessionSnapshot | None = None) -> RiskContributions:
        """Decompose the logit change from an earlier scored step to the current one.

        Args:
            since: a :meth:`snapshot` taken at a scored step of this session; by default the
                previous step.
        """
        if self._skipped:
            self._refuse_checked(self, self.step, "decompose its risk")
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
