"""The light shift: intensity, colour, direction, position, ambient and shadows of the lights."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from vlascope_gym.perturb.base import SceneShiftWrapper, ShiftHook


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
    for MuJoCo's shadow passes (:data:`SHADOW_COMPENSATION`); every light's direction
    turns by ``direction_deg`` about a random axis and its position moves by
    ``position_m`` in a random direction (which shows only in the shadows of the scene's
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

_FIELDS = ("light_pos", "light_dir", "light_diffuse", "light_specular", "light_ambient")

SHADOW_COMPENSATION = 0.5
"""Factor on diffuse and specular while shadows are on. MuJoCo draws shadow-casting lights
in additive passes that are clamped one by one instead of together, so the same lights
with shadows look far brighter (the default scene at 160 px: mean pixel 152 without
shadows, 166 with, 157 with shadows at half intensity, whose table stays textured instead
of washing out to white). Halving keeps "shadows on" a change of shadows, not of exposure."""


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-12)


def turn(direction: np.ndarray, degrees: float, rng: np.random.Generator) -> np.ndarray:
    """``direction`` turned by exactly ``degrees`` about a random axis perpendicular to it."""
    d = _unit(np.asarray(direction, dtype=float))
    axis = rng.standard_normal(3)
    axis = _unit(axis - axis.dot(d) * d)
    t = np.radians(degrees)
    # Rodrigues' formula with axis perpendicular to d.
    return _unit(d * np.cos(t) + np.cross(axis, d) * np.sin(t))


class _LightHook(ShiftHook):
    def __init__(self, level: int):
        super().__init__()
        self.level = level

    def check(self, env: Any) -> None:
        if env.sim.model.nlight == 0:
            raise TypeError("LightShift needs a scene with at least one light; this one has none")

    def record(self, sim) -> dict[str, np.ndarray]:
        m = sim.model
        defaults = {f: getattr(m, f).copy() for f in _FIELDS}
        defaults["light_castshadow"] = m.light_castshadow.copy()
        return defaults

    def restore(self, env: Any) -> None:
        sim = env.sim
        for field, value in self.model_defaults(sim).items():
            getattr(sim.model, field)[:] = value
        sim.forward()

    def on_before_observation(self, env: Any) -> dict[str, Any]:
        self.restore(env)
        applied = self._apply(env.sim.model, self.model_defaults(env.sim))
        env.sim.forward()
        return applied

    def _apply(self, m, d) -> dict[str, Any]:
        p, spec, rng = self.params, LIGHT_LEVELS[self.level], self.rng
        colour = p["intensity_factor"] * np.asarray(p["tint_rgb"])
        if p["shadows"]:
            colour = colour * SHADOW_COMPENSATION
        m.light_diffuse[:] = np.maximum(d["light_diffuse"] * colour, 0.0)
        m.light_specular[:] = np.maximum(d["light_specular"] * colour, 0.0)
        m.light_ambient[:] = d["light_ambient"] + spec.ambient * np.asarray(p["tint_rgb"])
        m.light_castshadow[:] = int(p["shadows"])
        lights = []
        for i in range(m.nlight):
            m.light_dir[i] = turn(d["light_dir"][i], spec.direction_deg, rng)
            m.light_pos[i] = d["light_pos"][i] + spec.position_m * _unit(rng.standard_normal(3))
            lights.append(
                {
                    "pos": [round(float(v), 5) for v in m.light_pos[i]],
                    "dir": [round(float(v), 5) for v in m.light_dir[i]],
                    "diffuse": [round(float(v), 5) for v in m.light_diffuse[i]],
                    "specular": [round(float(v), 5) for v in m.light_specular[i]],
                    "ambient": [round(float(v), 5) for v in m.light_ambient[i]],
                }
            )
        return {"lights": lights}


class LightShift(SceneShiftWrapper):
    """Changes every scene light at each reset (LIBERO-Plus's light shift).

    Diffuse and specular intensity are multiplied or divided by the level's factor and
    tinted; every light's direction turns by the level's angle about a random axis and
    its position moves by the level's distance; ambient light is added; shadows switch on
    with the level's probability (see :data:`LIGHT_LEVELS`).
    Values are absolute, from the model's recorded defaults, at every reset.

    Args:
        env: a robosuite env (robosuite's ``GymWrapper`` or the project's scene envs).
        level: 1 (intensity x1.05 or /1.3, 10 deg) to 5 (x1.3 or /3.5, 60 deg).

    Example:
        >>> import gymnasium as gym, vlascope_gym
        >>> from vlascope_gym.perturb import LightShift
        >>> env = LightShift(gym.make("vlascope/LiberoSpatial-v0", camera_size=64), level=3)
        >>> obs, info = env.reset(seed=0)
        >>> len(info["shift"]["params"]["lights"])
        2
    """

    shift_type = "light"
    levels = LIGHT_LEVELS

    level_text = (
        "intensity x{level.brighten:g} or /{level.dim:g}, tint +-{level.tint:g}, "
        "direction {level.direction_deg:g} deg, position {level.position_m:g} m, "
        "ambient +{level.ambient:g}, shadows p={level.shadow_probability:g}"
    )

    def __init__(self, env: gym.Env, level: int):
        super().__init__(env, level, _LightHook(level))

    def draw(self, rng: np.random.Generator) -> dict[str, Any]:
        spec = LIGHT_LEVELS[self.level]
        brighter = bool(rng.random() < 0.5)
        factor = spec.brighten if brighter else 1.0 / spec.dim
        tint = 1.0 + spec.tint * rng.uniform(-1.0, 1.0, 3)
        tint /= tint.mean()  # a change of colour only: the intensity is the factor's
        return {
            "intensity_factor": round(float(factor), 5),
            "tint_rgb": [round(float(v), 5) for v in tint],
            "shadows": bool(rng.random() < spec.shadow_probability),
        }
