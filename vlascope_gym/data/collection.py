"""Deprecated: collection moved to :mod:`vlascope_gym.runs.collection`.

``data`` is the rollout store alone; running episodes into it is orchestration, in
:mod:`vlascope_gym.runs`. The old names still work here, with a DeprecationWarning, and the
module is resolved only when one is used, so the store does not import what sits above it.
"""

from __future__ import annotations

import importlib
import warnings
from typing import Any

_MOVED = (
    "AGENTS",
    "CollectConfig",
    "CollectResult",
    "EpisodeResult",
    "EpisodeRunner",
    "check_shard",
    "collect",
    "rollout_id",
    "shard_specs",
    "summary_table",
)
_TARGET = "vlascope_gym.runs.collection"


def __getattr__(name: str) -> Any:
    if name in _MOVED:
        warnings.warn(
            f"vlascope_gym.data.collection.{name} moved to {_TARGET}.{name}; "
            "the old path will be removed in a later release",
            DeprecationWarning,
            stacklevel=2,
        )
        return getattr(importlib.import_module(_TARGET), name)
    raise AttributeError(f"module 'vlascope_gym.data.collection' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_MOVED])
