"""What the rollout store raises and warns when a directory or file is not what it should be."""

from __future__ import annotations

from pathlib import Path


class RolloutStoreError(ValueError):
    """Base class: a store directory or file is not usable as asked."""


class InvalidRolloutFile(RolloutStoreError):  # noqa: N818 - reads as a description of the file
    """A rollout file that cannot be read or does not match its dataset.

    Attributes:
        path: the offending file.
        reason: what is wrong with it, in words.
    """

    def __init__(self, path: Path | str, reason: str) -> None:
        self.path = Path(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")

    def __reduce__(self):  # keep both fields when sent between processes
        return (type(self), (self.path, self.reason))


class StoreMismatchError(RolloutStoreError):
    """A writer's configuration or a rollout's dimensions disagree with ``dataset.json``."""


class SkippedRolloutWarning(UserWarning):
    """A rollout file was skipped because it is invalid (non-strict reading)."""
