"""The scripted agent: protocol, determinism, sight only, perception, reading, end to end.

The simulator's truth (object poses, the drawer) is read here, in the tests, to check the
agent's estimates; the agent itself only ever gets observation dicts.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import vlascope_gym  # noqa: F401  (registers the env ids)
from vlascope_gym.agents import AgentStep, ScriptedAgent, VLAAgent
from vlascope_gym.agents.scripted import N_FEATURES, REPRESENTATION_LAYOUT, prior
from vlascope_gym.agents.scripted.camera import NominalCamera
from vlascope_gym.agents.scripted.grounding import choose_target
from vlascope_gym.agents.scripted.instruction import parse_instruction
from vlascope_gym.agents.scripted.motion import PHASES
from vlascope_gym.agents.scripted.perception import Perception
from vlascope_gym.envs import LIBERO_SPATIAL_TASKS
from vlascope_gym.envs.scene import AGENTVIEW_CAMERA
from vlascope_gym.perturb import make_shift

ENV_ID = "vlascope/LiberoSpatial-v0"
SIZE = 128

# Where each task's bowls stand (the placements' regions as surfaces).
_SUPPORT = {
    "between_plate_ramekin": "table",
    "next_to_ramekin": "table",
    "table_center": "table",
    "next_to_plate": "table",
    "next_to_box": "table",
    "on_cookie_box": "cookie_box",
    "cabinet_top_drawer": "drawer",
    "on_ramekin": "ramekin",
    "stove_cook_region": "flat_stove",
    "cabinet_top_side": "wooden_cabinet",
}


def _copy(obs):
    return {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in obs.items()}


@pytest.fixture(scope="module")
def first_frames():
    """Per task: the first observation of initial state 3 at 128 px and the truth."""
    frames = []
    for task in LIBERO_SPATIAL_TASKS:
        env = gym.make(ENV_ID, task_id=task.task_id, camera_size=SIZE)
        obs, _ = env.reset(seed=0, options={"init_state_id": 3})
        base = env.unwrapped
        truth = {name: base.object_pose(name)[0] for name in base.object_names}
        half = base.object_half_height("bowl_1")
        for bowl in ("bowl_1", "bowl_2"):  # the agent's bowl position is its bottom's centre
            truth[bowl] = truth[bowl] - [0, 0, half]
        frames.append((task, _copy(obs), truth))
        env.close()
    return frames


# --------------------------------------------------------------------------- protocol
def test_follows_the_agent_protocol_on_real_observations(first_frames):
    agent = ScriptedAgent(seed=0)
    assert isinstance(agent, VLAAgent) and agent.last_step is None
    _, obs, _ = first_frames[0]
    first = agent.act(obs)
    second = agent.act(obs)
    assert isinstance(first, AgentStep) and agent.last_step is second
    assert first.action.shape == first.command.shape == (7,)
    assert first.representation.shape == (256,) and first.representation.dtype == np.float32
    assert first.initial.shape == (512,) and first.initial.dtype == np.float32
    assert second.initial is None
    for step in (first, second):
        g = step.command[6]
        assert g in (0.0, 1.0)  # OpenVLA's convention: 1 open
        assert step.action[6] == -np.sign(2 * g - 1)  # the env's: -1 open
        np.testing.assert_array_equal(step.action[:6], step.command[:6])
        assert np.all(np.abs(step.command[:6]) <= 1.0)
        assert np.all(np.isfinite(step.representation))
    agent.reset()
    assert agent.last_step is None and agent.act(obs).initial is not None


def test_sizes_are_configurable_and_checked(first_frames):
    _, obs, _ = first_frames[0]
    step = ScriptedAgent(seed=0, d_h=N_FEATURES + 10, d_embed=32).act(obs)
    assert step.representation.shape == (N_FEATURES + 10,) and step.initial.shape == (64,)
    with pytest.raises(ValueError, match=f"d_h must be an int >= {N_FEATURES}"):
        ScriptedAgent(d_h=N_FEATURES - 1)
    with pytest.raises(ValueError, match="d_embed must be a positive int"):
        ScriptedAgent(d_embed=0)
    with pytest.raises(ValueError, match="seed must be a non-negative int"):
        ScriptedAgent(seed=-1)
    with pytest.raises(ValueError, match="encoder_seed"):
        ScriptedAgent(encoder_seed=True)


def test_bad_observations_get_clear_errors(first_frames):
    _, obs, _ = first_frames[0]
    agent = ScriptedAgent(seed=0)
    with pytest.raises(TypeError, match="observation dict"):
        agent.act(None)
    no_image = {k: v for k, v in obs.items() if k != "agentview_image"}
    with pytest.raises(ValueError, match=r"lacks \['agentview_image'\].*camera_size"):
        agent.act(no_image)
    with pytest.raises(ValueError, match="must be uint8"):
        agent.act({**obs, "agentview_image": obs["agentview_image"].astype(np.float32)})
    with pytest.raises(ValueError, match="robot_state must be 8 finite numbers"):
        agent.act({**obs, "robot_state": np.full(8, np.nan)})
    # Nothing was half-done: the agent still starts its episode cleanly.
    assert agent.last_step is None and agent.act(obs).initial is not None


def test_representation_layout_is_what_the_docs_say(first_frames):
    assert sum(n for _, n in REPRESENTATION_LAYOUT) == N_FEATURES
    _, obs, _ = first_frames[1]
    agent = ScriptedAgent(seed=0)
    rep = agent.act(obs).representation
    phase = rep[: len(PHASES)]
    assert phase.sum() == 1.0 and phase[agent.motion.phase] == 1.0 or agent.motion.phase > 0
    np.testing.assert_allclose(rep[9:12], obs["robot_state"][:3] - [0, 0, 0.9], atol=1e-5)
    target = rep[13:16]
    np.testing.assert_allclose(target, agent.target.position - [0, 0, 0.9], atol=1e-5)
    assert rep[24] == 1.0  # LIBERO's wording: parsed with full confidence


# -------------------------------------------------------------------------- determinism
def test_deterministic_given_the_seed(first_frames):
    observations = [obs for _, obs, _ in first_frames[:3]]

    def run(agent):
        steps = []
        for obs in observations:
            agent.reset()
            steps += [agent.act(obs), agent.act(obs)]
        return steps

    a, b = run(ScriptedAgent(seed=3)), run(ScriptedAgent(seed=3))
    for x, y in zip(a, b, strict=True):
        for field in ("action", "command", "representation", "initial"):
            u, v = getattr(x, field), getattr(y, field)
            assert (u is None and v is None) or np.array_equal(u, v)
    # The policy seed changes guesses only: the embeddings are the agent's fixed weights.
    other = ScriptedAgent(seed=4).act(observations[0])
    np.testing.assert_array_equal(other.initial, a[0].initial)
    np.testing.assert_array_equal(other.representation, a[0].representation)
    np.testing.assert_array_equal(other.command, a[0].command)
    assert ScriptedAgent(seed=4).identity == ScriptedAgent(seed=3).identity
    reweighted = ScriptedAgent(seed=3, encoder_seed=1)
    assert not np.allclose(reweighted.act(observations[0]).initial, a[0].initial)
    assert reweighted.identity["config"]["encoder_seed"] == 1


def test_acts_on_observations_alone():
    """Observations recorded from an env drive the agent after the env is gone."""
    env = gym.make(ENV_ID, task_id=8, camera_size=SIZE)
    obs, _ = env.reset(seed=0, options={"init_state_id": 0})
    recorded = [_copy(obs)]
    for _ in range(3):
        obs, *_ = env.step(np.array([0, 0, 0, 0, 0, 0, -1.0]))
        recorded.append(_copy(obs))
    env.close()
    agent = ScriptedAgent(seed=0)  # built without any env
    steps = [agent.act(o) for o in recorded]
    assert agent.target is not None and agent.goal is not None
    assert all(np.all(np.isfinite(s.action)) for s in steps)
    sim_types = (gym.Env,)
    assert not any(isinstance(v, sim_types) for v in vars(agent).values())


# --------------------------------------------------------------------------- perception
def test_nominal_camera_matches_the_specified_camera():
    cam = NominalCamera(SIZE)
    np.testing.assert_allclose(cam.pos, AGENTVIEW_CAMERA["pos"])
    p = np.array([[0.1, -0.2, 0.95], [-0.3, 0.25, 0.9]])
    uv = cam.project(p)
    np.testing.assert_allclose(cam.back_project(uv, p[:, 2]), p, atol=1e-9)
    with pytest.raises(ValueError, match="size must be an int >= 8"):
        NominalCamera(4)


def test_prior_heights_match_the_built_scene():
    env = gym.make(ENV_ID, task_id=4, camera_size=None)
    env.reset(seed=0, options={"init_state_id": 0})
    base = env.unwrapped
    top = {n: base.object_pose(n)[0][2] + base.scene.top_height(n) for n in base.object_names}
    assert prior.BOX_TOP == pytest.approx(top["cookie_box"], abs=2e-3)
    assert prior.RAMEKIN_TOP == pytest.approx(top["ramekin"], abs=2e-3)
    assert prior.STOVE_TOP == pytest.approx(top["flat_stove"], abs=2e-3)
    assert prior.CABINET_TOP == pytest.approx(top["wooden_cabinet"], abs=2e-3)
    bowl_in_drawer = base.object_pose("bowl_1")[0][2] - base.object_half_height("bowl_1")
    assert prior.DRAWER_FLOOR == pytest.approx(bowl_in_drawer, abs=3e-3)
    np.testing.assert_allclose(prior.ROBOT_BASE, base.robot_base_pos, atol=1e-6)
    env.close()


def test_perceives_every_task_in_distribution(first_frames):
    """At 128 px: both bowls within 1.5 cm and on the right surface, the plate within 1.5 cm,
    the other objects found near where they are."""
    perception = Perception(SIZE)
    for task, obs, truth in first_frames:
        scene = perception.perceive(obs["agentview_image"], obs["robot_state"])
        assert len(scene.bowls) == 2, (task.task_id, [b.world for b in scene.bowls])
        for name in ("bowl_1", "bowl_2"):
            errors = [np.linalg.norm(b.world[:2] - truth[name][:2]) for b in scene.bowls]
            found = scene.bowls[int(np.argmin(errors))]
            assert min(errors) < 0.015, (task.task_id, name, min(errors))
            assert found.support == _SUPPORT[task.placements[name]], (task.task_id, name)
            assert found.world[2] == pytest.approx(truth[name][2], abs=0.004)
        assert np.linalg.norm(scene.plate.world[:2] - truth["plate"][:2]) < 0.015
        for name, tol in (("cookie_box", 0.05), ("wooden_cabinet", 0.06), ("ramekin", 0.04)):
            blob = scene.object(name)
            assert blob is not None and np.linalg.norm(blob.world[:2] - truth[name][:2]) < tol, (
                task.task_id,
                name,
            )
        if task.task_id != 4:  # the open drawer hides the stove
            assert np.linalg.norm(scene.flat_stove.world[:2] - truth["flat_stove"][:2]) < 0.05


def test_perception_rejects_the_wrong_image():
    with pytest.raises(ValueError, match=r"shape \(128, 128, 3\)"):
        Perception(SIZE).perceive(np.zeros((64, 64, 3), np.uint8), np.zeros(8))


def test_a_red_blob_above_a_fitted_cameras_horizon_is_no_box():
    """A camera fitted badly enough to look over the table sees red above its horizon; the
    box finder used to crash there (its reach came out NaN and kept no blob)."""
    from vlascope_gym.agents.scripted.camera import PinholeCamera

    level = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # looks along +y
    camera = PinholeCamera(SIZE, pos=[0.0, -1.0, 1.2], rotation=level)
    red = np.zeros((SIZE, SIZE), bool)
    red[10:30, 50:80] = True  # the upper half: rays that never come down to the table
    nothing = np.zeros_like(red)
    box, rings, outline = Perception(SIZE, camera)._find_red(red, nothing, nothing)
    assert box is None and not rings.any() and not outline.any()


# -------------------------------------------------------------------- reading the task
@pytest.mark.parametrize(
    "task_id, relation, refs",
    [
        (0, "between", ("plate", "ramekin")),
        (1, "next_to", ("ramekin",)),
        (2, "table_center", ()),
        (3, "on", ("cookie_box",)),
        (4, "in", ("drawer", "wooden_cabinet")),
        (5, "on", ("ramekin",)),
        (6, "next_to", ("cookie_box",)),
        (7, "on", ("flat_stove",)),
        (8, "next_to", ("plate",)),
        (9, "on", ("wooden_cabinet",)),
    ],
)
def test_parses_each_libero_instruction(task_id, relation, refs):
    read = parse_instruction(LIBERO_SPATIAL_TASKS[task_id].instruction)
    assert (read.relation, read.refs, read.confidence) == (relation, refs, 1.0)


def test_rewrites_are_read_as_far_as_libero_words_go():
    polite = parse_instruction(
        "could you pick up the black bowl next to the small ramekin and place it on the plate?"
    )
    assert (polite.relation, polite.refs, polite.confidence) == ("next_to", ("ramekin",), 1.0)
    partial = parse_instruction("grab the dark bowl beside the ramekin, then set it down")
    assert (partial.relation, partial.refs, partial.confidence) == ("near", ("ramekin",), 0.5)
    lost = parse_instruction("grasp the charcoal vessel by the porcelain cup, then set it down")
    assert (lost.relation, lost.confidence) == (None, 0.0)


def test_grounds_the_target_bowl_in_every_task(first_frames):
    perception = Perception(SIZE)
    rng = np.random.default_rng(0)
    for task, obs, truth in first_frames:
        scene = perception.perceive(obs["agentview_image"], obs["robot_state"])
        choice = choose_target(parse_instruction(task.instruction), scene, rng)
        assert choice.how == "relation"
        chosen = scene.bowls[choice.index].world
        d = {n: np.linalg.norm(chosen[:2] - truth[n][:2]) for n in ("bowl_1", "bowl_2")}
        assert d[task.target] < d["bowl_2"], task.task_id


def test_an_unreadable_instruction_is_a_seeded_guess(first_frames):
    task, obs, _ = first_frames[0]
    lost = {**obs, "instruction": "grasp the charcoal vessel by the porcelain cup"}
    picks = set()
    for seed in range(8):
        agent = ScriptedAgent(seed=seed)
        agent.act(lost)
        assert agent.guessed and agent.act(lost).representation[25] == 1.0
        picks.add(tuple(np.round(agent.target.position, 3)))
    assert len(picks) == 2  # both bowls get guessed, depending on the seed


# ----------------------------------------------------------------------------- encoders
def test_initial_embeddings_carry_the_shift():
    env = gym.make(ENV_ID, task_id=0, camera_size=SIZE)
    agent = ScriptedAgent(seed=0)

    def z0(wrapped, seed):
        obs, _ = wrapped.reset(seed=seed, options={"init_state_id": 0})
        agent.reset()
        z = agent.act(obs).initial
        return z[: agent.d_embed], z[agent.d_embed :]

    image_a, text_a = z0(env, 0)
    image_b, text_b = z0(env, 1)
    np.testing.assert_array_equal(text_a, text_b)  # same instruction, same text embedding
    np.testing.assert_allclose(image_a, image_b, atol=1e-6)  # same scene, same picture
    camera = make_shift(env, "camera", level=4)
    image_c, _ = z0(camera, 0)
    camera.detach()
    language = make_shift(env, "language", level=5)
    _, text_l = z0(language, 0)
    env.close()
    assert np.linalg.norm(image_c - image_a) > 0.1 * np.linalg.norm(image_a)
    assert np.linalg.norm(text_l - text_a) > 0.1 * np.linalg.norm(text_a)


# ---------------------------------------------------------------------------- end to end
@pytest.mark.parametrize(
    "task_id, init_state_id", [(0, 0), pytest.param(7, 1, marks=pytest.mark.slow)]
)
def test_solves_tasks_from_pixels(task_id, init_state_id):
    env = gym.make(ENV_ID, task_id=task_id, camera_size=SIZE)
    agent = ScriptedAgent(seed=0)
    obs, info = env.reset(seed=0, options={"init_state_id": init_state_id})
    agent.reset()
    phases = []
    done = False
    while not done:
        step = agent.act(obs)
        phases.append(agent.motion.phase)
        obs, reward, terminated, truncated, info = env.step(step.action)
        done = terminated or truncated
    env.close()
    assert info["success"] and terminated and reward == 1.0, info
    assert phases == sorted(phases)  # the phases ran in order
