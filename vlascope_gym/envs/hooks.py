"""Scene hooks: how shift wrappers change a scene from inside ``reset``.

A Gymnasium wrapper only sees ``reset`` from the outside, but most shifts must act at a
particular moment inside it: a layout shift moves the placement regions before the objects
are sampled, a robot shift offsets the joints after the initial state is set and before the
settling actions run, and visual shifts change the camera, lights or textures before the
first observation is rendered (so that the observation ``reset`` returns already shows the
shift).

A wrapper draws its parameters in its own ``reset`` (from the seeded generator), stores them
on its hook, registers the hook at its first reset with ``add_scene_hook(hook)`` on the
env's host (:func:`scene_host`) and then calls the inner ``reset``; ``close()`` unregisters
it. The host calls every registered hook, in registration order, at each phase below. A
hook must set absolute values at every reset (record the model's defaults the first time
it touches them), because the env may reuse its model between resets.

Hosts: the project's scene envs are their own host (:class:`SceneHookHost`). Any other
robosuite env, e.g. ``robosuite.wrappers.GymWrapper(robosuite.make("Lift", ...))``, gets a
:class:`SuiteHookHost`, which runs the hooks right after the env's own ``_reset_internal``
(robot and objects placed, before the first observation is rendered) by shadowing that
method on the instance while hooks are registered, and removes the shadow with the last
hook. robosuite itself is not edited, and an env with no hook left is exactly as it was.
"""

from __future__ import annotations

import weakref
from typing import Any

from vlascope_gym.envs.rendering import render_in_own_context


class SceneHook:
    """Base class: every phase does nothing unless overridden."""

    def adjust_regions(self, env: Any, regions: dict[str, Any]) -> None:
        """Before the objects are placed: change the placement regions in place.

        Only scenes with placement regions (the built-in LIBERO-Spatial scene) call it.
        """

    def after_placement(self, env: Any) -> None:
        """After the initial state is set and before the settling actions run."""

    def before_observation(self, env: Any) -> None:
        """After the settling actions, before the first observation is rendered."""


_PHASES = ("adjust_regions", "after_placement", "before_observation")


class SceneHookHost:
    """Mixin for scene envs: the hook registry behind ``add_scene_hook`` / ``remove_scene_hook``.

    The env's ``reset`` runs ``self.scene_hooks`` in order at each phase.
    """

    _hooks: list[SceneHook]

    def add_scene_hook(self, hook: SceneHook) -> None:
        """Register a hook; it runs at every later reset, after those registered before it.
        Registering the same hook twice keeps one registration."""
        for phase in _PHASES:
            if not callable(getattr(hook, phase, None)):
                raise TypeError(
                    f"a scene hook needs the methods of vlascope_gym.envs.hooks.SceneHook; "
                    f"{type(hook).__name__} has no callable {phase}()"
                )
        hooks = self.__dict__.setdefault("_hooks", [])
        if not any(h is hook for h in hooks):
            hooks.append(hook)

    def remove_scene_hook(self, hook: SceneHook) -> None:
        """Unregister a hook (ValueError if it is not registered)."""
        hooks = self.__dict__.setdefault("_hooks", [])
        for i, h in enumerate(hooks):
            if h is hook:
                del hooks[i]
                return
        raise ValueError(f"{hook!r} is not a registered scene hook of this env")

    @property
    def scene_hooks(self) -> tuple[SceneHook, ...]:
        """The registered hooks, in the order they run."""
        return tuple(self.__dict__.get("_hooks", ()))


class SuiteHookHost(SceneHookHost):
    """The hook host of a plain robosuite env (a ``robosuite.environments.MujocoEnv``).

    robosuite's ``reset`` is ``_load_model`` / ``_initialize_sim`` (on a hard reset),
    ``_reset_internal`` (the robot's initial joints, the objects' placement, the render
    context), then the first observation. While a hook is registered, the env instance's
    ``_reset_internal`` is shadowed by one that runs the original and then every hook's
    ``after_placement`` and ``before_observation`` (robosuite runs no settling actions, so
    the two phases follow each other; there are no placement regions, so
    ``adjust_regions`` is never called). Hooks receive this host as ``env``: ``env.sim`` is
    the env's current ``MjSim`` (a hard reset builds a new one every reset, which
    :class:`~vlascope_gym.perturb.base.ShiftHook` notices), ``env.suite_env`` the robosuite
    env. Get it with :func:`scene_host`, which keeps one host per robosuite env.
    """

    def __init__(self, suite_env: Any) -> None:
        self._suite = weakref.ref(suite_env)  # the env owns its host, not the other way round
        self._shadow = None
        # This env's render contexts (and every other's) must draw in their own GL context,
        # and not free another env's GL objects when a hard reset or the collector deletes them.
        render_in_own_context()

    @property
    def suite_env(self) -> Any:
        """The robosuite env (a ReferenceError once it is gone)."""
        env = self._suite()
        if env is None:
            raise ReferenceError("the robosuite env of this hook host no longer exists")
        return env

    @property
    def sim(self):
        """The robosuite env's current ``MjSim`` (None while the env is closed)."""
        return self.suite_env.sim

    def add_scene_hook(self, hook: SceneHook) -> None:
        super().add_scene_hook(hook)
        env = self.suite_env
        # Installed once; again only if someone removed it (another shadow over ours keeps
        # ours running beneath it: a second one would run the hooks twice).
        if self._shadow is None or "_reset_internal" not in env.__dict__:
            self._shadow = self._make_shadow(env._reset_internal)
            env._reset_internal = self._shadow

    def remove_scene_hook(self, hook: SceneHook) -> None:
        super().remove_scene_hook(hook)
        if self.scene_hooks:
            return
        env = self._suite()
        # Only our own shadow is removed: one installed over it by someone else stays (and
        # ours under it runs no hooks now).
        if env is not None and env.__dict__.get("_reset_internal") is self._shadow:
            del env._reset_internal
            self._shadow = None

    def _make_shadow(self, reset_internal):
        host = weakref.ref(self)

        def _reset_internal(*args, **kwargs):
            out = reset_internal(*args, **kwargs)
            this = host()
            if this is not None:
                this.run_hooks()
            return out

        return _reset_internal

    def run_hooks(self) -> None:
        """Run every hook's ``after_placement``, then every hook's ``before_observation``."""
        hooks = self.scene_hooks
        if not hooks:
            return
        sim = self.sim
        sim.forward()
        for hook in hooks:
            hook.after_placement(self)
        sim.forward()
        for hook in hooks:
            hook.before_observation(self)
        sim.forward()


_SUITE_HOSTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _suite_env(env: Any) -> Any | None:
    """The robosuite env inside ``env`` (its ``unwrapped``, or down a chain of ``.env``)."""
    from robosuite.environments.base import MujocoEnv

    obj = getattr(env, "unwrapped", env)
    for _ in range(32):  # robosuite's and LIBERO's own wrappers keep the env in ``.env``
        if isinstance(obj, MujocoEnv):
            return obj
        obj = getattr(obj, "env", None)
        if obj is None:
            return None
    return None


def scene_host(env: Any, who: str = "a scene shift") -> SceneHookHost:
    """Where ``env``'s scene hooks are registered: ``env.unwrapped`` if it is a
    :class:`SceneHookHost` (the project's scene envs), else the :class:`SuiteHookHost` of
    the robosuite env inside it (e.g. under ``robosuite.wrappers.GymWrapper``).

    Raises a TypeError naming what is needed when ``env`` is neither.
    """
    base = getattr(env, "unwrapped", env)
    if isinstance(base, SceneHookHost) and hasattr(base, "sim"):
        return base
    suite = _suite_env(base)
    if suite is None:
        raise TypeError(
            f"{who} edits the MuJoCo scene inside reset, so it needs a robosuite env: "
            f"robosuite.wrappers.GymWrapper(robosuite.make(...)), the project's adapter "
            f"RobosuiteGymEnv.from_suite(...) or gym.make('vlascope/LiberoSpatial-v0'), or an "
            f"env whose unwrapped env has `sim` (a robosuite MjSim) and "
            f"`add_scene_hook(hook)` (vlascope_gym.envs.hooks); {type(base).__name__} is none "
            f"of these"
        )
    host = _SUITE_HOSTS.get(suite)
    if host is None:
        host = _SUITE_HOSTS[suite] = SuiteHookHost(suite)
    return host
