"""What the PyTorch baselines share: determinism, padded rollout batches, the training loop.

Importing this module imports torch; it raises an ImportError that says how to install it
when torch is missing (torch is in the ``vla`` extra, not a core dependency).
"""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

try:
    import torch
    from torch import nn
except ImportError as exc:  # pragma: no cover - exercised in a subprocess test
    raise ImportError(
        "the neural baselines (ActProbe, SAFE-MLP, SAFE-LSTM) need PyTorch, which is not "
        "installed; install the 'vla' extra: pip install 'vlascope-gym[vla]' (on a CPU-only "
        "machine install a CPU build first, e.g. pip install torch==2.13.0 --index-url "
        "https://download.pytorch.org/whl/cpu)"
    ) from exc

from sklearn.base import BaseEstimator
from tqdm.auto import tqdm

from vlascope_gym.scoring.rollout import Rollout

__all__ = ["torch", "nn"]


@contextlib.contextmanager
def deterministic(seed: int) -> Iterator[torch.Generator]:
    """Run a block with torch's global RNG seeded, deterministic kernels on, state restored.

    The caller's global RNG state and deterministic-algorithms flag are put back afterwards,
    so fitting a baseline never changes random draws elsewhere in the process. Yields a
    separate generator (seeded from ``seed``) for shuffling.
    """
    was_deterministic = torch.are_deterministic_algorithms_enabled()
    warn_only = torch.is_deterministic_algorithms_warn_only_enabled()
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        torch.use_deterministic_algorithms(True)
        try:
            yield torch.Generator().manual_seed(seed + 1)
        finally:
            torch.use_deterministic_algorithms(was_deterministic, warn_only=warn_only)


@dataclass
class Sequences:
    """A padded batch of per-step inputs of several rollouts.

    Attributes:
        x: ``(N, T_max, D)`` float32 inputs, zero after each rollout's end.
        mask: ``(N, T_max)`` float32, 1 on valid steps.
        failed: ``(N,)`` float32, the label ``y`` (1 = failure).
        context: ``(N, E)`` float32 per-rollout context (an instruction embedding) or None.
    """

    x: torch.Tensor
    mask: torch.Tensor
    failed: torch.Tensor
    context: torch.Tensor | None = None
    _valid: torch.Tensor | None = field(default=None, repr=False, compare=False)

    def valid_steps(self) -> torch.Tensor:
        """``(n_valid, D)`` inputs of the valid steps, row-major; gathered once and kept
        (training reuses one full batch for every epoch)."""
        if self._valid is None:
            self._valid = self.x[self.mask.bool()]
        return self._valid

    @classmethod
    def from_arrays(
        cls,
        steps: Sequence[np.ndarray],
        failed: Sequence[bool],
        context: np.ndarray | None = None,
    ) -> Sequences:
        lengths = [len(s) for s in steps]
        n, t_max, d = len(steps), max(lengths), steps[0].shape[1]
        x = np.zeros((n, t_max, d), dtype=np.float32)
        mask = np.zeros((n, t_max), dtype=np.float32)
        for i, s in enumerate(steps):
            x[i, : len(s)] = s
            mask[i, : len(s)] = 1.0
        ctx = None if context is None else torch.as_tensor(np.asarray(context, np.float32))
        return cls(
            torch.from_numpy(x),
            torch.from_numpy(mask),
            torch.as_tensor(np.asarray(failed, dtype=np.float32)),
            ctx,
        )

    def __len__(self) -> int:
        return len(self.x)

    def subset(self, index: torch.Tensor) -> Sequences:
        """The rows ``index``, cropped to their longest rollout (padding costs compute)."""
        mask = self.mask[index]
        t = int(mask.sum(dim=1).max().item())
        ctx = None if self.context is None else self.context[index]
        return Sequences(self.x[index, :t], mask[:, :t], self.failed[index], ctx)


def segmented_lstm(
    lstm: nn.LSTM, x: torch.Tensor, mask: torch.Tensor, n_segments: int = 4
) -> torch.Tensor:
    """``lstm(x)[0]`` on the valid steps (zeros after each rollout's end), skipping most
    of the padding.

    The rows are ordered by length and time is cut into ``n_segments`` spans at length
    quantiles; each span runs only the rows still active at its start, carrying their
    state on. The LSTM is causal, so the valid steps' outputs are the full run's (to
    rounding: the matrix shapes differ). ``pack_padded_sequence`` would skip all padding
    but takes the CPU's per-step path, about ten times slower than the fused kernel;
    with SAFE-LSTM's 25 % padding on early-ending rollouts this saves about a fifth.
    """
    lengths = mask.sum(dim=1).long()
    n, t_max = mask.shape
    order = torch.argsort(lengths, descending=True, stable=True)
    xs, ls = x[order], lengths[order]
    cuts = torch.quantile(ls.double(), torch.linspace(0, 1, n_segments + 1, dtype=torch.float64))
    bounds = sorted({0, t_max, *(int(c) for c in cuts.round().long().tolist() if 0 < c < t_max)})
    outs, state = [], None
    for start, stop in zip(bounds[:-1], bounds[1:], strict=True):
        active = int((ls > start).sum())
        if state is not None:
            state = (state[0][:, :active].contiguous(), state[1][:, :active].contiguous())
        out, state = lstm(xs[:active, start:stop], state)
        outs.append(nn.functional.pad(out, (0, 0, 0, 0, 0, n - active)))
    full = torch.cat(outs, dim=1)
    return full[torch.argsort(order)] * mask[..., None]


def class_weights(failed: Sequence[bool]) -> tuple[float, float]:
    """SAFE's inverse class-frequency weights ``(w_failure, w_success)``.

    As in SAFE's code: ``w_c = n / (n_c + 1)``; the +1 keeps a class absent from the
    training set from dividing by zero.
    """
    failed = np.asarray(failed, dtype=bool)
    n = len(failed)
    return n / (failed.sum() + 1.0), n / ((~failed).sum() + 1.0)


def masked_rollout_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``(N,)`` mean of ``(N, T)`` per-step values over each rollout's valid steps."""
    return (values * mask).sum(dim=1) / mask.sum(dim=1).clamp_min(1.0)


def l2_penalty(net: nn.Module) -> torch.Tensor:
    """Sum of squared non-bias parameters (SAFE's regulariser, before its lambda)."""
    return sum(
        (p.pow(2).sum() for name, p in net.named_parameters() if "bias" not in name),
        torch.zeros(()),
    )


@dataclass
class TrainingLog:
    """What a training run did: per-epoch losses and, with early stopping, the best epoch."""

    train_loss: list[float] = field(default_factory=list)
    val_loss: list[float] = field(default_factory=list)
    best_epoch: int | None = None
    stopped_early: bool = False

    @property
    def epochs_run(self) -> int:
        return len(self.train_loss)


def train_network(
    net: nn.Module,
    loss_fn: Callable[[nn.Module, Sequences], torch.Tensor],
    data: Sequences,
    *,
    epochs: int,
    batch_size: int,
    optimizer: torch.optim.Optimizer,
    generator: torch.Generator,
    scheduler=None,
    clip_grad_norm: float | None = None,
    validation: Sequences | None = None,
    patience: int | None = None,
    progress: bool | str = False,
) -> TrainingLog:
    """Minibatch training with optional gradient clipping, schedule and early stopping.

    With ``validation``, the validation loss is computed after every epoch and the weights
    of the epoch with the lowest one are restored at the end; with ``patience`` as well,
    training stops after ``patience`` epochs without improvement.
    """
    log = TrainingLog()
    best_state, best_loss = None, np.inf
    desc = progress if isinstance(progress, str) else "training"
    bar = tqdm(range(epochs), desc=desc, disable=not progress, leave=False)
    for epoch in bar:
        net.train()
        order = torch.randperm(len(data), generator=generator)
        losses = []
        for start in range(0, len(data), batch_size):
            # One batch holding every rollout needs no shuffled copy (SAFE's batch of 512
            # usually does): the losses are sums over rollouts, indifferent to their order.
            whole = batch_size >= len(data)
            batch = data if whole else data.subset(order[start : start + batch_size])
            loss = loss_fn(net, batch)
            optimizer.zero_grad()
            loss.backward()
            if clip_grad_norm is not None:
                nn.utils.clip_grad_norm_(net.parameters(), max_norm=clip_grad_norm)
            optimizer.step()
            losses.append(float(loss.detach()))
        if scheduler is not None:
            scheduler.step()
        log.train_loss.append(float(np.mean(losses)))
        if validation is None:
            continue
        net.eval()
        with torch.no_grad():
            val = float(loss_fn(net, validation))
        log.val_loss.append(val)
        bar.set_postfix(val_loss=f"{val:.4f}")
        if val < best_loss:
            best_loss, best_state, log.best_epoch = val, copy.deepcopy(net.state_dict()), epoch + 1
        elif patience is not None and epoch + 1 - (log.best_epoch or 0) >= patience:
            log.stopped_early = True
            break
    if best_state is not None:
        net.load_state_dict(best_state)
    net.eval()
    return log


# The parameters as dataclass fields: the generated __init__ stores them (scikit-learn's
# get_params reads them from its signature); equality and repr stay BaseEstimator's.
@dataclass(eq=False, repr=False, kw_only=True)
class NeuralBaseline(BaseEstimator):
    """Common behaviour of the PyTorch baselines (scikit-learn style).

    Subclasses, dataclasses too, add their parameters as fields and check them in
    ``_validate_params`` (run at construction and again by ``fit``), define
    ``_step_inputs(rollout)`` (the ``(T, D)`` per-step inputs), build ``net_`` in ``fit``
    and implement ``_forward_scores(sequences)`` (``(N, T)`` readout scores) and ``session``.

    Args:
        seed: seeds the weight initialisation, the dropout masks and the batch order.
        progress: show a tqdm bar over epochs.
    """

    seed: int = 0
    progress: bool = False

    def __post_init__(self) -> None:
        self._validate_params()

    def _validate_params(self) -> None:
        raise NotImplementedError

    def _check_fitted(self) -> None:
        if not hasattr(self, "net_"):
            raise RuntimeError(f"{type(self).__name__} is not fitted; call fit(rollouts) first")

    def predict_rollout(self, rollout: Rollout, *, ood_type: str | None = None) -> np.ndarray:
        """``(T,)`` readout scores after each executed action ``k = 1..T`` (offline).

        ``ood_type`` is accepted for a uniform interface and ignored.
        """
        return self.predict_rollouts([rollout])[0]

    def predict_rollouts(
        self, rollouts: Sequence[Rollout], *, ood_types=None, batch_size: int = 64
    ) -> list[np.ndarray]:
        """Offline per-step scores of several rollouts, batched; equal to the sessions'."""
        self._check_fitted()
        rollouts = list(rollouts)
        out = []
        for start in range(0, len(rollouts), batch_size):
            chunk = rollouts[start : start + batch_size]
            seqs = self._sequences(chunk)
            with torch.inference_mode():
                scores = self._forward_scores(seqs).double().numpy()
            out.extend(scores[i, : r.T].copy() for i, r in enumerate(chunk))
        return out

    def n_parameters(self) -> int:
        """Number of trainable parameters of the fitted network."""
        self._check_fitted()
        return sum(p.numel() for p in self.net_.parameters() if p.requires_grad)
