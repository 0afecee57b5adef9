"""ActProbe: an instruction-conditioned LSTM on action magnitude and temporal consistency.

Rebuilt from its authors' description in the harness's interface (``fit(rollouts)``,
``session(instruction=...).update(...)``, ``predict_rollout``). Needs torch.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vlascope_gym.baselines.inputs import check_rollouts, check_vector
from vlascope_gym.baselines.neural import (
    NeuralBaseline,
    Sequences,
    deterministic,
    nn,
    torch,
    train_network,
)
from vlascope_gym.baselines.text import DEFAULT_DIM, InstructionEncoder
from vlascope_gym.scoring.rollout import Rollout

ACTION_SOURCES = ("actions", "commands")


def actprobe_features(actions: np.ndarray) -> np.ndarray:
    """``(T, 2)`` raw per-step action features of ``(T, 7)`` actions.

    Column 0 is the action magnitude ``sqrt(mean_j a_{t,j}^2)`` (an RMS over the 7
    dimensions), column 1 the temporal consistency error ``mean_j (a_{t,j} - a_{t-1,j})^2``
    (0 at the first step).
    """
    a = np.asarray(actions, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 7:
        raise ValueError(f"actions must be (T, 7), got {a.shape}")
    rms = np.sqrt(np.mean(a**2, axis=1))
    cons = np.zeros(len(a))
    cons[1:] = np.mean(np.diff(a, axis=0) ** 2, axis=1)
    return np.stack([rms, cons], axis=1)


class _ActProbeNet(nn.Module):
    def __init__(self, embedding_dim: int, instruction_size: int, hidden_size: int, dropout):
        super().__init__()
        self.instruction = nn.Sequential(nn.Linear(embedding_dim, instruction_size), nn.ReLU())
        self.h0 = nn.Linear(instruction_size, hidden_size)
        self.c0 = nn.Linear(instruction_size, hidden_size)
        self.lstm = nn.LSTM(3, hidden_size, batch_first=True)
        # nn.LSTM's own dropout acts between stacked layers only and is a no-op for one
        # layer, so ActProbe's dropout 0.4 is applied to the LSTM output instead.
        self.dropout = nn.Dropout(dropout)
        self.head = nn.Sequential(
            nn.Linear(hidden_size + 3, 16), nn.ReLU(), nn.Linear(16, 8), nn.ReLU(), nn.Linear(8, 1)
        )

    def initial_state(self, embedding: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        e = self.instruction(embedding)
        return self.h0(e).unsqueeze(0), self.c0(e).unsqueeze(0)

    def forward(self, x: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor]):
        out, state = self.lstm(x, state)
        logits = self.head(torch.cat([self.dropout(out), x], dim=-1)).squeeze(-1)
        return logits, state


def actprobe_loss(net: _ActProbeNet, batch: Sequences) -> torch.Tensor:
    """Per-step binary cross-entropy against the failure label, mean over valid steps."""
    logits, _ = net(batch.x, net.initial_state(batch.context))
    target = batch.failed[:, None].expand_as(logits)
    per_step = nn.functional.binary_cross_entropy_with_logits(logits, target, reduction="none")
    return (per_step * batch.mask).sum() / batch.mask.sum()


@dataclass(eq=False, repr=False, kw_only=True)  # parameters as fields, as NeuralBaseline
class ActProbe(NeuralBaseline):
    """ActProbe failure predictor.

    Per-step inputs ``[z(RMS magnitude), z(consistency error), t / 100]``: the two action
    features of :func:`actprobe_features`, z-scored with the training steps' mean and
    standard deviation, and the 0-based time index ``t = k - 1`` of the ``k``-th action.
    The instruction embedding (:class:`~vlascope_gym.baselines.text.InstructionEncoder`,
    1,024-dimensional) goes through Linear(E, 16) + ReLU and then Linear(16, 32) each to
    the LSTM's initial ``h0`` and ``c0``. LSTM(3, 32), dropout 0.4 on its output, then an
    MLP on ``[LSTM output, inputs]`` 35 -> 16 -> 8 -> 1 with ReLUs and a sigmoid: about
    23 K parameters with E = 1,024. Loss: per-step binary cross-entropy against the
    rollout's failure label, masked to valid steps (mean over all valid steps of a batch).
    AdamW (lr 1e-3, weight decay 1e-4), cosine schedule over ``epochs``, batch 64,
    gradient clipping 1.0; with ``fit(..., validation=...)`` early stopping on the
    validation loss (``patience`` epochs; the best epoch's weights are kept).

    Following the paper, the action features are computed on the executed env actions
    (``Rollout.actions``, ``action_source="actions"``), not the decoded commands; pass
    ``action_source="commands"`` for stores that did not record actions.

    Args:
        epochs: length of the cosine schedule and the training budget.
        train_epochs: stop after this many epochs of that schedule (the selection
            protocol's refit uses the early-stopping epoch); None trains all ``epochs``.
        patience: early-stopping patience in epochs (used only with validation data); the
            authors' description gives none, 50 is this implementation's choice (an eighth
            of the 400-epoch schedule).
        seed: seeds the weight initialisation, the dropout masks and the batch order.
        progress: show a tqdm bar over epochs.

    Example:
        >>> model = ActProbe(epochs=2).fit(rollouts)                    # doctest: +SKIP
        >>> s = model.session(instruction=rollout.instruction)          # doctest: +SKIP
        >>> risk = s.update(step.command, step.representation, action=step.action)  # doctest: +SKIP
    """

    epochs: int = 400
    train_epochs: int | None = None
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-4
    dropout: float = 0.4
    clip_grad_norm: float = 1.0
    patience: int = 50
    hidden_size: int = 32
    instruction_size: int = 16
    embedding_dim: int = DEFAULT_DIM
    action_source: str = "actions"

    def _validate_params(self) -> None:
        for name in ("epochs", "batch_size", "patience", "hidden_size", "instruction_size"):
            value = getattr(self, name)
            if not isinstance(value, int | np.integer) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if self.train_epochs is not None and not 1 <= self.train_epochs <= self.epochs:
            raise ValueError(
                f"train_epochs must be None or in [1, epochs={self.epochs}], "
                f"got {self.train_epochs!r}"
            )
        if self.action_source not in ACTION_SOURCES:
            raise ValueError(
                f"action_source must be one of {ACTION_SOURCES}, got {self.action_source!r}"
            )
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout!r}")

    # -- data --------------------------------------------------------------------------

    def _actions(self, rollout: Rollout) -> np.ndarray:
        if self.action_source == "commands":
            return rollout.commands
        if rollout.actions is None:
            raise ValueError(
                f"rollout {rollout.rollout_id} has no env actions (Rollout.actions is None); "
                "ActProbe uses executed actions by default; record them, or pass "
                "action_source='commands' to use the decoded commands"
            )
        return rollout.actions

    def _step_inputs(self, rollout: Rollout) -> np.ndarray:
        feats = (actprobe_features(self._actions(rollout)) - self.feature_mean_) / (
            self.feature_scale_
        )
        t = np.arange(rollout.T, dtype=np.float64)[:, None] / 100.0
        return np.concatenate([feats, t], axis=1)

    def _sequences(self, rollouts: Sequence[Rollout]) -> Sequences:
        context = self.encoder_.encode_many(r.instruction for r in rollouts)
        return Sequences.from_arrays(
            [self._step_inputs(r) for r in rollouts], [r.failed for r in rollouts], context
        )

    # -- fitting -----------------------------------------------------------------------

    def fit(
        self, rollouts: Sequence[Rollout], validation: Sequence[Rollout] | None = None
    ) -> ActProbe:
        """Train on ``rollouts``; with ``validation``, early-stop on its loss."""
        self._validate_params()
        rollouts = check_rollouts(rollouts, "rollouts")
        validation = (
            None
            if validation is None
            else check_rollouts(validation, "validation", both_outcomes=False)
        )
        raw = np.concatenate([actprobe_features(self._actions(r)) for r in rollouts])
        self.feature_mean_ = raw.mean(axis=0)
        scale = raw.std(axis=0)
        # A constant feature carries no information; scale 1 keeps it finite at zero.
        self.feature_scale_ = np.where(scale > 0, scale, 1.0)
        self.encoder_ = InstructionEncoder(dim=self.embedding_dim)
        data = self._sequences(rollouts)
        val = None if validation is None else self._sequences(validation)
        with deterministic(self.seed) as gen:
            self.net_ = _ActProbeNet(
                self.embedding_dim, self.instruction_size, self.hidden_size, self.dropout
            )
            opt = torch.optim.AdamW(
                self.net_.parameters(), lr=self.lr, weight_decay=self.weight_decay
            )
            sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=self.epochs)
            self.training_log_ = train_network(
                self.net_,
                actprobe_loss,
                data,
                epochs=self.train_epochs or self.epochs,
                batch_size=self.batch_size,
                optimizer=opt,
                scheduler=sched,
                generator=gen,
                clip_grad_norm=self.clip_grad_norm,
                validation=val,
                patience=self.patience,
                progress="ActProbe" if self.progress else False,
            )
        return self

    def _forward_scores(self, seqs: Sequences) -> torch.Tensor:
        logits, _ = self.net_(seqs.x, self.net_.initial_state(seqs.context))
        return torch.sigmoid(logits)

    def session(self, *, instruction: str, ood_type: str | None = None) -> ActProbeSession:
        """Streaming state for one rollout, conditioned on its ``instruction``."""
        self._check_fitted()
        return ActProbeSession(self, instruction)


class ActProbeSession:
    """ActProbe's per-rollout streaming state: the LSTM state and the previous action.

    ``update(command, representation, action=...)`` reads the env ``action`` (or the
    ``command`` for a model fitted with ``action_source="commands"``) and ignores the
    representation. O(1) per step.
    """

    def __init__(self, model: ActProbe, instruction: str) -> None:
        self._model = model
        embedding = torch.from_numpy(model.encoder_.encode(instruction))[None]
        with torch.inference_mode():
            self._state = model.net_.initial_state(embedding)
        self._prev: np.ndarray | None = None
        self.step = 0

    def update(self, command=None, representation=None, action=None) -> float:
        m = self._model
        if m.action_source == "actions":
            hint = "; ActProbe was fitted on env actions: pass action=step.action"
            a = check_vector(action, "action", 7, hint)
        else:
            a = check_vector(command, "command", 7)
        rms = np.sqrt(np.mean(a**2))
        cons = 0.0 if self._prev is None else np.mean((a - self._prev) ** 2)
        z = (np.array([rms, cons]) - m.feature_mean_) / m.feature_scale_
        x = torch.tensor([[[z[0], z[1], self.step / 100.0]]], dtype=torch.float32)
        with torch.inference_mode():
            logits, state = m.net_(x, self._state)
        self._state, self._prev, self.step = state, a, self.step + 1
        return float(torch.sigmoid(logits).item())
