"""Atomic file replacement: a file either appears complete under its final name or not at all.

A writer puts the bytes in a hidden temporary file in the same directory, fsyncs it, renames
it over the final name (``os.replace`` is atomic on POSIX and Windows within one file
system) and fsyncs the directory so that the rename itself survives a power loss. A process
killed at any moment (``kill -9``) therefore leaves either the previous state or the new,
complete file, plus at most one temporary file, which readers recognise by its name and
ignore.
"""

from __future__ import annotations

import os
import secrets
import time
from pathlib import Path

PARTIAL_MARKER = ".partial-"
"""Infix of temporary file names: ``.<final name>.partial-<pid>-<random>``."""


def partial_name(final: Path) -> Path:
    """A fresh temporary path beside ``final``, unique across processes and threads."""
    return final.with_name(f".{final.name}{PARTIAL_MARKER}{os.getpid()}-{secrets.token_hex(4)}")


def is_partial(path: Path) -> bool:
    """Whether ``path`` is a temporary file left by :func:`atomic_write_bytes`."""
    return path.name.startswith(".") and PARTIAL_MARKER in path.name


def fsync_dir(directory: Path) -> None:
    """Make the directory's entries (a rename, a new file) durable."""
    if os.name == "nt":  # Windows cannot open a directory; its renames are journaled.
        return
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write_bytes(final: Path, data: bytes, *, exclusive: bool = False) -> None:
    """Write ``data`` to ``final`` atomically and durably (temporary file, fsync, rename).

    With ``exclusive`` an existing ``final`` is never replaced: the file is hard-linked into
    place, which fails atomically (``FileExistsError``) when another process got there first.
    On any error the temporary file is removed and ``final`` is left as it was.
    """
    final = Path(final)
    tmp = partial_name(final)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    try:
        try:
            view = memoryview(data)
            while view:
                written = os.write(fd, view)
                view = view[written:]
            os.fsync(fd)
        finally:
            os.close(fd)
        if exclusive:
            try:
                os.link(tmp, final)
            except FileExistsError:
                raise
            except OSError:  # a file system without hard links (some network and FAT mounts)
                if final.exists():
                    raise FileExistsError(f"{final} already exists") from None
                os.replace(tmp, final)
            else:
                tmp.unlink()
        else:
            os.replace(tmp, final)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(final.parent)


def remove_partial_files(directory: Path, *, older_than_s: float = 3600.0) -> list[Path]:
    """Delete temporary files that killed writers left in ``directory``; return them.

    Only files not modified for ``older_than_s`` seconds are removed, so that the in-flight
    temporary file of a writer that is still running (another worker, another machine on a
    shared file system) is left alone; writing one takes well under a second.
    """
    directory = Path(directory)
    if not directory.is_dir():
        return []
    now = time.time()
    removed = []
    for path in directory.iterdir():
        if not is_partial(path):
            continue
        try:
            if now - path.stat().st_mtime >= older_than_s:
                path.unlink()
                removed.append(path)
        except FileNotFoundError:  # another cleaner got there first
            continue
    return removed
