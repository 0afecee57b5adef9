"""What every shift wrapper shares: seeding, the ``info["shift"]`` record, scene hooks.

A shift wrapper draws its parameters at each ``reset`` from its own generator, which is
re-seeded from ``reset(seed=...)`` (and continues its stream on ``reset()`` without a
seed, as Gymnasium's own generators do). The generator is derived from the seed and the
shift type through :class:`numpy.random.SeedSequence`, so two different shifts composed on
one env draw independent parameters, and the inner env's own generator (the scene's
placements) is not touched: a shift never changes which initial state a seed gives.

Reporting: each wrapper appends ``{"type", "level", "params"}`` to ``info["shifts"]``
(innermost first) and sets ``info["shift"]`` to its own record, so the outermost shift is
``info["shift"]`` and every shift applied is in ``info["shifts"]``. An env with no shift
wrapper carries no ``"shift"`` key; :class:`NoShift` marks an in-distribution episode
explicitly with ``{"type": "id"}``.
"""

from __future__ import annotations

import copy
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from vlascope_gym.envs.hooks import SceneHook
from vlascope_gym.perturb.levels import check_level
from vlascope_gym.taxonomy import IN_DISTRIBUTION, SHIFT_TYPES, check_shift_type

_STREAM_SALT = 0x5F1F7  # fixed: keeps every shift's parameter stream apart from others


def shift_generator(seed: int | None, shift_type: str) -> np.random.Generator:
    """The parameter generator of ``shift_type`` for ``reset(seed=seed)``.

    ``seed=None`` draws fresh entropy from the OS, as Gymnasium does.
    """
    stream = SHIFT_TYPES.index(check_shift_type(shift_type))
    sequence = np.random.SeedSequence(seed, spawn_key=(_STREAM_SALT, stream))
    return np.random.Generator(np.random.PCG64(sequence))


def check_subset(name: str, values, allowed: tuple[str, ...]) -> tuple[str, ...]:
    """``values`` as a tuple if it is a non-empty subset of ``allowed``, else a ValueError."""
    values = (values,) if isinstance(values, str) else tuple(values)
    if not values or any(v not in allowed for v in values):
        raise ValueError(f"{name} must be a non-empty subset of {allowed}, got {values}")
    return values


def annotate(info: dict[str, Any], record: dict[str, Any]) -> dict[str, Any]:
    """Add a copy of ``record`` to ``info["shifts"]`` and make it ``info["shift"]``.

    A copy per call: what one step returns must not change when a caller edits another's.
    """
    record = copy.deepcopy(record)
    info["shifts"] = [*info.get("shifts", ()), record]
    info["shift"] = record
    return info


def require_sim(env: gym.Env, who: str) -> None:
    """Raise a TypeError unless ``env.unwrapped`` has a MuJoCo ``sim`` and the hook protocol."""
    base = env.unwrapped
    missing = [name for name in ("sim", "add_scene_hook") if not hasattr(base, name)]
    if missing:
        raise TypeError(
            f"{who} edits the MuJoCo scene inside reset, so it needs an env whose unwrapped "
            f"env has `sim` (a robosuite MjSim) and `add_scene_hook(hook)` (the protocol of "
            f"vlascope_gym.envs.hooks); {type(base).__name__} lacks "
            f"{' and '.join(f'`{m}`' for m in missing)}. Wrap a vlascope_gym scene env, "
            f"e.g. gym.make('vlascope/LiberoSpatial-v0') or the robosuite adapter."
        )


class ShiftWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Base class of the seven shift wrappers.

    Subclasses set :attr:`shift_type` and implement :meth:`draw` (the episode's parameters,
    JSON-friendly); those that act inside the scene's reset derive from
    :class:`SceneShiftWrapper`, whose :class:`ShiftHook` receives the parameters; those that
    change observations override :meth:`observe`.
    """

    shift_type: ClassVar[str]

    def __init__(self, env: gym.Env, level: int, **options: Any):
        # Recorded like Gymnasium's own wrappers, so that env.spec can rebuild the stack.
        gym.utils.RecordConstructorArgs.__init__(self, level=level, **options)
        super().__init__(env)
        self.level = check_level(level)
        self._shift_rng: np.random.Generator | None = None
        self._record: dict[str, Any] | None = None

    @property
    def shift_params(self) -> dict[str, Any] | None:
        """This episode's parameters (``None`` before the first reset)."""
        return None if self._record is None else self._record["params"]

    def draw(self, rng: np.random.Generator) -> dict[str, Any]:
        """Draw this episode's parameters."""
        raise NotImplementedError

    def begin(self, obs: dict[str, Any], info: dict[str, Any]) -> None:
        """After the inner reset: complete the parameters from what it returned."""

    def observe(self, obs: dict[str, Any]) -> dict[str, Any]:
        """Transform an observation; the default passes it through unchanged."""
        return obs

    def _arm(self, params: dict[str, Any]) -> None:
        """Before the inner reset: hand the parameters to whatever acts inside it."""

    def _disarm(self) -> None:
        """After the inner reset: hooks go back to restoring defaults (see ShiftHook)."""

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None or self._shift_rng is None:
            self._shift_rng = shift_generator(seed, self.shift_type)
        params = self.draw(self._shift_rng)
        self._arm(params)
        try:
            obs, info = self.env.reset(seed=seed, options=options)
        finally:
            self._disarm()
        self._record = {"type": self.shift_type, "level": self.level, "params": params}
        self.begin(obs, info)
        return self.observe(obs), annotate(info, self._record)

    def step(self, action):
        if self._record is None:
            raise RuntimeError(f"{type(self).__name__}.step() called before reset()")
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self.observe(obs), reward, terminated, truncated, annotate(info, self._record)


class SceneShiftWrapper(ShiftWrapper):
    """A shift that edits the MuJoCo scene through a :class:`ShiftHook` inside reset."""

    def __init__(self, env: gym.Env, level: int, hook: ShiftHook, **options: Any):
        super().__init__(env, level, **options)
        require_sim(env, type(self).__name__)
        hook.check(env.unwrapped)  # before registering: a refused wrapper leaves no trace
        self.hook = hook
        env.unwrapped.add_scene_hook(hook)

    def detach(self) -> gym.Env:
        """Give the model its defaults back and unregister the hook; returns the inner env.

        For reusing one scene env under another shift. (Leaving a wrapper registered is
        harmless too: its disarmed hook restores the defaults at every later reset.)
        """
        base = self.env.unwrapped
        self.hook.params = None
        self.hook.restore(base)
        if any(h is self.hook for h in getattr(base, "scene_hooks", ())):
            base.remove_scene_hook(self.hook)
        return self.env

    def _arm(self, params: dict[str, Any]) -> None:
        self.hook.params = params
        # What the hook draws depends on the model (how many lights, which textures), so
        # it gets a generator of its own, seeded from this episode's stream.
        self.hook.rng = np.random.default_rng(self._shift_rng.integers(2**63))

    def _disarm(self) -> None:
        self.hook.params = None


class ShiftHook(SceneHook):
    """A scene hook that applies the parameters its wrapper armed it with, or the defaults.

    The wrapper sets :attr:`params` before the inner reset and clears it after. A reset
    that does not come through the wrapper (someone resets ``env.unwrapped``) finds
    ``params is None`` and gets the model's recorded defaults back, so a hook never leaks
    a previous episode's shift. Defaults are recorded the first time a hook sees a model
    and again whenever the env rebuilt its model (robosuite's ``hard_reset``).
    """

    def __init__(self) -> None:
        self.params: dict[str, Any] | None = None
        self.rng: np.random.Generator | None = None
        self._model = None
        self.defaults: Any = None

    def model_defaults(self, sim) -> Any:
        """The defaults of ``sim``'s model, recorded on first sight of that model."""
        if self._model is not sim.model:
            self._model = sim.model
            self.defaults = self.record(sim)
        return self.defaults

    def check(self, env: Any) -> None:
        """Raise a TypeError or ValueError if ``env`` (unwrapped) lacks what this hook needs."""

    def record(self, sim) -> Any:
        """Read the model values this hook will change."""
        raise NotImplementedError

    def restore(self, env: Any) -> None:
        """Write the recorded defaults back now (model-editing hooks override this)."""


class NoShift(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Marks an unshifted (in-distribution) episode: ``info["shift"] = {"type": "id"}``.

    Observations, rewards and the scene are exactly the inner env's. Over an env that
    already has shift wrappers it changes nothing.

    Example:
        >>> import gymnasium as gym, vlascope_gym
        >>> from vlascope_gym.perturb import NoShift
        >>> env = NoShift(gym.make("vlascope/LiberoSpatial-v0", camera_size=64))
        >>> _, info = env.reset(seed=0)
        >>> info["shift"]
        {'type': 'id'}
    """

    RECORD: ClassVar[dict[str, Any]] = {"type": IN_DISTRIBUTION}

    def __init__(self, env: gym.Env):
        gym.utils.RecordConstructorArgs.__init__(self)
        super().__init__(env)

    def _mark(self, info: dict[str, Any]) -> dict[str, Any]:
        if "shift" not in info:
            info["shift"] = dict(self.RECORD)
            info["shifts"] = []
        return info

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        return obs, self._mark(info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, self._mark(info)
