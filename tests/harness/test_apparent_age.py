"""ApparentAge: how old a shown image looks, found among past ground truths."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rwarp.harness.scoring import ApparentAge

HZ = 60.0


def truth(frame: int, width: int = 64, height: int = 36) -> np.ndarray:
    """A pattern that slides one pixel per display frame, as a panning view would."""
    cols, rows = np.meshgrid(np.arange(width) + frame, np.arange(height))
    image = np.stack(
        [0.5 + 0.5 * np.sin(cols / 3.0 + rows / 5.0), (cols % 7) / 7.0, rows / height], axis=-1
    )
    return image.astype(np.float32)


def filled(frames: range, window_s: float = 0.5) -> ApparentAge:
    age = ApparentAge(HZ, 64, 36, window_s)
    for frame in frames:
        age.add_truth(frame, truth(frame))
    return age


def test_an_image_shown_late_looks_as_old_as_the_frame_it_shows() -> None:
    age = filled(range(30))
    everything = np.ones((36, 64), bool)
    for lag in (0, 1, 5, 12):
        assert age.age_ms(29, truth(29 - lag), everything) == pytest.approx(1e3 * lag / HZ)


def test_noise_does_not_change_the_best_match() -> None:
    age = filled(range(30))
    rng = np.random.default_rng(1)
    noisy = truth(22) + rng.normal(0, 0.05, (36, 64, 3)).astype(np.float32)
    assert age.age_ms(29, noisy, np.ones((36, 64), bool)) == pytest.approx(1e3 * 7 / HZ)


def test_ties_go_to_the_newest_frame() -> None:
    age = ApparentAge(HZ, 64, 36)
    still = truth(0)
    for frame in range(10):
        age.add_truth(frame, still)  # a camera at rest: every truth is the same image
    assert age.age_ms(9, still, np.ones((36, 64), bool)) == 0.0


def test_only_defined_pixels_count() -> None:
    age = filled(range(30))
    shown = truth(25)
    defined = np.ones((36, 64), bool)
    defined[:, 40:] = False
    shown[:, 40:] = 0.0  # undefined pixels: whatever the warp left there
    assert age.age_ms(29, shown, defined) == pytest.approx(1e3 * 4 / HZ)
    assert math.isnan(age.age_ms(29, shown, np.zeros((36, 64), bool)))


def test_the_window_bounds_the_age_and_the_truths_are_copied() -> None:
    age = filled(range(60), window_s=0.1)  # 6 frames back at 60 Hz
    assert len(age.truths) == 7
    older = age.age_ms(59, truth(20), np.ones((36, 64), bool))
    assert older <= 1e3 * 6 / HZ
    reused = truth(0)
    age.add_truth(60, reused)
    reused[:] = 0.0  # the caller reuses its array: the stored truth must not change
    assert age.age_ms(60, truth(0), np.ones((36, 64), bool)) == 0.0
    assert math.isnan(ApparentAge(HZ, 64, 36).age_ms(0, truth(0), np.ones((36, 64), bool)))


def test_large_images_are_compared_on_a_subsample() -> None:
    assert ApparentAge(HZ, 1280, 720).step == 4
    assert ApparentAge(HZ, 320, 180).step == 1
