"""Scene hooks: how shift wrappers change a scene from inside ``reset``.

A Gymnasium wrapper only sees ``reset`` from the outside, but most shifts must act at a
particular moment inside it: a layout shift moves the placement regions before the objects
are sampled, a robot shift offsets the joints after the initial state is set and before the
settling actions run, and visual shifts change the camera, lights or textures before the
first observation is rendered (so that the observation ``reset`` returns already shows the
shift).

A wrapper draws its parameters in its own ``reset`` (from the seeded generator), stores them
on its hook, registers the hook once with ``env.unwrapped.add_scene_hook(hook)`` and then
calls the inner ``reset``. The scene env calls every registered hook, in registration
order, at each phase below. A hook must set absolute values at every reset (record the
model's defaults the first time it touches them), because the env may reuse its model
between resets.
"""

from __future__ import annotations

from typing import Any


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
