"""The shift taxonomy shared by every part of the package.

The order of :data:`SHIFT_TYPES` is part of the public contract: one-hot encodings,
the columns of ``ood_type.onnx`` and every table use it.
"""

from __future__ import annotations

SHIFT_TYPES: tuple[str, ...] = (
    "background",
    "camera",
    "language",
    "light",
    "noise",
    "layout",
    "robot",
)
"""The seven LIBERO-Plus shift types, in the package-wide order."""

IN_DISTRIBUTION: str = "id"
"""The category label of an unshifted (in-distribution) episode."""

CATEGORIES: tuple[str, ...] = (IN_DISTRIBUTION, *SHIFT_TYPES)
"""Every category a rollout can carry: ``"id"`` followed by the shift types."""

LEVELS: tuple[int, ...] = (1, 2, 3, 4, 5)
"""The protocol's shift levels (``perturb.levels`` says what each means per type)."""


def check_shift_type(name: str) -> str:
    """Return ``name`` if it is one of :data:`SHIFT_TYPES`, else raise a ValueError."""
    if name not in SHIFT_TYPES:
        raise ValueError(f"unknown shift type {name!r}; expected one of {', '.join(SHIFT_TYPES)}")
    return name


def check_category(name: str) -> str:
    """Return ``name`` if it is ``"id"`` or a shift type, else raise a ValueError."""
    if name not in CATEGORIES:
        raise ValueError(f"unknown category {name!r}; expected one of {', '.join(CATEGORIES)}")
    return name
