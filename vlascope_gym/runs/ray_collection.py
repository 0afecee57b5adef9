"""Collecting a rollout store on a Ray cluster: long-lived actors play, the driver writes.

``collect(..., ray="HEAD:6379")`` (``vlascope collect --ray HEAD:6379``) runs the pending
episodes of :func:`~vlascope_gym.runs.collection.collect` on Ray actors instead of local
processes. Importing this module imports Ray; nothing else in the package does.

- Each actor is one :class:`~vlascope_gym.runs.collection.EpisodeRunner` kept for the whole run,
  the same episode runner as the local pool: its scene envs (with their render contexts) and
  its agent (a VLA loaded once, on the actor's GPU with ``gpus_per_worker``) stay warm
  across episodes. Episodes are handed out one at a time, in the protocol's order (by task),
  to whichever actor is free, so consecutive episodes of an actor mostly share a task and
  reuse its env, as in the local pool.
- An actor records its episode with a :class:`RolloutRecorder` whose writer keeps the
  rollout instead of writing it (:class:`_Outbox`); the rollout's arrays and JPEG frames come
  back through Ray's object store and the driver writes them with the store's atomic
  :class:`~vlascope_gym.data.RolloutWriter`. The nodes need no shared file system, and a
  killed driver loses only the episodes in flight (the command resumes as without Ray).
- An actor that dies (its process killed, its node gone) loses its episode in flight, which
  goes back to the head of the queue for another actor, ``attempts`` times at most; then it
  is reported as failed with its spec. A replacement actor is started for each one that
  died after taking work.

Every episode depends only on its spec, so the store is the one the local path writes:
same rollout ids and, rollout by rollout, the same outcomes, commands and z0.
"""

from __future__ import annotations

import logging
import math
import os
import time
import warnings
from collections import deque
from collections.abc import Callable
from typing import Any

import ray
from ray.exceptions import RayActorError

from vlascope_gym.data.writer import RolloutWriter
from vlascope_gym.runs.collection import CollectConfig, EpisodeResult, EpisodeRunner, rollout_id

__all__ = ["CollectActor", "check_ray_options", "init_local", "run_on_ray", "store_writer"]

FRAME_KEY = "agentview_image"  # the recorder's default frame source
START_TIMEOUT_S = 300.0  # how long to wait for a replacement actor to be scheduled
_LOCAL_OBJECT_STORE = 256 * 1024**2  # rollouts are small; a local runtime needs little


def check_ray_options(address: Any, gpus_per_worker: Any, attempts: Any) -> None:
    """ValueError naming the bad option, before any work."""
    if not isinstance(address, str) or not address.strip():
        raise ValueError(
            f"ray must be a cluster address like 'HEAD:6379' or 'local', got {address!r}"
        )
    ok = isinstance(gpus_per_worker, (int, float)) and not isinstance(gpus_per_worker, bool)
    if not ok or not math.isfinite(gpus_per_worker) or not 0 <= gpus_per_worker <= 16:
        raise ValueError(
            f"gpus_per_worker must be a number in 0-16 (1 for a VLA per GPU, 0.5 for two), "
            f"got {gpus_per_worker!r}"
        )
    if isinstance(attempts, bool) or not isinstance(attempts, int) or not 1 <= attempts <= 100:
        raise ValueError(f"attempts must be an int in 1-100, got {attempts!r}")


def store_writer(config: CollectConfig) -> RolloutWriter:
    """The driver's writer: the settings the local path's recorder writes the store with."""
    return RolloutWriter(
        config.out,
        frame_source=FRAME_KEY if config.record_frames else None,
        jpeg_quality=config.jpeg_quality,
        agent=config.agent_description(),
        env=config.env_description(),
        shifts=config.shift_description(),
    )


class _Outbox(RolloutWriter):
    """A writer that keeps the episode's rollout for the driver instead of writing a file:
    the actor's node may not see the store's directory at all."""

    def __init__(self, config: CollectConfig) -> None:
        super().__init__(
            os.devnull + ".vlascope-outbox",  # never created: nothing is written here
            frame_source=FRAME_KEY if config.record_frames else None,
            jpeg_quality=config.jpeg_quality,  # the actor encodes the frames
        )
        self.kept: tuple[Any, list[bytes] | None] | None = None

    def contains(self, rollout_id: str) -> bool:
        return False  # the driver sends only episodes its store lacks

    def write(self, rollout, *, frames=None):
        self.kept = (rollout, None if frames is None else list(frames))
        return None

    def take(self) -> tuple[Any, list[bytes] | None]:
        kept, self.kept = self.kept, None
        if kept is None:
            raise RuntimeError("the episode ended without a rollout to send")
        return kept


@ray.remote
class CollectActor:
    """One long-lived episode runner: envs, agent and render contexts kept across calls."""

    def __init__(self, config: CollectConfig) -> None:
        # One CPU per actor (Ray sets OMP_NUM_THREADS=1 likewise): llvmpipe's render threads
        # too, before the first GL context, unless the node's environment says otherwise.
        os.environ.setdefault("LP_NUM_THREADS", "1")
        import vlascope_gym  # noqa: F401  (registers the env id in this process)

        self.worker = EpisodeRunner(config)
        self.outbox = _Outbox(config)

    def ready(self) -> int:
        return os.getpid()

    def run(self, spec) -> tuple[EpisodeResult, Any, list[bytes] | None, float]:
        """The episode's result, rollout and JPEG frames, and the seconds it took here."""
        start = time.perf_counter()
        episode = self.worker.run(spec, self.outbox)
        rollout, frames = self.outbox.take()
        return episode, rollout, frames, time.perf_counter() - start


_QUIET = {"log_to_driver": False, "logging_level": logging.WARNING}


def init_local(num_cpus: int) -> None:
    """Start a Ray runtime on this machine alone, on loopback, with ``num_cpus`` CPUs and no
    dashboard (what ``--ray local`` does; ``ray.shutdown()`` ends it). Its workers run at
    this process's priority, as the local pool's do: Ray's default, nice 15, would give the
    actors a fraction of a machine shared with other work (``RAY_worker_niceness`` set in
    the environment wins)."""
    default = "RAY_worker_niceness" not in os.environ
    if default:
        os.environ["RAY_worker_niceness"] = "0"  # read by the raylet that ray.init starts
    try:
        ray.init(
            address="local",
            num_cpus=num_cpus,
            include_dashboard=False,
            object_store_memory=_LOCAL_OBJECT_STORE,
            _node_ip_address="127.0.0.1",
            **_QUIET,
        )
    finally:
        if default:
            del os.environ["RAY_worker_niceness"]


def _connect(address: str, workers: int) -> bool:
    """Connect to (or start) Ray; True when this call did, so it should end it too."""
    if ray.is_initialized():  # a test or a notebook already connected: use it
        return False
    if address == "local":  # this machine only, ended with the command
        init_local(workers)
        return True
    try:
        ray.init(address=address, **_QUIET)
    except (ConnectionError, RuntimeError) as err:
        raise ValueError(
            f"no Ray cluster answers at {address!r} ({_first_line(err)}); start one with "
            "`ray start --head --port 6379` on the head machine, or pass --ray local; a "
            "cluster with token authentication also needs RAY_AUTH_MODE=token and its token "
            "here (~/.ray/auth_token or RAY_AUTH_TOKEN; `ray get-auth-token` prints it)"
        ) from None
    return True


def _actor_count(workers: int, gpus_per_worker: float) -> int:
    total = ray.cluster_resources()
    fits = int(total.get("CPU", 0))
    if gpus_per_worker > 0:
        fits = min(fits, int(total.get("GPU", 0) / gpus_per_worker + 1e-9))
    if fits < 1:
        raise ValueError(
            f"the Ray cluster has {total.get('CPU', 0):g} CPU(s) and {total.get('GPU', 0):g} "
            f"GPU(s); an actor needs 1 CPU and {gpus_per_worker:g} GPU(s): lower "
            "--gpus-per-worker or add a node with GPUs"
        )
    if fits < workers:
        warnings.warn(
            f"the Ray cluster fits {fits} actor(s) of 1 CPU and {gpus_per_worker:g} GPU(s); "
            f"running {fits}, not {workers}",
            stacklevel=3,
        )
    return min(workers, fits)


def run_on_ray(
    address: str,
    config: CollectConfig,
    pending: list,
    workers: int,
    record: Callable[[list[EpisodeResult]], None],
    gpus_per_worker: float = 0.0,
    attempts: int = 3,
) -> list[tuple[Any, str]]:
    """Run ``pending`` on ``workers`` Ray actors in all, write each rollout here and pass its
    :class:`EpisodeResult` to ``record``; return ``(spec, reason)`` of the episodes given up."""
    if not pending:
        return []
    started = _connect(address, workers)
    try:
        return _Dispatcher(config, pending, record, gpus_per_worker, attempts).run(
            _actor_count(workers, gpus_per_worker)
        )
    finally:
        if started:
            ray.shutdown()


class _Dispatcher:
    """Hands episodes to free actors in order, writes what comes back, retries the lost."""

    def __init__(self, config, pending, record, gpus_per_worker, attempts) -> None:
        self.config = config
        self.queue = deque(pending)
        self.record = record
        self.attempts = attempts
        self.options = {
            "num_cpus": 1,
            "num_gpus": gpus_per_worker,
            "max_restarts": 0,  # a dead actor is replaced here, its episode re-queued
            "max_task_retries": 0,
            "scheduling_strategy": "SPREAD",
        }
        self.store = store_writer(config)
        self.tries: dict[str, int] = {}
        self.failed: list[tuple[Any, str]] = []
        self.actors: list = []
        self.in_flight: dict = {}  # ObjectRef -> (actor, spec; None for a readiness ping)

    def _start_actor(self) -> None:
        actor = CollectActor.options(**self.options).remote(self.config)
        self.actors.append(actor)
        self.in_flight[actor.ready.remote()] = (actor, None)

    def _dispatch(self, actor) -> None:
        if self.queue:
            spec = self.queue.popleft()
            self.in_flight[actor.run.remote(spec)] = (actor, spec)

    def _lost(self, spec, err: Exception) -> None:
        rid = rollout_id(spec)
        self.tries[rid] = self.tries.get(rid, 0) + 1
        if self.tries[rid] >= self.attempts:
            reason = f"its actor died on all {self.attempts} attempt(s); last: {_first_line(err)}"
            self.failed.append((spec, reason))
        else:
            self.queue.appendleft(spec)  # next, on the next free actor

    def run(self, n_actors: int) -> list[tuple[Any, str]]:
        try:
            for _ in range(min(n_actors, len(self.queue))):
                self._start_actor()
            while self.in_flight:
                only_pings = all(spec is None for _, spec in self.in_flight.values())
                if only_pings and not self.queue:  # replacements still starting, no work left
                    break
                timeout = START_TIMEOUT_S if only_pings else None
                ready, _ = ray.wait(list(self.in_flight), num_returns=1, timeout=timeout)
                if not ready:  # no actor could be scheduled: the cluster lost its resources
                    break
                actor, spec = self.in_flight.pop(ready[0])
                try:
                    value = ray.get(ready[0])
                except RayActorError as err:
                    self.actors.remove(actor)
                    if spec is not None:  # it died with work: requeue it, replace the actor
                        self._lost(spec, err)
                        if self.queue:
                            self._start_actor()
                    elif not self.actors and self.queue:  # it died before any work
                        raise RuntimeError(f"no Ray actor could start: {_first_line(err)}") from err
                    continue
                if spec is not None:
                    episode, rollout, frames, _ = value
                    self.store.write(rollout, frames=frames)
                    self.record([episode])
                self._dispatch(actor)
            while self.queue:
                spec = self.queue.popleft()
                self.failed.append(
                    (spec, f"no Ray actor could be scheduled within {START_TIMEOUT_S:.0f} s")
                )
            return self.failed
        finally:
            for actor in self.actors:  # on a shared cluster, free their CPUs and GPUs now
                ray.kill(actor)


def _first_line(err: Exception) -> str:
    text = str(err).strip().splitlines()
    return text[0] if text else type(err).__name__
