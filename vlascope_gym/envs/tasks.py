"""The ten LIBERO-Spatial tasks: placement regions, task specs and the fixed initial states.

Every task shares one scene (two black bowls, a plate, a ramekin, a cookie box, a wooden
cabinet, a flat stove); tasks differ only in where the two bowls start and in whether the
cabinet's top drawer is open. The instructions are LIBERO's, word for word.

Regions are given in the *table frame*: the origin is the centre of the table top
(world ``TABLE_OFFSET``), x points away from the robot, y to the robot's left, z up.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

__all__ = [
    "Region",
    "ObjectRegion",
    "TaskSpec",
    "TABLE_OFFSET",
    "TABLE_REGIONS",
    "OBJECT_REGIONS",
    "LIBERO_SPATIAL_TASKS",
    "NUM_INIT_STATES",
    "SCENE_OBJECTS",
    "FIXTURES",
    "init_state_unit_draws",
    "get_task",
]

TABLE_OFFSET = (0.0, 0.0, 0.90)
"""World position of the table frame's origin: the centre of the table top."""

NUM_INIT_STATES = 50
"""How many fixed initial states each task has (``options={"init_state_id": i}``)."""

SCENE_OBJECTS = (
    "flat_stove",
    "wooden_cabinet",
    "plate",
    "ramekin",
    "cookie_box",
    "bowl_1",
    "bowl_2",
)
"""The task objects, in placement order (a host is placed before what stands on it)."""

FIXTURES = ("flat_stove", "wooden_cabinet")
"""Objects fixed to the table (no free joint); their pose is set in the model at each reset."""


@dataclass(frozen=True)
class Region:
    """An axis-aligned rectangle on the table (table frame) and a yaw interval.

    An object placed in the region gets ``center + u * half_extent`` with ``u`` uniform in
    [-1, 1]^2 and a yaw uniform in ``yaw`` (radians about world z).
    """

    center: tuple[float, float]
    half_extent: tuple[float, float] = (0.01, 0.01)
    yaw: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self):
        if len(self.center) != 2 or len(self.half_extent) != 2 or len(self.yaw) != 2:
            raise ValueError(
                f"Region needs center=(x, y), half_extent=(hx, hy) and yaw=(lo, hi); got "
                f"center={self.center}, half_extent={self.half_extent}, yaw={self.yaw}"
            )
        if min(self.half_extent) < 0 or self.yaw[1] < self.yaw[0]:
            raise ValueError(
                f"Region needs non-negative half_extent and yaw lo <= hi; got "
                f"half_extent={self.half_extent}, yaw={self.yaw}"
            )

    def sample(self, u: np.ndarray) -> tuple[float, float, float]:
        """Map three unit draws (two in [-1, 1], one in [0, 1]) to ``(x, y, yaw)``."""
        x = self.center[0] + u[0] * self.half_extent[0]
        y = self.center[1] + u[1] * self.half_extent[1]
        yaw = self.yaw[0] + u[2] * (self.yaw[1] - self.yaw[0])
        return float(x), float(y), float(yaw)


@dataclass(frozen=True)
class ObjectRegion:
    """A region on (or in) another object: ``region`` is in the host's frame, where the host is
    an object of the scene and ``surface`` names which of its surfaces (``"top"``, or
    ``"drawer"`` for the cabinet's top drawer floor). The guest's yaw is the host's plus the
    region's yaw."""

    host: str
    surface: str
    region: Region


TABLE_REGIONS: Mapping[str, Region] = MappingProxyType(
    {
        "plate": Region((0.06, 0.20)),
        "next_to_plate": Region((0.01, 0.31)),
        # The cookie box's yaw is not given by the task list; -59 degrees turns its short side
        # toward next_to_box, so that a bowl there clears it.
        "box": Region((0.07, 0.03), yaw=(-1.06, -1.0)),
        "next_to_box": Region((0.13, -0.07)),
        "between_plate_ramekin": Region((-0.05, 0.20)),
        "ramekin": Region((-0.20, 0.20)),
        "next_to_ramekin": Region((-0.18, 0.32)),
        "table_center": Region((-0.075, 0.0), (0.025, 0.01)),
        "cabinet": Region((0.03, -0.27), yaw=(2.661, 2.724)),
        "stove": Region((-0.41, -0.14)),
    }
)
"""LIBERO-Spatial's placement regions on the table (table frame, metres and radians)."""

OBJECT_REGIONS: Mapping[str, ObjectRegion] = MappingProxyType(
    {
        "on_cookie_box": ObjectRegion("cookie_box", "top", Region((0.0, 0.0), (0.004, 0.01))),
        "on_ramekin": ObjectRegion("ramekin", "top", Region((0.0, 0.0), (0.004, 0.004))),
        "cabinet_top_side": ObjectRegion("wooden_cabinet", "top", Region((0.0, 0.0))),
        "cabinet_top_drawer": ObjectRegion(
            "wooden_cabinet", "drawer", Region((0.0, 0.0), (0.005, 0.005))
        ),
        "stove_cook_region": ObjectRegion("flat_stove", "top", Region((0.01, 0.0))),
    }
)
"""Regions on other objects (each in its host's frame)."""

_DEFAULT_PLACEMENTS = {
    "flat_stove": "stove",
    "wooden_cabinet": "cabinet",
    "plate": "plate",
    "ramekin": "ramekin",
    "cookie_box": "box",
}


@dataclass(frozen=True)
class TaskSpec:
    """One LIBERO-Spatial task.

    Attributes:
        task_id: index in LIBERO's order (0-9).
        name: LIBERO's task name (the instruction in snake case).
        instruction: LIBERO's language instruction.
        placements: object -> region name (a key of :data:`TABLE_REGIONS` or
            :data:`OBJECT_REGIONS`) for every object of the scene.
        drawer_open: whether the cabinet's top drawer starts open.
        target: the object to pick up; goal: the object to put it on.
    """

    task_id: int
    name: str
    instruction: str
    placements: Mapping[str, str]
    drawer_open: bool = False
    target: str = "bowl_1"
    goal: str = "plate"
    init_state_salt: int = field(default=20240917, repr=False)


_BOWLS = [
    ("between the plate and the ramekin", "between_plate_ramekin", "next_to_ramekin"),
    ("next to the ramekin", "next_to_ramekin", "next_to_box"),
    ("from table center", "table_center", "next_to_plate"),
    ("on the cookie box", "on_cookie_box", "cabinet_top_side"),
    ("in the top drawer of the wooden cabinet", "cabinet_top_drawer", "cabinet_top_side"),
    ("on the ramekin", "on_ramekin", "on_cookie_box"),
    ("next to the cookie box", "next_to_box", "stove_cook_region"),
    ("on the stove", "stove_cook_region", "cabinet_top_side"),
    ("next to the plate", "next_to_plate", "next_to_ramekin"),
    ("on the wooden cabinet", "cabinet_top_side", "stove_cook_region"),
]


def _make_tasks() -> tuple[TaskSpec, ...]:
    tasks = []
    for task_id, (where, bowl_1, bowl_2) in enumerate(_BOWLS):
        instruction = f"pick up the black bowl {where} and place it on the plate"
        placements = dict(_DEFAULT_PLACEMENTS, bowl_1=bowl_1, bowl_2=bowl_2)
        tasks.append(
            TaskSpec(
                task_id=task_id,
                name=instruction.replace(" ", "_"),
                instruction=instruction,
                placements=MappingProxyType(placements),
                drawer_open=bowl_1 == "cabinet_top_drawer",
            )
        )
    return tuple(tasks)


LIBERO_SPATIAL_TASKS: tuple[TaskSpec, ...] = _make_tasks()
"""The ten LIBERO-Spatial tasks in LIBERO's order."""


def get_task(task_id: int) -> TaskSpec:
    """The task with this id; a ValueError lists the valid ids otherwise."""
    valid = [t.task_id for t in LIBERO_SPATIAL_TASKS]
    if isinstance(task_id, bool) or not isinstance(task_id, (int, np.integer)):
        raise ValueError(f"task_id must be an int in {valid}; got {task_id!r}")
    if int(task_id) not in valid:
        raise ValueError(
            f"unknown task_id {task_id!r}; LIBERO-Spatial has task ids {valid}: "
            + "; ".join(f"{t.task_id}: {t.instruction!r}" for t in LIBERO_SPATIAL_TASKS)
        )
    return LIBERO_SPATIAL_TASKS[int(task_id)]


def init_state_unit_draws(task: TaskSpec, init_state_id: int) -> dict[str, np.ndarray]:
    """The unit draws (``u`` of :meth:`Region.sample`) of one fixed initial state.

    They come from the raw 64-bit output of a PCG64 generator seeded with
    ``(salt, task_id, init_state_id)``, turned into doubles here, so the fixed initial states are
    identical on every machine and every NumPy version (NumPy guarantees the bit generator's
    raw stream, not the stream of ``Generator.uniform``). Regions are applied afterwards, so a
    layout shift that moves a region moves the fixed initial states with it.
    """
    if isinstance(init_state_id, bool) or not isinstance(init_state_id, (int, np.integer)):
        raise ValueError(
            f"init_state_id must be an int in 0..{NUM_INIT_STATES - 1}; got {init_state_id!r}"
        )
    if not 0 <= int(init_state_id) < NUM_INIT_STATES:
        raise ValueError(f"init_state_id must be in 0..{NUM_INIT_STATES - 1}; got {init_state_id}")
    seq = np.random.SeedSequence([task.init_state_salt, task.task_id, int(init_state_id)])
    raw = np.random.PCG64(seq).random_raw(3 * len(SCENE_OBJECTS))
    unit = (raw >> np.uint64(11)).astype(np.float64) * (1.0 / 2**53)  # [0, 1)
    draws = {}
    for i, name in enumerate(SCENE_OBJECTS):
        u = unit[3 * i : 3 * i + 3].copy()
        u[:2] = 2.0 * u[:2] - 1.0
        draws[name] = u
    return draws
