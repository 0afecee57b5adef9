"""The streaming-session protocol every baseline follows, and its input checks.

A baseline session is the per-rollout streaming state of a fitted baseline, with the same
call pattern as the method's ``scorer.session(type).update(command, representation)``:
``model.session(...)`` receives at the rollout's start what that baseline conditions on
(ActProbe the instruction, the type-context logistic baseline the predicted type) and
``update`` is called once per executed action, in O(1) time and memory.

:class:`MethodScorer` puts the method itself (any :class:`~vlascope_gym.scoring.ScorerLike`)
behind the same calls, so the baselines' harness times and scores it the same way.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from vlascope_gym.scoring.contract import ScorerLike, SessionLike


@runtime_checkable
class BaselineSession(Protocol):
    """Per-rollout streaming state of a fitted baseline.

    ``update(command, representation, action=None)`` takes the decoded ``(7,)`` command,
    the ``(d_h,)`` representation and, for baselines computed on env actions (ActProbe),
    the ``(7,)`` env action of the step just executed; it returns the baseline's risk
    score after ``k`` actions (NaN while the baseline does not score yet). A rejected
    update raises ValueError and leaves the session unchanged. ``step`` is the number of
    accepted updates (as the method's ``RiskSession.step``).
    """

    step: int

    def update(
        self,
        command: np.ndarray | None,
        representation: np.ndarray | None = None,
        action: np.ndarray | None = None,
    ) -> float: ...


class MethodScorer:
    """The method's fitted ``VLAScope`` or a loaded scorer behind the baselines' calls.

    ``session(instruction=, ood_type=)`` opens the method's session for the type, and its
    ``update`` ignores the env action, so :func:`~vlascope_gym.baselines.latency.
    measure_latency` times the method and the baselines the same way (the paper's table
    puts them side by side).

    Args:
        model: any :class:`~vlascope_gym.scoring.ScorerLike` (a TypeError otherwise).
    """

    def __init__(self, model: ScorerLike) -> None:
        if not isinstance(model, ScorerLike):
            raise TypeError(
                "MethodScorer needs a scorer (scoring.ScorerLike: a fitted VLAScope or "
                f"scoring.load(dir)); {type(model).__name__} is not one"
            )
        self.model = model

    def session(
        self,
        *,
        instruction: str | None = None,
        ood_type: str | None = None,
        type_probs=None,
        ood_score=None,
    ):
        return _MethodSession(
            self.model.session(ood_type, type_probs=type_probs, ood_score=ood_score)
        )


class _MethodSession:
    """A :class:`~vlascope_gym.scoring.SessionLike` that is also a :class:`BaselineSession`."""

    def __init__(self, inner: SessionLike) -> None:
        self._inner = inner
        self.k_min = inner.k_min

    @property
    def step(self) -> int:
        return self._inner.step

    def check(self, command: Any, representation: Any = None) -> Any:
        return self._inner.check(command, representation)

    def commit(self, checked: Any) -> float:
        return self._inner.commit(checked)

    def update(self, command, representation=None, action=None) -> float:
        return self._inner.update(command, representation)
