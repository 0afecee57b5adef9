"""Behaviour cloning of TinyVLA on the oracle's demonstrations (``vlascope bc``).

- :mod:`~vlascope_gym.training.demo_set`: a demonstration store as training arrays: the
  frames through OpenVLA's inference preprocessing up to (not including) the crop, the
  commands, the tokenized prompts, and a split by initial state.
- :mod:`~vlascope_gym.training.bc`: :class:`BCConfig` and :func:`train_bc`, next-token
  cross-entropy on the 7 action tokens, resumable, seeded; the result is a TinyVLA
  checkpoint that :meth:`~vlascope_gym.agents.OpenVLAAgent.from_pretrained` loads.

Imports torch and transformers; nothing in the package imports this one but the command.
"""

from vlascope_gym.training.bc import BCConfig, BCResult, train_bc
from vlascope_gym.training.demo_set import DemoSet, load_demo_set

__all__ = ["BCConfig", "BCResult", "DemoSet", "load_demo_set", "train_bc"]
