"""The scene's controller substep (``envs.control.FastArmControl``) moves the robot exactly as
robosuite's own path does: same actions, the same trajectory bit for bit."""

from __future__ import annotations

import itertools

import gymnasium as gym
import numpy as np
import pytest

import vlascope_gym  # noqa: F401  (registers the env ids)
from vlascope_gym.agents import OracleAgent
from vlascope_gym.envs.control import FastArmControl, unsupported_reason

ENV_ID = "vlascope/LiberoSpatial-v0"


def _pair(task_id):
    fast = gym.make(ENV_ID, task_id=task_id, camera_size=None)
    slow = gym.make(ENV_ID, task_id=task_id, camera_size=None)
    slow.unwrapped.scene.fast_control = False  # robosuite's own robot.control
    return fast, slow


def _assert_same_state(a, b, where):
    da, db = a.unwrapped.sim.data, b.unwrapped.sim.data
    for field in ("qpos", "qvel", "ctrl", "qacc"):
        x, y = getattr(da, field), getattr(db, field)
        assert np.array_equal(x, y), f"{field} differs at {where}: max {np.abs(x - y).max()}"


@pytest.mark.parametrize("task_id, init_state_id", [(0, 7), (6, 3)])
def test_an_oracle_episode_is_bit_identical_on_both_controller_paths(task_id, init_state_id):
    fast, slow = _pair(task_id)
    obs, _ = fast.reset(seed=0, options={"init_state_id": init_state_id})
    slow.reset(seed=0, options={"init_state_id": init_state_id})
    assert fast.unwrapped.scene._arm_control is not None
    assert slow.unwrapped.scene._arm_control is None
    _assert_same_state(fast, slow, "reset")
    agent = OracleAgent(fast)
    agent.reset()
    done = False
    while not done:
        action = agent.act(obs).action
        obs, _, term, trunc, info = fast.step(action)
        _, _, term_b, trunc_b, info_b = slow.step(action)
        _assert_same_state(fast, slow, f"step {info['step']}")
        assert (term, trunc, info["success"]) == (term_b, trunc_b, info_b["success"])
        done = term or trunc
    assert info["success"], "the oracle should solve the task (and grasp, so contacts occur)"
    fast.close()
    slow.close()


def test_random_actions_with_gripper_toggles_are_bit_identical():
    fast, slow = _pair(3)
    fast.reset(seed=1, options={"init_state_id": 0})
    slow.reset(seed=1, options={"init_state_id": 0})
    rng = np.random.default_rng(0)
    for i in range(60):
        action = rng.uniform(-1, 1, 7)
        action[6] = 1.0 if (i // 7) % 2 else -1.0
        fast.step(action)
        slow.step(action)
        _assert_same_state(fast, slow, f"step {i + 1}")
    fast.close()
    slow.close()


def test_in_contact_matches_a_scan_of_every_contact():
    env = gym.make(ENV_ID, task_id=0, camera_size=None)
    obs, _ = env.reset(seed=0, options={"init_state_id": 0})
    agent = OracleAgent(env)
    agent.reset()
    scene = env.unwrapped.scene
    names = list(scene.geom_ids)
    seen_contact = False
    for _ in range(220):
        obs, _, term, trunc, _ = env.step(agent.act(obs).action)
        contacts = env.unwrapped.sim.data._data.contact
        touching = {(int(a), int(b)) for a, b in zip(contacts.geom1, contacts.geom2, strict=True)}
        for a, b in itertools.permutations(names, 2):
            ga, gb = scene.geom_ids[a], scene.geom_ids[b]
            expected = any((x in ga and y in gb) or (x in gb and y in ga) for x, y in touching)
            assert scene.in_contact(a, b) == expected, (a, b)
            seen_contact |= expected
        if term or trunc:
            break
    assert seen_contact, "the episode should bring two objects into contact"
    env.close()


def test_other_robots_keep_robosuite_s_path_with_a_reason():
    import robosuite

    from vlascope_gym.envs.scene import controller_config

    config = controller_config()
    config["body_parts"]["right"]["input_ref_frame"] = "world"
    env = robosuite.make(
        "Lift",
        robots="Panda",
        controller_configs=config,
        has_renderer=False,
        has_offscreen_renderer=False,
        use_camera_obs=False,
    )
    env.reset()
    reason = unsupported_reason(env.robots[0])
    assert reason is not None and "world" in reason
    with pytest.raises(ValueError, match="cannot drive this robot"):
        FastArmControl(env.robots[0])
    env.close()
