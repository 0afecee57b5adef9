"""``TinyVLAForActionPrediction``: OpenVLA's module structure and forward, at toy scale.

The structure follows Prismatic's ``PrismaticForConditionalGeneration`` /
``OpenVLAForActionPrediction`` (``prismatic/extern/hf/modeling_prismatic.py``) so that code
written against OpenVLA (hooks on ``language_model``, ``vision_backbone``, ``projector``, the
``generate`` contract, ``predict_action``) runs unchanged on it:

- ``vision_backbone``: one patch-embedding featurizer per 3-channel group of ``pixel_values``
  (two when fused, like DINOv2 + SigLIP), features concatenated along the channel axis;
- ``projector``: Prismatic's GELU MLP (3 layers when fused);
- ``language_model``: a transformers ``LlamaForCausalLM``;
- ``forward``: the projected patches are inserted after BOS (``[BOS, patches, text]``), the
  attention mask is extended to match, and the LLM is called with ``inputs_embeds``; cached
  decoding steps pass only the new token, as Prismatic does.

What differs is scale and the featurizer itself: a convolutional patch embedding plus one MLP
block per featurizer instead of a ViT, and a 2-layer Llama of configurable width.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn
from transformers import AutoModelForCausalLM, PreTrainedModel
from transformers.modeling_outputs import CausalLMOutputWithPast

from vlascope_gym.agents.action_tokens import (
    EMPTY_TOKEN_ID,
    ActionTokenizer,
    action_stats,
    unnormalize,
)
from vlascope_gym.agents.tinyvla.configuration import CONV_STEM_STRIDE, TinyVLAConfig


def _conv_stem(config: TinyVLAConfig) -> nn.Module:
    """``featurizer="conv"``: a convolution of stride ``patch / 4`` to a grid 4x finer than
    the tokens', two 3x3 convolutions there, then a 4x4 stride-4 one to the tokens."""
    c = max(16, config.vision_dim // 4)
    g = CONV_STEM_STRIDE
    s = config.patch_size // g
    return nn.Sequential(
        nn.Conv2d(3, c, kernel_size=s, stride=s),
        nn.GELU(),
        nn.Conv2d(c, c, kernel_size=3, padding=1),
        nn.GELU(),
        nn.Conv2d(c, c, kernel_size=3, padding=1),
        nn.GELU(),
        nn.Conv2d(c, config.vision_dim, kernel_size=g, stride=g),
    )


class PatchFeaturizer(nn.Module):
    """Patch embedding (conv, stride = patch; after a small conv stem with
    ``featurizer="conv"``) + position embedding + one pre-norm MLP block."""

    def __init__(self, config: TinyVLAConfig) -> None:
        super().__init__()
        d = config.vision_dim
        if getattr(config, "featurizer", "patch") == "conv":
            self.patch_embed = _conv_stem(config)
        else:
            self.patch_embed = nn.Conv2d(
                3, d, kernel_size=config.patch_size, stride=config.patch_size
            )
        self.pos_embed = nn.Parameter(torch.zeros(1, config.num_patches, d))
        self.norm = nn.LayerNorm(d)
        self.mlp = nn.Sequential(nn.Linear(d, 2 * d), nn.GELU(), nn.Linear(2 * d, d))

    def forward(self, pixel_values: torch.Tensor) -> torch.Tensor:
        x = self.patch_embed(pixel_values).flatten(2).transpose(1, 2) + self.pos_embed
        return x + self.mlp(self.norm(x))


class TinyVisionBackbone(nn.Module):
    """One featurizer per 3-channel group; patch features concatenated (Prismatic's fusion)."""

    def __init__(self, config: TinyVLAConfig) -> None:
        super().__init__()
        n = 2 if config.use_fused_vision_backbone else 1
        self.featurizers = nn.ModuleList(PatchFeaturizer(config) for _ in range(n))
        self.embed_dim = n * config.vision_dim
        self.in_channels = 3 * n
        self.image_size = config.image_size

    def forward(self, pixel_values: torch.Tensor) -> torch.Tensor:
        expected = (self.in_channels, self.image_size, self.image_size)
        if pixel_values.ndim != 4 or tuple(pixel_values.shape[1:]) != expected:
            raise ValueError(
                f"pixel_values must have shape (batch, {expected[0]}, {expected[1]}, "
                f"{expected[2]}) as the processor returns, got {tuple(pixel_values.shape)}"
            )
        groups = torch.split(pixel_values, 3, dim=1)
        return torch.cat([f(g) for f, g in zip(self.featurizers, groups, strict=True)], dim=2)


class TinyProjector(nn.Module):
    """Prismatic's ``PrismaticProjector``: vision features -> LLM embedding width."""

    def __init__(self, fused: bool, vision_dim: int, llm_dim: int) -> None:
        super().__init__()
        if fused:
            self.layers = nn.Sequential(
                nn.Linear(vision_dim, 4 * vision_dim),
                nn.GELU(),
                nn.Linear(4 * vision_dim, llm_dim),
                nn.GELU(),
                nn.Linear(llm_dim, llm_dim),
            )
        else:
            self.layers = nn.Sequential(
                nn.Linear(vision_dim, llm_dim), nn.GELU(), nn.Linear(llm_dim, llm_dim)
            )

    def forward(self, patches: torch.Tensor) -> torch.Tensor:
        return self.layers(patches)


class ActionRowsHead(nn.Module):
    """An output embedding with only the action tokens' rows: ``vocab_size`` logits, exactly
    0 for every other token (a full ``lm_head`` whose other rows are zero, computed as such).

    ``weight`` is ``(n_rows, hidden)``: the rows of tokens ``first .. first + n_rows - 1``.
    """

    def __init__(self, hidden_size: int, vocab_size: int, first: int, n_rows: int) -> None:
        super().__init__()
        if not 0 <= first <= vocab_size - n_rows:
            raise ValueError(
                f"rows {first}..{first + n_rows - 1} outside a {vocab_size} vocabulary"
            )
        self.vocab_size, self.first = int(vocab_size), int(first)
        self.weight = nn.Parameter(torch.empty(n_rows, hidden_size))

    def forward(self, hidden: torch.Tensor) -> torch.Tensor:
        rows = nn.functional.linear(hidden, self.weight)
        logits = rows.new_zeros(*hidden.shape[:-1], self.vocab_size)
        logits[..., self.first : self.first + rows.shape[-1]] = rows
        return logits


class TinyVLAForActionPrediction(PreTrainedModel):
    """An OpenVLA-shaped vision-language-action model (see the module docstring)."""

    config_class = TinyVLAConfig
    base_model_prefix = "model"
    main_input_name = "input_ids"
    _supports_sdpa = True
    _no_split_modules = ["TinyProjector"]
    _skip_keys_device_placement = "past_key_values"

    def __init__(self, config: TinyVLAConfig) -> None:
        super().__init__(config)
        self.vision_backbone = TinyVisionBackbone(config)
        self.projector = TinyProjector(
            config.use_fused_vision_backbone,
            vision_dim=self.vision_backbone.embed_dim,
            llm_dim=config.text_config.hidden_size,
        )
        self.language_model = AutoModelForCausalLM.from_config(
            config.text_config, attn_implementation=config._attn_implementation
        )
        self.norm_stats = config.norm_stats
        self.action_tokenizer = ActionTokenizer(
            config.text_config.vocab_size - config.pad_to_multiple_of, config.n_action_bins
        )
        if getattr(config, "action_head_only", False):
            if config.text_config.tie_word_embeddings:
                raise ValueError(
                    "this config asks for an action-rows-only output embedding tied to the "
                    "full input embedding: set text_config.tie_word_embeddings to false"
                )
            self.language_model.lm_head = ActionRowsHead(
                config.text_config.hidden_size,
                config.text_config.vocab_size,
                self.first_action_id,
                config.n_action_bins,
            )
        self.bins = self.action_tokenizer.bins
        self.bin_centers = self.action_tokenizer.bin_centers
        self.vocab_size = self.action_tokenizer.vocab_size
        self.post_init()

    def _init_weights(self, module: nn.Module) -> None:
        # Untrained, a model initialised at OpenVLA's std (0.02) barely lets the image reach
        # the last position; fan-in scaling keeps every layer's signal at unit size, so the
        # outputs depend on the image and the instruction as a trained model's do.
        if isinstance(module, (nn.Linear, nn.Conv2d, ActionRowsHead)):
            fan_in = module.weight[0].numel()
            module.weight.data.normal_(mean=0.0, std=fan_in**-0.5)
            if getattr(module, "bias", None) is not None:
                module.bias.data.zero_()
        elif isinstance(module, nn.Embedding):
            module.weight.data.normal_(mean=0.0, std=self.config.initializer_range)
        elif isinstance(module, PatchFeaturizer):
            module.pos_embed.data.normal_(mean=0.0, std=self.config.initializer_range)

    @property
    def first_action_id(self) -> int:
        """The token id of the first action bin (the action tokens end the text vocabulary)."""
        text_vocab = self.config.text_config.vocab_size - self.config.pad_to_multiple_of
        return text_vocab - self.config.n_action_bins

    def action_rows(self) -> torch.Tensor:
        """The ``(n_action_bins, hidden)`` output-embedding rows of the action tokens (a view:
        writing it writes the head), whichever head the model has."""
        head = self.get_output_embeddings()
        if isinstance(head, ActionRowsHead):
            return head.weight
        return head.weight[self.first_action_id : self.first_action_id + self.config.n_action_bins]

    # === PreTrainedModel boilerplate, delegated to the language model as in Prismatic ===
    def get_input_embeddings(self) -> nn.Module:
        return self.language_model.get_input_embeddings()

    def set_input_embeddings(self, value: nn.Module) -> None:
        self.language_model.set_input_embeddings(value)

    def get_output_embeddings(self) -> nn.Module:
        return self.language_model.get_output_embeddings()

    def set_output_embeddings(self, new_embeddings: nn.Module) -> None:
        self.language_model.set_output_embeddings(new_embeddings)

    def get_decoder(self) -> nn.Module:
        return self.language_model.get_decoder()

    def tie_weights(self) -> None:
        self.language_model.tie_weights()

    def forward(
        self,
        input_ids: torch.LongTensor | None = None,
        attention_mask: torch.Tensor | None = None,
        pixel_values: torch.FloatTensor | None = None,
        labels: torch.LongTensor | None = None,
        past_key_values: Any = None,
        use_cache: bool | None = None,
        output_attentions: bool | None = None,
        output_hidden_states: bool | None = None,
        return_dict: bool | None = None,
        logits_to_keep: int = 0,
    ) -> CausalLMOutputWithPast:
        """Prismatic's three cases: cached decoding step, text only, image + text (the
        outputs are always a ``CausalLMOutputWithPast``, whatever ``return_dict``).

        ``logits_to_keep=k > 0`` (without ``labels``) computes the logits of the last ``k``
        positions only, as newer transformers' ``LlamaForCausalLM`` does for generation:
        greedy decoding reads the last position alone, and at width 128 the other positions'
        32,064-way logits were most of a prefill's time. Everything else is unchanged (the
        final-norm output the agent's capture hooks read included)."""
        if input_ids is None:
            raise ValueError("input_ids is required (the tokenized prompt, starting with BOS)")
        llm_inputs: dict[str, Any] = {
            "input_ids": input_ids,
            "attention_mask": attention_mask,
            "past_key_values": None,
            "inputs_embeds": None,
            "labels": labels,
        }
        if input_ids.shape[1] == 1 and past_key_values is not None:
            # Cached decoding: the image already sits in the KV cache.
            llm_inputs.update(attention_mask=None, past_key_values=past_key_values, labels=None)
        elif pixel_values is not None:
            embeds, mask, labels = self.embed_multimodal(
                input_ids, pixel_values, attention_mask, labels
            )
            llm_inputs.update(
                input_ids=None, inputs_embeds=embeds, attention_mask=mask, labels=labels
            )
        use_cache = bool(use_cache) and not self.training
        if logits_to_keep > 0 and llm_inputs["labels"] is None:
            del llm_inputs["labels"]
            out = self.language_model.model(
                **llm_inputs,
                position_ids=None,
                use_cache=use_cache,
                output_attentions=output_attentions,
                output_hidden_states=output_hidden_states,
                return_dict=True,
            )
            hidden = out.last_hidden_state[:, -logits_to_keep:]
            return CausalLMOutputWithPast(
                logits=self.language_model.lm_head(hidden).float(),
                past_key_values=out.past_key_values,
                hidden_states=out.hidden_states,
                attentions=out.attentions,
            )
        return self.language_model(
            **llm_inputs,
            position_ids=None,
            use_cache=use_cache,
            output_attentions=output_attentions,
            output_hidden_states=output_hidden_states,
            return_dict=True,
        )

    def embed_multimodal(
        self,
        input_ids: torch.LongTensor,
        pixel_values: torch.Tensor,
        attention_mask: torch.Tensor | None = None,
        labels: torch.LongTensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor | None, torch.LongTensor | None]:
        """Prismatic's multimodal input: the projected patches inserted after BOS, the
        attention mask and labels extended to match (labels ``-100`` on the patches)."""
        if input_ids.shape[0] != pixel_values.shape[0]:
            raise ValueError(
                f"batch mismatch: {input_ids.shape[0]} prompts but {pixel_values.shape[0]} "
                "images; pass one image per prompt"
            )
        patches = self.projector(self.vision_backbone(pixel_values.to(self.dtype)))
        patch_shape = patches.shape[:2]
        text = self.get_input_embeddings()(input_ids)
        embeds = torch.cat([text[:, :1], patches, text[:, 1:]], dim=1)
        if attention_mask is not None:
            ones = attention_mask.new_ones(patch_shape)
            attention_mask = torch.cat([attention_mask[:, :1], ones, attention_mask[:, 1:]], 1)
        if labels is not None:
            ignore = labels.new_full(patch_shape, -100)
            labels = torch.cat([labels[:, :1], ignore, labels[:, 1:]], dim=1)
        return embeds, attention_mask, labels

    def prepare_inputs_for_generation(
        self,
        input_ids: torch.Tensor | None = None,
        past_key_values: Any = None,
        pixel_values: torch.Tensor | None = None,
        attention_mask: torch.Tensor | None = None,
        **kwargs: Any,
    ) -> dict[str, Any]:
        """Prismatic's: batch size 1; after the first step, feed only the newest token."""
        if input_ids is not None and input_ids.shape[0] > 1:
            raise ValueError("generation supports batch size 1 only, as OpenVLA's")
        if past_key_values is not None:
            input_ids = input_ids[:, -1:]
        return {
            "input_ids": input_ids,
            "attention_mask": attention_mask,
            "pixel_values": pixel_values,
            "past_key_values": past_key_values,
            "use_cache": kwargs.get("use_cache"),
            "logits_to_keep": 1,
        }

    def _reorder_cache(self, *args: Any, **kwargs: Any) -> Any:
        return self.language_model._reorder_cache(*args, **kwargs)

    # === OpenVLA's action interface ===
    def get_action_dim(self, unnorm_key: str | None = None) -> int:
        return len(self.get_action_stats(unnorm_key)["q01"])

    def get_action_stats(self, unnorm_key: str | None = None) -> dict[str, Any]:
        if not self.norm_stats:
            raise ValueError("this checkpoint has no norm_stats to unnormalize actions with")
        if unnorm_key is None:
            if len(self.norm_stats) != 1:
                raise ValueError(
                    f"the model has statistics for several datasets; pass unnorm_key, one of "
                    f"{sorted(self.norm_stats)}"
                )
            unnorm_key = next(iter(self.norm_stats))
        return action_stats(self.norm_stats, unnorm_key)

    @torch.inference_mode()
    def predict_action(
        self, input_ids: torch.LongTensor, unnorm_key: str | None = None, **kwargs: Any
    ) -> np.ndarray:
        """OpenVLA's ``predict_action``: append 29871, generate the action tokens, decode.

        Unlike OpenVLA's, the attention mask (if given) is extended with the appended token.
        """
        if not torch.all(input_ids[:, -1] == EMPTY_TOKEN_ID):
            empty = input_ids.new_full((input_ids.shape[0], 1), EMPTY_TOKEN_ID)
            input_ids = torch.cat([input_ids, empty], dim=1)
            if kwargs.get("attention_mask") is not None:
                mask = kwargs["attention_mask"]
                kwargs["attention_mask"] = torch.cat([mask, mask.new_ones(mask.shape[0], 1)], 1)
        n = self.get_action_dim(unnorm_key)
        generated = self.generate(input_ids, max_new_tokens=n, **kwargs)
        normalized = self.action_tokenizer.decode(generated[0, -n:].cpu().numpy())
        return unnormalize(normalized, self.get_action_stats(unnorm_key))
