"""Run the paper's collection protocol with an agent and record every rollout into a store.

Lays out the ShiftSampler protocol (per task: in-distribution episodes and episodes of every
shift type at levels 1-5), runs each episode on the built-in scene under its shift, and
records it with RolloutRecorder (one atomic HDF5 file per rollout).

Resuming: a rollout's id is a function of its episode spec alone, so re-running the same
command skips what the store already holds and completes the set; a run killed at any
moment (even kill -9) loses only the episodes in flight. Sharding: --shard I/N (I = 1..N)
takes every N-th episode of the protocol from the I-th, so N machines (or runs) partition
it; they may write to one directory. Workers: --workers N runs N processes, each with its
own envs and agent. Every episode depends only on its spec (reset seed, initial state,
shift level; the agent is reset before it and the shift detached from the reused env after
it), so the store's contents are the same whatever the worker count or episode order.
"""

from __future__ import annotations

import argparse
import re
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = [
    "AGENTS",
    "CollectConfig",
    "CollectResult",
    "add_arguments",
    "collect",
    "parse_shard",
    "parse_tasks",
    "rollout_id",
    "run",
    "shard_specs",
]

AGENTS = ("scripted", "oracle", "openvla")
ENV_ID = "vlascope/LiberoSpatial-v0"
DEFAULT_OUT = Path("vlascope_out") / "rollouts"
_CHUNK = 4  # episodes handed to a worker at once: few enough to balance, enough to reuse envs
_ENVS_PER_WORKER = 2  # scene envs a worker keeps (the protocol is ordered by task)


def rollout_id(spec: Any) -> str:
    """The store id of an episode spec: task, category, level, initial state and seed.

    Example:
        >>> from vlascope_gym.perturb import EpisodeSpec
        >>> rollout_id(EpisodeSpec(task_id=3, init_state_id=7, type="camera", level=2, seed=42))
        't03-camera-L2-i07-s0000000042'
    """
    level = "" if spec.level is None else f"-L{spec.level}"
    return f"t{spec.task_id:02d}-{spec.type}{level}-i{spec.init_state_id:02d}-s{spec.seed:010d}"


def parse_tasks(text: str) -> list[int]:
    """``"0-9"``, ``"0,3,5"`` or ``"0-4,7"`` to a sorted list of distinct task ids (0-9)."""
    from vlascope_gym.envs import LIBERO_SPATIAL_TASKS

    valid = {t.task_id for t in LIBERO_SPATIAL_TASKS}
    tasks: set[int] = set()
    for part in str(text).split(","):
        m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
        if not m or (m[2] is not None and int(m[2]) < int(m[1])):
            raise argparse.ArgumentTypeError(
                f"tasks must be ids or ranges like 0-9, 0,3,5 or 0-4,7; got {text!r}"
            )
        tasks.update(range(int(m[1]), int(m[2] or m[1]) + 1))
    if not tasks <= valid:
        raise argparse.ArgumentTypeError(
            f"unknown task id(s) {sorted(tasks - valid)}: the built-in scene has tasks "
            f"{min(valid)}-{max(valid)}"
        )
    return sorted(tasks)


def parse_shard(text: str) -> tuple[int, int]:
    """``"I/N"`` (I counts from 1) to ``(I, N)``."""
    m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", str(text))
    if not m or not 1 <= int(m[1]) <= int(m[2]):
        raise argparse.ArgumentTypeError(
            f"shard must be I/N with 1 <= I <= N (e.g. 1/4 for the first of four); got {text!r}"
        )
    return int(m[1]), int(m[2])


def shard_specs(specs: Sequence[Any], shard: tuple[int, int]) -> list[Any]:
    """Shard ``I/N``: every N-th spec from the I-th, so the N shards partition the protocol
    and each gets every task and category in proportion."""
    index, count = shard
    return list(specs[index - 1 :: count])


@dataclass(frozen=True)
class CollectConfig:
    """What every worker needs to run episodes (picklable, so it crosses to processes).

    Attributes:
        out: the store directory.
        agent: one of :data:`AGENTS`.
        checkpoint: the OpenVLA (or TinyVLA) checkpoint directory, for ``agent="openvla"``.
        unnorm_key: OpenVLA's action statistics key.
        trust_remote_code: run an OpenVLA checkpoint's own model code.
        agent_seed: the scripted agent's seed.
        camera_size: side of the rendered agentview image.
        max_steps: the action budget (LIBERO-Spatial's is 220).
        record_frames: also store the JPEG frames of each rollout.
        protocol: the sampler's parameters (stored in ``dataset.json``).
    """

    out: str
    agent: str = "scripted"
    checkpoint: str | None = None
    unnorm_key: str = "libero_spatial"
    trust_remote_code: bool = False
    agent_seed: int = 0
    camera_size: int = 256
    max_steps: int = 220
    record_frames: bool = False
    protocol: dict | None = None

    def __post_init__(self) -> None:
        if self.agent not in AGENTS:
            raise ValueError(f"agent must be one of {AGENTS}, got {self.agent!r}")
        if self.agent == "openvla" and not self.checkpoint:
            raise ValueError(
                "agent 'openvla' needs a checkpoint directory (--checkpoint PATH): an OpenVLA "
                "checkpoint, or a TinyVLA one made by TinyVLA(...).save_pretrained(PATH)"
            )
        if self.agent != "openvla" and self.checkpoint:
            raise ValueError(f"--checkpoint is for --agent openvla, not {self.agent!r}")

    def agent_description(self) -> dict[str, Any]:
        """The agent part of ``dataset.json``."""
        if self.agent == "openvla":
            path = str(Path(self.checkpoint).resolve())
            return {"name": "openvla", "checkpoint": path, "unnorm_key": self.unnorm_key}
        if self.agent == "scripted":
            return {"name": "scripted", "seed": self.agent_seed}
        return {"name": "oracle"}

    def env_description(self) -> dict[str, Any]:
        """The env part of ``dataset.json`` (the task is in each rollout)."""
        return {
            "id": ENV_ID,
            "kwargs": {"camera_size": self.camera_size, "max_steps": self.max_steps},
        }

    def shift_description(self) -> dict[str, Any]:
        """The shift part of ``dataset.json``: the protocol, without the task list, so that
        collections of different tasks can share a store."""
        params = {k: v for k, v in (self.protocol or {}).items() if k != "tasks"}
        return {"protocol": "ShiftSampler", **params}


@dataclass(frozen=True)
class EpisodeResult:
    rollout_id: str
    category: str
    success: bool
    T: int


@dataclass
class CollectResult:
    """What :func:`collect` did.

    Attributes:
        out: the store directory.
        planned: the rollout ids of this shard of the protocol, in order.
        already: how many of them the store held before this run.
        recorded: the episodes this run recorded, in the order they finished.
    """

    out: Path
    planned: list[str]
    already: int
    recorded: list[EpisodeResult]

    @property
    def complete(self) -> bool:
        return self.already + len(self.recorded) == len(self.planned)


class _Worker:
    """One process's envs (one per task, the last few kept) and agent."""

    def __init__(self, config: CollectConfig) -> None:
        self.config = config
        self.envs: dict[int, Any] = {}
        self.agents: dict[int, Any] = {}
        self.shared_agent = None

    def _env(self, task_id: int):
        import gymnasium as gym

        if task_id not in self.envs:
            while len(self.envs) >= _ENVS_PER_WORKER:
                old = next(iter(self.envs))
                self.envs.pop(old).close()
                self.agents.pop(old, None)
            self.envs[task_id] = gym.make(
                ENV_ID,
                task_id=task_id,
                camera_size=self.config.camera_size,
                max_steps=self.config.max_steps,
            )
        return self.envs[task_id]

    def _agent(self, task_id: int, env):
        c = self.config
        if c.agent == "oracle":  # the oracle reads its env's simulator: one per env
            from vlascope_gym.agents.oracle import OracleAgent

            if task_id not in self.agents:
                self.agents[task_id] = OracleAgent(env)
            return self.agents[task_id]
        if self.shared_agent is None:
            if c.agent == "scripted":
                from vlascope_gym.agents.scripted import ScriptedAgent

                self.shared_agent = ScriptedAgent(seed=c.agent_seed)
            else:
                from vlascope_gym.agents import OpenVLAAgent

                self.shared_agent = OpenVLAAgent.from_pretrained(
                    c.checkpoint, c.unnorm_key, trust_remote_code=c.trust_remote_code
                )
        return self.shared_agent

    def run(self, spec) -> EpisodeResult:
        from vlascope_gym.wrappers.recorder import RolloutRecorder

        c = self.config
        base = self._env(spec.task_id)
        agent = self._agent(spec.task_id, base)
        shifted = spec.wrap(base)
        recorder = RolloutRecorder(
            shifted,
            agent=agent,
            path=c.out,
            record_frames=c.record_frames,
            agent_config=c.agent_description(),
            env_config=c.env_description(),
            shift_config=c.shift_description(),
        )
        rid = rollout_id(spec)
        kwargs = spec.reset_kwargs()
        try:
            obs, info = recorder.reset(
                seed=kwargs["seed"], options={**kwargs["options"], "rollout_id": rid}
            )
            agent.reset()
            done = False
            while not done:
                obs, _, terminated, truncated, info = recorder.step(agent.act(obs).action)
                done = terminated or truncated
        finally:
            if hasattr(shifted, "detach"):  # the next episode reuses the scene env unshifted
                shifted.detach()
        return EpisodeResult(rid, spec.type, bool(info["success"]), int(info["step"]))

    def close(self) -> None:
        for env in self.envs.values():
            env.close()
        self.envs.clear()


_WORKER: _Worker | None = None


def _init_worker(config: CollectConfig) -> None:
    global _WORKER
    import vlascope_gym  # noqa: F401  (registers the env id in this process)

    _WORKER = _Worker(config)


def _run_chunk(specs: list) -> list[EpisodeResult]:
    return [_WORKER.run(spec) for spec in specs]


def _chunks(specs: list, size: int) -> list[list]:
    """Consecutive runs of at most ``size`` specs of one task (a worker reuses its env)."""
    out: list[list] = []
    for spec in specs:
        if out and len(out[-1]) < size and out[-1][-1].task_id == spec.task_id:
            out[-1].append(spec)
        else:
            out.append([spec])
    return out


def collect(
    protocol,
    out: str | Path,
    *,
    agent: str = "scripted",
    checkpoint: str | Path | None = None,
    unnorm_key: str = "libero_spatial",
    trust_remote_code: bool = False,
    camera_size: int = 256,
    max_steps: int = 220,
    workers: int = 1,
    shard: tuple[int, int] = (1, 1),
    limit: int | None = None,
    record_frames: bool = False,
    progress: bool = True,
) -> CollectResult:
    """Run the episodes of ``protocol`` (this shard of it) that ``out`` does not hold yet.

    Args:
        protocol: a :class:`~vlascope_gym.perturb.ShiftSampler`.
        out: the store directory (created if needed).
        agent: ``"scripted"``, ``"oracle"`` or ``"openvla"`` (with ``checkpoint``).
        workers: processes; 1 runs in this process.
        shard: ``(I, N)``: this run's share of the protocol (see :func:`shard_specs`).
        limit: record at most this many new rollouts, then stop (resume later).
        record_frames: store JPEG frames too.
        progress: show a progress bar (rollouts done, success rate so far, ETA).

    Example:
        >>> from vlascope_gym.perturb import ShiftSampler
        >>> protocol = ShiftSampler([0], id_per_task=1, ood_per_type=0, seed=0)
        >>> result = collect(protocol, tempfile.mkdtemp(), agent="oracle",  # doctest: +SKIP
        ...                  camera_size=64, progress=False)
        >>> result.complete                                                 # doctest: +SKIP
        True
    """
    from tqdm.auto import tqdm

    from vlascope_gym.data.atomic import remove_partial_files
    from vlascope_gym.data.dataset import list_rollout_ids
    from vlascope_gym.data.writer import RolloutWriter

    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
    if limit is not None and (isinstance(limit, bool) or not isinstance(limit, int) or limit < 0):
        raise ValueError(f"limit must be None or an int >= 0, got {limit!r}")
    parse_shard(f"{shard[0]}/{shard[1]}")
    config = CollectConfig(
        out=str(out),
        agent=agent,
        checkpoint=None if checkpoint is None else str(checkpoint),
        unnorm_key=unnorm_key,
        trust_remote_code=trust_remote_code,
        agent_seed=protocol.seed,
        camera_size=camera_size,
        max_steps=max_steps,
        record_frames=record_frames,
        protocol=protocol.get_params(),
    )
    out = Path(out)
    # Fail now, not in a worker, if the store holds another kind of data.
    RolloutWriter(
        out,
        agent=config.agent_description(),
        env=config.env_description(),
        shifts=config.shift_description(),
    )
    if out.is_dir():
        remove_partial_files(out)  # only files untouched for an hour: not another shard's
    specs = shard_specs(protocol.specs, shard)
    planned = [rollout_id(s) for s in specs]
    done = set(list_rollout_ids(out))
    pending = [s for s, rid in zip(specs, planned, strict=True) if rid not in done]
    already = len(specs) - len(pending)
    if limit is not None:
        pending = pending[:limit]
    result = CollectResult(out, planned, already, [])
    successes = _stored_successes(out, set(planned) & done)
    bar = tqdm(
        total=len(specs), initial=already, desc="rollouts", unit="rollout", disable=not progress
    )

    def record(episodes: list[EpisodeResult]) -> None:
        for e in episodes:
            result.recorded.append(e)
            successes.append(e.success)
            bar.update(1)
        if successes:
            bar.set_postfix(success=f"{100 * sum(successes) / len(successes):.0f}%")

    try:
        if workers == 1:
            _init_worker(config)
            try:
                for spec in pending:
                    record([_WORKER.run(spec)])
            finally:
                _WORKER.close()
        else:
            _run_pool(config, pending, workers, record)
    finally:
        bar.close()
    return result


def _run_pool(config: CollectConfig, pending: list, workers: int, record) -> None:
    import multiprocessing
    from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait

    # spawn, not fork: MuJoCo's GL contexts and torch's threads do not survive a fork.
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(
        workers, mp_context=context, initializer=_init_worker, initargs=(config,)
    ) as pool:
        futures = {pool.submit(_run_chunk, chunk) for chunk in _chunks(pending, _CHUNK)}
        try:
            while futures:
                finished, futures = wait(futures, return_when=FIRST_EXCEPTION)
                for future in finished:
                    record(future.result())  # a worker's exception stops the collection
        except BaseException:
            for future in futures:
                future.cancel()
            raise


def _stored_successes(out: Path, ids: set[str]) -> list[bool]:
    if not ids:
        return []
    from vlascope_gym.data.dataset import RolloutDataset

    ds = RolloutDataset(out)
    return [bool(s) for rid, s in zip(ds.rollout_ids, ds.successes, strict=True) if rid in ids]


def summary_table(out: Path, planned: Sequence[str]) -> str:
    """Markdown: per category, rollouts stored of those planned and their success rate."""
    from vlascope_gym.data.dataset import RolloutDataset
    from vlascope_gym.taxonomy import CATEGORIES

    wanted = set(planned)
    ds = RolloutDataset(out) if (out / "dataset.json").is_file() else None
    stored: Counter = Counter()
    succeeded: Counter = Counter()
    if ds is not None:
        for rid, cat, ok in zip(ds.rollout_ids, ds.categories, ds.successes, strict=True):
            if rid in wanted:
                stored[cat] += 1
                succeeded[cat] += bool(ok)
    planned_per = Counter(rid.split("-")[1] for rid in planned)
    lines = ["| category | stored / planned | success rate |", "|---|---:|---:|"]
    for cat in CATEGORIES:
        if planned_per[cat]:
            rate = f"{100 * succeeded[cat] / stored[cat]:.0f} %" if stored[cat] else "-"
            lines.append(f"| {cat} | {stored[cat]} / {planned_per[cat]} | {rate} |")
    total = sum(stored.values())
    rate = f"{100 * sum(succeeded.values()) / total:.0f} %" if total else "-"
    lines.append(f"| all | {total} / {len(planned)} | {rate} |")
    return "\n".join(lines)


# -- the command ------------------------------------------------------------------------------


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an int >= 1; got {text!r}")
    return value


def _count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an int >= 0; got {text!r}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--agent", choices=AGENTS, default="scripted", help="the policy")
    parser.add_argument(
        "--checkpoint", type=Path, help="OpenVLA or TinyVLA checkpoint directory (--agent openvla)"
    )
    parser.add_argument("--unnorm-key", default="libero_spatial", help="OpenVLA action statistics")
    parser.add_argument(
        "--trust-remote-code",
        action="store_true",
        help="run an OpenVLA checkpoint's own model code (needed for the real checkpoints)",
    )
    parser.add_argument(
        "--tasks", type=parse_tasks, default=list(range(10)), help="task ids, e.g. 0-9 or 0,3,5"
    )
    parser.add_argument(
        "--id-per-task", type=_count, default=50, help="in-distribution episodes per task"
    )
    parser.add_argument(
        "--ood-per-type", type=_count, default=20, help="episodes per shift type per task"
    )
    parser.add_argument(
        "--out", type=Path, default=DEFAULT_OUT, help=f"store directory (default ./{DEFAULT_OUT})"
    )
    parser.add_argument("--workers", type=_positive_int, default=1, help="processes (default 1)")
    parser.add_argument(
        "--shard", type=parse_shard, default=(1, 1), help="I/N: take the I-th of N shares"
    )
    parser.add_argument("--camera-size", type=_positive_int, default=256, help="render side (px)")
    parser.add_argument(
        "--max-steps", type=_positive_int, default=220, help="action budget (LIBERO's: 220)"
    )
    parser.add_argument("--seed", type=_count, default=0, help="protocol (and scripted agent) seed")
    parser.add_argument(
        "--limit", type=_count, default=None, help="record at most this many, then stop"
    )
    parser.add_argument("--frames", action="store_true", help="store JPEG frames too")


def run(args: argparse.Namespace) -> int:
    from vlascope_gym.data.errors import StoreMismatchError
    from vlascope_gym.perturb import ShiftSampler

    protocol = ShiftSampler(
        args.tasks, id_per_task=args.id_per_task, ood_per_type=args.ood_per_type, seed=args.seed
    )
    shard_note = f", shard {args.shard[0]}/{args.shard[1]}" if args.shard[1] > 1 else ""
    print(
        f"protocol: {len(protocol)} episodes ({len(args.tasks)} tasks x ({args.id_per_task} "
        f"in-distribution + 7 x {args.ood_per_type} shifted)){shard_note}; agent {args.agent}; "
        f"{args.workers} worker(s); store {args.out}"
    )
    try:
        result = collect(
            protocol,
            args.out,
            agent=args.agent,
            checkpoint=args.checkpoint,
            unnorm_key=args.unnorm_key,
            trust_remote_code=args.trust_remote_code,
            camera_size=args.camera_size,
            max_steps=args.max_steps,
            workers=args.workers,
            shard=args.shard,
            limit=args.limit,
            record_frames=args.frames,
        )
    except (StoreMismatchError, ValueError) as err:
        print(f"vlascope collect: {err}")
        return 2
    print(
        f"\n{result.already} already stored, {len(result.recorded)} recorded now, "
        f"{len(result.planned) - result.already - len(result.recorded)} left\n"
    )
    print(summary_table(result.out, result.planned))
    state = "complete" if result.complete else "incomplete: run the same command again to resume"
    print(f"\nstore: {result.out.resolve()} ({state})")
    return 0 if result.complete else 1
