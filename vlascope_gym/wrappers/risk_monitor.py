"""RiskMonitorWrapper: ``ood_score``, ``ood_type`` and ``failure_risk`` in ``info``, every step.

Only the wiring: the step is read by ``agents.base.read_step``, the scorer and its alarm
come from ``scoring.contract``, and the scorer's session alone validates the inputs.
"""

from __future__ import annotations

import math
import warnings
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium.error import ResetNeeded

from vlascope_gym.agents.base import AgentStep, VLAAgent, read_step
from vlascope_gym.scoring.conformal import ConformalThreshold
from vlascope_gym.scoring.contract import (
    as_scorer,
    characterize_initial,
    check_agent,
    open_session,
)
from vlascope_gym.wrappers.deprecated import ConformalAlarm, conformal_alarm

__all__ = ["ALARM_POLICIES", "ConformalAlarm", "RiskMonitorWrapper", "conformal_alarm"]

ALARM_POLICIES = ("flag", "truncate")
"""What ``on_alarm`` may be: only report the alarm, or also end the episode."""

_WHO = "RiskMonitorWrapper"


class RiskMonitorWrapper(gym.Wrapper):
    """Adds VLA-Scope's OOD characterization and streaming failure risk to ``info``.

    After every ``step`` the ``info`` dict has:

    - ``ood_score`` (float): the OOD score ``d(z0)`` of the episode's initial input;
    - ``ood_type`` (str): the predicted shift type, one of ``SHIFT_TYPES`` (also when the
      gate is closed: the type classifier always answers);
    - ``ood_gate`` (bool): the rollout is admitted to the risk predictor: ``ood_score >
      threshold`` (0.5), or a shift type's probability above the bundle's type gate for it
      (the shipped bundle's: language, 0.5);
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
    reset, as in the paper: no extra forward pass. The reset's ``info`` has ``risk_step=0``,
    ``failure_risk=nan`` and ``alarm=False``; to have the OOD fields before the first step,
    call :meth:`characterize` with the agent's first step's ``initial`` (the wrapper never
    calls the agent itself).

    The step (:func:`~vlascope_gym.agents.base.read_step`): an
    :class:`~vlascope_gym.agents.AgentStep` (or a dict of its fields) passed as the action
    is used and stripped to its env action, as inside ``gymnasium.vector`` envs (the agents
    run in the main process); a plain action needs ``agent=``, whose ``last_step`` is read.
    The scorer's session validates it before the inner env moves (a refused step raises a
    ValueError and loses nothing) and adds it after, in O(1) (``session.skip`` only counts it
    if the gate did not admit the rollout). The action, observation and reward are never
    changed; only ``on_alarm="truncate"`` ends the episode (``truncated=True``), saving the
    simulation time of a predicted failure.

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
        agent: the :class:`~vlascope_gym.agents.VLAAgent` whose ``last_step`` is read at
            each step; None when every action is an ``AgentStep`` or a dict (vector envs).
        scorer: a bundle directory, ``"builtin"`` (the bundle shipped in the package), a
            :class:`~vlascope_gym.scoring.Scorer`, a fitted
            :class:`~vlascope_gym.scoring.VLAScope`, or any
            :class:`~vlascope_gym.scoring.ScorerLike`.
        alarm: ``None`` (no alarm), a risk threshold in [0, 1] (alarm when
            ``failure_risk > threshold``, at any scored step), or ``"conformal"``: the
            split-conformal threshold stored in the bundle by ``vlascope train``
            (``scorer.alarm``, from ``manifest["alarm"]``), armed over the step range it was
            calibrated on.
        on_alarm: ``"flag"`` (report it in ``info``) or ``"truncate"`` (also end the episode).
        gate: apply the OOD gate (the paper's deployment). ``False`` scores every rollout
            under its predicted type, as the paper's gate-independent evaluation does.
        characterize_at_reset: deprecated: ``reset`` calls ``agent.reset()``, ``act(obs)``
            and ``reset()`` again for the OOD fields in its ``info``; call
            :meth:`characterize` with the first step's ``initial`` instead.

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
        if characterize_at_reset:
            msg = "characterize_at_reset=True is deprecated (the wrapper should not drive the "
            msg += "agent): after env.reset() and agent.reset(), call monitor.characterize("
            msg += "agent.act(obs).initial), then send that step's action"
            warnings.warn(msg, DeprecationWarning, stacklevel=2)
        self.agent = agent
        self.scorer = as_scorer(scorer, _WHO)
        self.k_min = int(self.scorer.k_min)
        if agent is not None:
            check_agent(self.scorer, agent, _WHO)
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
        self.session = self._session = None  # _session validates even when the gate is closed
        # _scored: this episode's risk is computed (the gate); _armed: the alarm can still fire
        self._k, self._scored, self._alarmed, self._armed = 0, False, False, False
        # Why step() must wait for a reset ("" when it need not).
        self._needs_reset = f"{_WHO}: call reset() before step()"
        self._seen_step: AgentStep | None = None
        self._ood_info: dict[str, Any] = {}

    def _alarm_policy(self, alarm: Any) -> tuple[float | None, tuple[int, int], dict | None]:
        everywhere = (self.k_min, math.inf)
        if alarm is None:
            return None, everywhere, None
        if alarm == "conformal":
            fitted = getattr(self.scorer, "alarm", None)  # optional in ScorerLike
            if fitted is None:
                where = f"the bundle {getattr(self.scorer, 'path', type(self.scorer).__name__)}"
                ConformalThreshold.from_manifest(None, where=f"alarm='conformal': {where}")
            return fitted.threshold_, fitted.steps_, fitted.to_manifest()
        if isinstance(alarm, bool) or not isinstance(alarm, (int, float, np.floating)):
            raise ValueError(
                f"alarm must be None, a risk threshold in [0, 1] or 'conformal', got {alarm!r}"
            )
        if not 0.0 <= float(alarm) <= 1.0:
            raise ValueError(f"alarm threshold must be in [0, 1], got {alarm!r}")
        return float(alarm), everywhere, {"method": "threshold", "threshold": float(alarm)}

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self.characterization = None
        self.session = self._session = None
        self._k, self._scored, self._alarmed = 0, False, False
        self._armed = self.alarm_threshold is not None
        self._ood_info = {}
        self._needs_reset = ""
        self._seen_step = getattr(self.agent, "last_step", None)
        if self.characterize_at_reset:  # deprecated: see __init__
            self.agent.reset()
            z0 = getattr(self.agent.act(obs), "initial", None)
            if z0 is None:
                raise RuntimeError(
                    "characterize_at_reset: the agent's first act() after reset() returned no "
                    "initial (z0); it does not follow the VLAAgent protocol"
                )
            self.agent.reset()
            self._seen_step = self.agent.last_step
            self.characterize(z0)
        info = dict(info)
        info.update(self._ood_info)
        info.update(risk_step=0, failure_risk=math.nan, alarm=False)
        return obs, info

    def characterize(self, z0: Any) -> dict[str, Any]:
        """Characterize this episode from the agent's ``initial`` (``z0``) before its first step.

        Returns the OOD fields (``ood_score``, ``ood_type``, ``ood_gate``) that every later
        ``info`` carries; the first step's own ``initial`` is then not read again. A
        ValueError (a z0 the scorer refuses) changes nothing.
        """
        if self._needs_reset:
            raise ResetNeeded(self._needs_reset)
        if self._k:
            raise RuntimeError(
                f"{_WHO}: characterize() comes before the episode's first step; this one is "
                f"at step {self._k}"
            )
        ood = characterize_initial(self.scorer, z0, _WHO)
        self.characterization = ood
        self._session = open_session(self.scorer, ood)
        self._scored = ood.gate or not self.gate
        self.session = self._session if self._scored else None
        self._ood_info = {"ood_score": ood.score, "ood_type": ood.type, "ood_gate": ood.gate}
        return dict(self._ood_info)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        if self._needs_reset:
            raise ResetNeeded(self._needs_reset)
        k = self._k + 1
        step = action  # read_step's first case written in: its call costs 4 us, cache-cold
        if type(step) is not AgentStep or step is self._seen_step:
            step = read_step(self.agent, action, previous=self._seen_step, k=k, who=_WHO)
        session = self._session
        if session is None:
            if step.initial is None:
                raise RuntimeError(
                    f"{_WHO}: the first step after reset has no initial (z0); call "
                    "agent.reset() after env.reset() so that its first act() captures it, or "
                    "call characterize(z0) before the first step"
                )
            self.characterize(step.initial)
            session = self._session
        try:  # the one validation of the step, before the env moves: a refusal loses nothing
            checked = session.check(step.command, step.representation)
        except ValueError as err:
            raise ValueError(f"{_WHO}, step {k}: {err}") from None
        obs, reward, terminated, truncated, info = self.env.step(step.action)
        # The caches now hold the inner step's data: every name read costs, so read few.
        self._seen_step, self._k = step, k
        if self._scored:
            risk = session.commit(checked)
            # None at the step that ends the episode: its outcome is known (calibration: T - 1)
            armed = self._armed and self.alarm_steps[0] <= k <= self.alarm_steps[1]
            if armed and risk > self.alarm_threshold and not (terminated or truncated):  # NaN: no
                self._alarmed, self._armed = True, False
                if self.on_alarm == "truncate":
                    truncated = True
                    self._needs_reset = f"{_WHO}: the alarm ended this episode at step {k} "
                    self._needs_reset += "(on_alarm='truncate'); call reset()"
        else:  # not admitted by the gate: no risk at all, the step only counted
            getattr(session, "skip", session.commit)(checked)  # skip: optional in SessionLike
            risk = math.nan
        info = info if type(info) is dict else dict(info)  # a fresh dict per step: add to it
        info.update(self._ood_info)
        info["risk_step"], info["failure_risk"], info["alarm"] = k, risk, self._alarmed
        return obs, reward, terminated, truncated, info

    @property
    def risk_step(self) -> int:
        """``k``: the policy actions executed in this episode."""
        return self._k

    @property
    def alarmed(self) -> bool:
        return self._alarmed
