"""visual_quality="fast": low-poly visual meshes, the same physics, the same picture (nearly).

The simulator is real (robosuite, MuJoCo, software EGL) and so is the mesh library
(fast-simplification on trimesh's loading).
"""

from __future__ import annotations

import os

import gymnasium as gym
import numpy as np
import pytest
import trimesh

import vlascope_gym  # noqa: F401
from vlascope_gym.envs import RobosuiteGymEnv
from vlascope_gym.envs.meshes import MIN_FACES, simplified_mesh, target_faces
from vlascope_gym.envs.rendering import OFFSCREEN_SAMPLES, set_gl_threads, shadow_size

ENV_ID = "vlascope/LiberoSpatial-v0"
SIZE = 128


@pytest.fixture(scope="module")
def pair():
    envs = {
        q: gym.make(ENV_ID, task_id=0, camera_size=SIZE, visual_quality=q) for q in ("full", "fast")
    }
    yield envs
    for env in envs.values():
        env.close()


def _mesh_faces(env) -> int:
    return int(env.unwrapped.sim.model._model.nmeshface)


def test_fast_draws_far_fewer_faces_and_keeps_every_geom(pair):
    full, fast = (pair[q].unwrapped.sim.model._model for q in ("full", "fast"))
    assert fast.nmeshface < 0.45 * full.nmeshface
    assert (fast.ngeom, fast.nbody, fast.njnt, fast.nmesh) == (
        full.ngeom,
        full.nbody,
        full.njnt,
        full.nmesh,
    )


def test_physics_of_the_model_is_unchanged(pair):
    full, fast = (pair[q].unwrapped.sim.model._model for q in ("full", "fast"))
    for name in ("body_mass", "body_inertia", "body_ipos", "body_iquat", "dof_armature"):
        np.testing.assert_array_equal(getattr(full, name), getattr(fast, name), err_msg=name)
    collides = (full.geom_contype != 0) | (full.geom_conaffinity != 0)
    np.testing.assert_array_equal(full.geom_contype, fast.geom_contype)
    np.testing.assert_array_equal(full.geom_dataid, fast.geom_dataid)
    for name in ("geom_size", "geom_pos", "geom_quat", "geom_friction"):
        np.testing.assert_array_equal(
            getattr(full, name)[collides], getattr(fast, name)[collides], err_msg=name
        )


def test_same_actions_give_the_same_trajectory(pair):
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (12, 7))
    actions[6:, 6] = 1.0  # close the gripper for the second half
    states = {}
    for q, env in pair.items():
        env.reset(seed=0, options={"init_state_id": 2})
        sim = env.unwrapped.sim
        traj = [np.concatenate([sim.data.qpos, sim.data.qvel])]
        for a in actions:
            obs, *_ = env.step(a)
            traj.append(np.concatenate([sim.data.qpos, sim.data.qvel, obs["robot_state"]]))
        states[q] = traj
    for full, fast in zip(states["full"], states["fast"], strict=True):
        np.testing.assert_array_equal(full, fast)  # bit for bit


def test_first_frames_look_the_same(pair):
    frames = {q: env.reset(seed=0, options={"init_state_id": 0})[0] for q, env in pair.items()}
    full = frames["full"]["agentview_image"].astype(float)
    fast = frames["fast"]["agentview_image"].astype(float)
    assert fast.shape == full.shape == (SIZE, SIZE, 3)
    diff = np.abs(full - fast)
    assert diff.mean() <= 2.0
    assert diff.max() > 0  # the meshes did change


def test_render_context_is_sized_for_the_frame(pair):
    con = pair["fast"].unwrapped.sim._render_context_offscreen.con
    assert (con.offWidth, con.offHeight) == (SIZE, SIZE)
    # robosuite's 4x multisampling stays: without it the scripted agent saw the stove's glass
    # as a bowl (tests/test_scripted_agent.py::test_perceives_every_task_in_distribution)
    assert con.offSamples == OFFSCREEN_SAMPLES == 4
    assert con.shadowSize == shadow_size(SIZE) < 4096
    fast, full = (pair[q].unwrapped.sim.model._model for q in ("fast", "full"))
    assert not fast.mat_reflectance.any() and full.mat_reflectance.any()  # no mirror pass
    frame = pair["fast"].unwrapped.render_camera("agentview", 2 * SIZE)  # larger still works
    assert frame.shape == (2 * SIZE, 2 * SIZE, 3)


def test_bad_visual_quality_names_the_choices():
    with pytest.raises(ValueError, match=r"visual_quality must be one of \['fast', 'full'\]"):
        gym.make(ENV_ID, task_id=0, camera_size=None, visual_quality="low")
    with pytest.raises(ValueError, match="visual_quality must be one of"):
        RobosuiteGymEnv.from_suite("Lift", instruction="lift the cube", visual_quality=None)


def test_lift_through_the_adapter_gets_the_option():
    faces = {}
    for q in ("full", "fast"):
        env = RobosuiteGymEnv.from_suite(
            "Lift", instruction="lift the red cube", camera_size=64, visual_quality=q
        )
        obs, _ = env.reset(seed=0)
        assert obs["agentview_image"].shape == (64, 64, 3)
        faces[q] = _mesh_faces(env)
        env.close()
    assert faces["fast"] < 0.45 * faces["full"]


def test_simplified_meshes_are_cached_by_content(tmp_path):
    sphere = trimesh.creation.icosphere(subdivisions=4)  # 5,120 faces
    source = tmp_path / "sphere.stl"
    sphere.export(source)
    cache = tmp_path / "cache"
    low = simplified_mesh(source, cache)
    assert low is not None and low.parent == cache
    mesh = trimesh.load(low, force="mesh")
    assert abs(len(mesh.faces) - target_faces(5120)) <= 0.05 * target_faces(5120)
    assert mesh.area == pytest.approx(sphere.area, rel=0.02)  # the surface, not a few shards
    stamp = os.stat(low).st_mtime_ns
    assert simplified_mesh(source, cache) == low and os.stat(low).st_mtime_ns == stamp
    sphere.apply_scale(2.0).export(source)  # new content, new cache entry
    assert simplified_mesh(source, cache) != low
    small = tmp_path / "small.stl"
    trimesh.creation.box().export(small)
    assert target_faces(12) == 12 <= MIN_FACES and simplified_mesh(small, cache) is None


def test_gl_threads_are_the_workers_share_unless_the_user_chose(monkeypatch):
    monkeypatch.delenv("LP_NUM_THREADS", raising=False)
    cores = len(os.sched_getaffinity(0))
    assert set_gl_threads(2) == max(1, cores // 2)
    assert os.environ["LP_NUM_THREADS"] == str(max(1, cores // 2))
    monkeypatch.setenv("LP_NUM_THREADS", "7")
    assert set_gl_threads(2) is None and os.environ["LP_NUM_THREADS"] == "7"
