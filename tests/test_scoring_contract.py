"""The scoring contract and the one step boundary: ScorerLike / SessionLike, check then
commit, read_step, declared agent dimensions, the alarm entry read in scoring."""

from __future__ import annotations

import json
import math
import shutil
import warnings

import gymnasium as gym
import numpy as np
import pytest
from env_helpers import CountSteps
from sklearn.base import clone

from vlascope_gym import scoring
from vlascope_gym.agents import AgentStep, OracleAgent, ScriptedAgent, VLAAgent
from vlascope_gym.agents.base import agent_dims, read_step
from vlascope_gym.baselines.session import BaselineSession, MethodScorer
from vlascope_gym.scoring import ConformalThreshold, ScorerLike, SessionLike
from vlascope_gym.wrappers import RiskMonitorWrapper

D_MODEL, D_H, BUDGET = 4, 16, 40


@pytest.fixture(scope="module")
def rollouts():
    return scoring.make_synthetic_rollouts(
        n_tasks=3, n_id=4, n_ood=4, d_model=D_MODEL, d_h=D_H, budget=BUDGET, seed=0
    )


@pytest.fixture(scope="module")
def model(rollouts):
    return scoring.VLAScope(n_components=4).fit(rollouts)


@pytest.fixture(scope="module")
def bundle(model, tmp_path_factory):
    return model.export(tmp_path_factory.mktemp("bundle"))


@pytest.fixture(scope="module")
def scorer(bundle):
    return scoring.load(bundle)


def ood_rollout(rollouts, scorer, gate=True):
    return next(r for r in rollouts if scorer.characterize(r.z0).gate == gate and r.T >= 30)


# -- the protocols ---------------------------------------------------------------------------


def test_scorer_vlascope_and_method_scorer_follow_the_contract(model, scorer):
    for s in (scorer, model):
        assert isinstance(s, ScorerLike)
        assert isinstance(s.session("camera"), SessionLike)
    method = MethodScorer(scorer)
    session = method.session(instruction="put the bowl on the plate", ood_type="camera")
    assert isinstance(session, SessionLike) and isinstance(session, BaselineSession)
    assert not isinstance(object(), ScorerLike)
    with pytest.raises(TypeError, match="MethodScorer needs a scorer.*dict is not one"):
        MethodScorer({})
    with pytest.raises(ValueError, match="not fitted yet"):  # an unfitted model says so
        isinstance(scoring.VLAScope(), ScorerLike)


def test_as_scorer_names_what_is_missing(bundle, scorer):
    assert scoring.as_scorer(scorer) is scorer
    assert scoring.as_scorer(str(bundle)).d_h == D_H

    class Half:
        k_min, z0_dim = 10, 8

        def characterize(self, z0): ...

    with pytest.raises(TypeError, match=r"Half has no session, d_h"):
        scoring.as_scorer(Half())


def test_a_scorer_of_ones_own_drives_the_monitor(rollouts, scorer):
    """Anything that follows ScorerLike works: here a loaded bundle behind a thin proxy."""

    class Proxy:
        def __init__(self, inner):
            self.inner, self.k_min, self.z0_dim, self.d_h = inner, 10, inner.z0_dim, D_H

        def characterize(self, z0):
            return self.inner.characterize(z0)

        def session(self, ood_type, type_probs=None):
            return self.inner.session(ood_type, type_probs)

    r = ood_rollout(rollouts, scorer)
    env = RiskMonitorWrapper(gym.make("Pendulum-v1"), scorer=Proxy(scorer))
    env.reset(seed=0)
    for k in range(12):
        *_, info = env.step(
            AgentStep(np.zeros(1), r.commands[k], r.representations[k], r.z0 if k == 0 else None)
        )
    reference = scorer.session(scorer.characterize(r.z0).type)
    expected = [reference.update(r.commands[k], r.representations[k]) for k in range(12)]
    assert info["failure_risk"] == expected[-1]
    with pytest.raises(ValueError, match="no conformal alarm threshold.*vlascope train"):
        RiskMonitorWrapper(gym.make("Pendulum-v1"), scorer=Proxy(scorer), alarm="conformal")


def test_open_session_passes_the_ood_score_to_scorers_that_take_it(rollouts, scorer):
    from vlascope_gym.scoring.contract import open_session

    calls = []

    class Old:  # the earlier contract: no ood_score
        def session(self, ood_type, type_probs=None):
            calls.append(("old", ood_type, type_probs))

    class New:
        def session(self, ood_type, type_probs=None, ood_score=None):
            calls.append(("new", ood_type, ood_score))

    class Loose:
        def session(self, ood_type, **kwargs):
            calls.append(("loose", ood_type, sorted(kwargs)))

    ood = scorer.characterize(ood_rollout(rollouts, scorer).z0)
    for proxy in (Old(), New(), Loose()):
        open_session(proxy, ood)
    assert calls == [
        ("old", ood.type, ood.type_probs),
        ("new", ood.type, ood.score),
        ("loose", ood.type, ["ood_score", "type_probs"]),
    ]


# -- check, then commit ----------------------------------------------------------------------


def test_check_changes_nothing_and_commit_adds_exactly_that_step(rollouts, scorer):
    r = ood_rollout(rollouts, scorer)
    t = scorer.characterize(r.z0).type
    a, b = scorer.session(t), scorer.session(t)
    for k in range(20):
        checked = a.check(r.commands[k], r.representations[k])
        assert a.step == k  # check alone changed nothing
        assert same(a.commit(checked), b.update(r.commands[k], r.representations[k]))
    with pytest.raises(ValueError, match="checked at step 21 of this session.*at step 22"):
        stale = a.check(r.commands[20], r.representations[20])
        a.commit(a.check(r.commands[20], r.representations[20]))
        a.commit(stale)
    with pytest.raises(ValueError, match="another session"):
        b.commit(a.check(r.commands[21], r.representations[21]))


def same(x, y):
    return (math.isnan(x) and math.isnan(y)) or x == y


def test_skip_counts_a_checked_step_and_the_session_then_only_validates(rollouts, scorer):
    r = ood_rollout(rollouts, scorer)
    t = scorer.characterize(r.z0).type
    a = scorer.session(t)
    for k in range(scorer.k_min + 2):
        assert math.isnan(a.skip(a.check(r.commands[k], r.representations[k])))
        assert a.step == k + 1
    # Validation goes on as in a scored session: at step k_min + 3 a representation is due.
    with pytest.raises(ValueError, match="representation is required from step k_min"):
        a.check(r.commands[0], None)
    with pytest.raises(ValueError, match=r"command must be finite, got \[nan"):
        a.check(np.r_[np.nan, np.zeros(6)], r.representations[0])
    with pytest.raises(ValueError, match="checked at step 1 of this session.*at step 13"):
        a.skip((a, 0, None, None))
    with pytest.raises(ValueError, match="another session"):
        scorer.session(t).skip(a.check(r.commands[0], r.representations[0]))
    # It scores nothing any more: commit, update and contributions say why.
    checked = a.check(r.commands[0], r.representations[0])
    for call in (lambda: a.commit(checked), lambda: a.update(r.commands[0], r.representations[0])):
        with pytest.raises(ValueError, match="skipped a step.*cannot score it.*new session"):
            call()
    with pytest.raises(ValueError, match="skipped a step.*cannot decompose its risk"):
        a.contributions()
    assert a.step == scorer.k_min + 2


def test_float32_and_float64_representations_give_the_same_risk(rollouts, scorer):
    r = ood_rollout(rollouts, scorer)
    t = scorer.characterize(r.z0).type
    s32, s64 = scorer.session(t), scorer.session(t)
    for c, h in zip(r.commands[:30], r.representations[:30], strict=True):
        c32, h32 = np.asarray(c, np.float32), np.asarray(h, np.float32)
        risk32 = s32.update(c32, h32)  # read as they are, no float64 copy
        risk64 = s64.update(c32.tolist(), h32.astype(np.float64))  # a list, a float64 array
        assert same(risk32, risk64)


def test_a_large_but_valid_representation_passes_the_exact_check(scorer):
    """h . h above limit^2 (every element at half the limit) falls back to the exact
    elementwise check, which accepts it; one element beyond the limit is refused."""
    limit = scorer.training_ranges.representation_limit
    session = scorer.session("light")
    h = np.full(D_H, 0.5 * limit)
    assert h @ h > limit**2
    session.check(np.zeros(7), h)
    h[7] = -1.01 * limit
    with pytest.raises(ValueError, match="representation element 7 is"):
        session.check(np.zeros(7), h)
    with pytest.raises(ValueError, match=r"command must be finite, got \[nan"):
        session.check(np.r_[np.nan, np.zeros(6)], np.zeros(D_H))
    assert session.step == 0


# -- read_step and the agents' dimensions -----------------------------------------------------


class Bare:
    """An agent with the protocol's methods and no declared dimensions."""

    last_step = None

    def reset(self):
        self.last_step = None

    def act(self, obs):
        self.last_step = AgentStep(np.zeros(1), np.zeros(7), np.zeros(D_H), np.zeros(8))
        return self.last_step


def test_read_step_takes_the_step_from_where_it_is_and_says_what_is_wrong():
    step = AgentStep(np.zeros(1), np.zeros(7), np.zeros(D_H))
    assert read_step(None, step) is step
    as_dict = read_step(None, {"action": 1, "command": 2, "representation": 3, "initial": 4})
    d = as_dict
    assert (d.action, d.command, d.representation, d.initial) == (1, 2, 3, 4)
    with pytest.raises(ValueError, match="Mon: an action dict needs.*lacks command"):
        read_step(None, {"action": 1, "representation": 3}, who="Mon")
    with pytest.raises(TypeError, match="plain action \\(ndarray\\) and no agent"):
        read_step(None, np.zeros(1))
    agent = Bare()
    with pytest.raises(RuntimeError, match="last_step is NoneType at step 3; call agent.act"):
        read_step(agent, np.zeros(1), k=3)
    first = agent.act(None)
    assert read_step(agent, first.action) is first
    with pytest.raises(RuntimeError, match="did not change between steps 1 and 2"):
        read_step(agent, first.action, previous=first, k=2)
    with pytest.raises(RuntimeError, match="did not change"):
        read_step(None, first, previous=first)  # the same AgentStep sent twice


def test_every_agent_declares_its_dimensions():
    env = gym.make("vlascope/LiberoSpatial-v0", task_id=0, camera_size=64)
    try:
        obs, _ = env.reset(seed=0, options={"init_state_id": 0})
        for agent in (ScriptedAgent(seed=0, d_h=64, d_embed=16), OracleAgent(env)):
            assert isinstance(agent, VLAAgent)
            agent.reset()
            step = agent.act(obs)
            assert agent_dims(agent, "t") == (len(step.initial), len(step.representation))
    finally:
        env.close()


def test_agent_dims_refuses_a_non_agent_and_warns_for_undeclared_dimensions():
    with pytest.raises(TypeError, match="VLAAgent protocol.*has no reset, act, last_step"):
        agent_dims(object(), "X")
    with pytest.warns(DeprecationWarning, match="declares no z0_dim or d_h.*add them"):
        assert agent_dims(Bare(), "X") == (None, None)
    bad = Bare()
    bad.z0_dim, bad.d_h = 8, 0
    with pytest.raises(TypeError, match=r"Bare.d_h is 0, expected a positive int"):
        agent_dims(bad, "X")


# -- the monitor: one validation, before the env moves ----------------------------------------


def test_the_monitor_validates_also_when_the_gate_is_closed(rollouts, scorer):
    r = ood_rollout(rollouts, scorer, gate=False)
    inner = CountSteps(gym.make("Pendulum-v1"))
    env = RiskMonitorWrapper(inner, scorer=scorer)
    env.reset(seed=0)
    bad = np.array(r.representations[0], dtype=np.float64)
    bad[2] = np.inf
    with pytest.raises(ValueError, match="step 1: representation must be finite; element 2"):
        env.step(AgentStep(np.zeros(1), r.commands[0], bad, r.z0))
    assert inner.steps == 0 and env.risk_step == 0
    *_, info = env.step(AgentStep(np.zeros(1), r.commands[0], r.representations[0], r.z0))
    assert inner.steps == 1 and info["ood_gate"] is False and math.isnan(info["failure_risk"])
    assert env.session is None  # not admitted: no session to read


def test_characterize_gives_the_ood_fields_before_the_first_step(rollouts, scorer):
    r = ood_rollout(rollouts, scorer)
    env = RiskMonitorWrapper(gym.make("Pendulum-v1"), scorer=scorer)
    with pytest.raises(gym.error.ResetNeeded):
        env.characterize(r.z0)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"initial \(z0\) has shape \(9,\), the scorer.*\(8,\)"):
        env.characterize(np.zeros(2 * D_MODEL + 1))
    fields = env.characterize(r.z0)
    ood = scorer.characterize(r.z0)
    assert fields == {"ood_score": ood.score, "ood_type": ood.type, "ood_gate": ood.gate}
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the documented way warns about nothing
        *_, info = env.step(AgentStep(np.zeros(1), r.commands[0], r.representations[0]))
    assert info["ood_type"] == ood.type and info["risk_step"] == 1
    with pytest.raises(RuntimeError, match="before the episode's first step"):
        env.characterize(r.z0)


def test_the_monitor_checks_declared_dimensions_at_construction(scorer):
    agent = Bare()
    agent.z0_dim, agent.d_h = 2 * D_MODEL + 2, D_H
    with pytest.raises(ValueError, match=r"agent's z0 has 10 dimensions.*expects 8"):
        RiskMonitorWrapper(gym.make("Pendulum-v1"), agent=agent, scorer=scorer)
    with pytest.warns(DeprecationWarning, match="declares no z0_dim or d_h"):
        RiskMonitorWrapper(gym.make("Pendulum-v1"), agent=Bare(), scorer=scorer)


# -- the alarm entry, read in scoring ---------------------------------------------------------

GOOD = {"method": "conformal", "threshold": 0.8, "alpha": 0.1, "n": 20, "steps": [12, 30]}


@pytest.mark.parametrize(
    ("entry", "match"),
    [
        (None, r"has no conformal alarm threshold.*vlascope train DATA --out MODELS"),
        ([0.8], "it is a list, not an object"),
        ({**GOOD, "method": "quantile"}, "method is 'quantile', expected 'conformal'"),
        ({**GOOD, "threshold": float("nan")}, r"threshold is nan, expected a number in \[0, 1\]"),
        ({**GOOD, "alpha": 1.0}, r"alpha is 1.0, expected a number in \(0, 1\)"),
        ({**GOOD, "n": True}, "n is True, expected an int >= 1"),
        ({**GOOD, "steps": [5, 30]}, r"steps is \[5, 30\], expected \[first, last\] with 10 <="),
        ({k: v for k, v in GOOD.items() if k != "steps"}, "steps is None"),
    ],
)
def test_from_manifest_refuses_a_bad_entry_with_what_was_expected(entry, match):
    with pytest.raises(ValueError, match=match):
        ConformalThreshold.from_manifest(entry, k_min=10, where="the bundle B")


def test_from_manifest_round_trips_and_the_estimator_is_scikit_learns():
    alarm = ConformalThreshold.from_manifest(GOOD, k_min=10)
    assert (alarm.threshold_, alarm.n_, alarm.steps_, alarm.alpha) == (0.8, 20, (12, 30), 0.1)
    assert ConformalThreshold.from_manifest(alarm.to_manifest()).to_manifest() == {
        **GOOD,
        "rule": alarm.to_manifest()["rule"],
    }
    unfitted = ConformalThreshold(alpha=2.0, steps="x")  # stored as given, checked in fit
    assert unfitted.get_params() == {"alpha": 2.0, "steps": "x"}
    assert clone(alarm).get_params() == {"alpha": 0.1, "steps": (12, 30)}
    assert not hasattr(clone(alarm), "threshold_")
    with pytest.raises(ValueError, match="not fitted yet"):
        unfitted.to_manifest()


def test_scorer_alarm_is_the_manifests_entry(bundle, scorer, tmp_path):
    assert scorer.alarm is None
    copy = tmp_path / "with_alarm"
    shutil.copytree(bundle, copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["alarm"] = GOOD
    (copy / "manifest.json").write_text(json.dumps(manifest))
    alarm = scoring.load(copy).alarm
    assert isinstance(alarm, ConformalThreshold) and alarm.threshold_ == 0.8
    env = RiskMonitorWrapper(gym.make("Pendulum-v1"), scorer=copy, alarm="conformal")
    assert env.alarm_threshold == 0.8 and env.alarm_steps == (12, 30)


# -- the recorder over the monitor: one step, read once by each through read_step ------------


def test_recorder_over_monitor_with_agent_steps_as_actions(tmp_path):
    from test_recorder import PointReach, TinyAgent

    from vlascope_gym.data import RolloutDataset
    from vlascope_gym.wrappers import RolloutRecorder

    agent = TinyAgent()
    train = scoring.make_synthetic_rollouts(
        n_tasks=3, n_id=3, n_ood=3, d_model=3, d_h=agent.d_h, budget=30, seed=2
    )
    scorer = scoring.VLAScope(n_components=3).fit(train)
    monitor = RiskMonitorWrapper(PointReach(max_steps=15), agent=agent, scorer=scorer, gate=False)
    env = RolloutRecorder(monitor, agent=agent, path=tmp_path, instruction="reach")
    obs, _ = env.reset(seed=0, options={"rollout_id": "both"})
    agent.reset()
    sent, done = [], False
    while not done:
        step = agent.act(obs)
        sent.append(step.action)
        obs, _, term, trunc, info = env.step(step)  # the AgentStep itself, as in vector envs
        done = term or trunc
    r = RolloutDataset(tmp_path)[0]
    assert r.T == len(sent) == info["risk_step"] == monitor.session.step
    np.testing.assert_array_equal(r.actions, np.stack(sent))  # the env action, recorded
    with pytest.raises(RuntimeError, match="RolloutRecorder: agent.last_step did not change"):
        env.reset(seed=1)
        agent.reset()
        first = agent.act(obs)
        env.step(first)
        env.step(first)  # the same step twice: refused by the recorder, the env did not move
    assert env.unwrapped.k == 1 and monitor.risk_step == 1
