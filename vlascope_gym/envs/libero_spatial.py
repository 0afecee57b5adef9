"""The built-in LIBERO-Spatial scene as a Gymnasium env: ``vlascope/LiberoSpatial-v0``."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np

from vlascope_gym.envs.adapter import RobosuiteGymEnv, check_render_args
from vlascope_gym.envs.meshes import check_visual_quality
from vlascope_gym.envs.objects import WoodenCabinet
from vlascope_gym.envs.scene import DISTRACTORS, LiberoSpatialScene, yaw_quat
from vlascope_gym.envs.tasks import (
    FIXTURES,
    NUM_INIT_STATES,
    OBJECT_REGIONS,
    SCENE_OBJECTS,
    TABLE_OFFSET,
    TABLE_REGIONS,
    Region,
    TaskSpec,
    get_task,
    init_state_unit_draws,
)

__all__ = ["LiberoSpatialEnv", "Placement"]

# Objects are released this far above their support so that they never start interpenetrating;
# the settling actions let them come to rest.
_DROP = 0.002


class Placement(tuple):
    """``(pos, yaw)`` of one object: world position of its body origin and yaw about z."""

    __slots__ = ()

    def __new__(cls, pos: np.ndarray, yaw: float):
        return super().__new__(cls, (np.asarray(pos, dtype=float), float(yaw)))

    @property
    def pos(self) -> np.ndarray:
        return self[0]

    @property
    def yaw(self) -> float:
        return self[1]


class LiberoSpatialEnv(RobosuiteGymEnv):
    """One of the ten LIBERO-Spatial tasks, rebuilt on robosuite (no LIBERO assets needed).

    Args:
        task_id: 0-9, in LIBERO's order (see :data:`vlascope_gym.envs.LIBERO_SPATIAL_TASKS`).
        camera_size: side of the square ``agentview_image`` (LIBERO's orientation: upside down,
            see :mod:`vlascope_gym.envs.adapter`), or None for no images (fastest).
        wrist_image: also observe the eye-in-hand camera as ``wrist_image``.
        settle_steps: settling actions ``[0, 0, 0, 0, 0, 0, -1]`` that ``reset`` runs.
        max_steps: the action budget; ``truncated`` after it (220, LIBERO-Spatial's).
        render_mode: None or ``"rgb_array"`` (``render()`` is the upright agentview frame).
        distractors: which of robosuite's objects (``bread``, ``can``, ``milk``, ``cereal``,
            ``lemon``, ``bottle``) to build into the model. They wait parked on the floor under
            the table, out of every camera's view and the robot's reach, until a layout shift
            puts them on the table (:meth:`place_on_table`); pass ``()`` for a lighter model.
        visual_quality: ``"fast"`` (default) draws low-poly copies of the robot's, gripper's
            and mount's visual meshes (:mod:`vlascope_gym.envs.meshes`), with the same physics
            bit for bit and nearly the same picture; ``"full"`` draws robosuite's originals.

    Reset options: ``{"init_state_id": i}`` with i in 0..49 picks one of the task's fixed initial
    states (a seeded sample of the placements within their regions, identical on every
    machine); without it the reset seed picks one. ``info["init_state_id"]`` says which.

    For shift wrappers (all through ``env.unwrapped``): ``sim``; the camera ``camera_name``
    (``"agentview"``); ``default_regions`` (region name -> :class:`Region`, table frame) and
    ``table_offset`` (the table frame's origin in the world); hooks' ``adjust_regions`` receive
    a mutable copy of the regions at each reset, before placement, and may replace entries
    (``regions["plate"] = Region(...)``); ``regions`` then holds the episode's regions and
    ``placements`` what was sampled from them; :meth:`place_object` / :meth:`place_on_table`
    move a free object (task objects and distractors alike), :meth:`object_pose` reads one.

    Example:
        >>> import gymnasium as gym, vlascope_gym
        >>> env = gym.make("vlascope/LiberoSpatial-v0", task_id=0, camera_size=64)
        >>> obs, info = env.reset(seed=0, options={"init_state_id": 3})
        >>> obs["agentview_image"].shape, info["init_state_id"], info["success"]
        ((64, 64, 3), 3, False)
        >>> obs["instruction"]
        'pick up the black bowl between the plate and the ramekin and place it on the plate'
    """

    reset_options: ClassVar[tuple[str, ...]] = ("init_state_id",)

    def __init__(
        self,
        task_id: int = 0,
        camera_size: int | None = 256,
        wrist_image: bool = False,
        settle_steps: int = 10,
        max_steps: int = 220,
        render_mode: str | None = None,
        distractors: Sequence[str] = tuple(DISTRACTORS),
        visual_quality: str = "fast",
    ):
        task = get_task(task_id)
        check_render_args(camera_size, wrist_image, render_mode, settle_steps, max_steps)
        if isinstance(distractors, str):
            raise ValueError(
                f"distractors must be a sequence of names, e.g. ('bread', 'can'); got the "
                f"string {distractors!r}"
            )
        unknown = sorted(set(distractors) - set(DISTRACTORS))
        if unknown:
            raise ValueError(f"unknown distractor(s) {unknown}; choose from {list(DISTRACTORS)}")
        self.task: TaskSpec = task
        scene = LiberoSpatialScene(
            task,
            distractors=tuple(distractors),
            has_offscreen_renderer=camera_size is not None,
            visual_quality=check_visual_quality(visual_quality),
            render_size=camera_size or 256,
        )
        super().__init__(
            scene,
            instruction=task.instruction,
            task_id=task.task_id,
            camera_size=camera_size,
            wrist_image=wrist_image,
            settle_steps=settle_steps,
            max_steps=max_steps,
            render_mode=render_mode,
        )
        self.table_offset = np.array(TABLE_OFFSET)
        self.regions: dict[str, Region] = dict(TABLE_REGIONS)
        self.placements: dict[str, Placement] = {}
        self.init_state_id: int | None = None

    # ----------------------------------------------------------- properties
    @property
    def scene(self) -> LiberoSpatialScene:
        """The robosuite env of the scene."""
        return self.suite_env

    @property
    def default_regions(self) -> Mapping[str, Region]:
        """LIBERO's table regions (table frame), before any hook changes them."""
        return TABLE_REGIONS

    @property
    def object_names(self) -> tuple[str, ...]:
        """The task objects."""
        return SCENE_OBJECTS

    @property
    def distractor_names(self) -> tuple[str, ...]:
        """The distractors built into this env's model (parked unless placed)."""
        return self.scene.distractor_names

    def object_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """World position and (w, x, y, z) quaternion of an object (task object or distractor)."""
        self._check_object(name)
        return self.scene.object_pose(name)

    def object_half_height(self, name: str) -> float:
        """Height of an object's body origin above its bottom face (m)."""
        self._check_object(name)
        return self.scene.half_height(name)

    def _check_object(self, name: str) -> None:
        if name not in self.scene.body_ids:
            raise ValueError(
                f"unknown object {name!r}; this scene has {list(SCENE_OBJECTS)} and the "
                f"distractors {list(self.distractor_names)}"
            )

    # ------------------------------------------------------------ placement
    def place_object(self, name: str, pos: Sequence[float], quat: Sequence[float]) -> None:
        """Put a free object (any task object but the fixtures, or a distractor) at a world
        pose: ``pos`` of its body origin, ``quat`` (w, x, y, z). Call it from a hook's
        ``after_placement`` so that the settling actions let it come to rest."""
        self._check_object(name)
        self.scene.set_object_pose(name, pos, quat)

    def place_on_table(self, name: str, x: float, y: float, yaw: float = 0.0) -> None:
        """Stand a free object upright on the table at ``(x, y)`` in the table frame."""
        self._check_object(name)
        pos = self.table_offset + [x, y, self.scene.half_height(name) + _DROP]
        self.scene.set_object_pose(name, pos, yaw_quat(yaw))

    def _reset_scene(self, options: dict[str, Any]) -> None:
        init_state_id = options.get("init_state_id")
        if init_state_id is None:
            init_state_id = int(self.np_random.integers(NUM_INIT_STATES))
        draws = init_state_unit_draws(self.task, init_state_id)  # validates the id
        regions = dict(TABLE_REGIONS)
        for hook in self.scene_hooks:
            hook.adjust_regions(self, regions)
        for name in set(regions) | set(TABLE_REGIONS):
            if not isinstance(regions.get(name), Region):
                raise TypeError(
                    f"after adjust_regions, regions[{name!r}] must be a "
                    f"vlascope_gym.envs.Region; got {regions.get(name)!r}"
                )
        self.scene.reset()
        placements = self._sample_placements(regions, draws)
        self._apply(placements)
        self.regions = regions
        self.placements = placements
        self.init_state_id = int(init_state_id)

    def _sample_placements(
        self, regions: Mapping[str, Region], draws: Mapping[str, np.ndarray]
    ) -> dict[str, Placement]:
        placements: dict[str, Placement] = {}
        for name in SCENE_OBJECTS:  # hosts come before their guests
            where = self.task.placements[name]
            if where in regions:
                x, y, yaw = regions[where].sample(draws[name])
                base = self.table_offset + [x, y, 0.0]
            else:
                spot = OBJECT_REGIONS[where]
                host = placements[spot.host]
                lx, ly, lyaw = spot.region.sample(draws[name])
                yaw = host.yaw + lyaw
                if spot.surface == "drawer":
                    opening = WoodenCabinet.DRAWER_OPEN if self.task.drawer_open else 0.0
                    cabinet = self.scene.objects["wooden_cabinet"]
                    lx += cabinet.drawer_center_x + opening
                    dz = cabinet.drawer_floor_z
                else:
                    dz = self.scene.top_height(spot.host)
                c, s = np.cos(host.yaw), np.sin(host.yaw)
                base = host.pos + [c * lx - s * ly, s * lx + c * ly, dz]
            drop = 0.0 if name in FIXTURES else _DROP
            placements[name] = Placement(base + [0, 0, self.scene.half_height(name) + drop], yaw)
        return placements

    def _apply(self, placements: Mapping[str, Placement]) -> None:
        self.scene.set_drawer(WoodenCabinet.DRAWER_OPEN if self.task.drawer_open else 0.0)
        for name, placement in placements.items():
            if name in FIXTURES:
                self.scene.set_fixture_pose(name, placement.pos, placement.yaw)
            else:
                self.scene.set_object_pose(name, placement.pos, yaw_quat(placement.yaw))
        self.sim.forward()

    def _info(self, success: bool) -> dict[str, Any]:
        info = super()._info(success)
        info["init_state_id"] = self.init_state_id
        return info
