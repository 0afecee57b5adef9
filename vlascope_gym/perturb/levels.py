"""Shift levels: the scale 1 (mild) to 5 (strongest), and every type's level table at once.

Level 5 is the strongest perturbation LIBERO-Plus uses where LIBERO-Plus states a range
(camera azimuth 75 deg, distance x2.00, tilt 10 deg; robot 0.5 rad; the noise families'
end points; layout offsets 0.05 m and five distractors); levels in between split that
range evenly (:func:`bands`, :func:`steps`). Where LIBERO-Plus gives no numbers (light,
background, language), the levels are defined from a measured physical quantity.

Each shift type owns its table and its ``describe(level)``, in its own module
(``camera.CAMERA_LEVELS`` and ``CameraShift.describe``, ...). This module is the view over
all of them: :func:`describe`, :func:`level_table` and the Markdown the documentation shows,
built from the registry (:mod:`vlascope_gym.perturb.registry`). The tables' old names here
(``levels.CAMERA_LEVELS``, ``levels.NOISE_FAMILIES``, ...) still resolve, to the type
modules' objects.
"""

from __future__ import annotations

import numpy as np

from vlascope_gym import lazy
from vlascope_gym.taxonomy import LEVELS


def check_level(level: object) -> int:
    """Return ``level`` as an int if it is one of :data:`LEVELS`, else raise a ValueError."""
    valid = isinstance(level, int | np.integer) and not isinstance(level, bool)
    if not valid or int(level) not in LEVELS:
        raise ValueError(
            f"shift level must be one of {', '.join(map(str, LEVELS))} (1 mild, 5 strongest), "
            f"got {level!r}"
        )
    return int(level)


def bands(lo: float, hi: float) -> dict[int, tuple[float, float]]:
    """Five equal, adjacent sub-ranges of ``[lo, hi]``, one per level."""
    edges = np.linspace(lo, hi, 6)
    return {lv: (round(float(edges[lv - 1]), 4), round(float(edges[lv]), 4)) for lv in LEVELS}


def steps(lo: float, hi: float) -> dict[int, float]:
    """Five evenly spaced values from ``lo`` (level 1) to ``hi`` (level 5)."""
    return {lv: round(float(v), 4) for lv, v in zip(LEVELS, np.linspace(lo, hi, 5), strict=True)}


def describe(shift_type: str, level: int) -> str:
    """What ``level`` of ``shift_type`` means physically (the type's own ``describe``)."""
    from vlascope_gym.perturb.registry import shift_class

    return shift_class(shift_type).describe(check_level(level))


def level_table() -> list[tuple[str, int, str]]:
    """``(type, level, meaning)`` rows, in :data:`~vlascope_gym.taxonomy.SHIFT_TYPES` order."""
    from vlascope_gym.perturb.registry import shift_classes

    return [(t, lv, cls.describe(lv)) for t, cls in shift_classes().items() for lv in LEVELS]


def level_table_markdown() -> str:
    """:func:`level_table` as a Markdown table."""
    lines = ["| type | level | what it means |", "| --- | --- | --- |"]
    lines += [f"| {t} | {lv} | {text} |" for t, lv, text in level_table()]
    return "\n".join(lines) + "\n"


_MOVED = {
    "CameraLevel": "camera",
    "CAMERA_LEVELS": "camera",
    "CAMERA_MODES": "camera",
    "ROBOT_LEVELS": "robot",
    "NoiseLevel": "noise",
    "NOISE_LEVELS": "noise",
    "NOISE_FAMILIES": "noise",
    "NOISE_REFERENCE_WIDTH": "noise",
    "MOTION_ANGLE_DEG": "noise",
    "LightLevel": "light",
    "LIGHT_LEVELS": "light",
    "BackgroundLevel": "background",
    "BACKGROUND_LEVELS": "background",
    "LayoutLevel": "layout",
    "LAYOUT_LEVELS": "layout",
    "LAYOUT_DISTRACTORS": "layout",
    "LANGUAGE_LEVELS": "language",
}
"""The tables' names as this module had them -> the type module that owns each now."""


# Resolved on first use: the type modules import this one for the level scale.
__getattr__, __dir__ = lazy.exports(
    __name__, {name: f"vlascope_gym.perturb.{m}" for name, m in _MOVED.items()}
)
