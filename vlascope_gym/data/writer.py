"""Writing rollouts into a store directory, one atomic HDF5 file each."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from vlascope_gym import atomic
from vlascope_gym.data.errors import InvalidRolloutFile, StoreMismatchError
from vlascope_gym.data.frames import check_jpeg_quality, encode_jpeg
from vlascope_gym.data.jsonable import to_jsonable
from vlascope_gym.data.manifest import (
    MANIFEST_NAME,
    StoreManifest,
    check_representation_dtype,
    load_manifest,
)
from vlascope_gym.data.rollout_file import encode_rollout, read_info, rollout_path
from vlascope_gym.scoring.rollout import Rollout


class RolloutWriter:
    """Adds rollouts to a store directory; safe to kill at any moment.

    The directory and its ``dataset.json`` are created at the first write, with the
    dimensions of that rollout; later rollouts must match them. Re-opening an existing
    store checks that the settings given here agree with its ``dataset.json`` (a setting
    left at ``None`` takes the store's value), so a resumed collection cannot mix data of a
    different kind into it. Several writers (processes, machines on a shared file system)
    may add to one directory as long as they write different rollout ids.

    Example:
        >>> import numpy as np, tempfile
        >>> from vlascope_gym.scoring import Rollout
        >>> from vlascope_gym.data import RolloutWriter, RolloutDataset
        >>> d = tempfile.mkdtemp()
        >>> r = Rollout("r0", task_id=0, category="id", instruction="pick up the bowl",
        ...             z0=np.zeros(8), commands=np.zeros((5, 7)),
        ...             representations=np.ones((5, 16)), success=True)
        >>> _ = RolloutWriter(d, agent={"name": "scripted"}).write(r)
        >>> RolloutDataset(d)[0].representations.dtype
        dtype('float16')

    Args:
        path: the store directory.
        representation_dtype: ``"float16"`` (the default for a new store) or ``"float32"``.
        frame_source: the observation key the frames come from (e.g. ``"agentview_image"``);
            required to write frames.
        jpeg_quality: JPEG quality of the stored frames, 1-100.
        agent, env, shifts: JSON-able descriptions stored in (or checked against)
            ``dataset.json``.
        overwrite: replace a rollout that the store already holds. Without it, writing an
            existing valid rollout id raises ``FileExistsError``; a file that fails
            validation is replaced with a warning either way.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        representation_dtype: str | None = None,
        frame_source: str | None = None,
        jpeg_quality: int = 90,
        agent: dict[str, Any] | None = None,
        env: dict[str, Any] | None = None,
        shifts: dict[str, Any] | None = None,
        overwrite: bool = False,
    ) -> None:
        self.path = Path(path)
        if self.path.exists() and not self.path.is_dir():
            raise NotADirectoryError(f"{self.path} is a file; a rollout store is a directory")
        if representation_dtype is not None:
            representation_dtype = check_representation_dtype(representation_dtype)
        if frame_source is not None and not isinstance(frame_source, str):
            raise ValueError(f"frame_source must be an observation key (str), got {frame_source!r}")
        self.representation_dtype = representation_dtype
        self.frame_source = frame_source
        self.jpeg_quality = check_jpeg_quality(jpeg_quality)
        self._config = {
            "agent": None if agent is None else to_jsonable(dict(agent)),
            "env": None if env is None else to_jsonable(dict(env)),
            "shifts": None if shifts is None else to_jsonable(dict(shifts)),
        }
        self.overwrite = bool(overwrite)
        self.manifest: StoreManifest | None = None
        if (self.path / MANIFEST_NAME).exists():
            self._adopt(load_manifest(self.path))

    @property
    def _frames_setting(self) -> dict[str, Any] | None:
        if self.frame_source is None:
            return None
        return {"source": self.frame_source, "jpeg_quality": self.jpeg_quality}

    def _adopt(self, stored: StoreManifest) -> None:
        """Check this writer's settings against an existing manifest and take it over."""
        wanted = {"representation_dtype": self.representation_dtype, **self._config}
        if self.frame_source is not None:
            wanted["frames"] = self._frames_setting
        diffs = [
            f"{name}: the store has {getattr(stored, name)!r}, this writer {value!r}"
            for name, value in wanted.items()
            if value is not None and getattr(stored, name) != value
        ]
        if diffs:
            raise StoreMismatchError(
                f"{self.path / MANIFEST_NAME} disagrees with this writer on "
                + "; ".join(diffs)
                + ". Write to a new directory, or pass the store's settings"
            )
        self.manifest = stored

    def _manifest_for(self, rollout: Rollout) -> StoreManifest:
        if self.manifest is not None:
            return self.manifest
        from vlascope_gym import __version__

        new = StoreManifest(
            z0_dim=int(rollout.z0.shape[0]),
            representation_dim=int(rollout.representations.shape[1]),
            representation_dtype=self.representation_dtype or "float16",
            frames=self._frames_setting,
            agent=self._config["agent"] or {},
            env=self._config["env"] or {},
            shifts=self._config["shifts"] or {},
            created_by=f"vlascope-gym {__version__}",
        )
        self.path.mkdir(parents=True, exist_ok=True)
        try:
            new.save(self.path, exclusive=True)
        except FileExistsError:  # another writer created the store first
            self._adopt(load_manifest(self.path))
            return self.manifest
        self.manifest = new
        return new

    def contains(self, rollout_id: str) -> bool:
        """Whether the store holds a valid rollout file for ``rollout_id``."""
        path = rollout_path(self.path, rollout_id)
        if self.manifest is None and (self.path / MANIFEST_NAME).exists():
            self._adopt(load_manifest(self.path))  # another writer created the store since
        if self.manifest is None or not path.exists():
            return False
        try:
            read_info(path, self.manifest)
        except InvalidRolloutFile:
            return False
        return True

    def write(
        self, rollout: Rollout, *, frames: Sequence[np.ndarray | bytes] | None = None
    ) -> Path:
        """Validate and write one rollout atomically; return its file.

        Args:
            rollout: the record to store (representations are cast to the store's dtype).
            frames: ``T + 1`` frames, as ``(H, W, 3)`` uint8 RGB images or already
                JPEG-encoded bytes: the observation ``reset`` returned, then one per action.

        Raises:
            ValueError: an invalid field, named with the rollout id; nothing is written.
            StoreMismatchError: dimensions that disagree with ``dataset.json``.
            FileExistsError: the rollout id is already stored and ``overwrite`` is off.
        """
        if not isinstance(rollout, Rollout):
            raise TypeError(f"write() takes a scoring.Rollout, got {type(rollout).__name__}")
        path = rollout_path(self.path, rollout.rollout_id)
        jpegs, size = self._encode_frames(rollout.rollout_id, frames)
        manifest = self._manifest_for(rollout)
        data = encode_rollout(rollout, manifest, frames=jpegs, frame_size=size)
        if path.exists():
            try:
                read_info(path, manifest)
            except InvalidRolloutFile as bad:
                warnings.warn(f"replacing invalid rollout file {bad}", stacklevel=2)
            else:
                if not self.overwrite:
                    raise FileExistsError(
                        f"{path} already holds rollout {rollout.rollout_id!r}; pick another "
                        "rollout_id or pass overwrite=True"
                    )
        atomic.atomic_write_bytes(path, data)
        return path

    def _encode_frames(self, rollout_id: str, frames) -> tuple[list[bytes] | None, Any]:
        if frames is None:
            return None, None
        if self.frame_source is None:
            raise ValueError(
                f"rollout {rollout_id}: got frames, but this writer has no frame_source; "
                "pass frame_source='agentview_image' (the observation key) to store them"
            )
        jpegs, size = [], None
        for i, frame in enumerate(frames):
            if isinstance(frame, bytes):
                if not (frame.startswith(b"\xff\xd8") and frame.endswith(b"\xff\xd9")):
                    raise ValueError(f"rollout {rollout_id}: frame {i} is bytes but not a JPEG")
                jpegs.append(frame)
                shape = _jpeg_size(frame) if i == 0 else size
            else:
                frame = np.asarray(frame)
                jpegs.append(encode_jpeg(frame, self.jpeg_quality))
                shape = frame.shape[:2]
            if size is not None and shape != size:
                raise ValueError(
                    f"rollout {rollout_id}: frame {i} is {shape}, frame 0 {size}; all frames "
                    "of a rollout must have one size"
                )
            size = shape
        return jpegs, size

    def remove_partial_files(self, *, older_than_s: float = 3600.0) -> list[Path]:
        """Delete temporary files left by killed writers (see ``atomic.remove_partial_files``)."""
        return atomic.remove_partial_files(self.path, older_than_s=older_than_s)


def _jpeg_size(data: bytes) -> tuple[int, int]:
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError("a frame given as bytes is not a decodable JPEG")
    return tuple(image.shape[:2])
