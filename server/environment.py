"""Equirectangular environment maps: direction mapping, the reference sampler, the sky.

These numpy functions define the environment lookup exactly; the GLSL raytracer is tested
against ``sample_equirect``. All formulas are repeated in ``docs/scenes.md``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from rwarp.common.camera import normalize

FloatArray = NDArray[np.float64]

# The procedural sky's palette and sun. The sun sits where the default ``Light`` comes from
# (``-normalize((-0.4, -1.0, -0.3))``) so that shading and sky agree.
SUN_DIRECTION = normalize(np.array([0.4, 1.0, 0.3]))
SKY_HORIZON = np.array([0.80, 0.85, 0.92])
SKY_ZENITH = np.array([0.18, 0.36, 0.78])
CLOUD_COLOR = np.array([0.96, 0.96, 0.98])
SUN_COLOR = np.array([1.0, 0.85, 0.6])
GROUND_HORIZON = np.array([0.42, 0.38, 0.33])
GROUND_NADIR = np.array([0.14, 0.12, 0.10])


def direction_to_uv(directions: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Texture coordinates of directions (..., 3); they are normalised first.

    ``u = atan2(d.x, d.z) / (2 pi) + 0.5`` in [0, 1] and ``v = acos(clamp(d.y, -1, 1)) / pi``
    in [0, 1]; ``v = 0`` is straight up (the top row), ``u = 0.5`` is the +Z direction.
    """
    unit = normalize(np.asarray(directions, dtype=np.float64))
    u = np.arctan2(unit[..., 0], unit[..., 2]) / (2.0 * np.pi) + 0.5
    v = np.arccos(np.clip(unit[..., 1], -1.0, 1.0)) / np.pi
    return u, v


def uv_to_direction(u: FloatArray, v: FloatArray) -> FloatArray:
    """Unit directions (..., 3) for texture coordinates: the inverse of ``direction_to_uv``.

    With ``phi = (u - 0.5) 2 pi`` and ``theta = v pi``:
    ``d = (sin theta sin phi, cos theta, sin theta cos phi)``.
    """
    u_array, v_array = np.broadcast_arrays(np.asarray(u, np.float64), np.asarray(v, np.float64))
    phi = (u_array - 0.5) * 2.0 * np.pi
    theta = v_array * np.pi
    sin_theta = np.sin(theta)
    return np.stack([sin_theta * np.sin(phi), np.cos(theta), sin_theta * np.cos(phi)], axis=-1)


def texel_directions(width: int, height: int) -> FloatArray:
    """Directions (height, width, 3) through the texel centres ``u = (j + 0.5) / W``,
    ``v = (i + 0.5) / H`` of an equirectangular image."""
    u = (np.arange(width) + 0.5) / width
    v = (np.arange(height) + 0.5) / height
    return uv_to_direction(u[None, :], v[:, None])


def sample_equirect(image: NDArray[np.floating], directions: FloatArray) -> FloatArray:
    """Bilinear look-up of an (H, W, C) equirectangular image along directions (..., 3).

    The reference definition, float64 throughout:

    1. ``(u, v) = direction_to_uv(d)``.
    2. ``x = u * W - 0.5`` and ``y = v * H - 0.5`` (texel centres sit at integers).
    3. ``x0 = floor(x)``, ``fx = x - x0``; ``y0 = floor(y)``, ``fy = y - y0``.
    4. Columns wrap: ``c0 = x0 mod W``, ``c1 = (x0 + 1) mod W``.
       Rows clamp: ``r0 = clamp(y0, 0, H - 1)``, ``r1 = clamp(y0 + 1, 0, H - 1)``.
    5. ``top = (1 - fx) I[r0, c0] + fx I[r0, c1]``,
       ``bottom = (1 - fx) I[r1, c0] + fx I[r1, c1]``,
       result ``= (1 - fy) top + fy bottom``.

    Returns float64 (..., C).
    """
    height, width = image.shape[:2]
    u, v = direction_to_uv(directions)
    x = u * width - 0.5
    y = v * height - 0.5
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = (x - x0)[..., None]
    fy = (y - y0)[..., None]
    col0 = np.mod(x0.astype(np.int64), width)
    col1 = np.mod(col0 + 1, width)
    row0 = np.clip(y0.astype(np.int64), 0, height - 1)
    row1 = np.clip(y0.astype(np.int64) + 1, 0, height - 1)
    texels = np.asarray(image, dtype=np.float64)
    top = (1.0 - fx) * texels[row0, col0] + fx * texels[row0, col1]
    bottom = (1.0 - fx) * texels[row1, col0] + fx * texels[row1, col1]
    result: FloatArray = (1.0 - fy) * top + fy * bottom
    return result


def sky_radiance(directions: FloatArray) -> FloatArray:
    """The procedural sky as a smooth function of direction: linear RGB (..., 3) in [0, 1.5].

    With ``d`` normalised, ``y = d.y`` and ``smoothstep(a, b, t)`` the usual cubic
    (``s = clamp((t - a) / (b - a), 0, 1)``, ``s * s * (3 - 2 s)``):

    * sky (above the horizon): ``mix(SKY_HORIZON, SKY_ZENITH, 1 - (1 - max(y, 0))^3)``, then
      clouds ``mix(sky, CLOUD_COLOR, 0.45 c^2 smoothstep(0.03, 0.3, y))`` with the banded
      field ``c = (0.5 + 0.5 sin(9 d.x + 4 d.y) sin(7 d.z - 3 d.y + 1.3))``, then the sun
      ``+ SUN_COLOR (0.5 exp((s - 1) / 0.002) + 0.15 exp((s - 1) / 0.05))`` where
      ``s = d . SUN_DIRECTION``;
    * ground (below): ``mix(GROUND_HORIZON, GROUND_NADIR, 1 - (1 - max(-y, 0))^2)`` times
      ``1 + 0.25 sin(13 d.x) sin(13 d.z)`` (faint tiles);
    * result: ``mix(ground, sky, smoothstep(-0.05, 0.05, y))``.

    ``mix(a, b, t) = a + t (b - a)``. The constants are this module's ``SKY_*``, ``CLOUD_*``,
    ``SUN_*`` and ``GROUND_*`` values.
    """
    unit = normalize(np.asarray(directions, dtype=np.float64))
    x, y, z = unit[..., 0:1], unit[..., 1:2], unit[..., 2:3]
    above = np.maximum(y, 0.0)
    below = np.maximum(-y, 0.0)

    sky = _mix(SKY_HORIZON, SKY_ZENITH, 1.0 - (1.0 - above) ** 3)
    bands = 0.5 + 0.5 * np.sin(9.0 * x + 4.0 * y) * np.sin(7.0 * z - 3.0 * y + 1.3)
    sky = _mix(sky, CLOUD_COLOR, 0.45 * bands**2 * _smoothstep(0.03, 0.3, y))
    sun_cosine = unit @ SUN_DIRECTION
    glow = 0.5 * np.exp((sun_cosine - 1.0) / 0.002) + 0.15 * np.exp((sun_cosine - 1.0) / 0.05)
    sky = sky + SUN_COLOR * glow[..., None]

    ground = _mix(GROUND_HORIZON, GROUND_NADIR, 1.0 - (1.0 - below) ** 2)
    ground = ground * (1.0 + 0.25 * np.sin(13.0 * x) * np.sin(13.0 * z))

    result: FloatArray = _mix(ground, sky, _smoothstep(-0.05, 0.05, y))
    return result


def procedural_sky(width: int = 512, height: int = 256) -> NDArray[np.float32]:
    """``sky_radiance`` evaluated at the texel centres of a (height, width) image, float32."""
    if width < 1 or height < 1:
        raise ValueError(f"sky size must be positive, got {width}x{height}")
    return sky_radiance(texel_directions(width, height)).astype(np.float32)


def _mix(start: FloatArray, end: FloatArray, weight: FloatArray) -> FloatArray:
    result: FloatArray = start + weight * (end - start)
    return result


def _smoothstep(edge0: float, edge1: float, value: FloatArray) -> FloatArray:
    s = np.clip((value - edge0) / (edge1 - edge0), 0.0, 1.0)
    result: FloatArray = s * s * (3.0 - 2.0 * s)
    return result
