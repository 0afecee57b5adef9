"""The built-in LIBERO-Spatial scene, the robosuite adapter and the LIBERO adapter's guard."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded
from gymnasium.utils.env_checker import check_env

import vlascope_gym  # noqa: F401  (registers the env ids)
from vlascope_gym.envs import (
    LIBERO_SPATIAL_TASKS,
    NUM_INIT_STATES,
    OBJECT_REGIONS,
    TABLE_REGIONS,
    Region,
    SceneHook,
)
from vlascope_gym.envs.tasks import SCENE_OBJECTS, init_state_unit_draws

ENV_ID = "vlascope/LiberoSpatial-v0"

LIBERO_INSTRUCTIONS = [
    "pick up the black bowl between the plate and the ramekin and place it on the plate",
    "pick up the black bowl next to the ramekin and place it on the plate",
    "pick up the black bowl from table center and place it on the plate",
    "pick up the black bowl on the cookie box and place it on the plate",
    "pick up the black bowl in the top drawer of the wooden cabinet and place it on the plate",
    "pick up the black bowl on the ramekin and place it on the plate",
    "pick up the black bowl next to the cookie box and place it on the plate",
    "pick up the black bowl on the stove and place it on the plate",
    "pick up the black bowl next to the plate and place it on the plate",
    "pick up the black bowl on the wooden cabinet and place it on the plate",
]


@pytest.fixture(scope="module")
def env():
    env = gym.make(ENV_ID, task_id=0, camera_size=64, render_mode="rgb_array")
    yield env
    env.close()


@pytest.fixture(scope="module")
def fast_env():
    """No images: for tests about physics and placement only."""
    env = gym.make(ENV_ID, task_id=4, camera_size=None, settle_steps=10)
    yield env
    env.close()


def _state(env):
    sim = env.unwrapped.sim
    return sim.data.qpos.copy(), sim.data.qvel.copy()


# ------------------------------------------------------------------ task specs
def test_tasks_are_liberos_ten_in_order():
    assert [t.task_id for t in LIBERO_SPATIAL_TASKS] == list(range(10))
    assert [t.instruction for t in LIBERO_SPATIAL_TASKS] == LIBERO_INSTRUCTIONS
    for task in LIBERO_SPATIAL_TASKS:
        assert task.name == task.instruction.replace(" ", "_")
        assert set(task.placements) == set(SCENE_OBJECTS)
        for region in task.placements.values():
            assert region in TABLE_REGIONS or region in OBJECT_REGIONS
        assert task.drawer_open == (task.task_id == 4)


def test_init_state_draws_are_pinned():
    # Fixed numbers: a change here changes every machine's initial states.
    d = init_state_unit_draws(LIBERO_SPATIAL_TASKS[0], 0)
    np.testing.assert_allclose(d["bowl_1"], [-0.595715, 0.205631, 0.53484], atol=1e-6)
    np.testing.assert_allclose(d["flat_stove"], [0.749946, -0.702219, 0.508584], atol=1e-6)
    d = init_state_unit_draws(LIBERO_SPATIAL_TASKS[9], 49)
    np.testing.assert_allclose(d["bowl_1"], [0.63943012, 0.30775059, 0.22260982], atol=1e-8)


def test_region_validation():
    with pytest.raises(ValueError, match="non-negative half_extent"):
        Region((0.0, 0.0), (-0.01, 0.01))
    with pytest.raises(ValueError, match="center"):
        Region((0.0,), (0.01, 0.01))


# ---------------------------------------------------------------- construction
def test_unknown_task_id_lists_valid_ids():
    with pytest.raises(ValueError, match=r"task ids \[0, 1, 2, 3, 4, 5, 6, 7, 8, 9\]"):
        gym.make(ENV_ID, task_id=10)
    with pytest.raises(ValueError, match="task_id must be an int"):
        gym.make(ENV_ID, task_id="0")


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"camera_size": 3}, "camera_size must be an int in 8..2048"),
        ({"camera_size": None, "wrist_image": True}, "wrist_image=True needs a camera_size"),
        ({"render_mode": "ansi"}, "render_mode must be None or one of"),
        ({"settle_steps": -1}, "settle_steps must be an int >= 0"),
        ({"max_steps": 0}, "max_steps must be an int >= 1"),
        ({"distractors": ["banana"]}, r"unknown distractor\(s\) \['banana'\]"),
        ({"distractors": "bread"}, "sequence of names"),
    ],
)
def test_bad_constructor_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        gym.make(ENV_ID, **kwargs)


# ------------------------------------------------------------ reset and spaces
def test_reset_observation_and_info(env):
    obs, info = env.reset(seed=0, options={"init_state_id": 3})
    assert env.observation_space.contains(obs)
    assert obs["agentview_image"].shape == (64, 64, 3)
    assert obs["robot_state"].dtype == np.float32 and obs["robot_state"].shape == (8,)
    assert obs["instruction"] == LIBERO_INSTRUCTIONS[0]
    assert info == {
        "task_id": 0,
        "instruction": LIBERO_INSTRUCTIONS[0],
        "success": False,
        "step": 0,
        "init_state_id": 3,
    }
    # Settling ran with the gripper open: both fingers near their 0.04 m limit.
    assert np.all(np.abs(obs["robot_state"][6:]) > 0.035)


def test_images_are_in_liberos_orientation_and_render_is_upright(env):
    obs, _ = env.reset(seed=0, options={"init_state_id": 0})
    frame = env.render()
    np.testing.assert_array_equal(frame, obs["agentview_image"][::-1])
    # Upright, the dark back wall is at the top and the light table at the bottom.
    gray = frame.astype(float).mean(axis=2)
    assert gray[:8].mean() + 40 < gray[-8:].mean()


def test_same_seed_and_init_state_give_identical_first_observation(env):
    a, _ = env.reset(seed=5, options={"init_state_id": 7})
    b, _ = env.reset(seed=5, options={"init_state_id": 7})
    np.testing.assert_array_equal(a["agentview_image"], b["agentview_image"])
    np.testing.assert_array_equal(a["robot_state"], b["robot_state"])
    c, _ = env.reset(seed=5, options={"init_state_id": 8})
    assert not np.array_equal(a["agentview_image"], c["agentview_image"])


def test_seed_picks_the_init_state(fast_env):
    _, a = fast_env.reset(seed=11)
    _, b = fast_env.reset(seed=11)
    assert a["init_state_id"] == b["init_state_id"]
    ids = {fast_env.reset(seed=s)[1]["init_state_id"] for s in range(12)}
    assert len(ids) > 3 and all(0 <= i < NUM_INIT_STATES for i in ids)


def test_placements_follow_the_regions(fast_env):
    fast_env.reset(seed=0, options={"init_state_id": 0})
    base = fast_env.unwrapped
    offset = base.table_offset
    for name in ("plate", "ramekin", "cookie_box", "flat_stove", "wooden_cabinet"):
        region = TABLE_REGIONS[base.task.placements[name]]
        xy = base.placements[name].pos[:2] - offset[:2]
        assert np.all(np.abs(xy - region.center) <= np.array(region.half_extent) + 1e-9)
    yaw = base.placements["wooden_cabinet"].yaw
    assert 2.661 <= yaw <= 2.724


@pytest.mark.slow
def test_objects_rest_where_placed_in_every_initial_state():
    """No two objects start interpenetrating: after settling, nothing has moved more than the
    release drop and contact compliance (5 mm) from its sampled pose."""
    worst = 0.0
    for task in LIBERO_SPATIAL_TASKS:
        env = gym.make(ENV_ID, task_id=task.task_id, camera_size=None, settle_steps=10)
        base = env.unwrapped
        for init_state_id in range(0, NUM_INIT_STATES, 7):
            env.reset(seed=0, options={"init_state_id": init_state_id})
            for name in base.object_names:
                moved = np.linalg.norm(base.object_pose(name)[0] - base.placements[name].pos)
                worst = max(worst, moved)
                assert moved < 0.005, (task.task_id, init_state_id, name, moved)
        env.close()
    assert worst > 0.0  # the objects did fall onto their supports


def test_bowl_in_the_drawer_keeps_clear_of_the_drawer_walls(fast_env):
    from vlascope_gym.envs.objects import BOWL_RIM_RADIUS, WoodenCabinet

    for init_state_id in (0, 13, 49):
        fast_env.reset(seed=0, options={"init_state_id": init_state_id})
        base = fast_env.unwrapped
        bowl, _ = base.object_pose("bowl_1")
        drawer = base.sim.data.body_xpos[base.sim.model.body_name2id("wooden_cabinet_drawer_root")]
        yaw = base.placements["wooden_cabinet"].yaw
        c, s = np.cos(yaw), np.sin(yaw)
        local = np.array([[c, s], [-s, c]]) @ (bowl[:2] - drawer[:2])
        inner = np.array(WoodenCabinet.DRAWER_HALF[:2]) - 0.006  # tray walls are 6 mm thick
        side_gap = inner[1] - abs(local[1]) - BOWL_RIM_RADIUS
        assert side_gap >= 0.05, side_gap
        assert bowl[2] > drawer[2] - WoodenCabinet.DRAWER_HALF[2]  # on the tray's floor


def test_bowl_has_a_vertical_lip_at_least_15mm_tall():
    from vlascope_gym.envs.objects import BOWL_LIP_HEIGHT, BlackBowl

    bowl = BlackBowl("probe")
    lips = [i for i, n in enumerate(bowl.geom_names) if n.startswith("lip")]
    assert len(lips) == 16 and BOWL_LIP_HEIGHT >= 0.015
    for i in lips:
        quat = np.asarray(bowl.geom_quats[i])
        # Only a rotation about z: the segment stands vertical.
        assert abs(quat[1]) < 1e-9 and abs(quat[2]) < 1e-9
        assert 2 * bowl.geom_sizes[i][2] >= 0.015


# ----------------------------------------------------------------- bad input
def test_step_before_reset_raises_and_env_stays_usable():
    env = gym.make(ENV_ID, camera_size=None).unwrapped  # no OrderEnforcing: the env's own check
    with pytest.raises(ResetNeeded, match="before reset"):
        env.step(np.zeros(7))
    obs, info = env.reset(seed=0)
    env.step(np.zeros(7))
    env.close()


@pytest.mark.parametrize(
    "action, message",
    [
        (np.zeros(6), r"shape \(7,\)"),
        (np.zeros((1, 7)), r"shape \(7,\)"),
        ([0, 0, 0, 0, 0, np.nan, 0], r"non-finite entries at index \[5\]"),
        ([np.inf, 0, 0, 0, 0, 0, -np.inf], r"non-finite entries at index \[0, 6\]"),
        ("forward", "7 numbers"),
    ],
)
def test_bad_actions_are_refused_before_the_simulator(fast_env, action, message):
    fast_env.reset(seed=0, options={"init_state_id": 0})
    before = _state(fast_env)
    with pytest.raises(ValueError, match=message):
        fast_env.step(action)
    after = _state(fast_env)
    np.testing.assert_array_equal(before[0], after[0])
    np.testing.assert_array_equal(before[1], after[1])
    _, _, _, _, info = fast_env.step(np.zeros(7))
    assert info["step"] == 1


def test_bad_reset_options(fast_env):
    with pytest.raises(ValueError, match=r"unknown reset option\(s\) \['init_state'\]"):
        fast_env.reset(options={"init_state": 1})
    with pytest.raises(ValueError, match=r"init_state_id must be in 0..49"):
        fast_env.reset(options={"init_state_id": 50})
    with pytest.raises(ValueError, match="init_state_id must be an int"):
        fast_env.reset(options={"init_state_id": 1.5})
    _, info = fast_env.reset(seed=0, options={"init_state_id": 49})
    assert info["init_state_id"] == 49


def test_truncation_at_the_budget_then_reset_needed():
    env = gym.make(ENV_ID, camera_size=None, max_steps=3).unwrapped
    env.reset(seed=0)
    for step in (1, 2, 3):
        _, reward, terminated, truncated, info = env.step(np.zeros(7))
        assert (terminated, truncated, info["step"], reward) == (False, step == 3, step, 0.0)
    with pytest.raises(ResetNeeded, match="episode ended"):
        env.step(np.zeros(7))
    env.reset(seed=0)
    env.close()


def test_check_env_passes(env):
    check_env(env.unwrapped, skip_render_check=False)


# --------------------------------------------------------------------- hooks
class RecordingHook(SceneHook):
    def __init__(self):
        self.calls = []

    def adjust_regions(self, env, regions):
        self.calls.append(("adjust_regions", sorted(regions) == sorted(TABLE_REGIONS)))
        regions["plate"] = Region((0.10, 0.10))

    def after_placement(self, env):
        self.calls.append(("after_placement", env.step_count))
        env.place_on_table("milk", -0.05, -0.05, yaw=0.3)

    def before_observation(self, env):
        self.calls.append(("before_observation", env.step_count))


def test_scene_hooks_run_in_order_and_act_on_the_scene(fast_env):
    base = fast_env.unwrapped
    hook = RecordingHook()
    base.add_scene_hook(hook)
    base.add_scene_hook(hook)  # registering twice keeps one registration
    try:
        fast_env.reset(seed=0, options={"init_state_id": 0})
    finally:
        base.remove_scene_hook(hook)
    assert [c[0] for c in hook.calls] == ["adjust_regions", "after_placement", "before_observation"]
    assert hook.calls[0][1] is True
    plate = base.object_pose("plate")[0][:2] - base.table_offset[:2]
    assert np.all(np.abs(plate - 0.10) <= 0.0101)
    milk = base.object_pose("milk")[0]
    assert np.allclose(milk[:2] - base.table_offset[:2], [-0.05, -0.05], atol=0.01)
    assert milk[2] > base.table_offset[2]  # standing on the table top
    # Removed: the next reset is LIBERO's layout again, with the milk parked.
    assert not base.scene.is_parked("milk")
    fast_env.reset(seed=0, options={"init_state_id": 0})
    assert base.object_pose("milk")[0][2] < 0.5 and base.scene.is_parked("milk")
    with pytest.raises(ValueError, match="not a registered scene hook"):
        base.remove_scene_hook(hook)
    with pytest.raises(TypeError, match="no callable adjust_regions"):
        base.add_scene_hook(object())


def test_adjusted_regions_must_stay_regions(fast_env):
    class Breaks(SceneHook):
        def adjust_regions(self, env, regions):
            regions["plate"] = (0.1, 0.1)

    base = fast_env.unwrapped
    hook = Breaks()
    base.add_scene_hook(hook)
    try:
        with pytest.raises(TypeError, match=r"regions\['plate'\] must be a"):
            fast_env.reset(seed=0)
    finally:
        base.remove_scene_hook(hook)
    fast_env.reset(seed=0)


def test_parked_distractors_are_out_of_view_and_out_of_the_physics():
    kwargs = dict(task_id=1, camera_size=64)
    with_all = gym.make(ENV_ID, **kwargs)
    without = gym.make(ENV_ID, distractors=(), **kwargs)
    a, _ = with_all.reset(seed=0, options={"init_state_id": 2})
    b, _ = without.reset(seed=0, options={"init_state_id": 2})
    np.testing.assert_array_equal(a["agentview_image"], b["agentview_image"])
    # Parked, they touch nothing and hang still.
    assert with_all.unwrapped.sim.data.ncon == without.unwrapped.sim.data.ncon
    parked = with_all.unwrapped.object_pose("cereal")[0]
    for _ in range(5):
        with_all.step(np.zeros(7))
    np.testing.assert_allclose(with_all.unwrapped.object_pose("cereal")[0], parked, atol=1e-6)
    assert set(with_all.unwrapped.distractor_names) == {
        "bread",
        "can",
        "milk",
        "cereal",
        "lemon",
        "bottle",
    }
    with pytest.raises(ValueError, match="unknown object 'bread'"):
        without.unwrapped.place_on_table("bread", 0.0, 0.0)
    with_all.close()
    without.close()


# ------------------------------------------------------------------- success
class PutBowlOnPlate(SceneHook):
    def __init__(self, dx=0.0):
        self.dx = dx

    def after_placement(self, env):
        plate, _ = env.object_pose("plate")
        pos = plate + [self.dx, 0.0, 0.002 + env.object_half_height("bowl_1")]
        env.place_object("bowl_1", pos, [1, 0, 0, 0])


@pytest.mark.parametrize("dx, success", [(0.0, True), (0.10, False)])
def test_success_is_the_bowl_resting_on_the_plate(fast_env, dx, success):
    base = fast_env.unwrapped
    hook = PutBowlOnPlate(dx)
    base.add_scene_hook(hook)
    try:
        _, info = fast_env.reset(seed=0, options={"init_state_id": 0})
    finally:
        base.remove_scene_hook(hook)
    assert info["success"] is success
    _, reward, terminated, truncated, info = fast_env.step(np.zeros(7))
    assert (terminated, reward, truncated) == (success, float(success), False)


def test_wrist_image_on_request():
    env = gym.make(ENV_ID, camera_size=32, wrist_image=True)
    obs, _ = env.reset(seed=0)
    assert obs["wrist_image"].shape == (32, 32, 3)
    assert not np.array_equal(obs["wrist_image"], obs["agentview_image"])
    assert env.observation_space.contains(obs)
    env.close()


# ------------------------------------------------------- robosuite's own tasks
def test_adapter_runs_robosuite_lift_with_hooks():
    from vlascope_gym.envs import RobosuiteGymEnv

    class CallLog(SceneHook):
        def __init__(self):
            self.calls = []

        def adjust_regions(self, env, regions):
            self.calls.append("adjust_regions")

        def after_placement(self, env):
            self.calls.append("after_placement")

        def before_observation(self, env):
            self.calls.append("before_observation")

    env = RobosuiteGymEnv.from_suite("Lift", instruction="lift the red cube", camera_size=32)
    hook = CallLog()
    env.add_scene_hook(hook)
    a, info = env.reset(seed=3)
    assert hook.calls == ["after_placement", "before_observation"]  # Lift has no regions
    assert env.observation_space.contains(a) and info["instruction"] == "lift the red cube"
    cube = env.sim.data.body_xpos[env.sim.model.body_name2id("cube_main")].copy()
    b, _ = env.reset(seed=3)
    np.testing.assert_array_equal(a["agentview_image"], b["agentview_image"])
    env.reset(seed=4)
    other = env.sim.data.body_xpos[env.sim.model.body_name2id("cube_main")]
    assert not np.allclose(cube, other)
    with pytest.raises(ValueError, match="unknown robosuite env"):
        RobosuiteGymEnv.from_suite("Juggle", instruction="juggle")
    env.close()


# ------------------------------------------------------------------- LIBERO
def test_libero_env_says_what_to_install():
    from vlascope_gym.envs import LiberoEnv

    pytest.importorskip("mujoco")
    try:
        import libero  # noqa: F401
    except ImportError:
        pass
    else:
        pytest.skip("LIBERO is installed here")
    with pytest.raises(ImportError, match="pip install -e LIBERO"):
        LiberoEnv(task_id=0)
