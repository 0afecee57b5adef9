"""RiskMonitorWrapper: ``ood_score``, ``ood_type`` and ``failure_risk`` in ``info``, every step."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium.error import ResetNeeded

from vlascope_gym.agents.base import AgentStep, VLAAgent, agent_identity, identity_mismatch
from vlascope_gym.taxonomy import SHIFT_TYPES

__all__ = ["ALARM_POLICIES", "ConformalAlarm", "RiskMonitorWrapper", "conformal_alarm"]

ALARM_POLICIES = ("flag", "truncate")
"""What ``on_alarm`` may be: only report the alarm, or also end the episode."""

_STEP_KEYS = ("action", "command", "representation")
_SCORER_API = ("characterize", "session", "k_min", "z0_dim", "d_h")


class ConformalAlarm(dict):
    """The split-conformal alarm of a bundle: ``manifest["alarm"]``, validated.

    Keys: ``method`` (``"conformal"``), ``threshold`` (risk above which an alarm is raised),
    ``alpha`` (the tolerated fraction of successful rollouts that ever alarm), ``n`` (the
    successful held-out rollouts it was calibrated on) and ``steps`` (``[first, last]``, the
    steps over which their running maximum was taken; the guarantee holds there only).
    """

    @property
    def threshold(self) -> float:
        return float(self["threshold"])

    @property
    def steps(self) -> tuple[int, int]:
        first, last = self["steps"]
        return int(first), int(last)


def conformal_alarm(manifest: dict, where: str = "the bundle") -> ConformalAlarm:
    """Read and validate ``manifest["alarm"]``; a ValueError says what is missing or wrong."""
    alarm = manifest.get("alarm")
    if alarm is None:
        raise ValueError(
            f"alarm='conformal' needs a conformal alarm threshold, but {where} has none "
            "(manifest.json has no 'alarm' entry): fit one with `vlascope train DATA --out "
            "MODELS`, or pass alarm=<a risk threshold in [0, 1]>, or alarm=None"
        )
    from vlascope_gym.scoring.manifest import alarm_problems  # scoring loads onnx: on use

    problems = alarm_problems(alarm)
    if problems:
        raise ValueError(f"{where}: manifest.json 'alarm' is invalid: " + "; ".join(problems))
    return ConformalAlarm(alarm)


def _load_scorer(scorer: Any) -> Any:
    """A path or ``"builtin"`` loaded as a bundle; a scorer object checked for the API."""
    if isinstance(scorer, (str, Path)):
        from vlascope_gym import scoring

        try:
            return scoring.load(scorer)
        except (OSError, ValueError) as err:
            raise type(err)(
                f"RiskMonitorWrapper: the scorer bundle {str(scorer)!r} could not be loaded: {err}"
            ) from err
    missing = [name for name in _SCORER_API if not hasattr(scorer, name)]
    if missing:
        raise TypeError(
            f"scorer must be a bundle directory, 'builtin', a scoring.Scorer (scoring.load(dir)) "
            f"or a fitted scoring.VLAScope; {type(scorer).__name__} has no "
            f"{', '.join(missing)}"
        )
    return scorer


def _agent_dims(agent: Any) -> tuple[int | None, int | None]:
    """``(z0 length, representation length)`` as the agent declares them (None: undeclared)."""
    z0_dim, d_h = getattr(agent, "z0_dim", None), getattr(agent, "d_h", None)
    return (None if z0_dim is None else int(z0_dim), None if d_h is None else int(d_h))


class RiskMonitorWrapper(gym.Wrapper):
    """Adds VLA-Scope's OOD characterization and streaming failure risk to ``info``.

    After every ``step`` the ``info`` dict has:

    - ``ood_score`` (float): the OOD score ``d(z0)`` of the episode's initial input;
    - ``ood_type`` (str): the predicted shift type, one of ``SHIFT_TYPES`` (also when the
      gate is closed: the type classifier always answers);
    - ``ood_gate`` (bool): ``ood_score > threshold`` (0.5), the rollout is admitted to the
      risk predictor;
    - ``failure_risk`` (float): the predicted probability that the episode fails. NaN while
      ``risk_step < k_min``, and NaN at every step of a rollout the gate did not admit: a
      rollout called in-distribution gets no risk score, which is not a prediction that it
      succeeds (the paper's gated operation);
    - ``risk_step`` (int): ``k``, the policy actions executed so far (settling excluded);
    - ``alarm`` (bool): whether the alarm policy has fired in this episode. It stays True
      from the first step whose risk exceeds the threshold (the paper's ever-alarm rule,
      which is what the conformal threshold controls); the step that ends the episode
      raises none, its outcome being known (the calibration scores steps up to ``T - 1``).

    The OOD fields come from the agent's ``initial`` (``z0``) at its first ``act`` after the
    reset, as in the paper: no extra forward pass. With ``characterize_at_reset=True`` the
    wrapper asks the agent at ``reset`` instead (one extra forward pass), and the reset's
    ``info`` carries the OOD fields too; otherwise the reset's ``info`` has ``risk_step=0``,
    ``failure_risk=nan`` and ``alarm=False`` only.

    Where the step comes from: an :class:`~vlascope_gym.agents.AgentStep` (or a dict with
    ``action``, ``command``, ``representation`` and optionally ``initial``) passed as the
    action is used and stripped to its env action, which is how it works inside
    ``gymnasium.vector.SyncVectorEnv`` / ``AsyncVectorEnv`` (the agents run in the main
    process); a plain action array needs ``agent=``, whose ``last_step`` is read. The
    wrapper never changes the action, the observation or the reward; only
    ``on_alarm="truncate"`` changes the episode, by ending it (``truncated=True``,
    ``info["alarm"] = True``) so that an evaluation loop saves the simulation time of a
    predicted failure.

    Work per step is O(1) in ``k`` (the scorer's streaming session: running sums of the
    action features and of the representation's projection).

    Example:
        >>> import gymnasium as gym, numpy as np, tempfile
        >>> from vlascope_gym import scoring
        >>> from vlascope_gym.agents import AgentStep
        >>> rollouts = scoring.make_synthetic_rollouts(n_tasks=3, n_id=4, n_ood=4,
        ...     d_model=4, d_h=16, budget=40, seed=0)
        >>> scorer = scoring.load(scoring.VLAScope(n_components=4).fit(rollouts)
        ...                       .export(tempfile.mkdtemp()))
        >>> env = RiskMonitorWrapper(gym.make("Pendulum-v1", max_episode_steps=30),
        ...                          scorer=scorer)
        >>> r = rollouts[-1]  # replay a recorded OOD rollout's agent outputs
        >>> obs, info = env.reset(seed=0)
        >>> for k in range(12):
        ...     step = AgentStep(action=np.zeros(1, np.float32), command=r.commands[k],
        ...         representation=r.representations[k], initial=r.z0 if k == 0 else None)
        ...     obs, reward, terminated, truncated, info = env.step(step)
        >>> info["risk_step"], info["ood_type"] in scoring.SHIFT_TYPES
        (12, True)
        >>> bool(np.isnan(info["failure_risk"])) == (not info["ood_gate"])
        True

    Args:
        env: the env to monitor (any Gymnasium env; its actions are whatever the agent's
            ``AgentStep.action`` is).
        agent: the policy whose ``last_step`` is read after each action (a
            :class:`~vlascope_gym.agents.VLAAgent`); may be None when every action passed
            is an ``AgentStep`` or a dict (vector envs).
        scorer: a bundle directory, ``"builtin"`` (the bundle shipped in the package), a
            :class:`~vlascope_gym.scoring.Scorer`, or a fitted
            :class:`~vlascope_gym.scoring.VLAScope`.
        alarm: ``None`` (no alarm), a risk threshold in [0, 1] (alarm when
            ``failure_risk > threshold``, at any scored step), or ``"conformal"``: the
            split-conformal threshold stored in the bundle by ``vlascope train``
            (``manifest["alarm"]``), armed over the step range it was calibrated on.
        on_alarm: ``"flag"`` (report it in ``info``) or ``"truncate"`` (also end the episode).
        gate: apply the OOD gate (the paper's deployment). ``False`` scores every rollout
            under its predicted type, as the paper's gate-independent evaluation does.
        characterize_at_reset: characterize the initial observation in ``reset`` (needs
            ``agent``); the agent is reset afterwards, so its next ``act`` is again the
            episode's first.

    Attributes:
        characterization: the episode's :class:`~vlascope_gym.scoring.Characterization`
            (None before it is known).
        session: the episode's streaming risk session (None before the first step or when
            the gate did not admit the rollout).
        alarm_threshold: the risk threshold in use (None without an alarm).
        alarm_steps: ``(first, last)`` steps at which the alarm is armed.
        alarm_config: the alarm's description (for ``"conformal"``, the manifest's entry).
    """

    def __init__(
        self,
        env: gym.Env,
        *,
        agent: VLAAgent | None = None,
        scorer: Any,
        alarm: float | str | None = None,
        on_alarm: str = "flag",
        gate: bool = True,
        characterize_at_reset: bool = False,
    ) -> None:
        super().__init__(env)
        if agent is not None and not isinstance(agent, VLAAgent):
            raise TypeError(
                "agent must follow the VLAAgent protocol (reset(), act(obs) -> AgentStep, "
                f"last_step), or be None when AgentSteps are passed as actions; got "
                f"{type(agent).__name__}"
            )
        if on_alarm not in ALARM_POLICIES:
            raise ValueError(f"on_alarm must be one of {ALARM_POLICIES}, got {on_alarm!r}")
        for name, value in (("gate", gate), ("characterize_at_reset", characterize_at_reset)):
            if not isinstance(value, bool):
                raise ValueError(f"{name} must be True or False, got {value!r}")
        if characterize_at_reset and agent is None:
            raise ValueError(
                "characterize_at_reset=True asks the agent for z0 inside reset(), so it needs "
                "agent=; without one, the first AgentStep's initial is used (the default)"
            )
        self.agent = agent
        self.scorer = _load_scorer(scorer)
        self.k_min = int(self.scorer.k_min)
        self._check_agent_dims(agent)
        self._check_agent_identity(agent)
        self.alarm_threshold, self.alarm_steps, self.alarm_config = self._alarm_policy(alarm)
        if on_alarm == "truncate" and self.alarm_threshold is None:
            raise ValueError(
                "on_alarm='truncate' ends episodes when the alarm fires, so it needs alarm= a "
                "risk threshold or 'conformal'"
            )
        self.on_alarm = on_alarm
        self.gate = gate
        self.characterize_at_reset = characterize_at_reset
        self.characterization = None
        self.session = None
        self._k = 0
        self._alarmed = False
        # Why step() must wait for a reset ("" when it need not).
        self._needs_reset = "RiskMonitorWrapper: call reset() before step()"
        self._seen_step: AgentStep | None = None
        self._ood_info: dict[str, Any] = {}

    # -- construction helpers -------------------------------------------------------------

    def _check_agent_dims(self, agent: Any) -> None:
        z0_dim, d_h = _agent_dims(agent) if agent is not None else (None, None)
        wanted = (int(self.scorer.z0_dim), int(self.scorer.d_h))
        for what, got, want in (("z0", z0_dim, wanted[0]), ("representation", d_h, wanted[1])):
            if got is not None and got != want:
                raise ValueError(
                    f"the agent's {what} has {got} dimensions, the scorer bundle expects {want}: "
                    f"the bundle was trained on another policy; use a bundle trained on this "
                    f"agent's rollouts (vlascope collect + vlascope train)"
                )

    def _check_agent_identity(self, agent: Any) -> None:
        recorded = (getattr(self.scorer, "manifest", None) or {}).get("agent")
        identity = agent_identity(agent) if agent is not None else None
        if not isinstance(recorded, dict) or identity is None:
            return  # an agent or a bundle that declares nothing is not checked
        problems = identity_mismatch(recorded, identity)
        if problems:
            raise ValueError(
                f"the scorer bundle was trained on another agent than this one (the agent has "
                f"{'; '.join(problems)}): its embeddings and actions are not what the bundle "
                f"learned, so its scores would mean nothing. Use the agent the bundle records "
                f"(manifest.json 'agent': {recorded}), or train a bundle on this agent's "
                f"rollouts (vlascope collect + vlascope train)"
            )

    def _alarm_policy(self, alarm: Any) -> tuple[float | None, tuple[int, int], dict | None]:
        everywhere = (self.k_min, math.inf)
        if alarm is None:
            return None, everywhere, None
        if alarm == "conformal":
            where = f"the bundle {getattr(self.scorer, 'path', type(self.scorer).__name__)}"
            config = conformal_alarm(getattr(self.scorer, "manifest", None) or {}, where)
            return config.threshold, config.steps, dict(config)
        if isinstance(alarm, bool) or not isinstance(alarm, (int, float, np.floating)):
            raise ValueError(
                f"alarm must be None, a risk threshold in [0, 1] or 'conformal', got {alarm!r}"
            )
        if not 0.0 <= float(alarm) <= 1.0:
            raise ValueError(f"alarm threshold must be in [0, 1], got {alarm!r}")
        return float(alarm), everywhere, {"method": "threshold", "threshold": float(alarm)}

    # -- episode ----------------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self.characterization = None
        self.session = None
        self._k = 0
        self._alarmed = False
        self._ood_info = {}
        self._needs_reset = ""
        self._seen_step = getattr(self.agent, "last_step", None)
        if self.characterize_at_reset:
            self.agent.reset()
            probe = self.agent.act(obs)
            z0 = probe.initial if isinstance(probe, AgentStep) else None
            if z0 is None:
                raise RuntimeError(
                    "characterize_at_reset: the agent's first act() after reset() returned no "
                    "initial (z0); it does not follow the VLAAgent protocol"
                )
            self.agent.reset()
            self._seen_step = self.agent.last_step
            self._characterize(z0)
        info = dict(info)
        info.update(self._ood_info)
        info.update(risk_step=0, failure_risk=math.nan, alarm=False)
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        if self._needs_reset:
            raise ResetNeeded(self._needs_reset)
        step = self._agent_step(action)
        k = self._k + 1
        if self.characterization is None:
            if step.initial is None:
                raise RuntimeError(
                    "RiskMonitorWrapper: the first step after reset has no initial (z0); call "
                    "agent.reset() after env.reset() so that its first act() captures it, or "
                    "pass characterize_at_reset=True"
                )
            self._characterize(step.initial)
        # Everything is checked before the env moves, so a refused step loses nothing.
        command, representation = self._checked(step, k)
        obs, reward, terminated, truncated, info = self.env.step(step.action)
        self._k = k
        risk = math.nan
        if self.session is not None:
            risk = self.session.update(command, representation)
        # An alarm predicts the outcome, so the step that ends the episode (outcome known)
        # raises none; the conformal calibration scores prefixes up to T - 1 likewise.
        fired = (
            not self._alarmed
            and not (terminated or truncated)
            and self.alarm_threshold is not None
            and self.alarm_steps[0] <= k <= self.alarm_steps[1]
            and risk > self.alarm_threshold  # False for NaN
        )
        self._alarmed = self._alarmed or fired
        info = dict(info)
        info.update(self._ood_info)
        info.update(risk_step=k, failure_risk=risk, alarm=self._alarmed)
        if fired and self.on_alarm == "truncate":
            truncated = True
            self._needs_reset = (
                f"RiskMonitorWrapper: the alarm ended this episode at step {k} "
                "(on_alarm='truncate'); call reset()"
            )
        return obs, reward, terminated, truncated, info

    # -- per-step work ------------------------------------------------------------------------

    def _agent_step(self, action: Any) -> AgentStep:
        if isinstance(action, AgentStep):
            return action
        if isinstance(action, dict):
            missing = [key for key in _STEP_KEYS if key not in action]
            if missing:
                raise ValueError(
                    f"RiskMonitorWrapper: an action dict needs {', '.join(_STEP_KEYS)} (and "
                    f"optionally initial); this one lacks {', '.join(missing)}"
                )
            return AgentStep(
                action=action["action"],
                command=action["command"],
                representation=action["representation"],
                initial=action.get("initial"),
            )
        if self.agent is None:
            raise TypeError(
                f"RiskMonitorWrapper: got a plain action ({type(action).__name__}) and no "
                "agent: pass agent= to the wrapper, or send the AgentStep (or a dict with "
                "action, command, representation, initial) as the action"
            )
        step = self.agent.last_step
        k = self._k + 1
        if not isinstance(step, AgentStep):
            raise RuntimeError(
                f"RiskMonitorWrapper: agent.last_step is {type(step).__name__} at step {k}: "
                "the agent produced no step; call agent.act(obs) before each env.step()"
            )
        if step is self._seen_step:
            raise RuntimeError(
                f"RiskMonitorWrapper: agent.last_step did not change before step {k}; call "
                "agent.act(obs) once per env.step() and send its action"
            )
        self._seen_step = step
        return step

    def _characterize(self, z0: Any) -> None:
        z = np.asarray(z0)
        if z.shape != (int(self.scorer.z0_dim),):
            raise ValueError(
                f"RiskMonitorWrapper: the agent's initial (z0) has shape {z.shape}, the scorer "
                f"bundle expects ({self.scorer.z0_dim},): use a bundle trained on this agent's "
                "rollouts"
            )
        ood = self.scorer.characterize(z)
        self.characterization = ood
        if ood.gate or not self.gate:
            self.session = self.scorer.session(ood.type)
        self._ood_info = {"ood_score": ood.score, "ood_type": ood.type, "ood_gate": ood.gate}

    def _checked(self, step: AgentStep, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The step's command and representation as float64, or a ValueError naming step k."""
        command = np.asarray(step.command, dtype=np.float64)
        representation = np.asarray(step.representation, dtype=np.float64)
        if command.shape != (7,):
            raise ValueError(
                f"RiskMonitorWrapper, step {k}: command must have shape (7,) "
                f"[tx, ty, tz, rx, ry, rz, g], got {command.shape}"
            )
        d_h = int(self.scorer.d_h)
        if representation.shape != (d_h,):
            raise ValueError(
                f"RiskMonitorWrapper, step {k}: representation has shape "
                f"{representation.shape}, the scorer bundle expects ({d_h},): use a bundle "
                "trained on this agent's rollouts"
            )
        for name, x in (("command", command), ("representation", representation)):
            if not np.isfinite(x).all():
                bad = int(np.flatnonzero(~np.isfinite(x))[0])
                raise ValueError(
                    f"RiskMonitorWrapper, step {k}: {name} must be finite; element {bad} is "
                    f"{x[bad]}"
                )
        if self.session is not None:
            # The session's own checks (training ranges, overflow), before the env moves.
            try:
                self.session.check(command, representation)
            except ValueError as err:
                raise ValueError(f"RiskMonitorWrapper, step {k}: {err}") from None
        return command, representation

    @property
    def risk_step(self) -> int:
        """``k``: the policy actions executed in this episode."""
        return self._k

    @property
    def alarmed(self) -> bool:
        return self._alarmed

    @property
    def shift_types(self) -> tuple[str, ...]:
        return SHIFT_TYPES
