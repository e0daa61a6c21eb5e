"""The float layers of a traced frame (``rwarp render``, ground truth), read back from the
raytracer's vec4 storage buffers (their order: ``FRAME_BUFFERS``)."""

from __future__ import annotations

import moderngl
import numpy as np
from numpy.typing import NDArray

from rwarp.common.layers import LayerSet

FRAME_BUFFERS = (
    "color_k",
    "position_t",
    "normal_id",
    "reflection_normal",
    "reflected_color",
    "reflected_position",
    "final",
)


def read_layers(
    buffers: dict[str, moderngl.Buffer],
    out: NDArray[np.float32],
    smoothed: bool,
    view: NDArray[np.float64],
    proj: NDArray[np.float64],
    eye: NDArray[np.float64],
) -> LayerSet:
    """The float layers of a traced frame, as views into ``out`` (the host copies of the vec4
    buffers, ``Raytracer.allocate_host_frame``): no per-layer copies."""
    arrays: dict[str, NDArray[np.float32]] = dict(zip(FRAME_BUFFERS, out, strict=True))
    for name in FRAME_BUFFERS:
        if name != "reflection_normal" or smoothed:
            buffers[name].read_into(arrays[name])
    color_k, position_t, normal_id = arrays["color_k"], arrays["position_t"], arrays["normal_id"]
    reflected_color = arrays["reflected_color"]
    mirror = arrays["reflection_normal"] if smoothed else normal_id
    return LayerSet(
        diffuse_color=color_k[..., :3],
        diffuse_position=position_t[..., :3],
        normal=normal_id[..., :3],
        reflection_normal=mirror[..., :3],
        reflected_color=reflected_color[..., :3],
        reflected_position=arrays["reflected_position"][..., :3],
        reflectivity=color_k[..., 3],
        object_id=normal_id[..., 3].astype(np.int32),
        background=position_t[..., 3] < 0.0,
        reflection_escaped=reflected_color[..., 3] > 0.5,
        final=arrays["final"][..., :3],
        view=view,
        proj=proj,
        eye=np.array(eye, np.float64),
    )
