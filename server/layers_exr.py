"""A layer set as one multi-layer OpenEXR file (``rwarp render --exr``), for image tools:
tev, Blender and Nuke show each layer by name and open the final image first.

Channels (float32, ZIP-compressed, which every OpenEXR reader decodes): ``R``, ``G``, ``B``
are ``final``; ``<layer>.R/G/B`` the colour layers, ``<layer>.X/Y/Z`` the vector layers;
``reflectivity``, ``object_id`` (-1 on background, exact in float32 below 2^24) and the masks
``background`` and ``reflection_escaped`` (0 or 1) one channel each. Header attributes:
``rwarp_view`` and ``rwarp_proj`` (4x4 doubles, the matrices of ``rwarp.common.camera``; the eye is
read off the view) and ``rwarp_smooth_normals``. ``docs/layers.md`` describes the layers.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from rwarp.common.extras import require
from rwarp.common.layers import (
    COLOR_LAYERS,
    ID_LAYERS,
    MASK_LAYERS,
    SCALAR_LAYERS,
    VECTOR_LAYERS,
    LayerSet,
)


def exr_channels(layers: LayerSet) -> dict[str, NDArray[np.float32]]:
    """The channels ``save_exr`` writes, by name."""
    channels = {c: layers.final[..., i] for i, c in enumerate("RGB")}
    for name in COLOR_LAYERS:
        channels |= {f"{name}.{c}": getattr(layers, name)[..., i] for i, c in enumerate("RGB")}
    for name in VECTOR_LAYERS:
        channels |= {f"{name}.{c}": getattr(layers, name)[..., i] for i, c in enumerate("XYZ")}
    for name in SCALAR_LAYERS + ID_LAYERS + MASK_LAYERS:
        channels[name] = getattr(layers, name)
    return {name: np.ascontiguousarray(plane, np.float32) for name, plane in channels.items()}


def save_exr(path: Path, layers: LayerSet) -> None:
    """Write ``layers`` to ``path``; ``MissingExtraError`` without ``rwarp[exr]``."""
    require("exr", "writing layers.exr")
    import OpenEXR

    header = {
        "compression": OpenEXR.ZIP_COMPRESSION,
        "type": OpenEXR.scanlineimage,
        "rwarp_view": np.ascontiguousarray(layers.view, np.float64),
        "rwarp_proj": np.ascontiguousarray(layers.proj, np.float64),
        "rwarp_smooth_normals": layers.smooth_normals,
    }
    with OpenEXR.File(header, exr_channels(layers)) as exr_file:
        exr_file.write(str(path))
