"""The project's env API over a real LIBERO install (``libero`` with its assets).

LIBERO cannot be installed with its assets from the package index, so this module imports it
only when :class:`LiberoEnv` is constructed, and says what to install when it is missing. It
is a thin translation: LIBERO's ``OffScreenRenderEnv`` does the simulation, this class gives
it the contract of :class:`~vlascope_gym.envs.adapter.RobosuiteGymEnv` (observation keys and
spaces, settling actions, the action budget, validated actions, ``info`` keys, scene hooks), so
an agent or a wrapper written for the built-in scene runs on LIBERO unchanged.

Scene hooks: LIBERO places objects from its own fixed initial states, so ``adjust_regions`` is
never called; ``after_placement`` runs after the initial state is set and
``before_observation`` after the settling actions, as in the built-in scene.
"""

from __future__ import annotations

import importlib
import os
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium.error import ResetNeeded

from vlascope_gym.envs.adapter import (
    ACTION_SPACE,
    SETTLE_ACTION,
    check_action,
    check_render_args,
    observation_space,
)
from vlascope_gym.envs.hooks import SceneHookHost

__all__ = ["LiberoEnv", "LIBERO_INSTALL_HINT"]

LIBERO_INSTALL_HINT = (
    "LiberoEnv needs LIBERO and its assets, which are not on the package index: "
    "git clone https://github.com/Lifelong-Robot-Learning/LIBERO && pip install -e LIBERO "
    "(LIBERO pins robosuite 1.4, so use a separate environment from vlascope-gym's built-in "
    "scene). The built-in scene needs none of it: gym.make('vlascope/LiberoSpatial-v0')."
)


def _import_libero():
    try:
        benchmark = importlib.import_module("libero.libero.benchmark")
        libero = importlib.import_module("libero.libero")
        envs = importlib.import_module("libero.libero.envs")
    except ImportError as err:
        raise ImportError(f"{LIBERO_INSTALL_HINT} (import failed: {err})") from err
    return benchmark, libero.get_libero_path, envs.OffScreenRenderEnv


def _quat_xyzw_to_axis_angle(quat: np.ndarray) -> np.ndarray:
    """robosuite's ``quat2axisangle``: the rotation vector of an (x, y, z, w) quaternion."""
    q = np.asarray(quat, dtype=np.float64)
    w = np.clip(q[3], -1.0, 1.0)
    den = np.sqrt(1.0 - w * w)
    if np.isclose(den, 0.0):
        return np.zeros(3)
    return q[:3] * 2.0 * np.arccos(w) / den


class LiberoEnv(SceneHookHost, gym.Env):
    """A task of a LIBERO suite with the observation, action and ``info`` contract of the
    built-in scene (see :class:`~vlascope_gym.envs.libero_spatial.LiberoSpatialEnv`).

    Args:
        task_id: the task's index in the suite.
        suite: the LIBERO benchmark suite (``"libero_spatial"``, ``"libero_object"``, ...).
        camera_size, wrist_image, settle_steps, max_steps, render_mode: as for the built-in
            scene (LIBERO always renders, so ``camera_size`` cannot be None).

    Reset options: ``{"init_state_id": i}`` picks one of the suite's fixed initial states of the
    task (50 for LIBERO-Spatial); without it the reset seed picks one.

    Example (needs LIBERO; see ``LIBERO_INSTALL_HINT``)::

        env = LiberoEnv(task_id=0, camera_size=224)
        obs, info = env.reset(seed=0, options={"init_state_id": 3})
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 20}
    reset_options: ClassVar[tuple[str, ...]] = ("init_state_id",)

    def __init__(
        self,
        task_id: int = 0,
        suite: str = "libero_spatial",
        camera_size: int = 256,
        wrist_image: bool = False,
        settle_steps: int = 10,
        max_steps: int = 220,
        render_mode: str | None = None,
    ):
        check_render_args(camera_size, wrist_image, render_mode, settle_steps, max_steps)
        if camera_size is None:
            raise ValueError("LiberoEnv always renders; pass camera_size (e.g. 224), not None")
        benchmark, get_libero_path, offscreen_env = _import_libero()
        suites = benchmark.get_benchmark_dict()
        if suite not in suites:
            raise ValueError(f"unknown LIBERO suite {suite!r}; choose from {sorted(suites)}")
        self._suite = suites[suite]()
        valid = list(range(self._suite.n_tasks))
        if isinstance(task_id, bool) or not isinstance(task_id, (int, np.integer)):
            raise ValueError(f"task_id must be an int in {valid}; got {task_id!r}")
        if int(task_id) not in valid:
            raise ValueError(f"unknown task_id {task_id!r}; {suite} has task ids {valid}")
        task = self._suite.get_task(int(task_id))
        bddl = os.path.join(get_libero_path("bddl_files"), task.problem_folder, task.bddl_file)
        self._env = offscreen_env(
            bddl_file_name=bddl, camera_heights=int(camera_size), camera_widths=int(camera_size)
        )
        self._init_states = self._suite.get_task_init_states(int(task_id))
        self.task_id = int(task_id)
        self.instruction = str(task.language)
        self.camera_size = int(camera_size)
        self.wrist_image = wrist_image
        self.settle_steps = int(settle_steps)
        self.max_steps = int(max_steps)
        self.render_mode = render_mode
        self.camera_name = "agentview"
        self.init_state_id: int | None = None

        self.observation_space = observation_space(self.camera_size, wrist_image)
        self.action_space = ACTION_SPACE
        self._step = 0
        self._episode_over = True
        self._started = False
        self._raw: dict[str, Any] | None = None

    @property
    def sim(self):
        """LIBERO's robosuite ``MjSim``."""
        return self._env.sim

    @property
    def num_init_states(self) -> int:
        return len(self._init_states)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = sorted(set(options) - set(self.reset_options))
        if unknown:
            raise ValueError(
                f"unknown reset option(s) {unknown}; this env accepts {list(self.reset_options)}"
            )
        init_state_id = options.get("init_state_id")
        if init_state_id is None:
            init_state_id = int(self.np_random.integers(self.num_init_states))
        if isinstance(init_state_id, bool) or not isinstance(init_state_id, (int, np.integer)):
            raise ValueError(f"init_state_id must be an int; got {init_state_id!r}")
        if not 0 <= int(init_state_id) < self.num_init_states:
            raise ValueError(
                f"init_state_id must be in 0..{self.num_init_states - 1}; got {init_state_id}"
            )
        self._episode_over = True
        self._env.reset()
        self._raw = self._env.set_init_state(self._init_states[int(init_state_id)])
        for hook in self.scene_hooks:
            hook.after_placement(self)
        for _ in range(self.settle_steps):
            self._raw, _, _, _ = self._env.step(SETTLE_ACTION)
        for hook in self.scene_hooks:
            hook.before_observation(self)
        if self.scene_hooks:  # hooks may have changed what the cameras see
            self._raw = self._env.env._get_observations(force_update=True)
        self.init_state_id = int(init_state_id)
        self._step = 0
        self._episode_over = False
        self._started = True
        return self._observe(), self._info(bool(self._env.check_success()))

    def step(self, action):
        if not self._started or self._episode_over:
            raise ResetNeeded(
                "step() called before reset() or after the episode ended; call env.reset()"
            )
        action = check_action(action)
        self._raw, _, done, _ = self._env.step(action)
        self._step += 1
        success = bool(done)
        truncated = not success and self._step >= self.max_steps
        self._episode_over = success or truncated
        return self._observe(), float(success), success, truncated, self._info(success)

    def _observe(self) -> dict[str, Any]:
        raw = self._raw
        obs = {"agentview_image": np.asarray(raw["agentview_image"], dtype=np.uint8)}
        if self.wrist_image:
            obs["wrist_image"] = np.asarray(raw["robot0_eye_in_hand_image"], dtype=np.uint8)
        obs["robot_state"] = np.concatenate(
            [
                raw["robot0_eef_pos"],
                _quat_xyzw_to_axis_angle(raw["robot0_eef_quat"]),
                raw["robot0_gripper_qpos"],
            ]
        ).astype(np.float32)
        obs["instruction"] = self.instruction
        return obs

    def _info(self, success: bool) -> dict[str, Any]:
        return {
            "task_id": self.task_id,
            "instruction": self.instruction,
            "success": success,
            "step": self._step,
            "init_state_id": self.init_state_id,
        }

    def render(self) -> np.ndarray | None:
        """The agentview frame, upright."""
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array'")
            return None
        if self._raw is None:
            raise ResetNeeded("render() called before reset(); call env.reset() first")
        return np.ascontiguousarray(np.asarray(self._raw["agentview_image"])[::-1])

    def close(self) -> None:
        env = getattr(self, "_env", None)
        if env is not None:
            env.close()
            self._env = None
