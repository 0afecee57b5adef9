"""A layout draw that collides is drawn again inside reset; the episode then steps normally.

gymnasium 1.4.0's PassiveEnvChecker (gym.make's default) breaks on this: a first reset that
raises leaves it marked as checked with no data, and the first step then raises TypeError.
pyproject pins gymnasium < 1.4 for that reason; this test fails on 1.4.0.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

import vlascope_gym  # noqa: F401  (registers the env id)
from vlascope_gym.perturb import make_shift


def test_a_redrawn_layout_steps_through_gym_makes_checker():
    env = make_shift(gym.make("vlascope/LiberoSpatial-v0", task_id=2, camera_size=32), "layout", 3)
    # This seed's first draw puts two objects in contact (found by the rates benchmark).
    obs, info = env.reset(seed=2291348428, options={"init_state_id": 1})
    assert info["shift"]["params"]["attempts"] > 1
    for _ in range(2):
        obs, _, terminated, truncated, info = env.step(np.zeros(7))
    assert not (terminated or truncated) and info["shift"]["type"] == "layout"
    env.close()
