"""Every example runs as written (as a script, small settings) and prints what it promises."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def run_example(name: str, *args: str, cwd: Path, timeout: int = 900) -> str:
    proc = subprocess.run(
        [sys.executable, str(EXAMPLES / name), *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert proc.returncode == 0, f"{name} failed:\n{proc.stdout}\n{proc.stderr[-4000:]}"
    return proc.stdout


def test_wrap_your_env(tmp_path):
    out = run_example("wrap_your_env.py", "--episodes", "6", "--out", "run", cwd=tmp_path)
    assert re.search(r"recorded 54 rollouts in run/rollouts; failure rate by category", out)
    assert (tmp_path / "run" / "bundle" / "manifest.json").is_file()
    rows = [line for line in out.splitlines() if re.match(r"(id|noise|robot)\b", line)]
    assert len(rows) == 4
    for row in rows:  # ... final risk (nan when the gate is closed), then the outcome
        assert re.search(r" (\d\.\d{3}|nan) +(success|failure) after \d+ actions$", row), row


@pytest.mark.slow
def test_collect_and_train(tmp_path):
    out = run_example(
        "collect_and_train.py",
        *"--agent scripted --tasks 0-2 --id-per-task 1 --ood-per-type 1 "
        "--types background,language --camera-size 128 --components 4 --out run".split(),
        cwd=tmp_path,
    )
    assert "OOD detection ROC-AUC" in out and "failure risk at step 60" in out
    assert (tmp_path / "run" / "bundle" / "manifest.json").is_file()
    assert re.search(r"episode: OOD score \d\.\d{3} \(\w+\), (success|failure) after \d+", out)


def test_evaluate_with_risk(tmp_path):
    out = run_example(
        "evaluate_with_risk.py",
        *"--episodes 1 --shift camera --level 3 --max-steps 25 --every 10".split(),
        cwd=tmp_path,
    )
    assert re.search(r"OOD score \d\.\d{3}, predicted type \w+, gate (open|closed)", out)
    assert re.search(r"step  10  failure_risk (\d\.\d{3}|nan)", out)
    assert re.search(r"-> (success|failure|stopped by the alarm) after \d+ actions", out)
