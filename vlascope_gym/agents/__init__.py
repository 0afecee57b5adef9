"""Agents: the protocol, the OpenVLA adapter, the scripted stand-in and TinyVLA."""

from vlascope_gym.agents.base import AgentStep, VLAAgent

__all__ = ["AgentStep", "VLAAgent"]
