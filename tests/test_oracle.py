"""The oracle solves every built-in task within the budget, through the agent protocol."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import vlascope_gym  # noqa: F401  (registers the env ids)
from vlascope_gym.agents import AgentStep, OracleAgent, VLAAgent
from vlascope_gym.agents.oracle import PHASES
from vlascope_gym.envs import LIBERO_SPATIAL_TASKS

ENV_ID = "vlascope/LiberoSpatial-v0"
BUDGET = 220


def _episode(env, agent, init_state_id):
    obs, info = env.reset(seed=0, options={"init_state_id": init_state_id})
    agent.reset()
    steps = []
    done = False
    while not done:
        step = agent.act(obs)
        steps.append(step)
        obs, reward, terminated, truncated, info = env.step(step.action)
        done = terminated or truncated
    return steps, reward, terminated, info


@pytest.mark.parametrize("task_id", [t.task_id for t in LIBERO_SPATIAL_TASKS])
def test_oracle_solves_every_task_within_the_budget(task_id):
    env = gym.make(ENV_ID, task_id=task_id, camera_size=None)
    agent = OracleAgent(env)
    # A different fixed initial state per task, so the ten episodes cover ten layouts.
    _, reward, terminated, info = _episode(env, agent, init_state_id=(7 * task_id) % 50)
    env.close()
    assert info["success"] and terminated and reward == 1.0, info
    assert info["step"] <= BUDGET


def test_oracle_follows_the_agent_protocol():
    env = gym.make(ENV_ID, task_id=2, camera_size=None)
    agent = OracleAgent(env)
    assert isinstance(agent, VLAAgent)
    steps, _, terminated, info = _episode(env, agent, init_state_id=0)
    assert terminated and info["success"]
    assert all(isinstance(s, AgentStep) for s in steps)
    assert agent.last_step is steps[-1]
    assert steps[0].initial is not None and steps[0].initial.shape == (6,)
    assert all(s.initial is None for s in steps[1:])
    for s in steps:
        assert s.action.shape == s.command.shape == (7,)
        assert s.representation.shape == (len(PHASES) + 3,)
        g = s.command[6]
        assert g in (0.0, 1.0)  # OpenVLA's convention: 1 open, 0 closed
        assert s.action[6] == -np.sign(2 * g - 1)  # the env's: -1 open, +1 close
        np.testing.assert_array_equal(s.action[:6], s.command[:6])
        assert np.all(np.abs(s.action) <= 1.0)
    # It closed the gripper on the bowl and opened it at the start.
    grip = np.array([s.command[6] for s in steps])
    assert grip[0] == 1.0 and (grip == 0.0).any()
    # reset() starts a fresh episode: initial again on the first act.
    env.reset(seed=1)
    agent.reset()
    assert agent.last_step is None and agent.act(None).initial is not None
    env.close()


def test_oracle_needs_the_built_in_scene():
    from vlascope_gym.envs import RobosuiteGymEnv

    lift = RobosuiteGymEnv.from_suite("Lift", instruction="lift the red cube", camera_size=None)
    with pytest.raises(TypeError, match="needs a vlascope/LiberoSpatial-v0 env"):
        OracleAgent(lift)
    lift.close()
    env = gym.make(ENV_ID, camera_size=None)
    for absurd in (0.0, -1.0, float("nan"), float("inf"), 1e6):
        with pytest.raises(ValueError, match=r"gain must be in \(0, 1000\]"):
            OracleAgent(env, gain=absurd)
    with pytest.raises(TypeError, match="gain must be a number"):
        OracleAgent(env, gain="15")
    env.close()
