"""Agents: the protocol, the factory, the OpenVLA adapter, the scripted stand-in and TinyVLA.

>>> from vlascope_gym import agents
>>> agents.available()
('scripted', 'oracle', 'openvla')
>>> agent = agents.make("scripted", seed=0)  # doctest: +SKIP

:func:`make` builds an agent by name (:mod:`vlascope_gym.agents.registry`). The agent
classes are imported on first access: ``ScriptedAgent`` and ``OracleAgent`` load the
simulator (robosuite), ``OpenVLAAgent`` and ``TinyVLA`` PyTorch and transformers (the
``vla`` extra), so ``import vlascope_gym.agents`` is light and works without them.
"""

from __future__ import annotations

from vlascope_gym import lazy
from vlascope_gym.agents.base import AgentStep, VLAAgent
from vlascope_gym.agents.registry import available, describe, make, register

# name -> module, imported on first attribute access.
_LAZY_EXPORTS = {
    "OracleAgent": "vlascope_gym.agents.oracle",
    "ScriptedAgent": "vlascope_gym.agents.scripted",
    "OpenVLAAgent": "vlascope_gym.agents.openvla",
    "TinyVLA": "vlascope_gym.agents.tinyvla",
}
_TORCH_MODULES = {"torch", "transformers", "tokenizers", "safetensors"}


def _torch_hint(name: str, exc: ImportError) -> None:
    if exc.name in _TORCH_MODULES:
        raise ImportError(
            f"vlascope_gym.agents.{name} needs PyTorch and transformers ({exc.name} is "
            'missing): pip install "vlascope-gym[vla]"'
        ) from exc


__getattr__, __dir__ = lazy.exports(__name__, _LAZY_EXPORTS, on_import_error=_torch_hint)


__all__ = [
    "AgentStep",
    "OpenVLAAgent",
    "OracleAgent",
    "ScriptedAgent",
    "TinyVLA",
    "VLAAgent",
    "available",
    "describe",
    "make",
    "register",
]
