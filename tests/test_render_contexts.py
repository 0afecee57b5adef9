"""Several envs in one process: one env's end must not spoil another's frames.

robosuite's render context frees its GL objects in whichever GL context is current when it is
deleted; without :func:`vlascope_gym.envs.rendering.free_in_own_context` an env dropped
without ``close()`` and collected later deletes another env's textures and buffers (its
frames were measured 117 grey levels per pixel away from what it drew before). The
LIBERO-Spatial envs and the robosuite envs the shifts wrap install the guard.
"""

from __future__ import annotations

import gc

import gymnasium as gym
import numpy as np
import pytest
from env_helpers import robosuite_camera_env

import vlascope_gym  # noqa: F401  (registers the env id)
from vlascope_gym.envs.rendering import free_in_own_context

SIZE = 64


def _env(task_id: int):
    return gym.make("vlascope/LiberoSpatial-v0", task_id=task_id, camera_size=SIZE)


def _frame(env) -> np.ndarray:
    obs, _ = env.reset(seed=0, options={"init_state_id": 0})
    return obs["agentview_image"].astype(np.int16)


@pytest.fixture
def watched():
    """An env whose first frame is known, and the frame."""
    env = _env(1)
    frame = _frame(env)
    yield env, frame
    env.close()


def test_an_env_dropped_unclosed_leaves_the_others_frames_as_they_were(watched):
    env, frame = watched
    other = _env(0)
    _frame(other)
    _frame(env)  # this env's GL context is the current one when the other goes
    del other
    gc.collect()
    assert np.array_equal(_frame(env), frame)


def test_closing_an_env_leaves_the_others_frames_as_they_were(watched):
    env, frame = watched
    other = _env(2)
    _frame(other)
    _frame(env)
    other.close()
    assert np.array_equal(_frame(env), frame)


def test_a_shifted_robosuite_env_dropped_unclosed_leaves_the_others_frames(watched):
    pytest.importorskip("robosuite")
    from robosuite.wrappers import GymWrapper

    from vlascope_gym.perturb import LightShift

    env, frame = watched
    suite = robosuite_camera_env("Lift", SIZE)
    lift = LightShift(GymWrapper(suite), level=2)
    lift.reset(seed=0)  # a hard reset: robosuite deletes its context and makes another
    _frame(env)
    del lift, suite
    gc.collect()
    assert np.array_equal(_frame(env), frame)


def test_the_guard_is_installed_once():
    from robosuite.utils.binding_utils import MjRenderContext, MjRenderContextOffscreen

    free_in_own_context()
    release = MjRenderContext.__del__
    free_in_own_context()
    assert MjRenderContext.__del__ is release and MjRenderContext.frees_in_own_context
    assert MjRenderContextOffscreen.__del__ is release  # what the envs use inherits it
