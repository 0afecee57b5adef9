"""Action-prefix features: the paper's Eq. (action_statistics) and (action_feature_vector).

Three views of the same 14 numbers, which agree on every prefix:

* :func:`action_features` computes them from a ``(k, 7)`` block of decoded commands (the
  from-scratch reference);
* :func:`action_feature_prefixes` computes them for every prefix of a rollout at once (what
  training uses);
* :class:`ActionFeatureStream` keeps O(1) running sums and updates them one command at a
  time (what a live session uses).

A command is ``[tx, ty, tz, rx, ry, rz, g]`` as the policy decoded it, before any clipping
or simulator transform; the gripper ``g`` is the raw decoded value and "closed" means
``g > 0`` for the switching rate, as in the paper.
"""

from __future__ import annotations

import math

import numpy as np

COMMAND_DIM = 7
"""Length of a decoded command ``[tx, ty, tz, rx, ry, rz, g]``."""

N_ACTION_FEATURES = 14

ACTION_FEATURE_NAMES: tuple[str, ...] = (
    "gripper_mean",
    "abs_tx",
    "abs_ty",
    "abs_tz",
    "abs_rx",
    "abs_ry",
    "abs_rz",
    "change_tx",
    "change_ty",
    "change_tz",
    "change_rx",
    "change_ry",
    "change_rz",
    "gripper_switch_rate",
)
"""The 14 features in the paper's implementation order ``[g, m_1..m_6, v_1..v_6, rho]``."""

ACTION_FEATURE_GROUPS: dict[str, tuple[int, ...]] = {
    "gripper": (0, 13),
    "translation_magnitude": (1, 2, 3),
    "rotation_magnitude": (4, 5, 6),
    "translation_change": (7, 8, 9),
    "rotation_change": (10, 11, 12),
}
"""Feature indices of each group, as used by the paper's action-feature ablations."""


def _check_commands(commands: np.ndarray, name: str = "commands") -> np.ndarray:
    arr = np.asarray(commands, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != COMMAND_DIM:
        raise ValueError(f"{name} must have shape (k, {COMMAND_DIM}), got {arr.shape}")
    if not np.isfinite(arr).all():
        row = int(np.argwhere(~np.isfinite(arr))[0, 0])
        raise ValueError(f"{name} must be finite; row {row} is {arr[row].tolist()}")
    return arr


def action_features(commands: np.ndarray) -> np.ndarray:
    """The 14 action features of a command prefix, computed from scratch.

    Args:
        commands: ``(k, 7)`` decoded commands of the first ``k`` executed actions, ``k >= 2``.

    Returns:
        ``(14,)`` float64 array in :data:`ACTION_FEATURE_NAMES` order.

    Example:
        >>> import numpy as np
        >>> a = np.array([[0.25, 0, 0, 0, 0, 0, 1.0], [0.75, 0, 0, 0, 0, 0, -1.0]])
        >>> action_features(a)[[0, 1, 7, 13]].tolist()
        [0.0, 0.5, 0.5, 1.0]
    """
    a = _check_commands(commands)
    if len(a) < 2:
        raise ValueError(
            f"action features need k >= 2 commands (k - 1 adjacent pairs), got k = {len(a)}"
        )
    closed = a[:, 6] > 0
    return np.concatenate(
        [
            [a[:, 6].mean()],
            np.abs(a[:, :6]).mean(axis=0),
            np.abs(np.diff(a[:, :6], axis=0)).mean(axis=0),
            [(closed[1:] != closed[:-1]).mean()],
        ]
    )


def action_feature_prefixes(commands: np.ndarray) -> np.ndarray:
    """The action features of every prefix of a rollout at once.

    Row ``k - 1`` holds the features of the prefix of length ``k``; row 0 is NaN (a
    single command has no adjacent pair). Computed from running sums in the same order as
    :class:`ActionFeatureStream`, so the two agree bit for bit.

    Args:
        commands: ``(T, 7)`` decoded commands.

    Returns:
        ``(T, 14)`` float64 array.
    """
    a = _check_commands(commands)
    T = len(a)
    out = np.full((T, N_ACTION_FEATURES), np.nan)
    if T < 2:
        return out
    k = np.arange(1, T + 1, dtype=np.float64)[:, None]
    sums = np.cumsum(np.column_stack([a[:, 6], np.abs(a[:, :6])]), axis=0)
    closed = a[:, 6] > 0
    pair_terms = np.column_stack(
        [np.abs(np.diff(a[:, :6], axis=0)), (closed[1:] != closed[:-1]).astype(np.float64)]
    )
    pair_sums = np.cumsum(pair_terms, axis=0)
    out[:, :7] = sums / k
    out[1:, 7:] = pair_sums / k[:-1]
    return out


class ActionFeatureStream:
    """Running action features, updated one command at a time in O(1).

    Keeps the sums of Eq. (action_statistics) and the previous command; no history.
    :meth:`update` returns the features of the prefix seen so far; with a single command
    the change features and the switching rate are NaN (they need an adjacent pair), the
    magnitudes and the gripper mean are already defined. The sums are plain Python floats
    (a 7-element update is cheaper that way than with NumPy) added in the same order as
    :func:`action_feature_prefixes`, so the two agree bit for bit.

    Example:
        >>> import numpy as np
        >>> stream = ActionFeatureStream()
        >>> _ = stream.update([0.25, 0, 0, 0, 0, 0, 1.0])
        >>> stream.update([0.75, 0, 0, 0, 0, 0, -1.0])[[0, 1, 7, 13]].tolist()
        [0.0, 0.5, 0.5, 1.0]
        >>> stream.k
        2
    """

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forget every command."""
        self.k = 0
        # sums = [sum g, sum |a_1| .. sum |a_6|]; pairs = [sum |da_1| .. sum |da_6|, switches]
        self.sums = [0.0] * 7
        self.pairs = [0.0] * 7
        self._prev = [0.0] * COMMAND_DIM

    @staticmethod
    def check_command(command) -> list[float]:
        """``command`` as a list of 7 floats, or a ValueError naming what is wrong."""
        c = np.asarray(command, dtype=np.float64)
        if c.shape != (COMMAND_DIM,):
            raise ValueError(
                f"command must have shape ({COMMAND_DIM},) [tx, ty, tz, rx, ry, rz, g], "
                f"got {c.shape}"
            )
        values = c.tolist()
        if not all(map(math.isfinite, values)):
            raise ValueError(f"command must be finite, got {values}")
        return values

    def push(self, c: list[float]) -> None:
        """Add a command already checked by :meth:`check_command` (no validation here)."""
        sums, pairs, prev = self.sums, self.pairs, self._prev
        if self.k:
            for j in range(6):
                pairs[j] += abs(c[j] - prev[j])
            pairs[6] += float((c[6] > 0) != (prev[6] > 0))
        sums[0] += c[6]
        for j in range(6):
            sums[j + 1] += abs(c[j])
        self._prev = c
        self.k += 1

    def push_weighted(self, c: list[float], m, w_sums, w_pairs) -> tuple[float, float]:
        """:meth:`push`, also returning ``w_sums . t`` and ``w_pairs . p`` for this command's
        sum terms ``t`` and pair terms ``p``: what a linear model of the features adds.
        ``m`` is ``|c_0| .. |c_5|``, which the caller's range check has computed already.

        The session's hot path, so written out element by element (a third faster than a
        loop in CPython). The sums go into new lists, so the previous ones stay valid as
        they are (the session keeps them as the previous step's state without a copy);
        each sum gets the same additions in the same order as in :meth:`push`, so the two
        leave the same state bit for bit.
        """
        c0, c1, c2, c3, c4, c5, g = c
        m0, m1, m2, m3, m4, m5 = m
        s0, s1, s2, s3, s4, s5, s6 = self.sums
        self.sums = [s0 + g, s1 + m0, s2 + m1, s3 + m2, s4 + m3, s5 + m4, s6 + m5]
        w0, w1, w2, w3, w4, w5, w6 = w_sums  # one unpack is cheaper than seven indexings
        dot_s = w0 * g + w1 * m0 + w2 * m1 + w3 * m2 + w4 * m3 + w5 * m4 + w6 * m5
        k = self.k
        self.k = k + 1
        if not k:
            self._prev = c
            return dot_s, 0.0
        p0, p1, p2, p3, p4, p5, pg = self._prev
        self._prev = c
        v0, v1, v2 = abs(c0 - p0), abs(c1 - p1), abs(c2 - p2)
        v3, v4, v5 = abs(c3 - p3), abs(c4 - p4), abs(c5 - p5)
        q0, q1, q2, q3, q4, q5, q6 = self.pairs
        switch = (g > 0) != (pg > 0)
        self.pairs = [q0 + v0, q1 + v1, q2 + v2, q3 + v3, q4 + v4, q5 + v5, q6 + switch]
        w0, w1, w2, w3, w4, w5, w6 = w_pairs
        dot_p = w0 * v0 + w1 * v1 + w2 * v2 + w3 * v3 + w4 * v4 + w5 * v5
        return dot_s, dot_p + w6 if switch else dot_p

    def update(self, command) -> np.ndarray:
        """Add one ``(7,)`` decoded command and return the ``(14,)`` features of the prefix.

        A rejected command (wrong shape, NaN or inf) raises a ValueError and leaves the
        stream unchanged.
        """
        self.push(self.check_command(command))
        return self.features

    @property
    def features(self) -> np.ndarray:
        """The ``(14,)`` features of the prefix seen so far (NaN before the first command)."""
        return features_from_sums(self.k, self.sums, self.pairs)

    def state(self) -> tuple[int, tuple[float, ...], tuple[float, ...]]:
        """``(k, sums, pairs)`` copied; :func:`features_from_sums` turns it into features."""
        return self.k, tuple(self.sums), tuple(self.pairs)


def features_from_sums(k: int, sums, pairs) -> np.ndarray:
    """The ``(14,)`` features from the running sums of :class:`ActionFeatureStream`."""
    out = np.full(N_ACTION_FEATURES, np.nan)
    if k:
        out[:7] = np.asarray(sums) / k
    if k > 1:
        out[7:] = np.asarray(pairs) / (k - 1)
    return out
