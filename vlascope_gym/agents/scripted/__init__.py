"""The scripted agent: the built-in, RGB-driven stand-in for OpenVLA (see :class:`ScriptedAgent`).

Modules, one concept each: :mod:`.camera` (the pinhole camera, nominal by default),
:mod:`.prior` (what it knows about the scene), :mod:`.perception` (objects from colour and
shape), :mod:`.calibration` (the camera refitted to known landmarks), :mod:`.instruction`
(reading LIBERO's wording), :mod:`.grounding` (which bowl is meant), :mod:`.motion` (the
pick-and-place phases), :mod:`.encoders` (the fixed image and text encoders of ``initial``)
and :mod:`.agent` (the policy).
"""

from vlascope_gym.agents.scripted.agent import N_FEATURES, REPRESENTATION_LAYOUT, ScriptedAgent

__all__ = ["ScriptedAgent", "REPRESENTATION_LAYOUT", "N_FEATURES"]
