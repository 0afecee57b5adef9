"""``OpenVLAAgent``: OpenVLA through transformers, with VLA-Scope's internal signals captured.

The agent reproduces OpenVLA's LIBERO evaluation loop (``run_libero_eval.py``,
``openvla_utils.get_vla_action``, ``predict_action``) and adds two captures taken with forward
hooks during the same generation, so the model is neither forked nor run twice:

- ``initial`` (``z0``, first ``act()`` after ``reset()`` only): the LLM's input embeddings of
  the prefill, ``[BOS, 256 image patches, text]``, mean-pooled separately over the image
  positions ``1..P`` and the valid text positions ``P+1..end`` (BOS excluded; the text
  includes the appended ``"▁"`` token 29871 and ends with it), concatenated to
  ``(2 * d_model,)``. Taken by a forward pre-hook on ``model.language_model``, which receives
  exactly these ``inputs_embeds``.
- ``representation`` (``h_k``): the final-layer hidden state after the LLM's final norm at the
  last prompt position of the prefill forward, the one that emits the first action token
  (``(d_model,)``). Taken by a forward hook on the final norm, first call of the generation
  only; the decoding steps' calls are ignored.

``benchmarks/capture_overhead.py`` measures the hooks against
``generate(output_hidden_states=True)``: the hooks' own code takes well under 1 % of a
generation, while ``output_hidden_states`` makes every decoding step return every layer's
states and was no cheaper end to end, so the hooks are kept. Both captures are pooled in
float32.

Loading goes through ``AutoModelForVision2Seq`` / ``AutoProcessor`` for every checkpoint:
OpenVLA's Hugging Face checkpoints (``model_type`` ``"openvla"``, code in the directory via
``auto_map``) load only when the caller passes ``trust_remote_code=True``; TinyVLA checkpoints
load through the classes that :mod:`vlascope_gym.agents.tinyvla` registers with transformers.
After loading, both run the same code below.
"""

from __future__ import annotations

import importlib.util
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from PIL import Image

from vlascope_gym.agents.action_tokens import (
    EMPTY_TOKEN_ID,
    ActionTokenizer,
    action_stats,
    env_action,
    unnormalize,
)
from vlascope_gym.agents.base import AgentStep
from vlascope_gym.agents.openvla_preprocessing import openvla_libero_image

OPENVLA_MODEL_TYPE = "openvla"
DEFAULT_UNNORM_KEY = "libero_spatial"

_INSTALL_HINT = (
    "OpenVLA's remote code needs timm>=0.9.10,<1.0 and torchvision next to transformers 4.40.1: "
    'pip install "timm==0.9.16" torchvision'
)


def openvla_prompt(instruction: str) -> str:
    """OpenVLA's prompt for a LIBERO instruction (the instruction is lower-cased)."""
    return f"In: What action should the robot take to {instruction.lower()}?\nOut:"


@dataclass
class Generation:
    """One greedy generation with its captures.

    Attributes:
        token_ids: ``(n_action_dims,)`` generated action-token ids.
        representation: ``(d_model,)`` float32 final-norm state at the last prompt position.
        initial: ``(2 * d_model,)`` float32 ``[mean image embeddings, mean text embeddings]``,
            ``None`` unless asked for.
    """

    token_ids: np.ndarray
    representation: np.ndarray
    initial: np.ndarray | None


def _read_checkpoint_config(path: Path) -> dict[str, Any]:
    if not path.exists():
        raise FileNotFoundError(
            f"OpenVLA checkpoint directory {str(path)!r} does not exist; pass a local directory "
            "holding an OpenVLA checkpoint (e.g. `huggingface-cli download "
            "openvla/openvla-7b-finetuned-libero-spatial --local-dir DIR`) or one written by "
            "TinyVLA(...).save_pretrained(DIR)"
        )
    if not path.is_dir():
        raise NotADirectoryError(
            f"{str(path)!r} is a file; pass the checkpoint *directory* (the one holding "
            "config.json and the weights)"
        )
    config_file = path / "config.json"
    if not config_file.is_file():
        raise ValueError(
            f"{str(path)!r} is not a transformers checkpoint: it has no config.json; expected an "
            "OpenVLA checkpoint directory (config.json with model_type 'openvla', weights, "
            "processor and tokenizer files)"
        )
    try:
        config = json.loads(config_file.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(
            f"{config_file} is not readable JSON ({exc}); is the download complete?"
        ) from exc
    if not isinstance(config, dict):
        raise ValueError(f"{config_file} must hold a JSON object, got {type(config).__name__}")
    return config


def _checkpoint_norm_stats(path: Path, config: Mapping[str, Any]) -> dict[str, Any]:
    # As OpenVLA's get_vla: a fine-tuned checkpoint's dataset_statistics.json wins.
    stats_file = path / "dataset_statistics.json"
    if stats_file.is_file():
        try:
            return json.loads(stats_file.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(f"{stats_file} is not readable JSON ({exc})") from exc
    norm_stats = config.get("norm_stats")
    if not isinstance(norm_stats, Mapping) or not norm_stats:
        raise ValueError(
            f"{str(path)!r} has no action statistics: expected 'norm_stats' in config.json or a "
            "dataset_statistics.json file (OpenVLA's layout, {dataset: {'action': {'q01', "
            "'q99', 'mask'}}})"
        )
    return dict(norm_stats)


def resolve_unnorm_key(norm_stats: Mapping[str, Any], unnorm_key: str) -> str:
    """``unnorm_key`` itself, else ``unnorm_key + "_no_noops"`` as ``run_libero_eval.py`` does."""
    if unnorm_key in norm_stats:
        return unnorm_key
    if f"{unnorm_key}_no_noops" in norm_stats:
        return f"{unnorm_key}_no_noops"
    raise KeyError(
        f"unnorm_key {unnorm_key!r} (nor {unnorm_key + '_no_noops'!r}) is not among the "
        f"checkpoint's action statistics; pass one of {sorted(norm_stats)}"
    )


def _final_norm(model: torch.nn.Module) -> torch.nn.Module:
    decoder = model.language_model.get_decoder()
    for name in ("norm", "final_layernorm"):
        module = getattr(decoder, name, None)
        if isinstance(module, torch.nn.Module):
            return module
    raise TypeError(
        f"cannot find the final norm of the language model's decoder "
        f"({type(decoder).__name__}); expected a Llama-style decoder with a `norm` module"
    )


class _PrefillCapture:
    """Forward hooks that read the prefill's input embeddings and final-norm output."""

    def __init__(self, model: torch.nn.Module, n_prompt_ids: int, want_initial: bool) -> None:
        self.n_prompt_ids = n_prompt_ids
        self.want_initial = want_initial
        self.initial: torch.Tensor | None = None
        self.representation: torch.Tensor | None = None
        # The decoder, not the causal LM around it: it receives the same ``inputs_embeds``
        # (OpenVLA's LlamaForCausalLM passes them on by keyword), also when a model's forward
        # calls the decoder and its head itself (TinyVLA, for last-position logits).
        self._targets = (model.language_model.get_decoder(), _final_norm(model))
        self._handles: list[Any] = []

    def _on_llm_inputs(self, module: Any, args: Any, kwargs: dict[str, Any]) -> None:
        embeds = kwargs.get("inputs_embeds")
        if embeds is None or self.initial is not None:
            return  # a cached decoding step, which feeds token ids
        n_patches = embeds.shape[1] - self.n_prompt_ids
        image = embeds[0, 1 : 1 + n_patches].float().mean(0)
        text = embeds[0, 1 + n_patches :].float()
        mask = kwargs.get("attention_mask")
        if mask is not None:
            text = text[mask[0, 1 + n_patches :].bool()]
        self.initial = torch.cat([image, text.mean(0)])

    def _on_final_norm(self, module: Any, args: Any, output: torch.Tensor) -> None:
        if self.representation is None:
            self.representation = output[0, -1].detach().float().clone()

    def __enter__(self) -> _PrefillCapture:
        llm, norm = self._targets
        if self.want_initial:
            self._handles.append(
                llm.register_forward_pre_hook(self._on_llm_inputs, with_kwargs=True)
            )
        self._handles.append(norm.register_forward_hook(self._on_final_norm))
        return self

    def __exit__(self, *exc: Any) -> None:
        for handle in self._handles:
            handle.remove()
        self._handles.clear()


class OpenVLAAgent:
    """OpenVLA as a :class:`~vlascope_gym.agents.base.VLAAgent`, with ``initial`` and
    ``representation`` captured at every step.

    Per ``act(obs)``: ``obs["agentview_image"]`` (LIBERO render orientation) goes through
    :func:`~vlascope_gym.agents.openvla_preprocessing.openvla_libero_image` (rotate 180, JPEG
    round trip, Lanczos to 224, center crop); ``obs["instruction"]`` into
    :func:`openvla_prompt`; the processor's ``input_ids`` get token 29871 appended (and the
    attention mask a 1) unless they end with it; the model generates 7 tokens greedily; the
    tokens decode to bin centres and are unnormalised with ``norm_stats[unnorm_key]`` (the
    gripper passes through); the env action maps the gripper to ``-sign(2g - 1)``.

    Args:
        model: an OpenVLA-structured model (``language_model``, ``vision_backbone``,
            ``projector``; ``generate`` with ``pixel_values``), already on its device.
        processor: its processor, called as ``processor(prompt, image)``.
        norm_stats: OpenVLA's action statistics.
        unnorm_key: the dataset whose statistics unnormalise actions; ``"libero_spatial"``
            falls back to ``"libero_spatial_no_noops"``, as OpenVLA's LIBERO evaluation does.
        center_crop: OpenVLA's test-time center crop (``True`` for fine-tuned checkpoints).

    Example:
        >>> import tempfile, numpy as np
        >>> from vlascope_gym.agents import OpenVLAAgent, TinyVLA
        >>> path = TinyVLA(seed=0, hidden_size=32).save_pretrained(tempfile.mkdtemp())
        >>> agent = OpenVLAAgent.from_pretrained(path, unnorm_key="libero_spatial")
        >>> agent.reset()
        >>> obs = {"agentview_image": np.zeros((256, 256, 3), np.uint8),
        ...        "instruction": "pick up the black bowl and place it on the plate"}
        >>> step = agent.act(obs)
        >>> step.action.shape, step.representation.shape, step.initial.shape
        ((7,), (32,), (64,))
        >>> agent.act(obs).initial is None
        True
    """

    def __init__(
        self,
        model: Any,
        processor: Any,
        norm_stats: Mapping[str, Any],
        unnorm_key: str = DEFAULT_UNNORM_KEY,
        center_crop: bool = True,
    ) -> None:
        for attr in ("language_model", "generate", "get_input_embeddings"):
            if not hasattr(model, attr):
                raise TypeError(
                    f"model must be an OpenVLA-structured model with `{attr}` (e.g. from "
                    f"OpenVLAAgent.from_pretrained), got {type(model).__name__}"
                )
        if not callable(processor):
            raise TypeError(
                f"processor must be callable as processor(prompt, image), got {processor!r}"
            )
        _final_norm(model)  # fail now, not at the first act()
        self.model = model
        self.processor = processor
        self.norm_stats = dict(norm_stats)
        self.unnorm_key = resolve_unnorm_key(self.norm_stats, unnorm_key)
        self.stats = action_stats(self.norm_stats, self.unnorm_key)
        self.action_dim = len(self.stats["q01"])
        if self.action_dim != 7:
            raise ValueError(
                f"norm_stats[{self.unnorm_key!r}] describes {self.action_dim}-D actions; the "
                "robosuite env takes 7-D [tx, ty, tz, rx, ry, rz, gripper]"
            )
        text_config = model.config.text_config
        pad = getattr(model.config, "pad_to_multiple_of", 0) or 0
        self.action_tokenizer = ActionTokenizer(
            text_config.vocab_size - pad, getattr(model.config, "n_action_bins", 256)
        )
        self.d_model = int(text_config.hidden_size)
        self.center_crop = bool(center_crop)
        self.last_step: AgentStep | None = None
        self._need_initial = True

    @property
    def d_h(self) -> int:
        """Length of ``representation``: a final-layer hidden state."""
        return self.d_model

    @property
    def z0_dim(self) -> int:
        """Length of ``initial``: mean image-patch and mean text-token embeddings."""
        return 2 * self.d_model

    @property
    def identity(self) -> dict:
        """What a bundle records of this agent (see :func:`~vlascope_gym.agents.base.
        agent_identity`): the checkpoint (its directory's name and its language model's
        shape) and the settings that change what the agent sees and decodes."""
        config = self.model.config
        source = str(getattr(config, "_name_or_path", "") or "")
        return {
            "name": "openvla",
            "version": 1,
            "config": {
                "checkpoint": os.path.basename(os.path.normpath(source)) if source else None,
                "d_model": self.d_model,
                "vocab_size": int(config.text_config.vocab_size),
                "unnorm_key": self.unnorm_key,
                "center_crop": self.center_crop,
            },
        }

    @classmethod
    def from_pretrained(
        cls,
        path: str | os.PathLike,
        unnorm_key: str = DEFAULT_UNNORM_KEY,
        *,
        center_crop: bool = True,
        device: str | torch.device | None = None,
        dtype: torch.dtype | None = None,
        attn_implementation: str | None = "sdpa",
        trust_remote_code: bool = False,
    ) -> OpenVLAAgent:
        """Load a local checkpoint directory (no download is ever attempted).

        Args:
            path: an OpenVLA checkpoint directory (e.g.
                ``openvla/openvla-7b-finetuned-libero-spatial`` downloaded) or a TinyVLA one.
            unnorm_key: see the class.
            center_crop: see the class.
            device: default ``"cuda"`` when available, else ``"cpu"``.
            dtype: default ``torch.bfloat16`` on CUDA (as OpenVLA's evaluation), else
                ``torch.float32``.
            attn_implementation: ``"sdpa"`` (default, as in the paper's runs), ``"eager"`` or
                ``"flash_attention_2"``.
            trust_remote_code: OpenVLA's checkpoints carry their model code; it is run only
                when this is ``True``.
        """
        from transformers import AutoModelForVision2Seq, AutoProcessor

        import vlascope_gym.agents.tinyvla as tinyvla  # registers TinyVLA's Auto* classes

        path = Path(path)
        config = _read_checkpoint_config(path)
        model_type = config.get("model_type")
        if model_type == OPENVLA_MODEL_TYPE:
            if "AutoModelForVision2Seq" not in (config.get("auto_map") or {}):
                raise ValueError(
                    f"{str(path)!r} is an OpenVLA checkpoint without the code to load it: "
                    "config.json has no auto_map entry for AutoModelForVision2Seq. Hugging Face "
                    "OpenVLA checkpoints carry configuration_prismatic.py, modeling_prismatic.py "
                    "and processing_prismatic.py with auto_map entries; copy them (and the "
                    "auto_map of openvla/openvla-7b's config.json) into the directory"
                )
            if not trust_remote_code:
                raise ValueError(
                    f"{str(path)!r} is an OpenVLA checkpoint whose model code ships in the "
                    "directory (config.json auto_map); loading it runs that code. Pass "
                    "trust_remote_code=True if you trust it"
                )
        elif model_type != tinyvla.MODEL_TYPE:
            raise ValueError(
                f"{str(path)!r} holds a {model_type!r} checkpoint, not OpenVLA: expected "
                f"config.json model_type {OPENVLA_MODEL_TYPE!r} (OpenVLA) or "
                f"{tinyvla.MODEL_TYPE!r} (TinyVLA)"
            )
        norm_stats = _checkpoint_norm_stats(path, config)
        # Fail before loading weights: an unknown key, or NaN / absurd quantiles or a mask
        # of strings, which would turn every command into NaN or flip the gripper.
        action_stats(norm_stats, resolve_unnorm_key(norm_stats, unnorm_key))

        device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
        if dtype is None:
            dtype = torch.bfloat16 if device.type == "cuda" else torch.float32
        load_kwargs: dict[str, Any] = {
            "torch_dtype": dtype,
            "attn_implementation": attn_implementation,
            "trust_remote_code": trust_remote_code,
            "local_files_only": True,
        }
        if any(path.glob("*.safetensors")):
            # Weights from safetensors only (no pickle); a .bin-only checkpoint goes through
            # transformers' torch.load(weights_only=True), which refuses arbitrary objects.
            load_kwargs["use_safetensors"] = True
        if importlib.util.find_spec("accelerate") is not None:
            load_kwargs["low_cpu_mem_usage"] = True  # a 7B model is not built twice in RAM
        try:
            model = AutoModelForVision2Seq.from_pretrained(path, **load_kwargs)
            processor = AutoProcessor.from_pretrained(
                path, trust_remote_code=trust_remote_code, local_files_only=True
            )
        except ImportError as exc:
            if model_type == OPENVLA_MODEL_TYPE:
                raise ImportError(f"{exc}\n{_INSTALL_HINT}") from exc
            raise
        model = model.to(device).eval()
        return cls(model, processor, norm_stats, unnorm_key=unnorm_key, center_crop=center_crop)

    @property
    def device(self) -> torch.device:
        return next(self.model.parameters()).device

    @property
    def dtype(self) -> torch.dtype:
        return next(self.model.parameters()).dtype

    def reset(self) -> None:
        """Start a new episode: the next ``act()`` captures ``initial`` again."""
        self.last_step = None
        self._need_initial = True

    def preprocess_image(self, agentview_image: np.ndarray) -> Image.Image:
        """The 224 px image OpenVLA's processor receives for this render."""
        return Image.fromarray(openvla_libero_image(agentview_image, self.center_crop))

    def prepare_inputs(self, obs: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        """Model inputs for ``obs``: ``input_ids`` (ending with 29871), ``attention_mask``,
        ``pixel_values``, on the model's device (floats in its dtype)."""
        if not isinstance(obs, Mapping):
            raise TypeError(
                f"obs must be a dict with 'agentview_image' and 'instruction', got "
                f"{type(obs).__name__}"
            )
        missing = [k for k in ("agentview_image", "instruction") if k not in obs]
        if missing:
            raise KeyError(
                f"obs lacks {missing}; OpenVLAAgent needs 'agentview_image' ((H, W, 3) uint8) "
                f"and 'instruction' (str); got keys {sorted(obs)}"
            )
        instruction = obs["instruction"]
        if not isinstance(instruction, str) or not instruction.strip():
            raise ValueError(f"obs['instruction'] must be a non-empty str, got {instruction!r}")
        image = self.preprocess_image(obs["agentview_image"])
        inputs = self.processor(openvla_prompt(instruction), image)
        input_ids = inputs["input_ids"]
        mask = inputs.get("attention_mask")
        if mask is None:
            mask = torch.ones_like(input_ids)
        if not torch.all(input_ids[:, -1] == EMPTY_TOKEN_ID):
            input_ids = torch.cat([input_ids, input_ids.new_full((1, 1), EMPTY_TOKEN_ID)], dim=1)
            mask = torch.cat([mask, mask.new_ones((1, 1))], dim=1)
        return {
            "input_ids": input_ids.to(self.device),
            "attention_mask": mask.to(self.device),
            "pixel_values": inputs["pixel_values"].to(self.device, dtype=self.dtype),
        }

    @torch.inference_mode()
    def generate(self, inputs: Mapping[str, torch.Tensor], capture_initial: bool) -> Generation:
        """Greedy generation of the action tokens with the hooks installed."""
        n_ids = inputs["input_ids"].shape[1]
        with _PrefillCapture(self.model, n_ids, capture_initial) as capture:
            generated = self.model.generate(
                **inputs, max_new_tokens=self.action_dim, do_sample=False, num_beams=1
            )
        token_ids = generated[0, n_ids:].cpu().numpy()
        if len(token_ids) != self.action_dim:
            raise RuntimeError(
                f"the model stopped after {len(token_ids)} of {self.action_dim} action tokens "
                "(it emitted end-of-sequence); is this an OpenVLA action checkpoint?"
            )
        if capture.representation is None or (capture_initial and capture.initial is None):
            raise RuntimeError(
                "the capture hooks did not fire: the model's forward does not call its "
                "language model's decoder with inputs_embeds=... and its final norm as "
                "OpenVLA's does"
            )
        initial = capture.initial.cpu().numpy() if capture.initial is not None else None
        return Generation(token_ids, capture.representation.cpu().numpy(), initial)

    def decode(self, token_ids: np.ndarray) -> np.ndarray:
        """Action-token ids -> the 7-D command (bin centres, unnormalised where masked)."""
        return unnormalize(self.action_tokenizer.decode(token_ids), self.stats)

    def act(self, obs: Mapping[str, Any]) -> AgentStep:
        """One OpenVLA decision for ``obs``, with its captures; also stored in ``last_step``."""
        inputs = self.prepare_inputs(obs)
        generation = self.generate(inputs, capture_initial=self._need_initial)
        command = self.decode(generation.token_ids)
        step = AgentStep(
            action=env_action(command),
            command=command,
            representation=generation.representation,
            initial=generation.initial,
        )
        self._need_initial = False
        self.last_step = step
        return step
