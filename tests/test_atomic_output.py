"""Bundles and report folders are replaced as a whole (issue 14, items 9 and 10).

At every instant ``--out`` is the old directory or the new one: an interruption at any
rename, a ``kill -9`` or a full disk leaves the old one loadable, and leaves no temporary.
"""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from store_builders import N_COMPONENTS, run_cli, small_rollouts, write_store

from vlascope_gym import atomic
from vlascope_gym.scoring import VLAScope, load, make_synthetic_rollouts

SYNTH = dict(n_tasks=3, n_id=4, n_ood=4, d_model=4, d_h=16, budget=40, seed=0)


@pytest.fixture(scope="module")
def model():
    return VLAScope(n_components=4).fit(make_synthetic_rollouts(**SYNTH))


@pytest.fixture(scope="module")
def other(model):
    """Another model: its files differ from ``model``'s, so a mix of the two is detectable."""
    return VLAScope(n_components=4, C=0.1).fit(make_synthetic_rollouts(**{**SYNTH, "seed": 1}))


def temporaries(directory):
    return sorted(p.name for p in directory.iterdir() if p.name.startswith("."))


class Killed(BaseException):
    """Stands for a SIGKILL at a system call (BaseException: no handler catches it)."""


@pytest.mark.parametrize("at", range(1, 7))
def test_an_interruption_at_any_rename_leaves_the_old_or_the_new_bundle(
    model, other, tmp_path, monkeypatch, at
):
    out = tmp_path / "models"
    model.export(out, metadata={"version": 1})
    calls = []

    def interrupted(real):
        def call(*args, **kwargs):
            calls.append(args)
            if len(calls) == at:
                raise Killed
            return real(*args, **kwargs)

        return call

    monkeypatch.setattr(os, "replace", interrupted(os.replace))
    monkeypatch.setattr(os, "rename", interrupted(os.rename))
    if hasattr(atomic, "_exchange"):
        monkeypatch.setattr(atomic, "_exchange", interrupted(atomic._exchange))
    try:
        other.export(out, metadata={"version": 2})
    except Killed:
        pass
    monkeypatch.undo()
    assert load(out).manifest["metadata"]["version"] in (1, 2)  # verified: not a mix


def test_a_non_empty_directory_that_is_not_a_bundle_is_refused(model, tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "manifest.json").write_text('{"my": "own manifest"}')
    (out / "notes.txt").write_text("keep me")
    with pytest.raises(ValueError, match="non-empty directory that does not hold a bundle"):
        model.export(out)
    assert (out / "manifest.json").read_text() == '{"my": "own manifest"}'
    assert sorted(p.name for p in out.iterdir()) == ["manifest.json", "notes.txt"]
    assert temporaries(tmp_path) == []


def test_a_re_export_replaces_the_bundle_and_keeps_a_users_own_files(model, tmp_path):
    out = tmp_path / "models"
    model.export(out, metadata={"version": 1})
    (out / "README.txt").write_text("trained on Tuesday")
    model.export(out, metadata={"version": 2})
    assert load(out).manifest["metadata"] == {"version": 2}
    assert (out / "README.txt").read_text() == "trained on Tuesday"
    assert temporaries(tmp_path) == []


CHILD = textwrap.dedent(
    """
    import sys
    from vlascope_gym.scoring import VLAScope, make_synthetic_rollouts
    model = VLAScope(n_components=4).fit(make_synthetic_rollouts(**{synth!r}))
    i = 0
    while True:
        i += 1
        model.export(sys.argv[1], metadata={{"version": i}})
    """
)


def test_kill_9_during_exports_leaves_a_loadable_bundle_and_the_next_export_cleans_up(
    model, tmp_path
):
    out = tmp_path / "models"
    script = tmp_path / "child.py"
    script.write_text(CHILD.format(synth=SYNTH))
    for delay in (0.05, 0.13, 0.31):
        child = subprocess.Popen([sys.executable, str(script), str(out)])
        try:
            deadline = time.monotonic() + 120
            while not (out / "manifest.json").exists() and time.monotonic() < deadline:
                time.sleep(0.01)
            time.sleep(delay)
        finally:
            child.send_signal(signal.SIGKILL)
            child.wait()
        load(out)  # the old bundle or the new one, never a mix
    stale = tmp_path / ".models.tmp-999999999-abcd"  # no such process
    stale.mkdir()
    model.export(out)
    assert temporaries(tmp_path) == []


def test_train_refuses_a_foreign_out_directory_before_fitting(tmp_path, capsys):
    store = write_store(tmp_path / "store", small_rollouts())
    out = tmp_path / "out"
    out.mkdir()
    (out / "manifest.json").write_text("{}")
    rc, stdout, err = run_cli(["train", str(store), "--out", str(out)], capsys)
    assert rc == 2
    assert "does not hold a bundle" in err and "Traceback" not in err
    assert "rollouts (successes)" not in stdout  # refused before reading the store
    assert (out / "manifest.json").read_text() == "{}"


def full_disk_after(n, real):
    calls = []

    def write(*args, **kwargs):
        calls.append(args)
        if len(calls) > n:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(*args, **kwargs)

    return write


def test_a_full_disk_leaves_the_old_report_and_bundle_and_says_so_in_one_line(
    tmp_path, capsys, monkeypatch
):
    store = write_store(tmp_path / "store", small_rollouts())
    report = tmp_path / "report"
    args = ["--n-components", str(N_COMPONENTS)]
    rc, _, err = run_cli(["evaluate", str(store), "--out", str(report), *args], capsys)
    assert rc == 0, err
    (report / "header.md").write_text("how the data was collected")
    before = {p.name: p.read_bytes() for p in report.iterdir()}

    monkeypatch.setattr(atomic, "atomic_write_text", full_disk_after(2, atomic.atomic_write_text))
    rc, _, err = run_cli(["evaluate", str(store), "--out", str(report), *args], capsys)
    assert rc == 2
    errors = [line for line in err.splitlines() if line.startswith("vlascope evaluate: error")]
    assert len(errors) == 1 and errors[0].startswith("vlascope evaluate: error: could not write")
    assert "No space left on device" in err and "Traceback" not in err
    assert {p.name: p.read_bytes() for p in report.iterdir()} == before
    assert temporaries(tmp_path) == []
    monkeypatch.undo()

    models = tmp_path / "models"
    rc, _, err = run_cli(["train", str(store), "--out", str(models), *args], capsys)
    assert rc == 0, err
    bundle = {p.name: p.read_bytes() for p in models.iterdir()}
    import onnx

    monkeypatch.setattr(onnx, "save_model", full_disk_after(1, onnx.save_model))
    rc, _, err = run_cli(["train", str(store), "--out", str(models), *args], capsys)
    assert rc == 2
    errors = [line for line in err.splitlines() if line.startswith("vlascope train: error")]
    assert len(errors) == 1 and errors[0].startswith("vlascope train: error: could not write")
    assert "Traceback" not in err
    assert {p.name: p.read_bytes() for p in models.iterdir()} == bundle
    assert temporaries(tmp_path) == []


def test_a_new_report_replaces_the_old_ones_files_and_keeps_the_users(tmp_path, capsys):
    store = write_store(tmp_path / "store", small_rollouts())
    report = tmp_path / "report"
    report.mkdir()
    (report / "report.md").write_text("# old\n![old figure](old_curve.png)\n")
    (report / "old_curve.png").write_bytes(b"old")
    (report / "timing.json").write_text("{}")
    (report / "header.md").write_text("mine")
    args = ["--n-components", str(N_COMPONENTS)]
    rc, _, err = run_cli(["evaluate", str(store), "--out", str(report), *args], capsys)
    assert rc == 0, err
    names = {p.name for p in report.iterdir()}
    assert "old_curve.png" not in names and (report / "header.md").read_text() == "mine"
    assert json.loads((report / "timing.json").read_text())["total"] > 0
    assert {"report.json", "report.md", "predictions.json"} <= names
