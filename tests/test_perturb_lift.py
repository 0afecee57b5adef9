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
