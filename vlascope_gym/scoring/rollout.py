"""The rollout record that every fitting, scoring and evaluation function consumes."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vlascope_gym.taxonomy import IN_DISTRIBUTION, check_category


@dataclass
class Rollout:
    """One finished episode of a policy, as the scoring pipeline sees it.

    Attributes:
        rollout_id: unique identifier within a dataset.
        task_id: the task (the leave-one-task-out group).
        category: ``"id"`` or one of :data:`vlascope_gym.taxonomy.SHIFT_TYPES`.
        instruction: the instruction the policy was shown.
        z0: ``(2 * d_model,)`` initial representation ``[mean image tokens, mean text tokens]``.
        commands: ``(T, 7)`` decoded commands of the ``T`` executed policy actions.
        representations: ``(T, d_h)`` final-layer hidden states, one per executed action.
        success: whether the task succeeded within the action budget.
        shift: the shift description (``{"type": ..., "level": ..., "params": ...}``).
        level: shift level 1-5, ``None`` in distribution.
        init_state_id: the scene's initial-state index, if known.
        seed: the reset seed, if known.
        actions: ``(T, 7)`` env actions as executed, if recorded.
        original_instruction: the task's unshifted instruction, if known.
    """

    rollout_id: str
    task_id: int
    category: str
    instruction: str
    z0: np.ndarray
    commands: np.ndarray
    representations: np.ndarray
    success: bool
    shift: dict[str, Any] = field(default_factory=dict)
    level: int | None = None
    init_state_id: int | None = None
    seed: int | None = None
    actions: np.ndarray | None = None
    original_instruction: str | None = None

    def __post_init__(self) -> None:
        check_category(self.category)
        self.task_id = int(self.task_id)
        self.success = bool(self.success)
        self.z0 = np.asarray(self.z0)
        self.commands = np.asarray(self.commands)
        self.representations = np.asarray(self.representations)
        if self.z0.ndim != 1:
            raise ValueError(f"rollout {self.rollout_id}: z0 must be 1-D, got {self.z0.shape}")
        if self.commands.ndim != 2 or self.commands.shape[1] != 7:
            raise ValueError(
                f"rollout {self.rollout_id}: commands must be (T, 7), got {self.commands.shape}"
            )
        if self.representations.ndim != 2 or len(self.representations) != len(self.commands):
            raise ValueError(
                f"rollout {self.rollout_id}: representations must be (T, d_h) with "
                f"T = {len(self.commands)}, got {self.representations.shape}"
            )
        if self.actions is not None:
            self.actions = np.asarray(self.actions)
            if self.actions.shape != self.commands.shape:
                raise ValueError(
                    f"rollout {self.rollout_id}: actions must be {self.commands.shape}, "
                    f"got {self.actions.shape}"
                )

    @property
    def T(self) -> int:  # noqa: N802 - the paper's name
        """Number of executed policy actions."""
        return len(self.commands)

    @property
    def failed(self) -> bool:
        """The prediction target ``y = 1``: the task did not succeed within the budget."""
        return not self.success

    @property
    def is_ood(self) -> bool:
        return self.category != IN_DISTRIBUTION
