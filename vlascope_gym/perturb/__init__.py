"""The seven LIBERO-Plus shift types as Gymnasium wrappers.

>>> import gymnasium as gym, vlascope_gym
>>> from vlascope_gym.perturb import SHIFT_TYPES, make_shift
>>> env = make_shift(gym.make("vlascope/LiberoSpatial-v0", camera_size=64), "camera", level=3)
>>> obs, info = env.reset(seed=1)
>>> info["shift"]["type"], info["shift"]["level"]
('camera', 3)

Each wrapper draws its parameters at every reset from a generator seeded by
``reset(seed=...)`` and reports them in ``info["shift"]`` (and, for composed shifts, all
of them in ``info["shifts"]``); :data:`~vlascope_gym.perturb.levels.LEVELS` 1-5 are defined
from physical parameters, each type in its own module
(:func:`~vlascope_gym.perturb.levels.level_table_markdown` shows them all).
:class:`ShiftSampler` lays out the paper's collection protocol.

The scene shifts (background, camera, light, layout, robot) work on robosuite's own envs
too, e.g. ``make_shift(GymWrapper(robosuite.make("Lift", robots="Panda", ...)), "camera",
3)`` (layout needs the built-in scene's placement regions and distractors); the
observation shifts need a Dict observation with an image (noise) or an instruction
(language), which the project's adapter ``RobosuiteGymEnv.from_suite`` gives any robosuite
task.
"""

from __future__ import annotations

import gymnasium as gym

from vlascope_gym.perturb.background import BackgroundShift
from vlascope_gym.perturb.base import NoShift, ShiftWrapper
from vlascope_gym.perturb.camera import CameraShift
from vlascope_gym.perturb.language import LanguageShift
from vlascope_gym.perturb.layout import LayoutShift
from vlascope_gym.perturb.levels import (
    LEVELS,
    check_level,
    describe,
    level_table,
    level_table_markdown,
)
from vlascope_gym.perturb.light import LightShift
from vlascope_gym.perturb.noise import NoiseShift
from vlascope_gym.perturb.registry import shift_class, shift_classes
from vlascope_gym.perturb.robot import RobotShift
from vlascope_gym.perturb.sampler import EpisodeSpec, ShiftSampler
from vlascope_gym.taxonomy import IN_DISTRIBUTION, SHIFT_TYPES

SHIFTS: dict[str, type[ShiftWrapper]] = shift_classes()
"""Shift type -> wrapper class, in :data:`SHIFT_TYPES` order (found by the registry)."""


def make_shift(env: gym.Env, type: str, level: int | None = None, **kwargs) -> gym.Env:  # noqa: A002
    """Wrap ``env`` in the shift ``type`` at ``level`` (1-5).

    ``type="id"`` gives :class:`NoShift` (the in-distribution path: the env unchanged,
    ``info["shift"] == {"type": "id"}``), for which ``level`` must be None. ``kwargs`` go to
    the wrapper (e.g. ``families=("fog",)`` for noise).
    """
    if type == IN_DISTRIBUTION:
        if level is not None:
            raise ValueError(f"the in-distribution path ('id') takes no level; got {level!r}")
        if kwargs:
            raise ValueError(f"the in-distribution path ('id') takes no options; got {kwargs}")
        return NoShift(env)
    if type not in SHIFTS:
        raise ValueError(
            f"unknown shift type {type!r}; expected one of {', '.join(SHIFT_TYPES)} "
            f"(or {IN_DISTRIBUTION!r} for no shift)"
        )
    if level is None:
        raise ValueError(f"shift {type!r} needs a level, one of {', '.join(map(str, LEVELS))}")
    check_level(level)
    return shift_class(type)(env, level, **kwargs)


__all__ = [
    "SHIFT_TYPES",
    "SHIFTS",
    "LEVELS",
    "make_shift",
    "ShiftWrapper",
    "NoShift",
    "BackgroundShift",
    "CameraShift",
    "LanguageShift",
    "LightShift",
    "NoiseShift",
    "LayoutShift",
    "RobotShift",
    "ShiftSampler",
    "EpisodeSpec",
    "check_level",
    "describe",
    "level_table",
    "level_table_markdown",
]
