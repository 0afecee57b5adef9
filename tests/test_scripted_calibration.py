"""The scripted agent's camera self-calibration (agents/scripted/calibration.py)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import vlascope_gym  # noqa: F401  (registers the env)
from vlascope_gym.agents.scripted import calibration
from vlascope_gym.agents.scripted.calibration import (
    LANDMARKS,
    Matches,
    calibrate,
    fit_camera,
    hull_spread,
    landmark_matches,
)
from vlascope_gym.agents.scripted.camera import NominalCamera, PinholeCamera
from vlascope_gym.agents.scripted.perception import Perception
from vlascope_gym.perturb import make_shift

ENV_ID = "vlascope/LiberoSpatial-v0"
SIZE = 256  # the size the thresholds are stated at


def _true_camera(env) -> PinholeCamera:
    sim = env.unwrapped.sim
    cam = sim.model.camera_name2id("agentview")
    rotation = sim.data.cam_xmat[cam].reshape(3, 3)
    return PinholeCamera(SIZE, pos=sim.data.cam_xpos[cam].copy(), rotation=rotation)


def test_landmarks_stand_where_the_scene_puts_them():
    env = gym.make(ENV_ID, task_id=0, camera_size=None)
    env.reset(seed=0, options={"init_state_id": 3})
    for name in ("ramekin", "cookie_box", "flat_stove", "wooden_cabinet"):
        true = env.unwrapped.object_pose(name)[0]
        # the init states jitter each object by up to 1 cm along x and y
        assert np.linalg.norm(LANDMARKS[name][:2] - true[:2]) < 0.016, name
    env.close()


def test_fit_recovers_a_moved_camera_from_exact_landmarks():
    nominal = NominalCamera(SIZE)
    turned = calibration._orbit(nominal, np.deg2rad(25.0))
    true = PinholeCamera(SIZE, pos=turned.pos + [0.05, 0.0, -0.04], rotation=turned.rotation)
    model = np.stack(list(LANDMARKS.values()))
    uv = true.project(model)
    shapes = tuple((outline, hull_spread(true, outline)) for outline in calibration.SHAPES.values())
    matches = Matches(tuple(LANDMARKS), uv, model, shapes)
    fitted = fit_camera(matches, calibration._orbit(nominal, np.deg2rad(20.0)), nominal)
    assert np.linalg.norm(fitted.pos - true.pos) < 0.02
    assert np.abs(fitted.project(model) - uv).max() < 0.5
    # from the nominal pose alone the same fit still lands near the truth
    assert np.linalg.norm(fit_camera(matches, nominal, nominal).pos - true.pos) < 0.05


@pytest.mark.parametrize("task_id", [0, 4, 8])
def test_in_distribution_the_nominal_camera_is_kept(task_id):
    env = gym.make(ENV_ID, task_id=task_id, camera_size=SIZE)
    obs, _ = env.reset(seed=0, options={"init_state_id": 0})
    est = calibrate(obs["agentview_image"], obs["robot_state"], SIZE)
    assert not est.adopted and est.camera.pos.tolist() == NominalCamera(SIZE).pos.tolist()
    assert est.landmarks >= 3 and est.rms_nominal < calibration._AGREE_PX
    env.close()


def test_a_small_camera_move_is_absorbed():
    env = make_shift(gym.make(ENV_ID, task_id=2, camera_size=SIZE), "camera", 1, modes=("azimuth",))
    obs, info = env.reset(seed=102, options={"init_state_id": 2})
    assert abs(info["shift"]["params"]["azimuth_deg"]) > 11
    est = calibrate(obs["agentview_image"], obs["robot_state"], SIZE)
    true = _true_camera(env)
    nominal = NominalCamera(SIZE)
    assert est.adopted and est.rms < est.rms_nominal / 3
    assert np.linalg.norm(est.camera.pos - true.pos) < 0.5 * np.linalg.norm(nominal.pos - true.pos)
    # the target bowl, back-projected through each camera
    bowl = env.unwrapped.object_pose(env.unwrapped.task.target)[0]

    def error(camera):
        scene = Perception(SIZE, camera).perceive(obs["agentview_image"], obs["robot_state"])
        return min(np.linalg.norm(b.world[:2] - bowl[:2]) for b in scene.bowls)

    assert error(est.camera) < 0.015 < error(nominal)
    env.close()


def test_too_few_landmarks_keep_the_nominal_camera():
    image = np.full((SIZE, SIZE, 3), 128, np.uint8)  # an empty grey frame
    est = calibrate(image, np.array([-0.2, 0.0, 1.2, 3.14, 0.0, 0.0, 0.04, -0.04]), SIZE)
    assert not est.adopted and est.landmarks == 0
    assert len(landmark_matches(Perception(SIZE).perceive(image, np.zeros(8)))) == 0


def test_perception_rejects_a_camera_of_another_size():
    with pytest.raises(ValueError, match="camera is for 128 px frames, not 256 px"):
        Perception(256, NominalCamera(128))


def test_a_fitted_camera_that_sees_the_cabinet_above_its_horizon_is_survived():
    # A refit can tilt the camera so that the cabinet's top face back-projects nowhere (its
    # rays never descend to the top's height): perception must still describe the frame.
    image = np.full((SIZE, SIZE, 3), 128, np.uint8)
    image[40:80, 60:160] = (205, 150, 95)  # lit wood (upright rows 176-216: the top face)
    image[80:120, 60:160] = (120, 88, 58)  # shaded wood (the front)
    image = np.ascontiguousarray(image[::-1])  # the env's orientation
    looking_up = PinholeCamera(SIZE, pos=[0.0, 0.0, 1.5], rotation=np.diag([1.0, -1.0, -1.0]))
    scene = Perception(SIZE, looking_up).perceive(image, np.zeros(8))
    cabinet = scene.object("wooden_cabinet")
    assert cabinet is not None and cabinet.area > 1000
    assert not np.any(np.isfinite(cabinet.world))  # nowhere on the plane, and said so


def test_objects_seen_above_a_fitted_cameras_horizon_are_not_reached_for():
    # The same badly fitted camera puts a bowl nowhere on the table: the agent must not take
    # a non-finite position as its target (it would command NaN).
    from vlascope_gym.agents import ScriptedAgent

    upright = np.full((SIZE, SIZE, 3), 128, np.uint8)
    upright[150:180, 100:140] = 40  # a dark bowl ...
    upright[158:172, 110:130] = 5  # ... with its shaded inside
    obs = {
        "agentview_image": np.ascontiguousarray(upright[::-1]),
        "robot_state": np.array([-0.2, 0.0, 1.17, 3.14, 0.0, 0.0, 0.04, -0.04], np.float32),
        "instruction": "pick up the black bowl next to the plate and place it on the plate",
    }
    looking_up = PinholeCamera(SIZE, pos=[0.0, 0.0, 1.5], rotation=np.diag([1.0, -1.0, -1.0]))
    view = Perception(SIZE, looking_up)
    scene = view.perceive(obs["agentview_image"], obs["robot_state"])
    assert scene.bowls and not np.all(np.isfinite(scene.bowls[0].world))
    agent = ScriptedAgent(seed=0)
    agent._view = view  # as if calibration had adopted this camera
    for _ in range(3):
        step = agent.act(obs)
        assert np.all(np.isfinite(step.command)) and np.all(np.isfinite(step.representation))
    assert agent.target is None  # it keeps looking
