"""``BCConfig``: the trained TinyVLA's sizes and the optimisation (no torch import here, so
the command line can read its defaults cheaply)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

__all__ = ["BCConfig"]


@dataclass(frozen=True)
class BCConfig:
    """The model's sizes and the optimisation (all stored in ``training.json``).

    Attributes:
        hidden_size, num_layers, num_heads: the Llama decoder.
        vision_dim: the patch featurizer's width.
        patch_size: patch side on the 224 px image (28: 64 image tokens).
        fused: two featurizers as OpenVLA's DINOv2 + SigLIP, or one.
        featurizer: ``"conv"`` (a small convolutional stem before each patch's embedding;
            ``TinyVLAConfig.featurizer``) or ``"patch"`` (the linear embedding alone). On
            task 0's unseen initial states (40 demonstrations, 15 epochs) conv solved 10 of
            10 episodes and patch 0 of 10: patch's hand ended 1.5-2 cm off the rim.
        epochs, batch_size: passes over the training steps, examples per step.
        lr, weight_decay, warmup_steps, grad_clip: AdamW with linear warm-up and a cosine
            decay to ``lr / 10``; gradient norm clipping.
        val_init_states: initial states held out for validation (their action-token
            accuracy is logged every epoch).
        seed: weights, order and crops.
        save_every: steps between resumable states.
        dtype: the shipped weights' dtype (``"float32"`` or ``"bfloat16"``; loading on the
            CPU computes in float32 either way).
    """

    hidden_size: int = 128
    num_layers: int = 4
    num_heads: int = 4
    vision_dim: int = 128
    patch_size: int = 28
    fused: bool = False
    featurizer: str = "conv"
    epochs: int = 8
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 0.01
    warmup_steps: int = 200
    grad_clip: float = 1.0
    val_init_states: tuple[int, ...] = (35, 36, 37, 38, 39)
    seed: int = 0
    save_every: int = 200
    dtype: str = "float32"

    def validate(self) -> BCConfig:
        ints = ("hidden_size", "num_layers", "num_heads", "vision_dim", "patch_size")
        ints += ("epochs", "batch_size", "save_every")
        for name in ints:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 100_000:
                raise ValueError(f"{name} must be an int in 1..100000, got {v!r}")
        if self.hidden_size % self.num_heads:
            raise ValueError(f"num_heads ({self.num_heads}) must divide hidden_size")
        if 224 % self.patch_size:
            raise ValueError(
                f"patch_size must divide 224 (e.g. 14, 16, 28, 32), got {self.patch_size}"
            )
        if self.featurizer not in ("patch", "conv"):
            raise ValueError(f"featurizer must be 'patch' or 'conv', got {self.featurizer!r}")
        if self.featurizer == "conv" and self.patch_size % 4:
            raise ValueError(
                f"the conv featurizer needs a patch_size that is a multiple of 4, got "
                f"{self.patch_size}"
            )
        for name, hi in (("lr", 1.0), ("weight_decay", 10.0), ("grad_clip", 1e3)):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not math.isfinite(v) or not 0 < v <= hi:
                raise ValueError(f"{name} must be in (0, {hi}], got {v!r}")
        if isinstance(self.warmup_steps, bool) or not isinstance(self.warmup_steps, int):
            raise ValueError(f"warmup_steps must be an int >= 0, got {self.warmup_steps!r}")
        if self.warmup_steps < 0 or isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ValueError("warmup_steps and seed must be ints >= 0")
        if self.seed < 0:
            raise ValueError(f"seed must be an int >= 0, got {self.seed}")
        if self.dtype not in ("float32", "bfloat16"):
            raise ValueError(f"dtype must be 'float32' or 'bfloat16', got {self.dtype!r}")
        return self

    def model_kwargs(self) -> dict[str, Any]:
        """The :class:`~vlascope_gym.agents.tinyvla.TinyVLA` arguments of a model to train:
        these sizes, separate input and output embeddings with an output embedding of the
        action rows only (every text token's logit is 0, see
        :func:`~vlascope_gym.training.bc.action_token_loss`), Llama's initialisation scale,
        no untrained-decoding adjustment."""
        return {
            "hidden_size": self.hidden_size,
            "num_layers": self.num_layers,
            "num_heads": self.num_heads,
            "vision_dim": self.vision_dim,
            "patch_size": self.patch_size,
            "fused": self.fused,
            "featurizer": self.featurizer,
            "tie_word_embeddings": False,
            "initializer_range": 0.02,
            "spread_action_rows": False,
            "action_head_only": True,
        }
