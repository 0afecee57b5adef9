"""Collection throughput: the local process pool against Ray actors, and Ray's cost per episode.

One run, on this machine, one protocol (the oracle agent, in-distribution episodes of a few
tasks, ``--camera-size`` px, ``--max-steps`` actions):

1. Rollouts per hour of ``collect()`` with the local pool (1 and 2 worker processes) and with
   Ray (1 and 2 actors on a loopback Ray runtime this script starts once, with 2 CPUs), each
   into a fresh store. The wall time of each call includes starting its workers or actors and
   building their envs, as a user's run does; the Ray runtime's own start is reported apart.
   The four stores are checked to hold the same rollouts (ids, commands, z0). Every runner
   renders with one llvmpipe thread (``LP_NUM_THREADS=1`` unless set).
2. Ray's overhead per episode: a warm in-process :class:`EpisodeRunner` (the local path's
   episode, written by its recorder) and a warm Ray actor (the same episode, sent back
   through the object store and written by this process) play the same specs in alternating
   order, one at a time. Ray's cost is the round trip of ``actor.run`` minus the episode's
   time inside the actor (dispatch, serialisation, the object store, deserialisation), over
   the median local episode (target: under 5 %); the median paired wall difference is
   printed too (on a loaded machine it is mostly the episodes' own noise).

    python benchmarks/collect_scaling.py [--tasks 0,1] [--episodes-per-task 3]
        [--camera-size 64] [--max-steps 60] [--paired 8] [--json F]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
# One llvmpipe render thread per episode runner, what each Ray actor (one CPU) and each of a
# 2-worker pool on 2 cores get, so the paired timings differ by Ray alone.
os.environ.setdefault("LP_NUM_THREADS", "1")

import ray  # noqa: E402

from vlascope_gym.data import RolloutDataset  # noqa: E402
from vlascope_gym.perturb import ShiftSampler  # noqa: E402
from vlascope_gym.runs.collection import CollectConfig, EpisodeRunner, collect  # noqa: E402
from vlascope_gym.runs.ray_collection import CollectActor, init_local, store_writer  # noqa: E402

TARGET_OVERHEAD = 0.05


def same_rollouts(a: Path, b: Path) -> bool:
    ours = {r.rollout_id: r for r in RolloutDataset(a)}
    theirs = {r.rollout_id: r for r in RolloutDataset(b)}
    return ours.keys() == theirs.keys() and all(
        np.array_equal(ours[k].commands, theirs[k].commands)
        and np.array_equal(ours[k].z0, theirs[k].z0)
        and ours[k].success == theirs[k].success
        for k in ours
    )


def throughput(protocol, settings: dict, root: Path) -> list[dict]:
    rows, stores = [], []
    for label, kwargs in [
        ("local pool, 1 worker", {"workers": 1}),
        ("local pool, 2 workers", {"workers": 2}),
        ("Ray, 1 actor", {"workers": 1, "ray": "local"}),
        ("Ray, 2 actors", {"workers": 2, "ray": "local"}),
    ]:
        store = root / label.replace(" ", "_").replace(",", "")
        t0 = time.perf_counter()
        result = collect(protocol, store, **settings, **kwargs)
        wall = time.perf_counter() - t0
        assert result.complete, label
        stores.append(store)
        rows.append(
            {
                "run": label,
                "episodes": len(result.recorded),
                "wall_s": round(wall, 1),
                "rollouts_per_hour": round(3600 * len(result.recorded) / wall),
            }
        )
        print(rows[-1], flush=True)
    for store in stores[1:]:
        assert same_rollouts(store, stores[0]), f"{store} differs from {stores[0]}"
    return rows


def paired_overhead(protocol, settings: dict, root: Path, n: int) -> dict:
    """Median Ray-minus-local time of one warm episode, over the median local episode."""
    config = CollectConfig(
        out=str(root / "paired-local"),
        agent="oracle",
        camera_size=settings["camera_size"],
        max_steps=settings["max_steps"],
        protocol=protocol.get_params(),
        agent_seed=protocol.seed,
    )
    ray_config = dataclasses.replace(config, out=str(root / "paired-ray"))
    local = EpisodeRunner(config)
    actor = CollectActor.options(num_cpus=1).remote(ray_config)
    store = store_writer(ray_config)
    specs = list(protocol.specs)
    warm = specs[0]  # builds each runner's env and agent before timing
    local.run(warm)
    ray.get(actor.run.remote(warm))

    in_actor = []

    def on_ray(spec) -> tuple[float, float]:
        t0 = time.perf_counter()
        _, rollout, frames, seconds = ray.get(actor.run.remote(spec))
        elapsed = time.perf_counter() - t0  # the local runner's time includes its write
        in_actor.append(seconds)
        store.write(rollout, frames=frames)
        return elapsed, time.perf_counter() - t0

    def in_process(spec) -> float:
        t0 = time.perf_counter()
        local.run(spec)
        return time.perf_counter() - t0

    local_s, ray_s, round_trips = [], [], []
    timed = [s for s in specs if s.task_id == warm.task_id][1 : n + 1]
    for i, spec in enumerate(timed):
        if i % 2:
            trip, whole = on_ray(spec)
            local_s.append(in_process(spec))
        else:
            local_s.append(in_process(spec))
            trip, whole = on_ray(spec)
        round_trips.append(trip)
        ray_s.append(whole)
    local.close()
    ray.kill(actor)
    diffs = [r - c for r, c in zip(ray_s, local_s, strict=True)]
    ray_cost = [t - a for t, a in zip(round_trips, in_actor, strict=True)]
    base = statistics.median(local_s)
    return {
        "episodes": len(timed),
        "local_episode_s": round(base, 3),
        "ray_episode_s": round(statistics.median(ray_s), 3),
        "overhead_s": round(statistics.median(ray_cost), 4),
        "overhead": round(statistics.median(ray_cost) / base, 4),
        "paired_difference_s": round(statistics.median(diffs), 4),
        "paired_difference": round(statistics.median(diffs) / base, 4),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default="0,1")
    ap.add_argument("--episodes-per-task", type=int, default=3)
    ap.add_argument("--camera-size", type=int, default=64)
    ap.add_argument("--max-steps", type=int, default=60)
    ap.add_argument("--paired", type=int, default=8, help="paired episodes for the overhead")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    tasks = [int(t) for t in args.tasks.split(",")]
    settings = {
        "agent": "oracle",
        "camera_size": args.camera_size,
        "max_steps": args.max_steps,
        "progress": False,
    }
    protocol = ShiftSampler(tasks, id_per_task=args.episodes_per_task, ood_per_type=0, seed=0)
    paired_protocol = ShiftSampler(tasks[:1], id_per_task=args.paired + 1, ood_per_type=0, seed=1)
    load_before = os.getloadavg()
    t0 = time.perf_counter()
    init_local(num_cpus=2)
    ray_start = time.perf_counter() - t0
    try:
        with tempfile.TemporaryDirectory() as tmp:
            rows = throughput(protocol, settings, Path(tmp))
            paired = paired_overhead(paired_protocol, settings, Path(tmp), args.paired)
    finally:
        ray.shutdown()
    report = {
        "settings": {**vars(args), "json": None, "cores": os.cpu_count()},
        "load_average_before": [round(x, 2) for x in load_before],
        "load_average_after": [round(x, 2) for x in os.getloadavg()],
        "ray_runtime_start_s": round(ray_start, 1),
        "throughput": rows,
        "paired": paired,
    }
    cores = os.cpu_count()
    print(f"\n{args.camera_size} px, {args.max_steps} actions, oracle agent, {cores} cores")
    print("| run | episodes | wall (s) | rollouts / hour |\n|---|---:|---:|---:|")
    for r in rows:
        print(f"| {r['run']} | {r['episodes']} | {r['wall_s']} | {r['rollouts_per_hour']} |")
    verdict = "under" if paired["overhead"] < TARGET_OVERHEAD else "OVER"
    print(
        f"\nRay overhead per warm episode (round trip minus the episode's time in the actor: "
        f"dispatch, the rollout through the object store): {paired['overhead_s'] * 1000:.1f} ms "
        f"of a {paired['local_episode_s']:.2f} s local episode = {100 * paired['overhead']:.2f} "
        f"% ({verdict} the {100 * TARGET_OVERHEAD:.0f} % target; median of "
        f"{paired['episodes']}); paired wall difference, Ray episode and write minus local "
        f"episode: {paired['paired_difference_s'] * 1000:.0f} ms "
        f"({100 * paired['paired_difference']:.1f} %, the machine's noise included); Ray "
        f"runtime start {ray_start:.1f} s; load average before {load_before[0]:.1f}, after "
        f"{os.getloadavg()[0]:.1f}"
    )
    if args.json:
        args.json.write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
