"""Equirectangular mapping, the reference bilinear sampler and the procedural sky."""

from __future__ import annotations

import numpy as np
import pytest

from rwarp.server.environment import (
    SUN_DIRECTION,
    direction_to_uv,
    procedural_sky,
    sample_equirect,
    sky_radiance,
    texel_directions,
    uv_to_direction,
)

AXES = [
    ((0.0, 0.0, 1.0), 0.5, 0.5),
    ((1.0, 0.0, 0.0), 0.75, 0.5),
    ((0.0, 0.0, -1.0), 1.0, 0.5),
    ((-1.0, 0.0, 0.0), 0.25, 0.5),
    ((0.0, 1.0, 0.0), 0.5, 0.0),
    ((0.0, -1.0, 0.0), 0.5, 1.0),
]


@pytest.mark.parametrize(("direction", "u", "v"), AXES)
def test_direction_to_uv_on_axes(direction: tuple[float, float, float], u: float, v: float) -> None:
    got_u, got_v = direction_to_uv(np.array(direction))
    assert got_u == pytest.approx(u)
    assert got_v == pytest.approx(v)


def test_direction_to_uv_normalises_and_clamps() -> None:
    u, v = direction_to_uv(np.array([[0.0, 5.0, 0.0], [3.0, 0.0, 3.0]]))
    np.testing.assert_allclose(v, [0.0, 0.5])
    np.testing.assert_allclose(u, [0.5, 0.625])


def test_uv_to_direction_inverts_direction_to_uv() -> None:
    directions = texel_directions(16, 8)
    np.testing.assert_allclose(np.linalg.norm(directions, axis=-1), 1.0)
    u, v = direction_to_uv(directions)
    np.testing.assert_allclose(u, np.broadcast_to((np.arange(16) + 0.5) / 16, (8, 16)))
    np.testing.assert_allclose(v, np.broadcast_to(((np.arange(8) + 0.5) / 8)[:, None], (8, 16)))
    np.testing.assert_allclose(uv_to_direction(u, v), directions, atol=1e-12)


def tiny_image() -> np.ndarray:
    """A 2 x 4 single-channel image with distinct texel values ``10 * row + column``."""
    return np.array([[0.0, 1.0, 2.0, 3.0], [10.0, 11.0, 12.0, 13.0]])[..., None]


def direction_at(u: float, v: float) -> np.ndarray:
    return uv_to_direction(np.array(u), np.array(v))


def test_sampling_at_a_texel_centre_returns_the_texel() -> None:
    image = tiny_image()
    # Texel (row 1, column 2) has its centre at u = 2.5 / 4, v = 1.5 / 2.
    assert sample_equirect(image, direction_at(2.5 / 4, 1.5 / 2))[0] == pytest.approx(12.0)


def test_sampling_between_centres_is_bilinear() -> None:
    image = tiny_image()
    # x = u W - 0.5 = 1.25, y = v H - 0.5 = 0.5: a quarter from column 1 to 2, half-way down.
    u, v = (1.25 + 0.5) / 4, (0.5 + 0.5) / 2
    expected = 0.5 * (0.75 * 1.0 + 0.25 * 2.0) + 0.5 * (0.75 * 11.0 + 0.25 * 12.0)
    assert sample_equirect(image, direction_at(u, v))[0] == pytest.approx(expected)


def test_sampling_wraps_across_the_seam() -> None:
    image = tiny_image()
    # x = 3.5 lies half-way between the last column (3) and the first (0), on the top row.
    u, v = 4.0 / 4, 0.5 / 2
    assert sample_equirect(image, direction_at(u, v))[0] == pytest.approx(0.5 * 3.0 + 0.5 * 0.0)
    # x = -0.25 lies between column 3 (weight 0.25) and column 0 (weight 0.75).
    u = 0.25 / 4
    assert sample_equirect(image, direction_at(u, v))[0] == pytest.approx(0.25 * 3.0)


def test_sampling_clamps_at_the_poles() -> None:
    image = tiny_image()
    north = sample_equirect(image, np.array([0.0, 1.0, 0.0]))[0]
    south = sample_equirect(image, np.array([0.0, -1.0, 0.0]))[0]
    # The poles have u = 0.5 -> x = 1.5, between columns 1 and 2 of the clamped edge row.
    assert north == pytest.approx(1.5)
    assert south == pytest.approx(11.5)


def test_sampling_keeps_leading_shape_and_channels() -> None:
    image = np.random.default_rng(3).random((8, 16, 3)).astype(np.float32)
    directions = texel_directions(16, 8)
    sampled = sample_equirect(image, directions)
    assert sampled.shape == (8, 16, 3)
    assert sampled.dtype == np.float64
    np.testing.assert_allclose(sampled, image, rtol=1e-6)


def test_procedural_sky_shape_range_and_determinism() -> None:
    sky = procedural_sky()
    assert sky.shape == (256, 512, 3)
    assert sky.dtype == np.float32
    assert sky.min() >= 0.0
    assert sky.max() <= 1.5
    np.testing.assert_array_equal(sky, procedural_sky())


def test_procedural_sky_is_its_function_at_texel_centres() -> None:
    np.testing.assert_allclose(
        procedural_sky(32, 16), sky_radiance(texel_directions(32, 16)), rtol=1e-6
    )


def test_sky_is_blue_above_and_dark_below() -> None:
    zenith = sky_radiance(np.array([0.0, 1.0, 0.0]))
    nadir = sky_radiance(np.array([0.0, -1.0, 0.0]))
    assert zenith[2] > zenith[0]
    assert nadir.sum() < 0.5 * zenith.sum()


def test_sun_is_the_brightest_direction() -> None:
    sky = procedural_sky(256, 128)
    brightest = np.unravel_index(np.argmax(sky.sum(axis=-1)), sky.shape[:2])
    direction = texel_directions(256, 128)[brightest]
    assert direction @ SUN_DIRECTION > 0.999


def test_sky_has_structure_but_no_jumps() -> None:
    """Reflections must show structure, yet the sky is smooth: small steps between texels."""
    sky = procedural_sky(512, 256).astype(np.float64)
    horizontal_steps = np.abs(np.diff(sky, axis=1, append=sky[:, :1])).max()
    vertical_steps = np.abs(np.diff(sky, axis=0)).max()
    assert max(horizontal_steps, vertical_steps) < 0.2
    upper = sky[20:100].sum(axis=-1)
    assert upper.std() > 0.03
