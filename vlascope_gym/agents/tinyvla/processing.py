"""TinyVLA's image processor and processor, with Prismatic's call signatures.

``PrismaticImageProcessor`` (``resize-naive`` for OpenVLA) resizes the PIL image to the model
side with bicubic interpolation, converts to [0, 1] and normalises once per featurizer (for the
fused DINOv2 + SigLIP backbone: ImageNet mean/std, then 0.5/0.5), stacking the results along
channels. ``PrismaticProcessor(text, images, padding=False, truncation=None,
max_length=None, return_tensors="pt")`` returns ``input_ids``, ``attention_mask`` and
``pixel_values``. These classes do the same with Pillow and numpy (no torchvision or timm).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from PIL import Image
from transformers import BatchFeature
from transformers.image_processing_utils import ImageProcessingMixin
from transformers.processing_utils import ProcessorMixin

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
SIGLIP_MEAN = (0.5, 0.5, 0.5)
SIGLIP_STD = (0.5, 0.5, 0.5)


class TinyVLAImageProcessor(ImageProcessingMixin):
    """PIL image(s) -> ``pixel_values`` ``(batch, 3 * len(means), size, size)`` float32."""

    model_input_names = ["pixel_values"]

    def __init__(
        self,
        image_size: int = 224,
        means: list[tuple[float, float, float]] | None = None,
        stds: list[tuple[float, float, float]] | None = None,
        image_resize_strategy: str = "resize-naive",
        **kwargs: Any,
    ) -> None:
        if image_resize_strategy != "resize-naive":
            raise ValueError(
                f"image_resize_strategy {image_resize_strategy!r} is not supported; OpenVLA "
                "uses 'resize-naive'"
            )
        self.image_size = int(image_size)
        self.means = [tuple(m) for m in (means or [IMAGENET_MEAN, SIGLIP_MEAN])]
        self.stds = [tuple(s) for s in (stds or [IMAGENET_STD, SIGLIP_STD])]
        if len(self.means) != len(self.stds):
            raise ValueError(f"means and stds must pair up, got {self.means} and {self.stds}")
        self.image_resize_strategy = image_resize_strategy
        super().__init__(**kwargs)

    def _transform(self, image: Image.Image) -> np.ndarray:
        if not isinstance(image, Image.Image):
            raise TypeError(
                f"images must be PIL.Image.Image (as Prismatic's processor), got "
                f"{type(image).__name__}; wrap arrays with PIL.Image.fromarray"
            )
        size = (self.image_size, self.image_size)
        # Pillow returns an exact copy when the image already has the target size.
        resized = image.convert("RGB").resize(size, Image.Resampling.BICUBIC)
        x = np.asarray(resized, dtype=np.float32).transpose(2, 0, 1) / np.float32(255.0)
        planes = []
        for mean, std in zip(self.means, self.stds, strict=True):
            mean = np.asarray(mean, np.float32)[:, None, None]
            planes.append((x - mean) / np.asarray(std, np.float32)[:, None, None])
        return np.concatenate(planes, axis=0)

    def preprocess(
        self, images: Image.Image | list[Image.Image], return_tensors: Any = None, **_: Any
    ) -> BatchFeature:
        if not isinstance(images, list):
            images = [images]
        pixel_values = np.stack([self._transform(img) for img in images])
        return BatchFeature(data={"pixel_values": pixel_values}, tensor_type=return_tensors)

    def __call__(self, images: Image.Image | list[Image.Image], **kwargs: Any) -> BatchFeature:
        return self.preprocess(images, **kwargs)


class TinyVLAProcessor(ProcessorMixin):
    """Image processor + tokenizer, called like ``PrismaticProcessor(prompt, image)``."""

    attributes = ["image_processor", "tokenizer"]
    image_processor_class = "AutoImageProcessor"
    tokenizer_class = "AutoTokenizer"

    def __init__(self, image_processor: Any = None, tokenizer: Any = None) -> None:
        super().__init__(image_processor, tokenizer)

    def __call__(
        self,
        text: str | list[str],
        images: Image.Image | list[Image.Image],
        padding: bool | str = False,
        truncation: bool | str | None = None,
        max_length: int | None = None,
        return_tensors: Any = "pt",
    ) -> BatchFeature:
        pixel_values = self.image_processor(images, return_tensors=return_tensors)["pixel_values"]
        text_inputs = self.tokenizer(
            text,
            return_tensors=return_tensors,
            padding=padding,
            truncation=truncation,
            max_length=max_length,
        )
        if pixel_values.shape[0] != text_inputs["input_ids"].shape[0]:
            raise ValueError(
                f"got {text_inputs['input_ids'].shape[0]} prompts and {pixel_values.shape[0]} "
                "images; pass one image per prompt"
            )
        return BatchFeature(data={**text_inputs, "pixel_values": pixel_values})

    def batch_decode(self, *args: Any, **kwargs: Any) -> list[str]:
        return self.tokenizer.batch_decode(*args, **kwargs)

    def decode(self, *args: Any, **kwargs: Any) -> str:
        return self.tokenizer.decode(*args, **kwargs)
