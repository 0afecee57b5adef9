"""Atomic writes: an output appears complete under its final name, or not at all.

The package's one helper for it, at the root so that every layer (the store, the bundle
export, the report) uses the same code.

**Files** (:func:`atomic_write_bytes`, :func:`atomic_write_text`): the bytes go to a hidden
temporary file in the same directory, which is fsynced, renamed over the final name
(``os.replace`` is atomic on POSIX and Windows within one file system), and the directory
fsynced so that the rename itself survives a power loss. A process killed at any moment
(``kill -9``) leaves the previous state or the new, complete file, plus at most one
temporary file, which readers recognise by its name (:func:`is_partial`) and ignore.

**Directories** (:func:`replace_directory`): a bundle (``vlascope train --out``) and a
report folder (``vlascope evaluate --out``) are sets of files that only make sense
together. The new set is built in a temporary sibling directory (``.NAME.tmp-PID-XXXX``),
fsynced, and the two directories swapped with one ``renameat2(RENAME_EXCHANGE)`` system
call, so a crash at any point leaves either the complete old directory or the complete new
one, never a mix. Where the exchange is not available (not Linux, or a file system without
it) the old directory is first renamed aside and the new one renamed in: two renames, with
an instant between them in which the path does not exist (the old set survives beside it
as ``.NAME.old-PID-XXXX``). Temporaries left by a killed process are removed by the next
replacement of the same directory (those whose process is gone). A directory that is not
empty and does not hold what is being written (``is_ours``) is refused instead of being
replaced.
"""

from __future__ import annotations

import ctypes
import errno
import os
import re
import secrets
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

_AT_FDCWD = -100
_RENAME_EXCHANGE = 2
_TEMP = re.compile(r"\.(?P<name>.+)\.(?:tmp|old)-(?P<pid>\d+)-")


# -- files -------------------------------------------------------------------------------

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


def atomic_write_text(final: Path, text: str) -> None:
    """:func:`atomic_write_bytes` of ``text`` in UTF-8."""
    atomic_write_bytes(final, text.encode("utf-8"))


# -- directories -------------------------------------------------------------------------


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically; False where the system cannot (then nothing changed)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p]
    renameat2.argtypes += [ctypes.c_uint]
    if renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, f"cannot swap {a} and {b}: {os.strerror(err)}")


def _fsync_tree(root: Path) -> None:
    for directory, _, names in os.walk(root):
        for name in names:
            fd = os.open(os.path.join(directory, name), os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        fsync_dir(Path(directory))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_temporaries(target: Path) -> list[Path]:
    """Remove ``target``'s temporaries whose process has ended; return what was removed.

    Also those of earlier versions (``.NAME.XXXXXXXX``, no process id) an hour old or more.
    """
    removed = []
    if not target.parent.is_dir():
        return removed
    legacy = re.compile(rf"\.{re.escape(target.name)}\.[a-z0-9_]{{8}}$")
    for p in target.parent.iterdir():
        if not p.is_dir():
            continue
        m = _TEMP.match(p.name)
        stale = m and m["name"] == target.name and not _alive(int(m["pid"]))
        if stale or (legacy.match(p.name) and time.time() - p.stat().st_mtime > 3600):
            shutil.rmtree(p, ignore_errors=True)
            removed.append(p)
    return removed


def check_target(target: Path, is_ours: Callable[[Path], bool], what: str) -> None:
    """Refuse a target that is a file, or a non-empty directory not holding ``what``."""
    if target.exists() and not target.is_dir():
        raise ValueError(f"{target} exists and is not a directory; pass a directory for the {what}")
    if target.is_dir() and any(target.iterdir()) and not is_ours(target):
        raise ValueError(
            f"{target} is a non-empty directory that does not hold a {what}; pass a new or "
            f"empty directory (or one holding a {what}, which is then replaced as a whole)"
        )


def replace_directory(
    target: str | Path,
    build: Callable[[Path], None],
    *,
    is_ours: Callable[[Path], bool],
    what: str,
    keep: Callable[[Path], bool] | None = None,
) -> Path:
    """Build the new contents with ``build(tmp)`` and swap them in for ``target``.

    Args:
        target: the directory to create or replace (its parent is created if needed).
        build: writes the complete new contents into the empty directory it is given.
        is_ours: whether an existing non-empty ``target`` holds what is written here (it
            is refused otherwise).
        what: what the directory holds, for messages ("bundle", "report").
        keep: which entries of the old directory that ``build`` did not write are carried
            over into the new one (a user's own files); by default none.

    Raises:
        ValueError: ``target`` is a file, or a non-empty directory that is not ours.
        OSError: writing failed (a full disk); ``target`` is unchanged and the temporary
            directory removed.
    """
    target = Path(target)
    check_target(target, is_ours, what)
    target.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(target)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-{os.getpid()}-", dir=target.parent))
    try:
        build(tmp)
        if keep is not None and target.is_dir():
            for entry in target.iterdir():
                if not (tmp / entry.name).exists() and keep(entry):
                    copy = shutil.copytree if entry.is_dir() else shutil.copy2
                    copy(entry, tmp / entry.name)
        os.chmod(tmp, 0o755)  # mkdtemp's 0o700 would make the result private
        _fsync_tree(tmp)  # the contents reach the disk before the name points at them
        if not target.exists():
            os.rename(tmp, target)  # atomic; fails if another process created it meanwhile
        elif not _exchange(tmp, target):
            old = tmp.with_name(tmp.name.replace(".tmp-", ".old-", 1))
            os.rename(target, old)
            os.rename(tmp, target)
            shutil.rmtree(old, ignore_errors=True)
        fsync_dir(target.parent)  # and the rename itself survives a power loss
    finally:
        shutil.rmtree(tmp, ignore_errors=True)  # the old contents after an exchange
    return target
