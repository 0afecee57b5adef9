"""The seven shift wrappers on the built-in LIBERO-Spatial scene (64 px renders)."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import vlascope_gym  # noqa: F401
from vlascope_gym.perturb import (
    SHIFT_TYPES,
    CameraShift,
    LanguageShift,
    LayoutShift,
    NoiseShift,
    NoShift,
    make_shift,
)
from vlascope_gym.perturb.layout import CLEARANCE_M, contacts
from vlascope_gym.perturb.levels import LAYOUT_LEVELS, LEVELS

RESET = {"seed": 11, "options": {"init_state_id": 0}}
VISUAL = ("background", "camera", "light", "noise")


@pytest.fixture(scope="module")
def env():
    e = gym.make("vlascope/LiberoSpatial-v0", task_id=0, camera_size=64)
    yield e
    e.close()


@pytest.fixture(scope="module")
def baseline(env):
    obs, info = env.reset(**RESET)
    state = {n: env.unwrapped.object_pose(n)[0] for n in env.unwrapped.object_names}
    return obs, info, state


@pytest.fixture
def shifted(env):
    """``shifted(type, level)``: a wrapper over the shared env, detached afterwards."""
    made = []

    def make(shift, level, **kwargs):
        made.append(make_shift(env, shift, level, **kwargs))
        return made[-1]

    yield make
    for w in reversed(made):
        if hasattr(w, "detach"):
            w.detach()


def _diff(a, b):
    return float(np.abs(a.astype(float) - b.astype(float)).mean())


@pytest.mark.parametrize("level", LEVELS)
@pytest.mark.parametrize("shift", VISUAL)
def test_visual_shifts_show_in_the_first_frame(shifted, baseline, shift, level):
    obs0, _, _ = baseline
    obs, info = shifted(shift, level).reset(**RESET)
    assert _diff(obs["agentview_image"], obs0["agentview_image"]) > 0.5
    assert info["shift"]["type"] == shift and info["shift"]["level"] == level
    assert obs["instruction"] == obs0["instruction"]
    if shift != "noise":  # the scene changes; what the camera sees of the arm does not
        np.testing.assert_allclose(obs["robot_state"], obs0["robot_state"], atol=1e-6)


@pytest.mark.parametrize("level", LEVELS)
def test_language_changes_only_the_instruction(shifted, baseline, level):
    obs0, info0, _ = baseline
    obs, info = shifted("language", level).reset(**RESET)
    assert obs["instruction"] != obs0["instruction"]
    assert np.array_equal(obs["agentview_image"], obs0["agentview_image"])
    assert np.array_equal(obs["robot_state"], obs0["robot_state"])
    assert info["original_instruction"] == info0["instruction"]
    assert info["shift"]["params"]["instruction"] == obs["instruction"]


@pytest.mark.parametrize("level", LEVELS)
def test_robot_shift_moves_the_arm_by_its_level(shifted, baseline, level):
    obs0, _, _ = baseline
    wrapper = shifted("robot", level)
    obs, info = wrapper.reset(**RESET)
    p = info["shift"]["params"]
    offset = np.subtract(p["qpos"], p["default_qpos"])
    assert np.linalg.norm(offset) == pytest.approx(0.1 * level, abs=1e-4)
    assert p["applied_norm_rad"] == pytest.approx(0.1 * level, abs=1e-4)
    assert np.abs(obs["robot_state"] - obs0["robot_state"]).max() > 1e-3


@pytest.mark.parametrize("level", LEVELS)
def test_layout_moves_objects_and_adds_distractors_without_contact(shifted, baseline, level):
    _, _, state0 = baseline
    wrapper = shifted("layout", level)
    obs, info = wrapper.reset(**RESET)
    base = wrapper.unwrapped
    p = info["shift"]["params"]
    moved = [np.linalg.norm(base.object_pose(n)[0][:2] - state0[n][:2]) for n in state0]
    assert max(moved) > 1e-3
    offsets = np.array(list(p["region_offsets"].values()))
    assert np.linalg.norm(offsets, axis=1).max() <= 0.01 * level + 1e-9
    lo, hi = LAYOUT_LEVELS[level].distractors
    assert lo <= len(p["distractors"]) <= hi
    assert p["attempts"] >= 1
    for d in p["distractors"]:
        pos, _ = base.object_pose(d["name"])
        assert pos[2] > base.table_offset[2]  # on the table, not parked under it
        for name in base.object_names:
            gap = np.linalg.norm(pos[:2] - base.object_pose(name)[0][:2])
            radius = base.scene.objects[name].horizontal_radius
            assert gap > radius + CLEARANCE_M * 0.5, (d["name"], name)
    assert contacts(base.scene, set()) == []  # task 0: nothing starts on another object


def test_in_distribution_is_bit_for_bit_the_bare_env(env):
    bare_obs, bare_info = env.reset(**RESET)
    bare_step = env.step(np.full(7, 0.3, np.float32))
    wrapped = NoShift(env)
    obs, info = wrapped.reset(**RESET)
    step = wrapped.step(np.full(7, 0.3, np.float32))
    for key in bare_obs:
        assert np.array_equal(obs[key], bare_obs[key])
        assert np.array_equal(step[0][key], bare_step[0][key])
    assert info["shift"] == {"type": "id"} and step[4]["shift"] == {"type": "id"}
    assert {k: v for k, v in info.items() if k not in ("shift", "shifts")} == bare_info


@pytest.mark.parametrize("shift", SHIFT_TYPES)
def test_same_seed_same_shift_other_seed_other_shift(shifted, shift):
    wrapper = shifted(shift, 3)
    obs_a, info_a = wrapper.reset(seed=5, options={"init_state_id": 2})
    params_a = info_a["shift"]["params"]
    assert json.loads(json.dumps(info_a["shift"])) == info_a["shift"]  # stores take it as is
    obs_b, info_b = wrapper.reset(seed=5, options={"init_state_id": 2})
    assert info_b["shift"]["params"] == params_a
    for key in obs_a:
        assert np.array_equal(obs_a[key], obs_b[key]), key
    _, info_c = wrapper.reset(seed=6, options={"init_state_id": 2})
    assert info_c["shift"]["params"] != params_a


def test_shift_is_reported_at_every_step_and_noise_is_fresh(shifted):
    wrapper = shifted("noise", 4, families=("fog",))
    obs, _ = wrapper.reset(**RESET)
    frames = [obs["agentview_image"]]
    for _ in range(2):
        obs, _, _, _, info = wrapper.step(np.zeros(7, np.float32))
        assert info["shift"]["type"] == "noise" and info["shift"]["params"]["family"] == "fog"
        frames.append(obs["agentview_image"])
    assert not np.array_equal(frames[1], frames[2])  # a new fog pattern every frame


def test_composed_shifts_report_both(env):
    inner = NoiseShift(env, 2)
    outer = CameraShift(inner, 3)
    try:
        _, info = outer.reset(**RESET)
        assert [s["type"] for s in info["shifts"]] == ["noise", "camera"]
        assert info["shift"]["type"] == "camera"
        *_, info = outer.step(np.zeros(7, np.float32))
        assert [s["type"] for s in info["shifts"]] == ["noise", "camera"]
    finally:
        outer.detach()


@pytest.mark.parametrize("shift", ["background", "camera", "light"])
def test_detach_gives_the_scene_its_defaults_back(env, baseline, shift):
    obs0, _, _ = baseline
    wrapper = make_shift(env, shift, 5)
    wrapper.reset(**RESET)
    wrapper.detach()
    obs, _ = env.reset(**RESET)
    assert np.array_equal(obs["agentview_image"], obs0["agentview_image"])


def test_a_bare_reset_under_a_registered_wrapper_is_unshifted(env, baseline):
    obs0, _, _ = baseline
    wrapper = make_shift(env, "camera", 5)
    try:
        wrapper.reset(**RESET)
        obs, _ = env.reset(**RESET)  # not through the wrapper: its hook restores defaults
        assert np.array_equal(obs["agentview_image"], obs0["agentview_image"])
    finally:
        wrapper.detach()


@pytest.mark.slow
@pytest.mark.parametrize("shift", SHIFT_TYPES)
def test_check_env_at_every_level(shifted, shift):
    for level in LEVELS:
        wrapper = shifted(shift, level)
        # The render check rebuilds the whole stack from its spec (a new scene): once a type.
        # The close check would close the shared env.
        check_env(wrapper, skip_render_check=level != 1, skip_close_check=True)


def test_language_space_is_declared(shifted):
    wrapper = shifted("language", 5)
    obs, _ = wrapper.reset(**RESET)
    assert obs in wrapper.observation_space
    assert len(obs["instruction"]) <= wrapper.observation_space["instruction"].max_length


# ------------------------------------------------------------------------------ errors


class _NoSim(gym.Env):
    observation_space = gym.spaces.Dict({"x": gym.spaces.Box(0, 1, (2,))})
    action_space = gym.spaces.Box(-1, 1, (7,))


@pytest.mark.parametrize("shift", ["background", "camera", "light", "layout", "robot"])
def test_scene_shifts_need_a_sim(shift):
    with pytest.raises(TypeError, match="`sim`"):
        make_shift(_NoSim(), shift, 1)


def test_observation_shifts_name_what_is_missing():
    with pytest.raises(TypeError, match="Text 'instruction'"):
        LanguageShift(_NoSim(), 1)
    with pytest.raises(TypeError, match="image_key"):
        NoiseShift(_NoSim(), 1)


def test_refused_wrappers_leave_the_env_as_it_was(env, baseline):
    obs0, _, _ = baseline
    hooks = env.unwrapped.scene_hooks
    with pytest.raises(ValueError, match="cameras"):
        CameraShift(env, 2, camera="nope")
    with pytest.raises(ValueError, match="modes"):
        CameraShift(env, 2, modes=("zoom",))
    with pytest.raises(ValueError, match="families"):
        NoiseShift(env, 2, families=("snow",))
    assert env.unwrapped.scene_hooks == hooks
    obs, _ = env.reset(**RESET)
    assert np.array_equal(obs["agentview_image"], obs0["agentview_image"])


def test_layout_needs_enough_distractors():
    small = gym.make("vlascope/LiberoSpatial-v0", camera_size=None, distractors=("can",))
    try:
        LayoutShift(small, 1)  # level 1 adds no distractors
        with pytest.raises(ValueError, match="at least 2"):
            LayoutShift(small, 2)
    finally:
        small.close()
