"""RolloutRecorder on a small Gymnasium env of the tests' own, with a tiny agent."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from vlascope_gym.agents import AgentStep
from vlascope_gym.data import RolloutDataset, StoreMismatchError, list_rollout_ids
from vlascope_gym.wrappers.recorder import RolloutRecorder

D_H, D_MODEL, SIZE = 16, 6, 12


class PointReach(gym.Env):
    """A point on a plane driven by the first two action components toward a goal.

    Observations imitate the scene's: an RGB image that shows the point, a state vector and
    the instruction. ``info`` carries ``task_id``, ``instruction`` and ``success``.
    """

    metadata = {"render_modes": []}

    def __init__(self, task_id: int = 0, max_steps: int = 30):
        self.task_id = task_id
        self.max_steps = max_steps
        self.observation_space = spaces.Dict(
            agentview_image=spaces.Box(0, 255, (SIZE, SIZE, 3), np.uint8),
            robot_state=spaces.Box(-np.inf, np.inf, (8,), np.float32),
            instruction=spaces.Text(200),
        )
        self.action_space = spaces.Box(-1, 1, (7,), np.float32)
        self.seen_options = []

    def _obs(self):
        image = np.zeros((SIZE, SIZE, 3), np.uint8)
        x, y = (np.clip(self.pos, 0, 0.999) * SIZE).astype(int)
        image[y, x] = (255, 128, 0)
        image[..., 2] = 20 * self.k % 256
        state = np.zeros(8, np.float32)
        state[:2] = self.pos
        return {"agentview_image": image, "robot_state": state, "instruction": "reach the goal"}

    def _info(self):
        return {"task_id": self.task_id, "instruction": "reach the goal", "step": self.k,
                "success": bool(np.linalg.norm(self.pos - self.goal) < 0.08)}  # fmt: skip

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.seen_options.append(options)
        self.k = 0
        self.pos = self.np_random.uniform(0.1, 0.4, 2)
        self.goal = np.array([0.8, 0.8]) if not (options or {}).get("far") else np.array([5.0, 5])
        if options and "init_state_id" in options:
            self.pos = np.full(2, 0.1 + 0.01 * options["init_state_id"])
        return self._obs(), self._info()

    def step(self, action):
        self.k += 1
        self.pos = self.pos + 0.05 * np.asarray(action[:2], float)
        info = self._info()
        return self._obs(), float(info["success"]), info["success"], self.k >= self.max_steps, info


class ToyShift(gym.Wrapper):
    """Reports a shift the way the perturb wrappers do and rewrites the instruction."""

    def reset(self, **kw):
        obs, info = self.env.reset(**kw)
        self.params = {"angle": float(self.env.unwrapped.np_random.uniform())}
        obs["instruction"] = "could you reach the goal"
        return obs, {**info, "shift": {"type": "language", "level": 2, "params": self.params}}

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        obs["instruction"] = "could you reach the goal"
        return obs, r, term, trunc, {**info, "shift": {"type": "language", "level": 2}}


class TinyAgent:
    """Steers toward the goal; its 'representation' is a fixed random projection of the obs."""

    z0_dim = 6  # the image's mean colour and the instruction's length, three times

    def __init__(self, seed=0):
        rng = np.random.default_rng(seed)
        self.w = rng.standard_normal((D_H, 8)).astype(np.float32)
        self.last_step = None

    @property
    def d_h(self):
        return len(self.w)

    def reset(self):
        self.first = True
        self.last_step = None

    def act(self, obs):
        state = obs["robot_state"]
        command = np.zeros(7, np.float32)
        command[:2] = np.clip(4 * (0.8 - state[:2]), -1, 1)
        command[6] = 1.0
        action = command.copy()
        action[6] = -1.0
        initial = None
        if self.first:
            image = obs["agentview_image"].reshape(-1, 3).mean(0)
            initial = np.concatenate([image, [len(obs["instruction"])] * 3]).astype(np.float32)
            self.first = False
        self.last_step = AgentStep(action, command, np.tanh(self.w @ state), initial)
        return self.last_step


def run_episode(env, agent, **reset_kw):
    """The usual loop; returns what it saw, for comparison with the store."""
    obs, info = env.reset(**reset_kw)
    agent.reset()
    seen = {"images": [obs["agentview_image"]], "steps": [], "actions": []}
    seen["init_state_id"] = info.get("init_state_id")
    while True:
        step = agent.act(obs)
        obs, _, term, trunc, info = env.step(step.action)
        seen["steps"].append(step)
        seen["actions"].append(step.action)
        seen["images"].append(obs["agentview_image"])
        if term or trunc:
            seen["success"] = info["success"]
            return seen


def test_records_every_field_of_an_episode(tmp_path):
    agent = TinyAgent()
    base = PointReach(task_id=4)
    env = RolloutRecorder(
        ToyShift(base), agent=agent, path=tmp_path, record_frames=True, jpeg_quality=100,
        agent_config={"name": "tiny"},
    )  # fmt: skip
    ok = run_episode(env, agent, seed=3, options={"rollout_id": "ep-ok", "init_state_id": 7})
    far = run_episode(env, agent, seed=4, options={"rollout_id": "ep-far", "far": True})
    assert ok["success"] and len(ok["steps"]) < 30 and not far["success"]
    # The env got its own options, without the recorder's.
    assert base.seen_options == [{"init_state_id": 7}, {"far": True}]
    assert [p.name for p in env.written] == ["ep-ok.h5", "ep-far.h5"]

    ds = RolloutDataset(tmp_path)
    assert ds.rollout_ids == ["ep-far", "ep-ok"]
    for rid, seen, seed, init in (("ep-ok", ok, 3, 7), ("ep-far", far, 4, None)):
        r = ds[ds.rollout_ids.index(rid)]
        steps = seen["steps"]
        assert r.T == len(steps) and r.success == seen["success"]
        assert r.task_id == 4 and r.seed == seed and r.init_state_id == init
        assert r.category == "language" and r.level == 2
        assert set(r.shift["params"]) == {"angle"}
        assert r.instruction == "could you reach the goal"
        assert r.original_instruction == "reach the goal"
        np.testing.assert_array_equal(r.z0, steps[0].initial)
        np.testing.assert_array_equal(r.commands, np.stack([s.command for s in steps]))
        np.testing.assert_array_equal(r.actions, np.stack(seen["actions"]))
        np.testing.assert_allclose(
            r.representations, np.stack([s.representation for s in steps]), atol=1e-3
        )
        frames = ds.frames(ds.rollout_ids.index(rid))
        assert frames.shape == (r.T + 1, SIZE, SIZE, 3)
        assert np.abs(frames.astype(int) - np.stack(seen["images"])).mean() < 4
    assert ds.info[1].n_frames == ok["steps"].__len__() + 1


def test_automatic_ids_and_resume(tmp_path):
    agent = TinyAgent()
    env = RolloutRecorder(PointReach(), agent=agent, path=tmp_path, agent_config={"n": 1})
    run_episode(env, agent, seed=0)
    run_episode(env, agent)  # no seed: recorded as unknown
    again = RolloutRecorder(PointReach(), agent=agent, path=tmp_path, agent_config={"n": 1})
    run_episode(again, agent, seed=5)
    ds = RolloutDataset(tmp_path)
    assert ds.rollout_ids == ["rollout-000000", "rollout-000001", "rollout-000002"]
    assert [r.seed for r in ds] == [0, None, 5]
    assert ds[0].category == "id" and ds[0].shift == {"type": "id"} and ds[0].level is None
    assert ds.manifest.agent == {"n": 1}
    assert ds.manifest.env == {"class": f"{__name__}.PointReach"}
    with pytest.raises(StoreMismatchError, match="agent: the store has {'n': 1}"):
        RolloutRecorder(PointReach(), agent=agent, path=tmp_path, agent_config={"n": 2})


def test_duplicate_id_fails_before_the_episode(tmp_path):
    agent = TinyAgent()
    base = PointReach()
    env = RolloutRecorder(base, agent=agent, path=tmp_path)
    run_episode(env, agent, seed=0, options={"rollout_id": "a"})
    # Steps past the end pass through, and nothing more is written.
    env.step(np.zeros(7, np.float32))
    assert len(env.written) == 1
    with pytest.raises(FileExistsError, match="a.h5 already holds rollout 'a'"):
        env.reset(seed=0, options={"rollout_id": "a"})
    assert len(base.seen_options) == 1  # the env was not even reset
    with pytest.raises(ValueError, match="cannot name a file"):
        env.reset(options={"rollout_id": "../a"})


def test_unfinished_episode_is_not_recorded(tmp_path):
    agent = TinyAgent()
    env = RolloutRecorder(PointReach(), agent=agent, path=tmp_path)
    obs, _ = env.reset(seed=0, options={"rollout_id": "cut"})
    agent.reset()
    env.step(agent.act(obs).action)
    with pytest.warns(UserWarning, match="episode cut was not recorded: reset"):
        obs, _ = env.reset(seed=1)
    agent.reset()
    env.step(agent.act(obs).action)
    with pytest.warns(UserWarning, match="was not recorded: close"):
        env.close()
    assert list_rollout_ids(tmp_path) == []


def test_agent_misuse_is_a_clear_error_and_the_env_stays_usable(tmp_path):
    agent = TinyAgent()
    env = RolloutRecorder(PointReach(), agent=agent, path=tmp_path)
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.zeros(7, np.float32))
    obs, _ = env.reset(seed=0)
    agent.reset()
    with pytest.raises(RuntimeError, match="last_step is NoneType at step 1; call agent.act"):
        env.step(np.zeros(7, np.float32))
    obs, _ = env.reset(seed=0)
    agent.reset()
    step = agent.act(obs)
    env.step(step.action)
    with pytest.raises(RuntimeError, match="did not change between steps 1 and 2"):
        env.step(step.action)
    assert env.unwrapped.k == 1  # refused before the env moved
    with pytest.warns(UserWarning, match="not recorded: reset"):  # the episode was intact
        obs, _ = env.reset(seed=0)  # forgot agent.reset(): no z0 at the first act
    agent.act(obs)
    with pytest.raises(RuntimeError, match="initial is None at the first step"):
        env.step(agent.act(obs).action)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a broken episode is dropped without a second warning
        seen = run_episode(env, agent, seed=0, options={"rollout_id": "fine"})
    assert list_rollout_ids(tmp_path) == ["fine"]
    assert RolloutDataset(tmp_path)[0].T == len(seen["steps"])


def test_dimension_mismatch_fails_at_the_first_step(tmp_path):
    agent = TinyAgent()
    env = RolloutRecorder(PointReach(), agent=agent, path=tmp_path)
    run_episode(env, agent, seed=0)
    bigger = TinyAgent()
    bigger.w = np.ones((D_H + 2, 8), np.float32)
    env = RolloutRecorder(PointReach(), agent=bigger, path=tmp_path)
    obs, _ = env.reset(seed=1)
    bigger.reset()
    with pytest.raises(ValueError, match=rf"representations \({D_H + 2},\).*\({D_H},\)"):
        env.step(bigger.act(obs).action)


def test_constructor_validation(tmp_path):
    env = PointReach()
    with pytest.raises(TypeError, match="VLAAgent protocol"):
        RolloutRecorder(env, agent=object(), path=tmp_path)
    with pytest.raises(ValueError, match="'wrist_image'.*agentview_image"):
        RolloutRecorder(env, agent=TinyAgent(), path=tmp_path, record_frames=True,
                        frame_key="wrist_image")  # fmt: skip
    with pytest.raises(ValueError, match="'robot_state' must be a uint8"):
        RolloutRecorder(env, agent=TinyAgent(), path=tmp_path, record_frames=True,
                        frame_key="robot_state")  # fmt: skip
    with pytest.raises(ValueError, match="cannot name a file"):
        RolloutRecorder(env, agent=TinyAgent(), path=tmp_path, id_prefix="a b")
    with pytest.raises(KeyError, match="no 'success'"):

        class NoSuccess(gym.Wrapper):
            def step(self, a):
                obs, r, t, tr, info = self.env.step(a)
                return obs, r, t, tr, {k: v for k, v in info.items() if k != "success"}

        agent = TinyAgent()
        rec = RolloutRecorder(NoSuccess(PointReach()), agent=agent, path=tmp_path)
        obs, _ = rec.reset(seed=0)
        agent.reset()
        rec.step(agent.act(obs).action)


def test_docstring_example_runs():
    import doctest

    from vlascope_gym.wrappers import recorder

    result = doctest.testmod(recorder)
    assert result.failed == 0 and result.attempted > 10


def test_records_the_built_in_scene(tmp_path):
    """The recorder on ``vlascope/LiberoSpatial-v0`` (64 px, 8 actions) with frames."""
    import vlascope_gym  # noqa: F401 - registers the env id
    from vlascope_gym.envs import LIBERO_SPATIAL_TASKS
    from vlascope_gym.perturb import make_shift

    env = gym.make("vlascope/LiberoSpatial-v0", task_id=1, camera_size=64, max_steps=8)
    agent = TinyAgent()
    rec = RolloutRecorder(env, agent=agent, path=tmp_path, record_frames=True, jpeg_quality=95)
    seen = run_episode(rec, agent, seed=2, options={"init_state_id": 5, "rollout_id": "s"})
    ds = RolloutDataset(tmp_path, strict=True)
    r = ds[0]
    assert r.T == 8 == len(seen["steps"]) and r.success == seen["success"]
    assert r.task_id == 1 and r.init_state_id == 5 and r.seed == 2 and r.category == "id"
    assert r.instruction == LIBERO_SPATIAL_TASKS[1].instruction == r.original_instruction
    np.testing.assert_array_equal(r.commands, np.stack([s.command for s in seen["steps"]]))
    frames = ds.frames(0)
    assert frames.shape == (9, 64, 64, 3)
    assert np.abs(frames.astype(int) - np.stack(seen["images"])).mean() < 4
    assert ds.manifest.env["id"] == "vlascope/LiberoSpatial-v0"
    assert ds.manifest.env["kwargs"]["camera_size"] == 64 and "task_id" not in ds.manifest.env

    # Composed shifts on the same scene (after the plain episode: shift wrappers register
    # scene hooks on the shared env): the outer one is the category, both are kept.
    shifted = make_shift(make_shift(env, "language", 2), "light", 3)
    rec = RolloutRecorder(shifted, agent=agent, path=tmp_path)
    seen = run_episode(rec, agent, seed=3, options={"rollout_id": "lang-light"})
    r = RolloutDataset(tmp_path, strict=True)[0]
    assert r.rollout_id == "lang-light" and r.T == 8
    assert r.category == "light" and r.level == 3 and r.shift["params"]["intensity_factor"] > 0
    assert [x["type"] for x in r.shift["shifts"]] == ["language", "light"]
    assert r.original_instruction == LIBERO_SPATIAL_TASKS[1].instruction != r.instruction
    assert r.instruction == r.shift["shifts"][0]["params"]["instruction"]
    assert r.init_state_id == seen["init_state_id"] is not None  # from info: the seed chose it
    env.close()
