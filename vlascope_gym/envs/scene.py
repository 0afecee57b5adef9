"""The LIBERO-Spatial scene as a robosuite environment (no Gymnasium here).

:class:`LiberoSpatialScene` builds the model once (table, Panda on its mount, camera, lights,
the seven task objects and the parked distractors) and never rebuilds it: it runs with
``hard_reset=False``, so ``sim.model`` / ``sim.data`` handles stay valid across resets and
model edits made by shift wrappers persist until they reset them. Placement is not done here
but by :meth:`LiberoSpatialScene.apply_placements`, which the Gymnasium env calls with poses
sampled from (possibly shifted) regions.

Facts reproduced from LIBERO: a 1.0 x 1.2 x 0.05 m table with its top at z = 0.90 and friction
(1, 0.005, 0.0001); the Panda's base at x = -0.66 with LIBERO's initial joint angles; OSC_POSE
delta control (kp 150, output limits 0.05 m and 0.5 rad per step) at 20 Hz; the ``agentview``
camera's pose and field of view; two directional lights without shadows.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import mujoco
import numpy as np
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv
from robosuite.models.arenas import TableArena
from robosuite.models.objects import (
    BottleObject,
    BreadObject,
    CanObject,
    CerealObject,
    LemonObject,
    MilkObject,
)
from robosuite.models.tasks import ManipulationTask
from robosuite.utils.mjcf_utils import (
    array_to_string,
    find_elements,
    new_element,
    xml_path_completion,
)

from vlascope_gym.envs.control import FastArmControl, unsupported_reason
from vlascope_gym.envs.meshes import check_visual_quality
from vlascope_gym.envs.objects import (
    BlackBowl,
    CookieBox,
    FlatStove,
    Plate,
    Ramekin,
    WoodenCabinet,
)
from vlascope_gym.envs.rendering import scene_xml
from vlascope_gym.envs.tasks import FIXTURES, TABLE_OFFSET, TABLE_REGIONS, TaskSpec

__all__ = [
    "LiberoSpatialScene",
    "DISTRACTORS",
    "ROBOT_INIT_QPOS",
    "AGENTVIEW_CAMERA",
    "controller_config",
    "suite_options",
]

ROBOT_INIT_QPOS = (0.0, -0.1610, 0.0, -2.4446, 0.0, 2.2268, np.pi / 4)
"""LIBERO's initial joint angles of the Panda arm."""

TABLE_FULL_SIZE = (1.0, 1.2, 0.05)
TABLE_FRICTION = (1.0, 0.005, 0.0001)
TABLE_TEXTURE = "gray-woodgrain.png"

AGENTVIEW_CAMERA = {
    "pos": (0.6586, 0.0, 1.6104),
    "quat": (0.6380, 0.3048, 0.3048, 0.6380),  # w, x, y, z
    "fovy": 45.0,
}
"""LIBERO's ``agentview`` camera (world frame)."""

LIGHTS = (
    {"pos": (1.0, 1.0, 4.0), "dir": (0.0, -0.15, -1.0)},
    {"pos": (-3.0, -3.0, 4.0), "dir": (0.0, -0.15, -1.0)},
)

DISTRACTORS: Mapping[str, type] = {
    "bread": BreadObject,
    "can": CanObject,
    "milk": MilkObject,
    "cereal": CerealObject,
    "lemon": LemonObject,
    "bottle": BottleObject,
}
"""robosuite's own objects that layout shifts can bring onto the table."""

# Where distractors wait: under the table top, hidden from the cameras by the table and out
# of the robot's reach. A parked distractor collides with nothing and its weight is
# compensated, so it hangs still and adds no contacts: resting on the floor, the six cost the
# solver about 40 contacts per step.
_PARKING = [(-0.3, -0.35), (-0.3, 0.35), (0.0, -0.35), (0.0, 0.35), (0.3, -0.35), (0.3, 0.35)]


def controller_config() -> dict:
    """LIBERO's controller as a robosuite 1.5 composite controller config."""
    arm = {
        "type": "OSC_POSE",
        "input_max": 1,
        "input_min": -1,
        "output_max": [0.05, 0.05, 0.05, 0.5, 0.5, 0.5],
        "output_min": [-0.05, -0.05, -0.05, -0.5, -0.5, -0.5],
        "kp": 150,
        "damping_ratio": 1,
        "impedance_mode": "fixed",
        "kp_limits": [0, 300],
        "damping_ratio_limits": [0, 10],
        "position_limits": None,
        "orientation_limits": None,
        "uncouple_pos_ori": True,
        "input_type": "delta",
        "input_ref_frame": "base",
        "interpolation": None,
        "ramp_ratio": 0.2,
        "gripper": {"type": "GRIP"},
    }
    return {"type": "BASIC", "body_parts": {"right": arm}}


def suite_options() -> dict:
    """The robosuite settings every env here is built with: LIBERO's controller at 20 Hz,
    no on-screen renderer or robosuite camera observations (the adapter renders), no
    horizon (the adapter counts steps), and ``hard_reset=False`` (a hard reset rebuilds the
    simulation, and every sim handle a wrapper holds would go stale)."""
    return {
        "controller_configs": controller_config(),
        "has_renderer": False,
        "use_camera_obs": False,
        "ignore_done": True,
        "hard_reset": False,
        "horizon": 10**9,
        "control_freq": 20,
        "renderer": "mujoco",
    }


def yaw_quat(yaw: float) -> np.ndarray:
    """The (w, x, y, z) quaternion of a rotation by ``yaw`` about world z."""
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


class LiberoSpatialScene(ManipulationEnv):
    """The robosuite side of the built-in LIBERO-Spatial scene.

    Args:
        task: the task whose objects are built (all tasks share the same objects).
        distractors: names from :data:`DISTRACTORS` to build into the model, parked under the
            table (no collisions, weight compensated) at every reset until
            :meth:`set_object_pose` brings one into the scene.
        has_offscreen_renderer: whether robosuite sets up offscreen rendering.
        visual_quality: ``"fast"`` draws low-poly copies of the heavy visual meshes
            (:mod:`vlascope_gym.envs.meshes`; same physics), ``"full"`` robosuite's own.
        render_size: the side of the frames the offscreen buffer is sized for
            (:mod:`vlascope_gym.envs.rendering`; a larger frame still renders).
        fast_control: run robosuite's controller substep through
            :class:`~vlascope_gym.envs.control.FastArmControl` (the same trajectories, bit for
            bit, in about a third of the time); False keeps robosuite's own path.
    """

    def __init__(
        self,
        task: TaskSpec,
        distractors: Sequence[str] = tuple(DISTRACTORS),
        has_offscreen_renderer: bool = True,
        render_gpu_device_id: int = -1,
        visual_quality: str = "fast",
        render_size: int = 256,
        fast_control: bool = True,
    ):
        self.fast_control = bool(fast_control)
        self._arm_control: FastArmControl | None = None
        self.visual_quality = check_visual_quality(visual_quality)
        self.render_size = int(render_size)
        self.task = task
        self.distractor_names = tuple(distractors)
        self._distractor_collision = None
        self.table_offset = np.array(TABLE_OFFSET)
        super().__init__(
            robots="Panda",
            initialization_noise=None,
            has_offscreen_renderer=has_offscreen_renderer,
            render_camera=None,
            render_gpu_device_id=render_gpu_device_id,
            **suite_options(),
        )

    # ----------------------------------------------------------------- model
    def _load_robots(self):
        for config in self.robot_configs:
            config["initial_qpos"] = np.array(ROBOT_INIT_QPOS)
        super()._load_robots()

    def _load_model(self):
        super()._load_model()
        robot = self.robots[0].robot_model
        robot.set_base_xpos(robot.base_xpos_offset["table"](TABLE_FULL_SIZE[0]))

        arena = TableArena(
            table_full_size=TABLE_FULL_SIZE,
            table_friction=TABLE_FRICTION,
            table_offset=TABLE_OFFSET,
        )
        arena.set_origin([0, 0, 0])
        # A grey wood-grain top instead of robosuite's white ceramic: the white plate and
        # ramekin must stand out against the table as they do in LIBERO's pictures.
        arena.asset.append(
            new_element(
                "texture",
                name="tex-table-top",
                type="2d",
                file=xml_path_completion(f"textures/{TABLE_TEXTURE}"),
            )
        )
        arena.asset.append(
            new_element(
                "material",
                name="table_top_mat",
                texture="tex-table-top",
                texrepeat="2 2",
                texuniform="true",
                specular="0.1",
                shininess="0.1",
                reflectance="0",
            )
        )
        arena.table_visual.set("material", "table_top_mat")
        arena.set_camera(
            "agentview",
            pos=AGENTVIEW_CAMERA["pos"],
            quat=AGENTVIEW_CAMERA["quat"],
            camera_attribs={"fovy": str(AGENTVIEW_CAMERA["fovy"])},
        )
        for light in find_elements(arena.worldbody, tags="light", return_first=False) or []:
            arena.worldbody.remove(light)
        for i, light in enumerate(LIGHTS):
            arena.worldbody.append(
                new_element(
                    "light",
                    name=f"light{i}",
                    pos=array_to_string(light["pos"]),
                    dir=array_to_string(light["dir"]),
                    diffuse="0.8 0.8 0.8",
                    specular="0.3 0.3 0.3",
                    directional="true",
                    castshadow="false",
                )
            )

        self.objects = {
            "bowl_1": BlackBowl("bowl_1"),
            "bowl_2": BlackBowl("bowl_2"),
            "plate": Plate("plate"),
            "ramekin": Ramekin("ramekin"),
            "cookie_box": CookieBox("cookie_box"),
            "wooden_cabinet": WoodenCabinet("wooden_cabinet"),
            "flat_stove": FlatStove("flat_stove"),
        }
        unknown = sorted(set(self.distractor_names) - set(DISTRACTORS))
        if unknown:
            raise ValueError(f"unknown distractor(s) {unknown}; choose from {sorted(DISTRACTORS)}")
        self.distractors = {n: DISTRACTORS[n](n) for n in self.distractor_names}

        # Default poses: every object at its region's centre, so the model's own initial state
        # (what sim.reset() restores) is collision-free; distractors parked under the table.
        for name, obj in self.objects.items():
            region = TABLE_REGIONS[
                {
                    "bowl_1": "next_to_plate",
                    "bowl_2": "next_to_box",
                    "plate": "plate",
                    "ramekin": "ramekin",
                    "cookie_box": "box",
                    "wooden_cabinet": "cabinet",
                    "flat_stove": "stove",
                }[name]
            ]
            x, y, yaw = region.sample(np.array([0.0, 0.0, 0.5]))
            pos = self.table_offset + [x, y, -obj.bottom_offset[2]]
            obj.get_obj().set("pos", array_to_string(pos))
            obj.get_obj().set("quat", array_to_string(yaw_quat(yaw)))
        for (x, y), obj in zip(_PARKING, self.distractors.values(), strict=False):
            obj.get_obj().set("pos", array_to_string([x, y, -obj.bottom_offset[2] + 0.001]))
            # Compiled with gravity compensation (MuJoCo only applies it to bodies that had it
            # at compile time); parking turns it on, placing turns it off.
            obj.get_obj().set("gravcomp", "1")

        self.model = ManipulationTask(
            mujoco_arena=arena,
            mujoco_robots=[robot],
            mujoco_objects=[*self.objects.values(), *self.distractors.values()],
        )

    def _initialize_sim(self, xml_string=None):
        # Before robosuite's first reset creates the render context, which reads these.
        xml = xml_string or self.model.get_xml()
        super()._initialize_sim(scene_xml(xml, self.visual_quality, self.render_size))
        # Several contact points per convex pair: a cylinder (bowl base, ramekin, plate) on a
        # box otherwise rests on one point and sinks or rocks.
        self.sim.model.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_MULTICCD

    def _setup_references(self):
        super()._setup_references()
        model = self.sim.model
        self.body_ids = {
            name: model.body_name2id(obj.root_body)
            for name, obj in {**self.objects, **self.distractors}.items()
        }
        self.free_joint_addrs = {}
        for name, obj in {**self.objects, **self.distractors}.items():
            if name in FIXTURES:
                continue
            jid = model.joint_name2id(obj.joints[0])
            self.free_joint_addrs[name] = (model.jnt_qposadr[jid], model.jnt_dofadr[jid])
        self.geom_ids = {
            name: {model.geom_name2id(g) for g in obj.contact_geoms}
            for name, obj in {**self.objects, **self.distractors}.items()
        }
        self._geom_arrays = {name: np.array(sorted(ids)) for name, ids in self.geom_ids.items()}
        # robosuite calls this at every reset; the collision flags are recorded from the fresh
        # model only (later, parking has zeroed them).
        if getattr(self, "_distractor_collision", None) is None:
            self._distractor_collision = {
                name: {
                    gid: (int(model.geom_contype[gid]), int(model.geom_conaffinity[gid]))
                    for gid in self.geom_ids[name]
                }
                for name in self.distractors
            }
        cabinet = self.objects["wooden_cabinet"]
        drawer_joint = model.joint_name2id(cabinet.naming_prefix + "drawer_slide")
        self.drawer_qpos_addr = model.jnt_qposadr[drawer_joint]
        self.drawer_dof_addr = model.jnt_dofadr[drawer_joint]

    def _setup_observables(self):
        # The Gymnasium adapter reads the simulator directly; robosuite's per-substep
        # observables would only cost time.
        observables = super()._setup_observables()
        for observable in observables.values():
            observable.set_enabled(False)
            observable.set_active(False)
        return observables

    def _update_observables(self, force=False):
        # Every observable is disabled (above); robosuite would still visit each of them at
        # every physics substep.
        if force:
            super()._update_observables(force=True)

    def _reset_internal(self):
        super()._reset_internal()
        self.park_distractors()
        # robosuite may rebuild the sim or the controllers at a reset: ids are looked up anew.
        robot = self.robots[0]
        self._arm_control = (
            FastArmControl(robot)
            if self.fast_control and unsupported_reason(robot) is None
            else None
        )

    def _pre_action(self, action, policy_step=False):
        if self._arm_control is None:
            return super()._pre_action(action, policy_step)
        if len(action) != self.action_dim:
            raise ValueError(f"expected a {self.action_dim}-D action, got {len(action)}-D")
        self._arm_control.control(action, policy_step)

    # ------------------------------------------------------------- placement
    def park_distractors(self) -> None:
        """Send every distractor back under the table, without collisions or weight."""
        model = self.sim.model
        for name in self.distractors:
            for gid in self.geom_ids[name]:
                model.geom_contype[gid] = 0
                model.geom_conaffinity[gid] = 0
            model.body_gravcomp[self.body_ids[name]] = 1.0
            qpos_addr, dof_addr = self.free_joint_addrs[name]
            jid = model.joint_name2id(self.distractors[name].joints[0])
            self.sim.data.qpos[qpos_addr : qpos_addr + 7] = model.qpos0[
                model.jnt_qposadr[jid] : model.jnt_qposadr[jid] + 7
            ]
            self.sim.data.qvel[dof_addr : dof_addr + 6] = 0.0

    def is_parked(self, name: str) -> bool:
        """Whether a distractor is parked (out of the scene) rather than placed."""
        return name in self.distractors and self.sim.model.body_gravcomp[self.body_ids[name]] > 0

    def set_fixture_pose(self, name: str, pos: Sequence[float], yaw: float) -> None:
        """Move a fixed object (``"wooden_cabinet"``, ``"flat_stove"``): its world position
        (body origin, the bounding-box centre) and yaw. Takes effect at the next forward."""
        if name not in FIXTURES:
            raise ValueError(f"{name!r} is not a fixture; fixtures are {list(FIXTURES)}")
        bid = self.body_ids[name]
        self.sim.model.body_pos[bid] = pos
        self.sim.model.body_quat[bid] = yaw_quat(yaw)

    def set_object_pose(self, name: str, pos: Sequence[float], quat: Sequence[float]) -> None:
        """Set a free object's world pose (position of its body origin, quaternion w, x, y, z)
        and zero its velocity."""
        if name not in self.free_joint_addrs:
            raise ValueError(
                f"{name!r} has no free joint; objects with one are {sorted(self.free_joint_addrs)}"
            )
        if name in self.distractors:  # bring it into the scene: collisions and weight back
            model = self.sim.model
            for gid, (contype, conaffinity) in self._distractor_collision[name].items():
                model.geom_contype[gid] = contype
                model.geom_conaffinity[gid] = conaffinity
            model.body_gravcomp[self.body_ids[name]] = 0.0
        qpos_addr, dof_addr = self.free_joint_addrs[name]
        quat = np.asarray(quat, dtype=float)
        self.sim.data.qpos[qpos_addr : qpos_addr + 7] = np.concatenate(
            [np.asarray(pos, dtype=float), quat / np.linalg.norm(quat)]
        )
        self.sim.data.qvel[dof_addr : dof_addr + 6] = 0.0

    def set_drawer(self, opening: float) -> None:
        """Open the cabinet's top drawer by ``opening`` metres (0 = closed)."""
        travel = WoodenCabinet.DRAWER_TRAVEL
        if not 0.0 <= opening <= travel:
            raise ValueError(f"drawer opening must be in [0, {travel}] m; got {opening}")
        self.sim.data.qpos[self.drawer_qpos_addr] = opening
        self.sim.data.qvel[self.drawer_dof_addr] = 0.0

    def object_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """World position and (w, x, y, z) quaternion of an object's body origin."""
        bid = self.body_ids[name]
        return self.sim.data.body_xpos[bid].copy(), self.sim.data.body_xquat[bid].copy()

    def half_height(self, name: str) -> float:
        """Height of an object's body origin above its bottom face."""
        obj = self.objects.get(name) or self.distractors[name]
        return float(-obj.bottom_offset[2])

    def top_height(self, name: str) -> float:
        """Height of an object's top face above its body origin."""
        obj = self.objects.get(name) or self.distractors[name]
        return float(obj.top_offset[2])

    # --------------------------------------------------------------- success
    def in_contact(self, a: str, b: str) -> bool:
        """Whether any collision geom of object ``a`` touches one of object ``b``."""
        ga, gb = self._geom_arrays[a], self._geom_arrays[b]
        contact = self.sim.data._data.contact
        g1, g2 = contact.geom1, contact.geom2
        return bool(
            np.any((np.isin(g1, ga) & np.isin(g2, gb)) | (np.isin(g1, gb) & np.isin(g2, ga)))
        )

    def is_on(self, obj: str, support: str, xy_tolerance: float = 0.03) -> bool:
        """LIBERO's ``On`` predicate: in contact, above it, centres within ``xy_tolerance``."""
        p_obj, _ = self.object_pose(obj)
        p_sup, _ = self.object_pose(support)
        return (
            p_obj[2] > p_sup[2]
            and float(np.linalg.norm(p_obj[:2] - p_sup[:2])) < xy_tolerance
            and self.in_contact(obj, support)
        )

    def _check_success(self) -> bool:
        return self.is_on(self.task.target, self.task.goal)

    def reward(self, action=None) -> float:
        return 1.0 if self._check_success() else 0.0
