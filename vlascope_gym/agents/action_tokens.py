"""OpenVLA's action-token scheme: 7 discretised action dimensions as the top 256 text tokens.

OpenVLA (Kim et al., 2024) normalises each action dimension to [-1, 1] with the training set's
1st/99th percentiles, cuts [-1, 1] into 255 uniform bins (the edges are
``linspace(-1, 1, 256)``), and writes bin ``i`` as the text token ``32000 - 1 - i``: the least
used 256 ids of Llama-2's 32000-token vocabulary. Decoding inverts this exactly as
``OpenVLAForActionPrediction.predict_action`` does (``modeling_prismatic.py``)::

    idx = clip(32000 - token_id - 1, 0, 254)        # 255 bin centres, index 254 is the last
    u = bin_centers[idx]
    a = where(mask, q01 + (u + 1) / 2 * (q99 - q01), u)

The checkpoint's ``norm_stats[key]["action"]["mask"]`` excludes the gripper from the affine
map, so the decoded gripper is the raw bin centre (trained range [0, 1], 1 = open). OpenVLA's
LIBERO runtime then maps it to robosuite's convention (-1 open, +1 close) with
``normalize_gripper_action(binarize=True)`` (``sign(2g - 1)``) followed by
``invert_gripper_action`` (negation): ``-sign(2g - 1)``.

Only numpy here, so the scheme is usable (and testable) without torch.

Example:
    >>> import numpy as np
    >>> from vlascope_gym.agents.action_tokens import ActionTokenizer
    >>> scheme = ActionTokenizer()
    >>> ids = scheme.encode(np.array([-1.0, 0.0, 1.0]))
    >>> ids.tolist()
    [31999, 31872, 31744]
    >>> np.round(scheme.decode(ids), 4).tolist()
    [-0.9961, 0.0, 0.9961]
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

LLAMA_VOCAB_SIZE = 32000
"""Size of Llama-2's text vocabulary; action tokens count down from its top."""

N_ACTION_BINS = 256
"""Number of bin *edges* in OpenVLA (``config.n_action_bins``); there are 255 bin centres."""

EMPTY_TOKEN_ID = 29871
"""Llama-2's ``"▁"`` token, which OpenVLA appends after ``"Out:"`` to match training inputs."""


class ActionTokenizer:
    """Maps between normalised actions in [-1, 1] and OpenVLA's action-token ids.

    Args:
        vocab_size: size of the text vocabulary without padding (OpenVLA:
            ``text_config.vocab_size - pad_to_multiple_of`` = 32000).
        n_bins: number of bin edges (``config.n_action_bins``, 256).
    """

    def __init__(self, vocab_size: int = LLAMA_VOCAB_SIZE, n_bins: int = N_ACTION_BINS) -> None:
        if int(n_bins) < 2:
            raise ValueError(f"n_bins must be at least 2 bin edges, got {n_bins}")
        if int(vocab_size) <= int(n_bins):
            raise ValueError(
                f"vocab_size ({vocab_size}) must exceed n_bins ({n_bins}): the action tokens are "
                "the top n_bins ids of the text vocabulary"
            )
        self.vocab_size = int(vocab_size)
        self.n_bins = int(n_bins)
        self.bins = np.linspace(-1.0, 1.0, self.n_bins)
        self.bin_centers = (self.bins[:-1] + self.bins[1:]) / 2.0

    @property
    def first_token_id(self) -> int:
        """Lowest id an action token can take (``vocab_size - n_bins``)."""
        return self.vocab_size - self.n_bins

    def decode(self, token_ids: np.ndarray) -> np.ndarray:
        """Token ids -> normalised actions (bin centres), clipping out-of-range ids as OpenVLA."""
        ids = np.asarray(token_ids, dtype=np.int64)
        idx = np.clip(self.vocab_size - ids - 1, 0, len(self.bin_centers) - 1)
        return self.bin_centers[idx]

    def encode(self, normalized: np.ndarray) -> np.ndarray:
        """Normalised actions in [-1, 1] -> token ids (OpenVLA's training-side tokenisation).

        Values are clipped to [-1, 1] and binned with ``np.digitize`` against the edges, as
        OpenVLA's ``ActionTokenizer`` does, so ``decode(encode(x))`` is the centre of x's bin
        (x = 1.0 lands past the last edge, on ``first_token_id``, which decodes into bin 254).
        """
        x = np.clip(np.asarray(normalized, dtype=np.float64), -1.0, 1.0)
        return self.vocab_size - np.digitize(x, self.bins)


def action_stats(norm_stats: Mapping[str, Any], unnorm_key: str) -> dict[str, np.ndarray]:
    """``norm_stats[unnorm_key]["action"]`` as arrays ``q01``, ``q99``, ``mask``, validated.

    ``mask`` defaults to all-True, as in ``predict_action``, when the checkpoint has none.
    """
    if unnorm_key not in norm_stats:
        raise KeyError(
            f"unnorm_key {unnorm_key!r} is not in the checkpoint's norm_stats; "
            f"available keys: {sorted(norm_stats)}"
        )
    entry = norm_stats[unnorm_key]
    stats = entry.get("action") if isinstance(entry, Mapping) else None
    if not isinstance(stats, Mapping) or "q01" not in stats or "q99" not in stats:
        raise ValueError(
            f"norm_stats[{unnorm_key!r}] must hold an 'action' dict with 'q01' and 'q99' lists "
            "(OpenVLA's dataset_statistics.json layout)"
        )
    where = f"norm_stats[{unnorm_key!r}]['action']"
    q01 = _bounds(stats["q01"], f"{where}['q01']")
    q99 = _bounds(stats["q99"], f"{where}['q99']")
    raw_mask = stats.get("mask")
    if raw_mask is None:
        mask = np.ones_like(q01, dtype=bool)
    else:
        # bool("false") is True: a string or a number would silently flip the gripper.
        if not isinstance(raw_mask, (list, tuple)) or not all(
            isinstance(m, (bool, np.bool_)) for m in raw_mask
        ):
            raise ValueError(f"{where}['mask'] must be a list of true/false, got {raw_mask!r}")
        mask = np.array(raw_mask, dtype=bool)
    if q01.shape != q99.shape or q01.shape != mask.shape:
        raise ValueError(
            f"{where} q01, q99 and mask must be 1-D of equal length, got {q01.shape}, "
            f"{q99.shape}, {mask.shape}"
        )
    if np.any(q01 > q99):
        j = int(np.flatnonzero(q01 > q99)[0])
        raise ValueError(f"{where}: q01[{j}] = {q01[j]} exceeds q99[{j}] = {q99[j]}")
    return {"q01": q01, "q99": q99, "mask": mask}


MAX_ACTION_BOUND = 1e3
"""Largest |q01|, |q99| accepted: commands are normalised deltas (about [-1, 1])."""


def _bounds(values: Any, where: str) -> np.ndarray:
    """A 1-D list of finite numbers within MAX_ACTION_BOUND, or a ValueError naming it."""
    ok = isinstance(values, (list, tuple, np.ndarray)) and all(
        isinstance(v, (int, float, np.number)) and not isinstance(v, (bool, np.bool_))
        for v in np.asarray(values, dtype=object).reshape(-1)
    )
    q = np.asarray(values, dtype=np.float64) if ok else None
    if q is None or q.ndim != 1 or len(q) == 0:
        raise ValueError(f"{where} must be a non-empty list of numbers, got {values!r}")
    bad = np.flatnonzero(~np.isfinite(q) | (np.abs(q) > MAX_ACTION_BOUND))
    if len(bad):
        j = int(bad[0])
        raise ValueError(
            f"{where}[{j}] is {q[j]}, expected a finite number with |value| <= "
            f"{MAX_ACTION_BOUND:g} (an action quantile)"
        )
    return q


def normalize(command: np.ndarray, stats: Mapping[str, np.ndarray]) -> np.ndarray:
    """OpenVLA's training-side ``BOUNDS_Q99`` normalisation, the inverse of
    :func:`unnormalize`: ``clip(2 (a - q01) / (q99 - q01 + 1e-8) - 1, -1, 1)`` where
    ``mask``, else ``a`` as it is (the gripper)."""
    a = np.asarray(command, dtype=np.float64)
    q01, q99 = stats["q01"], stats["q99"]
    scaled = np.clip(2.0 * (a - q01) / (q99 - q01 + 1e-8) - 1.0, -1.0, 1.0)
    return np.where(stats["mask"], scaled, a)


def dataset_statistics(trajectories: list[np.ndarray], normalize_gripper: bool = False) -> dict:
    """OpenVLA's ``dataset_statistics.json`` entry for a set of ``(T, 7)`` command arrays:
    per-dimension ``mean``, ``std``, ``max``, ``min``, ``q01`` and ``q99`` over every
    transition (as ``get_dataset_statistics`` computes them), the normalisation ``mask``
    (every dimension but the gripper, whose [0, 1] value is binned as it is), and the counts.
    """
    if not trajectories:
        raise ValueError("dataset_statistics needs at least one trajectory")
    for i, t in enumerate(trajectories):
        t = np.asarray(t)
        if t.ndim != 2 or t.shape[1] != 7 or len(t) == 0:
            raise ValueError(f"trajectory {i} must be a non-empty (T, 7) array, got {t.shape}")
        if not np.all(np.isfinite(t)):
            raise ValueError(f"trajectory {i} has non-finite commands")
    actions = np.concatenate([np.asarray(t, dtype=np.float64) for t in trajectories])
    mask = [True] * 6 + [bool(normalize_gripper)]
    return {
        "action": {
            "mean": actions.mean(0).tolist(),
            "std": actions.std(0).tolist(),
            "max": actions.max(0).tolist(),
            "min": actions.min(0).tolist(),
            "q01": np.quantile(actions, 0.01, axis=0).tolist(),
            "q99": np.quantile(actions, 0.99, axis=0).tolist(),
            "mask": mask,
        },
        "num_transitions": int(len(actions)),
        "num_trajectories": int(len(trajectories)),
    }


def unnormalize(normalized: np.ndarray, stats: Mapping[str, np.ndarray]) -> np.ndarray:
    """Restore the command scale: ``q01 + (u + 1) / 2 * (q99 - q01)`` where ``mask``, else u."""
    u = np.asarray(normalized, dtype=np.float64)
    q01, q99 = stats["q01"], stats["q99"]
    return np.where(stats["mask"], 0.5 * (u + 1.0) * (q99 - q01) + q01, u)


def env_action(command: np.ndarray) -> np.ndarray:
    """Decoded 7-D command -> robosuite env action: first six as is, gripper ``-sign(2g - 1)``.

    No clipping: robosuite's OSC controller clips to [-1, 1] itself, as in OpenVLA's runtime.
    """
    command = np.asarray(command, dtype=np.float64)
    if command.shape != (7,):
        raise ValueError(f"command must have shape (7,), got {command.shape}")
    action = command.copy()
    action[-1] = -np.sign(2.0 * command[-1] - 1.0)
    return action.astype(np.float32)
