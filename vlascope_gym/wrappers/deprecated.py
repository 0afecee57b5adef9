"""Names ``wrappers.risk_monitor`` defined before the scoring contract, kept importable from
there for a deprecation period: the alarm now comes from ``scoring`` (``scorer.alarm``)."""

from __future__ import annotations

import warnings

from vlascope_gym.scoring.conformal import ConformalThreshold

__all__ = ["ConformalAlarm", "conformal_alarm"]


class ConformalAlarm(ConformalThreshold):
    """Deprecated name of :class:`~vlascope_gym.scoring.conformal.ConformalThreshold` (what
    ``scorer.alarm`` is), with the old ``threshold`` (``threshold_``)."""

    @property
    def threshold(self) -> float:
        return self.threshold_


def conformal_alarm(manifest: dict, where: str = "the bundle") -> ConformalAlarm:
    """Deprecated: read ``scorer.alarm``, or ``ConformalThreshold.from_manifest(entry)``."""
    msg = "conformal_alarm(manifest) is deprecated: read scorer.alarm (a fitted "
    msg += "ConformalThreshold) or call ConformalThreshold.from_manifest(manifest.get('alarm'))"
    warnings.warn(msg, DeprecationWarning, stacklevel=2)
    return ConformalAlarm.from_manifest(manifest.get("alarm"), where=where)
