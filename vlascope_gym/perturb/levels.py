"""What each shift level means physically: one table per shift type, levels 1 (mild) to 5.

Level 5 is the strongest perturbation LIBERO-Plus uses where LIBERO-Plus states a range
(camera azimuth 75 deg, distance x2.00, tilt 10 deg; robot 0.5 rad; the noise families'
end points; layout offsets 0.05 m and five distractors); levels in between split that
range evenly. Where LIBERO-Plus gives no numbers (light, background, language), the
levels are defined from a measured physical quantity and said so below.

Every wrapper reads its parameters from these tables, and :func:`level_table` renders
them as the Markdown table the documentation shows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vlascope_gym.taxonomy import SHIFT_TYPES

LEVELS: tuple[int, ...] = (1, 2, 3, 4, 5)


def check_level(level: object) -> int:
    """Return ``level`` as an int if it is one of :data:`LEVELS`, else raise a ValueError."""
    valid = isinstance(level, int | np.integer) and not isinstance(level, bool)
    if not valid or int(level) not in LEVELS:
        raise ValueError(
            f"shift level must be one of {', '.join(map(str, LEVELS))} (1 mild, 5 strongest), "
            f"got {level!r}"
        )
    return int(level)


def _bands(lo: float, hi: float) -> dict[int, tuple[float, float]]:
    """Five equal, adjacent sub-ranges of ``[lo, hi]``, one per level."""
    edges = np.linspace(lo, hi, 6)
    return {lv: (round(float(edges[lv - 1]), 4), round(float(edges[lv]), 4)) for lv in LEVELS}


def _steps(lo: float, hi: float) -> dict[int, float]:
    """Five evenly spaced values from ``lo`` (level 1) to ``hi`` (level 5)."""
    return {lv: round(float(v), 4) for lv, v in zip(LEVELS, np.linspace(lo, hi, 5), strict=True)}


# ------------------------------------------------------------------------------ camera


@dataclass(frozen=True)
class CameraLevel:
    """One camera level. Each episode moves the camera in one mode (drawn uniformly):
    ``"azimuth"`` (H alone), ``"elevation"`` (V with H), ``"distance"`` (S alone) or
    ``"tilt"`` (the two orientation-only rotations), with its magnitude from this row and
    its sign drawn at random."""

    azimuth_deg: tuple[float, float]
    elevation_deg: float
    distance_scale: tuple[float, float]
    tilt_deg: float


CAMERA_MODES: tuple[str, ...] = ("azimuth", "elevation", "distance", "tilt")
_AZIMUTH = _bands(11.0, 75.0)
_DISTANCE = _bands(1.15, 2.0)
CAMERA_LEVELS: dict[int, CameraLevel] = {
    lv: CameraLevel(_AZIMUTH[lv], 15.0, _DISTANCE[lv], 2.0 * lv) for lv in LEVELS
}

# ------------------------------------------------------------------------------- robot

ROBOT_LEVELS: dict[int, float] = {lv: round(0.1 * lv, 4) for lv in LEVELS}
"""Norm (rad) of the offset added to the 7 arm joints' initial positions."""

# ------------------------------------------------------------------------------- noise

NOISE_FAMILIES: tuple[str, ...] = ("motion_blur", "gaussian_blur", "zoom_blur", "fog", "glass_blur")

NOISE_REFERENCE_WIDTH = 256
"""Pixel parameters are for a 256-px-wide image (the frame size OpenVLA's LIBERO evaluation
renders) and scale with the actual width, so a level blurs the same fraction of the view
at 128 px as at 256 px; on very small images a floor of about a pixel applies (see
:func:`vlascope_gym.perturb.corruptions.corrupt`)."""


@dataclass(frozen=True)
class NoiseLevel:
    """The severity of every noise family at one level (pixels at 256 px width)."""

    motion_radius: float
    motion_sigma: float
    gaussian_sigma: float
    zoom_max: float
    fog_strength: float
    glass_sigma: float
    glass_shift: int
    glass_iterations: int


_MOTION_R, _MOTION_S = _steps(5, 35), _steps(2, 20)
_GAUSS, _ZOOM, _FOG = _steps(1, 10), _steps(1.10, 1.55), _steps(0.5, 5.0)
_GLASS_S = _steps(0.5, 2.5)
NOISE_LEVELS: dict[int, NoiseLevel] = {
    lv: NoiseLevel(
        motion_radius=_MOTION_R[lv],
        motion_sigma=_MOTION_S[lv],
        gaussian_sigma=_GAUSS[lv],
        zoom_max=_ZOOM[lv],
        fog_strength=_FOG[lv],
        glass_sigma=_GLASS_S[lv],
        glass_shift=lv,
        # LIBERO-Plus runs fewer shuffling passes as the shift grows (3 at the mildest, 1 at
        # the strongest); the two middle steps are rounded to whole passes.
        glass_iterations=(3, 3, 2, 2, 1)[lv - 1],
    )
    for lv in LEVELS
}
MOTION_ANGLE_DEG = 45.0
"""Motion-blur direction: uniform in +-45 deg, drawn for every frame."""

# ------------------------------------------------------------------------------- light


@dataclass(frozen=True)
class LightLevel:
    """One light level: every scene light changes at once, by these magnitudes.

    LIBERO-Plus varies diffuse, specular, ambient, direction, position and shadows but
    publishes no ranges, so the levels are defined here from the physical quantities:
    diffuse and specular intensity are multiplied by ``brighten`` or divided by ``dim``
    (either, at random; brightening stays small because the default scene's white table
    is already close to saturation, so more light mostly washes it out); the colour is
    tinted by channel factors drawn within ``1 +- tint`` and rescaled to mean 1 (a change
    of colour, not of intensity); while shadows are on, intensity is halved to make up
    for MuJoCo's shadow passes (:data:`vlascope_gym.perturb.light.SHADOW_COMPENSATION`); every
    light's direction turns by ``direction_deg`` about a random axis and its position moves
    by ``position_m`` in a random direction (which shows only in the shadows of the scene's
    directional lights); ``ambient`` is added to every light's ambient term; shadows are
    switched on with ``shadow_probability``.
    """

    brighten: float
    dim: float
    tint: float
    direction_deg: float
    position_m: float
    ambient: float
    shadow_probability: float


LIGHT_LEVELS: dict[int, LightLevel] = {
    1: LightLevel(1.05, 1.3, 0.10, 10.0, 0.25, 0.02, 0.25),
    2: LightLevel(1.10, 1.6, 0.15, 20.0, 0.50, 0.04, 0.35),
    3: LightLevel(1.15, 2.0, 0.20, 30.0, 1.00, 0.06, 0.50),
    4: LightLevel(1.20, 2.6, 0.30, 45.0, 1.50, 0.08, 0.65),
    5: LightLevel(1.30, 3.5, 0.40, 60.0, 2.00, 0.10, 0.80),
}

# -------------------------------------------------------------------------- background


@dataclass(frozen=True)
class BackgroundLevel:
    """One background level: which fifth of robosuite's textures, ranked by how far each
    one's colour statistics lie from the default texture's (CIELAB mean and lightness
    spread, see :mod:`vlascope_gym.perturb.background`), replaces the table texture, and
    whether the walls change too."""

    band: int
    walls: bool


BACKGROUND_LEVELS: dict[int, BackgroundLevel] = {
    lv: BackgroundLevel(band=lv, walls=lv >= 3) for lv in LEVELS
}

# ------------------------------------------------------------------------------ layout


@dataclass(frozen=True)
class LayoutLevel:
    """One layout level: the largest offset of each placement region's centre (uniform in
    a disc of this radius, m) and how many distractor objects join the table."""

    max_offset_m: float
    distractors: tuple[int, int]


LAYOUT_LEVELS: dict[int, LayoutLevel] = {
    1: LayoutLevel(0.01, (0, 0)),
    2: LayoutLevel(0.02, (1, 2)),
    3: LayoutLevel(0.03, (2, 3)),
    4: LayoutLevel(0.04, (3, 4)),
    5: LayoutLevel(0.05, (4, 5)),
}
LAYOUT_DISTRACTORS: tuple[str, ...] = ("bread", "can", "milk", "cereal", "lemon", "bottle")

# ---------------------------------------------------------------------------- language

LANGUAGE_LEVELS: dict[int, tuple[float, float]] = {
    1: (0.0, 0.15),
    2: (0.15, 0.30),
    3: (0.30, 0.45),
    4: (0.45, 0.60),
    5: (0.60, 1.0),
}
"""Bands of *departure* (1 - word-level similarity ratio to the original instruction, see
:mod:`vlascope_gym.perturb.rewrite`): level 1 is a polite word or one synonym, level 5
rewrites most of the sentence."""


def _describe_background(lv: int) -> str:
    b = BACKGROUND_LEVELS[lv]
    return (
        f"texture from departure band {b.band}/5, {'table and walls' if b.walls else 'table only'}"
    )


def _describe_camera(lv: int) -> str:
    c = CAMERA_LEVELS[lv]
    return (
        f"one of: azimuth H = +-({c.azimuth_deg[0]:g}-{c.azimuth_deg[1]:g}) deg; V = "
        f"{c.elevation_deg:g} deg with that H; distance x{c.distance_scale[0]:g}-"
        f"{c.distance_scale[1]:g}; tilt +-{c.tilt_deg:g} deg about Z and Y"
    )


def _describe_language(lv: int) -> str:
    lo, hi = LANGUAGE_LEVELS[lv]
    return f"word departure {lo:g}-{hi:g} from LIBERO's wording"


def _describe_light(lv: int) -> str:
    g = LIGHT_LEVELS[lv]
    return (
        f"intensity x{g.brighten:g} or /{g.dim:g}, tint +-{g.tint:g}, direction "
        f"{g.direction_deg:g} deg, position {g.position_m:g} m, ambient +{g.ambient:g}, "
        f"shadows p={g.shadow_probability:g}"
    )


def _describe_noise(lv: int) -> str:
    n = NOISE_LEVELS[lv]
    return (
        f"one of: motion blur r={n.motion_radius:g} s={n.motion_sigma:g}; gaussian "
        f"s={n.gaussian_sigma:g}; zoom x{n.zoom_max:g}; fog {n.fog_strength:g}; glass "
        f"({n.glass_sigma:g}, {n.glass_shift}, {n.glass_iterations}) (px at 256)"
    )


def _describe_layout(lv: int) -> str:
    y = LAYOUT_LEVELS[lv]
    lo, hi = y.distractors
    return f"region centres moved <= {y.max_offset_m:g} m, " + (
        "no distractors" if hi == 0 else f"{lo}-{hi} distractors"
    )


def _describe_robot(lv: int) -> str:
    return f"initial arm joints + {ROBOT_LEVELS[lv]:g} rad (7-D norm)"


_DESCRIBE = {
    "background": _describe_background,
    "camera": _describe_camera,
    "language": _describe_language,
    "light": _describe_light,
    "noise": _describe_noise,
    "layout": _describe_layout,
    "robot": _describe_robot,
}


def level_table() -> list[tuple[str, int, str]]:
    """``(type, level, meaning)`` rows, in :data:`~vlascope_gym.taxonomy.SHIFT_TYPES` order."""
    return [(t, lv, _DESCRIBE[t](lv)) for t in SHIFT_TYPES for lv in LEVELS]


def level_table_markdown() -> str:
    """:func:`level_table` as a Markdown table."""
    lines = ["| type | level | what it means |", "| --- | --- | --- |"]
    lines += [f"| {t} | {lv} | {text} |" for t, lv, text in level_table()]
    return "\n".join(lines) + "\n"
