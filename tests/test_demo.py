"""`vlascope demo`: the built-in bundle, the scripted agent, the table and the files."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from PIL import Image

from vlascope_gym import scoring
from vlascope_gym.cli import main as vlascope


def test_the_builtin_bundle_ships_with_the_package():
    from vlascope_gym.agents.scripted import ScriptedAgent
    from vlascope_gym.commands.demo import CAMERA_SIZE

    scorer = scoring.load("builtin")
    agent = ScriptedAgent(seed=0)
    obs = {
        "agentview_image": np.zeros((CAMERA_SIZE, CAMERA_SIZE, 3), np.uint8),
        "robot_state": np.zeros(8, np.float32),
        "instruction": "pick up the black bowl next to the ramekin and place it on the plate",
    }
    agent.reset()
    step = agent.act(obs)
    assert step.initial.shape == (scorer.z0_dim,)
    assert step.representation.shape == (scorer.d_h,)
    alarm = scorer.manifest["alarm"]
    assert alarm["method"] == "conformal" and 0 < alarm["threshold"] < 1
    size = sum(f.stat().st_size for f in scorer.path.iterdir())
    assert size < 2_000_000  # the bundle stays small


def test_demo_small(tmp_path, capsys):
    out = tmp_path / "demo"
    code = vlascope(["demo", "--types", "camera,language", "--max-steps", "30", "--out", str(out)])
    assert code == 0
    text = capsys.readouterr().out
    rows = [line for line in text.splitlines() if line.startswith("| ") and line[2].isdigit()]
    assert len(rows) == 3  # one in-distribution episode, then camera and language
    assert "| id |" in rows[0] and "camera L" in rows[1] and "language L" in rows[2]
    for name in ("risk_curves.png", "first_frames.png", "episodes.md", "episodes.json"):
        assert str((out / name).resolve()) in text
    for png in ("risk_curves.png", "first_frames.png"):
        with Image.open(out / png) as image:
            assert image.format == "PNG" and min(image.size) > 200
    episodes = json.loads((out / "episodes.json").read_text())["episodes"]
    k_min = scoring.load("builtin").k_min
    assert [e["shift"] for e in episodes] == ["id", "camera", "language"]
    for e in episodes:
        assert len(e["risks"]) == e["T"] <= 30
        scored = [p for p in e["risks"] if p is not None]
        if not e["ood_gate"]:
            assert scored == []  # the gate closed: no risk at any step
        else:
            assert len(scored) == max(0, e["T"] - k_min + 1) and all(0 <= p <= 1 for p in scored)
        assert e["ood_type"] in scoring.SHIFT_TYPES and not math.isnan(e["ood_score"])


def test_demo_with_a_bundle_that_does_not_load(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    with pytest.raises(SystemExit) as exit_info:
        vlascope(["demo", "--bundle", str(tmp_path / "empty"), "--out", str(tmp_path)])
    err = capsys.readouterr().err.splitlines()[-1]
    assert exit_info.value.code == 2 and err.startswith("vlascope demo: error: --bundle ")
    assert "`vlascope train DATA --out MODELS` writes a bundle" in err


def test_truncation_saves_the_steps_after_each_alarm():
    from vlascope_gym.commands.demo import saved_steps, table, truncation_summary

    def record(alarm, success, T):
        risks = [math.nan] * 9 + [0.5] * (T - 9)
        return {"task_id": 0, "shift": "camera", "level": 3, "ood_score": 0.9,
                "ood_type": "camera", "ood_gate": True, "risks": risks,
                "alarm_step": alarm, "success": success, "T": T}  # fmt: skip

    caught, quiet, cut = record(40, False, 220), record(None, True, 100), record(30, True, 90)
    assert [saved_steps(r) for r in (caught, quiet, cut)] == [180, 0, 60]
    text = truncation_summary([caught, quiet, cut])
    assert "1 of 1 failing episodes end at their alarm (180 of 220" in text
    assert "1 successful episode(s) would be cut short; 240 of 410 steps in all (59%)" in text
    assert "| 180 of 220 steps | failure (220 actions) |" in table([caught])
