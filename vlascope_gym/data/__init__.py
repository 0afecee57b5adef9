"""The rollout store: one HDF5 file per rollout plus ``dataset.json``, written atomically.

>>> from vlascope_gym.data import RolloutDataset, RolloutWriter, list_rollout_ids

A store directory holds ``dataset.json`` (format version, dimensions, representation
dtype, agent / env / shift configuration) and one ``<rollout_id>.h5`` per finished rollout;
see :mod:`vlascope_gym.data.rollout_file` for the file layout. Files appear atomically
(temporary file, fsync, rename, directory fsync), so a collection killed at any moment
leaves only complete rollouts under ``*.h5`` names.
"""

from vlascope_gym.atomic import remove_partial_files
from vlascope_gym.data.dataset import RolloutDataset, list_rollout_ids
from vlascope_gym.data.errors import (
    InvalidRolloutFile,
    RolloutStoreError,
    SkippedRolloutWarning,
    StoreMismatchError,
)
from vlascope_gym.data.manifest import MANIFEST_NAME, StoreManifest, load_manifest
from vlascope_gym.data.rollout_file import RolloutInfo, read_info, read_rollout
from vlascope_gym.data.writer import RolloutWriter

__all__ = [
    "MANIFEST_NAME",
    "InvalidRolloutFile",
    "RolloutDataset",
    "RolloutInfo",
    "RolloutStoreError",
    "RolloutWriter",
    "SkippedRolloutWarning",
    "StoreManifest",
    "StoreMismatchError",
    "list_rollout_ids",
    "load_manifest",
    "read_info",
    "read_rollout",
    "remove_partial_files",
]
