"""One episode of an agent under its spec's shift: the loop collection and the demo share.

:func:`run_episode` wraps the env in the spec's shift (and whatever the caller adds on top:
a :class:`~vlascope_gym.wrappers.RolloutRecorder`, a
:class:`~vlascope_gym.wrappers.RiskMonitorWrapper`), resets it with the spec's seed and
initial state, resets the agent, steps until the episode ends and takes the shift off the
env again, so that the next episode on the same env starts unshifted.
:class:`SceneCache` keeps the built-in scene's envs (one per task, the last few) and their
agents across episodes, since building a scene costs seconds.

Example:
    >>> from vlascope_gym.perturb import EpisodeSpec
    >>> scenes = SceneCache("scripted", {"seed": 0}, camera_size=64)   # doctest: +SKIP
    >>> spec = EpisodeSpec(task_id=0, init_state_id=0, type="camera", level=2, seed=7)
    >>> env, agent = scenes.get(spec.task_id)                          # doctest: +SKIP
    >>> run_episode(env, agent, spec).info["success"] in (True, False) # doctest: +SKIP
    True
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

__all__ = ["ENV_ID", "Episode", "SceneCache", "run_episode"]

ENV_ID = "vlascope/LiberoSpatial-v0"


@dataclass
class Episode:
    """How an episode went: the reset's observation and info, and the last step's.

    Attributes:
        reset_obs, reset_info: what ``reset`` returned.
        obs, info: the last step's observation and info (``info["success"]``, ...).
        steps: the actions executed.
    """

    reset_obs: Any
    reset_info: dict
    obs: Any
    info: dict
    steps: int


def run_episode(
    env: Any,
    agent: Any,
    spec: Any,
    *,
    wrap: Callable[[Any], Any] | None = None,
    options: dict | None = None,
    on_step: Callable[[Any, dict], None] | None = None,
) -> Episode:
    """Play the episode ``spec`` (a :class:`~vlascope_gym.perturb.EpisodeSpec`) on ``env``.

    Args:
        env: the unshifted env (reused across episodes: the shift is taken off after).
        agent: a :class:`~vlascope_gym.agents.VLAAgent`, reset before the first action.
        wrap: wraps the shifted env (a recorder, a monitor) before the episode starts.
        options: more reset options (e.g. ``{"rollout_id": ...}`` for a recorder).
        on_step: called with each step's observation and info.
    """
    shifted = spec.wrap(env)
    outer = shifted if wrap is None else wrap(shifted)
    kwargs = spec.reset_kwargs()
    try:
        reset_obs, reset_info = outer.reset(
            seed=kwargs["seed"], options={**kwargs["options"], **(options or {})}
        )
        agent.reset()
        obs, info, steps, done = reset_obs, reset_info, 0, False
        while not done:
            obs, _, terminated, truncated, info = outer.step(agent.act(obs).action)
            steps += 1
            if on_step is not None:
                on_step(obs, info)
            done = terminated or truncated
    finally:
        if hasattr(shifted, "detach"):  # the next episode reuses the scene env unshifted
            shifted.detach()
    return Episode(reset_obs, reset_info, obs, info, steps)


class SceneCache:
    """The built-in scene's envs, one per task (the last ``keep``), and their agents.

    An agent that reads its env (the oracle) is made once per env; any other once in all,
    when first needed (a VLA loads its weights once per process).

    Args:
        agent: a registered agent name (:func:`vlascope_gym.agents.available`).
        agent_config: its options (:func:`vlascope_gym.agents.options`).
        keep: scene envs kept (the protocol is ordered by task, so 1-2 suffice).
        **env_kwargs: ``LiberoSpatialEnv`` arguments (``camera_size``, ``max_steps``, ...).
    """

    def __init__(
        self, agent: str, agent_config: dict | None = None, *, keep: int = 2, **env_kwargs
    ):
        from vlascope_gym import agents

        if isinstance(keep, bool) or not isinstance(keep, int) or keep < 1:
            raise ValueError(f"keep must be an int >= 1 (scene envs kept), got {keep!r}")
        self.entry = agents.registry.entry(agent)
        self.agent_config = dict(agent_config or {})
        self.keep, self.env_kwargs = keep, env_kwargs
        self.envs: dict[int, Any] = {}
        self.agents: dict[int, Any] = {}
        self.shared_agent = None

    def get(self, task_id: int) -> tuple[Any, Any]:
        """The env of ``task_id`` and the agent to run on it."""
        import gymnasium as gym

        from vlascope_gym import agents

        if task_id not in self.envs:
            while len(self.envs) >= self.keep:
                old = next(iter(self.envs))
                self.envs.pop(old).close()
                self.agents.pop(old, None)
            # No passive env checker: gymnasium 1.4's fails the first step after a first
            # reset that raised (the layout shift redraws after a collision that way).
            self.envs[task_id] = gym.make(
                ENV_ID, task_id=task_id, disable_env_checker=True, **self.env_kwargs
            )
        env = self.envs[task_id]
        name = self.entry.name
        if self.entry.per_env:
            if task_id not in self.agents:
                self.agents[task_id] = agents.make(name, env=env, **self.agent_config)
            return env, self.agents[task_id]
        if self.shared_agent is None:
            self.shared_agent = agents.make(name, **self.agent_config)
        return env, self.shared_agent

    def close(self) -> None:
        for env in self.envs.values():
            env.close()
        self.envs.clear()
        self.agents.clear()
