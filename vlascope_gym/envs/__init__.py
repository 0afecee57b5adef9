"""The built-in LIBERO-Spatial scene on robosuite, and an adapter for a real LIBERO install.

The task specs, regions and scene hooks import without the simulator; the env classes load
robosuite when first accessed (``vlascope_gym.envs.LiberoSpatialEnv``), so code that only
reads task specs stays fast.
"""

from __future__ import annotations

from vlascope_gym import lazy
from vlascope_gym.envs.hooks import SceneHook
from vlascope_gym.envs.tasks import (
    LIBERO_SPATIAL_TASKS,
    NUM_INIT_STATES,
    OBJECT_REGIONS,
    TABLE_OFFSET,
    TABLE_REGIONS,
    ObjectRegion,
    Region,
    TaskSpec,
    get_task,
)

_LAZY = {
    "RobosuiteGymEnv": "vlascope_gym.envs.adapter",
    "LiberoSpatialEnv": "vlascope_gym.envs.libero_spatial",
    "LiberoSpatialScene": "vlascope_gym.envs.scene",
    "DISTRACTORS": "vlascope_gym.envs.scene",
    "LiberoEnv": "vlascope_gym.envs.libero",
}

__all__ = [
    "LIBERO_SPATIAL_TASKS",
    "NUM_INIT_STATES",
    "OBJECT_REGIONS",
    "TABLE_OFFSET",
    "TABLE_REGIONS",
    "ObjectRegion",
    "Region",
    "SceneHook",
    "TaskSpec",
    "get_task",
    *_LAZY,
]


__getattr__, __dir__ = lazy.exports(__name__, _LAZY)
