"""A bundle records the agent it was trained on; the monitor and the demo refuse another."""

from __future__ import annotations

import json
import shutil

import gymnasium as gym
import numpy as np
import pytest

from vlascope_gym import scoring
from vlascope_gym.agents import ScriptedAgent
from vlascope_gym.agents.base import agent_identity, identity_mismatch
from vlascope_gym.agents.oracle import oracle_identity
from vlascope_gym.wrappers import RiskMonitorWrapper


def _env():
    return gym.make("Pendulum-v1", max_episode_steps=5)


def test_the_builtin_bundle_records_the_scripted_agent():
    recorded = scoring.load("builtin").manifest["agent"]
    assert recorded == ScriptedAgent(seed=0).identity
    # the policy seed is not part of the identity: any seed matches
    assert identity_mismatch(recorded, ScriptedAgent(seed=7).identity) == []


def test_the_monitor_accepts_any_policy_seed_and_refuses_other_encoders():
    RiskMonitorWrapper(_env(), agent=ScriptedAgent(seed=3), scorer="builtin")
    with pytest.raises(ValueError, match="encoder_seed 1, the bundle's 0"):
        RiskMonitorWrapper(_env(), agent=ScriptedAgent(encoder_seed=1), scorer="builtin")
    with pytest.raises(ValueError, match="proprioception 'absolute'"):
        RiskMonitorWrapper(_env(), agent=ScriptedAgent(proprioception="absolute"), scorer="builtin")


def test_a_bundle_without_a_record_or_an_agent_without_one_is_not_checked(tmp_path):
    bundle = tmp_path / "old"
    shutil.copytree(scoring.load("builtin").path, bundle)
    manifest = json.loads((bundle / "manifest.json").read_text())
    del manifest["agent"]
    (bundle / "manifest.json").write_text(json.dumps(manifest))
    RiskMonitorWrapper(_env(), agent=ScriptedAgent(encoder_seed=1), scorer=str(bundle))

    class Anonymous:
        last_step = None
        d_h, z0_dim = 256, 512

        def reset(self):
            pass

        def act(self, obs):
            raise NotImplementedError

    assert agent_identity(Anonymous()) is None
    RiskMonitorWrapper(_env(), agent=Anonymous(), scorer="builtin")


def test_identity_mismatch_compares_only_what_is_recorded():
    mine = ScriptedAgent().identity
    assert identity_mismatch({"name": "scripted"}, mine) == []
    assert identity_mismatch({"name": "openvla"}, mine) == [
        "name 'scripted', the bundle's 'openvla'"
    ]
    assert identity_mismatch({"name": "oracle", "version": 2}, oracle_identity()) == []
    assert identity_mismatch({"version": 1}, mine) == ["version 2, the bundle's 1"]


def test_the_demo_refuses_an_agent_the_bundle_was_not_trained_on(capsys):
    from vlascope_gym.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(["demo", "--agent", "oracle", "--types", "camera", "--id-episodes", "0"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "vlascope demo: error: the bundle" in err
    assert "trained on another agent than --agent oracle" in err
    assert "name 'oracle', the bundle's 'scripted'" in err


def test_embeddings_do_not_depend_on_the_policy_seed():
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)
    a, b = ScriptedAgent(seed=0), ScriptedAgent(seed=9)
    np.testing.assert_array_equal(a.image_encoder(frame), b.image_encoder(frame))
    np.testing.assert_array_equal(
        a.text_encoder("put it on the plate"), b.text_encoder("put it on the plate")
    )
    np.testing.assert_array_equal(a._mix, b._mix)
