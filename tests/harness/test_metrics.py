"""Image scores against hand-computed values and independent implementations."""

from __future__ import annotations

import numpy as np
import pytest
from skimage.metrics import structural_similarity

from rwarp.harness.metrics import error_map, flip, psnr, ssim, temporal_flicker


def random_image(seed: int, shape: tuple[int, int] = (48, 64)) -> np.ndarray:
    return np.random.default_rng(seed).random((*shape, 3)).astype(np.float32)


def test_psnr_of_a_constant_offset() -> None:
    a = np.full((8, 8, 3), 0.5, np.float32)
    assert psnr(a, a + 0.1) == pytest.approx(20.0)  # MSE 0.01
    assert psnr(a, a) == float("inf")
    mask = np.zeros((8, 8), bool)
    assert np.isnan(psnr(a, a + 0.1, mask))
    mask[2, 3] = True
    b = a.copy()
    b[2, 3] += 0.01
    b[0, 0] += 0.5  # outside the mask
    assert psnr(a, b, mask) == pytest.approx(40.0)


def test_psnr_clips_to_the_displayed_range() -> None:
    a = np.full((4, 4, 3), 1.0, np.float32)
    assert psnr(a, a + 3.0) == float("inf")  # both show as white


def test_ssim_matches_scikit_image() -> None:
    a = random_image(1)
    b = np.clip(a + np.random.default_rng(2).normal(0, 0.1, a.shape), 0, 1).astype(np.float32)
    expected = structural_similarity(
        a,
        b,
        gaussian_weights=True,
        sigma=1.5,
        use_sample_covariance=False,
        data_range=1.0,
        channel_axis=-1,
    )
    assert ssim(a, b) == pytest.approx(expected, abs=2e-3)  # borders are handled alike
    assert ssim(a, a) == pytest.approx(1.0)


def test_flip_is_zero_for_equal_images_and_grows_with_noise() -> None:
    a = random_image(3)
    rng = np.random.default_rng(4)
    small = np.clip(a + rng.normal(0, 0.02, a.shape), 0, 1)
    large = np.clip(a + rng.normal(0, 0.2, a.shape), 0, 1)
    assert flip(a, a) == pytest.approx(0.0, abs=1e-6)
    assert 0.0 < flip(a, small) < flip(a, large) <= 1.0


def test_temporal_flicker_sees_changing_errors_only() -> None:
    truth = 0.5 * random_image(5)  # no clipping at white
    steady = error_map(truth + 0.05, truth)
    assert temporal_flicker(steady, steady) == 0.0
    wobble = error_map(truth + 0.15, truth)
    assert temporal_flicker(steady, wobble) == pytest.approx(0.1, abs=1e-3)
