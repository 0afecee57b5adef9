"""OpenVLA's LIBERO image preprocessing, from the render to the 224 px image the processor sees.

OpenVLA's LIBERO evaluation (``experiments/robot/libero/libero_utils.py`` and
``experiments/robot/openvla_utils.py``) does, per step:

1. ``img = obs["agentview_image"][::-1, ::-1]``: LIBERO's offscreen render is upside down
   and mirrored relative to the training images (a 180 degree rotation).
2. ``resize_image``: JPEG-encode and decode (as the RLDS dataset builder stored the training
   images), then ``tf.image.resize(..., method="lanczos3", antialias=True)`` to 224 x 224,
   ``round``, clip, ``uint8``.
3. With ``center_crop=True`` (fine-tuned checkpoints were trained with random-crop
   augmentation): ``tf.image.crop_and_resize`` of the central box whose *area* is 90 % of the
   image (side ``sqrt(0.9)``), bilinear, back to 224 x 224, through TensorFlow's float/uint8
   conversions.

TensorFlow is not a dependency here; the steps are reimplemented in numpy with TensorFlow's
arithmetic: the Lanczos-3 resize is the same separable, antialiased kernel in floating point
in float32 (no intermediate 8-bit rounding, unlike Pillow's ``LANCZOS``), rounded half-to-even like
``tf.round``; the crop uses ``crop_and_resize``'s corner-aligned bilinear sampling in float32
and ``convert_image_dtype``'s ``x * 255.5`` truncation. The JPEG round trip uses Pillow at
TensorFlow's defaults (quality 95, 4:2:0 chroma subsampling); decoders differ in their inverse
DCT (TensorFlow may select libjpeg's fast integer IDCT), so pixels can differ from TensorFlow's
by a level or two.

Example:
    >>> import numpy as np
    >>> from vlascope_gym.agents.openvla_preprocessing import openvla_libero_image
    >>> render = np.random.default_rng(0).integers(0, 256, (256, 256, 3), dtype=np.uint8)
    >>> openvla_libero_image(render).shape
    (224, 224, 3)
"""

from __future__ import annotations

import functools
import io

import numpy as np
from PIL import Image

OPENVLA_IMAGE_SIZE = 224
"""Side of the image OpenVLA's processor receives."""

CENTER_CROP_SCALE = 0.9
"""Area fraction of OpenVLA's test-time center crop (the side is ``sqrt(0.9)``)."""

JPEG_QUALITY = 95
"""``tf.image.encode_jpeg``'s default quality."""


def _check_image(image: np.ndarray, name: str = "image") -> np.ndarray:
    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(
            f"{name} must be an (H, W, 3) uint8 RGB array, got dtype {image.dtype} and shape "
            f"{image.shape}"
        )
    if image.shape[0] < 2 or image.shape[1] < 2:
        raise ValueError(f"{name} must be at least 2 x 2 pixels, got {image.shape[:2]}")
    return image


def rotate_180(image: np.ndarray) -> np.ndarray:
    """LIBERO render orientation -> OpenVLA's training orientation (``img[::-1, ::-1]``)."""
    return np.ascontiguousarray(_check_image(image)[::-1, ::-1])


def jpeg_roundtrip(image: np.ndarray, quality: int = JPEG_QUALITY) -> np.ndarray:
    """Encode as JPEG (4:2:0, ``quality``) and decode back, as OpenVLA's ``resize_image``."""
    buffer = io.BytesIO()
    Image.fromarray(_check_image(image)).save(buffer, format="JPEG", quality=quality, subsampling=2)
    buffer.seek(0)
    with Image.open(buffer) as decoded:
        return np.asarray(decoded.convert("RGB"))


def _lanczos3(x: np.ndarray) -> np.ndarray:
    x = np.abs(x)
    px = np.pi * x
    with np.errstate(invalid="ignore", divide="ignore"):
        value = 3.0 * np.sin(px) * np.sin(px / 3.0) / (px * px)
    value = np.where(x < 1e-6, 1.0, value)
    return np.where(x > 3.0, 0.0, value)


@functools.lru_cache(maxsize=16)
def _resize_weights(in_size: int, out_size: int) -> np.ndarray:
    """``(out, in)`` weights of TensorFlow's antialiased Lanczos-3 ``scale_and_translate``."""
    inv_scale = in_size / out_size
    kernel_scale = max(inv_scale, 1.0)  # antialias: widen the kernel when downsampling
    sample = (np.arange(out_size) + 0.5) * inv_scale
    taps = np.arange(in_size) + 0.5
    weights = _lanczos3((taps[None, :] - sample[:, None]) / kernel_scale)
    weights = (weights / weights.sum(axis=1, keepdims=True)).astype(np.float32)
    weights.flags.writeable = False  # shared by the cache
    return weights


def lanczos_resize(image: np.ndarray, size: int = OPENVLA_IMAGE_SIZE) -> np.ndarray:
    """``tf.image.resize(img, (size, size), "lanczos3", antialias=True)``, rounded to uint8."""
    image = _check_image(image)
    rows = _resize_weights(image.shape[0], size)
    cols = _resize_weights(image.shape[1], size)
    h, w, c = image.shape
    tall = (rows @ image.reshape(h, w * c).astype(np.float32)).reshape(size, w, c)
    resized = np.matmul(cols, tall)  # (size, size, c): cols @ each row's (w, c) block
    return np.clip(np.round(resized), 0, 255).astype(np.uint8)


def center_crop(
    image: np.ndarray, scale: float = CENTER_CROP_SCALE, size: int = OPENVLA_IMAGE_SIZE
) -> np.ndarray:
    """OpenVLA's ``crop_and_resize``: central box of area ``scale``, bilinear, to ``size``.

    Follows ``tf.image.crop_and_resize`` (corner-aligned sampling, float32) on the image as
    ``convert_image_dtype`` gives it (``x / 255``), and back with ``convert_image_dtype(...,
    saturate=True)`` (``trunc(clip(v, 0, 1) * 255.5)``).
    """
    return crop_and_resize(image, scale, (0.5, 0.5), size)


def random_crop(
    image: np.ndarray,
    rng: np.random.Generator,
    scale: float = CENTER_CROP_SCALE,
    size: int = OPENVLA_IMAGE_SIZE,
) -> np.ndarray:
    """OpenVLA's fine-tuning augmentation: a box of area ``scale`` (square, as its
    ``random_resized_crop`` with ratio 1) at a uniformly random place, resized as
    :func:`center_crop` resizes; the test-time center crop is its mean position."""
    return crop_and_resize(image, scale, (float(rng.random()), float(rng.random())), size)


def crop_and_resize(
    image: np.ndarray, scale: float, where: tuple[float, float], size: int = OPENVLA_IMAGE_SIZE
) -> np.ndarray:
    """The square box of area ``scale`` placed at ``where`` = (row, column) fractions of the
    free margin (0: top/left edge, 0.5: centred, 1: bottom/right edge), bilinear to
    ``size`` with ``tf.image.crop_and_resize``'s arithmetic (see :func:`center_crop`)."""
    image = _check_image(image)
    if not 0.0 < scale <= 1.0:
        raise ValueError(f"scale is the crop's area fraction and must be in (0, 1], got {scale}")
    if len(where) != 2 or not all(0.0 <= w <= 1.0 for w in where):
        raise ValueError(f"where must be two fractions in [0, 1], got {where!r}")
    img = image.astype(np.float32) * np.float32(1.0 / 255.0)
    side = np.clip(np.sqrt(np.float32(scale)), 0, 1).astype(np.float32)

    def sample_coords(length: int, at: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        start = (np.float32(1.0) - side) * np.float32(at)
        end = start + side
        step = (end - start) * np.float32(length - 1) / np.float32(size - 1)
        coords = start * np.float32(length - 1) + np.arange(size, dtype=np.float32) * step
        lo = np.floor(coords).astype(np.int64)
        hi = np.minimum(np.ceil(coords).astype(np.int64), length - 1)
        return lo, hi, (coords - lo).astype(np.float32)

    top, bottom, y_lerp = sample_coords(image.shape[0], where[0])
    left, right, x_lerp = sample_coords(image.shape[1], where[1])
    x_lerp = x_lerp[None, :, None]
    # Each row and column gathered once (the arithmetic is crop_and_resize's, unchanged).
    img_top, img_bottom = img[top], img[bottom]
    top_left, bottom_left = img_top[:, left], img_bottom[:, left]
    upper = top_left + (img_top[:, right] - top_left) * x_lerp
    lower = bottom_left + (img_bottom[:, right] - bottom_left) * x_lerp
    cropped = upper + (lower - upper) * y_lerp[:, None, None]
    scaled = np.clip(cropped, 0.0, 1.0) * np.float32(255.5)
    return np.clip(scaled, 0, 255).astype(np.uint8)


def openvla_libero_image(agentview_image: np.ndarray, center_crop_image: bool = True) -> np.ndarray:
    """The full chain: rotate 180, JPEG round trip, Lanczos to 224, optional center crop.

    Args:
        agentview_image: ``(H, W, 3)`` uint8 render in LIBERO's ``OffScreenRenderEnv``
            orientation (OpenVLA renders at 256 x 256; any size is accepted).
        center_crop_image: apply the 90 %-area center crop (the default for fine-tuned
            checkpoints, ``center_crop=True`` in ``run_libero_eval.py``).

    Returns:
        ``(224, 224, 3)`` uint8, the image OpenVLA hands to its processor.
    """
    image = rotate_180(_check_image(agentview_image, "agentview_image"))
    image = lanczos_resize(jpeg_roundtrip(image), OPENVLA_IMAGE_SIZE)
    if center_crop_image:
        image = center_crop(image, CENTER_CROP_SCALE, OPENVLA_IMAGE_SIZE)
    return image
