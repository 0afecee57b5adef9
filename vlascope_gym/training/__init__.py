"""Behaviour cloning of TinyVLA on the oracle's demonstrations (``vlascope bc``).

- :mod:`~vlascope_gym.training.config`: :class:`BCConfig`, the sizes and the optimisation.
- :mod:`~vlascope_gym.training.demo_set`: a demonstration store as training arrays: the
  frames through OpenVLA's inference preprocessing up to (not including) the crop, the
  commands, the tokenized prompts, and a split by initial state.
- :mod:`~vlascope_gym.training.bc`: :func:`train_bc`, next-token cross-entropy on the 7
  action tokens, resumable, seeded; the result is a TinyVLA checkpoint that
  :meth:`~vlascope_gym.agents.OpenVLAAgent.from_pretrained` loads.

``train_bc`` imports torch and transformers when first read; nothing else in the package
imports this one but the command.
"""

from vlascope_gym import lazy

_EXPORTS = {
    "BCConfig": ".config",
    "BCResult": ".bc",
    "DemoSet": ".demo_set",
    "load_demo_set": ".demo_set",
    "train_bc": ".bc",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy.exports(__name__, _EXPORTS)
