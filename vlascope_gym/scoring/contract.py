"""The scoring contract: what a scorer and its per-rollout sessions offer their callers.

:class:`ScorerLike` is what ``RiskMonitorWrapper`` (and the baselines' ``MethodScorer``)
rely on; :class:`~vlascope_gym.scoring.Scorer` (a loaded bundle) and a fitted
:class:`~vlascope_gym.scoring.VLAScope` both follow it, and so can a scorer of one's own.
:class:`SessionLike` is the streaming session ``scorer.session(ood_type, type_probs,
ood_score)`` returns (``type_probs``: the characterization's ``{type: p}``; ``ood_score``:
its ``d(z0)``; the monitor passes both through :func:`open_session`, and a scorer may ignore
them; one whose ``session`` does not take ``ood_score`` gets the first two only):
:meth:`check` validates a step without changing anything, :meth:`commit` adds it, and
``update`` is the two at once.

Two members are optional, read where they are used: ``alarm`` (a fitted
:class:`~vlascope_gym.scoring.conformal.ConformalThreshold` or None; a bundle's
``manifest["alarm"]``) and ``agent_record`` (the identity of the agent the scorer was
trained on, or None).

:func:`as_scorer` turns what a user passes (a bundle directory, ``"builtin"`` or a scorer
object) into a scorer, and :func:`check_agent` refuses an agent whose dimensions or
identity differ from the scorer's, with messages that say what to do.
"""

from __future__ import annotations

import functools
import inspect
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from vlascope_gym.scoring.characterizer import Characterization


@runtime_checkable
class SessionLike(Protocol):
    """Per-rollout streaming risk for one predicted shift type.

    ``step`` counts the accepted steps; ``check(command, representation)`` raises a
    ValueError for a step it refuses and changes nothing either way; ``commit(checked)``
    adds a checked step and returns its failure risk (NaN before ``k_min``);
    ``update(command, representation)`` is ``commit(check(...))``.
    """

    step: int
    k_min: int

    def check(self, command: Any, representation: Any = None) -> Any: ...

    def commit(self, checked: Any) -> float: ...

    def update(self, command: Any, representation: Any = None) -> float: ...


@runtime_checkable
class ScorerLike(Protocol):
    """A fitted VLA-Scope model: Module 1 on ``z0`` and a streaming session per rollout.

    ``z0_dim`` and ``d_h`` are the lengths of the agent's ``initial`` and
    ``representation``; ``k_min`` the first scored step.
    """

    k_min: int
    z0_dim: int
    d_h: int

    def characterize(self, z0: Any) -> Characterization: ...

    def session(
        self, ood_type: str | None, type_probs: Any = None, ood_score: Any = None
    ) -> SessionLike: ...


def as_scorer(scorer: Any, who: str = "RiskMonitorWrapper") -> ScorerLike:
    """A bundle path or ``"builtin"`` loaded; a :class:`ScorerLike` object as it is.

    A TypeError says what to pass instead of anything else; a bundle that fails to load
    raises its own error type, the message naming the bundle.
    """
    if isinstance(scorer, (str, Path)):
        from vlascope_gym.scoring.runtime import load

        try:
            return load(scorer)
        except (OSError, ValueError) as err:
            raise type(err)(
                f"{who}: the scorer bundle {str(scorer)!r} could not be loaded: {err}"
            ) from err
    if not isinstance(scorer, ScorerLike):
        missing = [
            name
            for name in ("characterize", "session", "k_min", "z0_dim", "d_h")
            if not hasattr(scorer, name)
        ]
        raise TypeError(
            f"{who}: scorer must be a bundle directory, 'builtin', a scoring.Scorer "
            f"(scoring.load(dir)) or a fitted scoring.VLAScope (any scoring.ScorerLike); "
            f"{type(scorer).__name__} has no {', '.join(missing)}"
        )
    return scorer


def check_agent(scorer: ScorerLike, agent: Any, who: str = "RiskMonitorWrapper") -> None:
    """Refuse ``agent`` if its declared dimensions or its identity differ from the scorer's.

    An agent that declares no dimensions is checked at its first step instead (a
    DeprecationWarning says so); an agent or a scorer without an identity is not
    compared.
    """
    # agents/ sits below scoring/, but its package imports the agents themselves: on use.
    from vlascope_gym.agents.base import agent_dims, agent_identity, identity_mismatch

    z0_dim, d_h = agent_dims(agent, who)
    for what, got, want in (
        ("z0", z0_dim, int(scorer.z0_dim)),
        ("representation", d_h, int(scorer.d_h)),
    ):
        if got is not None and got != want:
            raise ValueError(
                f"{who}: the agent's {what} has {got} dimensions, the scorer bundle expects "
                f"{want}: the bundle was trained on another policy; use a bundle trained on "
                "this agent's rollouts (vlascope collect + vlascope train)"
            )
    recorded = getattr(scorer, "agent_record", None)  # optional member (see the module)
    identity = agent_identity(agent)
    if not isinstance(recorded, dict) or identity is None:
        return
    problems = identity_mismatch(recorded, identity)
    if problems:
        raise ValueError(
            f"{who}: the scorer bundle was trained on another agent than this one (the agent "
            f"has {'; '.join(problems)}): its embeddings and actions are not what the bundle "
            f"learned, so its scores would mean nothing. Use the agent the bundle records "
            f"(manifest.json 'agent': {recorded}), or train a bundle on this agent's "
            f"rollouts (vlascope collect + vlascope train)"
        )


def characterize_initial(scorer: ScorerLike, z0: Any, who: str = "RiskMonitorWrapper"):
    """``scorer.characterize(z0)``, its ValueError naming the agent's ``initial``."""
    try:
        return scorer.characterize(z0)
    except ValueError as err:
        shape, want = np.shape(z0), (int(scorer.z0_dim),)
        if shape != want:
            raise ValueError(
                f"{who}: the agent's initial (z0) has shape {shape}, the scorer bundle expects "
                f"{want}: use a bundle trained on this agent's rollouts"
            ) from None
        raise ValueError(f"{who}: the agent's initial (z0) was refused: {err}") from None


def open_session(scorer: ScorerLike, ood: Characterization) -> SessionLike:
    """``scorer.session`` for a rollout characterized as ``ood``: its type, probabilities and
    OOD score. A scorer written for the earlier contract, whose ``session`` takes no
    ``ood_score``, gets ``(ood_type, type_probs)`` as before."""
    if _takes_ood_score(type(scorer)):
        return scorer.session(ood.type, type_probs=ood.type_probs, ood_score=ood.score)
    return scorer.session(ood.type, type_probs=ood.type_probs)


@functools.cache
def _takes_ood_score(cls: type) -> bool:
    try:
        params = inspect.signature(cls.session).parameters
    except (TypeError, ValueError):  # a builtin or an odd callable: keep the old call
        return False
    return "ood_score" in params or any(p.kind is p.VAR_KEYWORD for p in params.values())
