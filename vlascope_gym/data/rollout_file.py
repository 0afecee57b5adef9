"""One rollout as one HDF5 file: the layout, the encoder and the validating readers.

Layout (format version 1)::

    /                    attribute "meta": one JSON object with format="vlascope-rollout",
                         format_version, rollout_id, task_id, category, success, T,
                         instruction, shift and, when known, level, init_state_id, seed,
                         original_instruction
    /z0                  (2 * d_model,) float32
    /commands            (T, 7) float32, decoded policy commands
    /actions             (T, 7) float32, env actions as executed (absent if not recorded)
    /representations     (T, d_h) float16 (or float32, as dataset.json says)
    /frames/jpeg         (n_bytes,) uint8, T + 1 JPEG images back to back (optional):
    /frames/offsets      (T + 2,) int64; frame 0 is the observation ``reset`` returned,
                         frame k the one after action k. attrs: source, height, width

The metadata is one JSON attribute rather than one HDF5 attribute per field because
opening a store reads every file's metadata, and each HDF5 attribute read costs about as
much as opening the file (measured: validating a file's metadata took 2.1 times longer
with one attribute per field). A key that is absent or null means "unknown" (``None`` in
:class:`~vlascope_gym.scoring.Rollout`). Every array is stored as one chunk with a
Fletcher-32 checksum, so a damaged byte is reported when the array is read instead of
being returned as data.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from vlascope_gym.data import frames as jpeg
from vlascope_gym.data.errors import InvalidRolloutFile, StoreMismatchError
from vlascope_gym.data.jsonable import dumps
from vlascope_gym.data.manifest import COMMAND_DIM, StoreManifest
from vlascope_gym.scoring.rollout import Rollout
from vlascope_gym.taxonomy import CATEGORIES, LEVELS

FILE_FORMAT = "vlascope-rollout"
FILE_FORMAT_VERSION = 1
SUFFIX = ".h5"

_ID_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,199}")


def check_rollout_id(rollout_id: Any) -> str:
    """Return ``rollout_id`` if it can name a file on every platform, else raise."""
    if not isinstance(rollout_id, str) or not _ID_PATTERN.fullmatch(rollout_id):
        raise ValueError(
            f"rollout_id {rollout_id!r} cannot name a file: use 1-200 characters from "
            "A-Z a-z 0-9 . _ - starting with a letter or digit (e.g. 't03-camera-017')"
        )
    return rollout_id


def rollout_path(directory: Path, rollout_id: str) -> Path:
    return Path(directory) / f"{check_rollout_id(rollout_id)}{SUFFIX}"


@dataclass(frozen=True)
class RolloutInfo:
    """A rollout's metadata, read without loading its arrays.

    Attributes mirror :class:`~vlascope_gym.scoring.Rollout`; ``path`` is the file and
    ``n_frames`` the number of stored JPEG frames (0 when none).
    """

    rollout_id: str
    path: Path
    task_id: int
    category: str
    success: bool
    T: int  # noqa: N815 - the paper's name
    instruction: str
    shift: dict[str, Any] = field(default_factory=dict)
    level: int | None = None
    init_state_id: int | None = None
    seed: int | None = None
    original_instruction: str | None = None
    has_actions: bool = False
    n_frames: int = 0
    # sha256 of each array's stored bytes, as the writer recorded them (None: a file from
    # before checksums were written; only the HDF5 chunk checksums protect it then).
    checksums: dict[str, str] | None = None

    @property
    def failed(self) -> bool:
        return not self.success

    @property
    def is_ood(self) -> bool:
        return self.category != "id"


# ---------------------------------------------------------------- writing


def encode_rollout(
    rollout: Rollout,
    manifest: StoreManifest,
    *,
    frames: Sequence[bytes] | None = None,
    frame_size: tuple[int, int] | None = None,
) -> bytes:
    """The bytes of a complete rollout file (built in memory; the caller writes them atomically).

    Args:
        rollout: the record; its dimensions must match ``manifest``.
        manifest: the store's ``dataset.json``.
        frames: ``T + 1`` JPEG images (see :func:`vlascope_gym.data.frames.encode_jpeg`).
        frame_size: ``(height, width)`` of the frames, required with ``frames``.

    Raises:
        ValueError: a field is invalid; the message names the rollout and the field.
        StoreMismatchError: a dimension disagrees with ``manifest``.
    """
    rid = check_rollout_id(rollout.rollout_id)
    where = f"rollout {rid}"
    if rollout.T < 1:
        raise ValueError(f"{where}: has no executed action (T = 0); a rollout has T >= 1")
    if rollout.z0.shape != (manifest.z0_dim,):
        raise StoreMismatchError(
            f"{where}: z0 has shape {rollout.z0.shape}, the store's dataset.json says "
            f"({manifest.z0_dim},)"
        )
    if rollout.representations.shape[1] != manifest.representation_dim:
        raise StoreMismatchError(
            f"{where}: representations have d_h = {rollout.representations.shape[1]}, the "
            f"store's dataset.json says {manifest.representation_dim}"
        )
    if rollout.level is not None and rollout.level not in LEVELS:
        raise ValueError(f"{where}: level must be 1-5 or None, got {rollout.level!r}")
    for name in ("init_state_id", "seed"):
        value = getattr(rollout, name)
        if value is not None and (
            isinstance(value, bool) or not isinstance(value, (int, np.integer))
        ):
            raise ValueError(f"{where}: {name} must be an int or None, got {value!r}")
    # A non-finite value would make every model trained on the store fail: refused here.
    for name in ("z0", "commands", "actions", "representations"):
        value = getattr(rollout, name)
        bad = None if value is None else non_finite(name, value)
        if bad is not None:
            raise ValueError(f"{where}: {bad}; a rollout's arrays must be finite")
    reps = rollout.representations
    with np.errstate(over="ignore"):  # overflow is reported below, with advice
        stored = reps.astype(manifest.representation_dtype, copy=False)
    if stored is not reps and not _same_finiteness(reps, stored):
        raise ValueError(
            f"{where}: representations overflow {manifest.representation_dtype} (largest "
            f"|value| {np.nanmax(np.abs(reps[np.isfinite(reps)])):.4g}); create the store with "
            "representation_dtype='float32'"
        )
    if frames is not None:
        if len(frames) != rollout.T + 1:
            raise ValueError(
                f"{where}: got {len(frames)} frames, expected T + 1 = {rollout.T + 1} (the reset "
                "observation and one after each action)"
            )
        if manifest.frames is None or frame_size is None:
            raise ValueError(
                f"{where}: frames need a store created with frame settings and a frame_size"
            )

    meta: dict[str, Any] = {
        "format": FILE_FORMAT,
        "format_version": FILE_FORMAT_VERSION,
        "rollout_id": rid,
        "task_id": int(rollout.task_id),
        "category": rollout.category,
        "success": bool(rollout.success),
        "T": int(rollout.T),
        "instruction": str(rollout.instruction),
        "shift": rollout.shift or {},
    }
    for name in ("level", "init_state_id", "seed"):
        if getattr(rollout, name) is not None:
            meta[name] = int(getattr(rollout, name))
    if rollout.original_instruction is not None:
        meta["original_instruction"] = str(rollout.original_instruction)

    # The core driver builds the file in memory; nothing reaches the disk until the caller's
    # atomic write, so an interrupted encode leaves no trace.
    arrays = {
        "z0": rollout.z0.astype(np.float32),
        "commands": rollout.commands.astype(np.float32),
        "representations": stored,
    }
    if rollout.actions is not None:
        arrays["actions"] = rollout.actions.astype(np.float32)
    if frames is not None:
        arrays["frames/jpeg"], arrays["frames/offsets"] = jpeg.pack(frames)
    meta["checksums"] = {name: array_checksum(a) for name, a in arrays.items()}
    with h5py.File(f"{rid}-in-memory", "w", driver="core", backing_store=False) as f:
        f.attrs["meta"] = dumps(meta)
        for name in ("z0", "commands", "actions", "representations"):
            if name in arrays:
                _array(f, name, arrays[name])
        if frames is not None:
            group = f.create_group("frames")
            _array(group, "jpeg", arrays["frames/jpeg"])
            _array(group, "offsets", arrays["frames/offsets"])
            group.attrs.update(
                source=manifest.frames["source"],
                height=int(frame_size[0]),
                width=int(frame_size[1]),
            )
        f.flush()
        return f.id.get_file_image()


def non_finite(name: str, data: np.ndarray) -> str | None:
    """Where ``data`` (``(d,)`` or ``(T, d)``) first holds NaN or inf, or None if nowhere.

    Example:
        >>> non_finite("commands", np.array([[0.0, 1.0], [np.nan, 0.0]]))
        'commands at step 2, element 0, is nan'
    """
    a = np.asarray(data)
    if a.size == 0 or np.isfinite(a).all():  # one pass in the common case
        return None
    where = np.argwhere(~np.isfinite(a))[0]
    if a.ndim == 1:
        return f"{name} element {where[0]} is {a[tuple(where)]}"
    return f"{name} at step {where[0] + 1}, element {where[1]}, is {a[tuple(where)]}"


def array_checksum(data: np.ndarray) -> str:
    """sha256 of an array's bytes in C order (what a rollout file's ``checksums`` hold)."""
    return hashlib.sha256(np.ascontiguousarray(data).data).hexdigest()


def _same_finiteness(wide: np.ndarray, narrow: np.ndarray) -> bool:
    """Whether casting ``wide`` to ``narrow``'s dtype created no inf (one pass when all finite)."""
    if np.isfinite(np.max(np.abs(narrow))):
        return True
    return bool(np.array_equal(np.isfinite(narrow), np.isfinite(wide)))


def _array(group: h5py.Group, name: str, data: np.ndarray) -> None:
    kwargs = {"chunks": data.shape, "fletcher32": True} if data.size else {}
    group.create_dataset(name, data=data, **kwargs)


# ---------------------------------------------------------------- reading


class _Bad(Exception):
    """Internal: a validation failure, turned into InvalidRolloutFile with the path."""


def _field(meta: dict[str, Any], name: str, kind: type, *, required: bool = True) -> Any:
    value = meta.get(name)
    if value is None:
        if required:
            raise _Bad(f"metadata has no {name!r}")
        return None
    # bool is an int subclass in Python; neither may stand for the other here.
    if (kind is int and (isinstance(value, bool) or not isinstance(value, int))) or (
        kind is not int and not isinstance(value, kind)
    ):
        raise _Bad(f"metadata {name!r} must be {kind.__name__}, got {value!r}")
    return value


def _hard_link(f: h5py.File, name: str) -> bool:
    """Whether ``name`` exists and every component of it is a hard link inside the file.

    Soft and external links are refused without being followed (following an external
    link opens another file, which may be anything, a FIFO included).
    """
    group = h5py.h5g.open(f.id, b"/")
    parts = name.split("/")
    for i, part in enumerate(parts):
        key = part.encode()
        if not group.links.exists(key):
            return False
        kind = group.links.get_info(key).type
        if kind != h5py.h5l.TYPE_HARD:
            what = "a soft link" if kind == h5py.h5l.TYPE_SOFT else "an external link"
            raise _Bad(
                f"{'/'.join(parts[: i + 1])!r} is {what}; a rollout file must hold its data itself"
            )
        if i < len(parts) - 1:
            group = h5py.h5g.open(group, key)
    return True


def _dataset(f: h5py.File, name: str, shape: tuple[int, ...] | None, dtype: str, *, required=True):
    """Shape and dtype of a dataset through the low-level API (a third of ``f[name]``'s cost).

    Only data stored inside the file is accepted: no links to elsewhere, no external
    storage (raw bytes of any other file), no virtual datasets.
    """
    if not _hard_link(f, name):
        if required:
            raise _Bad(f"missing dataset {name!r}")
        return None
    try:
        d = h5py.h5d.open(f.id, name.encode())
    except KeyError:
        if required:
            raise _Bad(f"missing dataset {name!r}") from None
        return None
    plist = d.get_create_plist()
    if plist.get_external_count():
        raise _Bad(f"dataset {name!r} keeps its data in an external file; refused")
    if plist.get_layout() == h5py.h5d.VIRTUAL:
        raise _Bad(f"dataset {name!r} is a virtual dataset (data from other files); refused")
    if d.dtype != np.dtype(dtype):
        raise _Bad(f"dataset {name!r} has dtype {d.dtype}, expected {dtype}")
    if shape is not None and d.shape != shape:
        raise _Bad(f"dataset {name!r} has shape {d.shape}, expected {shape}")
    return d


def _parse(f: h5py.File, path: Path, manifest: StoreManifest) -> RolloutInfo:
    """Validate everything but the array contents; return the metadata."""
    if "meta" not in f.attrs:
        raise _Bad("not a vlascope rollout file (no 'meta' attribute)")
    raw = f.attrs["meta"]
    try:
        meta = json.loads(raw.decode() if isinstance(raw, bytes) else raw)
    except (TypeError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise _Bad(f"attribute 'meta' is not JSON text ({err})") from None
    if not isinstance(meta, dict) or meta.get("format") != FILE_FORMAT:
        raise _Bad(f"not a vlascope rollout file (meta format is not {FILE_FORMAT!r})")
    version = _field(meta, "format_version", int)
    if version > FILE_FORMAT_VERSION:
        raise _Bad(
            f"format_version {version} is newer than this reader ({FILE_FORMAT_VERSION}); "
            "upgrade vlascope-gym"
        )
    rid = _field(meta, "rollout_id", str)
    if path.name != f"{rid}{SUFFIX}":
        raise _Bad(f"file name does not match its rollout_id {rid!r} (expected {rid}{SUFFIX})")
    category = _field(meta, "category", str)
    if category not in CATEGORIES:
        raise _Bad(f"category {category!r} is not one of {', '.join(CATEGORIES)}")
    T = _field(meta, "T", int)  # noqa: N806
    if T < 1:
        raise _Bad(f"T = {T}; a rollout has at least one action")
    level = _field(meta, "level", int, required=False)
    if level is not None and level not in LEVELS:
        raise _Bad(f"level {level} is not in 1-5")
    shift = _field(meta, "shift", dict)
    checksums = _field(meta, "checksums", dict, required=False)
    if checksums is not None and not all(
        isinstance(v, str) and len(v) == 64 for v in checksums.values()
    ):
        raise _Bad("metadata 'checksums' must map array names to sha256 hex digests")

    _dataset(f, "z0", (manifest.z0_dim,), "float32")
    _dataset(f, "commands", (T, COMMAND_DIM), "float32")
    actions = _dataset(f, "actions", (T, COMMAND_DIM), "float32", required=False)
    reps = _dataset(f, "representations", None, manifest.representation_dtype)
    if reps.shape != (T, manifest.representation_dim):
        if len(reps.shape) == 2 and reps.shape[0] == T:
            raise _Bad(
                f"representations have d_h = {reps.shape[1]}, dataset.json says "
                f"{manifest.representation_dim}"
            )
        raise _Bad(
            f"dataset 'representations' has shape {reps.shape}, expected "
            f"({T}, {manifest.representation_dim})"
        )
    n_frames = 0
    jpeg_data = _dataset(f, "frames/jpeg", None, "uint8", required=False)
    if jpeg_data is not None:
        _dataset(f, "frames/offsets", (T + 2,), "int64")
        offsets = f["frames/offsets"][()]
        n_bytes = jpeg_data.shape[0] if len(jpeg_data.shape) == 1 else -1
        if offsets[0] != 0 or np.any(np.diff(offsets) <= 0) or offsets[-1] != n_bytes:
            raise _Bad("frames/offsets do not partition frames/jpeg into non-empty images")
        n_frames = T + 1
    return RolloutInfo(
        rollout_id=rid,
        path=path,
        task_id=_field(meta, "task_id", int),
        category=category,
        success=_field(meta, "success", bool),
        T=T,
        instruction=_field(meta, "instruction", str),
        shift=shift,
        level=level,
        init_state_id=_field(meta, "init_state_id", int, required=False),
        seed=_field(meta, "seed", int, required=False),
        original_instruction=_field(meta, "original_instruction", str, required=False),
        has_actions=actions is not None,
        n_frames=n_frames,
        checksums=checksums,
    )


def _open(path: Path) -> h5py.File:
    try:
        return h5py.File(path, "r")
    except FileNotFoundError:
        raise InvalidRolloutFile(path, "file not found (deleted since it was listed?)") from None
    except OSError as err:
        raise InvalidRolloutFile(path, f"not a readable HDF5 file ({err})") from None


@contextmanager
def _checked(path: Path, manifest: StoreManifest) -> Iterator[tuple[h5py.File, RolloutInfo]]:
    """Open and validate a rollout file; any problem inside becomes InvalidRolloutFile."""
    with _open(path) as f:
        try:
            yield f, _parse(f, path, manifest)
        except InvalidRolloutFile:
            raise
        except _Bad as bad:
            raise InvalidRolloutFile(path, str(bad)) from None
        except (OSError, KeyError, ValueError, TypeError) as err:
            raise InvalidRolloutFile(path, f"unreadable structure ({err})") from None


def _read_all(group: h5py.Group, name: str, checksums: dict[str, str] | None = None) -> np.ndarray:
    try:
        data = group[name][()]
    except OSError as err:  # a Fletcher-32 mismatch or a truncated chunk
        raise _Bad(f"dataset {name!r} is damaged ({err})") from None
    bad = non_finite(name, data) if data.dtype.kind == "f" else None
    if bad is not None:  # written by another tool, or edited: unusable for scoring
        raise _Bad(f"{bad}; a rollout's arrays must be finite")
    if checksums is not None:
        if name not in checksums:
            raise _Bad(f"metadata 'checksums' has no entry for dataset {name!r}")
        if array_checksum(data) != checksums[name]:
            raise _Bad(
                f"dataset {name!r} does not match its sha256 in the metadata (the file was "
                "modified after it was written)"
            )
    return data


def read_info(
    path: Path | str, manifest: StoreManifest, *, verify_data: bool = False
) -> RolloutInfo:
    """Validate one rollout file against ``manifest`` and return its metadata.

    With ``verify_data`` every array is read as well, which checks its checksum.

    Raises:
        InvalidRolloutFile: naming the file and what is wrong with it.
    """
    with _checked(Path(path), manifest) as (f, info):
        if verify_data:
            for name in ("z0", "commands", "actions", "representations", "frames/jpeg"):
                if name in f:
                    _read_all(f, name, info.checksums)
    return info


def read_rollout(
    path: Path | str, manifest: StoreManifest, *, representation_dtype: Any = None
) -> Rollout:
    """Load one rollout file as a :class:`~vlascope_gym.scoring.Rollout` (all arrays in memory).

    Representations keep the stored dtype unless ``representation_dtype`` is given.

    Raises:
        InvalidRolloutFile: naming the file and what is wrong with it.
    """
    with _checked(Path(path), manifest) as (f, info):
        sums = info.checksums
        arrays = {n: _read_all(f, n, sums) for n in ("z0", "commands", "representations")}
        actions = _read_all(f, "actions", sums) if info.has_actions else None
    reps = arrays["representations"]
    if representation_dtype is not None:
        reps = reps.astype(representation_dtype, copy=False)
    return Rollout(
        rollout_id=info.rollout_id,
        task_id=info.task_id,
        category=info.category,
        instruction=info.instruction,
        z0=arrays["z0"],
        commands=arrays["commands"],
        representations=reps,
        success=info.success,
        shift=info.shift,
        level=info.level,
        init_state_id=info.init_state_id,
        seed=info.seed,
        actions=actions,
        original_instruction=info.original_instruction,
    )


def read_frames(path: Path | str, manifest: StoreManifest) -> np.ndarray:
    """Decode a rollout file's frames into ``(T + 1, H, W, 3)`` uint8 RGB.

    Raises:
        InvalidRolloutFile: the file is invalid or has no frames.
    """
    with _checked(Path(path), manifest) as (f, info):
        if not info.n_frames:
            raise _Bad("has no frames (recorded without record_frames=True)")
        return jpeg.unpack(_read_all(f, "frames/jpeg", info.checksums), f["frames/offsets"][()])
