"""The shift wrappers on robosuite's own Lift task, through the project's adapter."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from vlascope_gym.envs.adapter import RobosuiteGymEnv
from vlascope_gym.perturb import LayoutShift, make_shift

RESET = {"seed": 3}
TYPES = ("background", "camera", "light", "noise", "robot")


@pytest.fixture(scope="module")
def lift():
    env = RobosuiteGymEnv.from_suite("Lift", instruction="lift the red cube", camera_size=64)
    yield env
    env.close()


@pytest.fixture(scope="module")
def baseline(lift):
    return lift.reset(**RESET)[0]


@pytest.mark.parametrize("shift", TYPES)
def test_shifts_that_make_sense_on_lift_change_what_the_policy_sees(lift, baseline, shift):
    wrapper = make_shift(lift, shift, 3)
    try:
        obs, info = wrapper.reset(**RESET)
        assert info["shift"]["type"] == shift
        image_change = np.abs(obs["agentview_image"].astype(float) - baseline["agentview_image"])
        assert image_change.mean() > 0.2
        if shift == "robot":
            assert np.abs(obs["robot_state"] - baseline["robot_state"]).max() > 1e-3
            assert len(info["shift"]["params"]["joints"]) == 7
        check_env(wrapper, skip_close_check=True)
    finally:
        if hasattr(wrapper, "detach"):
            wrapper.detach()
    assert np.array_equal(lift.reset(**RESET)[0]["agentview_image"], baseline["agentview_image"])


def test_language_on_an_instruction_outside_libero(lift):
    obs, info = make_shift(lift, "language", 2).reset(**RESET)
    assert "red cube" in obs["instruction"] and obs["instruction"] != "lift the red cube"
    assert info["original_instruction"] == "lift the red cube"


def test_layout_refuses_lift_and_says_why(lift):
    with pytest.raises(TypeError, match="LiberoSpatial"):
        LayoutShift(lift, 2)
    assert lift.scene_hooks == ()


def test_the_hook_comes_with_the_first_reset_and_goes_with_detach(lift, baseline):
    wrapper = make_shift(lift, "camera", 4)
    assert lift.scene_hooks == ()  # constructing registers nothing
    wrapper.reset(**RESET)
    assert lift.scene_hooks == (wrapper.hook,)
    assert wrapper.detach() is lift and lift.scene_hooks == ()
    assert np.array_equal(lift.reset(**RESET)[0]["agentview_image"], baseline["agentview_image"])


def test_close_unregisters_the_hook_and_closes_the_env():
    env = RobosuiteGymEnv.from_suite("Lift", instruction="lift the red cube", camera_size=32)
    wrapper = make_shift(env, "light", 2)
    wrapper.reset(**RESET)
    assert env.scene_hooks == (wrapper.hook,)
    wrapper.close()
    assert env.scene_hooks == () and env.suite_env is None
