"""`vlascope collect`: protocol and ids, shards, resume without duplicates, a real kill -9,
and the same store whatever the worker count (oracle agent, built-in scene, small settings)."""

from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import time
from collections import Counter

import numpy as np
import pytest

from vlascope_gym.cli import main as vlascope
from vlascope_gym.commands.options import parse_shard, parse_tasks, parse_types
from vlascope_gym.data import RolloutDataset, StoreMismatchError
from vlascope_gym.perturb import ShiftSampler
from vlascope_gym.runs.collection import AGENTS, check_shard, collect, rollout_id, shard_specs
from vlascope_gym.taxonomy import CATEGORIES

# A small protocol: 1 task x (2 in-distribution + camera + layout), 10-action budget, 32 px.
SMALL = (
    "--agent oracle --tasks 1 --id-per-task 2 --ood-per-type 1 --types camera,layout "
    "--camera-size 32 --max-steps 10 --seed 3"
).split()
SMALL_PROTOCOL = ShiftSampler(
    [1], id_per_task=2, ood_per_type=1, seed=3, types=("camera", "layout")
)


def files(store):
    """rollout file name -> (inode, mtime_ns): a rewritten file gets a new inode."""
    return {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in store.glob("*.h5")}


# -- the protocol as rollout ids ---------------------------------------------------------------


def test_rollout_ids_are_unique_valid_and_stable():
    protocol = ShiftSampler(range(10), id_per_task=50, ood_per_type=20, seed=0)
    ids = [rollout_id(s) for s in protocol]
    assert len(set(ids)) == len(ids) == 1900
    again = [rollout_id(s) for s in ShiftSampler(range(10), 50, 20, seed=0)]
    assert ids == again
    spec = protocol[60]
    assert ids[60] == (f"t00-{spec.type}-L{spec.level}-i{spec.init_state_id:02d}-s{spec.seed:010d}")
    assert Counter(i.split("-")[1] for i in ids) == protocol.counts()


def test_shards_partition_the_protocol():
    specs = ShiftSampler(range(10), id_per_task=10, ood_per_type=4, seed=1).specs
    shards = [shard_specs(specs, (i, 3)) for i in (1, 2, 3)]
    ids = [rollout_id(s) for shard in shards for s in shard]
    assert sorted(ids) == sorted(rollout_id(s) for s in specs)  # every episode, once
    assert max(map(len, shards)) - min(map(len, shards)) <= 1
    for shard in shards:  # each share has every task and category
        assert {s.task_id for s in shard} == set(range(10))
        assert {s.type for s in shard} == set(CATEGORIES)
    assert shard_specs(specs, (2, 3)) == shards[1]  # deterministic
    assert shard_specs(specs, (1, 1)) == list(specs)


@pytest.mark.parametrize(
    ("parse", "text", "expected"),
    [
        (parse_tasks, "0-9", list(range(10))),
        (parse_tasks, "0-2,7, 5", [0, 1, 2, 5, 7]),
        (parse_shard, "2/4", (2, 4)),
        (parse_types, "light,camera", ("camera", "light")),
        (parse_types, "all", CATEGORIES[1:]),
    ],
)
def test_argument_parsing(parse, text, expected):
    assert parse(text) == expected


@pytest.mark.parametrize(
    ("parse", "text", "match"),
    [
        (parse_tasks, "0-12", r"task ids must be in 0-9 .* '0-12' has 10, 11, 12$"),
        (parse_tasks, "0-99", r"has 10, 11, 12, \.\.\. \(90 in all\)$"),
        (parse_tasks, "5-2", "ranges like 0-9"),
        (parse_tasks, "one", "ranges like 0-9"),
        (parse_shard, "0/4", "1 <= I <= N"),
        (parse_shard, "5/4", "1 <= I <= N"),
        (parse_types, "camera,fog", "comma-separated list of background"),
    ],
)
def test_bad_arguments(parse, text, match):
    with pytest.raises(argparse.ArgumentTypeError, match=match):
        parse(text)


def test_usage_errors_come_before_any_work(tmp_path, capsys):
    from vlascope_gym.cli import main

    for argv, message in [
        (["--agent", "openvla"], "--agent openvla needs --checkpoint PATH"),
        (["--agent", "oracle", "--checkpoint", str(tmp_path)], "--checkpoint is for --agent"),
        (["--tasks", "0-99"], "task ids must be in 0-9"),
    ]:
        with pytest.raises(SystemExit) as exit_info:
            main(["collect", *argv, "--out", str(tmp_path / "store")])
        out, err = capsys.readouterr()
        assert exit_info.value.code == 2 and out == ""  # nothing printed before the error
        assert err.splitlines()[-1].startswith("vlascope collect: error: ") and message in err
    assert not (tmp_path / "store").exists()


def test_the_command_offers_every_registered_agent(capsys):
    from vlascope_gym import agents

    assert AGENTS == agents.available() == ("scripted", "oracle", "openvla")
    with pytest.raises(SystemExit):
        vlascope(["collect", "--agent", "no-such-agent"])
    err = capsys.readouterr().err
    assert "invalid choice: 'no-such-agent'" in err
    assert all(f"'{name}'" in err for name in agents.available())


def test_bad_collect_calls(tmp_path):
    with pytest.raises(ValueError, match="1 <= I <= N"):
        check_shard((3, 2))
    with pytest.raises(ValueError, match="needs a checkpoint"):
        collect(SMALL_PROTOCOL, tmp_path, agent="openvla")
    with pytest.raises(ValueError, match="workers must be"):
        collect(SMALL_PROTOCOL, tmp_path, agent="oracle", workers=0)
    assert not any(tmp_path.iterdir())  # nothing was written


# -- collecting -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The small protocol collected in two runs of one worker: the second resumes the first."""
    store = tmp_path_factory.mktemp("reference") / "store"
    first = vlascope(["collect", *SMALL, "--out", str(store), "--limit", "2"])
    after_first = files(store)
    second = vlascope(["collect", *SMALL, "--out", str(store)])
    return store, first, after_first, second


def test_collect_records_the_protocol(reference):
    store, _, _, second = reference
    assert second == 0
    ds = RolloutDataset(store, strict=True, verify_data=True)
    expected = {rollout_id(s): s for s in SMALL_PROTOCOL}
    assert sorted(ds.rollout_ids) == sorted(expected)
    for r in ds:
        spec = expected[r.rollout_id]
        assert (r.task_id, r.category, r.level) == (spec.task_id, spec.type, spec.level)
        assert (r.init_state_id, r.seed) == (spec.init_state_id, spec.seed)
        assert r.shift["type"] == spec.type and 1 <= r.T <= 10
        assert r.z0.shape == (6,) and r.representations.shape == (r.T, 11)  # the oracle's
    m = ds.manifest
    assert m.agent == {"name": "oracle", "version": 2, "config": {"gain": 40.0}}
    assert m.env["kwargs"] == {"camera_size": 32, "max_steps": 10, "visual_quality": "fast"}
    assert m.shifts["seed"] == 3 and m.shifts["protocol"] == "ShiftSampler"


def test_resume_completes_without_duplicates_or_rewrites(reference, capsys):
    store, first, after_first, _ = reference
    assert first == 1  # stopped by --limit: incomplete, says so
    assert len(after_first) == 2
    now = files(store)
    assert len(now) == len(SMALL_PROTOCOL)
    assert {k: now[k] for k in after_first} == after_first  # the first run's files untouched
    # A third run has nothing to do and reports the set complete.
    assert vlascope(["collect", *SMALL, "--out", str(store)]) == 0
    out = capsys.readouterr()
    assert "4 already stored, 0 recorded now, 0 left" in out.out
    assert "| camera | 1 / 1 |" in out.out and "(complete)" in out.out
    assert files(store) == now


def test_progress_bar_and_a_store_of_another_kind(tmp_path, reference, capsys):
    store = reference[0]
    code = vlascope(["collect", *SMALL[:-1], "4", "--out", str(store)])
    assert code == 2
    assert "disagrees with this writer on shifts" in capsys.readouterr().out
    with pytest.raises(StoreMismatchError, match="camera_size"):
        collect(SMALL_PROTOCOL, store, agent="oracle", camera_size=64, max_steps=10)
    fresh = tmp_path / "fresh"
    assert vlascope(["collect", *SMALL, "--out", str(fresh), "--limit", "1"]) == 1
    bar = capsys.readouterr().err
    assert "rollouts" in bar and "1/4" in bar and "success=" in bar and "<" in bar  # ETA


def test_kill_9_then_resume_with_other_workers_gives_the_same_store(reference, tmp_path):
    """A real collection with 2 worker processes, killed (SIGKILL, the whole process group)
    once rollouts are landing, then resumed with 1 worker: every finished file stays valid,
    the set completes with no duplicates, and it equals the reference store collected
    in-process."""
    store = tmp_path / "store"
    cmd = [sys.executable, "-m", "vlascope_gym.cli", "collect", *SMALL, "--out", str(store),
           "--workers", "2"]  # fmt: skip
    log = tmp_path / "progress.txt"
    with open(log, "w") as err:
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, start_new_session=True)
    try:  # kill once the progress bar says a rollout is done (it moves per episode)
        deadline = time.monotonic() + 300
        while not re.search(r"rollouts: +\d+%.*\b[1-3]/4\b", log.read_text()):
            assert proc.poll() is None, f"the collection ended early:\n{log.read_text()}"
            assert time.monotonic() < deadline, "no rollout reported in 300 s"
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    survived = files(store)
    assert 1 <= len(survived) < len(SMALL_PROTOCOL), "killed too late to test a resume"
    RolloutDataset(store, strict=True, verify_data=True)  # every finished file is whole

    assert vlascope(["collect", *SMALL, "--out", str(store), "--workers", "1"]) == 0
    now = files(store)
    assert sorted(now) == sorted(f"{rollout_id(s)}.h5" for s in SMALL_PROTOCOL)
    assert {k: now[k] for k in survived} == survived
    ours = {r.rollout_id: r for r in RolloutDataset(store, strict=True)}
    ref = {r.rollout_id: r for r in RolloutDataset(reference[0], strict=True)}
    assert ours.keys() == ref.keys()
    for rid, r in ref.items():
        o = ours[rid]
        assert (o.success, o.T, o.instruction) == (r.success, r.T, r.instruction)
        for name in ("z0", "commands", "actions", "representations"):
            np.testing.assert_array_equal(getattr(o, name), getattr(r, name), err_msg=rid)


def test_the_old_collection_path_still_works_with_a_deprecation_warning():
    import vlascope_gym.data.collection as old
    from vlascope_gym import runs

    with pytest.warns(DeprecationWarning, match="moved to vlascope_gym.runs.collection.collect"):
        assert old.collect is runs.collect
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        old.nope  # noqa: B018
