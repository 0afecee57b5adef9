"""The scripted agent's camera model: a pinhole, LIBERO's nominal ``agentview`` by default.

The agent starts from the camera the scene is *specified* with
(:data:`vlascope_gym.envs.scene.AGENTVIEW_CAMERA`), never from the simulator's camera; it may
replace it by one it estimates from the landmarks it recognises
(:mod:`~vlascope_gym.agents.scripted.calibration`), so a camera shift makes it misjudge
where things are by as much as that estimate is wrong.
"""

from __future__ import annotations

import numpy as np

from vlascope_gym.envs.scene import AGENTVIEW_CAMERA

__all__ = ["PinholeCamera", "NominalCamera"]


def _quat_to_matrix(wxyz) -> np.ndarray:
    w, x, y, z = np.asarray(wxyz, dtype=float) / np.linalg.norm(wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


class PinholeCamera:
    """A MuJoCo camera (looks along its -z axis, y up) at a fixed world pose.

    Pixel coordinates are ``(u, v)`` = (column, row) of the *upright* picture (the env's
    observation flipped vertically), continuous, with pixel ``i`` covering ``[i, i + 1)``.

    Args:
        size: side of the square image in pixels.
        pos, quat, fovy: world position, ``wxyz`` orientation and vertical field of view
            (degrees); LIBERO's ``agentview`` by default.
        rotation: the orientation as a camera-to-world rotation matrix instead of ``quat``.

    Example:
        >>> cam = PinholeCamera(128)
        >>> u, v = cam.project([[0.0, 0.0, 0.9]])[0]
        >>> np.allclose(cam.back_project([[u, v]], 0.9)[0], [0.0, 0.0, 0.9])
        True
    """

    def __init__(
        self,
        size: int,
        pos=AGENTVIEW_CAMERA["pos"],
        quat=AGENTVIEW_CAMERA["quat"],
        fovy: float = AGENTVIEW_CAMERA["fovy"],
        rotation=None,
    ):
        if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 8:
            raise ValueError(f"size must be an int >= 8 (image side in pixels); got {size!r}")
        self.size = int(size)
        self.pos = np.asarray(pos, dtype=float)
        if rotation is None:
            self.rotation = _quat_to_matrix(quat)  # camera frame -> world
        else:
            self.rotation = np.asarray(rotation, dtype=float)
            if self.rotation.shape != (3, 3):
                raise ValueError(f"rotation must be a 3x3 matrix; got shape {self.rotation.shape}")
        self.fovy = float(fovy)
        self.focal = (self.size / 2) / np.tan(np.radians(fovy) / 2)

    def rays(self, uv) -> np.ndarray:
        """World directions (not normalised, camera-frame z = -1) of pixels ``(n, 2)``."""
        uv = np.atleast_2d(np.asarray(uv, dtype=float))
        half = self.size / 2
        cam = np.stack(
            [(uv[:, 0] - half) / self.focal, -(uv[:, 1] - half) / self.focal, -np.ones(len(uv))],
            axis=1,
        )
        return cam @ self.rotation.T

    def back_project(self, uv, height) -> np.ndarray:
        """World points ``(n, 3)`` where the pixels' rays meet the plane ``z = height``.

        ``height`` is a scalar or one per pixel. Rays that do not descend to the plane (above
        the horizon) give NaN.
        """
        d = self.rays(uv)
        h = np.broadcast_to(np.asarray(height, dtype=float), (len(d),))
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (h - self.pos[2]) / d[:, 2]
        t = np.where(t > 0, t, np.nan)
        return self.pos + t[:, None] * d

    def project(self, points) -> np.ndarray:
        """Pixel coordinates ``(n, 2)`` of world points ``(n, 3)`` (NaN behind the camera)."""
        p = (np.atleast_2d(np.asarray(points, dtype=float)) - self.pos) @ self.rotation
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = np.where(p[:, 2] < 0, -p[:, 2], np.nan)
            u = self.size / 2 + self.focal * p[:, 0] / depth
            v = self.size / 2 - self.focal * p[:, 1] / depth
        return np.stack([u, v], axis=1)

    def distance(self, points) -> np.ndarray:
        """Distance (m) from the camera to world points ``(n, 3)``."""
        return np.linalg.norm(np.atleast_2d(points) - self.pos, axis=1)


NominalCamera = PinholeCamera
"""LIBERO's ``agentview`` camera: :class:`PinholeCamera` with its default pose."""
