"""Where the scripted agent believes its hand is: the home pose moved by the motion it felt.

OpenVLA reads no proprioception: the image and the instruction are its only inputs, and it
was fine-tuned on demonstrations that all start from LIBERO's home pose. Where its hand is
at the start is something it never had to find out. :class:`HandOdometry` gives the
scripted agent the same blind spot. It takes the episode's first pose to be
:data:`~.prior.HOME_GRIP_SITE` / :data:`~.prior.HOME_ROTATION` and tracks the hand from
there by the motion ``robot_state`` reports since the first frame, never by its absolute
pose. In distribution the start *is* home (to float32 precision, in every task and init
state), so the belief is the reported pose exactly. Under a robot shift the whole episode
is off by the start's displacement (2-4 cm at level 1, 12-23 cm at level 5): the agent
reaches for the bowl with a hand that is not where it thinks, and masks the wrong part of
the image as its own arm.
"""

from __future__ import annotations

import cv2
import numpy as np

from vlascope_gym.agents.scripted import prior

__all__ = ["HandOdometry"]


class HandOdometry:
    """The agent's belief about its grip site: ``home`` moved by the motion since the start.

    Call it once per observation with ``robot_state`` (grip site xyz, axis-angle, two
    finger positions); it returns the same layout with the pose the agent believes. A start
    within ``tolerance`` of home is home, and the reported state passes through unchanged
    (so an in-distribution episode is exactly what it would be with absolute
    proprioception). Otherwise position and orientation are composed in the world frame,
    as the OSC controller applies the commands: ``p = home + (p_t - p_0)`` and
    ``R = (R_t R_0^T) R_home``. The fingers are always read as reported.

    Args:
        home_position: the grip site's believed start position (world, m).
        home_rotvec: its believed start orientation (axis-angle, rad).
        tolerance: how close (m, and rad for the orientation) a start must be to home to
            count as home.

    Example:
        >>> import numpy as np
        >>> from vlascope_gym.agents.scripted.odometry import HandOdometry
        >>> odometry = HandOdometry(home_position=[0.0, 0.0, 1.0], home_rotvec=[0.0, 0.0, 0.0])
        >>> odometry(np.array([0.1, 0.0, 1.0, 0, 0, 0, 0.04, -0.04]))[:3].round(3)
        array([0., 0., 1.])
        >>> odometry(np.array([0.15, 0.0, 1.0, 0, 0, 0, 0.04, -0.04]))[:3].round(3)
        array([0.05, 0.  , 1.  ])
        >>> odometry.start_error.round(3)
        array([0.1, 0. , 0. ])
    """

    def __init__(
        self,
        home_position=prior.HOME_GRIP_SITE,
        home_rotvec=prior.HOME_ROTATION,
        tolerance: float = 1e-4,
    ):
        self.home_position = _vector(home_position, "home_position")
        self.home_rotvec = _vector(home_rotvec, "home_rotvec")
        if not (np.isfinite(tolerance) and tolerance >= 0):
            raise ValueError(f"tolerance must be a finite number >= 0; got {tolerance!r}")
        self.tolerance = float(tolerance)
        self._home_rotation = cv2.Rodrigues(self.home_rotvec)[0]
        self.reset()

    def reset(self) -> None:
        """Forget the episode: the next state is the start."""
        self._start: np.ndarray | None = None
        self._start_rotation: np.ndarray | None = None
        self.at_home: bool | None = None

    @property
    def start_error(self) -> np.ndarray | None:
        """The reported start position minus home (m): how far off the belief is all
        episode; for diagnostics, since the agent itself acts on the belief only."""
        return None if self._start is None else self._start[:3] - self.home_position

    def __call__(self, robot_state: np.ndarray) -> np.ndarray:
        state = np.asarray(robot_state, dtype=float)
        if self._start is None:
            self._start = state.copy()
            self._start_rotation = cv2.Rodrigues(state[3:6])[0]
            turned = cv2.Rodrigues(self._start_rotation @ self._home_rotation.T)[0].ravel()
            self.at_home = bool(
                np.linalg.norm(state[:3] - self.home_position) <= self.tolerance
                and np.linalg.norm(turned) <= self.tolerance
            )
        if self.at_home:
            return state
        believed = state.copy()
        believed[:3] = self.home_position + (state[:3] - self._start[:3])
        rotation = cv2.Rodrigues(state[3:6])[0] @ self._start_rotation.T @ self._home_rotation
        believed[3:6] = cv2.Rodrigues(rotation)[0].ravel()
        return believed


def _vector(value, name: str) -> np.ndarray:
    v = np.asarray(value, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be 3 finite numbers; got {value!r}")
    return v
