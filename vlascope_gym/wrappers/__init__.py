"""Gymnasium wrappers: RiskMonitorWrapper and RolloutRecorder."""

from vlascope_gym.wrappers.recorder import RolloutRecorder
from vlascope_gym.wrappers.risk_monitor import RiskMonitorWrapper

__all__ = ["RiskMonitorWrapper", "RolloutRecorder"]
