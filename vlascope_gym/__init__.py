"""vlascope-gym: shift-aware, streaming failure prediction for VLA policies (VLA-Scope).

Importing the package registers the Gymnasium ids (``vlascope/LiberoSpatial-v0``) without
importing the simulator.
"""

from __future__ import annotations

import logging
import os

# robosuite and mujoco choose their OpenGL backend when first imported; a headless machine
# (CI, a cluster node) only has EGL. A caller who set MUJOCO_GL keeps their choice.
os.environ.setdefault("MUJOCO_GL", "egl")


class _RobosuiteImportNotices(logging.Filter):
    """Drops robosuite's import-time notices about optional parts this package never uses
    (a private macros file, robosuite_models, the GR1 IK), which every process that imports
    robosuite prints again; its other messages pass."""

    NOTICES = (
        "No private macro file found",
        "It is recommended to use a private macro file",
        "To setup, run:",
        "Could not import robosuite_models",
        "Could not load the mink-based whole-body IK",
    )

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith(self.NOTICES)


logging.getLogger("robosuite_logs").addFilter(_RobosuiteImportNotices())

import gymnasium as _gym  # noqa: E402

from vlascope_gym.taxonomy import CATEGORIES, IN_DISTRIBUTION, SHIFT_TYPES  # noqa: E402

__version__ = "0.1.0"

_ENV_ID = "vlascope/LiberoSpatial-v0"
if _ENV_ID not in _gym.registry:
    _gym.register(id=_ENV_ID, entry_point="vlascope_gym.envs.libero_spatial:LiberoSpatialEnv")

__all__ = ["CATEGORIES", "IN_DISTRIBUTION", "SHIFT_TYPES", "__version__"]
