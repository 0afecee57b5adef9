"""The scripted agent's fixed encoders: the image and text embeddings of its ``initial``.

A VLA's ``z0`` is the mean of its image tokens and the mean of its text tokens at the first
step; the OOD characterizer learns the shift type from how they move. The scripted agent
has no tokens, so it uses two simple encoders with the same purpose, fixed at construction
from a seed (nothing is learned):

- :class:`ImageEncoder`: three views of the upright frame, each made zero-mean and
  unit-norm, concatenated and multiplied by a seeded Gaussian matrix: a 16 x 16 RGB
  thumbnail (layout and colour: camera, layout, light, background), an 8 x 8 map of the
  mean gradient magnitude (sharpness: blur and fog), and 8-bin hue, saturation and value
  histograms (colour statistics: light, background).
- :class:`TextEncoder`: the instruction's lower-cased words, word bigrams and character
  trigrams, hashed with CRC-32 into 4096 buckets (so equal strings give equal vectors on
  every machine), counted, L2-normalised and multiplied by a seeded Gaussian matrix; a
  rewrite changes the n-grams and so the embedding, in proportion to how much it changes.

Both outputs are scaled to unit expected norm.
"""

from __future__ import annotations

import re
import zlib

import cv2
import numpy as np

__all__ = ["ImageEncoder", "TextEncoder"]

_THUMB = 16
_GRAD = 8
_BINS = 8
_BUCKETS = 4096


def _unit(x: np.ndarray) -> np.ndarray:
    x = x - x.mean()
    n = np.linalg.norm(x)
    return x / n if n > 1e-12 else x


class _Projection:
    """A fixed seeded Gaussian projection of ``features(x)`` to ``dim``, unit expected norm.

    Subclasses set ``n_in`` (the length of ``features(x)``), ``features_norm`` (its squared
    L2 norm, fixed by construction) and ``stream`` (so the two encoders draw different
    matrices from one seed), and implement ``features``.

    Args:
        dim: output dimension.
        seed: seed of the projection matrix.
    """

    n_in: int
    features_norm: float
    stream: int

    def __init__(self, dim: int, seed: int = 0):
        self.dim = _check_dim(dim, "d_embed")
        rng = np.random.default_rng([int(seed), self.stream])
        scale = np.sqrt(self.features_norm * self.dim)
        self.weights = rng.standard_normal((self.n_in, self.dim)) / scale

    def features(self, x) -> np.ndarray:
        raise NotImplementedError

    def __call__(self, x) -> np.ndarray:
        return (self.features(x) @ self.weights).astype(np.float32)


class ImageEncoder(_Projection):
    """A fixed random projection of an image's thumbnail, sharpness map and histograms.

    Example:
        >>> enc = ImageEncoder(32, seed=0)
        >>> img = np.zeros((64, 64, 3), np.uint8)
        >>> enc(img).shape
        (32,)
    """

    n_in = 3 * _THUMB * _THUMB + _GRAD * _GRAD + 3 * _BINS
    features_norm = 3.0  # three unit-norm views
    stream = 0x1A6E

    def features(self, upright: np.ndarray) -> np.ndarray:
        """The three concatenated unit-norm views (before the projection)."""
        img = np.asarray(upright, dtype=np.uint8)
        thumb = cv2.resize(img, (_THUMB, _THUMB), interpolation=cv2.INTER_AREA)
        grey = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
        gx = cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3)
        gy = cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3)
        sharp = cv2.resize(np.hypot(gx, gy), (_GRAD, _GRAD), interpolation=cv2.INTER_AREA)
        hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV_FULL)
        hists = [
            np.bincount(hsv[..., c].ravel() * _BINS // 256, minlength=_BINS) / hsv[..., c].size
            for c in range(3)
        ]
        return np.concatenate(
            [
                _unit(thumb.astype(np.float64).ravel() / 255.0),
                _unit(sharp.astype(np.float64).ravel()),
                _unit(np.concatenate(hists)),
            ]
        )


class TextEncoder(_Projection):
    """A fixed random projection of hashed word and character n-gram counts.

    Example:
        >>> enc = TextEncoder(32, seed=0)
        >>> a, b = enc("pick up the bowl"), enc("pick up the bowl")
        >>> bool(np.array_equal(a, b)), a.shape
        (True, (32,))
    """

    n_in = _BUCKETS
    features_norm = 1.0  # L2-normalised counts
    stream = 0x7E47

    @staticmethod
    def ngrams(text: str) -> list[str]:
        """The hashed units: words, word bigrams and character trigrams (with word edges)."""
        words = re.findall(r"[a-z0-9'-]+", text.lower())
        grams = [f"w:{w}" for w in words]
        grams += [f"b:{a} {b}" for a, b in zip(words, words[1:], strict=False)]
        for w in words:
            padded = f"<{w}>"
            grams += [f"c:{padded[i : i + 3]}" for i in range(len(padded) - 2)]
        return grams

    def features(self, text: str) -> np.ndarray:
        """The L2-normalised bucket counts (4096,) (before the projection)."""
        counts = np.zeros(_BUCKETS)
        for gram in self.ngrams(text):
            counts[zlib.crc32(gram.encode()) % _BUCKETS] += 1.0
        n = np.linalg.norm(counts)
        return counts / n if n > 0 else counts


def _check_dim(dim, name: str) -> int:
    if isinstance(dim, bool) or not isinstance(dim, (int, np.integer)) or dim < 1:
        raise ValueError(f"{name} must be a positive int; got {dim!r}")
    return int(dim)
