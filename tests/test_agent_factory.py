"""`agents.make`: the one factory by name; the registry lists, describes and refuses clearly."""

from __future__ import annotations

import subprocess
import sys

import pytest

from vlascope_gym import agents


def test_the_built_in_agents_are_registered_in_order():
    assert agents.available() == ("scripted", "oracle", "openvla")
    assert agents.registry.options("openvla") == ("checkpoint", "unnorm_key", "trust_remote_code")
    assert agents.registry.entry("oracle").per_env


def test_make_builds_the_scripted_agent_with_its_options():
    agent = agents.make("scripted", seed=3)
    assert type(agent).__name__ == "ScriptedAgent"
    assert agents.describe("scripted", seed=3) == {**agent.identity, "seed": 3}


def test_bad_names_and_options_are_refused_by_name():
    with pytest.raises(
        ValueError,
        match="no agent named 'nope'; the agents available are scripted, oracle, openvla",
    ):
        agents.make("nope")
    with pytest.raises(ValueError, match="agent 'scripted' takes seed; got checkpoint"):
        agents.make("scripted", checkpoint="x")
    with pytest.raises(ValueError, match="agent 'openvla' needs checkpoint"):
        agents.make("openvla")
    with pytest.raises(ValueError, match="reads its env's simulator: pass env="):
        agents.make("oracle")
    with pytest.raises(ValueError, match="already registered"):
        agents.register("scripted", lambda: None)


def test_a_registered_agent_is_made_and_described_by_name(monkeypatch):
    monkeypatch.setattr(agents.registry, "_REGISTRY", dict(agents.registry._REGISTRY))

    class Constant:
        def __init__(self, gain: float = 1.0):
            self.gain = gain

    agents.register("constant", Constant, options=("gain",))
    assert agents.available()[-1] == "constant"
    assert agents.make("constant", gain=2.0).gain == 2.0
    assert agents.describe("constant", gain=2.0) == {"name": "constant", "gain": 2.0}
    assert agents.registry.select_options("constant", gain=2.0, seed=1) == {"gain": 2.0}


def test_listing_agents_imports_no_agent_module():
    code = (
        "import sys; from vlascope_gym import agents; agents.available(); "
        "agents.describe('openvla', checkpoint='x'); "
        "print(sorted(m for m in ('torch', 'robosuite', 'mujoco', 'transformers') "
        "if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
