"""Wrapper logic that needs no simulator: NoiseShift and LanguageShift on a stand-in env."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from vlascope_gym.perturb import LanguageShift, NoiseShift, NoShift

INSTRUCTION = "pick up the black bowl on the stove and place it on the plate"


class TwoCameras(gym.Env):
    """Two 48 px images and an instruction; each step brightens the pictures a little."""

    metadata = {"render_modes": []}

    def __init__(self):
        img = gym.spaces.Box(0, 255, (48, 48, 3), np.uint8)
        text = gym.spaces.Text(100, charset=frozenset("abcdefghijklmnopqrstuvwxyz "))
        self.observation_space = gym.spaces.Dict(
            {"agentview_image": img, "wrist_image": img, "instruction": text}
        )
        self.action_space = gym.spaces.Box(-1, 1, (7,), np.float32)

    def _obs(self):
        y, x = np.mgrid[0:48, 0:48]
        img = np.stack([(x * 5) % 256, (y * 5) % 256, (x * y + 7 * self.t) % 256], -1)
        img = img.astype(np.uint8)
        return {"agentview_image": img, "wrist_image": img.copy(), "instruction": INSTRUCTION}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {"instruction": INSTRUCTION}

    def step(self, action):
        self.t += 1
        return self._obs(), 0.0, False, self.t >= 5, {"instruction": INSTRUCTION}


@pytest.mark.parametrize(
    "family", ["motion_blur", "gaussian_blur", "zoom_blur", "fog", "glass_blur"]
)
def test_noise_corrupts_the_agent_view_only(family):
    env = NoiseShift(TwoCameras(), 3, families=(family,))
    obs, info = env.reset(seed=0)
    clean, _ = TwoCameras().reset(seed=0)
    assert not np.array_equal(obs["agentview_image"], clean["agentview_image"])
    assert np.array_equal(obs["wrist_image"], clean["wrist_image"])
    assert obs["instruction"] == INSTRUCTION
    assert info["shift"]["params"]["family"] == family
    obs, *_, info = env.step(np.zeros(7, np.float32))
    assert info["shift"]["type"] == "noise"
    assert obs in env.observation_space


def test_noise_frames_repeat_with_the_seed():
    def run(seed):
        env = NoiseShift(TwoCameras(), 4, families=("fog",))
        frames = [env.reset(seed=seed)[0]["agentview_image"]]
        frames += [env.step(np.zeros(7))[0]["agentview_image"] for _ in range(3)]
        return frames

    a, b, c = run(1), run(1), run(2)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[0], c[0])


def test_language_declares_a_space_its_rewrites_fit():
    env = LanguageShift(TwoCameras(), 5)
    for seed in range(5):
        obs, info = env.reset(seed=seed)
        assert obs in env.observation_space
        assert obs["instruction"] != INSTRUCTION
        assert info["instruction"] == info["original_instruction"] == INSTRUCTION
        obs, *_ = env.step(np.zeros(7))
        assert obs["instruction"] == info["shift"]["params"]["instruction"]
    assert "?" in env.observation_space["instruction"].character_set
    assert "?" not in TwoCameras().observation_space["instruction"].character_set


def test_step_before_reset_says_so():
    with pytest.raises(RuntimeError, match="before reset"):
        NoiseShift(TwoCameras(), 1).step(np.zeros(7))


def test_no_shift_passes_everything_through():
    env = NoShift(TwoCameras())
    obs, info = env.reset(seed=0)
    assert info == {"instruction": INSTRUCTION, "shift": {"type": "id"}, "shifts": []}
    clean, _ = TwoCameras().reset(seed=0)
    assert all(np.array_equal(obs[k], clean[k]) for k in ("agentview_image", "wrist_image"))
    # Over a shift wrapper, it leaves that shift's record alone.
    _, info = NoShift(NoiseShift(TwoCameras(), 2)).reset(seed=0)
    assert info["shift"]["type"] == "noise"
