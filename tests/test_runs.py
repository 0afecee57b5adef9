"""`runs.run_episode` and `runs.SceneCache`: the one episode loop of collection and the demo."""

from __future__ import annotations

import pytest

from vlascope_gym.perturb import EpisodeSpec
from vlascope_gym.runs import SceneCache, run_episode


def test_scene_cache_refuses_bad_arguments_by_name():
    with pytest.raises(ValueError, match="no agent named 'nope'; the agents available are"):
        SceneCache("nope")
    with pytest.raises(ValueError, match="keep must be an int >= 1"):
        SceneCache("oracle", keep=0)
    with pytest.raises(ValueError, match="agent 'oracle' takes gain; got seed"):
        SceneCache("oracle", {"seed": 1}).get(0)


def test_one_episode_under_its_shift_with_a_wrapper_and_a_step_callback():
    scenes = SceneCache("oracle", keep=1, camera_size=32, max_steps=6)
    try:
        env, agent = scenes.get(2)
        assert scenes.get(2) == (env, agent)  # kept, with its agent
        spec = EpisodeSpec(task_id=2, init_state_id=3, type="camera", level=2, seed=11)
        wrapped, seen = [], []
        end = run_episode(
            env,
            agent,
            spec,
            wrap=lambda shifted: wrapped.append(shifted) or shifted,
            on_step=lambda obs, info: seen.append(info["step"]),
        )
        assert len(wrapped) == 1 and end.steps == len(seen) == end.info["step"] <= 6
        assert seen == list(range(1, end.steps + 1))
        assert end.reset_info["shift"]["type"] == "camera"
        assert end.reset_info["shift"]["level"] == 2
        assert end.reset_info["init_state_id"] == 3
        again = run_episode(env, agent, spec)  # the same spec: the same episode
        assert again.steps == end.steps and again.info["success"] == end.info["success"]
        assert (again.obs["robot_state"] == end.obs["robot_state"]).all()
    finally:
        scenes.close()
    assert scenes.envs == {}
