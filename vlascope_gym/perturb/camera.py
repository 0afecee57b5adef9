"""The camera shift: LIBERO-Plus's viewpoint changes of the ``agentview`` camera.

The pose math (:func:`shift_camera_pose`) is a pure function on a world position and a
MuJoCo ``wxyz`` quaternion; :class:`CameraShift` applies it to the model's camera at each
reset, from the default pose recorded the first time it sees the model.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from scipy.spatial.transform import Rotation

from vlascope_gym.perturb.base import SceneShiftWrapper, ShiftHook, check_subset
from vlascope_gym.perturb.levels import LEVELS, bands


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
_AZIMUTH = bands(11.0, 75.0)
_DISTANCE = bands(1.15, 2.0)
CAMERA_LEVELS: dict[int, CameraLevel] = {
    lv: CameraLevel(_AZIMUTH[lv], 15.0, _DISTANCE[lv], 2.0 * lv) for lv in LEVELS
}

ORBIT_CENTER = (0.0, 0.0, 0.8)
"""The point elevation and distance changes are taken about (LIBERO-Plus's value)."""


def _rotation(wxyz) -> Rotation:
    w, x, y, z = np.asarray(wxyz, dtype=float)
    return Rotation.from_quat([x, y, z, w])


def _wxyz(rotation: Rotation) -> np.ndarray:
    x, y, z, w = rotation.as_quat()
    q = np.array([w, x, y, z])
    return q if q[0] >= 0 else -q  # one sign, so equal poses compare equal


def _about(axis: str, degrees: float) -> Rotation:
    return Rotation.from_euler(axis, degrees, degrees=True)


def shift_camera_pose(
    pos,
    quat,
    *,
    elevation_deg: float = 0.0,
    azimuth_deg: float = 0.0,
    distance_scale: float = 1.0,
    tilt_z_deg: float = 0.0,
    tilt_y_deg: float = 0.0,
    center=ORBIT_CENTER,
) -> tuple[np.ndarray, np.ndarray]:
    """A camera's world pose after LIBERO-Plus's viewpoint change, applied V, H, S, tilt.

    - elevation ``V``: position and orientation rotate by ``-V`` about the world-Y axis
      through ``center`` (positive ``V`` raises a camera that looks from +x);
    - azimuth ``H``: position and orientation rotate by ``H`` about world Z through the
      origin;
    - distance ``S``: the position moves to ``center + S * (pos - center)``, orientation kept;
    - tilt: the orientation alone turns by ``tilt_z_deg`` about world Z, then by
      ``tilt_y_deg`` about world Y.

    Args:
        pos: ``(3,)`` world position.
        quat: ``(4,)`` world orientation, MuJoCo ``wxyz``.

    Returns:
        ``(pos, quat)``, the new world position and ``wxyz`` orientation.
    """
    if distance_scale <= 0:
        raise ValueError(f"distance_scale must be positive, got {distance_scale}")
    p = np.asarray(pos, dtype=float).copy()
    c = np.asarray(center, dtype=float)
    r = _rotation(quat)
    elevation = _about("y", -elevation_deg)
    p = c + elevation.apply(p - c)
    r = elevation * r
    azimuth = _about("z", azimuth_deg)
    p = azimuth.apply(p)
    r = azimuth * r
    p = c + distance_scale * (p - c)
    r = _about("y", tilt_y_deg) * _about("z", tilt_z_deg) * r
    return p, _wxyz(r)


def draw_camera_change(level: int, rng: np.random.Generator, modes=CAMERA_MODES) -> dict[str, Any]:
    """The episode's viewpoint change at ``level``: a mode and its magnitudes."""
    spec = CAMERA_LEVELS[level]
    mode = str(modes[int(rng.integers(len(modes)))])
    change = {
        "mode": mode,
        "elevation_deg": 0.0,
        "azimuth_deg": 0.0,
        "distance_scale": 1.0,
        "tilt_z_deg": 0.0,
        "tilt_y_deg": 0.0,
    }
    sign = lambda: float(rng.choice((-1.0, 1.0)))  # noqa: E731
    if mode in ("azimuth", "elevation"):
        change["azimuth_deg"] = sign() * float(rng.uniform(*spec.azimuth_deg))
        if mode == "elevation":
            change["elevation_deg"] = spec.elevation_deg
    elif mode == "distance":
        change["distance_scale"] = float(rng.uniform(*spec.distance_scale))
    else:
        change["tilt_z_deg"] = sign() * spec.tilt_deg
        change["tilt_y_deg"] = sign() * spec.tilt_deg
    return change


class _CameraHook(ShiftHook):
    def __init__(self, camera: str):
        super().__init__()
        self.camera = camera

    def _camera_id(self, sim) -> int:
        try:
            return sim.model.camera_name2id(self.camera)
        except ValueError as err:
            names = [sim.model.camera_id2name(i) for i in range(sim.model.ncam)]
            raise ValueError(
                f"CameraShift: the scene has no camera {self.camera!r}; cameras: {names}"
            ) from err

    def check(self, env: Any) -> None:
        self._camera_id(env.sim)

    def record(self, sim) -> tuple[int, np.ndarray, np.ndarray]:
        cid = self._camera_id(sim)
        return cid, sim.model.cam_pos[cid].copy(), sim.model.cam_quat[cid].copy()

    def restore(self, env: Any) -> None:
        sim = env.sim
        cid, pos, quat = self.model_defaults(sim)
        sim.model.cam_pos[cid], sim.model.cam_quat[cid] = pos, quat
        sim.forward()

    def on_before_observation(self, env: Any) -> dict[str, Any]:
        sim = env.sim
        cid, pos, quat = self.model_defaults(sim)
        # The model stores the pose in the parent body's frame; the shift is in the world's.
        body = sim.model.cam_bodyid[cid]
        parent_pos, parent = sim.data.xpos[body].copy(), _rotation(sim.data.xquat[body])
        world_pos = parent_pos + parent.apply(pos)
        world_quat = _wxyz(parent * _rotation(quat))
        change = {k: v for k, v in self.params.items() if k != "mode"}
        new_pos, new_quat = shift_camera_pose(world_pos, world_quat, **change)
        sim.model.cam_pos[cid] = parent.inv().apply(new_pos - parent_pos)
        sim.model.cam_quat[cid] = _wxyz(parent.inv() * _rotation(new_quat))
        sim.forward()
        return {
            "pos": [round(float(v), 6) for v in new_pos],
            "quat": [round(float(v), 6) for v in new_quat],
        }


class CameraShift(SceneShiftWrapper):
    """Moves the ``agentview`` camera from its default pose (LIBERO-Plus's camera shift).

    At each reset one mode is drawn (azimuth, elevation with azimuth, distance, or tilt)
    with a magnitude from :data:`CAMERA_LEVELS`; the field of
    view is unchanged. ``info["shift"]["params"]`` holds the change and the resulting world
    ``pos`` / ``quat``.

    Args:
        env: a robosuite env (robosuite's ``GymWrapper`` or the project's scene envs).
        level: 1 (|H| 11-24 deg, x1.15-1.32, tilt 2 deg) to 5 (|H| 62-75 deg, x1.83-2.00,
            tilt 10 deg).
        camera: the MuJoCo camera to move.
        modes: the modes to draw from (default: all four).

    Example:
        >>> import gymnasium as gym, vlascope_gym
        >>> from vlascope_gym.perturb import CameraShift
        >>> env = CameraShift(gym.make("vlascope/LiberoSpatial-v0", camera_size=64), level=3)
        >>> obs, info = env.reset(seed=1)
        >>> info["shift"]["type"], info["shift"]["params"]["mode"] in ("azimuth", "tilt",
        ...     "elevation", "distance")
        ('camera', True)
    """

    shift_type = "camera"
    levels = CAMERA_LEVELS

    level_text = (
        "one of: azimuth H = +-({level.azimuth_deg[0]:g}-{level.azimuth_deg[1]:g}) deg; "
        "V = {level.elevation_deg:g} deg with that H; distance "
        "x{level.distance_scale[0]:g}-{level.distance_scale[1]:g}; "
        "tilt +-{level.tilt_deg:g} deg about Z and Y"
    )

    def __init__(
        self,
        env: gym.Env,
        level: int,
        *,
        camera: str = "agentview",
        modes: tuple[str, ...] = CAMERA_MODES,
    ):
        if not isinstance(camera, str) or not camera:
            raise ValueError(f"camera must be a camera name such as 'agentview', got {camera!r}")
        modes = check_subset("modes", modes, CAMERA_MODES)
        super().__init__(env, level, _CameraHook(camera), camera=camera, modes=modes)
        self.camera, self.modes = camera, modes

    def draw(self, rng: np.random.Generator) -> dict[str, Any]:
        return draw_camera_change(self.level, rng, self.modes)
