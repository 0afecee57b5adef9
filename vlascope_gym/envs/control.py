"""robosuite's controller substep for the built-in scene, without its per-call overhead.

robosuite runs its controller at every physics substep (25 per 20 Hz action). For a
fixed-base arm with an ``OSC_POSE`` arm controller and a gripper, each substep reads the
controller's reference site and its Jacobians, the arm's joint state and mass matrix, computes
the operational-space torques and the gripper's command, clips them to the actuators' ranges
and writes ``data.ctrl``. In robosuite 1.5 most of the time of that goes to the Python around
the arithmetic: site names looked up at every call, the same Jacobian computed three times,
the action limits rebuilt three times per substep, copies of copies. With rendering off it is
about two thirds of a step.

:class:`FastArmControl` does the same substep with the same arithmetic (the same NumPy calls on
the same operands, robosuite's own ``opspace_matrices`` and ``nullspace_torques``), with ids,
index arrays and limits looked up once. It updates the controller objects' state exactly as
robosuite does (``ref_pos``, ``J_full``, ``mass_matrix``, ``torques``, the ``new_update``
flag ...), so that robosuite's own ``set_goal`` and ``reset`` keep working on them, and it
calls robosuite's ``set_goal`` at each policy step. Trajectories are bit-for-bit those of
robosuite's path (``tests/test_fast_control.py``). What it leaves out is what nobody reads here:
the robot's history buffers (``recent_qpos``, ``recent_torques``, ``recent_ee_acc`` ...), which
robosuite fills at every policy step and only its Wipe task and the robot's ``js_energy`` and
``ee_ft_integral`` read.

It applies only to the configuration it was written for, and says why not otherwise
(:func:`unsupported_reason`); the scene then keeps robosuite's path.
"""

from __future__ import annotations

import mujoco
import numpy as np
from robosuite.utils.control_utils import nullspace_torques, opspace_matrices, orientation_error

__all__ = ["FastArmControl", "unsupported_reason"]


def unsupported_reason(robot) -> str | None:
    """Why :class:`FastArmControl` cannot drive ``robot`` (None when it can)."""
    from robosuite.controllers.parts.arm.osc import OperationalSpaceController
    from robosuite.controllers.parts.gripper.simple_grip import SimpleGripController
    from robosuite.robots.fixed_base_robot import FixedBaseRobot

    if type(robot) is not FixedBaseRobot:
        return f"robot is a {type(robot).__name__}, not a FixedBaseRobot"
    parts = robot.composite_controller.part_controllers
    if list(parts) != ["right", "right_gripper"]:
        return f"controller parts are {list(parts)}, not ['right', 'right_gripper']"
    arm, grip = parts["right"], parts["right_gripper"]
    if type(arm) is not OperationalSpaceController or type(grip) is not SimpleGripController:
        return f"controllers are {type(arm).__name__} and {type(grip).__name__}"
    if arm.interpolator_pos is not None or arm.interpolator_ori is not None:
        return "the arm controller interpolates"
    if grip.interpolator is not None:
        return "the gripper controller interpolates"
    if arm.input_ref_frame != "base":
        return f"the arm controller's input frame is {arm.input_ref_frame!r}, not 'base'"
    if arm.num_ref_sites != 1:
        return "the arm controller has several reference sites"
    if not arm.lite_physics:
        return "the arm controller runs without lite_physics"
    if not robot._enabled_parts.get("right") or not robot._enabled_parts.get("right_gripper"):
        return "a controller part is disabled"
    return None


class FastArmControl:
    """One robosuite controller substep of a fixed-base OSC_POSE arm with a gripper.

    Args:
        robot: the robosuite robot (``env.robots[0]``) after the env's first reset; its
            configuration must pass :func:`unsupported_reason`.

    ``control(action, policy_step)`` replaces ``robot.control`` (``env._pre_action``).
    Make a new one whenever robosuite rebuilds the simulation (a hard reset), since it keeps
    the model's ids and the sim's buffers.
    """

    def __init__(self, robot):
        reason = unsupported_reason(robot)
        if reason is not None:
            raise ValueError(f"FastArmControl cannot drive this robot: {reason}")
        cc = robot.composite_controller
        self.robot = robot
        self.composite = cc
        self.arm = cc.part_controllers["right"]
        self.grip = cc.part_controllers["right_gripper"]
        sim = robot.sim
        self.sim = sim
        self.model = sim.model._model
        self.data = sim.data._data
        arm = self.arm
        self.ref_site = sim.model.site_name2id(arm.ref_name)
        self.center_site = sim.model.site_name2id(f"{arm.naming_prefix}{arm.part_name}_center")
        nv = self.model.nv
        self.jacp = np.zeros((3, nv))
        self.jacr = np.zeros((3, nv))
        self.full_m = np.ndarray(shape=(nv, nv), dtype=np.float64, order="C")
        self.arm_qpos = np.asarray(arm.qpos_index)
        self.arm_qvel = np.asarray(arm.qvel_index)
        self.grip_qpos = np.asarray(self.grip.qpos_index)
        self.grip_qvel = np.asarray(self.grip.qvel_index)
        self.action_dim = robot.action_dim
        ranges = sim.model.actuator_ctrlrange
        self.ctrl_index = {
            part: np.asarray(index) for part, index in robot._ref_actuators_indexes_dict.items()
        }
        self.ctrl_low = {part: ranges[i, 0] for part, i in self.ctrl_index.items()}
        self.ctrl_high = {part: ranges[i, 1] for part, i in self.ctrl_index.items()}

    # robosuite's CompositeController.update_state: the arm's origin is its base site.
    def _update_origin(self) -> None:
        data = self.sim.data
        self.arm.update_origin(
            np.array(data.site_xpos[self.center_site]),
            np.array(data.site_xmat[self.center_site].reshape([3, 3])),
        )

    # Controller.update (lite physics, one reference site) with one mj_jacSite call: jacp and
    # jacr are computed independently by MuJoCo, so asking for both at once gives the same
    # numbers as robosuite's separate calls.
    def _update_arm(self) -> None:
        arm, model, data = self.arm, self.model, self.data
        qvel = self.sim.data.qvel
        arm.ref_pos[:] = np.array(data.site_xpos[self.ref_site])
        arm.ref_ori_mat[:, :] = np.array(data.site_xmat[self.ref_site].reshape([3, 3]))
        jacp, jacr = self.jacp, self.jacr
        mujoco.mj_jacSite(model, data, jacp, jacr, self.ref_site)
        arm.ref_pos_vel[:] = np.dot(jacp, qvel)
        arm.ref_ori_vel[:] = np.dot(jacr, qvel)
        arm.J_pos[:, :] = jacp[:, self.arm_qvel]
        arm.J_ori[:, :] = jacr[:, self.arm_qvel]
        arm.J_full[:, :] = np.vstack([arm.J_pos, arm.J_ori])
        arm.joint_pos = np.array(self.sim.data.qpos[self.arm_qpos])
        arm.joint_vel = np.array(qvel[self.arm_qvel])
        mujoco.mj_fullM(model, self.full_m, data.qM)
        arm.mass_matrix = self.full_m[self.arm_qvel, :][:, self.arm_qvel]
        arm.new_update = False

    # OperationalSpaceController.run_controller, input frame "base", no interpolators.
    def _arm_torques(self) -> np.ndarray:
        arm = self.arm
        if arm.new_update:
            self._update_arm()
        desired_world_pos = arm.origin_pos + np.dot(arm.origin_ori, arm.goal_pos)
        desired_world_ori = np.dot(arm.origin_ori, arm.goal_ori)
        ori_error = orientation_error(desired_world_ori, arm.ref_ori_mat)
        position_error = desired_world_pos - arm.ref_pos
        jacp, jacr = self.jacp, self.jacr
        mujoco.mj_jacSite(self.model, self.data, jacp, jacr, self.center_site)
        qvel = self.sim.data.qvel
        base_pos_vel = np.dot(jacp, qvel)
        base_ori_vel = np.dot(jacr, qvel)
        vel_pos_error = -(arm.ref_pos_vel - base_pos_vel)
        desired_force = np.multiply(position_error, arm.kp[0:3]) + np.multiply(
            vel_pos_error, arm.kd[0:3]
        )
        vel_ori_error = -(arm.ref_ori_vel - base_ori_vel)
        desired_torque = np.multiply(ori_error, arm.kp[3:6]) + np.multiply(
            vel_ori_error, arm.kd[3:6]
        )
        lambda_full, lambda_pos, lambda_ori, nullspace_matrix = opspace_matrices(
            arm.mass_matrix, arm.J_full, arm.J_pos, arm.J_ori
        )
        if arm.uncoupling:
            decoupled_wrench = np.concatenate(
                [np.dot(lambda_pos, desired_force), np.dot(lambda_ori, desired_torque)]
            )
        else:
            decoupled_wrench = np.dot(lambda_full, np.concatenate([desired_force, desired_torque]))
        torques = np.dot(arm.J_full.T, decoupled_wrench) + self.sim.data.qfrc_bias[self.arm_qvel]
        torques += nullspace_torques(
            arm.mass_matrix, nullspace_matrix, arm.initial_joint, arm.joint_pos, arm.joint_vel
        )
        arm.torques = torques
        arm.new_update = True
        return torques

    # SimpleGripController.run_controller, no interpolator.
    def _grip_command(self) -> np.ndarray:
        grip = self.grip
        if grip.goal_qvel is None:
            grip.set_goal(np.zeros(grip.control_dim))
        if grip.new_update:
            grip.joint_pos = np.array(self.sim.data.qpos[self.grip_qpos])
            grip.joint_vel = np.array(self.sim.data.qvel[self.grip_qvel])
            grip.new_update = False
        vels = np.array(grip.goal_qvel)
        if grip.use_action_scaling:
            ctrl_range = np.stack([grip.actuator_min, grip.actuator_max], axis=-1)
            bias = 0.5 * (ctrl_range[:, 1] + ctrl_range[:, 0])
            weight = 0.5 * (ctrl_range[:, 1] - ctrl_range[:, 0])
            vels = bias + weight * vels
        grip.vels = vels
        grip.new_update = True
        return vels

    def control(self, action, policy_step: bool = False) -> None:
        """robosuite's ``FixedBaseRobot.control`` for this configuration."""
        if len(action) != self.action_dim:
            raise ValueError(
                f"environment got invalid action dimension: expected {self.action_dim}, "
                f"got {len(action)}"
            )
        # robosuite sets the origin a second time after set_goal, to the same values: set_goal
        # reads the sim but does not move it.
        self._update_origin()
        if policy_step:
            self.composite.set_goal(action)
        ctrl = self.sim.data.ctrl
        applied_parts = (("right", self._arm_torques()), ("right_gripper", self._grip_command()))
        for part, applied in applied_parts:
            ctrl[self.ctrl_index[part]] = np.clip(
                applied, self.ctrl_low[part], self.ctrl_high[part]
            )
