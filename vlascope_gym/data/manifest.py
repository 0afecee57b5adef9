"""``dataset.json``: what every rollout file in a store directory has in common.

It names the format version, the dimensions every file must have, the dtype of the stored
representations, whether and how frames are stored, and free-form descriptions of the
agent, the env and the shift protocol that produced the rollouts (JSON objects; the
collector and the recorder fill them in). Readers check every rollout file against it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vlascope_gym.atomic import atomic_write_bytes
from vlascope_gym.data.errors import RolloutStoreError
from vlascope_gym.data.jsonable import to_jsonable

MANIFEST_NAME = "dataset.json"
STORE_FORMAT = "vlascope-rollout-store"
STORE_FORMAT_VERSION = 1
REPRESENTATION_DTYPES = ("float16", "float32")
COMMAND_DIM = 7


@dataclass(frozen=True)
class StoreManifest:
    """The contents of ``dataset.json``.

    Attributes:
        z0_dim: length of ``z0`` (``2 * d_model``; 8192 for OpenVLA).
        representation_dim: ``d_h`` (4096 for OpenVLA).
        representation_dtype: ``"float16"`` (default; halves the store, and the paper's
            features average thousands of values) or ``"float32"``.
        frames: ``None`` when no frames are stored, else ``{"source": obs key,
            "jpeg_quality": int}``.
        agent, env, shifts: JSON descriptions of what produced the rollouts.
        format_version: the store format; readers refuse newer versions.
        created_by: the package version that created the store (informational).
    """

    z0_dim: int
    representation_dim: int
    representation_dtype: str = "float16"
    frames: dict[str, Any] | None = None
    agent: dict[str, Any] = field(default_factory=dict)
    env: dict[str, Any] = field(default_factory=dict)
    shifts: dict[str, Any] = field(default_factory=dict)
    format_version: int = STORE_FORMAT_VERSION
    created_by: str = ""

    def __post_init__(self) -> None:
        for name in ("z0_dim", "representation_dim"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        check_representation_dtype(self.representation_dtype)
        if self.frames is not None:
            if not isinstance(self.frames, dict) or not isinstance(self.frames.get("source"), str):
                raise ValueError(
                    f"frames must be None or {{'source': str, ...}}, got {self.frames!r}"
                )
        for name in ("agent", "env", "shifts"):
            object.__setattr__(self, name, to_jsonable(dict(getattr(self, name) or {})))

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": STORE_FORMAT,
            "format_version": self.format_version,
            "created_by": self.created_by,
            "dimensions": {
                "z0": int(self.z0_dim),
                "representation": int(self.representation_dim),
                "command": COMMAND_DIM,
                "action": COMMAND_DIM,
            },
            "representation_dtype": self.representation_dtype,
            "frames": to_jsonable(self.frames),
            "agent": self.agent,
            "env": self.env,
            "shifts": self.shifts,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any], *, source: str = MANIFEST_NAME) -> StoreManifest:
        """Parse a ``dataset.json`` object; raise :class:`RolloutStoreError` naming ``source``."""

        def bad(reason: str) -> RolloutStoreError:
            return RolloutStoreError(f"{source}: {reason}")

        if not isinstance(d, dict) or d.get("format") != STORE_FORMAT:
            raise bad(f'not a rollout store manifest (expected "format": "{STORE_FORMAT}")')
        version = d.get("format_version")
        if not isinstance(version, int) or version < 1:
            raise bad(f"format_version must be a positive int, got {version!r}")
        if version > STORE_FORMAT_VERSION:
            raise bad(
                f"format_version {version} was written by a newer vlascope-gym; this one reads "
                f"up to {STORE_FORMAT_VERSION}: upgrade vlascope-gym"
            )
        dims = d.get("dimensions")
        if not isinstance(dims, dict):
            raise bad('missing "dimensions" object')
        for key in ("command", "action"):
            if dims.get(key, COMMAND_DIM) != COMMAND_DIM:
                raise bad(f"dimensions.{key} is {dims[key]!r}; this format has {COMMAND_DIM}")
        try:
            return cls(
                z0_dim=dims.get("z0"),
                representation_dim=dims.get("representation"),
                representation_dtype=d.get("representation_dtype"),
                frames=d.get("frames"),
                agent=d.get("agent") or {},
                env=d.get("env") or {},
                shifts=d.get("shifts") or {},
                format_version=version,
                created_by=str(d.get("created_by", "")),
            )
        except (TypeError, ValueError) as err:
            raise bad(str(err)) from None

    def save(self, directory: Path, *, exclusive: bool = False) -> Path:
        """Write ``directory/dataset.json`` atomically; return its path.

        With ``exclusive``, raise ``FileExistsError`` instead of replacing an existing one.
        """
        path = Path(directory) / MANIFEST_NAME
        text = json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n"
        atomic_write_bytes(path, text.encode(), exclusive=exclusive)
        return path


def check_representation_dtype(dtype: Any) -> str:
    """Return the dtype's name if the store can hold representations in it, else raise."""
    try:
        name = np.dtype(dtype).name
    except TypeError:
        name = None
    if name not in REPRESENTATION_DTYPES:
        raise ValueError(
            f"representation_dtype must be one of {', '.join(REPRESENTATION_DTYPES)}, got {dtype!r}"
        )
    return name


def load_manifest(directory: Path | str) -> StoreManifest:
    """Read and validate ``directory/dataset.json``.

    Raises:
        FileNotFoundError: the directory has no ``dataset.json`` (it is not a store yet).
        RolloutStoreError: the file is not valid JSON or not a store manifest.
    """
    path = Path(directory) / MANIFEST_NAME
    if not path.is_file():
        raise FileNotFoundError(
            f"{path} not found: {directory} is not a rollout store (a store directory holds "
            f"{MANIFEST_NAME} and one .h5 file per rollout)"
        )
    try:
        d = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise RolloutStoreError(f"{path}: not valid JSON ({err})") from None
    return StoreManifest.from_dict(d, source=str(path))
