"""A scripted pick-and-place policy that reads the simulator: the built-in tasks' reference.

:class:`OracleAgent` proves that every built-in task is solvable with this robot and
controller within the action budget, and serves as an upper bound. It reads privileged state
(the target's and the goal's poses, the hand's pose, the scene's collision geometry) from the
env, not the image.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vlascope_gym.agents.base import AgentStep
from vlascope_gym.agents.grasp import (
    CARRY_Z,
    CLEARANCE,
    GRASP_DEPTH,
    LIFT,
    PHASES,
    PRESS,
    RIM_RADIUS,
    fingers_settled,
    plan_grasp,
    reached,
    rotation_error,
)

__all__ = ["OracleAgent", "PHASES"]

CLOSING_SETTLED = 3e-3
"""A closing hand is settled once its fingers move less than this (m) in a step."""


def oracle_identity(gain: float = 40.0) -> dict:
    """:attr:`OracleAgent.identity` without an env to build one on."""
    return {"name": "oracle", "version": 2, "config": {"gain": float(gain)}}


class OracleAgent:
    """Picks up the task's target and puts it on the goal, from privileged simulator state.

    It follows the :class:`~vlascope_gym.agents.base.VLAAgent` protocol: ``act`` returns an
    :class:`~vlascope_gym.agents.base.AgentStep` whose ``command`` uses OpenVLA's convention
    (gripper 1 = open, 0 = closed) and whose ``action`` is the env action (gripper
    ``-sign(2g - 1)``: -1 open, +1 close). ``representation`` is the oracle's own state: the
    phase one-hot (8) and the hand's position error (3); ``initial`` (first ``act`` after
    ``reset`` only) is the target's and goal's positions (6).

    The grasp: one finger inside the bowl, one outside, around the rim's vertical lip. On its
    first action the oracle chooses the hand's yaw and the side of the rim to grasp: among
    candidate yaws (multiples of 22.5 degrees from the start) and both sides, those whose open
    hand, lowered to the grasp, stays clear of every other object's collision shapes; of those,
    the one needing the least turn, unless it puts the hand out of comfortable reach (the
    plate and some bowls sit near the far edge of the Panda's workspace, the stove near the
    near edge) at the grasp or when the bowl is over the goal. Motion is a proportional
    controller on the grip site's position with gain ``gain`` (a full-scale OSC delta moves
    the hand only about 1.3 cm per step, so a unit gain would not finish in time) and on its
    orientation.

    Args:
        env: a built-in scene env (or a wrapper of one); the oracle reads ``env.unwrapped``.
        gain: proportional gain from position error (m) to action units.

    Example:
        >>> import gymnasium as gym, vlascope_gym
        >>> from vlascope_gym.agents import OracleAgent
        >>> env = gym.make("vlascope/LiberoSpatial-v0", task_id=2, camera_size=None)
        >>> agent = OracleAgent(env)
        >>> obs, info = env.reset(seed=0, options={"init_state_id": 0}); agent.reset()
        >>> done = False
        >>> while not done:
        ...     obs, reward, terminated, truncated, info = env.step(agent.act(obs).action)
        ...     done = terminated or truncated
        >>> info["success"], info["step"] < 220
        (True, True)
    """

    def __init__(self, env: Any, *, gain: float = 40.0):
        base = getattr(env, "unwrapped", env)
        missing = [
            name
            for name in ("object_pose", "eef_pos", "eef_rotation", "task", "scene", "sim")
            if not hasattr(base, name)
        ]
        if missing:
            raise TypeError(
                f"OracleAgent reads the built-in scene's state, so it needs a "
                f"vlascope/LiberoSpatial-v0 env (or a wrapper of one); {type(base).__name__} "
                f"has no {', '.join(missing)}"
            )
        if isinstance(gain, bool) or not isinstance(gain, int | float | np.number):
            raise TypeError(f"gain must be a number (action units per metre); got {gain!r}")
        if not 0 < gain <= 1000:  # also false for nan
            raise ValueError(
                f"gain must be in (0, 1000] action units per metre (1000 is full scale at "
                f"1 mm of error); got {gain!r}"
            )
        self.env = base
        self.gain = float(gain)
        self.last_step: AgentStep | None = None
        self.reset()

    @property
    def z0_dim(self) -> int:
        """Length of ``initial``: the target's and the goal's positions."""
        return 6

    @property
    def d_h(self) -> int:
        """Length of ``representation``: the phase one-hot and the hand's position error."""
        return len(PHASES) + 3

    @property
    def identity(self) -> dict:
        """What a bundle records of this agent (see :func:`~vlascope_gym.agents.base.
        agent_identity`)."""
        return oracle_identity(self.gain)

    def reset(self) -> None:
        """Forget the episode; call it after each ``env.reset``."""
        self.phase = 0
        self._phase_steps = 0
        self._hold_rotation: np.ndarray | None = None
        self._jaw: np.ndarray | None = None  # unit xy direction of the fingers' closing axis
        self._side = 1
        self._grasp_offset: np.ndarray | None = None
        self._carry_z = CARRY_Z
        self._lift_z = CARRY_Z
        self._finger_qpos: np.ndarray | None = None
        self._first = True
        self.last_step = None

    # ------------------------------------------------------------------ act
    def act(self, obs: Any = None) -> AgentStep:
        """The next action (``obs`` is not read: the oracle sees the simulator)."""
        env = self.env
        target, goal = env.task.target, env.task.goal
        bowl_pos, _ = env.object_pose(target)
        goal_pos, _ = env.object_pose(goal)
        eef = env.eef_pos
        rim_top = bowl_pos[2] + env.scene.top_height(target)
        if self._jaw is None:
            self._plan(bowl_pos, goal_pos, rim_top)
        grasp_xy = bowl_pos[:2] + self._side * RIM_RADIUS * self._jaw

        gripper_open = True
        phase = PHASES[self.phase]
        if phase == "approach":
            z = max(rim_top + CLEARANCE, min(eef[2], CARRY_Z))
            target_pos = np.array([*grasp_xy, z])
            done = reached(eef, target_pos, 0.008) and np.linalg.norm(self._rotation_error()) < 0.05
        elif phase == "descend":
            target_pos = np.array([*grasp_xy, rim_top - GRASP_DEPTH])
            done = reached(eef, target_pos, 0.004) or self._phase_steps > 30
        elif phase == "close":
            target_pos = np.array([*grasp_xy, rim_top - GRASP_DEPTH])
            gripper_open = False
            # Lift once the fingers' last step is under 3 mm (the grasp holds from there;
            # the fingers take ~12 steps to close on the rim): a policy that learns from
            # the frames never sees a closed, still hand labelled "wait", so it does not
            # learn to wait there for good (with the 0.2 mm of the open phase, a cloned
            # policy closed on the rim and stayed there).
            done = self._fingers_settled(CLOSING_SETTLED) or self._phase_steps > 25
        elif phase == "lift":
            gripper_open = False
            if self._grasp_offset is None:  # frozen at the grasp: the bowl now rises with us
                self._grasp_offset = eef[:2] - bowl_pos[:2]
                self._carry_z = max(CARRY_Z, eef[2] + 0.10)
                self._lift_z = eef[2] + LIFT
            target_pos = np.array([*(bowl_pos[:2] + self._grasp_offset), self._carry_z])
            # Then rise and move at once: near the base, the folded arm cannot rise far in place.
            done = eef[2] > self._lift_z
        elif phase == "carry":
            gripper_open = False
            offset = eef[:2] - bowl_pos[:2]  # the bowl may have swung a little in the grasp
            target_pos = np.array([*(goal_pos[:2] + offset), self._carry_z])
            done = reached(eef[:2], target_pos[:2], 0.006)
        elif phase == "lower":
            gripper_open = False
            offset = eef - bowl_pos
            goal_top = goal_pos[2] + env.scene.top_height(goal)
            z = goal_top + env.scene.half_height(target) - PRESS + offset[2]
            target_pos = np.array([*(goal_pos[:2] + offset[:2]), z])
            # Open only once the bowl stands on the goal: a bowl dropped from the fingers tips
            # over the side still held and lands off-centre.
            done = env.scene.in_contact(target, goal) or self._phase_steps > 40
        elif phase == "release":
            target_pos = eef.copy()
            done = self._fingers_settled() or self._phase_steps > 25
        else:  # retreat, then hold
            target_pos = np.array([*eef[:2], rim_top + CLEARANCE])
            done = False

        error = target_pos - eef
        action = np.zeros(7)
        # While the fingers close or open the hand holds still with an exact zero command, as
        # a teleoperator does: a cloned policy then learns one clean "wait" label for those
        # frames, not the controller's millimetre corrections (and `vlascope bc --drop-noops`
        # can find the waits exactly).
        if phase not in ("close", "release"):
            action[:3] = np.clip(self.gain * error, -1.0, 1.0)
            action[3:6] = np.clip(3.0 * self._rotation_error(), -1.0, 1.0)
        g = 1.0 if gripper_open else 0.0  # OpenVLA's convention: 1 = open
        action[6] = -np.sign(2 * g - 1)
        command = action.copy()
        command[6] = g

        representation = np.zeros(len(PHASES) + 3)
        representation[self.phase] = 1.0
        representation[len(PHASES) :] = error
        initial = np.concatenate([bowl_pos, goal_pos]) if self._first else None
        self._first = False

        self._phase_steps += 1
        if done and self.phase < len(PHASES) - 1:
            self.phase += 1
            self._phase_steps = 0
        self.last_step = AgentStep(
            action=action.astype(np.float32),
            command=command.astype(np.float32),
            representation=representation.astype(np.float32),
            initial=None if initial is None else initial.astype(np.float32),
        )
        return self.last_step

    # ------------------------------------------------------------- planning
    def _plan(self, bowl_pos: np.ndarray, goal_pos: np.ndarray, rim_top: float) -> None:
        """Choose the hand's yaw and the rim side to grasp (see the class docstring)."""
        obstacles = _obstacle_footprints(self.env, exclude=self.env.task.target)
        plan = plan_grasp(
            self.env.eef_rotation,
            bowl_pos,
            goal_pos,
            rim_top,
            obstacles,
            self.env.robot_base_pos,
        )
        self._jaw, self._side, self._hold_rotation = plan.jaw, plan.side, plan.rotation

    # -------------------------------------------------------------- helpers
    def _fingers_settled(self, tolerance: float = 2e-4) -> bool:
        q = self.env.gripper_qpos
        settled = fingers_settled(self._finger_qpos, q, self._phase_steps, tolerance)
        self._finger_qpos = q
        return settled

    def _rotation_error(self) -> np.ndarray:
        """Axis-angle (world frame) that turns the hand to its planned orientation."""
        return rotation_error(self._hold_rotation, self.env.eef_rotation)


def _obstacle_footprints(env: Any, exclude: str) -> list[tuple]:
    """The collision geoms of every scene object but ``exclude``, as footprints on the table:
    ``("box", centre, axes (2x2), half sizes, top z)`` for upright boxes, ``("disc", centre,
    radius, top z)`` for anything else (its corners' bounding circle)."""
    scene = env.scene
    model, data = env.sim.model, env.sim.data
    footprints = []
    for name, geoms in scene.geom_ids.items():
        if name == exclude:
            continue
        for gid in geoms:
            aabb = model.geom_aabb[gid]
            rot = data.geom_xmat[gid].reshape(3, 3)
            centre = data.geom_xpos[gid] + rot @ aabb[:3]
            signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
            corners = centre + (signs * aabb[3:]) @ rot.T
            top = corners[:, 2].max()
            if abs(rot[2, 2]) > 0.999:  # upright: its footprint is a rectangle
                footprints.append(("box", centre[:2], rot[:2, :2], aabb[3:5], top))
            else:
                radius = np.linalg.norm(corners[:, :2] - centre[:2], axis=1).max()
                footprints.append(("disc", centre[:2], radius, top))
    return footprints
