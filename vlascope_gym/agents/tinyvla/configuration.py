"""``TinyVLAConfig``: OpenVLA's ``OpenVLAConfig`` fields, for a model small enough for CI."""

from __future__ import annotations

from typing import Any

from transformers import LlamaConfig, PretrainedConfig

from vlascope_gym.agents.action_tokens import LLAMA_VOCAB_SIZE, N_ACTION_BINS

MODEL_TYPE = "vlascope_tinyvla"
"""Not OpenVLA's ``"openvla"``: registering TinyVLA must never capture a real checkpoint."""


def tiny_llama_config(
    hidden_size: int = 64,
    num_hidden_layers: int = 2,
    num_attention_heads: int = 4,
    intermediate_size: int | None = None,
    pad_to_multiple_of: int = 64,
) -> dict[str, Any]:
    """A Llama-2-shaped ``text_config`` (OpenVLA's vocabulary padding), scaled down."""
    return LlamaConfig(
        vocab_size=LLAMA_VOCAB_SIZE + pad_to_multiple_of,  # 32000 + <PAD>, padded to 64
        hidden_size=hidden_size,
        intermediate_size=intermediate_size or 2 * hidden_size,
        num_hidden_layers=num_hidden_layers,
        num_attention_heads=num_attention_heads,
        num_key_value_heads=num_attention_heads,
        max_position_embeddings=2048,
        rms_norm_eps=1e-6,
        bos_token_id=1,
        eos_token_id=2,
        pad_token_id=LLAMA_VOCAB_SIZE,
        tie_word_embeddings=False,
    ).to_dict()


FEATURIZERS: tuple[str, ...] = ("patch", "conv")
"""The vision featurizers a :class:`TinyVLAConfig` may name."""

CONV_STEM_STRIDE = 4
"""The conv featurizer's stem works on a grid this many times finer than the tokens'."""


class TinyVLAConfig(PretrainedConfig):
    """Configuration of :class:`TinyVLAForActionPrediction`, with OpenVLA's field names.

    Args:
        text_config: the language model's ``LlamaConfig`` (dict or config); default
            :func:`tiny_llama_config`.
        vision_dim: width of each patch-embedding featurizer.
        image_size: input side in pixels (OpenVLA: 224).
        patch_size: patch side (OpenVLA's ViTs: 14, so 256 patches).
        use_fused_vision_backbone: two featurizers on a 6-channel input, as OpenVLA's
            DINOv2 + SigLIP backbone, with Prismatic's 3-layer fused projector.
        featurizer: ``"patch"``, one linear embedding of each patch's pixels, or
            ``"conv"``, a small convolutional stem (two 3x3 layers on a grid 4x finer than
            the tokens') before the patch embedding, so that an image token can say where
            an edge lies inside its patch (``patch_size`` must then be a multiple of 4).
        norm_stats: OpenVLA's ``{dataset: {"action": {"q01", "q99", "mask", ...}}}``.
        n_action_bins: number of bin edges (256).
        pad_token_id: ``<PAD>`` id (32000).
        pad_to_multiple_of: vocabulary padding; the text vocabulary is
            ``text_config.vocab_size - pad_to_multiple_of``.
        action_head_only: the output embedding holds the ``n_action_bins`` action rows
            only, and every other token's logit is exactly 0: what a full ``lm_head`` whose
            other rows are zero gives (a model trained by :mod:`vlascope_gym.training`),
            at a fraction of the cost (at width 128 the full 32,064-row head was half of a
            greedy action's time).
    """

    model_type = MODEL_TYPE

    def __init__(
        self,
        text_config: dict[str, Any] | LlamaConfig | None = None,
        vision_dim: int = 32,
        image_size: int = 224,
        patch_size: int = 14,
        use_fused_vision_backbone: bool = True,
        featurizer: str = "patch",
        norm_stats: dict[str, Any] | None = None,
        n_action_bins: int = N_ACTION_BINS,
        pad_token_id: int = LLAMA_VOCAB_SIZE,
        pad_to_multiple_of: int = 64,
        initializer_range: float = 1.0,
        action_head_only: bool = False,
        **kwargs: Any,
    ) -> None:
        if image_size % patch_size:
            raise ValueError(
                f"image_size ({image_size}) must be a multiple of patch_size ({patch_size})"
            )
        if featurizer not in FEATURIZERS:
            raise ValueError(
                f"featurizer must be one of {', '.join(FEATURIZERS)}, got {featurizer!r}"
            )
        if featurizer == "conv" and patch_size % CONV_STEM_STRIDE:
            raise ValueError(
                f"the conv featurizer needs a patch_size that is a multiple of "
                f"{CONV_STEM_STRIDE}, got {patch_size}"
            )
        if isinstance(text_config, LlamaConfig):
            text_config = text_config.to_dict()
        self.text_config = LlamaConfig(**(text_config or tiny_llama_config()))
        self.vision_dim = int(vision_dim)
        self.image_size = int(image_size)
        self.patch_size = int(patch_size)
        self.use_fused_vision_backbone = bool(use_fused_vision_backbone)
        self.featurizer = str(featurizer)
        self.norm_stats = norm_stats
        self.n_action_bins = int(n_action_bins)
        self.pad_to_multiple_of = int(pad_to_multiple_of)
        self.initializer_range = float(initializer_range)
        self.action_head_only = bool(action_head_only)
        kwargs.setdefault("bos_token_id", 1)
        kwargs.setdefault("eos_token_id", 2)
        super().__init__(pad_token_id=pad_token_id, **kwargs)

    @property
    def num_patches(self) -> int:
        """Image tokens the projector inserts after BOS."""
        return (self.image_size // self.patch_size) ** 2
