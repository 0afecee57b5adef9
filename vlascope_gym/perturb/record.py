"""The shift record: ``info["shift"]`` / ``info["shifts"]``, frozen once per reset.

A shift wrapper builds its record (``{"type", "level", "params"}``) once, at reset, as a
:class:`FrozenDict` whose nested dicts and lists are frozen too, and hands the same object
out at every step. Nothing can edit it in place, so one step's ``info`` never changes
because a caller edited another's, without the deep copy per step this used to cost
(about 22 us per wrapper per step). The frozen types are ``dict`` and ``list`` subclasses:
they compare equal to plain ones, ``json.dumps`` and ``pickle`` take them, and
``dict(record)`` or ``copy.deepcopy(record)`` give plain, editable copies.
"""

from __future__ import annotations

from typing import Any, NoReturn


def _refuse(self, *args: Any, **kwargs: Any) -> NoReturn:
    raise TypeError(
        f"a shift record is read-only (it is shared by every step of the episode); "
        f"edit a copy instead: dict(record) or copy.deepcopy(record). Got a change to "
        f"{type(self).__name__}"
    )


def thaw(value: Any) -> Any:
    """A plain, editable deep copy of a frozen value."""
    if isinstance(value, dict):
        return {k: thaw(v) for k, v in value.items()}
    if isinstance(value, list):
        return [thaw(v) for v in value]
    if isinstance(value, tuple):
        return tuple(thaw(v) for v in value)
    return value


class _ReadOnly:
    """What the two frozen types share: copies and pickles as the plain type allows."""

    __slots__ = ()
    _plain: type

    def __reduce__(self):
        return (type(self), (self._plain(self),))

    def __copy__(self):
        return self._plain(self)

    def __deepcopy__(self, memo):
        return thaw(self)


class FrozenDict(_ReadOnly, dict):
    """A read-only ``dict`` (see the module docstring)."""

    __slots__ = ()
    _plain = dict
    __setitem__ = __delitem__ = __ior__ = _refuse
    clear = pop = popitem = setdefault = update = _refuse


class FrozenList(_ReadOnly, list):
    """A read-only ``list`` (see the module docstring)."""

    __slots__ = ()
    _plain = list
    __setitem__ = __delitem__ = __iadd__ = __imul__ = _refuse
    append = extend = insert = pop = remove = clear = sort = reverse = _refuse


def freeze(value: Any) -> Any:
    """``value`` with every dict and list in it, at any depth, made read-only."""
    if isinstance(value, dict):
        return FrozenDict({k: freeze(v) for k, v in value.items()})
    if isinstance(value, list):
        return FrozenList(freeze(v) for v in value)
    if isinstance(value, tuple):
        return tuple(freeze(v) for v in value)
    return value


def annotate(info: dict[str, Any], record: FrozenDict) -> dict[str, Any]:
    """Append ``record`` (frozen) to ``info["shifts"]`` and make it ``info["shift"]``."""
    info["shifts"] = [*info.get("shifts", ()), record]
    info["shift"] = record
    return info
