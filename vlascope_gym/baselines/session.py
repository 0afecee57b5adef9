"""The streaming-session protocol every baseline follows, and its input checks.

A baseline session is the per-rollout streaming state of a fitted baseline, with the same
call pattern as the method's ``scorer.session(type).update(command, representation)``:
``model.session(...)`` receives at the rollout's start what that baseline conditions on
(ActProbe the instruction, the type-context logistic baseline the predicted type) and
``update`` is called once per executed action, in O(1) time and memory.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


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
