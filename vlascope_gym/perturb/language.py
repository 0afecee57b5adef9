"""The language shift: the instruction the policy reads, reworded without changing the task."""

from __future__ import annotations

import string
from typing import Any

import gymnasium as gym
import numpy as np

from vlascope_gym.perturb.base import ADAPTER_HINT, ShiftWrapper, check_subset
from vlascope_gym.perturb.rewrite import KINDS, Rewrite, rewrite_pool

LANGUAGE_LEVELS: dict[int, tuple[float, float]] = {
    1: (0.0, 0.15),
    2: (0.15, 0.30),
    3: (0.30, 0.45),
    4: (0.45, 0.60),
    5: (0.60, 1.0),
}
"""Bands of *departure* (1 - word-level similarity ratio to the original instruction, see
:mod:`vlascope_gym.perturb.rewrite`): level 1 is a polite word or one synonym, level 5
rewrites most of the sentence."""

REWRITE_CHARSET = frozenset(string.ascii_letters + string.digits + " ,.;:'?!-")
"""Every character a rewrite may contain."""
REWRITE_MAX_LENGTH = 512


def choose_rewrite(
    instruction: str, level: int, u: float, kinds: tuple[str, ...] = KINDS
) -> Rewrite:
    """The rewrite of ``instruction`` at ``level`` picked by ``u`` in [0, 1).

    Candidates are the pool's rewrites made only of ``kinds`` whose departure lies in
    the level's band; if none does (a short instruction outside the ten tasks has few
    strong rewrites), the candidates nearest the band.
    """
    lo, hi = LANGUAGE_LEVELS[level]
    pool = [r for r in rewrite_pool(instruction) if set(r.kinds) <= set(kinds)]
    if not pool:
        raise ValueError(
            f"no rewrite of {instruction!r} uses only the kinds {kinds}; instructions "
            f"outside the LIBERO-Spatial template allow {('synonym', 'context', 'polite')}"
        )
    band = [r for r in pool if lo <= r.departure < hi or (hi >= 1.0 and r.departure >= lo)]
    if not band:
        gap = [max(lo - r.departure, r.departure - hi, 0.0) for r in pool]
        band = [r for r, g in zip(pool, gap, strict=True) if g == min(gap)]
    return band[min(int(u * len(band)), len(band) - 1)]


class LanguageShift(ShiftWrapper):
    """Rewrites ``obs["instruction"]``, the instruction the policy reads, at every reset.

    The rewrite comes from a deterministic engine (:mod:`vlascope_gym.perturb.rewrite`) in
    LIBERO-Plus's four kinds (synonyms, functional descriptions, added context, polite or
    indirect requests); it keeps the task: the same target bowl, the same goal. The level
    is how far the wording departs from the original (word-level similarity bands, see
    :data:`LANGUAGE_LEVELS`). ``info["instruction"]`` and
    ``info["original_instruction"]`` keep the env's own wording (the task's), and
    ``info["shift"]["params"]`` holds both. Nothing else changes: images, state and rewards
    are the inner env's.

    Args:
        env: an env with a Dict observation holding a Text ``"instruction"``.
        level: 1 (a polite word or a synonym) to 5 (most of the sentence reworded).
        kinds: the kinds of rewrite allowed (default: all four).

    Example:
        >>> import gymnasium as gym, vlascope_gym
        >>> from vlascope_gym.perturb import LanguageShift
        >>> env = LanguageShift(gym.make("vlascope/LiberoSpatial-v0", camera_size=64), level=4)
        >>> obs, info = env.reset(seed=0)
        >>> obs["instruction"] != info["original_instruction"]
        True
    """

    shift_type = "language"
    levels = LANGUAGE_LEVELS

    @classmethod
    def describe(cls, level: int) -> str:
        lo, hi = LANGUAGE_LEVELS[level]
        return f"word departure {lo:g}-{hi:g} from LIBERO's wording"

    def __init__(self, env: gym.Env, level: int, *, kinds: tuple[str, ...] = KINDS):
        kinds = check_subset("kinds", kinds, KINDS)
        super().__init__(env, level, kinds=kinds)
        space = env.observation_space
        if not isinstance(space, gym.spaces.Dict) or not isinstance(
            space.spaces.get("instruction"), gym.spaces.Text
        ):
            raise TypeError(
                "LanguageShift rewrites obs['instruction'], so it needs an env whose "
                f"observation space is a Dict with a Text 'instruction'; got {space}. "
                f"{ADAPTER_HINT}, with instruction= the task's wording"
            )
        text = space.spaces["instruction"]
        # Rewrites are longer and use punctuation: declare the space they live in.
        self.observation_space = gym.spaces.Dict(
            {
                **space.spaces,
                "instruction": gym.spaces.Text(
                    max_length=max(text.max_length, REWRITE_MAX_LENGTH),
                    min_length=text.min_length,
                    charset=frozenset(text.character_set) | REWRITE_CHARSET,
                ),
            }
        )
        self.kinds = kinds
        self._u = 0.0
        self._rewrite: Rewrite | None = None
        self._original: str | None = None

    def draw(self, rng: np.random.Generator) -> dict[str, Any]:
        # The instruction is known only once the inner env has reset (it may change task).
        self._u = float(rng.random())
        return {}

    def begin(self, obs: dict[str, Any], info: dict[str, Any]) -> dict[str, Any]:
        self._original = str(obs["instruction"])
        self._rewrite = choose_rewrite(self._original, self.level, self._u, self.kinds)
        return {
            "original": self._original,
            "instruction": self._rewrite.text,
            "kinds": list(self._rewrite.kinds),
            "departure": round(self._rewrite.departure, 4),
        }

    def observe(self, obs: dict[str, Any]) -> dict[str, Any]:
        return {**obs, "instruction": self._rewrite.text}

    def _retell(self, info: dict[str, Any]) -> dict[str, Any]:
        info["original_instruction"] = self._original
        return info

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = super().reset(seed=seed, options=options)
        return obs, self._retell(info)

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        return obs, reward, terminated, truncated, self._retell(info)
