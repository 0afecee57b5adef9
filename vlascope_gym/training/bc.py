"""``train_bc``: TinyVLA by next-token cross-entropy on the 7 action tokens of each step.

One example is ``[BOS, image patches, prompt, 29871, a_1 .. a_6]`` with the targets
``a_1 .. a_7`` at the last seven positions (teacher forcing: the prompt and image are context,
as OpenVLA's fine-tuning masks every label but the action tokens). Prompts of different
lengths are right-padded; with causal attention a pad never reaches an earlier position, so
no attention mask is needed. The logits are computed at the seven target positions only,
through the model's own ``embed_multimodal``, decoder and ``lm_head``: the same modules
``generate`` runs at inference. The loss is the cross-entropy over the whole vocabulary
(OpenVLA's), computed in closed form: the output embedding holds the 256 action rows only
(``TinyVLAConfig.action_head_only``; the input embeddings are separate and trained), so every
text token's logit is 0 and only the action rows need a product (:func:`action_token_loss`);
a full-vocabulary ``lm_head`` would be about 40 % of a training step at width 128, and half
of a greedy action's time at inference. Greedy decoding then emits an action token whenever
one has a positive logit, which training drives the target's to.

Images: the uncropped 224 px image of :mod:`~vlascope_gym.training.demo_set`, a random
square crop of 90 % of its area resized back to 224 (OpenVLA's fine-tuning augmentation,
:func:`~vlascope_gym.agents.openvla_preprocessing.random_crop`), then the checkpoint's own
image processor; validation uses the center crop, as inference does. No other augmentation.

Determinism: the initial weights come from ``seed``; the order of epoch ``e`` and the crops
of its step ``s`` from ``SeedSequence(seed, (e, s))``, so a resumed run (from the state
written every ``save_every`` steps) continues exactly where it stopped. Torch runs with
deterministic algorithms on the CPU.
"""

from __future__ import annotations

import io
import json
import math
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from vlascope_gym.agents.action_tokens import (
    N_ACTION_BINS,
    ActionTokenizer,
    action_stats,
    dataset_statistics,
    normalize,
)
from vlascope_gym.agents.openvla_preprocessing import center_crop, random_crop
from vlascope_gym.atomic import atomic_write_bytes
from vlascope_gym.training.config import BCConfig
from vlascope_gym.training.demo_set import DemoSet

__all__ = ["BCResult", "action_token_loss", "normalize_pixels", "train_bc"]

UNNORM_KEY = "libero_spatial_no_noops"
"""The key of the checkpoint's statistics (OpenVLA's LIBERO-Spatial checkpoints' key)."""

N_ACTION_DIM = 7
VAL_EXAMPLES = 1024  # a fixed, seeded subsample of the held-out steps, scored every epoch


@dataclass
class BCResult:
    """What :func:`train_bc` did: the checkpoint and ``training.json``'s contents."""

    checkpoint: Path
    record: dict[str, Any] = field(default_factory=dict)


def _state_path(out: Path) -> Path:
    return out.parent / f"{out.name}.resume.pt"


def _lr_at(step: int, total: int, config: BCConfig) -> float:
    if step < config.warmup_steps:
        return config.lr * (step + 1) / config.warmup_steps
    progress = (step - config.warmup_steps) / max(1, total - config.warmup_steps)
    return config.lr * (0.1 + 0.9 * 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress))))


def normalize_pixels(crops: np.ndarray, image_processor: Any) -> torch.Tensor:
    """``(B, 224, 224, 3)`` uint8 crops -> ``pixel_values``, with the image processor's own
    arithmetic (``x / 255``, then ``(x - mean) / std`` per featurizer, in float32) for a
    whole batch at once; at the processor's side no resize happens."""
    if crops.shape[1:3] != (image_processor.image_size, image_processor.image_size):
        raise ValueError(
            f"crops must be {image_processor.image_size} px, the processor's side; got "
            f"{crops.shape[1:3]}"
        )
    x = torch.from_numpy(crops).permute(0, 3, 1, 2).to(torch.float32) / 255.0
    planes = []
    for mean, std in zip(image_processor.means, image_processor.stds, strict=True):
        m = torch.tensor(mean, dtype=torch.float32)[None, :, None, None]
        s = torch.tensor(std, dtype=torch.float32)[None, :, None, None]
        planes.append((x - m) / s)
    return torch.cat(planes, dim=1)


class _Batches:
    """Model inputs for example indices: crops, pixel values, padded ids, targets."""

    def __init__(
        self, demos: DemoSet, token_ids: np.ndarray, first_id: int, processor: Any, pad_id: int
    ):
        self.demos = demos
        self.token_ids = token_ids  # (N, 7) action token ids
        self.targets = token_ids - first_id  # (N, 7) their rows among the 256 action rows
        self.processor = processor
        self.pad_id = pad_id

    def __call__(self, idx: np.ndarray, rng: np.random.Generator | None) -> dict[str, Any]:
        d = self.demos
        if rng is None:
            crops = np.stack([center_crop(d.images[i]) for i in idx])
        else:
            crops = np.stack([random_crop(d.images[i], rng) for i in idx])
        pixels = normalize_pixels(crops, self.processor.image_processor)
        prompts = [d.prompts[d.prompt_index[i]] for i in idx]
        longest = max(len(p) for p in prompts)
        ids = np.full((len(idx), longest + N_ACTION_DIM - 1), self.pad_id, np.int64)
        first = np.empty(len(idx), np.int64)  # text position predicting the first action
        for row, (i, p) in enumerate(zip(idx, prompts, strict=True)):
            ids[row, : len(p)] = p
            ids[row, len(p) : len(p) + N_ACTION_DIM - 1] = self.token_ids[i, :-1]
            first[row] = len(p) - 1
        return {
            "input_ids": torch.from_numpy(ids),
            "pixel_values": pixels,
            "first": torch.from_numpy(first),
            "targets": torch.from_numpy(self.targets[idx]),
        }


def _action_logits(model: Any, batch: dict[str, Any]) -> torch.Tensor:
    """``(B, 7, 256)`` logits of the action tokens at the seven action-predicting positions:
    the output embedding's action rows (every other token's logit is zero; see
    :func:`action_token_loss`)."""
    embeds, _, _ = model.embed_multimodal(batch["input_ids"], batch["pixel_values"])
    hidden = model.language_model.model(inputs_embeds=embeds).last_hidden_state
    n_patches = model.config.num_patches
    positions = batch["first"][:, None] + n_patches + torch.arange(N_ACTION_DIM)[None, :]
    picked = hidden[torch.arange(len(positions))[:, None], positions]
    return picked @ model.action_rows().T


def action_token_loss(
    action_logits: torch.Tensor, targets: torch.Tensor, n_zero_rows: int, reduction: str = "mean"
) -> torch.Tensor:
    """Cross-entropy over the whole vocabulary when every non-action ``lm_head`` row is
    zero: those ``n_zero_rows`` tokens all have logit 0, so the normaliser is
    ``log(sum(exp(action logits)) + n_zero_rows)`` exactly, and only the 256 action rows
    need computing (``targets`` are bin indices 0..255)."""
    lse = torch.logaddexp(
        torch.logsumexp(action_logits, dim=-1),
        torch.tensor(math.log(n_zero_rows), dtype=action_logits.dtype),
    )
    picked = action_logits.gather(-1, targets[..., None])[..., 0]
    loss = lse - picked
    return loss.mean() if reduction == "mean" else loss.sum()


def _greedy_correct(action_logits: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """Whether greedy decoding over the whole vocabulary picks the target: the best action
    token must be the target and beat the zero rows' logit 0."""
    best = action_logits.max(-1)
    return (best.indices == targets) & (best.values > 0)


@torch.no_grad()
def _validate(model: Any, batches: _Batches, idx: np.ndarray, batch_size: int, n_zero: int) -> dict:
    model.eval()
    correct = np.zeros(N_ACTION_DIM)
    loss_sum = 0.0
    for start in range(0, len(idx), batch_size):
        batch = batches(idx[start : start + batch_size], None)
        logits = _action_logits(model, batch)
        loss_sum += float(action_token_loss(logits, batch["targets"], n_zero, reduction="sum"))
        correct += _greedy_correct(logits, batch["targets"]).sum(0).numpy()
    model.train()
    n = max(1, len(idx))
    return {
        "val_loss": loss_sum / (n * N_ACTION_DIM),
        "val_token_accuracy": float(correct.sum() / (n * N_ACTION_DIM)),
        "val_accuracy_per_dim": (correct / n).round(4).tolist(),
    }


def train_bc(
    demos: DemoSet,
    out: str | Path,
    config: BCConfig | None = None,
    *,
    source: str = "",
    progress: bool = True,
    resume: bool = True,
    max_steps: int | None = None,
) -> BCResult:
    """Train a TinyVLA on ``demos`` and write the checkpoint directory ``out``.

    Args:
        demos: from :func:`~vlascope_gym.training.load_demo_set`.
        out: the checkpoint directory (a TinyVLA checkpoint with ``norm_stats`` and
            ``training.json``); the resumable state is ``out`` + ``.resume.pt`` beside it.
        config: sizes and optimisation; default :class:`BCConfig`.
        source: what made the demonstrations (recorded in ``training.json``).
        progress: a progress bar with the loss and tokens/s.
        resume: continue from the state beside ``out`` when it is there (same config).
        max_steps: stop after this many optimiser steps in all (smoke tests); the cosine
            schedule still spans every epoch.
    """
    from tqdm.auto import tqdm

    from vlascope_gym.agents.tinyvla import TinyVLA
    from vlascope_gym.agents.tinyvla.modeling import ActionRowsHead

    config = (config or BCConfig()).validate()
    out = Path(out)
    started = time.time()
    train_idx, val_idx = demos.split(config.val_init_states)
    if len(train_idx) == 0:
        raise ValueError(
            f"every demonstration step is in val_init_states {config.val_init_states}; "
            "hold out fewer initial states"
        )
    stats = dataset_statistics(
        [
            t
            for t, s in zip(demos.trajectories, _demo_init_states(demos), strict=True)
            if s not in config.val_init_states
        ]
    )
    norm_stats = {UNNORM_KEY: stats}
    tiny = TinyVLA(config.seed, norm_stats=norm_stats, **config.model_kwargs())
    model = tiny.model.train()
    vocab = int(model.config.text_config.vocab_size)
    first_id = model.first_action_id
    n_zero = vocab - N_ACTION_BINS
    if not isinstance(model.get_output_embeddings(), ActionRowsHead):
        with torch.no_grad():
            # A full head (a checkpoint's own config): its text rows at zero and kept there
            # (no gradient reaches them, and AdamW's update and decay of a zero row with
            # zero moments is zero), so text logits are 0 as with the action-rows head.
            head = model.get_output_embeddings().weight
            action_rows = model.action_rows().clone()
            head.zero_()
            model.action_rows().copy_(action_rows)
    tokenizer = ActionTokenizer(first_id + N_ACTION_BINS, N_ACTION_BINS)
    stats_arrays = action_stats(norm_stats, UNNORM_KEY)
    token_ids = tokenizer.encode(normalize(demos.commands, stats_arrays)).astype(np.int64)
    batches = _Batches(demos, token_ids, first_id, tiny.processor, int(model.config.pad_token_id))
    val_rng = np.random.default_rng(np.random.SeedSequence(config.seed, spawn_key=(999,)))
    val_idx = np.sort(val_rng.permutation(val_idx)[:VAL_EXAMPLES])

    decay = [p for n, p in model.named_parameters() if p.ndim >= 2 and "embed" not in n]
    keep = [p for n, p in model.named_parameters() if p.ndim < 2 or "embed" in n]
    optimizer = torch.optim.AdamW(
        [
            {"params": decay, "weight_decay": config.weight_decay},
            {"params": keep, "weight_decay": 0.0},
        ],
        lr=config.lr,
    )
    steps_per_epoch = math.ceil(len(train_idx) / config.batch_size)
    total = steps_per_epoch * config.epochs
    history: list[dict[str, Any]] = []
    step = 0
    earlier_wall = 0.0  # seconds spent by the runs this one resumes
    losses: list[float] = []  # every step's training loss
    state_path = _state_path(out)
    if resume and state_path.is_file():
        state = torch.load(state_path, map_location="cpu", weights_only=True)
        if json.loads(state["config"]) != _jsonable(asdict(config)):
            raise ValueError(
                f"{state_path} was written by a run with another configuration; delete it "
                "to start over, or pass the same options"
            )
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        step = int(state["step"])
        history = json.loads(state["history"])
        earlier_wall = float(state["wall_s"])
        losses = json.loads(state["losses"])
    was_deterministic = torch.are_deterministic_algorithms_enabled()
    torch.use_deterministic_algorithms(True)  # restored below: the caller's setting stays

    def save_state() -> None:
        buffer = io.BytesIO()
        torch.save(
            {
                "model": model.state_dict(),
                "optimizer": optimizer.state_dict(),
                "step": step,
                "config": json.dumps(_jsonable(asdict(config))),
                "history": json.dumps(history),
                "wall_s": earlier_wall + time.time() - started,
                "losses": json.dumps(losses),
            },
            buffer,
        )
        state_path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(state_path, buffer.getvalue())

    seq_tokens = model.config.num_patches + 1 + max(len(p) for p in demos.prompts) + 6
    bar = tqdm(total=total, initial=step, desc="bc", unit="step", disable=not progress)
    stop = total if max_steps is None else min(total, max_steps)
    tic = time.perf_counter()
    try:
        while step < stop:
            epoch, in_epoch = divmod(step, steps_per_epoch)
            order = np.random.default_rng(
                np.random.SeedSequence(config.seed, spawn_key=(epoch,))
            ).permutation(train_idx)
            idx = order[in_epoch * config.batch_size : (in_epoch + 1) * config.batch_size]
            rng = np.random.default_rng(
                np.random.SeedSequence(config.seed, spawn_key=(epoch, in_epoch))
            )
            batch = batches(idx, rng)
            for group in optimizer.param_groups:
                group["lr"] = _lr_at(step, total, config)
            logits = _action_logits(model, batch)
            loss = action_token_loss(logits, batch["targets"], n_zero)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
            optimizer.step()
            step += 1
            losses.append(float(loss.detach()))
            toc = time.perf_counter()
            bar.update(1)
            bar.set_postfix(
                loss=f"{np.mean(losses[-50:]):.3f}",
                tok_s=f"{len(idx) * seq_tokens / max(toc - tic, 1e-9):.0f}",
            )
            tic = toc
            end_of_epoch = step % steps_per_epoch == 0
            if end_of_epoch or step == stop:
                record = {
                    "epoch": round(step / steps_per_epoch, 4),
                    "step": step,
                    "train_loss": float(np.mean(losses[epoch * steps_per_epoch : step])),
                }
                if not end_of_epoch:
                    record["partial"] = True  # stopped by max_steps inside the epoch
                if len(val_idx):
                    record.update(_validate(model, batches, val_idx, config.batch_size, n_zero))
                history.append(record)
                bar.write(json.dumps(record))
            if step % config.save_every == 0 or end_of_epoch or step == stop:
                save_state()
    finally:
        bar.close()
        torch.use_deterministic_algorithms(was_deterministic)

    model.eval()
    if config.dtype == "bfloat16":
        model.to(torch.bfloat16)
    tiny.save_pretrained(out)
    model.to(torch.float32)
    record = {
        "command": " ".join(sys.argv) if sys.argv else "",
        "demonstrations": {
            "source": source,
            "used": len(demos.rollout_ids),
            "dropped_failed": len(demos.dropped),
            "noop_steps_dropped": int(demos.noops_dropped),
            "steps": int(len(demos)),
            "train_steps": int(len(train_idx)),
            "val_steps": int(len(demos) - len(train_idx)),
            "val_init_states": list(config.val_init_states),
            "tasks": sorted({int(t) for t in demos.tasks}),
            "init_states": sorted({int(s) for s in demos.init_states}),
        },
        "config": _jsonable(asdict(config)),
        "optimizer_steps": step,
        "planned_steps": total,
        "history": history,
        "wall_time_s": round(earlier_wall + time.time() - started, 1),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "unnorm_key": UNNORM_KEY,
    }
    (out / "training.json").write_text(json.dumps(record, indent=2), encoding="utf-8")
    return BCResult(out, record)


def _demo_init_states(demos: DemoSet) -> list[int]:
    """The initial state of each demonstration, in ``trajectories`` order."""
    states, at = [], 0
    for t in demos.trajectories:
        states.append(int(demos.init_states[at]))
        at += len(t)
    return states


def _jsonable(value: Any) -> Any:
    return json.loads(json.dumps(value))
