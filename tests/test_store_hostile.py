"""Hostile rollout files and interrupted writes: the store and the CLI (issue 14, 7-11).

Real stores written by the store's own writer, then edited with h5py the way a careless
tool or a hostile user would.
"""

from __future__ import annotations

import dataclasses
import json
import os
import warnings

import h5py
import numpy as np
import pytest
from store_builders import N_COMPONENTS, first_shifted_file, run_cli, small_rollouts, write_store
from test_recorder import PointReach, TinyAgent

from vlascope_gym.data import InvalidRolloutFile, RolloutDataset, RolloutWriter, list_rollout_ids
from vlascope_gym.wrappers.recorder import RolloutRecorder


@pytest.fixture(scope="module")
def rollouts():
    return small_rollouts()


@pytest.fixture
def store(rollouts, tmp_path):
    return write_store(tmp_path / "store", rollouts)


def put_nan(file, step=20, element=3):
    """Edit a stored representation in place (h5py recomputes the chunk's checksum)."""
    with h5py.File(file, "r+") as f:
        f["representations"][step - 1, element] = np.nan


# -- item 8: a non-finite rollout is skipped, not fatal; and never written -----------------


def test_a_rollout_with_nan_representations_is_an_invalid_file(store):
    bad = first_shifted_file(store)
    put_nan(bad)
    ds = RolloutDataset(store)
    i = ds.rollout_ids.index(bad.stem)
    with pytest.raises(InvalidRolloutFile, match=r"representations at step 20, element 3, is nan"):
        ds[i]


def test_train_skips_a_rollout_with_nan_representations(store, tmp_path, capsys):
    bad = first_shifted_file(store)
    put_nan(bad)
    out = tmp_path / "models"
    argv = ["train", str(store), "--out", str(out), "--n-components", str(N_COMPONENTS)]
    rc, _, err = run_cli(argv, capsys)
    assert rc == 0, err
    assert f"skipping {bad.name}: representations at step 20, element 3, is nan" in err
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["training_summary"]["n_rollouts"] == len(list(store.glob("*.h5"))) - 1


def test_the_writer_refuses_non_finite_arrays(rollouts, tmp_path):
    writer = RolloutWriter(tmp_path / "s", agent={"name": "synthetic"})
    r = rollouts[0]
    for field, k in (("representations", 11), ("commands", 2), ("z0", None)):
        value = np.array(getattr(r, field), dtype=np.float64)
        if k is None:
            value[5] = np.inf
        else:
            value[k - 1, 0] = np.nan
        where = "element 5 is inf" if k is None else f"at step {k}, element 0, is nan"
        with pytest.raises(ValueError, match=f"{field} {where}; a rollout's arrays must be fini"):
            writer.write(dataclasses.replace(r, **{field: value}))
    assert list_rollout_ids(tmp_path / "s") == []
    big = np.array(r.representations, dtype=np.float64)
    big[3, 1] = 1e300  # finite in float64, inf in the store's float16
    with pytest.raises(ValueError, match="overflow"):
        writer.write(dataclasses.replace(r, representations=big))
    assert list_rollout_ids(tmp_path / "s") == []


class NanAt(TinyAgent):
    """TinyAgent whose representation turns NaN at step ``k``."""

    def __init__(self, k):
        super().__init__()
        self.bad_at, self.n = k, 0

    def reset(self):
        super().reset()
        self.n = 0

    def act(self, obs):
        step = super().act(obs)
        self.n += 1
        if self.n == self.bad_at:
            rep = np.array(step.representation)
            rep[2] = np.nan
            self.last_step = dataclasses.replace(step, representation=rep)
        return self.last_step


def test_the_recorder_refuses_a_non_finite_step_and_records_the_next_episode(tmp_path):
    agent = NanAt(4)
    env = RolloutRecorder(PointReach(), agent=agent, path=tmp_path)
    obs, _ = env.reset(seed=0, options={"rollout_id": "broken"})
    agent.reset()
    for _ in range(3):
        obs, *_ = env.step(agent.act(obs).action)
    with pytest.raises(ValueError, match=r"step 4: representation element 2 is nan.*not recorded"):
        env.step(agent.act(obs).action)
    agent.bad_at = -1
    obs, _ = env.reset(seed=0, options={"rollout_id": "fine"})
    agent.reset()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        while True:
            obs, _, term, trunc, _ = env.step(agent.act(obs).action)
            if term or trunc:
                break
    assert list_rollout_ids(tmp_path) == ["fine"]


# -- item 7: only data stored inside the file itself; checksums in the metadata -------------


def _replace(file, name, make):
    """Replace dataset ``name`` of ``file`` by ``make(f, name, shape, dtype)``."""
    with h5py.File(file, "r+") as f:
        shape, dtype = f[name].shape, f[name].dtype
        del f[name]
        make(f, name, shape, dtype)


def external_storage(source):
    def make(f, name, shape, dtype):
        n = int(np.prod(shape)) * dtype.itemsize
        f.create_dataset(name, shape, dtype, external=[(str(source), 0, n)])

    return make


def external_link(other):
    def make(f, name, shape, dtype):
        f[name] = h5py.ExternalLink(str(other), f"/{name}")

    return make


def soft_link(f, name, shape, dtype):
    f[name] = h5py.SoftLink("/actions")


def virtual(other):
    def make(f, name, shape, dtype):
        layout = h5py.VirtualLayout(shape=shape, dtype=dtype)
        layout[:] = h5py.VirtualSource(str(other), name, shape=shape)
        f.create_virtual_dataset(name, layout)

    return make


@pytest.mark.parametrize(
    ("kind", "name", "reason"),
    [
        ("external storage", "representations", "keeps its data in an external file"),
        ("external link", "representations", "'representations' is an external link"),
        ("soft link", "commands", "'commands' is a soft link"),
        ("virtual", "representations", "is a virtual dataset"),
    ],
)
def test_data_from_outside_the_file_is_refused(store, tmp_path, capsys, kind, name, reason):
    victim, other = sorted(p for p in store.glob("*.h5") if "-id-" not in p.name)[:2]
    donor = tmp_path / "donor.h5"
    donor.write_bytes(other.read_bytes())
    secret = tmp_path / "secret.bin"
    secret.write_bytes(np.random.default_rng(0).bytes(1 << 20))
    make = {
        "external storage": external_storage(secret),
        "external link": external_link(donor),
        "soft link": soft_link,
        "virtual": virtual(donor),
    }[kind]
    _replace(victim, name, make)
    with pytest.warns(UserWarning, match=f"skipping {victim}.*{reason}"):
        ds = RolloutDataset(store)
    assert victim.stem not in ds.rollout_ids and len(ds.skipped) == 1
    with pytest.raises(InvalidRolloutFile, match=reason):
        RolloutDataset(store, strict=True)
    if kind == "external storage":  # what train read as data before (exit 0)
        out = tmp_path / "models"
        argv = ["train", str(store), "--out", str(out), "--n-components", str(N_COMPONENTS)]
        rc, _, err = run_cli(argv, capsys)
        assert rc == 0 and victim.name in err and reason in err


def test_external_storage_on_a_fifo_is_refused_without_reading_it(store, tmp_path):
    import subprocess
    import sys

    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    victim = first_shifted_file(store)
    _replace(victim, "representations", external_storage(fifo))
    # In a child process: a read that blocks on the FIFO holds h5py's global lock, which
    # would hang this process too; the timeout kills the child instead.
    code = (
        "import sys\n"
        "from vlascope_gym.data import InvalidRolloutFile\n"
        "from vlascope_gym.data.manifest import load_manifest\n"
        "from vlascope_gym.data.rollout_file import read_rollout\n"
        "try:\n"
        "    read_rollout(sys.argv[1], load_manifest(sys.argv[2]))\n"
        "except InvalidRolloutFile as err:\n"
        "    print(err)\n"
    )
    try:
        done = subprocess.run(
            [sys.executable, "-c", code, str(victim), str(store)],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
    except subprocess.TimeoutExpired:
        pytest.fail("reading the rollout blocked on the FIFO")
    assert "keeps its data in an external file" in done.stdout, done.stderr


def test_an_edited_array_fails_its_checksum(store):
    victim = first_shifted_file(store)
    with h5py.File(victim, "r+") as f:  # h5py rewrites the HDF5 chunk checksum too
        meta = json.loads(f.attrs["meta"])
        assert set(meta["checksums"]) >= {"z0", "commands", "representations"}
        f["commands"][0, 0] = 0.123
    ds = RolloutDataset(store)
    with pytest.raises(InvalidRolloutFile, match="'commands' does not match its sha256"):
        ds[ds.rollout_ids.index(victim.stem)]
    with pytest.warns(UserWarning, match="does not match its sha256"):
        RolloutDataset(store, verify_data=True)


# -- item 11: two collect runs on one store -------------------------------------------------

COLLECT = (
    "collect --agent oracle --tasks 1 --id-per-task 1 --ood-per-type 0 --camera-size 32 "
    "--max-steps 10 --seed 3"
).split()


def test_a_second_collect_on_the_same_store_is_refused_at_once(tmp_path, capsys):
    import signal
    import subprocess
    import sys
    import time

    from vlascope_gym.data.store_lock import CollectLock, StoreBusyError

    store = tmp_path / "store"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\n"
         "from vlascope_gym.data.store_lock import CollectLock\n"
         f"lock = CollectLock({str(store)!r}, (1, 1))\nprint('locked', flush=True)\n"
         "time.sleep(600)"],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "locked"
        start = time.monotonic()
        rc, out, err = run_cli([*COLLECT, "--out", str(store)], capsys)
        assert rc == 2 and time.monotonic() - start < 30  # no episode was simulated
        assert f"another vlascope collect (pid {holder.pid}) is collecting" in out + err
        assert "Traceback" not in out + err
        assert list(store.glob("*.h5")) == []
        with CollectLock(store, (2, 2)):  # another shard runs beside it
            pass
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    with CollectLock(store, (1, 1)):  # a killed holder leaves nothing that blocks
        with pytest.raises(StoreBusyError, match=f"pid {os.getpid()}"):
            CollectLock(store, (1, 1))
