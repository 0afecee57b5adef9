"""Agents: the protocol, the OpenVLA adapter, the scripted stand-in and TinyVLA.

``OpenVLAAgent`` and ``TinyVLA`` need PyTorch and transformers (the ``vla`` extra); they are
imported on first access, so ``import vlascope_gym.agents`` works without them.
"""

from __future__ import annotations

import importlib
from typing import Any

from vlascope_gym.agents.base import AgentStep, VLAAgent
from vlascope_gym.agents.oracle import OracleAgent
from vlascope_gym.agents.scripted import ScriptedAgent

# name -> module, imported on first attribute access (these need torch + transformers).
_TORCH_EXPORTS = {
    "OpenVLAAgent": "vlascope_gym.agents.openvla",
    "TinyVLA": "vlascope_gym.agents.tinyvla",
}


def __getattr__(name: str) -> Any:
    if name in _TORCH_EXPORTS:
        try:
            module = importlib.import_module(_TORCH_EXPORTS[name])
        except ImportError as exc:
            if exc.name not in {"torch", "transformers", "tokenizers", "safetensors"}:
                raise
            raise ImportError(
                f"vlascope_gym.agents.{name} needs PyTorch and transformers ({exc.name} is "
                'missing): pip install "vlascope-gym[vla]"'
            ) from exc
        return getattr(module, name)
    raise AttributeError(f"module 'vlascope_gym.agents' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_TORCH_EXPORTS])


__all__ = ["AgentStep", "OpenVLAAgent", "OracleAgent", "ScriptedAgent", "TinyVLA", "VLAAgent"]
