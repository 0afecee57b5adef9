"""The noise shift: corrupts the agent-view image at reset and at every step."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from vlascope_gym.perturb.base import ADAPTER_HINT, ShiftWrapper, check_subset
from vlascope_gym.perturb.corruptions import corrupt
from vlascope_gym.perturb.levels import LEVELS, steps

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


_MOTION_R, _MOTION_S = steps(5, 35), steps(2, 20)
_GAUSS, _ZOOM, _FOG = steps(1, 10), steps(1.10, 1.55), steps(0.5, 5.0)
_GLASS_S = steps(0.5, 2.5)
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


def image_box(env: gym.Env, key: str, who: str) -> gym.spaces.Box:
    """The ``(H, W, 3)`` uint8 image space under ``key``, or a TypeError saying what is missing."""
    space = env.observation_space
    if not isinstance(space, gym.spaces.Dict):
        raise TypeError(
            f"{who} corrupts an (H, W, 3) uint8 image in a Dict observation, but the env's "
            f"observation space is a {type(space).__name__} {getattr(space, 'shape', '')}. "
            f"{ADAPTER_HINT}; or, keeping robosuite's GymWrapper, build it with "
            f"flatten_obs=False and pass image_key='agentview_image' (robosuite's name for "
            f"the agentview camera's image)"
        )
    if key not in space.spaces:
        raise TypeError(
            f"{who} corrupts the image under {key!r} of a Dict observation, but the env's "
            f"observation space has {list(space.spaces)}; pass image_key= naming its "
            f"(H, W, 3) uint8 image"
        )
    box = space.spaces[key]
    if not (isinstance(box, gym.spaces.Box) and box.dtype == np.uint8 and len(box.shape) == 3):
        raise TypeError(f"{who}: {key!r} must be an (H, W, 3) uint8 Box, got {box}")
    return box


class NoiseShift(ShiftWrapper):
    """Corrupts ``obs["agentview_image"]`` (never the wrist image) with one of five families.

    The family (motion blur, Gaussian blur, zoom blur, fog, glass blur) is drawn per
    episode; its severity follows the level (:data:`NOISE_LEVELS`,
    pixel values at 256 px, scaled to the image's width). The random parts (motion
    direction, fog pattern, glass displacements) are drawn afresh for every frame from a
    generator seeded at reset, so the same seed gives the same frames. Only the observation
    is corrupted: ``render()`` still shows the clean scene.

    Args:
        env: an env with a Dict observation holding an ``(H, W, 3)`` uint8 image.
        level: 1 (e.g. Gaussian sigma 1 px) to 5 (sigma 10 px).
        families: the families to draw from (default: all five).
        image_key: the observation key to corrupt.

    Example:
        >>> import gymnasium as gym, vlascope_gym
        >>> from vlascope_gym.perturb import NoiseShift
        >>> env = NoiseShift(gym.make("vlascope/LiberoSpatial-v0", camera_size=64), level=2,
        ...                  families=("fog",))
        >>> obs, info = env.reset(seed=0)
        >>> info["shift"]["params"]["family"]
        'fog'
    """

    shift_type = "noise"
    levels = NOISE_LEVELS

    level_text = (
        "one of: motion blur r={level.motion_radius:g} s={level.motion_sigma:g}; "
        "gaussian s={level.gaussian_sigma:g}; zoom x{level.zoom_max:g}; "
        "fog {level.fog_strength:g}; glass ({level.glass_sigma:g}, {level.glass_shift}, "
        "{level.glass_iterations}) (px at 256)"
    )

    def __init__(
        self,
        env: gym.Env,
        level: int,
        *,
        families: tuple[str, ...] = NOISE_FAMILIES,
        image_key: str = "agentview_image",
    ):
        families = check_subset("families", families, NOISE_FAMILIES)
        super().__init__(env, level, families=families, image_key=image_key)
        image_box(env, image_key, type(self).__name__)
        self.families, self.image_key = families, image_key
        self._family: str | None = None
        self._frame_rng: np.random.Generator | None = None

    def draw(self, rng: np.random.Generator) -> dict[str, Any]:
        self._family = str(self.families[int(rng.integers(len(self.families)))])
        # Frames draw from their own stream, so the next episode's parameters do not
        # depend on how many steps this one ran.
        self._frame_rng = np.random.default_rng(rng.integers(2**63))
        severity = {
            "motion_blur": ("motion_radius", "motion_sigma"),
            "gaussian_blur": ("gaussian_sigma",),
            "zoom_blur": ("zoom_max",),
            "fog": ("fog_strength",),
            "glass_blur": ("glass_sigma", "glass_shift", "glass_iterations"),
        }[self._family]
        spec = NOISE_LEVELS[self.level]
        return {
            "family": self._family,
            "reference_width_px": NOISE_REFERENCE_WIDTH,
            **{name: getattr(spec, name) for name in severity},
        }

    def observe(self, obs: dict[str, Any]) -> dict[str, Any]:
        obs = dict(obs)
        obs[self.image_key], _ = corrupt(
            obs[self.image_key], self._family, self.level, self._frame_rng
        )
        return obs
