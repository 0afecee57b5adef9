"""The perceived scene as the grasp planner's obstacles.

:func:`obstacle_footprints` turns a :class:`~.perception.SceneEstimate` into the footprints
of :mod:`vlascope_gym.agents.grasp`, from each object's estimated position and its known
size (:mod:`.prior`). The cookie box, the stove and the cabinet are taken at their usual
yaw (the agent does not estimate orientations); the cabinet's open drawer adds its four
walls. Objects the agent did not see are not obstacles: it may run into them.
"""

from __future__ import annotations

import numpy as np

from vlascope_gym.agents.grasp import box_footprint, disc_footprint
from vlascope_gym.agents.scripted import prior
from vlascope_gym.agents.scripted.perception import SceneEstimate

__all__ = ["obstacle_footprints"]

_WALL = 0.006  # the drawer's wall thickness
_OPEN = 0.03  # wood this far past the cabinet's front means the drawer is open


def obstacle_footprints(scene: SceneEstimate, exclude: int | None = None) -> list[tuple]:
    """Footprints of every perceived object but the bowl ``scene.bowls[exclude]``; objects a
    badly fitted camera puts nowhere on the table (not ``placed``) are left out."""
    out = []
    for i, bowl in enumerate(scene.bowls):
        if i != exclude and bowl.placed:
            top = bowl.world[2] + prior.BOWL_HEIGHT
            out.append(disc_footprint(bowl.world, prior.BOWL_RIM_RADIUS, top))

    def seen(blob) -> bool:
        return blob is not None and blob.placed

    if seen(scene.plate):
        out.append(disc_footprint(scene.plate.world, prior.PLATE_RADIUS, prior.PLATE_TOP + 0.008))
    if seen(scene.ramekin):
        out.append(disc_footprint(scene.ramekin.world, prior.RAMEKIN_RADIUS, prior.RAMEKIN_TOP))
    if seen(scene.cookie_box):
        box = scene.cookie_box
        out.append(box_footprint(box.world, prior.BOX_YAW, prior.BOX_HALF[:2], prior.BOX_TOP))
    if seen(scene.flat_stove):
        stove = scene.flat_stove
        out.append(box_footprint(stove.world, 0.0, prior.STOVE_HALF[:2], prior.STOVE_TOP))
    cabinet = scene.wooden_cabinet
    if seen(cabinet):
        yaw = prior.CABINET_YAW
        out.append(box_footprint(cabinet.world, yaw, prior.CABINET_HALF[:2], prior.CABINET_TOP))
        if cabinet.drawer_opening > _OPEN:
            # The opening is judged only roughly (the drawer's far walls hide below the lit
            # top): an open drawer is taken to be open by its usual amount.
            out += _drawer_walls(cabinet.world[:2], yaw, prior.DRAWER_OPEN)
    return out


def _drawer_walls(centre: np.ndarray, yaw: float, opening: float) -> list[tuple]:
    """The open drawer's four walls, in the cabinet's frame moved out by ``opening``."""
    c, s = np.cos(yaw), np.sin(yaw)
    to_world = np.array([[c, -s], [s, c]])
    dx, dy, _ = prior.DRAWER_HALF
    walls = (
        ((opening + dx - _WALL / 2, 0.0), (_WALL / 2, dy)),  # the front (with its panel)
        ((opening - dx + _WALL / 2, 0.0), (_WALL / 2, dy)),  # the back
        ((opening, dy - _WALL / 2), (dx, _WALL / 2)),
        ((opening, -dy + _WALL / 2), (dx, _WALL / 2)),
    )
    return [
        box_footprint(centre + to_world @ np.array(local), yaw, half, prior.DRAWER_TOP)
        for local, half in walls
    ]
