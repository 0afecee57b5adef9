"""The Panda hand's rim grasp of a black bowl: the motion constants and the grasp planner.

Shared by :class:`~vlascope_gym.agents.oracle.OracleAgent` (which plans from the simulator's
collision geometry) and :class:`~vlascope_gym.agents.scripted.ScriptedAgent` (which plans
from what it perceives): both grasp one finger inside the bowl and one outside, around the
rim's vertical lip, and carry the bowl at a height that clears the scene.

Obstacles are *footprints* on the table: ``("box", centre (2,), axes (2x2, columns the
box's local x and y), half sizes (2,), top z)`` for upright boxes, ``("disc", centre (2,),
radius, top z)`` for anything else.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vlascope_gym.envs.objects import BOWL_RIM_RADIUS, BOWL_WALL

__all__ = [
    "PHASES",
    "GRASP_DEPTH",
    "CLEARANCE",
    "CARRY_Z",
    "PRESS",
    "REACH",
    "LIFT",
    "RIM_RADIUS",
    "GraspPlan",
    "plan_grasp",
    "hand_clearance",
    "rotation_error",
    "reached",
    "fingers_settled",
    "box_footprint",
    "disc_footprint",
]

PHASES = ("approach", "descend", "close", "lift", "carry", "lower", "release", "retreat")
"""The phases of a pick-and-place, in order."""

# Where the grip site goes relative to the bowl's rim: this deep below the rim's top the finger
# pads cover the vertical lip without the fingertips reaching the slanted flank.
GRASP_DEPTH = 0.010
CLEARANCE = 0.07  # hand height above the rim while approaching
CARRY_Z = 1.18  # lowest carrying height (world z) of the grip site
PRESS = 0.004  # lower the bowl this far into its goal's top before opening
# Comfortable horizontal distances of the grip site from the robot's base: farther, the arm is
# stretched straight; nearer, the elbow is folded to its limit (the stove sits there).
REACH = (0.35, 0.72)
LIFT = 0.07  # rise straight up this far before moving sideways (clears drawer walls)
MIN_CLEARANCE = 0.0  # between the open hand's bounding boxes and other objects at the grasp
RIM_RADIUS = BOWL_RIM_RADIUS - BOWL_WALL / 2
"""Radius of the bowl's vertical lip (mid-wall), where the fingers close."""

# The open Panda hand in the grip site's frame (x: the fingers' closing axis, z: up here):
# rectangles (x_lo, x_hi, y_lo, y_hi) and the height of their lowest point above the site.
HAND_PARTS = (
    ((-0.104, 0.104, -0.032, 0.032), 0.026),  # the hand
    ((0.038, 0.054, -0.01, 0.01), -0.012),  # each fingertip, open
    ((-0.054, -0.038, -0.01, 0.01), -0.012),
    ((0.038, 0.066, -0.011, 0.011), 0.01),  # each finger above its tip
    ((-0.066, -0.038, -0.011, 0.011), 0.01),
)
YAW_CANDIDATES = np.deg2rad([0.0, 22.5, -22.5, 45.0, -45.0, 67.5, -67.5, 90.0])


@dataclass(frozen=True)
class GraspPlan:
    """The hand's orientation for the grasp and where on the rim it closes.

    Attributes:
        jaw: unit xy direction of the fingers' closing axis.
        side: which end of the rim along ``jaw`` (+1 or -1) the grip site goes to.
        rotation: the hand's world rotation matrix to hold (the start turned by the yaw).
        clearance: least distance from the open hand at the grasp to an obstacle (m).
    """

    jaw: np.ndarray
    side: int
    rotation: np.ndarray
    clearance: float

    def grasp_xy(self, bowl_xy: np.ndarray) -> np.ndarray:
        """Where the grip site goes for a bowl centred at ``bowl_xy``."""
        return np.asarray(bowl_xy)[:2] + self.side * RIM_RADIUS * self.jaw


def plan_grasp(
    start_rotation: np.ndarray,
    bowl_xy: np.ndarray,
    goal_xy: np.ndarray,
    rim_top: float,
    obstacles: list[tuple],
    base_xy: np.ndarray,
) -> GraspPlan:
    """Choose the hand's yaw and the rim side to grasp.

    Among candidate yaws (multiples of 22.5 degrees from the start) and both sides, those
    whose open hand, lowered to the grasp, stays clear of every obstacle; of those, the one
    needing the least turn, unless it puts the hand out of comfortable reach (:data:`REACH`
    from ``base_xy``) at the grasp or when the bowl is over the goal.
    """
    jaw0 = start_rotation[:2, 0] / max(np.linalg.norm(start_rotation[:2, 0]), 1e-9)
    bowl_xy, goal_xy, base_xy = (
        np.asarray(a, dtype=float)[:2] for a in (bowl_xy, goal_xy, base_xy)
    )
    grasp_z = rim_top - GRASP_DEPTH
    best = None
    for yaw in YAW_CANDIDATES:
        c, s = np.cos(yaw), np.sin(yaw)
        jaw = np.array([c * jaw0[0] - s * jaw0[1], s * jaw0[0] + c * jaw0[1]])
        for side in (1, -1):
            grasp = bowl_xy + side * RIM_RADIUS * jaw
            clearance = hand_clearance(grasp, jaw, grasp_z, obstacles)
            reach_pick = np.linalg.norm(grasp - base_xy)
            reach_place = np.linalg.norm(goal_xy + (grasp - bowl_xy) - base_xy)
            beyond = sum(max(0.0, REACH[0] - r, r - REACH[1]) for r in (reach_pick, reach_place))
            cost = 0.5 * abs(yaw) + 20.0 * beyond
            key = (clearance < MIN_CLEARANCE, cost)
            if best is None or key < best[0]:
                best = (key, yaw, jaw, side, clearance)
    _, yaw, jaw, side, clearance = best
    c, s = np.cos(yaw), np.sin(yaw)
    turn = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return GraspPlan(jaw, side, turn @ start_rotation, clearance)


def hand_clearance(grasp: np.ndarray, jaw: np.ndarray, grasp_z: float, footprints) -> float:
    """Least horizontal distance between the open hand at the grasp and an obstacle that rises
    above the hand part's lowest point (negative: they overlap)."""
    across = np.array([-jaw[1], jaw[0]])
    least = np.inf
    for (x_lo, x_hi, y_lo, y_hi), above in HAND_PARTS:
        u = np.linspace(x_lo, x_hi, 9)
        v = np.linspace(y_lo, y_hi, 3)
        uu, vv = np.meshgrid(u, v)
        points = grasp + uu.reshape(-1, 1) * jaw + vv.reshape(-1, 1) * across
        bottom = grasp_z + above
        for fp in footprints:
            if fp[-1] <= bottom:
                continue
            if fp[0] == "box":
                _, centre, axes, half, _ = fp
                local = np.abs((points - centre) @ axes) - half
                outside = np.linalg.norm(np.maximum(local, 0.0), axis=1)
                inside = np.minimum(local.max(axis=1), 0.0)
                dist = outside + inside
            else:
                _, centre, radius, _ = fp
                dist = np.linalg.norm(points - centre, axis=1) - radius
            least = min(least, float(dist.min()))
    return least


def rotation_error(hold: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Axis-angle (world frame) that turns a hand at rotation ``current`` to ``hold``."""
    r = hold @ current.T
    angle = np.arccos(np.clip((np.trace(r) - 1) / 2, -1.0, 1.0))
    if angle < 1e-6:
        return np.zeros(3)
    axis = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return axis / (2 * np.sin(angle)) * angle


def reached(current, target, tol: float) -> bool:
    """Whether ``current`` is within ``tol`` (Euclidean) of ``target``."""
    return bool(np.linalg.norm(np.asarray(target) - np.asarray(current)) < tol)


def fingers_settled(
    previous: np.ndarray | None, current: np.ndarray, phase_steps: int, tolerance: float = 2e-4
) -> bool:
    """Whether the finger joints stopped moving (closed on the rim, or fully open or closed).

    ``previous`` and ``current`` are the finger positions one step apart (``previous`` None
    at a phase's start); settled is a step's movement below ``tolerance`` (m). Not before
    the phase's 4th step: the fingers are still at rest the first steps after a new gripper
    command.
    """
    return (
        phase_steps >= 4
        and previous is not None
        and float(np.max(np.abs(current - previous))) < tolerance
    )


def box_footprint(centre, yaw: float, half, top: float) -> tuple:
    """The footprint of an upright box turned by ``yaw`` about z."""
    c, s = np.cos(yaw), np.sin(yaw)
    axes = np.array([[c, -s], [s, c]])
    return ("box", np.asarray(centre, dtype=float)[:2], axes, np.asarray(half, float), float(top))


def disc_footprint(centre, radius: float, top: float) -> tuple:
    """The footprint of a round object (or any object's bounding circle)."""
    return ("disc", np.asarray(centre, dtype=float)[:2], float(radius), float(top))
