"""What the scripted agent knows about the scene before it looks: a policy's learned prior.

A VLA trained on LIBERO-Spatial has seen thousands of frames of the same table, so it
"knows" the objects' sizes, the heights of the surfaces a bowl can stand on and where the
robot stands. The scripted agent holds that knowledge as constants taken from the scene's
*specification* (object dimensions, the task regions' geometry), never from a running
simulator; tests check them against the built scene. Shifts that change the scene (a moved
region, a moved camera) therefore make this prior wrong, as they make a VLA's.
"""

from __future__ import annotations

import numpy as np

from vlascope_gym.envs import objects
from vlascope_gym.envs.objects import BOWL_HEIGHT, BOWL_RIM_RADIUS, BOWL_WALL
from vlascope_gym.envs.tasks import TABLE_OFFSET, TABLE_REGIONS

__all__ = [
    "SUPPORT_HEIGHTS",
    "SUPPORTS",
    "TABLE_Z",
    "TABLE_CENTER",
    "BOWL_HEIGHT",
    "BOWL_GRASP_RADIUS",
    "BOWL_SILHOUETTE_HEIGHT",
    "BOWL_CORE_HEIGHT",
    "BOWL_DRAWER_HEIGHT",
    "PLATE_TOP",
    "PLATE_RADIUS",
    "RAMEKIN_RADIUS",
    "RAMEKIN_TOP",
    "BOX_TOP",
    "BOX_HALF",
    "BOX_YAW",
    "STOVE_HALF",
    "CABINET_HALF",
    "CABINET_YAW",
    "DRAWER_HALF",
    "DRAWER_TOP",
    "DRAWER_OPEN",
    "STOVE_TOP",
    "STOVE_GLASS_HALF",
    "BOWL_RIM_RADIUS",
    "CABINET_TOP",
    "DRAWER_FLOOR",
    "ROBOT_BASE",
    "ROBOT_SHOULDER",
    "HOME_GRIP_SITE",
    "HOME_ROTATION",
]

TABLE_Z = float(TABLE_OFFSET[2])
"""World height of the table top (m)."""

TABLE_CENTER = np.array([TABLE_REGIONS["table_center"].center[0], 0.0]) + TABLE_OFFSET[:2]
"""World ``(x, y)`` of "the table center" as the tasks use it (its region's centre)."""

PLATE_TOP = TABLE_Z + 0.006  # the flat disc a bowl rests on (its rim is 8 mm higher)
PLATE_RADIUS = objects.Plate.RADIUS
RAMEKIN_RADIUS = objects.Ramekin.RADIUS
RAMEKIN_TOP = TABLE_Z + objects.Ramekin.HEIGHT
BOX_HALF = objects.CookieBox.HALF_SIZE
BOX_TOP = TABLE_Z + 2 * BOX_HALF[2]  # it lies flat
BOX_YAW = float(np.mean(TABLE_REGIONS["box"].yaw))
STOVE_HALF = objects.FlatStove.HALF_SIZE
STOVE_TOP = TABLE_Z + 2 * STOVE_HALF[2]
STOVE_GLASS_HALF = (STOVE_HALF[0] - 0.006, STOVE_HALF[1] - 0.006)  # the dark glass on top
CABINET_HALF = objects.WoodenCabinet.HALF_SIZE
CABINET_TOP = TABLE_Z + 2 * CABINET_HALF[2]
CABINET_YAW = float(np.mean(TABLE_REGIONS["cabinet"].yaw))
"""The cabinet's usual yaw: its front (local +x, where the drawer opens) faces the robot."""
DRAWER_HALF = objects.WoodenCabinet.DRAWER_HALF
DRAWER_OPEN = objects.WoodenCabinet.DRAWER_OPEN  # how far the tasks open it (m)
DRAWER_FLOOR = TABLE_Z + 0.18  # the top drawer's floor, 8 cm below the cabinet's top face
DRAWER_TOP = DRAWER_FLOOR - 0.006 + 2 * DRAWER_HALF[2]  # the drawer's walls' top edge

SUPPORT_HEIGHTS: dict[str, float] = {
    "table": TABLE_Z,
    "flat_stove": STOVE_TOP,
    "cookie_box": BOX_TOP,
    "ramekin": RAMEKIN_TOP,
    "drawer": DRAWER_FLOOR,
    "wooden_cabinet": CABINET_TOP,
}
"""Height (world z, m) of each surface a bowl can stand on in LIBERO-Spatial."""

SUPPORTS: tuple[str, ...] = tuple(SUPPORT_HEIGHTS)

BOWL_GRASP_RADIUS = BOWL_RIM_RADIUS - BOWL_WALL / 2
"""Radius of the bowl's vertical lip (mid-wall), where the fingers close."""

BOWL_SILHOUETTE_HEIGHT = 0.032
"""Height above a bowl's bottom at which the centroid of its dark silhouette in the
``agentview`` image back-projects onto the bowl's axis (fitted on in-distribution frames:
the visible part of a bowl seen from 35-45 degrees above is mostly its far inner wall)."""

BOWL_CORE_HEIGHT = 0.008
"""The same for the centroid of only its darkest pixels (used on the dark stove glass): the
shaded band under its rim and the bottom of its inside."""

BOWL_DRAWER_HEIGHT = 0.038
"""The same for a bowl in the open drawer, whose front wall hides the bowl's lower half."""

ROBOT_BASE = np.array([-0.66, 0.0, 0.912])
"""World position of the robot's base (fixed to the table's edge)."""

ROBOT_SHOULDER = ROBOT_BASE + [0.0, 0.0, 0.33]
"""Roughly where the arm rises from: the upper arm is always between it and the hand."""

HOME_GRIP_SITE = np.array([-0.2084584, 0.0, 1.1732652])
"""World position of the grip site in LIBERO's home pose, where every LIBERO-Spatial
episode starts (the robot's initial joint positions; the same in every task and init
state)."""

HOME_ROTATION = np.array([-2.1920543, -2.1931341, 0.0622711])
"""The hand's orientation (axis-angle, world frame) in that home pose: pointing down."""
