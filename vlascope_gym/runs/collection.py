"""Collecting a rollout store: the ShiftSampler protocol run by an agent, one file per episode.

:func:`collect` runs the episodes of a :class:`~vlascope_gym.perturb.ShiftSampler`
protocol on the built-in scene, each under its shift, and records them with
:class:`~vlascope_gym.wrappers.RolloutRecorder`; ``vlascope collect``
(:mod:`vlascope_gym.commands.collect`) is its command line; each episode is
:func:`~vlascope_gym.runs.episode.run_episode` under a recorder.

- Resuming: a rollout's id is a function of its episode spec alone (:func:`rollout_id`),
  so running the same collection again skips what the store holds and completes the set;
  a run killed at any moment (even ``kill -9``) loses only the episodes in flight.
- Sharding: ``shard=(I, N)`` takes every N-th episode from the I-th (:func:`shard_specs`),
  so N machines or runs partition the protocol; they may write to one directory.
- Workers: ``workers=N`` runs N processes (spawned), each with its own envs and agent.
  Every episode depends only on its spec: the reset seed, initial state and shift level;
  the agent is reset before it and the shift detached from the reused scene env after it.
  So the store's contents do not depend on the worker count or the episode order.
- Ray: ``ray="HEAD:6379"`` (or ``"local"``) runs the episodes on long-lived actors of a Ray
  cluster instead (:mod:`vlascope_gym.runs.ray_collection`); they send each rollout back as
  arrays and this process writes it, so the nodes need no shared file system.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "AGENTS",
    "CollectConfig",
    "CollectResult",
    "EpisodeRunner",
    "EpisodeResult",
    "check_shard",
    "collect",
    "rollout_id",
    "shard_specs",
    "summary_table",
]

from vlascope_gym.agents.registry import available as _available_agents
from vlascope_gym.runs.episode import ENV_ID, SceneCache, run_episode

AGENTS = _available_agents()  # the agents registered at import; agents.available() is current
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


def check_shard(shard: Any) -> tuple[int, int]:
    """``shard`` as ``(I, N)`` with ``1 <= I <= N``, else a ValueError."""
    ok = (
        isinstance(shard, (tuple, list))
        and len(shard) == 2
        and all(isinstance(v, int) and not isinstance(v, bool) for v in shard)
        and 1 <= shard[0] <= shard[1]
    )
    if not ok:
        raise ValueError(
            f"shard must be (I, N) with 1 <= I <= N (e.g. (1, 4) for the first of four); "
            f"got {shard!r}"
        )
    return int(shard[0]), int(shard[1])


def shard_specs(specs: Sequence[Any], shard: tuple[int, int]) -> list[Any]:
    """Shard ``(I, N)``: every N-th spec from the I-th, so the N shards partition the
    protocol and each gets every task and category in proportion."""
    index, count = check_shard(shard)
    return list(specs[index - 1 :: count])


@dataclass(frozen=True)
class CollectConfig:
    """What every worker needs to run episodes (picklable, so it crosses to processes).

    Attributes:
        out: the store directory.
        agent: a registered agent name (:func:`vlascope_gym.agents.available`).
        checkpoint: the OpenVLA (or TinyVLA) checkpoint directory, for ``agent="openvla"``.
        unnorm_key: OpenVLA's action statistics key.
        trust_remote_code: run an OpenVLA checkpoint's own model code.
        agent_seed: the scripted agent's seed.
        oracle_gain: the oracle's proportional gain (:class:`~vlascope_gym.agents.
            OracleAgent`); ``None`` keeps its default.
        camera_size: side of the rendered agentview image.
        max_steps: the action budget (LIBERO-Spatial's is 220).
        visual_quality: the env's ``"fast"`` (low-poly visual meshes) or ``"full"``.
        record_frames: also store the JPEG frames of each rollout.
        jpeg_quality: the stored frames' JPEG quality (1-100).
        protocol: the sampler's parameters (stored in ``dataset.json``).
        protocol_name: what kind of protocol it is (``"ShiftSampler"``, ``"DemoProtocol"``).
    """

    out: str
    agent: str = "scripted"
    checkpoint: str | None = None
    unnorm_key: str = "libero_spatial"
    trust_remote_code: bool = False
    agent_seed: int = 0
    oracle_gain: float | None = None
    camera_size: int = 256
    max_steps: int = 220
    visual_quality: str = "fast"
    record_frames: bool = False
    jpeg_quality: int = 90
    protocol: dict | None = None
    protocol_name: str = "ShiftSampler"

    def __post_init__(self) -> None:
        from vlascope_gym.agents.registry import entry

        e = entry(self.agent)  # a ValueError listing the agents for an unknown name
        if "checkpoint" in e.required and not self.checkpoint:
            raise ValueError(
                f"agent {self.agent!r} needs a checkpoint directory (--checkpoint PATH): an "
                "OpenVLA checkpoint, or a TinyVLA one made by TinyVLA(...).save_pretrained(PATH)"
            )
        if self.oracle_gain is not None and "gain" not in e.options:
            raise ValueError(f"oracle_gain is for the oracle agent, not {self.agent!r}")
        if "checkpoint" not in e.options and self.checkpoint:
            takers = [n for n in _available_agents() if "checkpoint" in entry(n).options]
            raise ValueError(
                f"--checkpoint is for --agent {' or '.join(takers)}, not {self.agent!r}"
            )

    def agent_config(self) -> dict[str, Any]:
        """The options :func:`vlascope_gym.agents.make` builds this agent with."""
        from vlascope_gym.agents.registry import select_options

        return select_options(
            self.agent,
            seed=self.agent_seed,
            checkpoint=self.checkpoint,
            unnorm_key=self.unnorm_key,
            trust_remote_code=self.trust_remote_code,
            **({} if self.oracle_gain is None else {"gain": self.oracle_gain}),
        )

    def agent_description(self) -> dict[str, Any]:
        """The agent part of ``dataset.json``."""
        from vlascope_gym.agents.registry import describe

        return describe(self.agent, **self.agent_config())

    def env_description(self) -> dict[str, Any]:
        """The env part of ``dataset.json`` (the task is in each rollout)."""
        return {
            "id": ENV_ID,
            "kwargs": {
                "camera_size": self.camera_size,
                "max_steps": self.max_steps,
                "visual_quality": self.visual_quality,
            },
        }

    def shift_description(self) -> dict[str, Any]:
        """The shift part of ``dataset.json``: the protocol's parameters but its task, type and
        initial-state lists (an episode's spec does not depend on them), so that collections
        of other tasks, types or states can join a store."""
        lists = ("tasks", "types", "init_states")
        params = {k: v for k, v in (self.protocol or {}).items() if k not in lists}
        return {"protocol": self.protocol_name, **params}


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
        failed: ``(spec, reason)`` of the episodes given up on (on Ray: their actor died
            on every attempt); a later run tries them again.
    """

    out: Path
    planned: list[str]
    already: int
    recorded: list[EpisodeResult]
    failed: list[tuple[Any, str]] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        return self.already + len(self.recorded) == len(self.planned)


class EpisodeRunner:
    """One process's envs (one per task, the last few kept) and agent: this process, a
    local pool's worker, or a Ray actor (:mod:`vlascope_gym.runs.ray_collection`)."""

    def __init__(self, config: CollectConfig) -> None:
        self.config = config
        self.scenes = SceneCache(
            config.agent,
            config.agent_config(),
            keep=_ENVS_PER_WORKER,
            camera_size=config.camera_size,
            max_steps=config.max_steps,
            visual_quality=config.visual_quality,
        )

    def __call__(self, spec) -> EpisodeResult:
        return self.run(spec)

    def run(self, spec, writer=None) -> EpisodeResult:
        """Play and record one episode; into the store, or through ``writer`` when given."""
        from vlascope_gym.wrappers.recorder import RolloutRecorder

        c = self.config
        env, agent = self.scenes.get(spec.task_id)
        if writer is None:
            store = {
                "path": c.out,
                "agent_config": c.agent_description(),
                "env_config": c.env_description(),
                "shift_config": c.shift_description(),
            }
        else:
            store = {"writer": writer}
        rid = rollout_id(spec)

        def record(shifted):
            frames = {"record_frames": c.record_frames}
            if writer is None:
                frames["jpeg_quality"] = c.jpeg_quality
            return RolloutRecorder(shifted, agent=agent, **frames, **store)

        end = run_episode(env, agent, spec, wrap=record, options={"rollout_id": rid})
        return EpisodeResult(rid, spec.type, bool(end.info["success"]), int(end.info["step"]))

    def close(self) -> None:
        self.scenes.close()


def collect(
    protocol,
    out: str | Path,
    *,
    agent: str = "scripted",
    checkpoint: str | Path | None = None,
    unnorm_key: str = "libero_spatial",
    trust_remote_code: bool = False,
    oracle_gain: float | None = None,
    camera_size: int = 256,
    max_steps: int = 220,
    visual_quality: str = "fast",
    workers: int = 1,
    shard: tuple[int, int] = (1, 1),
    limit: int | None = None,
    record_frames: bool = False,
    jpeg_quality: int = 90,
    progress: bool = True,
    ray: str | None = None,
    gpus_per_worker: float = 0.0,
    attempts: int = 3,
) -> CollectResult:
    """Run the episodes of ``protocol`` (this shard of it) that ``out`` does not hold yet.

    Args:
        protocol: a :class:`~vlascope_gym.perturb.ShiftSampler` (or any protocol with
            ``specs``, ``seed`` and ``get_params()``, e.g.
            :class:`~vlascope_gym.runs.demos.DemoProtocol`).
        out: the store directory (created if needed).
        agent: ``"scripted"``, ``"oracle"`` or ``"openvla"`` (with ``checkpoint``).
        oracle_gain: the oracle's proportional gain (``None``: its default, 40).
        visual_quality: ``"fast"`` (low-poly visual meshes, same physics) or ``"full"``.
        workers: processes; 1 runs in this process. With ``ray``: actors in all (over
            the cluster's nodes, as its resources allow; one CPU each).
        shard: ``(I, N)``: this run's share of the protocol (see :func:`shard_specs`).
        limit: record at most this many new rollouts, then stop (resume later).
        record_frames: store JPEG frames too.
        jpeg_quality: their JPEG quality (1-100).
        progress: show a progress bar (rollouts done, success rate so far, ETA).
        ray: a Ray cluster address (``"HEAD:6379"``), or ``"local"`` to start a Ray runtime
            on this machine (loopback only) for this call; ``None`` runs without Ray. A
            process already connected to Ray (``ray.init``) uses that connection.
        gpus_per_worker: GPUs each Ray actor claims (e.g. 1 for OpenVLA; 0.5 puts two on a
            GPU); its agent then runs on that GPU.
        attempts: on Ray, how many actors may die running one episode before it is given up
            (listed in ``CollectResult.failed``; a later run tries it again).

    Example:
        >>> import tempfile
        >>> from vlascope_gym.perturb import ShiftSampler
        >>> protocol = ShiftSampler([0], id_per_task=1, ood_per_type=0, seed=0)
        >>> result = collect(protocol, tempfile.mkdtemp(), agent="oracle",  # doctest: +SKIP
        ...                  camera_size=64, progress=False)
        >>> result.complete                                                 # doctest: +SKIP
        True
    """
    from tqdm.auto import tqdm

    from vlascope_gym.atomic import remove_partial_files
    from vlascope_gym.data.dataset import list_rollout_ids
    from vlascope_gym.data.frames import check_jpeg_quality
    from vlascope_gym.data.store_lock import CollectLock
    from vlascope_gym.data.writer import RolloutWriter
    from vlascope_gym.envs.meshes import check_visual_quality

    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
    if limit is not None and (isinstance(limit, bool) or not isinstance(limit, int) or limit < 0):
        raise ValueError(f"limit must be None or an int >= 0, got {limit!r}")
    if ray is not None:
        from vlascope_gym.runs.ray_collection import check_ray_options

        check_ray_options(ray, gpus_per_worker, attempts)
    shard = check_shard(shard)
    config = CollectConfig(
        out=str(out),
        agent=agent,
        checkpoint=None if checkpoint is None else str(checkpoint),
        unnorm_key=unnorm_key,
        trust_remote_code=trust_remote_code,
        oracle_gain=oracle_gain,
        agent_seed=protocol.seed,
        camera_size=camera_size,
        max_steps=max_steps,
        visual_quality=check_visual_quality(visual_quality),
        record_frames=record_frames,
        jpeg_quality=check_jpeg_quality(jpeg_quality),
        protocol=protocol.get_params(),
        protocol_name=type(protocol).__name__,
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
    lock = CollectLock(out, shard)  # a second run of this shard is refused, not raced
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
        if ray is not None:
            from vlascope_gym.runs.ray_collection import run_on_ray

            result.failed = run_on_ray(
                ray, config, pending, workers, record, gpus_per_worker, attempts
            )
        elif workers == 1:
            runner = EpisodeRunner(config)
            try:
                for spec in pending:
                    record([runner.run(spec)])
            finally:
                runner.close()
        else:
            from vlascope_gym.runs.pool import run_in_processes

            run_in_processes(EpisodeRunner, (config,), pending, workers, lambda _, e: record([e]))
    finally:
        bar.close()
        lock.release()
    return result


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
