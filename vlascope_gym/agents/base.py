"""The agent protocol: what the monitor, the recorder and the scorers read from a policy.

:func:`read_step` is the one place where a wrapper learns which step the agent took:
``RiskMonitorWrapper`` and ``RolloutRecorder`` both call it before the env moves. It
checks where the step comes from (an :class:`AgentStep` or a dict sent as the action, or
a fresh ``agent.last_step``), never its numbers: the scorer's session validates those.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np


@dataclass
class AgentStep:
    """One decision of a VLA policy.

    Attributes:
        action: ``(7,)`` env action, robosuite OSC_POSE delta in [-1, 1], gripper -1 open /
            +1 close.
        command: ``(7,)`` decoded command ``[tx, ty, tz, rx, ry, rz, g]`` before any simulator
            transform (for OpenVLA the gripper is the raw bin centre, 1 = open). The action
            features are computed on this.
        representation: ``(d_h,)`` final-layer hidden state at the last prompt token.
        initial: ``(2 * d_model,)`` ``z0 = [mean image tokens, mean text tokens]``, present on
            the first ``act()`` after ``reset()`` only, else ``None``.
    """

    action: np.ndarray
    command: np.ndarray
    representation: np.ndarray
    initial: np.ndarray | None = None


STEP_KEYS = ("action", "command", "representation")
"""What a dict sent as the action must hold (``initial`` is optional)."""

_PROTOCOL = ("reset", "act", "last_step")


@runtime_checkable
class VLAAgent(Protocol):
    """A policy that exposes its decoded command and internal signals at every step.

    ``z0_dim`` and ``d_h`` are the lengths of :attr:`AgentStep.initial` and
    :attr:`AgentStep.representation`: the monitor compares them with a bundle's at
    construction, before any episode runs.
    """

    last_step: AgentStep | None
    z0_dim: int
    d_h: int

    def reset(self) -> None: ...

    def act(self, obs: dict[str, Any]) -> AgentStep: ...


def agent_dims(agent: Any, who: str) -> tuple[int | None, int | None]:
    """``(z0_dim, d_h)`` as ``agent`` declares them; a TypeError if it is no agent at all.

    An agent with ``reset``, ``act`` and ``last_step`` but no ``z0_dim`` / ``d_h`` (written
    before the protocol declared them) still works, with a DeprecationWarning: its
    dimensions are then checked at the first step only, and the missing ones are None.
    """
    missing = [name for name in _PROTOCOL if not hasattr(agent, name)]
    if missing:
        raise TypeError(
            f"{who}: agent must follow the VLAAgent protocol (reset(), act(obs) -> AgentStep, "
            f"last_step, z0_dim, d_h); {type(agent).__name__} has no {', '.join(missing)}"
        )
    dims = []
    for name in ("z0_dim", "d_h"):
        value = getattr(agent, name, None)
        if value is None:
            dims.append(None)
            continue
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise TypeError(
                f"{who}: {type(agent).__name__}.{name} is {value!r}, expected a positive int "
                f"(the length of AgentStep.{'initial' if name == 'z0_dim' else 'representation'})"
            )
        dims.append(int(value))
    names = ("z0_dim", "d_h")
    undeclared = [name for name, value in zip(names, dims, strict=True) if value is None]
    if undeclared:
        warnings.warn(
            f"{who}: {type(agent).__name__} declares no {' or '.join(undeclared)}; VLAAgent "
            f"agents declare their dimensions (z0_dim = len(AgentStep.initial), d_h = "
            f"len(AgentStep.representation)): add them as attributes. Until then they are "
            "checked at the first step only",
            DeprecationWarning,
            stacklevel=3,
        )
    return dims[0], dims[1]


def read_step(
    agent: Any, action: Any, *, previous: AgentStep | None = None, k: int = 1, who: str = "wrapper"
) -> AgentStep:
    """The agent step behind ``action``: the one step boundary of the wrappers.

    Args:
        agent: the policy whose ``last_step`` is read when ``action`` is a plain env action;
            may be None when every action is an :class:`AgentStep` or a dict.
        action: an :class:`AgentStep` (used as is), a dict with :data:`STEP_KEYS` and
            optionally ``initial`` (turned into one), or a plain env action.
        previous: the step this wrapper read last; the same object again means the agent
            did not act since (a RuntimeError).
        k: the number of the step being read (1 after a reset), for the messages.
        who: the caller's name, for the messages.

    Only where the step comes from is checked here; its arrays are the scorer's session's
    to validate (:meth:`~vlascope_gym.scoring.RiskSession.check`).

    Example:
        >>> import numpy as np
        >>> step = AgentStep(np.zeros(7), np.zeros(7), np.zeros(4))
        >>> read_step(None, step) is step
        True
        >>> read_step(None, {"action": 0, "command": 1, "representation": 2}).command
        1
        >>> read_step(None, np.zeros(7))  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        TypeError: wrapper: got a plain action (ndarray) and no agent: pass agent= ...
    """
    if isinstance(action, AgentStep):
        step = action
    elif isinstance(action, Mapping):
        missing = [key for key in STEP_KEYS if key not in action]
        if missing:
            raise ValueError(
                f"{who}: an action dict needs {', '.join(STEP_KEYS)} (and optionally "
                f"initial); this one lacks {', '.join(missing)}"
            )
        step = AgentStep(
            action["action"], action["command"], action["representation"], action.get("initial")
        )
    elif agent is None:
        raise TypeError(
            f"{who}: got a plain action ({type(action).__name__}) and no agent: pass agent= "
            "to the wrapper, or send the AgentStep (or a dict with action, command, "
            "representation, initial) as the action"
        )
    else:
        step = agent.last_step
        if not isinstance(step, AgentStep):
            raise RuntimeError(
                f"{who}: agent.last_step is {type(step).__name__} at step {k}; call "
                "agent.act(obs) before each env.step() (the agent produced no step)"
            )
    if step is previous:
        raise RuntimeError(
            f"{who}: agent.last_step did not change between steps {k - 1} and {k}; call "
            "agent.act(obs) once per env.step() and send its action"
        )
    return step


def agent_identity(agent: Any) -> dict[str, Any] | None:
    """What a bundle records of the agent whose rollouts trained it: ``agent.identity``.

    An identity is ``{"name": str, "version": int, "config": {...}}``: the name the agent
    factory takes, the version of its behaviour and embeddings, and every setting that
    changes what it computes (its encoders' seed and sizes, for the scripted agent). The
    *policy* seed is not part of it: it changes which guesses an agent makes, never how it
    embeds the world. None for an agent that declares no identity (the check is skipped).
    """
    identity = getattr(agent, "identity", None)
    return None if identity is None else dict(identity)


def identity_mismatch(recorded: Mapping[str, Any], identity: Mapping[str, Any]) -> list[str]:
    """How ``identity`` differs from the ``recorded`` one (empty when it matches).

    Only what ``recorded`` states is compared, so a bundle that records less (an older
    one) constrains less.
    """
    problems = []
    for key in ("name", "version"):
        if key in recorded and recorded[key] != identity.get(key):
            problems.append(f"{key} {identity.get(key)!r}, the bundle's {recorded[key]!r}")
    config = identity.get("config") or {}
    for key, value in (recorded.get("config") or {}).items():
        if config.get(key) != value:
            problems.append(f"{key} {config.get(key)!r}, the bundle's {value!r}")
    return problems
