"""``TinyVLA``: build a seeded, randomly initialised OpenVLA-shaped checkpoint in code."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from PIL import Image

from vlascope_gym.agents.action_tokens import EMPTY_TOKEN_ID, LLAMA_VOCAB_SIZE, N_ACTION_BINS
from vlascope_gym.agents.tinyvla.configuration import TinyVLAConfig, tiny_llama_config
from vlascope_gym.agents.tinyvla.modeling import TinyVLAForActionPrediction
from vlascope_gym.agents.tinyvla.processing import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    TinyVLAImageProcessor,
    TinyVLAProcessor,
)
from vlascope_gym.agents.tinyvla.tokenizer import build_tokenizer

DEFAULT_UNNORM_KEY = "libero_spatial_no_noops"
"""The dataset key OpenVLA's fine-tuned LIBERO checkpoints store their statistics under."""

# Illustrative LIBERO-like statistics (translation/rotation deltas, gripper in [0, 1]); they
# are not the real dataset's. Layout as OpenVLA's dataset_statistics.json.
DEFAULT_NORM_STATS: dict[str, Any] = {
    DEFAULT_UNNORM_KEY: {
        "action": {
            "mean": [0.15, 0.13, -0.15, -0.005, 0.005, -0.01, 0.5],
            "std": [0.41, 0.35, 0.5, 0.04, 0.06, 0.08, 0.5],
            "max": [0.94, 0.94, 0.94, 0.2, 0.27, 0.36, 1.0],
            "min": [-0.94, -0.94, -0.94, -0.19, -0.27, -0.36, 0.0],
            "q01": [-0.74, -0.66, -0.94, -0.11, -0.16, -0.23, 0.0],
            "q99": [0.94, 0.86, 0.94, 0.13, 0.18, 0.31, 1.0],
            "mask": [True, True, True, True, True, True, False],
        },
        "num_transitions": 52970,
        "num_trajectories": 432,
    }
}

ACTION_LOGIT_GAIN = 8.0
"""Norm of the action tokens' output-embedding rows, so greedy decoding of an untrained model
emits action tokens (as a trained OpenVLA does) instead of arbitrary text."""

N_ACTION_DIM = 7
CALIBRATION_PROMPT = (
    "In: What action should the robot take to pick up the black bowl on the plate and place it "
    "on the wooden cabinet?\nOut:"
)


class TinyVLA:
    """A small randomly initialised model with OpenVLA's structure and interface, for tests.

    ``TinyVLA(seed).save_pretrained(dir)`` writes a checkpoint directory (config with
    ``norm_stats``, safetensors weights, processor, tokenizer, ``dataset_statistics.json``)
    that ``OpenVLAAgent.from_pretrained(dir)`` loads through transformers' ``Auto*`` classes,
    the same calls it makes for OpenVLA; importing :mod:`vlascope_gym.agents.tinyvla`
    registers the classes, so no remote code is involved. The same seed gives the same
    weights; the caller's torch RNG state is left untouched.

    Args:
        seed: seeds the weight initialisation.
        hidden_size: LLM width ``d_model``; the agent's ``representation`` is ``(hidden_size,)``
            and ``initial`` is ``(2 * hidden_size,)``.
        num_layers: LLM decoder layers.
        num_heads: attention heads (must divide ``hidden_size``).
        vision_dim: width of each of the two patch featurizers.
        norm_stats: action statistics; default :data:`DEFAULT_NORM_STATS`.
        patch_size: patch side in pixels of the 224 px image (14 as OpenVLA's ViTs: 256
            image tokens; 28: 64).
        fused: two featurizers on a 6-channel input (OpenVLA's DINOv2 + SigLIP), or one.
        featurizer: ``"patch"`` or ``"conv"`` (``TinyVLAConfig.featurizer``).
        tie_word_embeddings: share the input and output embeddings (halves the largest
            matrices: the vocabulary is Llama's 32,064 rows).
        initializer_range: standard deviation of the embeddings and position embeddings at
            initialisation (1.0 suits an untrained test model; 0.02, as Llama's, a model to
            train).
        spread_action_rows: make the untrained model's greedy decoding emit varied action
            tokens (see :meth:`_spread_action_rows`); off for a model about to be trained.
        action_head_only: an output embedding of the 256 action rows only, every other
            token's logit exactly 0 (``TinyVLAConfig.action_head_only``; the trained model's).

    Example:
        >>> import tempfile
        >>> from vlascope_gym.agents import TinyVLA
        >>> tiny = TinyVLA(seed=0, hidden_size=32)
        >>> path = tiny.save_pretrained(tempfile.mkdtemp())
        >>> sorted(p.name for p in path.iterdir())[:3]
        ['config.json', 'dataset_statistics.json', 'generation_config.json']
    """

    def __init__(
        self,
        seed: int = 0,
        hidden_size: int = 64,
        num_layers: int = 2,
        num_heads: int = 4,
        vision_dim: int = 32,
        norm_stats: dict[str, Any] | None = None,
        *,
        patch_size: int = 14,
        fused: bool = True,
        featurizer: str = "patch",
        tie_word_embeddings: bool = False,
        initializer_range: float = 1.0,
        spread_action_rows: bool = True,
        action_head_only: bool = False,
    ) -> None:
        for name, value in (
            ("hidden_size", hidden_size),
            ("num_layers", num_layers),
            ("num_heads", num_heads),
            ("vision_dim", vision_dim),
            ("patch_size", patch_size),
        ):
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        if hidden_size % num_heads:
            raise ValueError(
                f"num_heads ({num_heads}) must divide hidden_size ({hidden_size}); e.g. pass "
                f"num_heads=1 or a hidden_size that is a multiple of {num_heads}"
            )
        if not np.isfinite(initializer_range) or not 0 < initializer_range <= 10:
            raise ValueError(f"initializer_range must be in (0, 10], got {initializer_range!r}")
        if action_head_only and tie_word_embeddings:
            raise ValueError(
                "action_head_only (256 output rows) cannot share the 32,064-row input "
                "embedding: pass tie_word_embeddings=False"
            )
        self.seed = int(seed)
        text_config = tiny_llama_config(hidden_size, num_layers, num_heads)
        text_config["tie_word_embeddings"] = bool(tie_word_embeddings)
        self.config = TinyVLAConfig(
            text_config=text_config,
            vision_dim=vision_dim,
            patch_size=patch_size,  # TinyVLAConfig checks that it divides the image side
            use_fused_vision_backbone=bool(fused),
            featurizer=featurizer,  # TinyVLAConfig checks the name and the patch size
            norm_stats=norm_stats if norm_stats is not None else DEFAULT_NORM_STATS,
            initializer_range=float(initializer_range),
            tie_word_embeddings=bool(tie_word_embeddings),
            action_head_only=bool(action_head_only),
        )
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            model = TinyVLAForActionPrediction(self.config).eval()
        self.model = model
        means, stds = (None, None) if fused else ([IMAGENET_MEAN], [IMAGENET_STD])
        self.processor = TinyVLAProcessor(
            TinyVLAImageProcessor(image_size=self.config.image_size, means=means, stds=stds),
            build_tokenizer(),
        )
        if spread_action_rows:
            self._spread_action_rows()

    def _spread_action_rows(self) -> None:
        """Make greedy decoding of the untrained model emit varied action tokens.

        An untrained transformer's final hidden states share one dominant direction, so the
        argmax over the 256 action rows of the output embedding would pick the same few
        tokens for every input, and text tokens would often beat them. The rows are set to
        equal norm (:data:`ACTION_LOGIT_GAIN`) and orthogonal to the mean final hidden state
        at the action-generating positions of a few seeded synthetic inputs; decoded actions
        then vary with the image and with the tokens already generated.
        """
        rng = np.random.default_rng(self.seed)
        first = LLAMA_VOCAB_SIZE - N_ACTION_BINS
        side = self.config.image_size
        yy, xx = np.mgrid[0:side, 0:side]
        states = []
        for _ in range(4):
            gains = rng.uniform(0.2, 1.5, size=3)
            image = ((np.stack([xx, yy, xx + yy], -1) * gains) % 256).astype(np.uint8)
            inputs = self.processor(CALIBRATION_PROMPT, Image.fromarray(image))
            actions = torch.as_tensor(rng.integers(first, LLAMA_VOCAB_SIZE, (1, N_ACTION_DIM)))
            ids = torch.cat([inputs["input_ids"], torch.tensor([[EMPTY_TOKEN_ID]]), actions], 1)
            with torch.no_grad():
                out = self.model(
                    input_ids=ids,
                    attention_mask=torch.ones_like(ids),
                    pixel_values=inputs["pixel_values"],
                    output_hidden_states=True,
                )
            states.append(out.hidden_states[-1][0, -N_ACTION_DIM - 1 :])
        mean = torch.cat(states).mean(0)
        unit = mean / mean.norm()
        with torch.no_grad():
            rows = self.model.action_rows()
            rows -= (rows @ unit)[:, None] * unit[None, :]
            rows *= ACTION_LOGIT_GAIN / rows.norm(dim=1, keepdim=True)

    def save_pretrained(self, directory: str | os.PathLike, remote_code: bool = False) -> Path:
        """Write the checkpoint directory (created if needed) and return its path.

        Args:
            directory: where to write.
            remote_code: write it the way OpenVLA's Hugging Face checkpoints are written:
                ``model_type`` ``"openvla"`` and an ``auto_map`` to ``configuration_prismatic``,
                ``modeling_prismatic`` and ``processing_prismatic`` modules inside the
                directory (thin subclasses of TinyVLA's classes), so loading it needs
                ``trust_remote_code=True`` and runs through transformers' remote-code path,
                exactly as the real checkpoint does.
        """
        path = Path(directory)
        if path.exists() and not path.is_dir():
            raise NotADirectoryError(f"{path} exists and is not a directory; pass a directory")
        path.mkdir(parents=True, exist_ok=True)
        self.model.save_pretrained(path, safe_serialization=True)
        self.processor.save_pretrained(path)
        with open(path / "dataset_statistics.json", "w", encoding="utf-8") as f:
            json.dump(self.config.norm_stats, f, indent=2)
        if remote_code:
            _rewrite_as_remote_code(path)
        return path


# Module sources written next to a ``remote_code=True`` checkpoint; the names mirror OpenVLA's.
_REMOTE_MODULES = {
    "configuration_prismatic.py": """\
from vlascope_gym.agents.tinyvla.configuration import TinyVLAConfig


class OpenVLAConfig(TinyVLAConfig):
    model_type = "openvla"
""",
    "modeling_prismatic.py": """\
from vlascope_gym.agents.tinyvla.modeling import TinyVLAForActionPrediction

from .configuration_prismatic import OpenVLAConfig


class OpenVLAForActionPrediction(TinyVLAForActionPrediction):
    config_class = OpenVLAConfig
""",
    "processing_prismatic.py": """\
from vlascope_gym.agents.tinyvla.processing import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    TinyVLAImageProcessor,
    TinyVLAProcessor,
)


class PrismaticImageProcessor(TinyVLAImageProcessor):
    pass


class PrismaticProcessor(TinyVLAProcessor):
    pass
""",
}


def _rewrite_as_remote_code(path: Path) -> None:
    for name, source in _REMOTE_MODULES.items():
        (path / name).write_text(source, encoding="utf-8")
    edits = {
        "config.json": {
            "model_type": "openvla",
            "architectures": ["OpenVLAForActionPrediction"],
            "auto_map": {
                "AutoConfig": "configuration_prismatic.OpenVLAConfig",
                "AutoModelForVision2Seq": "modeling_prismatic.OpenVLAForActionPrediction",
            },
        },
        "preprocessor_config.json": {
            "image_processor_type": "PrismaticImageProcessor",
            "processor_class": "PrismaticProcessor",
            "auto_map": {
                "AutoImageProcessor": "processing_prismatic.PrismaticImageProcessor",
                "AutoProcessor": "processing_prismatic.PrismaticProcessor",
            },
        },
        "tokenizer_config.json": {"processor_class": "PrismaticProcessor"},
    }
    for name, fields in edits.items():
        data = json.loads((path / name).read_text(encoding="utf-8"))
        data.update(fields)
        (path / name).write_text(json.dumps(data, indent=2), encoding="utf-8")
