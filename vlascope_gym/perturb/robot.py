"""The robot shift: the arm starts from perturbed joint positions."""

from __future__ import annotations

import re
from typing import Any

import gymnasium as gym
import numpy as np

from vlascope_gym.perturb.base import SceneShiftWrapper, ShiftHook
from vlascope_gym.perturb.levels import LEVELS

ROBOT_LEVELS: dict[int, float] = {lv: round(0.1 * lv, 4) for lv in LEVELS}
"""Norm (rad) of the offset added to the 7 arm joints' initial positions."""

ARM_JOINT_PATTERN = r"robot0_joint\d+"
"""robosuite's names for the first robot's arm joints (``robot0_joint1`` ... ``7``)."""


def arm_joints(sim, pattern: str = ARM_JOINT_PATTERN) -> list[str]:
    """The arm joint names of ``sim``'s model, in joint-number order."""
    names = [sim.model.joint_id2name(i) for i in range(sim.model.njnt)]
    joints = [n for n in names if n and re.fullmatch(pattern, n)]
    return sorted(joints, key=lambda n: int(re.findall(r"\d+", n)[-1]))


class _RobotHook(ShiftHook):
    def __init__(self, pattern: str):
        super().__init__()
        self.pattern = pattern

    def check(self, env: Any) -> None:
        if not arm_joints(env.sim, self.pattern):
            raise TypeError(
                f"RobotShift found no arm joints matching {self.pattern!r} in the scene; "
                "pass joint_pattern= matching the arm's joint names"
            )

    # Disarmed, the hook does nothing: the scene sets the arm's own initial state anyway.
    def on_after_placement(self, env: Any) -> dict[str, Any]:
        sim = env.sim
        joints = arm_joints(sim, self.pattern)
        direction = np.asarray(self.params["direction"], dtype=float)
        if len(joints) != len(direction):
            raise RuntimeError(
                f"RobotShift drew a {len(direction)}-D offset but the arm has joints {joints}"
            )
        addr = [sim.model.get_joint_qpos_addr(j) for j in joints]
        vel = [sim.model.get_joint_qvel_addr(j) for j in joints]
        jid = [sim.model.joint_name2id(j) for j in joints]
        default = sim.data.qpos[addr].copy()
        target = default + self.params["magnitude_rad"] * direction
        limited = sim.model.jnt_limited[jid].astype(bool)
        low, high = sim.model.jnt_range[jid].T
        target = np.where(limited, np.clip(target, low, high), target)
        sim.data.qpos[addr] = target
        sim.data.qvel[vel] = 0.0
        sim.forward()
        return {
            "joints": joints,
            "default_qpos": [round(float(v), 6) for v in default],
            "qpos": [round(float(v), 6) for v in target],
            "applied_norm_rad": round(float(np.linalg.norm(target - default)), 6),
        }


class RobotShift(SceneShiftWrapper):
    """Starts the arm at its initial joint positions plus a random offset (LIBERO-Plus).

    The offset is a random unit direction in joint space (7-D for the Panda) times
    ``0.1 * level`` rad. It is applied after the scene has set its own initial state and
    before the settling actions, which still run; an offset that would leave a joint's
    range is clipped to it (``params["applied_norm_rad"]`` reports the offset applied).

    Args:
        env: a robosuite env (robosuite's ``GymWrapper`` or the project's scene envs).
        level: 1 (0.1 rad) to 5 (0.5 rad).
        joint_pattern: regular expression of the arm joints' names.

    Example:
        >>> import gymnasium as gym, vlascope_gym
        >>> from vlascope_gym.perturb import RobotShift
        >>> env = RobotShift(gym.make("vlascope/LiberoSpatial-v0", camera_size=64), level=2)
        >>> obs, info = env.reset(seed=0)
        >>> info["shift"]["params"]["magnitude_rad"]
        0.2
    """

    shift_type = "robot"
    levels = ROBOT_LEVELS

    @classmethod
    def describe(cls, level: int) -> str:
        return f"initial arm joints + {ROBOT_LEVELS[level]:g} rad (7-D norm)"

    def __init__(self, env: gym.Env, level: int, *, joint_pattern: str = ARM_JOINT_PATTERN):
        super().__init__(env, level, _RobotHook(joint_pattern), joint_pattern=joint_pattern)
        self.n_joints = len(arm_joints(self._host.sim, joint_pattern))

    def draw(self, rng: np.random.Generator) -> dict[str, Any]:
        direction = rng.standard_normal(self.n_joints)
        direction /= np.linalg.norm(direction)
        return {
            "magnitude_rad": ROBOT_LEVELS[self.level],
            "direction": [round(float(v), 6) for v in direction],
        }
