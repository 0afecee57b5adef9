"""Module attributes imported on first access (PEP 562), so that a light import stays light.

``import vlascope_gym.agents`` must not load robosuite or torch, and ``vlascope --help``
none of the heavy stacks, yet ``agents.ScriptedAgent`` and ``baselines.ActProbe`` should
work as plain attributes. A package lists those names with the module that defines each:

>>> from vlascope_gym import lazy
>>> __getattr__, __dir__ = lazy.exports("mypackage", {"OrderedDict": "collections"})
>>> __getattr__("OrderedDict").__name__
'OrderedDict'

The module is imported the first time the name is read (and cached by Python's import
system from then on); ``dir(package)`` lists the names too.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["exports"]


def exports(
    module_name: str,
    names: Mapping[str, str],
    *,
    on_import_error: Callable[[str, ImportError], None] | None = None,
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """The ``__getattr__`` and ``__dir__`` of module ``module_name`` for its lazy ``names``.

    Args:
        module_name: the module's ``__name__``.
        names: attribute -> the module that defines it (absolute, or relative to
            ``module_name`` with a leading dot: ``".actprobe"``).
        on_import_error: called with the attribute and the ImportError when its module
            fails to import, to raise a clearer error (e.g. which extra to install);
            the original error is raised if it returns.
    """

    def __getattr__(name: str) -> Any:
        if name not in names:
            raise AttributeError(f"module {module_name!r} has no attribute {name!r}")
        try:
            module = importlib.import_module(names[name], module_name)
        except ImportError as exc:
            if on_import_error is not None:
                on_import_error(name, exc)
            raise
        return getattr(module, name)

    def __dir__() -> list[str]:
        return sorted({*vars(sys.modules[module_name]), *names})

    return __getattr__, __dir__
