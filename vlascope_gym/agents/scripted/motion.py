"""The scripted agent's hands: the pick-and-place phases, driven by beliefs.

:class:`PickAndPlace` runs the phases of :mod:`vlascope_gym.agents.grasp` (the rim grasp the
oracle proves on this robot and controller, with the same planner for the hand's yaw and
the rim side) from what the agent believes (where the bowl's bottom is, where the goal is,
the obstacles it perceives) and what it feels (the grip site's pose and the fingers'
positions in ``robot_state``). Unlike the oracle it cannot see the bowl swing in the grasp
nor feel the bowl touch the goal: it assumes the bowl hangs where it was grasped, and it
lowers the bowl until the hand stops sinking.

Commands are OSC_POSE deltas in [-1, 1] (a full-scale position command moves the hand
about 1.3 cm per step), like the decoded commands of a LIBERO policy.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vlascope_gym.agents import grasp
from vlascope_gym.agents.grasp import PHASES, GraspPlan
from vlascope_gym.agents.scripted import prior

__all__ = ["PickAndPlace", "PHASES", "MotionState"]

_STALL_STEPS = 4  # steps without progress that mean the hand is held back
_STALL_M = 0.001  # less motion than this over those steps is no progress


@dataclass
class MotionState:
    """What the phase machine did at one step (for the agent's representation)."""

    phase: int
    phase_steps: int
    waypoint: np.ndarray
    error: np.ndarray
    gripper_open: bool


class PickAndPlace:
    """One pick-and-place, from beliefs.

    Args:
        gain: proportional gain from position error (m) to command units.
        rotation_gain: the same for the orientation error (rad).
    """

    def __init__(self, gain: float = 40.0, rotation_gain: float = 3.0):
        if not (np.isfinite(gain) and gain > 0 and np.isfinite(rotation_gain)) or rotation_gain < 0:
            raise ValueError(
                f"gain must be > 0 and rotation_gain >= 0; got {gain!r}, {rotation_gain!r}"
            )
        self.gain = float(gain)
        self.rotation_gain = float(rotation_gain)
        self.reset()

    def reset(self) -> None:
        self.phase = 0
        self.phase_steps = 0
        self.plan: GraspPlan | None = None
        self._start: np.ndarray | None = None  # the hand's rotation at the first step
        self._offset: np.ndarray | None = None  # grip site - bowl bottom centre, at the grasp
        self._carry_z = grasp.CARRY_Z
        self._lift_z = grasp.CARRY_Z
        self._grasp_xy: np.ndarray | None = None
        self._fingers: np.ndarray | None = None
        self._trail: list[np.ndarray] = []

    @property
    def phase_name(self) -> str:
        return PHASES[self.phase]

    @property
    def holding(self) -> bool:
        """Whether the plan is past the grasp (the bowl now moves with the hand)."""
        return self.phase >= PHASES.index("lift")

    def step(
        self,
        robot_state: np.ndarray,
        bowl: np.ndarray | None,
        goal: np.ndarray | None,
        obstacles: list[tuple] = (),
        goal_top: float = prior.PLATE_TOP,
    ) -> tuple[np.ndarray, MotionState]:
        """The next command ``(7,)`` (gripper 1 = open, 0 = closed) and what was done.

        Args:
            robot_state: the observation's ``robot_state`` (grip site position, axis-angle,
                finger positions).
            bowl: believed world position of the target bowl's bottom centre; None while
                the bowl is not found (the hand then holds still, open, and waits).
            goal: believed world position of the goal's centre; None while unknown (the
                hand then waits at carrying height).
            obstacles: footprints (:mod:`vlascope_gym.agents.grasp`) of the other objects,
                for planning the grasp.
            goal_top: height of the goal's surface, where the bowl's bottom comes to rest.
        """
        eef = np.asarray(robot_state[:3], dtype=float)
        rotation, _ = cv2.Rodrigues(np.asarray(robot_state[3:6], dtype=float))
        fingers = np.asarray(robot_state[6:8], dtype=float)
        if self._start is None:
            self._start = rotation.copy()
        if self.plan is None and bowl is not None:
            rim_top = bowl[2] + prior.BOWL_HEIGHT
            target = goal if goal is not None else bowl
            self.plan = grasp.plan_grasp(
                self._start, bowl, target, rim_top, list(obstacles), prior.ROBOT_BASE
            )
        hold = self._start if self.plan is None else self.plan.rotation
        self._trail.append(eef)

        gripper_open = True
        done = False
        phase = PHASES[self.phase]
        waypoint = eef.copy()
        if phase in ("approach", "descend", "close") and bowl is None:
            pass  # nothing to reach for: hold still and keep looking
        elif phase in ("approach", "descend", "close"):
            rim_top = bowl[2] + prior.BOWL_HEIGHT
            grasp_xy = self.plan.grasp_xy(bowl)
            if phase == "approach":
                z = max(rim_top + grasp.CLEARANCE, min(eef[2], grasp.CARRY_Z))
                waypoint = np.array([*grasp_xy, z])
                turned = np.linalg.norm(grasp.rotation_error(hold, rotation)) < 0.05
                done = grasp.reached(eef, waypoint, 0.008) and turned
            elif phase == "descend":
                waypoint = np.array([*grasp_xy, rim_top - grasp.GRASP_DEPTH])
                done = grasp.reached(eef, waypoint, 0.004) or self.phase_steps > 30
            else:
                waypoint = np.array([*grasp_xy, rim_top - grasp.GRASP_DEPTH])
                gripper_open = False
                done = self._fingers_settled(fingers) or self.phase_steps > 25
                if done:
                    self._offset = eef - bowl
        elif phase == "lift":
            gripper_open = False
            if self.phase_steps == 0:
                self._carry_z = max(grasp.CARRY_Z, eef[2] + 0.10)
                self._lift_z = eef[2] + grasp.LIFT
                self._grasp_xy = eef[:2].copy()
            waypoint = np.array([*self._grasp_xy, self._carry_z])
            done = eef[2] > self._lift_z
        elif phase == "carry":
            gripper_open = False
            if goal is not None:
                waypoint = np.array([*(goal[:2] + self._offset[:2]), self._carry_z])
                # The stretched arm may stop short of a far goal: close enough will do.
                near = grasp.reached(eef[:2], waypoint[:2], 0.015)
                done = grasp.reached(eef[:2], waypoint[:2], 0.006) or (near and self._stalled())
            else:
                waypoint = np.array([*eef[:2], self._carry_z])
        elif phase == "lower":
            gripper_open = False
            xy = eef[:2] if goal is None else goal[:2] + self._offset[:2]
            # Aim below the surface: the bowl stops on it, and the hand with it.
            z = goal_top - grasp.PRESS + self._offset[2]
            waypoint = np.array([*xy, z])
            # Open only once the bowl stands on the goal: a dropped bowl tips over.
            done = eef[2] < z + 0.002 or self._stalled() or self.phase_steps > 40
        elif phase == "release":
            done = self._fingers_settled(fingers) or self.phase_steps > 25
        else:  # retreat, then hold
            waypoint = np.array([*eef[:2], max(eef[2], goal_top + 0.12)])

        error = waypoint - eef
        command = np.zeros(7)
        command[:3] = np.clip(self.gain * error, -1.0, 1.0)
        command[3:6] = np.clip(self.rotation_gain * grasp.rotation_error(hold, rotation), -1, 1)
        command[6] = 1.0 if gripper_open else 0.0
        state = MotionState(self.phase, self.phase_steps, waypoint, error, gripper_open)

        self.phase_steps += 1
        if done and self.phase < len(PHASES) - 1:
            self.phase += 1
            self.phase_steps = 0
            self._fingers = None
            self._trail = []
        return command, state

    def _stalled(self) -> bool:
        """Whether the hand moved less than a millimetre over the last few steps."""
        if len(self._trail) <= _STALL_STEPS:
            return False
        return bool(np.linalg.norm(self._trail[-1] - self._trail[-1 - _STALL_STEPS]) < _STALL_M)

    def _fingers_settled(self, fingers: np.ndarray) -> bool:
        settled = grasp.fingers_settled(self._fingers, fingers, self.phase_steps)
        self._fingers = fingers
        return settled
