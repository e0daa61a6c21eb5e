"""Turning layers into 8-bit RGB pictures for people to look at (pure numpy, no I/O)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from rwarp.common.layers import LayerSet

Image8 = NDArray[np.uint8]


def color_to_8bit(color: NDArray[np.floating]) -> Image8:
    """The documented final-image rule: ``round(clip(c, 0, 1) * 255)``."""
    return np.asarray(np.round(np.clip(color, 0.0, 1.0) * 255.0), dtype=np.uint8)


def vectors_to_8bit(vectors: NDArray[np.floating]) -> Image8:
    """Unit vectors (normals, directions) as ``0.5 * v + 0.5``."""
    return color_to_8bit(0.5 * np.asarray(vectors) + 0.5)


def positions_to_8bit(positions: NDArray[np.floating], valid: NDArray[np.bool_]) -> Image8:
    """Positions scaled to the bounding box of the valid ones; invalid pixels black."""
    out = np.zeros(positions.shape, np.float64)
    if valid.any():
        low = positions[valid].min(axis=0)
        span = np.maximum(positions[valid].max(axis=0) - low, 1e-9)
        out[valid] = (positions[valid] - low) / span
    return color_to_8bit(out)


def scalar_to_8bit(values: NDArray[np.floating]) -> Image8:
    return np.repeat(color_to_8bit(values)[..., None], 3, axis=-1)


def ids_to_8bit(ids: NDArray[np.integer]) -> Image8:
    """A distinct colour per id (golden-ratio hues); -1 black."""
    hue = (np.asarray(ids, np.float64) * 0.618033988749895) % 1.0
    rgb = np.clip(
        np.abs(((hue[..., None] * 6.0 + np.array([0.0, 4.0, 2.0])) % 6.0) - 3.0) - 1.0, 0, 1
    )
    rgb = 0.25 + 0.75 * rgb
    rgb[np.asarray(ids) < 0] = 0.0
    return color_to_8bit(rgb)


def layer_pictures(layers: LayerSet) -> dict[str, Image8]:
    """One picture per layer, keyed by layer name."""
    surface = ~layers.background
    reflective = layers.reflectivity > 0
    return {
        "final": color_to_8bit(layers.final),
        "diffuse_color": color_to_8bit(layers.diffuse_color),
        "reflected_color": color_to_8bit(layers.reflected_color),
        "diffuse_position": positions_to_8bit(layers.diffuse_position, surface),
        "reflected_position": positions_to_8bit(
            layers.reflected_position, reflective & ~layers.reflection_escaped
        ),
        "normal": vectors_to_8bit(layers.normal),
        "reflection_normal": vectors_to_8bit(layers.reflection_normal),
        "reflectivity": scalar_to_8bit(layers.reflectivity),
        "object_id": ids_to_8bit(layers.object_id),
        "background": scalar_to_8bit(layers.background.astype(np.float32)),
        "reflection_escaped": scalar_to_8bit(layers.reflection_escaped.astype(np.float32)),
    }
