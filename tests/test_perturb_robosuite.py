"""The shift wrappers on robosuite's own envs, through robosuite's own ``GymWrapper``.

Lift as robosuite makes it (``hard_reset=True``: a new model every reset; the default,
flattened observation), Stack kept between resets (``hard_reset=False``, so the hooks'
restore is what brings the defaults back) with a Dict observation.
"""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest

robosuite = pytest.importorskip("robosuite")
from env_helpers import robosuite_camera_env  # noqa: E402
from robosuite.wrappers import GymWrapper  # noqa: E402

from vlascope_gym.envs.hooks import scene_host  # noqa: E402
from vlascope_gym.envs.rendering import render_in_own_context  # noqa: E402
from vlascope_gym.perturb import CameraShift, LightShift, make_shift  # noqa: E402
from vlascope_gym.perturb.robot import arm_joints  # noqa: E402

SIZE = 64
SEED = 3
SCENE = ("background", "camera", "light", "robot")


def _make(task: str, **kwargs) -> GymWrapper:
    flatten = kwargs.pop("flatten_obs", True)
    return GymWrapper(robosuite_camera_env(task, SIZE, **kwargs), flatten_obs=flatten)


def _reset(env, seed: int = SEED):
    """Reset with robosuite's own generator (objects, initial joints) in a known state:
    GymWrapper's ``reset(seed=)`` seeds only numpy's global generator."""
    env.unwrapped.rng.bit_generator.state = np.random.PCG64(seed).state
    return env.reset(seed=seed)


def _image(env) -> np.ndarray:
    sim = env.unwrapped.sim
    # robosuite renders into whichever GL context is current; with two envs in one
    # process that need not be this env's (its textures would come out wrong).
    sim._render_context_offscreen.gl_ctx.make_current()
    return sim.render(camera_name="agentview", width=SIZE, height=SIZE)


def _patched(env) -> bool:
    return "_reset_internal" in env.unwrapped.__dict__


def _arm_qpos(env) -> np.ndarray:
    sim = env.unwrapped.sim
    return sim.data.qpos[[sim.model.get_joint_qpos_addr(j) for j in arm_joints(sim)]].copy()


@pytest.fixture(scope="module", autouse=True)
def contexts_free_their_own_gl_objects():
    """These envs are robosuite's own, made before any shift wraps them: install the guard
    that the shifts install (see tests/test_render_contexts.py) before the first one."""
    render_in_own_context()


@pytest.fixture(scope="module")
def lift():
    env = _make("Lift")
    yield env
    env.close()


@pytest.fixture(scope="module")
def stack():
    env = _make("Stack", hard_reset=False, flatten_obs=False)
    yield env
    env.close()


@pytest.fixture(scope="module", params=["Lift", "Stack"])
def task(request, lift, stack):
    env = {"Lift": lift, "Stack": stack}[request.param]
    _reset(env)
    baseline = {"image": _image(env), "qpos": _arm_qpos(env)}
    return env, baseline


def _check_applied(env, shift: str, params, baseline) -> None:
    """The model shows what the record says was applied."""
    model = env.unwrapped.sim.model
    if shift == "camera":
        cid = model.camera_name2id("agentview")
        body = model.cam_bodyid[cid]
        world = env.unwrapped.sim.data.xpos[body] + env.unwrapped.sim.data.xmat[body].reshape(
            3, 3
        ) @ np.asarray(model.cam_pos[cid])
        np.testing.assert_allclose(world, params["pos"], atol=1e-5)
    elif shift == "light":
        np.testing.assert_allclose(
            model.light_diffuse, [light["diffuse"] for light in params["lights"]], atol=1e-4
        )
    elif shift == "background":
        assert params["table_texture"] and params["walls_texture"]  # level 3: both surfaces
    elif shift == "robot":
        np.testing.assert_allclose(_arm_qpos(env), params["qpos"], atol=1e-5)
        moved = np.linalg.norm(_arm_qpos(env) - baseline["qpos"])
        assert moved == pytest.approx(params["applied_norm_rad"], abs=1e-4) and moved > 0.1


@pytest.mark.parametrize("shift", SCENE)
def test_scene_shifts_change_the_scene_of_robosuite_envs(task, shift):
    env, baseline = task
    wrapper = make_shift(env, shift, 3)
    assert not _patched(env)  # constructing touches nothing: the hook comes at reset
    try:
        env.unwrapped.rng.bit_generator.state = np.random.PCG64(SEED).state
        _, info = wrapper.reset(seed=SEED)
        assert _patched(env) and scene_host(env).scene_hooks == (wrapper.hook,)
        record = info["shift"]
        assert (record["type"], record["level"]) == (shift, 3)
        change = np.abs(_image(env).astype(float) - baseline["image"]).mean()
        assert change > (0.5 if shift == "robot" else 2.0), change
        _check_applied(env, shift, record["params"], baseline)
        *_, info = wrapper.step(np.zeros(env.action_space.shape))
        assert info["shift"] is record  # frozen at reset, handed out as is
        with pytest.raises(TypeError, match="read-only"):
            record["params"]["extra"] = 1
        assert json.loads(json.dumps(record)) == record
        assert pickle.loads(pickle.dumps(record)) == record
    finally:
        wrapper.detach()
    assert not _patched(env) and scene_host(env).scene_hooks == ()
    _reset(env)
    np.testing.assert_array_equal(_image(env), baseline["image"])
    np.testing.assert_allclose(_arm_qpos(env), baseline["qpos"])


def test_close_removes_the_hook_and_the_env_runs_unshifted_after():
    env = _make("Lift", flatten_obs=False)
    _reset(env)
    baseline = _image(env)
    wrapper = make_shift(env, "camera", 5)
    env.unwrapped.rng.bit_generator.state = np.random.PCG64(SEED).state
    wrapper.reset(seed=SEED)
    assert _patched(env)
    shifted = _image(env)
    wrapper.close()
    assert not _patched(env) and scene_host(env).scene_hooks == ()
    # A hard-reset robosuite env builds a new simulation at its next reset, unshifted.
    _reset(env)
    np.testing.assert_array_equal(_image(env), baseline)
    assert not np.array_equal(shifted, baseline)
    env.close()


def test_composed_scene_shifts_run_in_the_order_they_were_composed(stack):
    inner = CameraShift(stack, 2)
    outer = LightShift(inner, 2)
    try:
        _, info = outer.reset(seed=SEED)
        assert scene_host(stack).scene_hooks == (inner.hook, outer.hook)
        assert [s["type"] for s in info["shifts"]] == ["camera", "light"]
        assert "pos" in info["shifts"][0]["params"] and "lights" in info["shift"]["params"]
    finally:
        outer.detach()
        inner.detach()
    assert not _patched(stack)


def test_layout_on_a_robosuite_task_says_what_it_needs(lift):
    with pytest.raises(TypeError, match=r"LiberoSpatial.*default_regions.*Lift lacks"):
        make_shift(lift, "layout", 2)
    assert not _patched(lift)


def test_observation_shifts_name_the_adapter_on_a_flat_observation(lift):
    with pytest.raises(TypeError, match=r"RobosuiteGymEnv\.from_suite.*flatten_obs=False"):
        make_shift(lift, "noise", 3)
    with pytest.raises(TypeError, match=r"Text 'instruction'.*RobosuiteGymEnv\.from_suite"):
        make_shift(lift, "language", 3)


def test_noise_on_a_dict_observation_of_gymwrapper(stack):
    clean, _ = _reset(stack)
    wrapper = make_shift(stack, "noise", 4, families=("gaussian_blur",))
    stack.unwrapped.rng.bit_generator.state = np.random.PCG64(SEED).state
    obs, info = wrapper.reset(seed=SEED)
    assert info["shift"]["params"]["family"] == "gaussian_blur"
    assert obs["agentview_image"].shape == clean["agentview_image"].shape
    change = np.abs(obs["agentview_image"].astype(float) - clean["agentview_image"]).mean()
    assert change > 1.0, change


def test_a_bare_robosuite_env_is_asked_to_be_wrapped(lift):
    with pytest.raises(TypeError, match="GymWrapper"):
        make_shift(lift.unwrapped, "camera", 1)
