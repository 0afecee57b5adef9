"""Baseline failure predictors and OOD detectors in the same harness as the method.

- :class:`ActProbe`, :class:`SafeMLP`, :class:`SafeLSTM`: the paper's neural baselines
  (PyTorch; the ``vla`` extra). Imported lazily, so ``import vlascope_gym.baselines``
  works without torch and only using one of them needs it.
- :class:`CosineNearestNeighbourOOD`: the ID-only cosine 1-NN OOD detector.
- :class:`InstructionEncoder`: the offline instruction embedding they share.

Every failure predictor has ``fit(rollouts)`` (returns self), ``predict_rollout(rollout)``
(offline per-step scores) and ``session(...).update(command, representation, action=None)``
(streaming, O(1) per step); see :mod:`vlascope_gym.baselines.session`.
"""

from __future__ import annotations

import importlib

from vlascope_gym.baselines.cosine_nn import CosineNearestNeighbourOOD, cosine_nn_cross_validate
from vlascope_gym.baselines.session import BaselineSession
from vlascope_gym.baselines.text import InstructionEncoder

_NEURAL = {
    "ActProbe": "vlascope_gym.baselines.actprobe",
    "SafeMLP": "vlascope_gym.baselines.safe",
    "SafeLSTM": "vlascope_gym.baselines.safe",
}


def __getattr__(name: str):
    # The torch-backed classes load on first use; the ImportError for a missing torch
    # (raised by baselines.neural) says how to install it.
    if name in _NEURAL:
        return getattr(importlib.import_module(_NEURAL[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "ActProbe",
    "BaselineSession",
    "CosineNearestNeighbourOOD",
    "InstructionEncoder",
    "SafeLSTM",
    "SafeMLP",
    "cosine_nn_cross_validate",
]
