"""Collecting a rollout store: the ShiftSampler protocol run by an agent, one file per episode.

:func:`collect` runs the episodes of a :class:`~vlascope_gym.perturb.ShiftSampler`
protocol on the built-in scene, each under its shift, and records them with
:class:`~vlascope_gym.wrappers.RolloutRecorder`; ``vlascope collect``
(:mod:`vlascope_gym.data.collect`) is its command line.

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
  cluster instead (:mod:`vlascope_gym.data.ray_collection`); they send each rollout back as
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

AGENTS = ("scripted", "oracle", "openvla")
ENV_ID = "vlascope/LiberoSpatial-v0"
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
        agent: one of :data:`AGENTS`.
        checkpoint: the OpenVLA (or TinyVLA) checkpoint directory, for ``agent="openvla"``.
        unnorm_key: OpenVLA's action statistics key.
        trust_remote_code: run an OpenVLA checkpoint's own model code.
        agent_seed: the scripted agent's seed.
        camera_size: side of the rendered agentview image.
        max_steps: the action budget (LIBERO-Spatial's is 220).
        visual_quality: the env's ``"fast"`` (low-poly visual meshes) or ``"full"``.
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
    visual_quality: str = "fast"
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
            from vlascope_gym.agents.scripted import ScriptedAgent

            return {**ScriptedAgent(seed=self.agent_seed).identity, "seed": self.agent_seed}
        from vlascope_gym.agents.oracle import oracle_identity

        return oracle_identity()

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
        """The shift part of ``dataset.json``: the protocol's parameters but its task and type
        lists (an episode's spec does not depend on them), so that collections of other tasks
        or types can join a store."""
        params = {k: v for k, v in (self.protocol or {}).items() if k not in ("tasks", "types")}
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
    """One process's envs (one per task, the last few kept) and agent: a local pool's
    worker, or a Ray actor (:mod:`vlascope_gym.data.ray_collection`)."""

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
            # No passive env checker: gymnasium 1.4's fails the first step after a first
            # reset that raised (the layout shift redraws after a collision that way).
            self.envs[task_id] = gym.make(
                ENV_ID,
                task_id=task_id,
                camera_size=self.config.camera_size,
                max_steps=self.config.max_steps,
                visual_quality=self.config.visual_quality,
                disable_env_checker=True,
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

    def run(self, spec, writer=None) -> EpisodeResult:
        """Play and record one episode; into the store, or through ``writer`` when given."""
        from vlascope_gym.wrappers.recorder import RolloutRecorder

        c = self.config
        base = self._env(spec.task_id)
        agent = self._agent(spec.task_id, base)
        shifted = spec.wrap(base)
        if writer is None:
            store = {
                "path": c.out,
                "agent_config": c.agent_description(),
                "env_config": c.env_description(),
                "shift_config": c.shift_description(),
            }
        else:
            store = {"writer": writer}
        recorder = RolloutRecorder(shifted, agent=agent, record_frames=c.record_frames, **store)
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


_WORKER: EpisodeRunner | None = None


def _init_worker(config: CollectConfig) -> None:
    global _WORKER
    import vlascope_gym  # noqa: F401  (registers the env id in this process)

    _WORKER = EpisodeRunner(config)


def _run_spec(spec) -> EpisodeResult:
    return _WORKER.run(spec)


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
    visual_quality: str = "fast",
    workers: int = 1,
    shard: tuple[int, int] = (1, 1),
    limit: int | None = None,
    record_frames: bool = False,
    progress: bool = True,
    ray: str | None = None,
    gpus_per_worker: float = 0.0,
    attempts: int = 3,
) -> CollectResult:
    """Run the episodes of ``protocol`` (this shard of it) that ``out`` does not hold yet.

    Args:
        protocol: a :class:`~vlascope_gym.perturb.ShiftSampler`.
        out: the store directory (created if needed).
        agent: ``"scripted"``, ``"oracle"`` or ``"openvla"`` (with ``checkpoint``).
        visual_quality: ``"fast"`` (low-poly visual meshes, same physics) or ``"full"``.
        workers: processes; 1 runs in this process. With ``ray``: actors in all (over
            the cluster's nodes, as its resources allow; one CPU each).
        shard: ``(I, N)``: this run's share of the protocol (see :func:`shard_specs`).
        limit: record at most this many new rollouts, then stop (resume later).
        record_frames: store JPEG frames too.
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
    from vlascope_gym.data.store_lock import CollectLock
    from vlascope_gym.data.writer import RolloutWriter
    from vlascope_gym.envs.meshes import check_visual_quality

    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
    if limit is not None and (isinstance(limit, bool) or not isinstance(limit, int) or limit < 0):
        raise ValueError(f"limit must be None or an int >= 0, got {limit!r}")
    if ray is not None:
        from vlascope_gym.data.ray_collection import check_ray_options

        check_ray_options(ray, gpus_per_worker, attempts)
    shard = check_shard(shard)
    config = CollectConfig(
        out=str(out),
        agent=agent,
        checkpoint=None if checkpoint is None else str(checkpoint),
        unnorm_key=unnorm_key,
        trust_remote_code=trust_remote_code,
        agent_seed=protocol.seed,
        camera_size=camera_size,
        max_steps=max_steps,
        visual_quality=check_visual_quality(visual_quality),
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
            from vlascope_gym.data.ray_collection import run_on_ray

            result.failed = run_on_ray(
                ray, config, pending, workers, record, gpus_per_worker, attempts
            )
        elif workers == 1:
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
        lock.release()
    return result


def _run_pool(config: CollectConfig, pending: list, workers: int, record) -> None:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    from vlascope_gym.envs.rendering import set_gl_threads

    set_gl_threads(workers)  # the workers inherit it: llvmpipe threads share the cores
    # spawn, not fork: MuJoCo's GL contexts and torch's threads do not survive a fork.
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(
        workers, mp_context=context, initializer=_init_worker, initargs=(config,)
    ) as pool:
        # One episode per call, so progress is reported as each ends. The pool hands calls
        # out in submission order, i.e. by task, so each worker still reuses its scene envs.
        futures = [pool.submit(_run_spec, spec) for spec in pending]
        try:
            for future in as_completed(futures):
                record([future.result()])  # a worker's exception stops the collection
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
