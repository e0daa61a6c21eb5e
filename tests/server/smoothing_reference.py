"""Numpy reference of the normal smoothing shaders (``rwarp.server.smoothing``).

The same float32 operations in the same order as ``shaders/smooth_*.glsl``, so the GPU
output matches to float rounding. Slow (a 1280x720 ``aware`` frame takes seconds): for
tests and for checking a new GPU driver, not for rendering.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import NDArray

from rwarp.server.smoothing import (
    LINK_DOWN,
    LINK_LEFT,
    LINK_RIGHT,
    LINK_UP,
    ROW_DOWN,
    ROW_UP,
    ROW_VALID,
    THESIS_BACKGROUND,
    THESIS_EQUAL,
    THESIS_PERPENDICULAR_DOT,
    THESIS_PERPENDICULAR_WEIGHT,
    THESIS_REPEATED,
    THESIS_STEPS,
    VALID,
    AwareSettings,
    BoolArray,
    Float32Array,
    IntArray,
    check_mode,
)

__all__ = ["smooth_normals_numpy"]

DEFAULT_SETTINGS = AwareSettings()


def smooth_normals_numpy(
    mode: str,
    normal: np.ndarray,
    object_id: np.ndarray,
    depth: np.ndarray,
    aware: AwareSettings = DEFAULT_SETTINGS,
    stride: int = 1,
) -> tuple[Float32Array, BoolArray]:
    """Numpy reference of the same algorithms: returns (smoothed (H,W,3) float32, modified
    mask (H,W) bool). ``depth`` is the distance along the primary ray, -1 on background.

    ``stride`` (``aware``): each of the ``stride**2`` interleaved pixel grids is smoothed as an
    image of its own, with ``depth_step`` scaled by ``stride``, and the grids interleaved back
    (the definition the shaders implement with strided index arithmetic)."""
    check_mode(mode)
    normal32 = np.asarray(normal, dtype=np.float32)
    ids = np.asarray(object_id, dtype=np.int32)
    depth32 = np.asarray(depth, dtype=np.float32)
    if normal32.ndim != 3 or normal32.shape[2] != 3:
        raise ValueError(f"normal must have shape (H, W, 3), got {normal32.shape}")
    if ids.shape != normal32.shape[:2] or depth32.shape != normal32.shape[:2]:
        raise ValueError("object_id and depth must have shape (H, W) like normal")
    if mode == "off":
        return normal32.copy(), np.zeros(ids.shape, dtype=np.bool_)
    if mode == "thesis":
        return _thesis_numpy(normal32)
    if stride == 1:
        return _aware_numpy(normal32, ids, depth32, aware)
    grid = dataclasses.replace(aware, depth_step=aware.depth_step * stride)
    smoothed = np.zeros_like(normal32)
    modified = np.zeros(ids.shape, dtype=np.bool_)
    for row in range(min(stride, ids.shape[0])):
        for col in range(min(stride, ids.shape[1])):
            at = (slice(row, None, stride), slice(col, None, stride))
            smoothed[at], modified[at] = _aware_numpy(normal32[at], ids[at], depth32[at], grid)
    return smoothed, modified


def _shifted(array: NDArray[np.generic], rows: int, cols: int, fill: float) -> np.ndarray:
    """``array[i + rows, j + cols]`` where that is inside the image, else ``fill``."""
    height, width = array.shape[:2]
    out = np.full_like(array, fill)
    if abs(rows) < height and abs(cols) < width:
        target = out[max(0, -rows) : height - max(0, rows), max(0, -cols) : width - max(0, cols)]
        target[...] = array[
            max(0, rows) : height + min(0, rows), max(0, cols) : width + min(0, cols)
        ]
    return out


def _clamped(array: Float32Array, rows: int, cols: int) -> Float32Array:
    """``array[i + rows, j + cols]`` with clamp-to-edge addressing."""
    height, width = array.shape[:2]
    row_index = np.clip(np.arange(height) + rows, 0, height - 1)
    col_index = np.clip(np.arange(width) + cols, 0, width - 1)
    clamped: Float32Array = array[row_index[:, None], col_index[None, :]]
    return clamped


def _dot(a: Float32Array, b: Float32Array) -> Float32Array:
    dots: Float32Array = np.sum(a * b, axis=-1, dtype=np.float32)
    return dots


def _length(v: Float32Array) -> Float32Array:
    return np.sqrt(_dot(v, v))


def _normalized(v: Float32Array) -> Float32Array:
    length = _length(v)[..., None]
    return np.where(length > 0, v / np.where(length > 0, length, 1), 0).astype(np.float32)


def _thesis_numpy(normal: Float32Array) -> tuple[Float32Array, BoolArray]:
    axes = ((1, 0), (-1, 0), (0, 1), (0, -1))  # +row, -row, +col, -col
    background = _length(normal) < THESIS_BACKGROUND
    accumulated = _normalized(normal)
    previous = [_normalized(_clamped(normal, rows, cols)) for rows, cols in axes]
    has_equal = np.zeros(background.shape, dtype=np.bool_)
    for first in previous:
        has_equal |= _length(accumulated - first) <= THESIS_EQUAL
    for step in range(1, THESIS_STEPS + 1):
        samples = [_clamped(normal, rows * step, cols * step) for rows, cols in axes]
        weights = [
            _thesis_weight(sample, before, accumulated)[..., None]
            for sample, before in zip(samples, previous, strict=True)
        ]
        previous = samples
        # As in the thesis: the +col weight scales the -col sample and vice versa.
        accumulated = (
            accumulated
            + samples[0] * weights[0]
            + samples[1] * weights[1]
            + samples[3] * weights[2]
            + samples[2] * weights[3]
        )
    modified = ~background & ~has_equal
    smoothed = np.where(modified[..., None], _normalized(accumulated), normal)
    smoothed[background] = 0.0
    return smoothed.astype(np.float32), modified


def _thesis_weight(
    sample: Float32Array, previous: Float32Array, accumulated: Float32Array
) -> Float32Array:
    weight = np.ones(sample.shape[:2], dtype=np.float32)
    weight[_length(sample) < THESIS_BACKGROUND] = 0.0
    weight[_length(previous - sample) < THESIS_REPEATED] = 0.0
    weight[_dot(accumulated, sample) <= THESIS_PERPENDICULAR_DOT] = THESIS_PERPENDICULAR_WEIGHT
    return weight


def _aware_numpy(
    normal: Float32Array, ids: IntArray, depth: Float32Array, settings: AwareSettings
) -> tuple[Float32Array, BoolArray]:
    weights = settings.weights()
    taps = _prepare_numpy(normal, ids, depth, np.float32(settings.depth_step))
    rows = _walk_numpy(taps, taps[..., :3], (0, 1), (LINK_LEFT, LINK_RIGHT), weights)
    row_flags = ROW_VALID | np.where(_has(taps, LINK_UP), ROW_UP, 0)
    row_flags |= np.where(_has(taps, LINK_DOWN), ROW_DOWN, 0)
    rows[..., 3] += np.float32(4) * row_flags.astype(np.float32)
    rows[~_has(taps, VALID)] = 0.0
    window = _walk_numpy(rows, normal, (1, 0), (ROW_UP, ROW_DOWN), weights)
    valid = _has(rows, ROW_VALID)
    start, full = np.float32(settings.roughness_start), np.float32(settings.roughness_full)
    ramp = np.clip((window[..., 3] - start) / (full - start), 0, 1).astype(np.float32)
    blend = (ramp * ramp * (3 - 2 * ramp))[..., None]
    modified = valid & (blend[..., 0] > 0)
    mixed = normal * (1 - blend) + _normalized(window[..., :3]) * blend
    smoothed = np.where(modified[..., None], _normalized(mixed), normal)
    smoothed[~valid] = 0.0
    return smoothed.astype(np.float32), modified


def _flags(image: Float32Array) -> IntArray:
    flags: IntArray = np.floor(image[..., 3] * np.float32(0.25)).astype(np.int32)
    return flags


def _has(image: Float32Array, flag: int) -> BoolArray:
    return np.asarray((_flags(image) & flag) != 0)


def _roughness(image: Float32Array) -> Float32Array:
    """The roughness stored under the flags in w."""
    return image[..., 3] - np.float32(4) * _flags(image).astype(np.float32)


def _prepare_numpy(
    normal: Float32Array, ids: IntArray, depth: Float32Array, depth_step: np.float32
) -> Float32Array:
    """Pass 1: (normal, roughness + 4 * flags), 0 on background."""
    valid = (ids >= 0) & (depth > 0)
    offsets = {LINK_LEFT: (0, -1), LINK_RIGHT: (0, 1), LINK_UP: (-1, 0), LINK_DOWN: (1, 0)}
    links = {}
    for flag, (rows, cols) in offsets.items():
        other_depth = _shifted(depth, rows, cols, -1.0)
        close = np.abs(other_depth - depth) <= depth_step * np.minimum(depth, other_depth)
        faces = _dot(normal, _shifted(normal, rows, cols, 0.0)) > 0
        same = _shifted(ids, rows, cols, -1) == ids
        links[flag] = valid & same & (other_depth > 0) & close & faces
    neighbour_sum = np.zeros_like(normal)
    for first, second in ((LINK_LEFT, LINK_RIGHT), (LINK_UP, LINK_DOWN)):
        pair = _shifted(normal, *offsets[first], 0.0) + _shifted(normal, *offsets[second], 0.0)
        both = (links[first] & links[second])[..., None]
        neighbour_sum = np.where(both, neighbour_sum + pair, neighbour_sum)
    has_sum = _dot(neighbour_sum, neighbour_sum) > 0
    roughness = np.where(has_sum, _length(normal - _normalized(neighbour_sum)), 0)
    flags = VALID | np.bitwise_or.reduce([np.where(links[f], f, 0) for f in offsets])
    encoded = roughness.astype(np.float32) + np.float32(4) * flags.astype(np.float32)
    taps = np.concatenate([normal, encoded[..., None]], axis=-1)
    taps[~valid] = 0.0
    return taps.astype(np.float32)


def _walk_numpy(
    image: Float32Array,
    facing: Float32Array,
    axis: tuple[int, int],
    links: tuple[int, int],
    weights: Float32Array,
) -> Float32Array:
    """Passes 2 and 3: (weighted normal sum, weighted mean roughness) over the walk along
    ``axis``; ``links`` = (flag a tap needs on the +axis walk, on the -axis walk)."""
    sums = np.concatenate([image[..., :3], _roughness(image)[..., None]], axis=-1) * weights[0]
    weight_sum = np.full(image.shape[:2], weights[0])
    for sign, needed in ((-1, links[1]), (1, links[0])):
        alive = np.ones(image.shape[:2], dtype=np.bool_)
        for distance in range(1, len(weights)):
            tap = _shifted(image, sign * distance * axis[0], sign * distance * axis[1], 0.0)
            alive &= _has(tap, needed)
            weight = np.where(alive & (_dot(facing, tap[..., :3]) > 0), weights[distance], 0)
            weight = weight.astype(np.float32)
            sums[..., :3] += weight[..., None] * tap[..., :3]
            sums[..., 3] += weight * _roughness(tap)
            weight_sum += weight
    sums[..., 3] /= weight_sum
    result: Float32Array = sums.astype(np.float32)
    return result
