"""Independent numpy reference for the geometry of the client warp (DESIGN.md section 3).

Points are homogeneous: ``w = 1`` for a position, ``w = 0`` for a direction (a point at
infinity, as background pixels and escaped reflections are stored). Display pixels follow
``rwarp.common.camera``: a point lands in the pixel ``floor`` of its continuous (row, col)
coordinates, whose centres sit at +0.5. Everything is float64.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rwarp.common.camera import Camera, FloatArray, normalize
from rwarp.common.layers import LayerSet

Array = NDArray[np.float64]
IndexArray = NDArray[np.int64]
NO_INDEX = -1


@dataclass
class HomogeneousPoints:
    """One (optional) point per reference pixel, flattened in row-major pixel order."""

    xyz: Array  # (N, 3)
    w: Array  # (N,) 1 for a position, 0 for a direction
    valid: NDArray[np.bool_]  # (N,) False where the pixel has no such point


@dataclass
class Projection:
    """Where homogeneous points land in a display image."""

    row: Array  # (N,) continuous image coordinates, pixel centres at +0.5
    col: Array
    depth: Array  # (N,) clip-space w: distance along the viewing axis (positions only)
    visible: NDArray[np.bool_]  # (N,) in front of the camera and inside the image

    def pixels(self, width: int) -> IndexArray:
        """Flat display pixel index of each visible point, ``NO_INDEX`` elsewhere."""
        row = np.floor(np.where(self.visible, self.row, 0.0)).astype(np.int64)
        col = np.floor(np.where(self.visible, self.col, 0.0)).astype(np.int64)
        return np.where(self.visible, row * width + col, NO_INDEX)


def project(
    points: FloatArray, w: FloatArray | float, view: FloatArray, proj: FloatArray
) -> FloatArray:
    """Clip-space coordinates (..., 4) of homogeneous world points ``(points, w)``."""
    w_array = np.broadcast_to(np.asarray(w, dtype=np.float64), points.shape[:-1])
    homogeneous = np.concatenate([points, w_array[..., None]], axis=-1)
    return homogeneous @ (proj @ view).T


def clip_to_pixel(clip: FloatArray, width: int, height: int) -> FloatArray:
    """Continuous (row, col) image coordinates of clip-space points; pixel centres are at +0.5."""
    ndc = clip[..., :2] / clip[..., 3:4]
    col = (ndc[..., 0] + 1.0) * 0.5 * width
    row = (1.0 - ndc[..., 1]) * 0.5 * height
    return np.stack([row, col], axis=-1)


def reflect(incident: Array, normal: Array) -> Array:
    """GLSL ``reflect``: ``i - 2 (n . i) n`` along the last axis, ``n`` unit length."""
    return incident - 2.0 * np.sum(normal * incident, axis=-1, keepdims=True) * normal


def virtual_image(surface: Array, hit: Array, normal: Array) -> Array:
    """``z = x - normalize(reflect(x - p, n)) |x - p|``: the reflected hit ``p`` seen at ``x``.

    For a planar mirror this is ``p`` mirrored through the mirror plane.
    """
    to_hit = surface - hit
    length = np.linalg.norm(to_hit, axis=-1, keepdims=True)
    return surface - normalize(reflect(to_hit, normal)) * length


def virtual_direction(direction: Array, normal: Array) -> Array:
    """The virtual image of a reflected hit at infinity along ``direction``: a direction."""
    return reflect(direction, normal)


def mirror_through_plane(points: Array, plane_point: Array, plane_normal: Array) -> Array:
    """Analytic mirror image of points through the plane ``(y - q) . n = 0``."""
    unit = plane_normal / np.linalg.norm(plane_normal)
    distance = (points - plane_point) @ unit
    return points - 2.0 * distance[..., None] * unit


def diffuse_points(layers: LayerSet) -> HomogeneousPoints:
    """The primary hits of the reference, directions where the pixel shows background."""
    xyz = layers.diffuse_position.reshape(-1, 3).astype(np.float64)
    w = np.where(layers.background.ravel(), 0.0, 1.0)
    return HomogeneousPoints(xyz, w, np.ones(xyz.shape[0], bool))


def virtual_points(layers: LayerSet) -> HomogeneousPoints:
    """The virtual image of every reflective reference pixel's reflected hit."""
    surface = layers.diffuse_position.reshape(-1, 3).astype(np.float64)
    hit = layers.reflected_position.reshape(-1, 3).astype(np.float64)
    normal = normalize(layers.reflection_normal.reshape(-1, 3).astype(np.float64))
    escaped = layers.reflection_escaped.ravel()
    xyz = np.where(
        escaped[:, None], virtual_direction(hit, normal), virtual_image(surface, hit, normal)
    )
    valid = (layers.reflectivity.ravel() > 0.0) & ~layers.background.ravel()
    return HomogeneousPoints(xyz, np.where(escaped, 0.0, 1.0), valid)


def project_to_display(
    points: HomogeneousPoints, camera: Camera, width: int, height: int
) -> Projection:
    """Project points with the display camera; positions must lie beyond the near plane."""
    clip = project(points.xyz, points.w, camera.view(), camera.proj(width / height))
    in_front = np.where(points.w == 0.0, clip[:, 3] > 0.0, clip[:, 3] > camera.near)
    safe = np.where(in_front[:, None], clip, 1.0)
    row, col = np.moveaxis(clip_to_pixel(safe, width, height), -1, 0)
    inside = (row >= 0.0) & (row < height) & (col >= 0.0) & (col < width)
    visible = points.valid & in_front & inside
    return Projection(row, col, clip[:, 3], visible)


def forward_warp(
    points: HomogeneousPoints, projection: Projection, width: int, height: int
) -> IndexArray:
    """Nearest-pixel z-buffer: the reference index that wins each display pixel, (H, W).

    Each visible point lands in the one pixel containing its projection. Nearest depth wins;
    points at infinity lose to every position; ties go to the lowest reference index.
    ``NO_INDEX`` where no point lands.
    """
    pixels = projection.pixels(width)
    source = np.flatnonzero(pixels != NO_INDEX)
    key = np.where(points.w[source] == 0.0, np.inf, projection.depth[source])
    order = source[np.lexsort((source, key))]  # by depth, then by index
    targets, first = np.unique(pixels[order], return_index=True)
    winners = np.full(width * height, NO_INDEX, np.int64)
    winners[targets] = order[first]
    return winners.reshape(height, width)
