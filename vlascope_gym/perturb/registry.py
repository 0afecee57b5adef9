"""Shift type -> wrapper class, found from the taxonomy: no list to keep in step.

The wrapper of shift type ``t`` (one of :data:`vlascope_gym.taxonomy.SHIFT_TYPES`) is the
:class:`~vlascope_gym.perturb.base.ShiftWrapper` subclass with ``shift_type == t`` defined
in the module ``vlascope_gym.perturb.<t>``. Adding a shift type is therefore one new module
(the wrapper, its level table and ``describe``) plus its name in the taxonomy;
:func:`~vlascope_gym.perturb.make_shift`, :data:`~vlascope_gym.perturb.SHIFTS`, the level
table and the collection protocol pick it up.
"""

from __future__ import annotations

import functools
import importlib
import inspect

from vlascope_gym.taxonomy import SHIFT_TYPES, check_shift_type


@functools.cache
def shift_class(shift_type: str) -> type:
    """The wrapper class of ``shift_type``; a ValueError for an unknown type, an ImportError
    naming the module to write for a type the taxonomy lists but no module defines."""
    from vlascope_gym.perturb.base import ShiftWrapper

    check_shift_type(shift_type)
    name = f"vlascope_gym.perturb.{shift_type}"
    try:
        module = importlib.import_module(name)
    except ModuleNotFoundError as err:
        if err.name != name:
            raise
        raise ImportError(
            f"shift type {shift_type!r} is in vlascope_gym.taxonomy.SHIFT_TYPES but there is "
            f"no module {name}; write it with a ShiftWrapper subclass whose shift_type is "
            f"{shift_type!r}"
        ) from err
    found = [
        cls
        for _, cls in inspect.getmembers(module, inspect.isclass)
        if issubclass(cls, ShiftWrapper)
        and cls.__module__ == name
        and cls.__dict__.get("shift_type") == shift_type
    ]
    if len(found) != 1:
        raise ImportError(
            f"{name} must define exactly one ShiftWrapper subclass with shift_type = "
            f"{shift_type!r}; it defines {[c.__name__ for c in found] or 'none'}"
        )
    return found[0]


def shift_classes() -> dict[str, type]:
    """Every shift type's wrapper class, in :data:`SHIFT_TYPES` order."""
    return {t: shift_class(t) for t in SHIFT_TYPES}
