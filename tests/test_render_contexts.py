"""Several envs in one process: one env's birth or end must not spoil another's frames.

robosuite's render context draws and frees its GL objects in whichever GL context is current;
without :func:`vlascope_gym.envs.rendering.render_in_own_context` a robosuite env drew its
observation with the textures of the env made after it (1.3 grey levels per pixel away at
64 px), and an env dropped without ``close()`` and collected later deleted another env's
textures and buffers (its frames were measured 117 grey levels per pixel away from what it
drew before). The LIBERO-Spatial envs and the robosuite envs the shifts wrap install the guard.
"""

from __future__ import annotations

import gc

import gymnasium as gym
import numpy as np
import pytest
from env_helpers import robosuite_camera_env

import vlascope_gym  # noqa: F401  (registers the env id)
from vlascope_gym.envs.rendering import render_in_own_context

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


def _suite_frame(suite) -> np.ndarray:
    suite.rng.bit_generator.state = np.random.PCG64(3).state
    return suite.reset()["agentview_image"].astype(np.int16)


def test_a_robosuite_env_draws_its_observation_in_its_own_context_after_another_is_made():
    pytest.importorskip("robosuite")
    render_in_own_context()
    stack = robosuite_camera_env("Stack", SIZE, hard_reset=False)
    frame = _suite_frame(stack)
    lift = robosuite_camera_env("Lift", SIZE)  # its context is the current one now
    lift.reset()
    try:
        assert np.array_equal(_suite_frame(stack), frame)
    finally:
        lift.close()
        stack.close()


def test_the_guard_is_installed_once():
    from robosuite.utils.binding_utils import MjRenderContext, MjRenderContextOffscreen

    render_in_own_context()
    release = MjRenderContext.__del__
    render_in_own_context()
    assert MjRenderContext.__del__ is release and MjRenderContext.renders_in_own_context
    assert MjRenderContextOffscreen.__del__ is release  # what the envs use inherits it
