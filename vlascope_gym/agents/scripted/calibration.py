"""The scripted agent's camera self-calibration: where the camera is, from what it recognises.

Five objects stand at the same places in every LIBERO-Spatial task (the plate, the ramekin,
the cookie box, the stove and the cabinet; only the bowls move between tasks), and a policy
trained on the suite has seen them there thousands of times. On the first frame of an
episode the agent finds them (:mod:`.perception`) and checks how far their image positions
lie from where its nominal camera would show them. If they agree (in distribution they do,
within the objects' own jitter), it keeps the nominal camera. If not, it fits the camera's
pose to them: a robust least-squares resection from several starting views around the table,
weakly pulled toward the nominal pose, then a second pass of detection with the fitted camera
and a refit.

This is what lets small camera moves be absorbed while large ones still break the agent:
from a far or oblique viewpoint the landmarks look unlike what the colour-and-size
detectors expect, fewer of them are found, the ones found are confused with each other or
sit nearly in a line, and the fitted pose (hence every object's back-projected position) is
wrong by more. A layout shift moves the landmarks themselves, which the fit mistakes for a
moved camera. Nothing here reads the simulator.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares

from vlascope_gym.agents.scripted import prior
from vlascope_gym.agents.scripted.camera import NominalCamera, PinholeCamera
from vlascope_gym.agents.scripted.perception import (
    BOX_CENTROID_HEIGHT,
    PLATE_BIAS,
    PLATE_CENTROID_HEIGHT,
    RAMEKIN_CENTROID_HEIGHT,
    Perception,
    SceneEstimate,
)
from vlascope_gym.envs.tasks import TABLE_OFFSET, TABLE_REGIONS

__all__ = [
    "LANDMARKS",
    "SHAPES",
    "Matches",
    "CameraEstimate",
    "landmark_matches",
    "hull_spread",
    "fit_camera",
    "calibrate",
]


def _at(region: str, height: float, bias=(0.0, 0.0)) -> np.ndarray:
    xy = np.asarray(TABLE_REGIONS[region].center) + TABLE_OFFSET[:2] + bias
    return np.array([*xy, height])


LANDMARKS: dict[str, np.ndarray] = {
    "plate": _at("plate", PLATE_CENTROID_HEIGHT, PLATE_BIAS[:2]),
    "ramekin": _at("ramekin", RAMEKIN_CENTROID_HEIGHT),
    "cookie_box": _at("box", BOX_CENTROID_HEIGHT),
    "flat_stove": _at("stove", prior.STOVE_TOP),
    "wooden_cabinet": _at("cabinet", prior.CABINET_TOP),
}
"""Landmark -> the world point whose image is that detection's ``uv``, where it usually is."""


def _ring(centre, radius: float, heights, n: int = 16) -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.array(
        [
            [centre[0] + radius * np.cos(t), centre[1] + radius * np.sin(t), z]
            for z in heights
            for t in a
        ]
    )


def _box(centre, yaw: float, half, heights) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array(
        [
            [
                centre[0] + c * a * half[0] - s * b * half[1],
                centre[1] + s * a * half[0] + c * b * half[1],
                z,
            ]
            for a in (-1, 1)
            for b in (-1, 1)
            for z in heights
        ]
    )


SHAPES: dict[str, np.ndarray] = {
    "plate": _ring(LANDMARKS["plate"][:2] - PLATE_BIAS[:2], prior.PLATE_RADIUS, [prior.PLATE_TOP]),
    "ramekin": _ring(
        LANDMARKS["ramekin"], prior.RAMEKIN_RADIUS, [prior.TABLE_Z, prior.RAMEKIN_TOP]
    ),
    "cookie_box": _box(
        LANDMARKS["cookie_box"], prior.BOX_YAW, prior.BOX_HALF, [prior.TABLE_Z, prior.BOX_TOP]
    ),
}
"""Landmark -> world points outlining it (their image's convex hull is the blob it makes)."""

# In distribution the landmarks' jitter (+-1 cm) shows as 1-6 px at 256 px; a mismatch above
# this RMS means the camera (or the scene) is not where the agent learned it.
_AGREE_PX = 8.0
_PRIOR_RAD = 0.6  # weak pull toward the nominal pose: this much rotation costs as much as
_PRIOR_M = 0.6  # this much displacement, and as one pixel of reprojection error
_ROBUST_PX = 4.0  # beyond this a landmark's error counts linearly (a confused detection)
_START_AZIMUTHS = np.deg2rad([0.0, -20.0, 20.0, -40.0, 40.0, -60.0, 60.0, -80.0, 80.0])
_MIN_LANDMARKS = 3
_SHAPE_WEIGHT = 1.0  # a pixel of a blob's spread counts as much as one of its centroid


@dataclass(frozen=True)
class CameraEstimate:
    """The camera the agent uses for an episode and how it got it.

    Attributes:
        camera: the camera to back-project with.
        adopted: whether it is a fitted camera (False: the nominal one).
        landmarks: how many landmarks the final detection matched.
        rms_nominal: RMS reprojection error (px at 256 px) of those with the nominal camera.
        rms: the same with ``camera``.
        rotation: angle (rad) between ``camera`` and the nominal camera.
        displacement: distance (m) between their positions.
    """

    camera: PinholeCamera
    adopted: bool
    landmarks: int
    rms_nominal: float
    rms: float
    rotation: float
    displacement: float


@dataclass(frozen=True)
class Matches:
    """The landmarks one frame shows: centroids ``uv (n, 2)`` of ``model (n, 3)`` points, and
    for those with an outline (:data:`SHAPES`), the blob's shape to compare."""

    names: tuple[str, ...]
    uv: np.ndarray
    model: np.ndarray
    shapes: tuple[tuple[np.ndarray, np.ndarray], ...]  # (outline points, blob covariance)

    def __len__(self) -> int:
        return len(self.names)


def landmark_matches(scene: SceneEstimate) -> Matches:
    """The landmarks the scene shows unoccluded."""
    names, uv, model, shapes = [], [], [], []
    for name, point in LANDMARKS.items():
        blob = scene.object(name)
        if blob is None or blob.occluded or not np.all(np.isfinite(blob.uv)):
            continue
        names.append(name)
        uv.append(blob.uv)
        model.append(point)
        if name in SHAPES and blob.area > 1:
            shapes.append((SHAPES[name], blob.spread))
    return Matches(tuple(names), np.reshape(uv, (-1, 2)), np.reshape(model, (-1, 3)), tuple(shapes))


def hull_spread(camera: PinholeCamera, outline: np.ndarray) -> np.ndarray | None:
    """Covariance ``(2, 2)`` (px^2) of the filled hull of the outline's image, as
    :attr:`~.perception.Blob.spread` measures a blob; None if it is not all in front."""
    uv = camera.project(outline)
    if not np.all(np.isfinite(uv)):
        return None
    return _polygon_covariance(uv[_hull_order(uv)])


def _hull_order(uv: np.ndarray) -> np.ndarray:
    """Indices of the convex hull's vertices of ``uv (n, 2)``, in order round it."""
    return cv2.convexHull(uv.astype(np.float32), returnPoints=False).ravel()


def _polygon_covariance(poly: np.ndarray) -> np.ndarray | None:
    """Covariance of the area of a simple polygon ``(n, 2)``, in float64 (Green's theorem).

    The camera fit differentiates this by finite differences of about 1e-8 of a pixel, so it
    must be smooth at that scale: OpenCV's moments of float32 points are not (their rounding,
    1e-5 px, turned the Jacobian into noise and the fit into a local minimum on some numpy and
    scipy versions). Only the hull's vertex order comes from OpenCV; it changes in jumps, and
    where it does the area moments are continuous.
    """
    p = poly - poly.mean(axis=0)  # centred: the products below lose nothing to cancellation
    x, y = p[:, 0], p[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = cross.sum() / 2.0
    if abs(area) <= 1e-6:
        return None
    cx = ((x + xn) * cross).sum() / (6.0 * area)
    cy = ((y + yn) * cross).sum() / (6.0 * area)
    sxx = ((x * x + x * xn + xn * xn) * cross).sum() / (12.0 * area) - cx * cx
    syy = ((y * y + y * yn + yn * yn) * cross).sum() / (12.0 * area) - cy * cy
    sxy = ((x * yn + 2 * x * y + 2 * xn * yn + xn * y) * cross).sum() / (24.0 * area) - cx * cy
    return np.array([[sxx, sxy], [sxy, syy]])


def _spread_features(cov: np.ndarray) -> np.ndarray:
    """``[sd_u, sd_v, corr * 10]`` (px) of a covariance: comparable in pixels."""
    su, sv = np.sqrt(max(cov[0, 0], 1e-9)), np.sqrt(max(cov[1, 1], 1e-9))
    return np.array([su, sv, 10.0 * cov[0, 1] / (su * sv)])


def _rms(camera: PinholeCamera, matches: Matches) -> float:
    """RMS distance (px at 256 px) between the landmarks' centroids and their model's image."""
    if len(matches) == 0:
        return float("nan")
    err = camera.project(matches.model) - matches.uv
    err = np.where(np.isfinite(err), err, camera.size)  # behind the camera: far off
    return float(np.sqrt(np.mean(np.sum(err**2, axis=1))) * 256.0 / camera.size)


def _errors(camera: PinholeCamera, matches: Matches) -> np.ndarray:
    """Centroid and shape mismatches (px at 256 px) of every landmark, one vector."""
    scale = 256.0 / camera.size
    out = [((camera.project(matches.model) - matches.uv) * scale).ravel()]
    for outline, spread in matches.shapes:
        model = hull_spread(camera, outline)
        if model is None:
            out.append(np.full(3, 256.0))
        else:
            diff = _spread_features(model) - _spread_features(spread)
            out.append(_SHAPE_WEIGHT * diff * scale)
    err = np.concatenate(out)
    return np.where(np.isfinite(err), err, 256.0)


def _rotvec(matrix: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.ascontiguousarray(matrix))[0].ravel()


def _matrix(rotvec: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(rotvec, dtype=float).reshape(3, 1))[0]


def _orbit(camera: PinholeCamera, azimuth: float) -> PinholeCamera:
    """``camera`` carried round the vertical axis through the table's centre."""
    turn = _matrix([0.0, 0.0, azimuth])
    pivot = np.array([*prior.TABLE_CENTER, prior.TABLE_Z])
    pos = pivot + turn @ (camera.pos - pivot)
    return PinholeCamera(camera.size, pos=pos, rotation=turn @ camera.rotation, fovy=camera.fovy)


def fit_camera(matches: Matches, start: PinholeCamera, nominal: PinholeCamera) -> PinholeCamera:
    """The camera pose that best shows the landmarks as ``matches`` saw them, from ``start``.

    Robust (soft L1) least squares on the centroids' and shapes' mismatches in pixels, plus a
    weak pull toward ``nominal`` so that few landmarks still give one answer.
    """
    r0 = nominal.rotation

    def camera(x) -> PinholeCamera:
        return PinholeCamera(start.size, pos=x[3:], rotation=_matrix(x[:3]) @ r0, fovy=start.fovy)

    def residuals(x):
        pull = np.concatenate([x[:3] / _PRIOR_RAD, (x[3:] - nominal.pos) / _PRIOR_M])
        return np.concatenate([_errors(camera(x), matches), pull])

    x0 = np.concatenate([_rotvec(start.rotation @ r0.T), start.pos])
    fit = least_squares(residuals, x0, loss="soft_l1", f_scale=_ROBUST_PX, max_nfev=100)
    return camera(fit.x)


def _best_fit(matches: Matches, nominal: PinholeCamera, starts) -> PinholeCamera:
    fits = [fit_camera(matches, s, nominal) for s in starts]
    return min(fits, key=lambda cam: float(np.sum(_errors(cam, matches) ** 2)))


def calibrate(image: np.ndarray, robot_state: np.ndarray, size: int) -> CameraEstimate:
    """The camera for an episode, from its first ``agentview`` frame (env orientation)."""
    nominal = NominalCamera(size)
    matches = landmark_matches(Perception(size, nominal).perceive(image, robot_state))
    kept = _kept(nominal, matches)
    if len(matches) < _MIN_LANDMARKS or kept.rms_nominal <= _AGREE_PX:
        return kept
    camera = _best_fit(matches, nominal, [_orbit(nominal, a) for a in _START_AZIMUTHS])
    # Detect again through the fitted camera: sizes and shapes judged on the right plane
    # find landmarks (or reject false ones) that the nominal camera misjudged.
    again = landmark_matches(Perception(size, camera).perceive(image, robot_state))
    if len(again) >= _MIN_LANDMARKS:
        matches = again
        camera = _best_fit(matches, nominal, [camera, nominal])
    kept, rms = _kept(nominal, matches), _rms(camera, matches)
    if not rms < kept.rms_nominal:
        return kept
    turn = float(np.linalg.norm(_rotvec(camera.rotation @ nominal.rotation.T)))
    moved = float(np.linalg.norm(camera.pos - nominal.pos))
    return CameraEstimate(camera, True, len(matches), kept.rms_nominal, rms, turn, moved)


def _kept(nominal: PinholeCamera, matches: Matches) -> CameraEstimate:
    """The estimate that keeps the nominal camera, judged on ``matches``."""
    rms = _rms(nominal, matches)
    return CameraEstimate(nominal, False, len(matches), rms, rms, 0.0, 0.0)
