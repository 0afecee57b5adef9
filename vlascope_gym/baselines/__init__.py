"""Baseline failure predictors and OOD detectors in the same harness as the method.

- :class:`ActProbe`, :class:`SafeMLP`, :class:`SafeLSTM`: the paper's neural baselines
  (PyTorch; the ``vla`` extra). Imported lazily, so ``import vlascope_gym.baselines``
  works without torch and only using one of them needs it.
- :class:`ContextLogistic`: the logistic context baselines (actions; + instruction;
  + predicted type).
- :class:`CosineNearestNeighbourOOD`: the ID-only cosine 1-NN OOD detector.
- :class:`InstructionEncoder`: the offline instruction embedding ActProbe and the
  instruction-context baseline share.
- :func:`evaluate_baselines`: the paper's protocol (leave-one-task-out, inner selection
  on one task by step-60 ROC-AUC, refit, several seeds), by name from :data:`BASELINES`;
  :func:`measure_latency`: scoring latency at fixed steps.

Every failure predictor has ``fit(rollouts)`` (returns self), ``predict_rollout(rollout)``
(offline per-step scores) and ``session(...).update(command, representation, action=None)``
(streaming, O(1) per step); see :mod:`vlascope_gym.baselines.session`.
"""

from __future__ import annotations

from vlascope_gym import lazy

# Every name loads on first use (PEP 562): importing the package, or a light submodule
# such as ``baselines.registry`` for ``vlascope --help``, pulls in neither scikit-learn
# nor torch. The torch-backed classes raise an ImportError that says how to install it.
_EXPORTS = {
    "ActProbe": "actprobe",
    "SafeMLP": "safe",
    "SafeLSTM": "safe",
    "ContextLogistic": "logistic",
    "CosineNearestNeighbourOOD": "cosine_nn",
    "cosine_nn_cross_validate": "cosine_nn",
    "InstructionEncoder": "text",
    "MethodScorer": "latency",
    "measure_latency": "latency",
    "BaselineReport": "protocol",
    "evaluate_baselines": "protocol",
    "BASELINES": "registry",
    "parse_baselines": "registry",
    "BaselineSession": "session",
}


__getattr__, __dir__ = lazy.exports(__name__, {k: f".{m}" for k, m in _EXPORTS.items()})


__all__ = [
    "BASELINES",
    "ActProbe",
    "BaselineReport",
    "BaselineSession",
    "ContextLogistic",
    "CosineNearestNeighbourOOD",
    "InstructionEncoder",
    "MethodScorer",
    "SafeLSTM",
    "SafeMLP",
    "cosine_nn_cross_validate",
    "evaluate_baselines",
    "measure_latency",
    "parse_baselines",
]
