"""The agent protocol: what the monitor, the recorder and the scorers read from a policy."""

from __future__ import annotations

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


@runtime_checkable
class VLAAgent(Protocol):
    """A policy that exposes its decoded command and internal signals at every step."""

    last_step: AgentStep | None

    def reset(self) -> None: ...

    def act(self, obs: dict[str, Any]) -> AgentStep: ...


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
