"""Small on-disk rollout stores for the ``vlascope train`` / ``evaluate`` tests.

Real stores, written by the store's own writer, from the scoring core's synthetic
generator; plus the kinds of bad file the commands must survive.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import h5py

from vlascope_gym.data import RolloutWriter
from vlascope_gym.scoring import Rollout, make_synthetic_rollouts

# 3 tasks: the fewest that leave-one-task-out with training-side types allows.
SMALL = dict(n_tasks=3, n_id=6, n_ood=3, d_model=16, d_h=32, budget=120, seed=0, shift_strength=2.0)
N_COMPONENTS = 4


def small_rollouts(**overrides) -> list[Rollout]:
    return make_synthetic_rollouts(**{**SMALL, **overrides}).materialize()


def write_store(path: Path, rollouts) -> Path:
    writer = RolloutWriter(path, agent={"name": "synthetic"})
    for r in rollouts:
        writer.write(r)
    return path


def add_other_dimension_file(store: Path, tmp: Path) -> Path:
    """A valid rollout file of another store (``d_h`` 48 instead of 32), copied in."""
    r = small_rollouts(d_h=48, n_tasks=1, n_id=1, n_ood=0)[0]
    r = dataclasses.replace(r, rollout_id="t00-id-wide")
    other = write_store(tmp / "wide-store", [r])
    target = store / "t00-id-wide.h5"
    target.write_bytes((other / "t00-id-wide.h5").read_bytes())
    return target


def add_garbage_file(store: Path) -> Path:
    target = store / "t01-id-garbage.h5"
    target.write_bytes(b"not an HDF5 file at all" * 10)
    return target


def damage_representations(file: Path) -> None:
    """Flip bytes inside the stored representations: the file still opens and validates,
    the checksum fails only when the array is read."""
    with h5py.File(file, "r") as f:
        offset = f["representations"].id.get_chunk_info(0).byte_offset
    with open(file, "r+b") as f:
        f.seek(offset + 64)
        data = bytearray(f.read(16))
        f.seek(offset + 64)
        f.write(bytes(b ^ 0xFF for b in data))


def all_succeed(rollouts: list[Rollout]) -> list[Rollout]:
    return [dataclasses.replace(r, success=True) for r in rollouts]


def only_task(rollouts: list[Rollout], task: int) -> list[Rollout]:
    return [r for r in rollouts if r.task_id == task]


def run_cli(argv: list[str], capsys) -> tuple[int, str, str]:
    from vlascope_gym.cli import main

    rc = main(argv)
    out = capsys.readouterr()
    return rc, out.out, out.err


def first_shifted_file(store: Path) -> Path:
    return sorted(p for p in store.glob("*.h5") if "-id-" not in p.name)[0]
