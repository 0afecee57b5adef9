"""Gymnasium wrappers: RiskMonitorWrapper and RolloutRecorder."""
