"""The scripted agent's hand odometry: home is where episodes start, and a robot shift is an
error the agent carries (``vlascope_gym.agents.scripted.odometry``)."""

from __future__ import annotations

import cv2
import gymnasium as gym
import numpy as np
import pytest

import vlascope_gym  # noqa: F401  (registers the env ids)
from vlascope_gym.agents import ScriptedAgent
from vlascope_gym.agents.scripted import prior
from vlascope_gym.agents.scripted.odometry import HandOdometry
from vlascope_gym.envs.tasks import TABLE_OFFSET
from vlascope_gym.perturb import make_shift

ENV_ID = "vlascope/LiberoSpatial-v0"


def _rotation(rotvec) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(rotvec, dtype=float))[0]


@pytest.fixture(scope="module")
def env():
    env = gym.make(ENV_ID, task_id=4, camera_size=64)
    yield env
    env.close()


@pytest.mark.parametrize("task_id, init_state_id", [(0, 0), (6, 7), (9, 3)])
def test_home_is_where_every_episode_starts(task_id, init_state_id):
    env = gym.make(ENV_ID, task_id=task_id, camera_size=32)
    obs, _ = env.reset(seed=5, options={"init_state_id": init_state_id})
    env.close()
    state = obs["robot_state"].astype(float)
    np.testing.assert_allclose(state[:3], prior.HOME_GRIP_SITE, atol=1e-6)
    turned = _rotation(state[3:6]) @ _rotation(prior.HOME_ROTATION).T
    assert np.linalg.norm(cv2.Rodrigues(turned)[0]) < 1e-6
    odometry = HandOdometry()
    np.testing.assert_array_equal(odometry(state), state)
    assert odometry.at_home


def test_a_start_at_home_passes_through_unchanged():
    odometry = HandOdometry(home_position=[0.1, 0.2, 1.0], home_rotvec=[np.pi, 0.0, 0.0])
    start = np.array([0.1, 0.2, 1.0, np.pi, 0.0, 0.0, 0.04, -0.04])
    moved = np.array([0.3, -0.1, 0.9, 2.0, 1.0, 0.5, 0.01, -0.01])
    np.testing.assert_array_equal(odometry(start), start)
    np.testing.assert_array_equal(odometry(moved), moved)
    assert odometry.at_home
    np.testing.assert_allclose(odometry.start_error, 0.0, atol=1e-12)


def test_an_offset_start_is_believed_home_and_the_motion_is_added():
    home_p, home_r = np.array([-0.2, 0.0, 1.17]), np.array([np.pi, 0.0, 0.0])
    odometry = HandOdometry(home_position=home_p, home_rotvec=home_r)
    start_r = cv2.Rodrigues(np.array([0.1, -0.3, 0.2]))[0] @ _rotation(home_r)
    start = np.r_[[-0.1, 0.05, 1.1], cv2.Rodrigues(start_r)[0].ravel(), [0.03, -0.03]]
    believed = odometry(start)
    np.testing.assert_allclose(believed[:3], home_p, atol=1e-12)
    np.testing.assert_allclose(_rotation(believed[3:6]), _rotation(home_r), atol=1e-6)
    np.testing.assert_allclose(odometry.start_error, [0.1, 0.05, -0.07], atol=1e-12)
    assert not odometry.at_home

    # The hand then moves 3 cm along x and turns 0.4 rad about z (world frame, like OSC).
    turn = cv2.Rodrigues(np.array([0.0, 0.0, 0.4]))[0]
    later = np.r_[[-0.07, 0.05, 1.1], cv2.Rodrigues(turn @ start_r)[0].ravel(), [0.01, -0.01]]
    believed = odometry(later)
    np.testing.assert_allclose(believed[:3], home_p + [0.03, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(_rotation(believed[3:6]), turn @ _rotation(home_r), atol=1e-6)
    np.testing.assert_array_equal(believed[6:], [0.01, -0.01])  # fingers as reported

    odometry.reset()
    np.testing.assert_allclose(odometry(later)[:3], home_p, atol=1e-12)  # a new start


def test_bad_arguments_say_what_to_pass():
    with pytest.raises(ValueError, match="home_position must be 3 finite numbers"):
        HandOdometry(home_position=[0.0, 1.0])
    with pytest.raises(ValueError, match="tolerance must be a finite number >= 0"):
        HandOdometry(tolerance=-1.0)
    with pytest.raises(ValueError, match=r"proprioception must be one of \('relative', 'abs"):
        ScriptedAgent(proprioception="joint")


def _lockstep(env, steps: int):
    """Relative and absolute agents fed the same observations; the relative one acts."""
    relative, absolute = ScriptedAgent(seed=0), ScriptedAgent(seed=0, proprioception="absolute")
    obs, info = env.reset(seed=11, options={"init_state_id": 2})
    relative.reset()
    absolute.reset()
    pairs = []
    for _ in range(steps):
        a, b = relative.act(obs), absolute.act(obs)
        pairs.append((a, b, obs["robot_state"].astype(float)))
        obs, *_ = env.step(a.action)
    return relative, pairs, info


def test_in_distribution_relative_and_absolute_agents_act_alike(env):
    relative, pairs, _ = _lockstep(env, 25)
    assert relative.odometry.at_home
    for a, b, _ in pairs:
        np.testing.assert_array_equal(a.command, b.command)
        np.testing.assert_array_equal(a.representation, b.representation)


def test_under_a_robot_shift_the_agent_believes_it_started_at_home(env):
    shifted = make_shift(env, "robot", 3)
    try:
        relative, pairs, info = _lockstep(shifted, 25)
    finally:
        shifted.detach()
    assert info["shift"]["type"] == "robot"
    start = pairs[0][2]
    np.testing.assert_allclose(relative.odometry.start_error, start[:3] - prior.HOME_GRIP_SITE)
    assert np.linalg.norm(relative.odometry.start_error) > 0.02  # level 3: several cm
    table = np.asarray(TABLE_OFFSET, dtype=float)
    for a, b, state in pairs:
        # The representation's grip site (entries 9-11) is the belief, not the report.
        believed = state[:3] - relative.odometry.start_error
        np.testing.assert_allclose(a.representation[9:12], believed - table, atol=1e-5)
        np.testing.assert_allclose(b.representation[9:12], state[:3] - table, atol=1e-5)
    assert any(not np.array_equal(a.command, b.command) for a, b, _ in pairs)
