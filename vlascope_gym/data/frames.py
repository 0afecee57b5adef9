"""JPEG frame sequences, stored as one byte blob plus offsets.

One contiguous ``uint8`` dataset (rather than an HDF5 variable-length one) can be chunked
and checksummed like every other dataset in a rollout file, and is read in one call.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np


def check_jpeg_quality(quality: int) -> int:
    if isinstance(quality, bool) or not isinstance(quality, (int, np.integer)):
        raise ValueError(f"jpeg_quality must be an int in 1..100, got {quality!r}")
    if not 1 <= quality <= 100:
        raise ValueError(f"jpeg_quality must be in 1..100, got {quality}")
    return int(quality)


def encode_jpeg(image: np.ndarray, quality: int) -> bytes:
    """JPEG bytes of one ``(H, W, 3)`` uint8 RGB image."""
    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(
            f"a frame must be an (H, W, 3) uint8 RGB image, got {image.dtype} {image.shape}"
        )
    ok, buf = cv2.imencode(".jpg", image[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError(f"OpenCV could not JPEG-encode a frame of shape {image.shape}")
    return buf.tobytes()


def pack(jpegs: Sequence[bytes]) -> tuple[np.ndarray, np.ndarray]:
    """``(blob, offsets)``: frame ``i`` is ``blob[offsets[i]:offsets[i + 1]]``."""
    offsets = np.zeros(len(jpegs) + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([len(j) for j in jpegs])
    blob = np.frombuffer(b"".join(jpegs), dtype=np.uint8)
    return blob, offsets


def unpack(blob: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Decode every frame into an ``(n, H, W, 3)`` uint8 RGB array."""
    frames = []
    for i in range(len(offsets) - 1):
        image = cv2.imdecode(blob[offsets[i] : offsets[i + 1]], cv2.IMREAD_COLOR)
        if image is None:
            raise ValueError(f"frame {i} is not a decodable JPEG")
        frames.append(image[..., ::-1])
    if not frames:
        return np.zeros((0, 0, 0, 3), dtype=np.uint8)
    return np.ascontiguousarray(np.stack(frames))
