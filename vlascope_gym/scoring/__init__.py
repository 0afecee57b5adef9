"""Streaming scoring core: action features, the OOD characterizer, the risk predictor."""

from vlascope_gym.scoring.rollout import Rollout

__all__ = ["Rollout"]
