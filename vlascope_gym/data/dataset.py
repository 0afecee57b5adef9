"""Reading a rollout store: a lazy sequence of :class:`~vlascope_gym.scoring.Rollout` records."""

from __future__ import annotations

import os
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, overload

import numpy as np
from tqdm.auto import tqdm

from vlascope_gym.atomic import is_partial
from vlascope_gym.data.errors import InvalidRolloutFile, SkippedRolloutWarning
from vlascope_gym.data.manifest import MANIFEST_NAME, StoreManifest, load_manifest
from vlascope_gym.data.rollout_file import SUFFIX, RolloutInfo, read_frames, read_info, read_rollout
from vlascope_gym.scoring.rollout import Rollout

# Below this many files the scan takes well under a second and a bar is only noise.
_PROGRESS_MIN_FILES = 500


def _rollout_files(directory: Path) -> list[Path]:
    """Candidate rollout files: ``*.h5``, not hidden (temporary files are hidden), sorted."""
    names = sorted(
        e.name
        for e in os.scandir(directory)
        if e.name.endswith(SUFFIX) and not e.name.startswith(".")
    )
    return [directory / n for n in names if not is_partial(directory / n)]


class RolloutDataset(Sequence[Rollout]):
    """The rollouts of a store directory, loaded one file per access.

    Opening a dataset reads ``dataset.json`` and validates every rollout file's structure
    (attributes, dataset shapes and dtypes against ``dataset.json``) without reading its
    arrays, so ``len``, the metadata arrays (:attr:`task_ids`, :attr:`categories`,
    :attr:`successes`, :attr:`lengths`) and :attr:`info` cost no representation I/O. Each
    ``dataset[i]`` (and each step of iteration) reads one file, so a paper-scale store
    (1,900 rollouts x 220 x 4096 float16, 3.4 GB) is never in memory at once.

    Invalid files: by default each is skipped with a :class:`SkippedRolloutWarning` naming the
    file and the reason, and kept in :attr:`skipped`; with ``strict=True`` the first one
    raises :class:`InvalidRolloutFile`. Temporary files of interrupted writers are never
    taken for rollouts. A file that turns bad after the dataset was opened (or, without
    ``verify_data``, whose array checksum fails) raises ``InvalidRolloutFile`` when accessed,
    in both modes, because a sequence cannot drop an element it has already counted.

    Example:
        >>> ds = RolloutDataset("rollouts/")                          # doctest: +SKIP
        >>> train = ds.select(ds.task_ids != 3)                       # doctest: +SKIP
        >>> ood = ds.select(ds.categories != "id")                    # doctest: +SKIP
        >>> for rollout in train: ...                                 # doctest: +SKIP

    Args:
        path: the store directory.
        strict: raise on the first invalid file instead of skipping it.
        verify_data: also read every array once while opening, which verifies its checksum
            (reads the whole store; use it to audit a copied or old store).
        representation_dtype: cast representations on load (e.g. ``np.float32``); ``None``
            keeps the stored dtype.

    Raises:
        FileNotFoundError: ``path`` has no ``dataset.json``.
        RolloutStoreError: ``dataset.json`` is invalid.
        InvalidRolloutFile: in strict mode, the first invalid rollout file.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        strict: bool = False,
        verify_data: bool = False,
        representation_dtype: Any = None,
    ) -> None:
        self.path = Path(path)
        self.strict = bool(strict)
        self.representation_dtype = (
            None if representation_dtype is None else np.dtype(representation_dtype)
        )
        self.manifest: StoreManifest = load_manifest(self.path)
        files = _rollout_files(self.path)
        infos, skipped = [], []
        bar = tqdm(
            files,
            desc=f"scanning {self.path.name or self.path}",
            unit="file",
            disable=len(files) < _PROGRESS_MIN_FILES or None,
            leave=False,
        )
        for file in bar:
            try:
                infos.append(read_info(file, self.manifest, verify_data=verify_data))
            except InvalidRolloutFile as bad:
                if self.strict:
                    raise
                warnings.warn(f"skipping {bad}", SkippedRolloutWarning, stacklevel=2)
                skipped.append(bad)
        self._infos: tuple[RolloutInfo, ...] = tuple(infos)
        self.skipped: tuple[InvalidRolloutFile, ...] = tuple(skipped)
        """The invalid files that were skipped, each with ``.path`` and ``.reason``."""

    @classmethod
    def _view(cls, parent: RolloutDataset, infos: Sequence[RolloutInfo]) -> RolloutDataset:
        view = cls.__new__(cls)
        view.__dict__.update(parent.__dict__)
        view._infos = tuple(infos)
        return view

    # -- Sequence ------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self._infos)

    @overload
    def __getitem__(self, index: int) -> Rollout: ...
    @overload
    def __getitem__(self, index: slice) -> RolloutDataset: ...

    def __getitem__(self, index):
        """``dataset[i]`` loads rollout ``i``; ``dataset[a:b]`` is a lazy sub-dataset."""
        if isinstance(index, slice):
            return self._view(self, self._infos[index])
        if isinstance(index, (bool, np.bool_)) or not isinstance(index, (int, np.integer)):
            raise TypeError(
                f"RolloutDataset indices are ints or slices, got {type(index).__name__}; use "
                ".select(indices_or_mask) for arrays"
            )
        info = self._infos[index]  # raises IndexError like a list
        return read_rollout(
            info.path, self.manifest, representation_dtype=self.representation_dtype
        )

    def __iter__(self) -> Iterator[Rollout]:
        for i in range(len(self)):
            yield self[i]

    def __repr__(self) -> str:
        m = self.manifest
        skipped = f", {len(self.skipped)} skipped" if self.skipped else ""
        return (
            f"RolloutDataset({str(self.path)!r}, {len(self)} rollouts, d_z0={m.z0_dim}, "
            f"d_h={m.representation_dim}, {m.representation_dtype}{skipped})"
        )

    # -- metadata without loading arrays -------------------------------------------------

    @property
    def info(self) -> tuple[RolloutInfo, ...]:
        """Each rollout's metadata, in dataset order."""
        return self._infos

    @property
    def rollout_ids(self) -> list[str]:
        return [i.rollout_id for i in self._infos]

    @property
    def task_ids(self) -> np.ndarray:
        """``(n,)`` int64: the leave-one-task-out groups."""
        return np.array([i.task_id for i in self._infos], dtype=np.int64)

    @property
    def categories(self) -> np.ndarray:
        """``(n,)`` str: ``"id"`` or the shift type of each rollout."""
        return np.array([i.category for i in self._infos], dtype=str)

    @property
    def successes(self) -> np.ndarray:
        """``(n,)`` bool; the prediction target is ``~successes``."""
        return np.array([i.success for i in self._infos], dtype=bool)

    @property
    def lengths(self) -> np.ndarray:
        """``(n,)`` int64: ``T``, the executed policy actions of each rollout."""
        return np.array([i.T for i in self._infos], dtype=np.int64)

    def select(self, indices: Sequence[int] | np.ndarray) -> RolloutDataset:
        """A lazy sub-dataset from integer indices or a boolean mask of length ``len(self)``."""
        idx = np.asarray(indices)
        if idx.dtype == bool:
            if idx.shape != (len(self),):
                raise ValueError(f"a boolean mask must have shape ({len(self)},), got {idx.shape}")
            idx = np.flatnonzero(idx)
        elif idx.size and not np.issubdtype(idx.dtype, np.integer):
            raise TypeError(f"select() takes integer indices or a boolean mask, got {idx.dtype}")
        return self._view(self, [self._infos[int(i)] for i in idx.reshape(-1)])

    def frames(self, index: int) -> np.ndarray:
        """Decode rollout ``index``'s JPEG frames: ``(T + 1, H, W, 3)`` uint8 RGB, in the
        orientation of the observations they were recorded from."""
        return read_frames(self._infos[index].path, self.manifest)


def list_rollout_ids(path: str | Path) -> list[str]:
    """The ids of the valid rollouts a directory already holds, sorted (for resuming).

    A missing directory or one without ``dataset.json`` holds none. Invalid files are left
    out with a :class:`SkippedRolloutWarning` (a resumed collection records them again, and
    the writer replaces the bad file).
    """
    path = Path(path)
    if not (path / MANIFEST_NAME).is_file():
        return []
    with warnings.catch_warnings():
        # Report skips at the caller, not inside RolloutDataset.
        warnings.simplefilter("ignore", SkippedRolloutWarning)
        ds = RolloutDataset(path)
    for bad in ds.skipped:
        warnings.warn(f"skipping {bad}", SkippedRolloutWarning, stacklevel=2)
    return ds.rollout_ids
