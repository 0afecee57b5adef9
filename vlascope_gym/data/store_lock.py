"""One ``vlascope collect`` per store and shard at a time: an OS file lock.

Two runs that collect the same shard of one store would simulate the same episodes and
race to write them (the second used to die with ``FileExistsError`` after a whole
episode). :class:`CollectLock` takes an exclusive ``flock`` on ``.collect-I-of-N.lock``
in the store before any episode runs; a second run is refused at once with a
:class:`StoreBusyError` that names the process holding it. The operating system releases
the lock when that process ends, however it ends (``kill -9`` included), so a stale lock
file never blocks a later run. Different shards (``--shard 1/2`` and ``--shard 2/2``)
lock different files and run side by side; shards of different schemes (``1/2`` and
``1/3``) overlap and are not supported together.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

from vlascope_gym.data.errors import RolloutStoreError


class StoreBusyError(RolloutStoreError):
    """Another process is collecting the same shard of this store."""


class CollectLock:
    """Hold the collect lock of ``store``'s shard ``(i, n)`` (a context manager).

    Example:
        >>> import tempfile
        >>> store = tempfile.mkdtemp()
        >>> with CollectLock(store, (1, 1)):
        ...     try:
        ...         CollectLock(store, (1, 1))
        ...     except StoreBusyError as err:
        ...         print("refused:", "another vlascope collect" in str(err))
        refused: True
    """

    def __init__(self, store: str | Path, shard: tuple[int, int]) -> None:
        store = Path(store)
        store.mkdir(parents=True, exist_ok=True)
        self.path = store / f".collect-{shard[0]}-of-{shard[1]}.lock"
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            which = f"shard {shard[0]}/{shard[1]} of " if shard[1] > 1 else ""
            raise StoreBusyError(
                f"another vlascope collect (pid {holder}) is collecting {which}{store}; wait "
                "for it to finish, or give this run another --shard or --out"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd: int | None = fd

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor releases the flock
            self._fd = None

    def __enter__(self) -> CollectLock:
        return self

    def __exit__(self, *exc) -> None:
        self.release()
