"""Scenes and GPU runs for the smoothing tests: walls with bumps, a floor, analytic spheres,
and ``NormalSmoother`` runs on their layers."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from rwarp.server.smoothing import NormalSmoother

Array = NDArray[np.float32]
Scene = tuple[Array, NDArray[np.int32], Array]  # normal, object id, depth (-1 = background)

WIDTH, HEIGHT = 160, 90
PIXEL_SIZE_AT_WALL = 2 * 10 * np.tan(np.radians(30)) / HEIGHT  # world units per pixel


# --- scenes ------------------------------------------------------------------------------------


def rays(width: int = WIDTH, height: int = HEIGHT) -> NDArray[np.float64]:
    tan_half = np.tan(np.radians(30.0))
    x = ((np.arange(width) + 0.5) / width * 2 - 1) * tan_half * width / height
    y = (1 - (np.arange(height) + 0.5) / height * 2) * tan_half
    d = np.stack(np.broadcast_arrays(x[None, :], y[:, None], -1.0), axis=-1)
    unit: NDArray[np.float64] = d / np.linalg.norm(d, axis=-1, keepdims=True)
    return unit


def bump_normals(
    p: NDArray[np.float64], axes: tuple[int, int], up: int, slope: float, wavelength_px: float = 4
) -> Array:
    """Normals of the height field h = a sin(k u) sin(k v) with slope a k; the wavelength is
    given in pixels of the wall."""
    k = 2 * np.pi / (wavelength_px * PIXEL_SIZE_AT_WALL)
    u, v = p[..., axes[0]], p[..., axes[1]]
    normal = np.zeros_like(p)
    normal[..., axes[0]] = -slope * np.cos(k * u) * np.sin(k * v)
    normal[..., axes[1]] = -slope * np.sin(k * u) * np.cos(k * v)
    normal[..., up] = 1.0
    unit: Array = (normal / np.linalg.norm(normal, axis=-1, keepdims=True)).astype(np.float32)
    return unit


def wall_scene(
    bump_slope: float = 0.0,
    sphere: bool = False,
    wavelength_px: float = 4,
    sphere_radius: float = 1.5,
) -> Scene:
    d = rays()
    depth = -10.0 / d[..., 2]
    normal = bump_normals(d * depth[..., None], (0, 1), 2, bump_slope, wavelength_px)
    ids = np.zeros(depth.shape, dtype=np.int32)
    if sphere:
        add_sphere(d, normal, ids, depth, centre=(0.0, 0.0, -6.0), radius=sphere_radius)
    return normal, ids, depth.astype(np.float32)


def floor_scene() -> Scene:
    """A bumpy floor with a sphere on it; the upper half of the image is background."""
    d = rays()
    hit = d[..., 1] < -1e-6
    depth = np.where(hit, -1.0 / np.where(hit, d[..., 1], -1.0), -1.0)
    normal = np.where(hit[..., None], bump_normals(d * depth[..., None], (0, 2), 1, 0.5), 0.0)
    ids = np.where(hit, 0, -1).astype(np.int32)
    add_sphere(d, normal, ids, depth, centre=(1.0, -0.2, -5.0), radius=0.8)
    return normal.astype(np.float32), ids, depth.astype(np.float32)


def add_sphere(
    d: NDArray[np.float64],
    normal: NDArray[np.floating],
    ids: NDArray[np.int32],
    depth: NDArray[np.float64],
    centre: tuple[float, float, float],
    radius: float,
) -> None:
    c = np.array(centre)
    b = d @ c
    disc = b * b - (c @ c - radius * radius)
    t = b - np.sqrt(np.maximum(disc, 0.0))
    hit = (disc > 0) & (t > 0) & ((depth < 0) | (t < depth))
    normal[hit] = ((d * t[..., None] - c) / radius)[hit]
    ids[hit] = 1
    depth[hit] = t[hit]


def neighbour_angle_deg(normal: Array, ids: NDArray[np.int32]) -> float:
    """Mean angle between horizontally and vertically adjacent normals of one object."""
    angles = []
    for a, b, id_a, id_b in (
        (normal[:, :-1], normal[:, 1:], ids[:, :-1], ids[:, 1:]),
        (normal[:-1], normal[1:], ids[:-1], ids[1:]),
    ):
        same = (id_a == id_b) & (id_a >= 0)
        dots = np.clip(np.sum(a * b, axis=-1, dtype=np.float64), -1, 1)
        angles.append(np.degrees(np.arccos(dots[same])))
    return float(np.concatenate(angles).mean())


def dilate(mask: NDArray[np.bool_], steps: int) -> NDArray[np.bool_]:
    grown = mask.copy()
    for _ in range(steps):
        step = grown.copy()
        step[1:] |= grown[:-1]
        step[:-1] |= grown[1:]
        step[:, 1:] |= grown[:, :-1]
        step[:, :-1] |= grown[:, 1:]
        grown = step
    return grown


# --- GPU helper --------------------------------------------------------------------------------


def run_gpu(smoother: NormalSmoother, mode: str, scene: Scene) -> tuple[Array, NDArray[np.bool_]]:
    """Smooth ``scene`` on the GPU: returns (smoothed normals, modified mask)."""
    return run(smoother, mode, scene, 1)


def run_gpu_strided(
    smoother: NormalSmoother, scene: Scene, stride: int
) -> tuple[Array, NDArray[np.bool_]]:
    """``aware`` smoothing of ``scene`` on the GPU with ``stride``."""
    return run(smoother, "aware", scene, stride)


def run(
    smoother: NormalSmoother, mode: str, scene: Scene, stride: int
) -> tuple[Array, NDArray[np.bool_]]:
    normal, ids, depth = scene
    ctx = smoother.ctx
    height, width = ids.shape
    normal_rgba = np.dstack([normal, ids.astype(np.float32)]).astype(np.float32)
    position_rgba = np.dstack([np.zeros_like(normal), depth]).astype(np.float32)
    normal_buffer = ctx.buffer(normal_rgba.tobytes())
    position_buffer = ctx.buffer(position_rgba.tobytes())
    # NaN, not 0: every output pixel must be written.
    smoothed_buffer = ctx.buffer(np.full((height, width, 4), np.nan, np.float32).tobytes())
    try:
        smoother.run(mode, normal_buffer, position_buffer, smoothed_buffer, width, height, stride)
        ctx.finish()
        assert ctx.error == "GL_NO_ERROR"
        out = np.frombuffer(smoothed_buffer.read(), dtype=np.float32).reshape(height, width, 4)
    finally:
        for buffer in (normal_buffer, position_buffer, smoothed_buffer):
            buffer.release()
    assert set(np.unique(out[..., 3])) <= {0.0, 1.0}
    return out[..., :3].copy(), out[..., 3] == 1.0
