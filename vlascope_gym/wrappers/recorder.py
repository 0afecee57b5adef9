"""RolloutRecorder: a Gymnasium wrapper that writes each finished episode to a rollout store."""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from vlascope_gym.agents.base import AgentStep, VLAAgent, agent_dims, read_step
from vlascope_gym.data.frames import encode_jpeg
from vlascope_gym.data.manifest import MANIFEST_NAME
from vlascope_gym.data.rollout_file import check_rollout_id, non_finite, rollout_path
from vlascope_gym.data.writer import RolloutWriter
from vlascope_gym.scoring.rollout import Rollout
from vlascope_gym.taxonomy import CATEGORIES, IN_DISTRIBUTION

# Reset options the recorder consumes; everything else is passed to the env untouched.
_OWN_OPTIONS = ("rollout_id",)


@dataclass
class _Episode:
    """What the recorder gathers between a reset and the end of the episode."""

    rollout_id: str
    task_id: int
    seed: int | None
    init_state_id: int | None
    instruction: str
    original_instruction: str | None
    shift: dict[str, Any]
    z0: np.ndarray | None = None
    commands: list[np.ndarray] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)
    representations: list[np.ndarray] = field(default_factory=list)
    frames: list[bytes] = field(default_factory=list)
    last_step: AgentStep | None = None
    broken: bool = False


class RolloutRecorder(gym.Wrapper):
    """Records every finished episode of a VLA policy as one file of a rollout store.

    Before each ``step`` the recorder reads ``agent.last_step`` (the command, the
    representation and, at the first step, ``initial`` = z0; or the AgentStep sent as the
    action, see :func:`~vlascope_gym.agents.base.read_step`), and after it the action
    actually sent to the env; when the episode ends (``terminated`` or ``truncated``) it writes the
    rollout atomically with ``success = info["success"]`` of the last step. It changes
    nothing the env or the agent do. An episode abandoned by an early ``reset`` or by
    ``close`` is not recorded (a warning says so), since its outcome is unknown; steps
    after the end pass through unrecorded.

    Per-episode metadata comes from where it is known:

    - ``reset(seed=...)``: the seed (``None`` when reset is called without one).
    - ``reset(options={"rollout_id": ...})``: the file name; the recorder removes this key
      before the env sees the options. Without it ids are ``f"{id_prefix}-{n:06d}"``, the
      first ``n`` not yet in the store.
    - ``options["init_state_id"]`` (the scene's own option, passed through) or
      ``info["init_state_id"]``.
    - ``info["task_id"]`` (else the ``task_id`` given here), ``info["shift"]`` (category,
      level and parameters; ``{"type": "id"}`` when absent), ``obs["instruction"]`` (the
      instruction shown) and ``info["original_instruction"]``, else ``info["instruction"]``
      (the task's unshifted one; the language shift rewrites only the observation).

    Example:
        >>> import gymnasium as gym, numpy as np, tempfile
        >>> from vlascope_gym.agents import AgentStep
        >>> from vlascope_gym.data import RolloutDataset
        >>> class Agent:
        ...     last_step, z0_dim, d_h = None, 4, 8
        ...     def reset(self): self.first = True
        ...     def act(self, obs):
        ...         a = np.zeros(7, np.float32)
        ...         z0 = np.ones(4, np.float32) if self.first else None
        ...         self.first, self.last_step = False, AgentStep(a, a, np.ones(8), z0)
        ...         return self.last_step
        >>> class Succeed(gym.Wrapper):  # stands in for an env that reports task success
        ...     def reset(self, **kw):
        ...         obs, info = self.env.reset(**kw)
        ...         return obs, {**info, "task_id": 0, "success": False}
        ...     def step(self, action):
        ...         obs, r, term, trunc, info = self.env.step(action[:1])
        ...         return obs, r, term, trunc, {**info, "task_id": 0, "success": term}
        >>> env = gym.make("MountainCarContinuous-v0", max_episode_steps=5)
        >>> store = tempfile.mkdtemp()
        >>> agent = Agent()
        >>> env = RolloutRecorder(Succeed(env), agent=agent, path=store, instruction="drive up")
        >>> obs, info = env.reset(seed=0, options={"rollout_id": "ep0"}); agent.reset()
        >>> done = False
        >>> while not done:
        ...     _, _, term, trunc, _ = env.step(agent.act(obs).action); done = term or trunc
        >>> r = RolloutDataset(store)[0]
        >>> r.rollout_id, r.T, r.seed, r.success, r.representations.shape
        ('ep0', 5, 0, False, (5, 8))

    Args:
        env: the env to record; its ``info`` should carry ``success`` (every step) and
            ``task_id``; its observation ``instruction`` (a Dict observation).
        agent: the policy (:class:`~vlascope_gym.agents.VLAAgent`) whose ``last_step`` is
            read; one agent per env instance.
        path: the store directory (created at the first write).
        record_frames: also store JPEG frames of ``obs[frame_key]`` (the reset observation and
            one per step, ``T + 1`` in all).
        frame_key: the image observation to store.
        jpeg_quality: 1-100.
        representation_dtype: ``"float16"`` (default for a new store) or ``"float32"``.
        task_id: the task, for envs whose ``info`` has no ``task_id``.
        instruction: the instruction, for envs whose observation has none.
        agent_config, env_config, shift_config: JSON descriptions for ``dataset.json``. When
            given, an existing store must agree with them (a resumed collection cannot mix in
            other data); when left out, a new store gets the agent's class and the env's id
            and keyword arguments, and an existing one is not checked.
        id_prefix: prefix of automatic rollout ids.
        overwrite: replace stored rollouts with the same id instead of raising.
        writer: a :class:`~vlascope_gym.data.RolloutWriter` (or subclass) that takes the
            finished episodes instead of one made here; its settings are then the store's, so
            leave out ``path``, ``representation_dtype``, ``jpeg_quality``, the three configs
            and ``overwrite``. A subclass can hand rollouts elsewhere: ``vlascope collect
            --ray`` sends them from its actors to the driver, which writes them.
    """

    def __init__(
        self,
        env: gym.Env,
        *,
        agent: VLAAgent,
        path: str | Path | None = None,
        record_frames: bool = False,
        frame_key: str = "agentview_image",
        jpeg_quality: int = 90,
        representation_dtype: str | None = None,
        task_id: int | None = None,
        instruction: str | None = None,
        agent_config: dict[str, Any] | None = None,
        env_config: dict[str, Any] | None = None,
        shift_config: dict[str, Any] | None = None,
        id_prefix: str = "rollout",
        overwrite: bool = False,
        writer: RolloutWriter | None = None,
    ) -> None:
        super().__init__(env)
        agent_dims(agent, "RolloutRecorder")  # a TypeError for anything but a VLAAgent
        if record_frames:
            _check_frame_space(env.observation_space, frame_key)
        if task_id is not None and (isinstance(task_id, bool) or not isinstance(task_id, int)):
            raise ValueError(f"task_id must be an int or None, got {task_id!r}")
        check_rollout_id(f"{id_prefix}-000000")
        self.agent = agent
        self.record_frames = bool(record_frames)
        self.frame_key = frame_key
        self.default_task_id = task_id
        self.default_instruction = instruction
        self.id_prefix = id_prefix
        if writer is not None:
            self.writer = _check_writer(
                writer,
                frame_key if record_frames else None,
                path=path,
                representation_dtype=representation_dtype,
                jpeg_quality=None if jpeg_quality == 90 else jpeg_quality,
                agent_config=agent_config,
                env_config=env_config,
                shift_config=shift_config,
                overwrite=overwrite or None,
            )
        elif path is None:
            raise ValueError("RolloutRecorder needs path= (the store directory) or writer=")
        else:
            is_new = not (Path(path) / MANIFEST_NAME).exists()
            self.writer = RolloutWriter(
                path,
                representation_dtype=representation_dtype,
                frame_source=frame_key if record_frames else None,
                jpeg_quality=jpeg_quality,
                agent=agent_config if agent_config is not None or not is_new else _describe(agent),
                env=env_config if env_config is not None or not is_new else _describe_env(env),
                shifts=shift_config,
                overwrite=overwrite,
            )
        self.written: list[Path] = []
        """The files written so far, in order."""
        self._episode: _Episode | None = None
        self._was_reset = False
        self._auto_n = 0

    @property
    def path(self) -> Path:
        return self.writer.path

    # -- episode bookkeeping -------------------------------------------------------------

    def _next_id(self) -> str:
        while True:
            rid = f"{self.id_prefix}-{self._auto_n:06d}"
            self._auto_n += 1
            if not rollout_path(self.path, rid).exists():
                return rid

    def _discard(self, why: str) -> None:
        ep = self._episode
        if ep is not None and ep.commands and not ep.broken:
            warnings.warn(
                f"RolloutRecorder: episode {ep.rollout_id} was not recorded: {why} after "
                f"{len(ep.commands)} steps, before it terminated or truncated",
                stacklevel=3,
            )
        self._episode = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        self._discard("reset() was called")
        env_options = None
        rollout_id = None
        if options is not None:
            env_options = {k: v for k, v in options.items() if k not in _OWN_OPTIONS}
            rollout_id = options.get("rollout_id")
        if rollout_id is None:
            rollout_id = self._next_id()
        else:
            check_rollout_id(rollout_id)
            if not self.writer.overwrite and self.writer.contains(rollout_id):
                raise FileExistsError(
                    f"{rollout_path(self.path, rollout_id)} already holds rollout "
                    f"{rollout_id!r}; pass another rollout_id (list_rollout_ids() gives those "
                    "done) or overwrite=True"
                )
        obs, info = self.env.reset(seed=seed, options=env_options)
        self._was_reset = True
        task_id = info.get("task_id", self.default_task_id)
        if task_id is None:
            raise ValueError(
                "RolloutRecorder: info from reset() has no 'task_id'; pass task_id= to the "
                "recorder for an env that does not report one"
            )
        shift = dict(info.get("shift") or {"type": IN_DISTRIBUTION})
        if len(info.get("shifts", ())) > 1:  # composed shifts: keep every one
            shift["shifts"] = list(info["shifts"])
        if shift.get("type") not in CATEGORIES:
            raise ValueError(
                f"RolloutRecorder: info['shift']['type'] is {shift.get('type')!r}; expected one "
                f"of {', '.join(CATEGORIES)}"
            )
        self._episode = _Episode(
            rollout_id=rollout_id,
            task_id=task_id,
            seed=None if seed is None else int(seed),
            init_state_id=(env_options or {}).get("init_state_id", info.get("init_state_id")),
            instruction=_instruction(obs, info, self.default_instruction),
            original_instruction=info.get("original_instruction", info.get("instruction")),
            shift=shift,
        )
        if self.record_frames:
            self._episode.frames.append(self._jpeg(obs))
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        if not self._was_reset:
            raise RuntimeError("RolloutRecorder: call reset() before step()")
        ep = self._episode
        if ep is None or ep.broken:  # stepping past the end, or an episode that cannot be kept
            return self.env.step(action)
        # Which step this is, before the env moves: a step the agent did not take loses nothing.
        k = len(ep.commands) + 1
        step = read_step(self.agent, action, previous=ep.last_step, k=k, who="RolloutRecorder")
        obs, reward, terminated, truncated, info = self.env.step(action)
        try:
            sent = step.action if isinstance(action, (AgentStep, Mapping)) else action
            self._record(ep, step, sent, info, obs)
        except Exception:
            ep.broken = True  # the env is fine; this episode can no longer be recorded
            raise
        if terminated or truncated:
            self._episode = None
            self._write(ep, success=bool(info["success"]))
        return obs, reward, terminated, truncated, info

    def _record(
        self, ep: _Episode, step: AgentStep, action: Any, info: dict[str, Any], obs: Any
    ) -> None:
        k = len(ep.commands) + 1
        ep.last_step = step
        if "success" not in info:
            raise KeyError(
                "RolloutRecorder: the env's step info has no 'success'; the recorder needs it "
                "for the rollout's outcome"
            )
        if k == 1:
            if step.initial is None:
                raise RuntimeError(
                    "RolloutRecorder: agent.last_step.initial is None at the first step after "
                    "reset; call agent.reset() after env.reset() so that its first act() "
                    "returns z0"
                )
            ep.z0 = np.array(step.initial, dtype=np.float32).reshape(-1)
            self._check_dims(ep.z0, np.shape(step.representation))
        command = np.array(step.command, dtype=np.float32)
        env_action = np.array(action, dtype=np.float32)
        rep = np.array(step.representation, dtype=np.float32)
        if command.shape != (7,) or env_action.shape != (7,):
            raise ValueError(
                f"RolloutRecorder: command and action must be (7,), got {command.shape} and "
                f"{env_action.shape} at step {k}"
            )
        expected = ep.representations[0].shape if ep.representations else None
        if rep.ndim != 1 or (expected is not None and rep.shape != expected):
            raise ValueError(
                f"RolloutRecorder: representation at step {k} has shape {rep.shape}, expected "
                f"{expected or '(d_h,)'}"
            )
        checked = [("command", command), ("action", env_action), ("representation", rep)]
        for name, value in [("z0", ep.z0)] * (k == 1) + checked:
            bad = non_finite(name, value)
            if bad is not None:
                raise ValueError(
                    f"RolloutRecorder, step {k}: {bad} (in float32); a rollout's arrays must "
                    "be finite, so this episode is not recorded"
                )
        ep.commands.append(command)
        ep.actions.append(env_action)
        ep.representations.append(rep)
        if self.record_frames:
            ep.frames.append(self._jpeg(obs))

    def _check_dims(self, z0: np.ndarray, rep_shape: tuple[int, ...]) -> None:
        """Fail at the first step, not at the end of the episode, if the store cannot take it."""
        m = self.writer.manifest
        if m is None:
            return
        if z0.shape != (m.z0_dim,) or rep_shape != (m.representation_dim,):
            raise ValueError(
                f"RolloutRecorder: the agent gives z0 {z0.shape} and representations "
                f"{rep_shape}; the store {self.path} holds ({m.z0_dim},) and "
                f"({m.representation_dim},): record this agent into another directory"
            )

    def _write(self, ep: _Episode, *, success: bool) -> None:
        rollout = Rollout(
            rollout_id=ep.rollout_id,
            task_id=ep.task_id,
            category=ep.shift["type"],
            instruction=ep.instruction,
            z0=ep.z0,
            commands=np.stack(ep.commands),
            representations=np.stack(ep.representations),
            success=success,
            shift=ep.shift,
            level=ep.shift.get("level"),
            init_state_id=ep.init_state_id,
            seed=ep.seed,
            actions=np.stack(ep.actions),
            original_instruction=ep.original_instruction,
        )
        frames = ep.frames if self.record_frames else None
        self.written.append(self.writer.write(rollout, frames=frames))

    def _jpeg(self, obs: Any) -> bytes:
        return encode_jpeg(obs[self.frame_key], self.writer.jpeg_quality)

    def close(self) -> None:
        self._discard("close() was called")
        super().close()


def _instruction(obs: Any, info: dict[str, Any], default: str | None) -> str:
    if isinstance(obs, dict) and "instruction" in obs:
        return str(obs["instruction"])
    if default is not None:
        return default
    if "instruction" in info:
        return str(info["instruction"])
    raise ValueError(
        "RolloutRecorder: the observation has no 'instruction' and info has none either; pass "
        "instruction= to the recorder"
    )


def _check_frame_space(space: gym.Space, key: str) -> None:
    if not isinstance(space, gym.spaces.Dict) or key not in space.spaces:
        keys = list(space.spaces) if isinstance(space, gym.spaces.Dict) else []
        raise ValueError(
            f"record_frames=True needs an image observation {key!r}; the observation space has "
            f"{keys or 'no keys'}: pass frame_key= one of them, or record_frames=False"
        )
    sub = space[key]
    if not (isinstance(sub, gym.spaces.Box) and sub.dtype == np.uint8 and sub.shape[-1:] == (3,)):
        raise ValueError(
            f"record_frames: observation {key!r} must be a uint8 (H, W, 3) Box, got {sub}"
        )


def _check_writer(writer: Any, frame_source: str | None, **left_out: Any) -> RolloutWriter:
    if not isinstance(writer, RolloutWriter):
        raise TypeError(f"writer must be a RolloutWriter, got {type(writer).__name__}")
    given = [name for name, value in left_out.items() if value is not None]
    if given:
        raise ValueError(
            f"RolloutRecorder: with writer= the store's settings are the writer's; leave out "
            f"{', '.join(given)}"
        )
    if frame_source is not None and writer.frame_source != frame_source:
        raise ValueError(
            f"RolloutRecorder: record_frames needs a writer with frame_source={frame_source!r}, "
            f"got {writer.frame_source!r}"
        )
    return writer


def _describe(obj: Any) -> dict[str, Any]:
    cls = type(obj)
    return {"class": f"{cls.__module__}.{cls.__qualname__}"}


def _describe_env(env: gym.Env) -> dict[str, Any]:
    spec = env.unwrapped.spec
    if spec is None:
        return _describe(env.unwrapped)
    # task_id differs between the rollouts of one store and is kept in each file.
    kwargs = {k: v for k, v in spec.kwargs.items() if k != "task_id"}
    return {"id": spec.id, "kwargs": kwargs}
