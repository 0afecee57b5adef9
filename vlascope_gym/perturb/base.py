"""What every shift wrapper shares: seeding, the ``info["shift"]`` record, scene hooks.

A shift wrapper draws its parameters at each ``reset`` from its own generator, which is
re-seeded from ``reset(seed=...)`` (and continues its stream on ``reset()`` without a
seed, as Gymnasium's own generators do). The generator is derived from the seed and the
shift type through :class:`numpy.random.SeedSequence`, so two different shifts composed on
one env draw independent parameters, and the inner env's own generator (the scene's
placements) is not touched: a shift never changes which initial state a seed gives.

Reporting: each wrapper appends ``{"type", "level", "params"}`` to ``info["shifts"]``
(innermost first) and sets ``info["shift"]`` to its own record, so the outermost shift is
``info["shift"]`` and every shift applied is in ``info["shifts"]``. The record is built
once per reset and frozen (:mod:`vlascope_gym.perturb.record`): ``params`` are what
:meth:`ShiftWrapper.draw` drew, then what the wrapper's hook reported it applied inside
the reset, then what :meth:`ShiftWrapper.begin` added. An env with no shift wrapper
carries no ``"shift"`` key; :class:`NoShift` marks an in-distribution episode explicitly
with ``{"type": "id"}``.

Each shift type owns its level table: a subclass sets :attr:`ShiftWrapper.levels` (level
-> the physical parameters) and implements :meth:`ShiftWrapper.describe`; the registry
(:mod:`vlascope_gym.perturb.registry`) finds the class in the module named after the type.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from vlascope_gym.envs.hooks import SceneHook, SceneHookHost, scene_host
from vlascope_gym.perturb.levels import check_level
from vlascope_gym.perturb.record import FrozenDict, annotate, freeze
from vlascope_gym.taxonomy import IN_DISTRIBUTION, SHIFT_TYPES, check_shift_type

ADAPTER_HINT = (
    "robosuite's GymWrapper flattens the observation into one vector (its images too) and "
    "has no instruction; adapt the task with the project's adapter instead, e.g. "
    "RobosuiteGymEnv.from_suite('Lift', instruction='lift the red cube', camera_size=128) "
    "(from vlascope_gym.envs), whose observation is a Dict with an (H, W, 3) uint8 "
    "'agentview_image' and a Text 'instruction'"
)
"""What the observation shifts tell a user whose env has no image or no instruction."""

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


class ShiftWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Base class of the seven shift wrappers.

    Subclasses set :attr:`shift_type`, :attr:`levels` and :attr:`level_text` (or override
    :meth:`describe`) and implement :meth:`draw` (the episode's parameters, JSON-friendly);
    those that act inside the scene's reset derive from :class:`SceneShiftWrapper`, whose
    :class:`ShiftHook` receives the parameters; those that change observations override
    :meth:`observe`.
    """

    shift_type: ClassVar[str]
    levels: ClassVar[Mapping[int, Any]]
    """Level (1-5) -> this type's physical parameters at that level."""

    def __init__(self, env: gym.Env, level: int, **options: Any):
        if not isinstance(env, gym.Env):
            raise TypeError(
                f"{type(self).__name__} wraps a Gymnasium env; got {type(env).__name__}. A "
                f"robosuite env goes in robosuite.wrappers.GymWrapper(env) first (or use "
                f"RobosuiteGymEnv.from_suite from vlascope_gym.envs)"
            )
        # Recorded like Gymnasium's own wrappers, so that env.spec can rebuild the stack.
        gym.utils.RecordConstructorArgs.__init__(self, level=level, **options)
        super().__init__(env)
        self.level = check_level(level)
        self._shift_rng: np.random.Generator | None = None
        self._record: FrozenDict | None = None

    level_text: ClassVar[str | None] = None
    """A :meth:`str.format` template of :meth:`describe`, filled with ``level=levels[n]``
    (types whose description is more than a template override :meth:`describe`)."""

    @classmethod
    def describe(cls, level: int) -> str:
        """What ``level`` means physically, in one line (the documentation's level table)."""
        if cls.level_text is None:
            raise NotImplementedError(f"{cls.__name__} sets neither level_text nor describe")
        return cls.level_text.format(level=cls.levels[level])

    @property
    def shift_params(self) -> Mapping[str, Any] | None:
        """This episode's parameters, read-only (``None`` before the first reset)."""
        return None if self._record is None else self._record["params"]

    def draw(self, rng: np.random.Generator) -> dict[str, Any]:
        """Draw this episode's parameters."""
        raise NotImplementedError

    def begin(self, obs: dict[str, Any], info: dict[str, Any]) -> dict[str, Any]:
        """After the inner reset: parameters that depend on what it returned (default none)."""
        return {}

    def observe(self, obs: dict[str, Any]) -> dict[str, Any]:
        """Transform an observation; the default passes it through unchanged."""
        return obs

    def _arm(self, params: Mapping[str, Any]) -> None:
        """Before the inner reset: hand the parameters to whatever acts inside it."""

    def _disarm(self) -> dict[str, Any]:
        """After the inner reset: what was applied inside it; hooks go back to defaults."""
        return {}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None or self._shift_rng is None:
            self._shift_rng = shift_generator(seed, self.shift_type)
        params = freeze(self.draw(self._shift_rng))
        self._arm(params)
        try:
            obs, info = self.env.reset(seed=seed, options=options)
        finally:
            applied = self._disarm()
        params = {**params, **applied}
        params.update(self.begin(obs, info))
        self._record = freeze({"type": self.shift_type, "level": self.level, "params": params})
        return self.observe(obs), annotate(info, self._record)

    def step(self, action):
        if self._record is None:
            raise RuntimeError(f"{type(self).__name__}.step() called before reset()")
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self.observe(obs), reward, terminated, truncated, annotate(info, self._record)


class SceneShiftWrapper(ShiftWrapper):
    """A shift that edits the MuJoCo scene through a :class:`ShiftHook` inside reset.

    Works on the project's scene envs and on any robosuite env, e.g. robosuite's own
    ``GymWrapper`` (:func:`vlascope_gym.envs.hooks.scene_host`). Construction only checks
    that the scene has what the hook needs; the hook is registered at the first
    :meth:`reset` and unregistered, with the scene's defaults written back, by
    :meth:`close` (or :meth:`detach`, which keeps the inner env open).
    """

    def __init__(self, env: gym.Env, level: int, hook: ShiftHook, **options: Any):
        super().__init__(env, level, **options)
        self._host: SceneHookHost = scene_host(env, type(self).__name__)
        hook.check(self._host)
        self.hook = hook
        self._registered = False

    def _register(self) -> None:
        """Register this hook and those of the scene shifts inside it, innermost first.

        Registering at reset, from the outside in, would reverse the order in which the
        hooks were composed (and run); the inner wrappers' hooks are registered first here.
        """
        stack, env = [self], self.env
        while isinstance(env, gym.Wrapper):
            if isinstance(env, SceneShiftWrapper):
                stack.append(env)
            env = env.env
        for wrapper in reversed(stack):
            if not wrapper._registered:
                wrapper._host.add_scene_hook(wrapper.hook)
                wrapper._registered = True

    def _unregister(self) -> None:
        if not self._registered:
            return
        self._registered = False
        self.hook.disarm()
        if self._host.sim is not None:  # a closed robosuite env has no sim to restore
            self.hook.restore(self._host)
        if any(h is self.hook for h in self._host.scene_hooks):
            self._host.remove_scene_hook(self.hook)

    def close(self) -> None:
        """Give the scene its defaults back, unregister the hook, close the inner env."""
        self._unregister()
        super().close()

    def detach(self) -> gym.Env:
        """Like :meth:`close` but leaves the inner env open; returns it.

        For reusing one scene env under another shift (the collection loop does). A
        wrapper left registered is harmless too: its disarmed hook restores the defaults at
        every later reset.
        """
        self._unregister()
        return self.env

    def _arm(self, params: Mapping[str, Any]) -> None:
        self._register()
        # What the hook draws depends on the model (how many lights, which textures), so
        # it gets a generator of its own, seeded from this episode's stream.
        self.hook.arm(params, np.random.default_rng(self._shift_rng.integers(2**63)))

    def _disarm(self) -> dict[str, Any]:
        return self.hook.disarm()


class ShiftHook(SceneHook):
    """A scene hook that applies the parameters its wrapper armed it with, or the defaults.

    The wrapper calls :meth:`arm` before the inner reset and :meth:`disarm` after it.
    Subclasses implement the ``on_*`` phases, which return what they applied (the wrapper
    adds it to the episode's record; the parameters themselves are read-only), and
    :meth:`restore`. A reset that does not come through the wrapper (someone resets
    ``env.unwrapped``) finds the hook disarmed and gets the model's recorded defaults back,
    so a hook never leaks a previous episode's shift. Defaults are recorded the first time
    a hook sees a model and again whenever the env rebuilt its model (robosuite's
    ``hard_reset``).
    """

    def __init__(self) -> None:
        self.params: Mapping[str, Any] | None = None
        self.rng: np.random.Generator | None = None
        self._applied: dict[str, Any] = {}
        self._model = None
        self.defaults: Any = None

    def arm(self, params: Mapping[str, Any], rng: np.random.Generator) -> None:
        """Apply ``params`` (read-only), drawing what the model decides from ``rng``, at the
        next reset."""
        self.params, self.rng, self._applied = params, rng, {}

    def disarm(self) -> dict[str, Any]:
        """Back to restoring defaults; returns what the armed reset applied."""
        applied, self.params, self._applied = self._applied, None, {}
        return applied

    def adjust_regions(self, env: Any, regions: dict[str, Any]) -> None:
        if self.params is not None:
            self._applied.update(self.on_adjust_regions(env, regions))

    def after_placement(self, env: Any) -> None:
        if self.params is not None:
            self._applied.update(self.on_after_placement(env))

    def before_observation(self, env: Any) -> None:
        if self.params is None:
            self.restore(env)
        else:
            self._applied.update(self.on_before_observation(env))

    def on_adjust_regions(self, env: Any, regions: dict[str, Any]) -> dict[str, Any]:
        """Armed, before the objects are placed: move ``regions``; returns what it did."""
        return {}

    def on_after_placement(self, env: Any) -> dict[str, Any]:
        """Armed, after the initial state is set; returns what it applied."""
        return {}

    def on_before_observation(self, env: Any) -> dict[str, Any]:
        """Armed, before the first observation is rendered; returns what it applied."""
        return {}

    def model_defaults(self, sim) -> Any:
        """The defaults of ``sim``'s model, recorded on first sight of that model."""
        if self._model is not sim.model:
            self._model = sim.model
            self.defaults = self.record(sim)
        return self.defaults

    def check(self, env: Any) -> None:
        """Raise a TypeError or ValueError if ``env`` (the hook host) lacks what this hook
        needs."""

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
