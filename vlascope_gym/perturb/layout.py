"""The layout shift: placement regions moved, distractor objects added to the table."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from vlascope_gym.perturb.base import SceneShiftWrapper, ShiftHook


@dataclass(frozen=True)
class LayoutLevel:
    """One layout level: the largest offset of each placement region's centre (uniform in
    a disc of this radius, m) and how many distractor objects join the table."""

    max_offset_m: float
    distractors: tuple[int, int]


LAYOUT_LEVELS: dict[int, LayoutLevel] = {
    1: LayoutLevel(0.01, (0, 0)),
    2: LayoutLevel(0.02, (1, 2)),
    3: LayoutLevel(0.03, (2, 3)),
    4: LayoutLevel(0.04, (3, 4)),
    5: LayoutLevel(0.05, (4, 5)),
}
LAYOUT_DISTRACTORS: tuple[str, ...] = ("bread", "can", "milk", "cereal", "lemon", "bottle")

DISTRACTOR_AREA = ((-0.30, 0.42), (0.15, 0.285))
"""Where distractors may stand: a trapezoid in the table frame given by its far and near
edges ``(x, half-width in y)``, m. It is the part of the table LIBERO's default
``agentview`` camera sees (footprint centres within 85% of the image's half-width, and
clear of the image's bottom edge), so every distractor is in view; its far edge stays in
front of the robot's base."""
CLEARANCE_M = 0.03
"""Gap kept between a distractor's footprint and any other object's (footprints are the
objects' circumscribed horizontal circles)."""
TASK_CLEARANCE_M = 0.06
"""Larger gap kept around the target bowl and the plate, so the grasp and the placement
have room whatever the distractor's height."""
MAX_ATTEMPTS = 50


class LayoutCollision(RuntimeError):
    """A drawn layout put two objects (or an object and the robot) in contact."""


def disc_offset(rng: np.random.Generator, radius: float) -> tuple[float, float]:
    """A point uniform in the disc of ``radius`` about the origin."""
    r, a = radius * np.sqrt(rng.random()), 2 * np.pi * rng.random()
    return float(r * np.cos(a)), float(r * np.sin(a))


def _owner_map(scene) -> dict[int, str]:
    owners = {g: name for name, geoms in scene.geom_ids.items() for g in geoms}
    model = scene.sim.model
    for g in range(model.ngeom):
        name = model.geom_id2name(g) or ""
        if g not in owners and name.startswith(("robot0_", "gripper0_")):
            owners[g] = "robot"
    return owners


def contacts(scene, allowed: set[frozenset[str]]) -> list[tuple[str, str]]:
    """Pairs of objects (or an object and ``"robot"``) in contact, minus ``allowed`` pairs."""
    owners = _owner_map(scene)
    found = set()
    data = scene.sim.data
    for i in range(data.ncon):
        c = data.contact[i]
        a, b = owners.get(c.geom1), owners.get(c.geom2)
        if a and b and a != b and frozenset((a, b)) not in allowed and c.dist < 0:
            found.add(tuple(sorted((a, b))))
    return sorted(found)


class _LayoutHook(ShiftHook):
    def __init__(self, level: int):
        super().__init__()
        self.level = level

    def check(self, env: Any) -> None:
        needs = ("default_regions", "place_on_table", "distractor_names", "task", "scene")
        missing = [n for n in needs if not hasattr(env, n)]
        if missing:
            what = getattr(env, "suite_env", env)
            raise TypeError(
                f"LayoutShift moves the scene's named placement regions and stands parked "
                f"distractor objects on the table, so it needs the built-in LIBERO-Spatial "
                f"env (gym.make('vlascope/LiberoSpatial-v0')), whose unwrapped env has "
                f"`default_regions`, `place_on_table` and `distractor_names`; "
                f"{type(what).__name__} lacks {missing} (robosuite's own tasks place their "
                f"objects with one sampler and build no distractors)"
            )
        need = LAYOUT_LEVELS[self.level].distractors[1]
        have = tuple(env.distractor_names)
        if len(have) < need:
            raise ValueError(
                f"LayoutShift level {self.level} adds up to {need} distractors but the env was "
                f"built with {have}; make it with distractors= naming at least {need} of "
                f"{LAYOUT_DISTRACTORS}"
            )

    def on_adjust_regions(self, env: Any, regions: dict[str, Any]) -> dict[str, Any]:
        radius = LAYOUT_LEVELS[self.level].max_offset_m
        offsets = {}
        for name in sorted(regions):
            dx, dy = disc_offset(self.rng, radius)
            region = regions[name]
            center = (region.center[0] + dx, region.center[1] + dy)
            regions[name] = dataclasses.replace(region, center=center)
            offsets[name] = [round(dx, 5), round(dy, 5)]
        return {"region_offsets": offsets}

    def on_after_placement(self, env: Any) -> dict[str, Any]:
        allowed = {frozenset((guest, host)) for guest, host in _hosts(env).items()}
        env.sim.forward()
        touching = contacts(env.scene, allowed)
        if touching:
            raise LayoutCollision(f"shifted regions put {touching} in contact")
        lo, hi = LAYOUT_LEVELS[self.level].distractors
        count = int(self.rng.integers(lo, hi + 1))
        names = list(self.rng.permutation(sorted(env.distractor_names))[:count])
        placed = _place_distractors(env, [str(n) for n in names], self.rng)
        env.sim.forward()
        touching = contacts(env.scene, allowed)
        if touching:
            raise LayoutCollision(f"distractors put {touching} in contact")
        return {"distractors": placed}


def _hosts(env) -> dict[str, str]:
    """Task object -> the object it starts on or in (``on_cookie_box`` -> ``cookie_box``)."""
    from vlascope_gym.envs.tasks import OBJECT_REGIONS

    return {
        obj: OBJECT_REGIONS[where].host
        for obj, where in env.task.placements.items()
        if where in OBJECT_REGIONS
    }


def _footprints(env) -> list[tuple[np.ndarray, float, float]]:
    """``(xy in the table frame, radius, clearance)`` of every task object."""
    special = {env.task.target, env.task.goal}
    out = []
    for name in env.object_names:
        pos, _ = env.object_pose(name)
        xy = pos[:2] - env.table_offset[:2]
        radius = env.scene.objects[name].horizontal_radius
        out.append((xy, radius, TASK_CLEARANCE_M if name in special else CLEARANCE_M))
    return out


def _place_distractors(env, names: list[str], rng: np.random.Generator) -> list[dict]:
    taken = _footprints(env)
    (x0, w0), (x1, w1) = DISTRACTOR_AREA
    placed = []
    for name in names:
        radius = env.scene.distractors[name].horizontal_radius
        for _ in range(MAX_ATTEMPTS * 10):
            u, v = rng.random(), rng.uniform(-1.0, 1.0)
            x = x0 + u * (x1 - x0)
            xy = np.array([x, v * (w0 + u * (w1 - w0))])
            if all(np.linalg.norm(xy - c) >= radius + r + gap for c, r, gap in taken):
                break
        else:
            raise LayoutCollision(f"no free spot on the table for the distractor {name!r}")
        yaw = float(rng.uniform(-np.pi, np.pi))
        env.place_on_table(name, float(xy[0]), float(xy[1]), yaw)
        taken.append((xy, radius, CLEARANCE_M))
        placed.append({"name": name, "xy": [round(float(v), 5) for v in xy], "yaw": round(yaw, 5)})
    return placed


class LayoutShift(SceneShiftWrapper):
    """Moves every placement region and, from level 2, adds distractors (LIBERO-Plus layout).

    Each table region's centre moves by its own random offset, uniform in a disc of radius
    ``0.01 * level`` m (objects standing on another object move with their host). From
    level 2 on, 1-5 of robosuite's objects (bread, can, milk, cereal, lemon, bottle; see
    :data:`LAYOUT_LEVELS`) stand upright in free spots: at
    least 3 cm from every object's footprint and 6 cm from the target bowl's and the
    plate's. A draw that leaves two objects (or an object and the robot) in contact is
    rejected and drawn again, so the task stays solvable; ``params["attempts"]`` counts
    the draws.

    Args:
        env: the built-in LIBERO-Spatial env (``vlascope/LiberoSpatial-v0``), whose
            ``unwrapped`` has placement regions and parked distractors.
        level: 1 (offsets <= 1 cm, no distractors) to 5 (<= 5 cm, 4-5 distractors).

    Example:
        >>> import gymnasium as gym, vlascope_gym
        >>> from vlascope_gym.perturb import LayoutShift
        >>> env = LayoutShift(gym.make("vlascope/LiberoSpatial-v0", camera_size=64), level=3)
        >>> obs, info = env.reset(seed=0)
        >>> 2 <= len(info["shift"]["params"]["distractors"]) <= 3
        True
    """

    shift_type = "layout"
    levels = LAYOUT_LEVELS

    @classmethod
    def describe(cls, level: int) -> str:
        y = LAYOUT_LEVELS[level]
        lo, hi = y.distractors
        return f"region centres moved <= {y.max_offset_m:g} m, " + (
            "no distractors" if hi == 0 else f"{lo}-{hi} distractors"
        )

    def __init__(self, env: gym.Env, level: int):
        super().__init__(env, level, _LayoutHook(level))
        self._attempt = 1

    def draw(self, rng: np.random.Generator) -> dict[str, Any]:
        return {"max_offset_m": LAYOUT_LEVELS[self.level].max_offset_m, "attempts": self._attempt}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        options = dict(options or {})
        for attempt in range(1, MAX_ATTEMPTS + 1):
            self._attempt = attempt
            try:
                obs, info = super().reset(seed=seed, options=options)
            except LayoutCollision:
                # Draw again from the continuing stream, keeping the initial state the first
                # draw used (the scene records it before the hooks' after_placement runs).
                seed = None
                options.setdefault("init_state_id", self.env.unwrapped.init_state_id)
                continue
            return obs, info
        raise RuntimeError(
            f"LayoutShift level {self.level}: no collision-free layout in {MAX_ATTEMPTS} draws"
        )
