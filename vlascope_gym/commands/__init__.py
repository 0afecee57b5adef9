"""The ``vlascope`` subcommands, one module each: ``collect``, ``train``, ``evaluate``,
``demo``, ``gallery``, ``bench``.

Each module defines ``add_arguments(parser)`` and ``run(args) -> int`` and imports its
heavy stacks (the simulator, torch, scikit-learn, h5py) only inside ``run``, so building
the parsers (``vlascope --help``) stays light; :mod:`vlascope_gym.cli` wires them up.
Shared parts: :mod:`~vlascope_gym.commands.options` (argument types),
:mod:`~vlascope_gym.commands.fitting` and :mod:`~vlascope_gym.commands.store_checks`
(what ``train`` and ``evaluate`` share), :mod:`~vlascope_gym.commands.recording` (what
``collect`` and ``demos`` share), :mod:`~vlascope_gym.commands.baseline_options`
(``evaluate --baselines``).
"""

from __future__ import annotations

__all__ = ["UsageError"]


class UsageError(Exception):
    """A command's arguments are wrong in a way their parsers cannot see alone (e.g. one
    option needs another): reported like argparse's own errors, exit status 2."""
