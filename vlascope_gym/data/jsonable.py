"""Conversion of configuration values and shift parameters to plain JSON values.

Shift parameters and agent or env configurations hold numpy scalars and arrays, tuples and
paths; the store keeps them as JSON so that any tool can read them. The conversion is
lossy in documented ways only: arrays and tuples become lists, numpy scalars Python
numbers, paths strings. Objects with no JSON form are described by their class name (never
their ``repr``, which may hold a memory address and would make two equal configurations
compare unequal).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import PurePath
from typing import Any

import numpy as np


def to_jsonable(value: Any) -> Any:
    """Return ``value`` as nested dicts, lists, str, int, float, bool and None.

    Non-finite floats become the strings ``"nan"``, ``"inf"``, ``"-inf"``: strict JSON has no
    literal for them.
    """
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, (float, np.floating)):
        x = float(value)
        return x if math.isfinite(x) else str(x)
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        items = sorted(value, key=repr) if isinstance(value, (set, frozenset)) else value
        return [to_jsonable(v) for v in items]
    if isinstance(value, PurePath):
        return str(value)
    if isinstance(value, type):
        return f"{value.__module__}.{value.__qualname__}"
    cls = type(value)
    return {"class": f"{cls.__module__}.{cls.__qualname__}"}


def dumps(value: Any, **kwargs: Any) -> str:
    """``json.dumps`` of :func:`to_jsonable`, strict (no NaN literals)."""
    return json.dumps(to_jsonable(value), allow_nan=False, **kwargs)
