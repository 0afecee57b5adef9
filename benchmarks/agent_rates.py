"""Success rates of an agent on the built-in scene: in distribution and per shift.

Any registered agent (``--agent scripted`` by default; ``--agent openvla --checkpoint DIR``
for OpenVLA or a TinyVLA checkpoint), built with ``vlascope_gym.agents.make``.

Rows: ``id`` and the seven shift types; columns: the levels 1-5 (``id`` has one column).
Each cell is ``rate (successes/episodes)``. In distribution every task runs every initial
state ``--first-init .. --first-init + --inits - 1`` (for a policy trained on
demonstrations, states it never saw: ``--first-init 40``); each (shift type, level) cell
runs ``--shifted`` episodes spread evenly over the tasks (the ``m``-th shifted episode of the
plan, counted across cells: task ``tasks[m % n]``, initial state ``first + (m // n) %
--inits``), each with its own reset
seed, so the shift's parameters differ between episodes. Every episode depends only on
its spec, so the table does not depend on ``--workers`` or on the order episodes finish in.

It also reports the agent's cost per step (its ``act``, median over all steps) and the
env's (render and physics), and writes the table as Markdown and the rates per level as a
PNG plot.

Cost: an episode is up to 220 steps; at 256 px one step is about 0.1 s on an idle core
(render ~70 ms, physics ~10 ms, the agent ~20 ms), so the full table (100 in-distribution
episodes and 35 * --shifted shifted ones) at 256 px with --shifted 20 is about 800
episodes, 2-4 hours on two cores. ``--dry-run`` prints the plan and this estimate.

``--from-store DIR`` tabulates a store that ``vlascope collect --agent scripted`` wrote
instead (for example the built-in benchmark's): the same table from rollouts already
simulated, with the protocol's level spread rather than a fixed count per cell.

    python benchmarks/agent_rates.py [--agent scripted] [--tasks 0-9] [--inits 10]
        [--first-init 0] [--shifted 20] [--types all] [--workers 2] [--camera-size 256]
        [--out benchmarks/results/...md]
    python benchmarks/agent_rates.py --from-store vlascope_out/benchmark
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import sys
import time
import zlib
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

_STEP_SECONDS_256 = 0.12  # per step on an idle core at 256 px, for --dry-run's estimate
_MEAN_STEPS = 150  # successes take ~100-150 steps, failures 220


@dataclass(frozen=True)
class Episode:
    task_id: int
    init_state_id: int
    type: str
    level: int | None
    seed: int


@dataclass
class Outcome:
    episode: Episode
    success: bool
    steps: int
    act_ms: list[float]
    env_ms: list[float]


def plan(
    tasks: list[int],
    inits: int,
    shifted: int,
    types: tuple[str, ...],
    levels: tuple[int, ...],
    with_id: bool = True,
    first_init: int = 0,
) -> list[Episode]:
    """The episodes: ``id`` over tasks x initial states (unless not ``with_id``), then
    ``shifted`` per (type, level)."""
    episodes = []
    states = range(first_init, first_init + inits)
    if with_id:
        episodes = [Episode(t, i, "id", None, seed=i) for t in tasks for i in states]
    for a, shift in enumerate(types):
        for b, level in enumerate(levels):
            for j in range(shifted):
                seed = zlib.crc32(f"{shift}-{level}-{j}".encode())
                # Count on across cells, so that small cells do not all use the first tasks.
                n = (a * len(levels) + b) * shifted + j
                task = tasks[n % len(tasks)]
                init = first_init + (n // len(tasks)) % inits
                episodes.append(Episode(task, init, shift, level, seed))
    return episodes


_ENVS: dict = {}
_AGENTS: dict = {}  # task id -> agent (one agent for all tasks unless it reads its env)
_AGENT_SPEC: tuple[str, dict] = ("scripted", {})
_CAMERA_SIZE = 256


def _init(camera_size: int, agent: str, config: dict, threads: int | None = None) -> None:
    global _AGENT_SPEC, _CAMERA_SIZE
    import vlascope_gym  # noqa: F401  (registers the env id in this process)

    if threads is not None and agent not in ("scripted", "oracle"):
        import torch

        torch.set_num_threads(threads)  # a VLA per worker: the cores split between them
    _AGENT_SPEC = (agent, dict(config))
    _CAMERA_SIZE = camera_size


def _agent_for(task_id: int, env):
    from vlascope_gym import agents

    name, config = _AGENT_SPEC
    if agents.registry.entry(name).per_env:
        if task_id not in _AGENTS:
            _AGENTS[task_id] = agents.make(name, env=env, **config)
        return _AGENTS[task_id]
    if None not in _AGENTS:
        _AGENTS[None] = agents.make(name, **config)
    return _AGENTS[None]


def run_episode(episode: Episode) -> Outcome:
    """One episode in this process (its scene env is kept for the next of the same task)."""
    import gymnasium as gym

    from vlascope_gym.perturb import make_shift

    if episode.task_id not in _ENVS:
        while len(_ENVS) >= 2:
            old = next(iter(_ENVS))
            _ENVS.pop(old).close()
            _AGENTS.pop(old, None)
        _ENVS[episode.task_id] = gym.make(
            "vlascope/LiberoSpatial-v0", task_id=episode.task_id, camera_size=_CAMERA_SIZE
        )
    agent = _agent_for(episode.task_id, _ENVS[episode.task_id])
    env = make_shift(_ENVS[episode.task_id], episode.type, episode.level)
    act_ms, env_ms = [], []
    try:
        obs, info = env.reset(seed=episode.seed, options={"init_state_id": episode.init_state_id})
        agent.reset()
        done = False
        while not done:
            t0 = time.perf_counter()
            action = agent.act(obs).action
            t1 = time.perf_counter()
            obs, _, terminated, truncated, info = env.step(action)
            env_ms.append(1000 * (time.perf_counter() - t1))
            act_ms.append(1000 * (t1 - t0))
            done = terminated or truncated
    finally:
        if hasattr(env, "detach"):  # the next episode reuses the scene env unshifted
            env.detach()
    return Outcome(episode, bool(info["success"]), int(info["step"]), act_ms, env_ms)


def table(outcomes: list[Outcome], types: tuple[str, ...]) -> str:
    """The Markdown table of success rates with counts."""
    from vlascope_gym.perturb import LEVELS

    def cell(selected: list[Outcome]) -> str:
        if not selected:
            return "-"
        wins = sum(o.success for o in selected)
        return f"{wins / len(selected):.0%} ({wins}/{len(selected)})"

    lines = [
        "| shift | " + " | ".join(f"level {lv}" for lv in LEVELS) + " | all levels |",
        "| --- |" + " --- |" * (len(LEVELS) + 1),
    ]
    ident = [o for o in outcomes if o.episode.type == "id"]
    lines.append("| id | " + cell(ident) + " |" + " |" * len(LEVELS))
    for shift in types:
        row = [o for o in outcomes if o.episode.type == shift]
        cells = [cell([o for o in row if o.episode.level == lv]) for lv in LEVELS]
        lines.append(f"| {shift} | " + " | ".join(cells) + f" | {cell(row)} |")
    return "\n".join(lines) + "\n"


def plot(outcomes: list[Outcome], types: tuple[str, ...], path: Path, title: str) -> None:
    """Success rate against level, one line per shift type, the id rate as a dashed line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vlascope_gym.perturb import LEVELS

    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)
    ident = [o.success for o in outcomes if o.episode.type == "id"]
    if ident:
        ax.axhline(np.mean(ident), color="k", ls="--", lw=1, label=f"id ({len(ident)} ep.)")
    for i, shift in enumerate(types):
        levels, rates = [], []
        for lv in LEVELS:
            sel = [o.success for o in outcomes if o.episode.type == shift and o.episode.level == lv]
            if sel:  # levels that ran only, joined, so a --levels 1,3,5 run still shows lines
                levels.append(lv)
                rates.append(np.mean(sel))
        if not levels:
            continue  # a type this run did not play gets no legend entry
        # Nudged sideways so that types with equal rates do not hide each other.
        x = np.asarray(levels, dtype=float) + 0.05 * (i - (len(types) - 1) / 2)
        ax.plot(x, rates, marker="o", label=shift)
    ax.set(xlabel="shift level", ylabel="success rate", ylim=(-0.03, 1.03), xticks=LEVELS)
    ax.set_title(title)
    ax.legend(fontsize=8, ncol=2)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _title(agent: str) -> str:
    return f"The {agent} agent on the built-in LIBERO-Spatial scene"


def _levels(text: str) -> tuple[int, ...]:
    try:
        levels = tuple(sorted({int(x) for x in text.split(",")}))
    except ValueError:
        levels = ()
    if not levels or not set(levels) <= {1, 2, 3, 4, 5}:
        raise argparse.ArgumentTypeError(f"levels must be a list of 1-5 like 1,3,5; got {text!r}")
    return levels


def main(argv: list[str] | None = None) -> int:
    from vlascope_gym import agents
    from vlascope_gym.commands.options import parse_tasks, parse_types

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--agent", choices=agents.available(), default="scripted")
    p.add_argument("--checkpoint", type=Path, help="--agent openvla: the checkpoint directory")
    p.add_argument("--unnorm-key", default="libero_spatial", help="OpenVLA action statistics")
    p.add_argument("--tasks", type=parse_tasks, default=list(range(10)), help="e.g. 0-9, 0,3")
    p.add_argument("--inits", type=int, default=10, help="initial states per task (id)")
    p.add_argument("--first-init", type=int, default=0, help="the first of those states")
    p.add_argument("--shifted", type=int, default=20, help="episodes per (type, level) cell")
    p.add_argument("--types", type=parse_types, default=None, help="shift types, or 'all'")
    p.add_argument("--levels", type=_levels, default=(1, 2, 3, 4, 5), help="e.g. 1,3,5")
    p.add_argument("--workers", type=int, default=2, help="processes (1 or 2)")
    p.add_argument("--camera-size", type=int, default=256)
    p.add_argument("--agent-seed", type=int, default=0, help="the scripted agent's seed")
    p.add_argument("--no-id", action="store_true", help="run the shifted cells only")
    p.add_argument(
        "--merge",
        type=Path,
        help="an earlier run's .json: its cells that this run does not cover join the table",
    )
    p.add_argument("--out", type=Path, default=None, help="default results/AGENT_rates.md")
    p.add_argument("--dry-run", action="store_true", help="print the plan and its cost only")
    p.add_argument("--from-store", type=Path, help="tabulate this collected store instead")
    args = p.parse_args(argv)
    if args.out is None:
        args.out = Path("benchmarks/results") / f"{args.agent}_agent_rates.md"
    if args.from_store is not None:
        return from_store(args.from_store, args.out)
    config = agents.registry.select_options(
        args.agent, seed=args.agent_seed, checkpoint=args.checkpoint, unnorm_key=args.unnorm_key
    )
    try:
        description = agents.describe(args.agent, **config)
    except (TypeError, ValueError) as err:
        p.error(f"--agent {args.agent}: {err}")
    from vlascope_gym.taxonomy import SHIFT_TYPES

    types = args.types or SHIFT_TYPES
    if not 1 <= args.workers <= 2:
        p.error(f"--workers must be 1 or 2 (the machine has 2 cores); got {args.workers}")
    if not 1 <= args.inits or not 0 <= args.first_init or args.first_init + args.inits > 50:
        p.error("--first-init + --inits must stay within the 50 initial states (0-49)")
    if args.shifted < 0:
        p.error("--shifted must be >= 0")
    if args.merge is not None and not args.merge.is_file():
        p.error(f"--merge needs an earlier run's .json records file; {args.merge} is not a file")
    episodes = plan(
        args.tasks, args.inits, args.shifted, types, args.levels, not args.no_id, args.first_init
    )
    if not episodes:
        p.error("nothing to run: --no-id with --shifted 0")
    per_step = _STEP_SECONDS_256 * (args.camera_size / 256) ** 2 + 0.03
    estimate = len(episodes) * _MEAN_STEPS * per_step / args.workers / 3600
    print(
        f"{len(episodes)} episodes ({sum(e.type == 'id' for e in episodes)} id, "
        f"{args.shifted} per shifted cell) at {args.camera_size} px on {args.workers} "
        f"worker(s): about {estimate:.1f} h on idle cores"
    )
    if args.dry_run:
        return 0

    from tqdm import tqdm

    outcomes: list[Outcome] = []
    start = time.perf_counter()
    bar = tqdm(total=len(episodes), unit="ep", desc="episodes")
    threads = max(1, (os.cpu_count() or 1) // args.workers)
    initargs = (args.camera_size, args.agent, config, threads)
    if args.workers == 1:
        _init(*initargs)
        for episode in episodes:
            outcomes.append(run_episode(episode))
            bar.update(1)
            bar.set_postfix(success=f"{np.mean([o.success for o in outcomes]):.0%}")
    else:
        context = multiprocessing.get_context("spawn")  # MuJoCo's GL contexts do not fork
        with ProcessPoolExecutor(
            args.workers,
            mp_context=context,
            initializer=_init,
            initargs=initargs,
        ) as pool:
            # By task, so that each worker reuses its scene envs.
            by_task = sorted(episodes, key=lambda e: e.task_id)
            for future in as_completed([pool.submit(run_episode, e) for e in by_task]):
                outcomes.append(future.result())
                bar.update(1)
                bar.set_postfix(success=f"{np.mean([o.success for o in outcomes]):.0%}")
    bar.close()
    order = {e: i for i, e in enumerate(episodes)}
    outcomes.sort(key=lambda o: order[o.episode])
    hours = (time.perf_counter() - start) / 3600

    act = np.concatenate([o.act_ms for o in outcomes])
    env = np.concatenate([o.env_ms for o in outcomes])
    last = args.first_init + args.inits - 1
    ident = "" if args.no_id else f"in distribution initial states {args.first_init}-{last}, "
    header = (
        f"Agent {json.dumps(description)} on "
        f"vlascope/LiberoSpatial-v0 at {args.camera_size} px: tasks {args.tasks[0]}-"
        f"{args.tasks[-1]}, {ident}{args.shifted} episodes per shifted (type, level) spread "
        f"over the tasks. Cells: success rate (successes/episodes).\n"
    )
    if args.merge is not None:
        kept = merged(outcomes, args.merge)
        header += (
            f"\nThe other cells ({len(kept)} episodes) are those of {args.merge}, an earlier "
            "run that this one did not repeat.\n"
        )
        outcomes = kept + outcomes
        ran = {o.episode.type for o in outcomes}
        types = tuple(t for t in SHIFT_TYPES if t in ran)
    md = table(outcomes, types)
    cost = (
        f"Cost per step (median over {len(act)} steps, {args.camera_size} px, {args.workers} "
        f"worker(s) on a shared machine): agent act {np.median(act):.1f} ms, env step "
        f"(render + physics) {np.median(env):.1f} ms; wall time {hours:.2f} h.\n"
    )
    print(md + "\n" + cost)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(header + "\n" + md + "\n" + cost)
    plot(outcomes, types, args.out.with_suffix(".png"), _title(description["name"]))
    records = [{**asdict(o.episode), "success": o.success, "steps": o.steps} for o in outcomes]
    args.out.with_suffix(".json").write_text(json.dumps(records, indent=1))
    print(f"wrote {args.out}, {args.out.with_suffix('.png')}, {args.out.with_suffix('.json')}")
    return 0


def merged(outcomes: list[Outcome], path: Path) -> list[Outcome]:
    """The outcomes of the earlier run recorded in ``path`` whose (type, level) cell is not
    among ``outcomes``'."""
    try:
        records = json.loads(path.read_text())
        earlier = [
            Outcome(
                Episode(r["task_id"], r["init_state_id"], r["type"], r["level"], r["seed"]),
                bool(r["success"]),
                int(r["steps"]),
                [],
                [],
            )
            for r in records
        ]
    except (ValueError, KeyError, TypeError) as e:
        raise SystemExit(
            f"--merge {path}: expected the .json records this script writes (a list of "
            f"episodes with task_id, init_state_id, type, level, seed, success, steps); {e!r}"
        ) from None
    cells = {(o.episode.type, o.episode.level) for o in outcomes}
    return [o for o in earlier if (o.episode.type, o.episode.level) not in cells]


def from_store(path: Path, out: Path) -> int:
    """The table, plot and records of a store collected with the scripted agent."""
    from vlascope_gym.data import RolloutDataset
    from vlascope_gym.taxonomy import SHIFT_TYPES

    data = RolloutDataset(path)
    agent = data.manifest.agent
    outcomes = [
        Outcome(
            Episode(i.task_id, i.init_state_id, i.category, i.level, i.seed),
            i.success,
            i.T,
            [],
            [],
        )
        for i in data.info
    ]
    types = tuple(t for t in SHIFT_TYPES if any(o.episode.type == t for o in outcomes))
    md = table(outcomes, types)
    tasks = sorted({o.episode.task_id for o in outcomes})
    header = (
        f"Agent {agent} on the rollouts of the store {path} "
        f"({len(outcomes)} rollouts, tasks {tasks[0]}-{tasks[-1]}). "
        "Cells: success rate (successes/episodes).\n"
    )
    print(md)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(header + "\n" + md)
    plot(outcomes, types, out.with_suffix(".png"), _title(agent.get("name", "agent")))
    records = [{**asdict(o.episode), "success": o.success, "steps": o.steps} for o in outcomes]
    out.with_suffix(".json").write_text(json.dumps(records, indent=1))
    print(f"wrote {out}, {out.with_suffix('.png')}, {out.with_suffix('.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
