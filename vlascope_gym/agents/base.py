"""The agent protocol: what the monitor, the recorder and the scorers read from a policy."""

from __future__ import annotations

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
