"""Running episodes: one episode (:func:`run_episode`), a collection into a store
(:func:`collect`, locally or on Ray), worker processes.

This layer sits above the store (:mod:`vlascope_gym.data`), the agents and the wrappers: it
puts an env, an agent, a shift and a recorder or monitor together. The commands
(:mod:`vlascope_gym.commands`) call it; nothing below imports it.

>>> from vlascope_gym.runs import collect, run_episode
"""

from vlascope_gym.runs.collection import (
    CollectConfig,
    CollectResult,
    EpisodeResult,
    EpisodeRunner,
    check_shard,
    collect,
    rollout_id,
    shard_specs,
    summary_table,
)
from vlascope_gym.runs.episode import Episode, SceneCache, run_episode

__all__ = [
    "CollectConfig",
    "CollectResult",
    "Episode",
    "EpisodeResult",
    "EpisodeRunner",
    "SceneCache",
    "check_shard",
    "collect",
    "rollout_id",
    "run_episode",
    "shard_specs",
    "summary_table",
]
