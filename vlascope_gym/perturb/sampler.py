"""The paper's collection protocol as a reproducible list of episode specs.

Per task: ``id_per_task`` in-distribution episodes and ``ood_per_type`` episodes of every
shift type, the levels of each type spread evenly over 1-5 (with a remainder, the extra
levels are drawn without repetition), initial states cycling through a permutation of
the task's fixed initial states, and a distinct reset seed per episode. Initial states are
chosen without looking at outcomes, as the paper requires.

Every choice comes from :meth:`numpy.random.SeedSequence.generate_state`, a hash of the
integers given (the sampler's seed, a fixed salt, the task, the stream) that NumPy
specifies exactly, not from a generator's sampling methods, whose streams NumPy may change
between versions; so the list is the same on every machine and NumPy version
(:meth:`ShiftSampler.digest` is a checksum to compare).
"""

from __future__ import annotations

import hashlib
import json
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from vlascope_gym.perturb.levels import LEVELS
from vlascope_gym.taxonomy import IN_DISTRIBUTION, SHIFT_TYPES

_SALT = 0x5A4D7  # fixed: changing it changes every protocol


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode of the protocol: what to reset and which shift to apply."""

    task_id: int
    init_state_id: int
    type: str  # "id" or one of SHIFT_TYPES
    level: int | None
    seed: int

    @property
    def is_ood(self) -> bool:
        return self.type != IN_DISTRIBUTION

    def wrap(self, env, **kwargs):
        """``env`` under this episode's shift (:func:`vlascope_gym.perturb.make_shift`)."""
        from vlascope_gym.perturb import make_shift

        return make_shift(env, self.type, self.level, **kwargs)

    def reset_kwargs(self) -> dict[str, Any]:
        """The arguments of this episode's ``reset``: ``env.reset(**spec.reset_kwargs())``."""
        return {"seed": self.seed, "options": {"init_state_id": self.init_state_id}}

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _hash(seed: int, *key: int, n: int) -> np.ndarray:
    """``n`` 64-bit words determined by ``(seed, salt, *key)`` alone."""
    sequence = np.random.SeedSequence(seed, spawn_key=(_SALT, *key))
    return sequence.generate_state(n, dtype=np.uint64)


def _permutation(seed: int, *key: int, n: int) -> np.ndarray:
    return np.argsort(_hash(seed, *key, n=n), kind="stable")


def _check_count(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
        raise ValueError(f"{name} must be an int >= 0, got {value!r}")
    return int(value)


class EpisodeList:
    """A protocol's fixed list of :class:`EpisodeSpec` (``self.specs``), as a sequence."""

    specs: tuple[EpisodeSpec, ...]

    def __len__(self) -> int:
        return len(self.specs)

    def __iter__(self) -> Iterator[EpisodeSpec]:
        return iter(self.specs)

    def __getitem__(self, index: int) -> EpisodeSpec:
        return self.specs[index]

    def counts(self) -> Counter:
        """Episodes per category (``"id"`` and each shift type)."""
        return Counter(s.type for s in self.specs)

    def to_dicts(self) -> list[dict[str, Any]]:
        return [s.to_dict() for s in self.specs]

    def digest(self) -> str:
        """SHA-256 of the list as canonical JSON: equal digests, equal protocols."""
        text = json.dumps(self.to_dicts(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode("utf-8")).hexdigest()


class ShiftSampler(EpisodeList):
    """The protocol of ``len(tasks) * (id_per_task + 7 * ood_per_type)`` episode specs.

    Args:
        tasks: task ids (ints), or task specs with a ``task_id`` (e.g.
            :data:`vlascope_gym.envs.LIBERO_SPATIAL_TASKS`).
        id_per_task: in-distribution episodes per task (the paper: 50).
        ood_per_type: episodes per shift type per task (the paper: 20).
        seed: the protocol's seed; the same seed gives the same list everywhere.
        n_init_states: how many fixed initial states each task has.
        types: the shift types to include (default: all seven).

    Example:
        >>> from vlascope_gym.perturb import ShiftSampler
        >>> protocol = ShiftSampler(range(10), id_per_task=50, ood_per_type=20, seed=0)
        >>> len(protocol), protocol.counts()["camera"]
        (1900, 200)
        >>> spec = protocol[0]
        >>> spec.type, sorted(spec.reset_kwargs())
        ('id', ['options', 'seed'])
    """

    def __init__(
        self,
        tasks: Iterable[Any],
        id_per_task: int = 50,
        ood_per_type: int = 20,
        seed: int = 0,
        *,
        n_init_states: int = 50,
        types: Iterable[str] = SHIFT_TYPES,
    ):
        self.task_ids = self._task_ids(tasks)
        self.id_per_task = _check_count("id_per_task", id_per_task)
        self.ood_per_type = _check_count("ood_per_type", ood_per_type)
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"seed must be an int >= 0, got {seed!r}")
        self.seed = int(seed)
        self.n_init_states = _check_count("n_init_states", n_init_states)
        if self.n_init_states == 0:
            raise ValueError("n_init_states must be at least 1")
        self.types = tuple(types)
        unknown = [t for t in self.types if t not in SHIFT_TYPES]
        if unknown or len(set(self.types)) != len(self.types):
            raise ValueError(
                f"types must be distinct shift types from {SHIFT_TYPES}, got {self.types}"
            )
        self.specs: tuple[EpisodeSpec, ...] = tuple(self._generate())

    @staticmethod
    def _task_ids(tasks: Iterable[Any]) -> tuple[int, ...]:
        ids = []
        for t in tasks:
            tid = getattr(t, "task_id", t)
            if isinstance(tid, bool) or not isinstance(tid, int | np.integer) or tid < 0:
                raise ValueError(
                    f"tasks must be task ids (ints >= 0) or specs with a task_id; got {t!r}"
                )
            ids.append(int(tid))
        if not ids or len(set(ids)) != len(ids):
            raise ValueError(f"tasks must be a non-empty list of distinct task ids, got {ids}")
        return tuple(ids)

    def _init_states(self, task: int, stream: int, count: int) -> list[int]:
        order = _permutation(self.seed, task, stream, 0, n=self.n_init_states)
        return [int(order[i % self.n_init_states]) for i in range(count)]

    def _levels(self, task: int, stream: int, count: int) -> list[int]:
        full, extra = divmod(count, len(LEVELS))
        levels = list(LEVELS) * full
        levels += [LEVELS[i] for i in sorted(_permutation(self.seed, task, stream, 1, n=5)[:extra])]
        order = _permutation(self.seed, task, stream, 2, n=count)
        return [levels[i] for i in order]

    def _seeds(self, task: int, stream: int, count: int) -> list[int]:
        return [int(s >> np.uint64(33)) for s in _hash(self.seed, task, stream, 3, n=count)]

    def _generate(self) -> Iterator[EpisodeSpec]:
        for task in self.task_ids:
            inits = self._init_states(task, 0, self.id_per_task)
            seeds = self._seeds(task, 0, self.id_per_task)
            for init, seed in zip(inits, seeds, strict=True):
                yield EpisodeSpec(task, init, IN_DISTRIBUTION, None, seed)
            for shift in self.types:
                stream = 1 + SHIFT_TYPES.index(shift)
                n = self.ood_per_type
                triples = zip(
                    self._init_states(task, stream, n),
                    self._levels(task, stream, n),
                    self._seeds(task, stream, n),
                    strict=True,
                )
                for init, level, seed in triples:
                    yield EpisodeSpec(task, init, shift, level, seed)

    def get_params(self) -> dict[str, Any]:
        return {
            "tasks": list(self.task_ids),
            "id_per_task": self.id_per_task,
            "ood_per_type": self.ood_per_type,
            "seed": self.seed,
            "n_init_states": self.n_init_states,
            "types": list(self.types),
        }

    def __repr__(self) -> str:
        p = self.get_params()
        return (
            f"ShiftSampler({len(p['tasks'])} tasks, id_per_task={p['id_per_task']}, "
            f"ood_per_type={p['ood_per_type']}, seed={p['seed']}): {len(self)} episodes"
        )
