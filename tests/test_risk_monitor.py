"""RiskMonitorWrapper: info fields, NaN and gating rules, parity with the scorer's session,
alarms, vector envs and errors, on small envs and on the built-in scene."""

from __future__ import annotations

import json
import math
import shutil

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded

from vlascope_gym import scoring
from vlascope_gym.agents import AgentStep
from vlascope_gym.wrappers import RiskMonitorWrapper

D_MODEL, D_H, BUDGET = 4, 16, 40
OOD_KEYS = ("ood_score", "ood_type", "ood_gate")


class ReplayAgent:
    """Replays a recorded rollout's commands and representations (a VLAAgent)."""

    def __init__(self, rollout, action_dim=1):
        self.rollout = rollout
        self.action_dim = action_dim
        self.last_step = None
        self.acts = 0
        self.z0_dim, self.d_h = len(rollout.z0), rollout.representations.shape[1]

    def reset(self):
        self.k = 0
        self.last_step = None

    def act(self, obs):
        r, k = self.rollout, self.k
        self.last_step = AgentStep(
            action=np.zeros(self.action_dim, np.float32),
            command=r.commands[k],
            representation=r.representations[k],
            initial=r.z0 if k == 0 else None,
        )
        self.k += 1
        self.acts += 1
        return self.last_step


@pytest.fixture(scope="module")
def rollouts():
    return scoring.make_synthetic_rollouts(
        n_tasks=3, n_id=4, n_ood=4, d_model=D_MODEL, d_h=D_H, budget=BUDGET, seed=0
    )


@pytest.fixture(scope="module")
def bundle(rollouts, tmp_path_factory):
    model = scoring.VLAScope(n_components=4).fit(rollouts)
    return model.export(tmp_path_factory.mktemp("bundle"))


@pytest.fixture(scope="module")
def scorer(bundle):
    return scoring.load(bundle)


def with_alarm(bundle, tmp_path, alarm):
    """A copy of ``bundle`` whose manifest has ``alarm`` (as ``vlascope train`` writes it)."""
    out = tmp_path / "with_alarm"
    shutil.copytree(bundle, out)
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["alarm"] = alarm
    (out / "manifest.json").write_text(json.dumps(manifest))
    return out


def pick(rollouts, scorer, *, gate, failed=None, min_T=30):
    for r in rollouts:
        ok = scorer.characterize(r.z0).gate == gate and (failed is None or r.failed == failed)
        if ok and r.T >= min_T:
            return r
    raise AssertionError("no such rollout in the synthetic set")


def pendulum(steps=BUDGET):
    return gym.make("Pendulum-v1", max_episode_steps=steps)


def run_episode(env, agent, n, *, seed=0):
    obs, info = env.reset(seed=seed)
    agent.reset()
    infos = [info]
    for _ in range(n):
        obs, _, terminated, truncated, info = env.step(agent.act(obs).action)
        infos.append(info)
        if terminated or truncated:
            break
    return infos


def reference_risks(scorer, rollout, n, gated=True):
    ood = scorer.characterize(rollout.z0)
    if gated and not ood.gate:
        return ood, [math.nan] * n
    session = scorer.session(ood)
    return ood, [
        session.update(c, h)
        for c, h in zip(rollout.commands[:n], rollout.representations[:n], strict=True)
    ]


def same(a, b):
    return (math.isnan(a) and math.isnan(b)) or a == b


# -- info fields, NaN and gating ------------------------------------------------------------


def test_info_fields_match_the_scorer_session(rollouts, scorer, bundle):
    r = pick(rollouts, scorer, gate=True)
    agent = ReplayAgent(r)
    env = RiskMonitorWrapper(pendulum(), agent=agent, scorer=str(bundle))
    infos = run_episode(env, agent, 25)
    ood, expected = reference_risks(scorer, r, 25)
    assert infos[0]["risk_step"] == 0 and math.isnan(infos[0]["failure_risk"])
    assert not any(key in infos[0] for key in OOD_KEYS)  # known from the first act only
    for k, info in enumerate(infos[1:], start=1):
        assert info["risk_step"] == k
        assert info["ood_score"] == ood.score and info["ood_type"] == ood.type
        assert info["ood_gate"] is True and info["alarm"] is False
        assert isinstance(info["failure_risk"], float)
        assert same(info["failure_risk"], expected[k - 1])
        assert math.isnan(info["failure_risk"]) == (k < scorer.k_min)
    assert env.characterization == ood and env.risk_step == 25
    # The env saw exactly the agent's actions and ran its own episode.
    assert env.unwrapped.__class__.__name__ == "PendulumEnv"


def test_gate_closed_gives_nan_at_every_step(rollouts, scorer):
    r = pick(rollouts, scorer, gate=False)
    agent = ReplayAgent(r)
    env = RiskMonitorWrapper(pendulum(), agent=agent, scorer=scorer)
    infos = run_episode(env, agent, 30)[1:]
    assert all(info["ood_gate"] is False for info in infos)
    assert all(math.isnan(info["failure_risk"]) for info in infos)
    assert env.session is None
    assert all(info["ood_type"] in scoring.SHIFT_TYPES for info in infos)


def test_gate_closed_still_validates_and_the_next_open_episode_scores(rollouts, scorer):
    """A gate-closed episode only counts its steps (RiskSession.skip: no risk computed),
    refusing bad input as a scored one would; the next, admitted episode scores exactly as
    a fresh session does."""
    closed, opened = pick(rollouts, scorer, gate=False), pick(rollouts, scorer, gate=True)
    env = RiskMonitorWrapper(pendulum(), scorer=scorer)
    env.reset(seed=0)
    for k in range(scorer.k_min + 2):
        c, h = closed.commands[k], closed.representations[k]
        *_, info = env.step(AgentStep(np.zeros(1), c, h, closed.z0 if k == 0 else None))
        assert info["risk_step"] == k + 1 and math.isnan(info["failure_risk"])
        assert info["ood_gate"] is False and info["alarm"] is False
    bad = (
        AgentStep(np.zeros(1), closed.commands[0], None),  # due from k_min on
        AgentStep(np.zeros(1), np.full(7, 1e30), closed.representations[0]),  # absurd
        AgentStep(np.zeros(1), closed.commands[0], np.full(D_H, np.nan)),
    )
    for step, match in zip(
        bad, ("representation is required", "far outside", "element 0"), strict=True
    ):
        with pytest.raises(ValueError, match=f"step {scorer.k_min + 3}: .*{match}"):
            env.step(step)
    *_, info = env.step(AgentStep(np.zeros(1), closed.commands[0], closed.representations[0]))
    assert info["risk_step"] == scorer.k_min + 3  # the refusals lost nothing
    env.reset(seed=1)
    risks = []
    for k in range(scorer.k_min + 5):
        c, h = opened.commands[k], opened.representations[k]
        *_, info = env.step(AgentStep(np.zeros(1), c, h, opened.z0 if k == 0 else None))
        risks.append(info["failure_risk"])
    _, expected = reference_risks(scorer, opened, scorer.k_min + 5)
    assert all(same(a, b) for a, b in zip(risks, expected, strict=True))
    assert not math.isnan(risks[-1])


def test_gate_false_scores_every_rollout(rollouts, scorer):
    r = pick(rollouts, scorer, gate=False)
    agent = ReplayAgent(r)
    env = RiskMonitorWrapper(pendulum(), agent=agent, scorer=scorer, gate=False)
    infos = run_episode(env, agent, 30)[1:]
    _, expected = reference_risks(scorer, r, 30, gated=False)
    assert [i["failure_risk"] for i in infos[scorer.k_min - 1 :]] == expected[scorer.k_min - 1 :]
    assert all(info["ood_gate"] is False for info in infos)  # the gate is still reported


def test_characterize_at_reset(rollouts, scorer):
    r = pick(rollouts, scorer, gate=True)
    agent = ReplayAgent(r)

    with pytest.warns(DeprecationWarning, match=r"characterize_at_reset.*monitor.characterize"):
        env = RiskMonitorWrapper(pendulum(), agent=agent, scorer=scorer, characterize_at_reset=True)
    obs, info = env.reset(seed=0)
    ood = scorer.characterize(r.z0)
    assert (info["ood_score"], info["ood_type"], info["ood_gate"]) == (ood.score, ood.type, True)
    assert agent.acts == 1 and agent.k == 0  # one probe act, then reset: the episode starts fresh
    first = agent.act(obs)
    assert first.initial is not None
    _, _, _, _, info = env.step(first.action)
    assert info["ood_score"] == ood.score and info["risk_step"] == 1


def test_reset_starts_a_new_episode(rollouts, scorer):
    a, b = pick(rollouts, scorer, gate=True, failed=True), pick(rollouts, scorer, gate=False)
    agent = ReplayAgent(a)
    env = RiskMonitorWrapper(pendulum(), agent=agent, scorer=scorer)
    run_episode(env, agent, 12)
    agent.rollout = b
    infos = run_episode(env, agent, 12)
    assert infos[1]["risk_step"] == 1
    assert infos[-1]["ood_score"] == scorer.characterize(b.z0).score
    assert math.isnan(infos[-1]["failure_risk"])


# -- alarms ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def crossing(rollouts, scorer):
    """A failed rollout, its risks, a threshold (their median) and the step first above it."""
    r = pick(rollouts, scorer, gate=True, failed=True)
    _, risks = reference_risks(scorer, r, BUDGET)
    threshold = float(np.nanmedian(risks))
    k_alarm = next(k for k, p in enumerate(risks, start=1) if p > threshold)
    return r, risks, threshold, k_alarm


def test_threshold_alarm_flags_from_the_first_crossing(scorer, crossing):
    r, _, threshold, k_alarm = crossing
    agent = ReplayAgent(r)
    env = RiskMonitorWrapper(pendulum(), agent=agent, scorer=scorer, alarm=threshold)
    infos = run_episode(env, agent, BUDGET)[1:]
    assert len(infos) == BUDGET  # flag never ends the episode
    assert [i["alarm"] for i in infos] == [k >= k_alarm for k in range(1, BUDGET + 1)]
    assert env.alarmed


def test_no_alarm_at_the_step_that_ends_the_episode(scorer, crossing):
    r, _, threshold, k_alarm = crossing
    agent = ReplayAgent(r)
    env = RiskMonitorWrapper(pendulum(k_alarm), agent=agent, scorer=scorer, alarm=threshold)
    infos = run_episode(env, agent, BUDGET)
    assert infos[-1]["risk_step"] == k_alarm and infos[-1]["failure_risk"] > threshold
    assert not any(i["alarm"] for i in infos)  # the outcome is known: nothing to predict


def test_truncate_ends_the_episode_at_the_alarm(scorer, crossing):
    r, _, threshold, k_alarm = crossing
    agent = ReplayAgent(r)
    env = RiskMonitorWrapper(
        pendulum(), agent=agent, scorer=scorer, alarm=threshold, on_alarm="truncate"
    )
    obs, _ = env.reset(seed=0)
    agent.reset()
    for _ in range(BUDGET):
        obs, _, terminated, truncated, info = env.step(agent.act(obs).action)
        if truncated:
            break
    assert (info["risk_step"], truncated, terminated, info["alarm"]) == (k_alarm, True, False, True)
    with pytest.raises(ResetNeeded, match="alarm ended this episode"):
        env.step(agent.act(obs).action)
    env.reset(seed=1)
    agent.reset()
    _, _, _, truncated, info = env.step(agent.act(obs).action)
    assert not truncated and not info["alarm"] and info["risk_step"] == 1


def test_conformal_alarm_from_the_manifest(bundle, tmp_path, crossing):
    r, risks, threshold, k_cross = crossing
    first = k_cross + 3  # armed only from here: an earlier crossing must not alarm
    path = with_alarm(
        bundle,
        tmp_path,
        {
            "method": "conformal",
            "threshold": threshold,
            "alpha": 0.1,
            "n": 20,
            "steps": [first, BUDGET - 5],
        },  # fmt: skip
    )
    agent = ReplayAgent(r)
    env = RiskMonitorWrapper(pendulum(), agent=agent, scorer=path, alarm="conformal")
    assert env.alarm_threshold == threshold and env.alarm_steps == (first, BUDGET - 5)
    infos = run_episode(env, agent, BUDGET)[1:]
    k_alarm = next(k for k in range(first, BUDGET - 4) if risks[k - 1] > threshold)
    assert [i["alarm"] for i in infos] == [k >= k_alarm for k in range(1, BUDGET + 1)]


def test_the_deprecated_alarm_names_still_work_and_say_what_replaces_them():
    from vlascope_gym.wrappers.risk_monitor import ConformalAlarm, conformal_alarm

    entry = {"method": "conformal", "threshold": 0.7, "alpha": 0.1, "n": 20, "steps": [10, 60]}
    with pytest.warns(DeprecationWarning, match="read scorer.alarm"):
        alarm = conformal_alarm({"alarm": entry})
    assert isinstance(alarm, ConformalAlarm) and alarm.threshold == alarm.threshold_ == 0.7
    with pytest.warns(DeprecationWarning), pytest.raises(ValueError, match="vlascope train"):
        conformal_alarm({})


def test_conformal_alarm_needs_a_calibrated_bundle(bundle, tmp_path):
    with pytest.raises(ValueError, match="vlascope train"):
        RiskMonitorWrapper(pendulum(), scorer=bundle, alarm="conformal")
    bad = with_alarm(bundle, tmp_path, {"method": "conformal", "threshold": 1.5, "alpha": 0.1})
    with pytest.raises(ValueError, match=r"threshold is 1.5.*n is None.*steps is None"):
        RiskMonitorWrapper(pendulum(), scorer=bad, alarm="conformal")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"alarm": 1.2}, r"in \[0, 1\]"),
        ({"alarm": "always"}, "'conformal'"),
        ({"on_alarm": "stop", "alarm": 0.5}, "on_alarm must be one of"),
        ({"on_alarm": "truncate"}, "needs alarm="),
        ({"characterize_at_reset": True}, "needs agent="),
        ({"gate": "yes"}, "gate must be True or False"),
    ],
)
def test_bad_arguments(scorer, kwargs, match):
    with pytest.raises(ValueError, match=match):
        RiskMonitorWrapper(pendulum(), scorer=scorer, **kwargs)


# -- vector envs ----------------------------------------------------------------------------


def make_monitored(bundle):
    return lambda: RiskMonitorWrapper(pendulum(BUDGET), scorer=str(bundle))


@pytest.mark.parametrize("vector", [gym.vector.SyncVectorEnv, gym.vector.AsyncVectorEnv])
def test_vector_envs(rollouts, scorer, bundle, vector):
    """AgentSteps (env 0) and dicts (env 1) as actions; each env's risk is its own rollout's."""
    pair = [
        pick(rollouts, scorer, gate=True, failed=True),
        pick(rollouts, scorer, gate=True, failed=False, min_T=20),
    ]
    agents = [ReplayAgent(r) for r in pair]
    expected = [reference_risks(scorer, r, 20)[1] for r in pair]
    envs = vector([make_monitored(bundle)] * 2)
    try:
        obs, info = envs.reset(seed=0)
        for a in agents:
            a.reset()
        for k in range(1, 21):
            steps = [a.act(None) for a in agents]
            actions = [steps[0], {**vars(steps[1])}]
            obs, _, _, _, info = envs.step(actions)
            assert info["risk_step"].tolist() == [k, k]
            for i in range(2):
                assert same(float(info["failure_risk"][i]), expected[i][k - 1])
        assert info["ood_type"].tolist() == [scorer.characterize(r.z0).type for r in pair]
    finally:
        envs.close()


# -- errors ---------------------------------------------------------------------------------


def elapsed(env):
    return env.get_wrapper_attr("_elapsed_steps")


def test_no_step_from_the_agent(rollouts, scorer):
    agent = ReplayAgent(rollouts[0])
    env = RiskMonitorWrapper(pendulum(), agent=agent, scorer=scorer)
    env.reset(seed=0)
    agent.reset()
    with pytest.raises(RuntimeError, match="produced no step"):
        env.step(np.zeros(1, np.float32))
    assert elapsed(env) == 0  # the env did not move
    step = agent.act(None)
    env.step(step.action)
    with pytest.raises(RuntimeError, match="did not change"):
        env.step(step.action)
    with pytest.raises(ResetNeeded, match="reset"):
        RiskMonitorWrapper(pendulum(), agent=agent, scorer=scorer).step(step.action)


def test_missing_initial_and_plain_action_without_agent(rollouts, scorer):
    agent = ReplayAgent(rollouts[0])
    env = RiskMonitorWrapper(pendulum(), agent=agent, scorer=scorer)
    env.reset(seed=0)
    agent.reset()
    agent.act(None)  # the user forgot agent.reset() between env.reset() and the first act
    agent.act(None)
    with pytest.raises(RuntimeError, match=r"no initial \(z0\).*agent.reset\(\)"):
        env.step(agent.last_step.action)
    bare = RiskMonitorWrapper(pendulum(), scorer=scorer)
    bare.reset(seed=0)
    with pytest.raises(TypeError, match="no agent"):
        bare.step(np.zeros(1, np.float32))
    with pytest.raises(ValueError, match="lacks representation"):
        bare.step({"action": np.zeros(1), "command": np.zeros(7)})


def test_dimension_mismatches(rollouts, scorer):
    r = rollouts[-1]

    class Declared(ReplayAgent):
        def __init__(self, rollout):
            super().__init__(rollout)
            self.d_h = D_H + 1

    with pytest.raises(ValueError, match=r"representation has 17 dimensions.*expects 16"):
        RiskMonitorWrapper(pendulum(), agent=Declared(r), scorer=scorer)
    env = RiskMonitorWrapper(pendulum(), scorer=scorer)
    env.reset(seed=0)
    z0, c, h = r.z0, r.commands[0], r.representations[0]
    with pytest.raises(ValueError, match=r"initial \(z0\) has shape \(9,\).*expects \(8,\)"):
        env.step(AgentStep(np.zeros(1), c, h, np.zeros(2 * D_MODEL + 1)))
    with pytest.raises(ValueError, match=r"step 1: representation must have shape \(16,\)"):
        env.step(AgentStep(np.zeros(1), c, h[:-1], z0))
    with pytest.raises(ValueError, match=r"step 1: command must have shape \(7,\)"):
        env.step(AgentStep(np.zeros(1), c[:6], h, z0))
    nan_h = h.astype(float).copy()
    nan_h[3] = np.nan
    with pytest.raises(ValueError, match="representation must be finite; element 3"):
        env.step(AgentStep(np.zeros(1), c, nan_h, z0))
    assert elapsed(env) == 0
    _, _, _, _, info = env.step(AgentStep(np.zeros(1), c, h, z0))  # still usable
    assert info["risk_step"] == 1


def test_a_bundle_that_fails_to_load(bundle, tmp_path):
    broken = tmp_path / "broken"
    shutil.copytree(bundle, broken)
    with open(broken / "risk.onnx", "ab") as f:
        f.write(b"\0")
    with pytest.raises(scoring.BundleError, match=r"broken.*risk.onnx: sha256"):
        RiskMonitorWrapper(pendulum(), scorer=broken)
    with pytest.raises(FileNotFoundError, match="could not be loaded"):
        RiskMonitorWrapper(pendulum(), scorer=tmp_path / "nowhere")
    with pytest.raises(TypeError, match="scorer must be"):
        RiskMonitorWrapper(pendulum(), scorer=object())


# -- the built-in scene ---------------------------------------------------------------------


def test_on_the_builtin_scene_with_the_oracle():
    """The real simulator under a shift; the bundle has the oracle's dimensions (z0 6, d_h 11)."""
    from vlascope_gym.agents.oracle import OracleAgent
    from vlascope_gym.perturb import make_shift

    train = scoring.make_synthetic_rollouts(
        n_tasks=3, n_id=3, n_ood=3, d_model=3, d_h=11, budget=30, seed=1
    )
    model = scoring.VLAScope(n_components=3).fit(train)
    env = make_shift(gym.make("vlascope/LiberoSpatial-v0", task_id=1, camera_size=64), "light", 3)
    agent = OracleAgent(env)
    env = RiskMonitorWrapper(env, agent=agent, scorer=model, gate=False)
    obs, info = env.reset(seed=3, options={"init_state_id": 2})
    agent.reset()
    assert info["shift"]["type"] == "light"
    steps, infos = [], []
    for _ in range(14):
        step = agent.act(obs)
        obs, _, _, _, info = env.step(step.action)
        steps.append(step)
        infos.append(info)
    ood = model.characterize(steps[0].initial)
    session = model.session(ood)
    expected = [session.update(s.command, s.representation) for s in steps]
    assert [i["risk_step"] for i in infos] == list(range(1, 15))
    assert all(same(i["failure_risk"], e) for i, e in zip(infos, expected, strict=True))
    assert infos[-1]["ood_type"] == ood.type and infos[-1]["step"] == 14
    assert not math.isnan(infos[-1]["failure_risk"])
