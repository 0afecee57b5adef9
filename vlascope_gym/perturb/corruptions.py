"""The five image corruptions of the noise shift, vectorised with numpy and OpenCV.

Each function takes an ``(H, W, 3)`` uint8 image and returns a new one of the same shape
and dtype; random ones take a :class:`numpy.random.Generator`. Parameters are in pixels
of the image given (:func:`corrupt` scales the level tables' 256-px values first).

Implementation choices (the originals, from the ImageNet-C corruptions LIBERO-Plus uses,
run per-pixel Python loops or ImageMagick):

- motion blur convolves with a one-sided line kernel whose weights fall off as a Gaussian
  of ``sigma`` along ``radius`` pixels (ImageMagick's ``-motion-blur radius x sigma``);
- zoom blur averages ``2**k`` copies zoomed by geometrically spaced factors up to
  ``max_zoom``; because zooms about one centre compose by multiplication, the average is
  built with ``k`` pairwise averages instead of ``2**k`` warps;
- fog adds a plasma fractal (diamond-square on a torus, every step vectorised) and
  rescales, as ImageNet-C's fog does;
- glass blur replaces the per-pixel random swaps by a random gather within ``max_shift``
  pixels (one ``cv2.remap`` per pass), between two Gaussian blurs.
"""

from __future__ import annotations

import math

import cv2
import numpy as np


def _check_image(image: np.ndarray) -> np.ndarray:
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3:
        raise ValueError(
            f"expected an (H, W, 3) uint8 image, got "
            f"{getattr(image, 'dtype', type(image).__name__)} {getattr(image, 'shape', '')}"
        )
    return image


def _to_uint8(x: np.ndarray) -> np.ndarray:
    return np.clip(x, 0, 255).round().astype(np.uint8)


def gaussian_blur(image: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur with standard deviation ``sigma`` pixels."""
    _check_image(image)
    if sigma <= 0:
        return image.copy()
    return cv2.GaussianBlur(image, (0, 0), sigmaX=sigma, borderType=cv2.BORDER_REFLECT)


def motion_kernel(radius: float, sigma: float, angle_deg: float) -> np.ndarray:
    """The normalised line kernel of :func:`motion_blur` (odd square, float32)."""
    r = max(1, int(math.ceil(radius)))
    size = 2 * r + 1
    kernel = np.zeros((size, size), np.float32)
    t = np.linspace(0.0, radius, 4 * r + 1)
    weights = np.exp(-0.5 * (t / max(sigma, 1e-6)) ** 2)
    theta = math.radians(angle_deg)
    x, y = r + t * math.cos(theta), r - t * math.sin(theta)
    # Bilinear splatting keeps the kernel smooth at any angle.
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    for dx, dy, w in (
        (0, 0, (1 - fx) * (1 - fy)),
        (1, 0, fx * (1 - fy)),
        (0, 1, (1 - fx) * fy),
        (1, 1, fx * fy),
    ):
        xi, yi = np.clip(x0 + dx, 0, size - 1), np.clip(y0 + dy, 0, size - 1)
        np.add.at(kernel, (yi, xi), (weights * w).astype(np.float32))
    return kernel / kernel.sum()


def motion_blur(image: np.ndarray, radius: float, sigma: float, angle_deg: float) -> np.ndarray:
    """Blur along a line of ``radius`` pixels at ``angle_deg`` (0 = to the right)."""
    _check_image(image)
    kernel = motion_kernel(radius, sigma, angle_deg)
    return cv2.filter2D(image, -1, kernel, borderType=cv2.BORDER_REFLECT)


def _zoom(image: np.ndarray, factor: float) -> np.ndarray:
    h, w = image.shape[:2]
    matrix = cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), 0.0, factor)
    return cv2.warpAffine(
        image, matrix, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT
    )


def zoom_blur(image: np.ndarray, max_zoom: float) -> np.ndarray:
    """Average of the image zoomed about its centre by factors from 1 to ``max_zoom``."""
    _check_image(image)
    if max_zoom <= 1.0:
        return image.copy()
    h, w = image.shape[:2]
    # Enough copies that neighbouring ones differ by about a pixel at the border.
    copies = max(2, (max_zoom - 1.0) * max(h, w) / 2.0)
    k = max(1, int(math.ceil(math.log2(copies))))
    step = max_zoom ** (1.0 / (2**k - 1))
    acc = image.astype(np.float32)
    for j in range(k):
        acc = 0.5 * (acc + _zoom(acc, step ** (2**j)))
    return _to_uint8(acc)


def plasma_fractal(size: int, rng: np.random.Generator, decay: float = 2.0) -> np.ndarray:
    """A ``(n, n)`` diamond-square plasma fractal in [0, 1], ``n`` the power of 2 >= size."""
    n = 1 << max(1, int(math.ceil(math.log2(max(size, 2)))))
    grid = np.zeros((n, n), np.float64)
    step, wibble = n, 100.0
    while step >= 2:
        half = step // 2
        corners = grid[0:n:step, 0:n:step]
        ring = corners + np.roll(corners, -1, 0) + np.roll(corners, -1, 1)
        ring += np.roll(np.roll(corners, -1, 0), -1, 1)
        grid[half:n:step, half:n:step] = ring / 4 + wibble * rng.uniform(-1, 1, corners.shape)
        centres = grid[half:n:step, half:n:step]
        # Diamond points on the corners' rows (between two corners, two centres) ...
        row = corners + np.roll(corners, -1, 1) + centres + np.roll(centres, 1, 0)
        grid[0:n:step, half:n:step] = row / 4 + wibble * rng.uniform(-1, 1, corners.shape)
        # ... and on the corners' columns.
        col = corners + np.roll(corners, -1, 0) + centres + np.roll(centres, 1, 1)
        grid[half:n:step, 0:n:step] = col / 4 + wibble * rng.uniform(-1, 1, corners.shape)
        step, wibble = half, wibble / decay
    grid -= grid.min()
    return grid / max(grid.max(), 1e-12)


def fog(image: np.ndarray, strength: float, rng: np.random.Generator) -> np.ndarray:
    """Add ``strength`` times a plasma fractal, then rescale so that nothing ends brighter
    than the brightest input pixel (ImageNet-C's fog)."""
    _check_image(image)
    h, w = image.shape[:2]
    x = image.astype(np.float32) / 255.0
    peak = float(x.max())
    x += strength * plasma_fractal(max(h, w), rng)[:h, :w, None].astype(np.float32)
    return _to_uint8(x * (peak / (peak + strength)) * 255.0)


def glass_blur(
    image: np.ndarray, sigma: float, max_shift: int, iterations: int, rng: np.random.Generator
) -> np.ndarray:
    """Frosted glass: blur, move each pixel to a random spot within ``max_shift``, blur."""
    _check_image(image)
    h, w = image.shape[:2]
    out = gaussian_blur(image, sigma)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    for _ in range(iterations):
        dx = rng.integers(-max_shift, max_shift + 1, (h, w)).astype(np.float32)
        dy = rng.integers(-max_shift, max_shift + 1, (h, w)).astype(np.float32)
        out = cv2.remap(
            out, xs + dx, ys + dy, interpolation=cv2.INTER_NEAREST, borderMode=cv2.BORDER_REFLECT
        )
    return gaussian_blur(out, sigma)


def corrupt(
    image: np.ndarray, family: str, level: int, rng: np.random.Generator
) -> tuple[np.ndarray, dict]:
    """Apply ``family`` at ``level`` (the tables' 256-px values scaled to this image).

    Returns the corrupted image and the parameters used (pixels of this image).
    """
    # The level table belongs to the noise shift (noise.py), which imports this module.
    from vlascope_gym.perturb import noise

    _check_image(image)
    if family not in noise.NOISE_FAMILIES:
        raise ValueError(f"unknown noise family {family!r}; expected one of {noise.NOISE_FAMILIES}")
    p = noise.NOISE_LEVELS[level]
    scale = image.shape[1] / noise.NOISE_REFERENCE_WIDTH

    def px(value: float, floor: float) -> float:
        # Scaled down to a small image, the mildest blurs would round to no change at all;
        # a floor of about a pixel keeps every level visible.
        return max(value * scale, floor)

    if family == "motion_blur":
        angle = float(rng.uniform(-noise.MOTION_ANGLE_DEG, noise.MOTION_ANGLE_DEG))
        radius, sigma = px(p.motion_radius, 2.0), px(p.motion_sigma, 1.0)
        params = {"radius_px": radius, "sigma_px": sigma, "angle_deg": angle}
        return motion_blur(image, radius, sigma, angle), params
    if family == "gaussian_blur":
        sigma = px(p.gaussian_sigma, 0.7)
        return gaussian_blur(image, sigma), {"sigma_px": sigma}
    if family == "zoom_blur":
        return zoom_blur(image, p.zoom_max), {"max_zoom": p.zoom_max}
    if family == "fog":
        return fog(image, p.fog_strength, rng), {"strength": p.fog_strength}
    sigma, shift = px(p.glass_sigma, 0.5), max(1, round(p.glass_shift * scale))
    params = {"sigma_px": sigma, "max_shift_px": shift, "iterations": p.glass_iterations}
    return glass_blur(image, sigma, shift, p.glass_iterations, rng), params
