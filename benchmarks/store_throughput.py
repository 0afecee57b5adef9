"""Write and read throughput of the rollout store at paper scale (T = 220, d_h = 4096).

Each measurement is the median over ``--repeats`` runs of ``--rollouts`` rollouts, against
a baseline measured in the same run: the same bytes (float16 representations, float32 z0,
commands and actions) written as one raw file with write + fsync, and read back with
``np.fromfile``. The ratio is the store's cost over that floor.

    python benchmarks/store_throughput.py [--rollouts 20] [--repeats 5] [--frames] [--dir D]
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from vlascope_gym.data import RolloutDataset, RolloutWriter
from vlascope_gym.scoring import Rollout

T, D_H, D_Z0 = 220, 4096, 8192


def make_rollouts(n: int, seed: int = 0) -> list[Rollout]:
    rng = np.random.default_rng(seed)
    return [
        Rollout(
            rollout_id=f"r{i:05d}",
            task_id=i % 10,
            category="camera",
            instruction="pick up the black bowl between the plate and the ramekin",
            z0=rng.standard_normal(D_Z0).astype(np.float32),
            commands=rng.uniform(-1, 1, (T, 7)).astype(np.float32),
            representations=rng.standard_normal((T, D_H)).astype(np.float16),
            success=bool(i % 2),
            level=3,
            actions=rng.uniform(-1, 1, (T, 7)).astype(np.float32),
        )
        for i in range(n)
    ]


def raw_bytes(r: Rollout) -> bytes:
    return b"".join(a.tobytes() for a in (r.z0, r.commands, r.actions, r.representations))


def time_raw_write(rollouts: list[Rollout], directory: Path) -> float:
    t = time.perf_counter()
    for r in rollouts:
        fd = os.open(directory / f"{r.rollout_id}.raw", os.O_WRONLY | os.O_CREAT, 0o644)
        os.write(fd, raw_bytes(r))
        os.fsync(fd)
        os.close(fd)
    return time.perf_counter() - t


def time_raw_read(rollouts: list[Rollout], directory: Path) -> float:
    t = time.perf_counter()
    for r in rollouts:
        np.fromfile(directory / f"{r.rollout_id}.raw", dtype=np.uint8)
    return time.perf_counter() - t


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--rollouts", type=int, default=20)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--frames", action="store_true", help="also store 221 JPEG frames (224 px)")
    p.add_argument("--dir", type=Path, default=None, help="where to write (default: a temp dir)")
    args = p.parse_args()

    rollouts = make_rollouts(args.rollouts)
    frames = None
    if args.frames:
        yy, xx = np.mgrid[0:224, 0:224]
        frames = [
            np.stack([(xx + t) % 256, yy % 256, np.full_like(xx, t % 256)], -1).astype(np.uint8)
            for t in range(T + 1)
        ]
    mb = len(raw_bytes(rollouts[0])) / 1e6
    times: dict[str, list[float]] = {k: [] for k in ("write", "raw_write", "read", "raw_read",
                                                      "scan")}  # fmt: skip
    base = args.dir or Path(tempfile.mkdtemp(prefix="store-bench-"))
    for rep in tqdm(range(args.repeats), desc="repeats"):
        store, raw = base / f"store{rep}", base / f"raw{rep}"
        raw.mkdir(parents=True)
        times["raw_write"].append(time_raw_write(rollouts, raw))
        writer = RolloutWriter(store, frame_source="agentview_image" if frames else None)
        t = time.perf_counter()
        for r in rollouts:
            writer.write(r, frames=frames)
        times["write"].append(time.perf_counter() - t)
        times["raw_read"].append(time_raw_read(rollouts, raw))
        t = time.perf_counter()
        ds = RolloutDataset(store)
        times["scan"].append(time.perf_counter() - t)
        t = time.perf_counter()
        for r in ds:
            assert r.representations.shape == (T, D_H)
        times["read"].append(time.perf_counter() - t)
        shutil.rmtree(store)
        shutil.rmtree(raw)
    if args.dir is None:
        shutil.rmtree(base)

    n = args.rollouts
    med = {k: statistics.median(v) / n for k, v in times.items()}  # seconds per rollout
    size = f"{mb:.2f} MB of arrays" + (
        " + 221 JPEG frames of 224 px, encoded inside write()" if frames else ""
    )
    print(f"\nrollout: T={T}, d_h={D_H} float16, z0 {D_Z0} float32 ({size}); "
          f"median of {args.repeats} x {n}")  # fmt: skip
    print(f"{'':14}{'ms/rollout':>12}{'rollouts/s':>12}{'MB/s':>10}{'x raw':>8}")
    for name, raw_name in (("write", "raw_write"), ("read", "raw_read"), ("scan", None)):
        s = med[name]
        ratio = f"{s / med[raw_name]:8.2f}" if raw_name else f"{'':8}"
        print(f"{name:14}{s * 1e3:12.2f}{1 / s:12.1f}{mb / s:10.0f}{ratio}")
        if raw_name:
            r = med[raw_name]
            print(f"{'  ' + raw_name:14}{r * 1e3:12.2f}{1 / r:12.1f}{mb / r:10.0f}")
    print(
        f"(scan = opening a RolloutDataset: validating one file's metadata; paper scale, "
        f"1,900 files: {1900 * med['scan']:.1f} s)"
    )


if __name__ == "__main__":
    main()
