"""The five image corruptions: shapes, determinism, severity growing with the level."""

from __future__ import annotations

import numpy as np
import pytest

from vlascope_gym.perturb.corruptions import (
    corrupt,
    fog,
    gaussian_blur,
    motion_blur,
    motion_kernel,
    plasma_fractal,
    zoom_blur,
)
from vlascope_gym.perturb.levels import LEVELS, NOISE_FAMILIES


@pytest.fixture(scope="module")
def image():
    """A structured test picture: stripes, a disc and a gradient (blur has edges to act on),
    at the level tables' reference width, so their pixel values apply unscaled."""
    h = w = 256
    y, x = np.mgrid[0:h, 0:w]
    img = np.zeros((h, w, 3), np.uint8)
    img[..., 0] = np.where((x // 12) % 2, 220, 30)
    img[..., 1] = np.where((x - 128) ** 2 + (y - 128) ** 2 < 50**2, 250, 10)
    img[..., 2] = (255 * y / h).astype(np.uint8)
    return img


@pytest.mark.parametrize("family", NOISE_FAMILIES)
def test_severity_grows_with_the_level(image, family):
    change = []
    for level in LEVELS:
        out, params = corrupt(image, family, level, np.random.default_rng(0))
        assert out.shape == image.shape and out.dtype == np.uint8
        assert params
        change.append(np.abs(out.astype(float) - image).mean())
    assert change[0] > 0.5
    assert change[-1] > change[0] * 1.3, change


@pytest.mark.parametrize("family", NOISE_FAMILIES)
def test_same_generator_same_image(image, family):
    a, _ = corrupt(image, family, 3, np.random.default_rng(7))
    b, _ = corrupt(image, family, 3, np.random.default_rng(7))
    assert np.array_equal(a, b)


def test_random_families_differ_with_the_generator(image):
    for family in ("fog", "glass_blur", "motion_blur"):
        a, _ = corrupt(image, family, 3, np.random.default_rng(1))
        b, _ = corrupt(image, family, 3, np.random.default_rng(2))
        assert not np.array_equal(a, b), family


def test_pixel_parameters_scale_with_the_width(image):
    _, p256 = corrupt(image, "gaussian_blur", 5, np.random.default_rng(0))
    _, p128 = corrupt(image[::2, ::2].copy(), "gaussian_blur", 5, np.random.default_rng(0))
    assert p256["sigma_px"] == pytest.approx(10.0)
    assert p128["sigma_px"] == pytest.approx(5.0)
    # On a tiny image the mildest blur keeps a floor, so it still changes the picture.
    _, p32 = corrupt(image[::8, ::8].copy(), "gaussian_blur", 1, np.random.default_rng(0))
    assert p32["sigma_px"] == pytest.approx(0.7)


def test_motion_kernel_runs_along_its_angle():
    k = motion_kernel(6, 3, 0.0)
    assert k.sum() == pytest.approx(1.0)
    r = k.shape[0] // 2
    assert k[r, r:].sum() > 0.99  # all weight on the centre row, to the right
    k90 = motion_kernel(6, 3, 90.0)
    assert k90[: r + 1, r].sum() > 0.99  # straight up (image rows grow downwards)


def test_motion_blur_smears_along_the_direction():
    img = np.zeros((41, 41, 3), np.uint8)
    img[20, 20] = 255
    out = motion_blur(img, 8, 4, 0.0)
    assert out[20, 12:21, 0].min() > 0  # the point spreads along its row ...
    assert out[10, :, 0].max() == 0  # ... and not across it


def test_identity_limits(image):
    assert np.array_equal(zoom_blur(image, 1.0), image)
    assert np.array_equal(gaussian_blur(image, 0), image)


def test_zoom_blur_keeps_the_centre_and_blurs_the_border(image):
    out = zoom_blur(image, 1.5)
    centre = np.abs(out[120:136, 120:136].astype(int) - image[120:136, 120:136]).mean()
    border = np.abs(out[:, :16].astype(int) - image[:, :16]).mean()
    assert border > 4 * centre


def test_fog_brightens_nothing_past_the_peak_and_lowers_contrast(image):
    out = fog(image, 2.0, np.random.default_rng(0))
    assert int(out.max()) <= int(image.max()) + 1
    assert out.astype(float).std() < 0.6 * image.astype(float).std()


def test_plasma_fractal():
    p = plasma_fractal(100, np.random.default_rng(0))
    assert p.shape == (128, 128)
    assert p.min() == 0.0 and p.max() == 1.0
    # Smooth at the finest scale: neighbours are far closer than random pixels.
    assert np.abs(np.diff(p, axis=1)).mean() < 0.2 * np.abs(p - p.mean()).mean() * 2


def test_bad_input():
    with pytest.raises(ValueError, match="uint8"):
        corrupt(np.zeros((8, 8, 3), np.float32), "fog", 1, np.random.default_rng(0))
    with pytest.raises(ValueError, match="motion_blur"):
        corrupt(np.zeros((8, 8, 3), np.uint8), "snow", 1, np.random.default_rng(0))
