"""SAFE-MLP and SAFE-LSTM: failure detectors on the policy's execution-step representations.

Rebuilt from SAFE's description and code (Gu et al., NeurIPS 2025) in the harness's
interface. Both read the final-layer hidden state at the last prompt token
(``Rollout.representations``), unnormalised, and score every step; their readout is the
running maximum of the per-step score (SAFE's "by this step" detection rule: an alarm is
raised once the score has crossed the threshold). Needs torch.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from vlascope_gym.baselines.inputs import check_rollouts, check_vector
from vlascope_gym.baselines.neural import (
    NeuralBaseline,
    Sequences,
    class_weights,
    deterministic,
    l2_penalty,
    masked_rollout_mean,
    nn,
    segmented_lstm,
    torch,
    train_network,
)
from vlascope_gym.scoring.rollout import Rollout


@dataclass(eq=False, repr=False, kw_only=True)  # parameters as fields, as NeuralBaseline
class _SafeBaseline(NeuralBaseline):
    """Shared parameters, data handling and training of the two SAFE variants.

    The loss of a batch of ``B`` rollouts is SAFE's: each rollout's loss is the mean of its
    per-step losses over its valid steps; failures and successes are summed separately,
    weighted by the inverse class frequencies of the whole training set
    (``n / (n_class + 1)``), and divided by ``B``; plus ``lam`` times the sum of squared
    non-bias parameters. Adam with a constant learning rate, ``epochs`` full passes,
    batch 512, no early stopping (SAFE's defaults). ``lr=None`` takes the variant's SAFE
    default (``default_lr``). Training holds the representations as one padded float32
    tensor, ``N x T_max x d_h x 4`` bytes (1.4 GB for 400 rollouts of 220 steps at
    ``d_h = 4096``).
    """

    lr: float | None = None
    lam: float = 1.0
    epochs: int = 1000
    batch_size: int = 512
    hidden_size: int = 256
    default_lr: ClassVar[float] = 1e-3

    def _validate_params(self) -> None:
        for name in ("epochs", "batch_size", "hidden_size"):
            value = getattr(self, name)
            if not isinstance(value, int | np.integer) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if self.lr is not None and not self.lr > 0:
            raise ValueError(f"lr must be positive (or None for the default), got {self.lr!r}")
        if not self.lam >= 0:
            raise ValueError(f"lam (the L2 weight lambda) must be >= 0, got {self.lam!r}")

    def _sequences(self, rollouts: Sequence[Rollout]) -> Sequences:
        for r in rollouts:
            if r.representations.shape[1] != self.n_features_in_:
                raise ValueError(
                    f"rollout {r.rollout_id}: representations have d_h = "
                    f"{r.representations.shape[1]}, the model was fitted on "
                    f"d_h = {self.n_features_in_}"
                )
        return Sequences.from_arrays(
            [r.representations.astype(np.float32) for r in rollouts],
            [r.failed for r in rollouts],
        )

    def fit(self, rollouts: Sequence[Rollout], validation=None):
        """Train on ``rollouts`` (``validation`` is accepted for a uniform interface and
        ignored: SAFE trains a fixed number of epochs)."""
        self._validate_params()
        rollouts = check_rollouts(rollouts)
        dims = {r.representations.shape[1] for r in rollouts}
        if len(dims) > 1:
            raise ValueError(f"rollouts have mixed representation dimensions {sorted(dims)}")
        self.n_features_in_ = dims.pop()
        data = self._sequences(rollouts)
        w_fail, w_success = class_weights([r.failed for r in rollouts])
        self.class_weights_ = {"failure": w_fail, "success": w_success}

        def loss_fn(net, batch: Sequences) -> torch.Tensor:
            return self.loss(net, batch, w_fail, w_success)

        with deterministic(self.seed) as gen:
            self.net_ = self._build_net()
            lr = self.default_lr if self.lr is None else self.lr
            opt = torch.optim.Adam(self.net_.parameters(), lr=lr)
            self.training_log_ = train_network(
                self.net_,
                loss_fn,
                data,
                epochs=self.epochs,
                batch_size=self.batch_size,
                optimizer=opt,
                generator=gen,
                progress=type(self).__name__ if self.progress else False,
            )
        return self

    def loss(self, net: nn.Module, batch: Sequences, w_fail: float, w_success: float):
        """SAFE's training loss of one batch (see the class notes)."""
        per_rollout = masked_rollout_mean(self._step_losses(net, batch), batch.mask)
        f = batch.failed
        monitor = (
            w_fail * (f * per_rollout).sum() + w_success * ((1 - f) * per_rollout).sum()
        ) / len(f)
        return monitor + self.lam * l2_penalty(net)

    def session(self, *, instruction: str | None = None, ood_type: str | None = None):
        """Streaming state for one rollout (SAFE conditions on nothing but the steps)."""
        self._check_fitted()
        return self._session_class(self)

    def _representation(self, representation) -> torch.Tensor:
        h = check_vector(representation, "representation", self.n_features_in_)
        return torch.from_numpy(h.astype(np.float32))


class _MLPNet(nn.Module):
    def __init__(self, d_in: int, hidden: int) -> None:
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(d_in, hidden), nn.ReLU(), nn.Linear(hidden, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.mlp(x).squeeze(-1))


def _valid_step_scores(net: nn.Module, seqs: Sequences) -> torch.Tensor:
    """``(N, T)`` per-step scores ``p_t``, 0 on padding (equal to ``net(x) * mask``).

    The MLP scores steps independently, so it runs on the valid steps only: padding is
    about a quarter of a batch when rollouts end early, and this is SAFE-MLP's whole cost.
    """
    valid = seqs.mask.bool()
    p = seqs.mask.new_zeros(seqs.mask.shape)
    p[valid] = net(seqs.valid_steps())
    return p


class SafeMLP(_SafeBaseline):
    """SAFE-MLP: an MLP scores each step; the failure score accumulates the scores.

    ``p_t = sigmoid(Linear(256, 1)(ReLU(Linear(d_h, 256)(h_t))))`` and the cumulative score
    ``s_k = sum_{t <= k} p_t``. Loss per step ``+s_t`` for successful rollouts and ``-s_t``
    for failures (then aggregated as described in the class notes of the SAFE baselines).
    Readout: the running maximum of ``s_k`` (equal to ``s_k``, which never decreases; it
    is a score in [0, k], not a probability). ``lr`` and ``lam`` are selected from
    {1e-4, 3e-4, 1e-3} x {1e-3, 1e-2, 1e-1, 1} by the selection protocol.

    Example:
        >>> model = SafeMLP(lr=1e-3, lam=1e-2, epochs=2).fit(rollouts)   # doctest: +SKIP
        >>> s = model.session()                                          # doctest: +SKIP
        >>> score = s.update(step.command, step.representation)          # doctest: +SKIP
    """

    default_lr = 1e-3

    def _build_net(self) -> nn.Module:
        return _MLPNet(self.n_features_in_, self.hidden_size)

    def _step_losses(self, net, batch: Sequences) -> torch.Tensor:
        s = torch.cumsum(_valid_step_scores(net, batch), dim=1)
        sign = 1.0 - 2.0 * batch.failed[:, None]
        return sign * s

    def _forward_scores(self, seqs: Sequences) -> torch.Tensor:
        s = torch.cumsum(_valid_step_scores(self.net_, seqs), dim=1)
        return torch.cummax(s, dim=1).values

    @property
    def _session_class(self):
        return SafeMLPSession


class _SafeSession:
    """What the two SAFE sessions share: the running max of a per-step score (the readout).

    Subclasses implement ``_score(h)``, the score after the step with representation ``h``
    (updating their own state); ``update`` checks ``h`` before anything changes.
    """

    def __init__(self, model: _SafeBaseline) -> None:
        self._model = model
        self._max = -np.inf
        self.step = 0

    def update(self, command=None, representation=None, action=None) -> float:
        h = self._model._representation(representation)
        with torch.inference_mode():
            score = self._score(h)
        self._max = max(self._max, score)
        self.step += 1
        return self._max


class SafeMLPSession(_SafeSession):
    """SAFE-MLP's streaming state: the running sum of step scores and its running max."""

    _sum = 0.0

    def _score(self, h: torch.Tensor) -> float:
        # Summed in float64 here, in float32 by torch.cumsum offline: equal to ~1e-6.
        self._sum += float(self._model.net_(h[None]).item())
        return self._sum


class _LSTMNet(nn.Module):
    def __init__(self, d_in: int, hidden: int) -> None:
        super().__init__()
        self.lstm = nn.LSTM(d_in, hidden, batch_first=True)
        self.fc = nn.Linear(hidden, 1)

    def forward(self, x: torch.Tensor, state=None):
        out, state = self.lstm(x, state)
        return self.fc(out).squeeze(-1), state

    def padded_logits(self, seqs: Sequences) -> torch.Tensor:
        """``(N, T)`` logits of a padded batch from a zero state, skipping most padding
        (:func:`~vlascope_gym.baselines.neural.segmented_lstm`); the padded steps' logits
        are the bias, masked out by the loss and cut off by the readout."""
        return self.fc(segmented_lstm(self.lstm, seqs.x, seqs.mask)).squeeze(-1)


class SafeLSTM(_SafeBaseline):
    """SAFE-LSTM: a one-layer LSTM(d_h, 256) and Linear(256, 1) with a sigmoid per step.

    Loss per step: binary cross-entropy of ``p_t`` against the failure label (then
    aggregated as described in the class notes of the SAFE baselines). Readout: the
    running maximum of ``p_t``. ``lr`` and ``lam`` are selected from
    {1e-4, 3e-4, 1e-3} x {1e-3, 1e-2, 1e-1, 1}; SAFE's own default lr is 3e-4.
    """

    default_lr = 3e-4

    def _build_net(self) -> nn.Module:
        return _LSTMNet(self.n_features_in_, self.hidden_size)

    def _step_losses(self, net, batch: Sequences) -> torch.Tensor:
        logits = net.padded_logits(batch)
        target = batch.failed[:, None].expand_as(logits)
        return nn.functional.binary_cross_entropy_with_logits(logits, target, reduction="none")

    def _forward_scores(self, seqs: Sequences) -> torch.Tensor:
        logits = self.net_.padded_logits(seqs)
        return torch.cummax(torch.sigmoid(logits), dim=1).values

    @property
    def _session_class(self):
        return SafeLSTMSession


class SafeLSTMSession(_SafeSession):
    """SAFE-LSTM's streaming state: the LSTM state and the running max of ``p_t``."""

    _state = None

    def _score(self, h: torch.Tensor) -> float:
        logits, self._state = self._model.net_(h[None, None], self._state)
        return float(torch.sigmoid(logits).item())
