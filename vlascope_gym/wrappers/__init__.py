"""Gymnasium wrappers: RiskMonitorWrapper and RolloutRecorder."""

from vlascope_gym.wrappers.recorder import RolloutRecorder

__all__ = ["RolloutRecorder"]
