"""The rollout store: round trip, lazy loading, validation, atomicity under kill -9."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest

from vlascope_gym.atomic import is_partial, partial_name
from vlascope_gym.data import (
    MANIFEST_NAME,
    InvalidRolloutFile,
    RolloutDataset,
    RolloutWriter,
    SkippedRolloutWarning,
    StoreMismatchError,
    list_rollout_ids,
    remove_partial_files,
)
from vlascope_gym.data import dataset as dataset_module
from vlascope_gym.scoring import Rollout

D_Z0, D_H = 12, 20


def make_rollout(i: int, *, T: int = 6, d_h: int = D_H, d_z0: int = D_Z0, **kw) -> Rollout:  # noqa: N803
    rng = np.random.default_rng(i)
    fields = dict(
        rollout_id=f"r{i:04d}",
        task_id=i % 3,
        category=("id", "camera", "language")[i % 3],
        instruction=f"pick up the black bowl {i}",
        z0=rng.standard_normal(d_z0).astype(np.float32),
        commands=rng.uniform(-1, 1, (T, 7)).astype(np.float32),
        representations=rng.standard_normal((T, d_h)).astype(np.float32),
        success=bool(i % 2),
        shift={"type": ("id", "camera", "language")[i % 3]},
        actions=rng.uniform(-1, 1, (T, 7)).astype(np.float32),
    )
    if fields["category"] != "id":
        fields.update(level=1 + i % 5, init_state_id=i, seed=100 + i)
        fields["shift"] = {
            "type": fields["category"],
            "level": fields["level"],
            "params": {"yaw_deg": np.float32(2.5), "offset": np.arange(3), "nested": {"k": [1, 2]}},
        }
        fields["original_instruction"] = "pick up the black bowl"
    fields.update(kw)
    return Rollout(**fields)


def write_store(path: Path, n: int, **writer_kw) -> RolloutWriter:
    writer = RolloutWriter(path, agent={"name": "tiny"}, env={"id": "test"}, **writer_kw)
    for i in range(n):
        writer.write(make_rollout(i))
    return writer


# ---------------------------------------------------------------- round trip


def test_every_field_round_trips(tmp_path):
    writer = RolloutWriter(
        tmp_path, frame_source="agentview_image", jpeg_quality=95,
        agent={"name": "tiny", "d_h": D_H}, env={"id": "test", "camera_size": 16},
        shifts={"per_type": 2},
    )  # fmt: skip
    originals = [make_rollout(i) for i in range(4)]
    # Smooth images, so that JPEG's loss is small and measurable.
    yy, xx = np.mgrid[0:16, 0:24]
    frames = [
        np.stack([(xx * 10 + t) % 256, (yy * 12) % 256, np.full_like(xx, 40 * t % 256)], -1).astype(
            np.uint8
        )
        for t in range(originals[1].T + 1)
    ]
    for r in originals:
        writer.write(r, frames=frames if r.rollout_id == "r0001" else None)
    ds = RolloutDataset(tmp_path)
    assert len(ds) == 4 and ds.rollout_ids == [r.rollout_id for r in originals]
    for orig, back in zip(originals, ds, strict=True):
        assert back.rollout_id == orig.rollout_id and back.task_id == orig.task_id
        assert back.category == orig.category and back.level == orig.level
        assert back.success == orig.success and back.T == orig.T
        assert back.instruction == orig.instruction
        assert back.original_instruction == orig.original_instruction
        assert back.init_state_id == orig.init_state_id and back.seed == orig.seed
        assert back.z0.dtype == np.float32 and np.array_equal(back.z0, orig.z0)
        assert back.commands.dtype == np.float32 and np.array_equal(back.commands, orig.commands)
        assert back.actions.dtype == np.float32 and np.array_equal(back.actions, orig.actions)
        assert back.representations.dtype == np.float16
        np.testing.assert_array_equal(back.representations, orig.representations.astype(np.float16))
        assert back.shift == json.loads(json.dumps(_plain(orig.shift)))
    assert ds[2].shift["params"] == {"yaw_deg": 2.5, "offset": [0, 1, 2], "nested": {"k": [1, 2]}}
    back = ds.frames(1)
    assert back.shape == (len(frames), 16, 24, 3) and back.dtype == np.uint8
    assert np.abs(back.astype(int) - np.stack(frames)).mean() < 3.0
    # R and B differ per frame: a channel swap or a reordering would fail here.
    assert np.abs(back[:, :, :, 2].mean(axis=(1, 2)) - [f[..., 2].mean() for f in frames]).max() < 3
    with pytest.raises(InvalidRolloutFile, match="r0000.h5: has no frames"):
        ds.frames(0)
    manifest = json.loads((tmp_path / MANIFEST_NAME).read_text())
    assert manifest["format_version"] == 1
    assert manifest["dimensions"] == {"z0": D_Z0, "representation": D_H, "command": 7, "action": 7}
    assert manifest["representation_dtype"] == "float16"
    assert manifest["frames"] == {"source": "agentview_image", "jpeg_quality": 95}
    assert manifest["agent"] == {"name": "tiny", "d_h": D_H}
    assert manifest["env"]["camera_size"] == 16 and manifest["shifts"] == {"per_type": 2}


def _plain(shift):
    from vlascope_gym.data.jsonable import to_jsonable

    return to_jsonable(shift)


def test_float32_store_and_cast_on_load(tmp_path):
    RolloutWriter(tmp_path, representation_dtype="float32").write(make_rollout(0))
    orig = make_rollout(0)
    back = RolloutDataset(tmp_path)[0]
    assert back.representations.dtype == np.float32
    assert np.array_equal(back.representations, orig.representations)
    half = tmp_path / "half"
    RolloutWriter(half).write(orig)
    assert RolloutDataset(half, representation_dtype=np.float32)[0].representations.dtype == (
        np.float32
    )


def test_rollout_without_optional_fields(tmp_path):
    r = make_rollout(0, actions=None, shift={})
    RolloutWriter(tmp_path).write(r)
    back = RolloutDataset(tmp_path)[0]
    assert back.actions is None and back.shift == {} and back.level is None and back.seed is None


# ---------------------------------------------------------------- lazy access and metadata


def test_metadata_without_loading_arrays_and_lazy_items(tmp_path, monkeypatch):
    write_store(tmp_path, 9)
    loads = []
    real = dataset_module.read_rollout
    monkeypatch.setattr(
        dataset_module, "read_rollout", lambda p, *a, **k: loads.append(p) or real(p, *a, **k)
    )
    ds = RolloutDataset(tmp_path)
    assert list(ds.task_ids) == [i % 3 for i in range(9)]
    assert list(ds.categories) == [("id", "camera", "language")[i % 3] for i in range(9)]
    assert list(ds.successes) == [bool(i % 2) for i in range(9)]
    assert list(ds.lengths) == [6] * 9
    assert loads == []  # metadata came from attributes only
    held_out = ds.select(ds.task_ids == 1)
    assert held_out.rollout_ids == ["r0001", "r0004", "r0007"] and loads == []
    assert ds[1:3].rollout_ids == ["r0001", "r0002"]
    assert ds.select([8, 0]).rollout_ids == ["r0008", "r0000"]
    r = held_out[1]
    assert r.rollout_id == "r0004" and [p.name for p in loads] == ["r0004.h5"]
    it = iter(ds)
    next(it)
    assert len(loads) == 2  # iteration loads one file per item
    with pytest.raises(IndexError):
        ds[9]
    with pytest.raises(TypeError, match="select"):
        ds[np.array([1, 2])]
    with pytest.raises(ValueError, match=r"shape \(9,\)"):
        ds.select(np.ones(3, dtype=bool))


def test_paper_scale_store_stays_out_of_memory(tmp_path):
    """A dataset object holds metadata only, whatever the size of the representations."""
    import pickle

    writer = RolloutWriter(tmp_path)
    for i in range(3):
        writer.write(make_rollout(i, T=220, d_h=4096, d_z0=8192))
    ds = RolloutDataset(tmp_path)
    assert sum(p.stat().st_size for p in tmp_path.glob("*.h5")) > 3 * 220 * 4096 * 2
    assert len(pickle.dumps(ds)) < 10_000
    assert ds[2].representations.shape == (220, 4096)


def test_list_rollout_ids(tmp_path):
    assert list_rollout_ids(tmp_path / "missing") == []
    assert list_rollout_ids(tmp_path) == []
    write_store(tmp_path, 3)
    (tmp_path / "r0001.h5").write_bytes(b"garbage")
    with pytest.warns(SkippedRolloutWarning, match="r0001.h5"):
        assert list_rollout_ids(tmp_path) == ["r0000", "r0002"]


# ---------------------------------------------------------------- validation


def corrupt(path: Path, how: str) -> None:
    if how == "truncated":
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    elif how == "garbage":
        path.write_bytes(os.urandom(2000))
    elif how == "empty":
        path.write_bytes(b"")
    else:
        with h5py.File(path, "r+") as f:
            meta = json.loads(f.attrs["meta"])
            if how == "no_commands":
                del f["commands"]
            elif how == "bad_category":
                meta["category"] = "weather"
            elif how == "wrong_T":
                meta["T"] = 99
            elif how == "bool_task":
                meta["task_id"] = True
            elif how == "not_a_rollout":
                meta["format"] = "something else"
            elif how == "no_meta":
                del f.attrs["meta"]
            if how != "no_meta":
                f.attrs["meta"] = json.dumps(meta)


@pytest.mark.parametrize(
    ("how", "reason"),
    [
        ("truncated", "not a readable HDF5 file"),
        ("garbage", "not a readable HDF5 file"),
        ("empty", "not a readable HDF5 file"),
        ("no_commands", "missing dataset 'commands'"),
        ("bad_category", "category 'weather' is not one of"),
        ("wrong_T", r"shape \(6, 7\), expected \(99, 7\)"),
        ("not_a_rollout", "not a vlascope rollout file"),
        ("no_meta", "not a vlascope rollout file"),
        ("bool_task", "metadata 'task_id' must be int, got True"),
    ],
)
def test_invalid_file_is_named_skipped_or_raised(tmp_path, how, reason):
    write_store(tmp_path, 4)
    corrupt(tmp_path / "r0002.h5", how)
    with pytest.warns(SkippedRolloutWarning, match=rf"r0002\.h5: .*{reason}"):
        ds = RolloutDataset(tmp_path)
    assert ds.rollout_ids == ["r0000", "r0001", "r0003"]
    assert [b.path.name for b in ds.skipped] == ["r0002.h5"]
    assert all(r.T == 6 for r in ds)  # the rest still load
    with pytest.raises(InvalidRolloutFile, match=rf"r0002\.h5: .*{reason}") as err:
        RolloutDataset(tmp_path, strict=True)
    assert err.value.path == tmp_path / "r0002.h5"


def test_damaged_array_bytes_caught_by_checksum(tmp_path):
    write_store(tmp_path, 2)
    path = tmp_path / "r0001.h5"
    with h5py.File(path, "r") as f:
        offset = f["representations"].id.get_chunk_info(0).byte_offset
    data = bytearray(path.read_bytes())
    data[offset + 10] ^= 0xFF  # one flipped byte inside the representations
    path.write_bytes(bytes(data))
    ds = RolloutDataset(tmp_path)  # structure is intact: the header check passes
    assert len(ds) == 2
    with pytest.raises(
        InvalidRolloutFile, match=r"r0001\.h5: dataset 'representations' is damaged"
    ):
        ds[1]
    with pytest.warns(SkippedRolloutWarning, match="r0001.h5.*damaged"):
        assert RolloutDataset(tmp_path, verify_data=True).rollout_ids == ["r0000"]


def test_dimension_mismatch_reported_by_file(tmp_path):
    write_store(tmp_path, 3)
    other = tmp_path / "other"
    RolloutWriter(other).write(make_rollout(5, d_h=D_H + 4))
    os.replace(other / "r0005.h5", tmp_path / "r0005.h5")
    with pytest.warns(SkippedRolloutWarning, match=rf"r0005\.h5: representations have d_h = "
                      rf"{D_H + 4}, dataset.json says {D_H}"):  # fmt: skip
        ds = RolloutDataset(tmp_path)
    assert len(ds) == 3
    # The writer refuses to create such a file in the first place, and writes nothing.
    with pytest.raises(StoreMismatchError, match=r"rollout r0009: representations have d_h"):
        RolloutWriter(tmp_path).write(make_rollout(9, d_h=D_H + 1))
    with pytest.raises(StoreMismatchError, match=rf"z0 has shape \(3,\).*\({D_Z0},\)"):
        RolloutWriter(tmp_path).write(make_rollout(9, d_z0=3))
    assert not (tmp_path / "r0009.h5").exists()


def test_manifest_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="dataset.json"):
        RolloutDataset(tmp_path)
    write_store(tmp_path, 1)
    m = json.loads((tmp_path / MANIFEST_NAME).read_text())
    m["format_version"] = 99
    (tmp_path / MANIFEST_NAME).write_text(json.dumps(m))
    with pytest.raises(ValueError, match="format_version 99 .* newer"):
        RolloutDataset(tmp_path)
    (tmp_path / MANIFEST_NAME).write_text("{not json")
    with pytest.raises(ValueError, match="dataset.json: not valid JSON"):
        RolloutDataset(tmp_path)


def test_writer_checks_settings_against_existing_store(tmp_path):
    write_store(tmp_path, 1)
    with pytest.raises(StoreMismatchError, match="agent: the store has {'name': 'tiny'}"):
        RolloutWriter(tmp_path, agent={"name": "openvla"})
    with pytest.raises(StoreMismatchError, match="representation_dtype"):
        RolloutWriter(tmp_path, representation_dtype="float32")
    RolloutWriter(tmp_path, agent={"name": "tiny"}).write(make_rollout(1))  # same settings: ok
    assert list_rollout_ids(tmp_path) == ["r0000", "r0001"]


def test_two_writers_creating_one_store(tmp_path):
    """Workers that start together: the first write creates dataset.json, the others adopt it."""
    a = RolloutWriter(tmp_path, agent={"name": "tiny"})
    b = RolloutWriter(tmp_path, agent={"name": "tiny"})
    odd = RolloutWriter(tmp_path, agent={"name": "other"})
    b.write(make_rollout(1))
    assert not a.contains("r0000") and a.contains("r0001")  # a has adopted b's store
    a.write(make_rollout(0))
    with pytest.raises(StoreMismatchError, match="agent: the store has {'name': 'tiny'}"):
        odd.write(make_rollout(2))
    assert RolloutDataset(tmp_path, strict=True).rollout_ids == ["r0000", "r0001"]


def test_writer_rejects_bad_input_and_keeps_files(tmp_path):
    writer = write_store(tmp_path, 2)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    with pytest.raises(FileExistsError, match="r0001.h5 already holds rollout 'r0001'"):
        writer.write(make_rollout(1, success=False))
    with pytest.raises(ValueError, match="rollout_id 'a/b' cannot name a file"):
        writer.write(make_rollout(3, rollout_id="a/b"))
    with pytest.raises(ValueError, match="rollout r0003: level must be 1-5"):
        writer.write(make_rollout(3, level=7))
    big = make_rollout(3)
    big.representations[0, 0] = 1e6
    with pytest.raises(ValueError, match="overflow float16.*representation_dtype='float32'"):
        writer.write(big)
    with pytest.raises(ValueError, match="no frame_source"):
        writer.write(make_rollout(3), frames=[np.zeros((4, 4, 3), np.uint8)] * 7)
    with pytest.raises(TypeError, match="scoring.Rollout"):
        writer.write({"rollout_id": "x"})
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before
    with pytest.raises(ValueError, match="representation_dtype must be one of float16, float32"):
        RolloutWriter(tmp_path / "x", representation_dtype="int8")
    with pytest.raises(ValueError, match="jpeg_quality must be in 1..100"):
        RolloutWriter(tmp_path / "x", jpeg_quality=0)
    framed = RolloutWriter(tmp_path / "f", frame_source="agentview_image")
    with pytest.raises(ValueError, match=r"got 3 frames, expected T \+ 1 = 7"):
        framed.write(make_rollout(0), frames=[np.zeros((4, 4, 3), np.uint8)] * 3)
    # overwrite=True replaces; an invalid file is replaced with a warning.
    RolloutWriter(tmp_path, overwrite=True).write(make_rollout(1, success=False))
    assert RolloutDataset(tmp_path)[1].success is False
    (tmp_path / "r0000.h5").write_bytes(b"junk")
    with pytest.warns(UserWarning, match="replacing invalid rollout file .*r0000.h5"):
        writer.write(make_rollout(0))
    assert RolloutDataset(tmp_path, strict=True).rollout_ids == ["r0000", "r0001"]


def test_partial_files_are_never_rollouts(tmp_path):
    write_store(tmp_path, 2)
    stale = partial_name(tmp_path / "r0005.h5")
    stale.write_bytes((tmp_path / "r0000.h5").read_bytes())  # even a complete-looking one
    (tmp_path / ".hidden.h5").write_bytes(b"")
    assert is_partial(stale)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert RolloutDataset(tmp_path).rollout_ids == ["r0000", "r0001"]
    assert remove_partial_files(tmp_path) == []  # too recent: might be in flight
    old = time.time() - 7200
    os.utime(stale, (old, old))
    assert remove_partial_files(tmp_path) == [stale] and not stale.exists()


# ---------------------------------------------------------------- kill -9

_CHILD = textwrap.dedent(
    """
    import sys
    import numpy as np
    from vlascope_gym.data import RolloutWriter, list_rollout_ids
    from vlascope_gym.scoring import Rollout

    out = sys.argv[1]
    done = set(list_rollout_ids(out))  # resume as the collector does
    writer = RolloutWriter(out, frame_source="agentview_image")
    frames = [np.full((16, 16, 3), t, np.uint8) for t in range(41)]
    print("ready", flush=True)
    for i in range(100000):
        if f"k{i:06d}" in done:
            continue
        rng = np.random.default_rng(i)
        T = 40
        r = Rollout(
            rollout_id=f"k{i:06d}", task_id=i % 10, category="id", instruction="x",
            z0=np.full(64, i, np.float32), commands=np.full((T, 7), i % 100, np.float32),
            representations=np.full((T, 2048), i % 1000, np.float32), success=bool(i % 2),
            seed=i, actions=rng.random((T, 7)),
        )
        writer.write(r, frames=frames)
        print(i, flush=True)
    """
)


def test_kill_9_leaves_only_complete_rollouts(tmp_path):
    """SIGKILL a resuming writer at random moments; every accepted file is complete and valid."""
    rng = np.random.default_rng(0)
    kills, kills_mid_write, partial_before = 0, 0, set()
    # Go on until two kills landed inside a write (a temporary file is left), so that the
    # case that matters is always exercised.
    while kills < 6 or (kills_mid_write < 2 and kills < 20):
        kills += 1
        proc = subprocess.Popen(
            [sys.executable, "-c", _CHILD, str(tmp_path)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        ready = proc.stdout.readline()  # wait until it is writing (imports take a while)
        assert ready == "ready\n", proc.stderr.read()
        # Let it finish a rollout, then kill it: every other time at a random moment of one
        # rollout's duration (timed now, on this machine as loaded as it is), otherwise as
        # soon as a new temporary file shows, aiming inside a write however short it is.
        first = proc.stdout.readline()
        start = time.perf_counter()
        second = proc.stdout.readline()
        if kills % 2:
            time.sleep(rng.uniform(0.0, time.perf_counter() - start))
        else:
            deadline = time.perf_counter() + 5.0
            while time.perf_counter() < deadline and not any(
                is_partial(p) and p not in partial_before for p in tmp_path.iterdir()
            ):
                pass
        os.kill(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        assert proc.returncode == -signal.SIGKILL, err
        reported = {f"k{int(x):06d}" for x in (first + second + out).split()}
        partial = {p for p in tmp_path.iterdir() if is_partial(p)}
        kills_mid_write += bool(partial - partial_before)  # this kill left a temporary file
        partial_before = partial
        ids = list_rollout_ids(tmp_path)
        # Everything the child reported is there, and the ids have no gap: a rollout killed
        # mid-write is absent (never half-present) and the next run writes it again.
        assert reported <= set(ids)
        assert ids == [f"k{i:06d}" for i in range(len(ids))]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no file may be skipped as invalid
        ds = RolloutDataset(tmp_path, strict=True, verify_data=True)
    assert len(ds) >= 1
    for r in ds:
        i = int(r.rollout_id[1:])
        assert r.T == 40 and r.seed == i and r.success == bool(i % 2)
        assert np.all(r.representations == np.float16(i % 1000)) and np.all(r.z0 == i)
        assert np.all(r.commands == i % 100)
        expected = np.random.default_rng(i).random((40, 7)).astype(np.float32)
        assert np.array_equal(r.actions, expected)
    assert ds.frames(len(ds) - 1).shape == (41, 16, 16, 3)
    # Whatever the kills left behind is a hidden temporary, which no reader lists.
    assert all(is_partial(p) for p in tmp_path.iterdir() if p.name.startswith("."))
    assert kills_mid_write >= 1, f"none of {kills} kills landed inside a write"
    print(f"{len(ds)} rollouts, {kills} kills, {kills_mid_write} inside a write")


def test_docstring_examples_run():
    import doctest

    from vlascope_gym.data import dataset, writer

    for module in (writer, dataset):
        result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
        assert result.failed == 0, module.__name__
    assert doctest.testmod(writer).attempted > 0


def test_jsonable_conversions():
    from vlascope_gym.data.jsonable import dumps, to_jsonable

    value = {
        1: np.float32(0.5), "nan": float("nan"), "inf": -np.inf, "t": (1, np.int64(2)),
        "s": {3, 1}, "p": Path("a/b"), "o": object(), "b": np.bool_(True), "cls": Path,
    }  # fmt: skip
    assert to_jsonable(value) == {
        "1": 0.5, "nan": "nan", "inf": "-inf", "t": [1, 2], "s": [1, 3], "p": "a/b",
        "o": {"class": "builtins.object"}, "b": True, "cls": "pathlib.Path",
    }  # fmt: skip
    assert json.loads(dumps(value))["inf"] == "-inf"  # strict JSON: no NaN/Infinity literals
