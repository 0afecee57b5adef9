"""LiberoEnv's translation of LIBERO's API into the project's contract.

LIBERO cannot be installed here, so its three entry points (the benchmark registry,
``get_libero_path`` and ``OffScreenRenderEnv``) are stood in for by a minimal ``libero`` package
built on the real simulator: the built-in scene's robosuite env, returning observations under
LIBERO's keys and in LIBERO's conventions (upside-down images, xyzw quaternions, a ``done``
flag on success). What is tested is LiberoEnv's side of that interface.
"""

from __future__ import annotations

import sys
import types

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded
from robosuite.utils import transform_utils

import vlascope_gym  # noqa: F401
from vlascope_gym.envs import LIBERO_SPATIAL_TASKS, SceneHook

N_INIT = 3


class _OffScreenRenderEnv:
    """LIBERO's env interface over the built-in scene (task from the bddl file name)."""

    def __init__(self, bddl_file_name, camera_heights, camera_widths):
        task_id = int(bddl_file_name.rsplit("task", 1)[1].split(".")[0])
        self._gym = gym.make("vlascope/LiberoSpatial-v0", task_id=task_id, camera_size=None)
        self._scene = self._gym.unwrapped.suite_env
        self.env = self  # LIBERO's robosuite env, whose _get_observations LiberoEnv calls
        self.size = camera_heights

    @property
    def sim(self):
        return self._scene.sim

    def _get_observations(self, force_update=False):
        return self._obs()

    def _obs(self):
        base = self._gym.unwrapped
        return {
            "agentview_image": base.render_camera("agentview", self.size),
            "robot0_eye_in_hand_image": base.render_camera("robot0_eye_in_hand", self.size),
            "robot0_eef_pos": base.eef_pos,
            "robot0_eef_quat": transform_utils.mat2quat(base.eef_rotation),
            "robot0_gripper_qpos": base.gripper_qpos,
        }

    def reset(self):
        self._scene.reset()
        return self._obs()

    def set_init_state(self, state):
        self.sim.set_state_from_flattened(state)
        self.sim.forward()
        return self._obs()

    def step(self, action):
        self._scene.step(action)
        done = self.check_success()
        return self._obs(), float(done), done, {}

    def check_success(self):
        return bool(self._scene._check_success())

    def close(self):
        self._gym.close()


class _Suite:
    n_tasks = 10

    def get_task(self, i):
        return types.SimpleNamespace(
            language=LIBERO_SPATIAL_TASKS[i].instruction,
            problem_folder="libero_spatial",
            bddl_file=f"task{i}.bddl",
        )

    def get_task_init_states(self, i):
        env = gym.make("vlascope/LiberoSpatial-v0", task_id=i, camera_size=None, settle_steps=0)
        states = []
        for k in range(N_INIT):
            env.reset(seed=0, options={"init_state_id": k})
            states.append(env.unwrapped.sim.get_state().flatten())
        env.close()
        return np.array(states)


@pytest.fixture()
def fake_libero(monkeypatch):
    libero = types.ModuleType("libero")
    inner = types.ModuleType("libero.libero")
    inner.get_libero_path = lambda key: f"/libero/{key}"
    benchmark = types.ModuleType("libero.libero.benchmark")
    benchmark.get_benchmark_dict = lambda: {"libero_spatial": _Suite}
    envs = types.ModuleType("libero.libero.envs")
    envs.OffScreenRenderEnv = _OffScreenRenderEnv
    for name, module in {
        "libero": libero,
        "libero.libero": inner,
        "libero.libero.benchmark": benchmark,
        "libero.libero.envs": envs,
    }.items():
        monkeypatch.setitem(sys.modules, name, module)


def test_libero_env_gives_the_built_in_contract(fake_libero):
    from vlascope_gym.envs import LiberoEnv

    class Marks(SceneHook):
        calls: list = []

        def after_placement(self, env):
            self.calls.append("after_placement")

        def before_observation(self, env):
            self.calls.append("before_observation")

    env = LiberoEnv(task_id=2, camera_size=32, wrist_image=True, max_steps=2)
    hook = Marks()
    env.add_scene_hook(hook)
    with pytest.raises(ResetNeeded):
        env.step(np.zeros(7))
    obs, info = env.reset(seed=0, options={"init_state_id": 1})
    assert hook.calls == ["after_placement", "before_observation"]
    assert env.observation_space.contains(obs)
    assert obs["instruction"] == LIBERO_SPATIAL_TASKS[2].instruction
    assert info == {
        "task_id": 2,
        "instruction": obs["instruction"],
        "success": False,
        "step": 0,
        "init_state_id": 1,
    }
    # The same observation the built-in scene gives for the same state.
    base = env._env._gym.unwrapped
    np.testing.assert_allclose(obs["robot_state"], base._robot_state(), atol=1e-6)
    with pytest.raises(ValueError, match="non-finite"):
        env.step([0, 0, 0, np.nan, 0, 0, 0])
    _, _, terminated, truncated, info = env.step(np.zeros(7))
    assert (terminated, truncated, info["step"]) == (False, False, 1)
    _, _, terminated, truncated, info = env.step(np.zeros(7))
    assert (terminated, truncated, info["step"]) == (False, True, 2)
    with pytest.raises(ValueError, match=r"init_state_id must be in 0..2"):
        env.reset(options={"init_state_id": 3})
    _, info = env.reset(seed=4)
    assert 0 <= info["init_state_id"] < N_INIT
    env.close()


def test_libero_env_bad_arguments(fake_libero):
    from vlascope_gym.envs import LiberoEnv

    with pytest.raises(ValueError, match=r"task ids \[0, 1, 2"):
        LiberoEnv(task_id=12, camera_size=32)
    with pytest.raises(ValueError, match="unknown LIBERO suite"):
        LiberoEnv(suite="libero_99", camera_size=32)
    with pytest.raises(ValueError, match="always renders"):
        LiberoEnv(camera_size=None)
