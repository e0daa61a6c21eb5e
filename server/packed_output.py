"""The packed output of a raytrace (``Raytracer.render_packed``): the uniforms of
``shaders/packing.glsl`` for a codec's quantisation, the per-size buffers the programs write
the words into, and reading the planes back."""

from __future__ import annotations

import moderngl
import numpy as np
from numpy.typing import NDArray

from rwarp.common.packed_frame import Quantisation
from rwarp.server.glass_pass import glass_list
from rwarp.server.shader_bindings import SCRATCH_BUFFERS


def quantisation_uniforms(q: Quantisation) -> dict[str, object]:
    """The uniforms of shaders/packing.glsl for a codec's quantisation."""
    return {
        "normal_top": float((1 << q.normal_bits) - 1),
        "color_top": float((1 << q.color_bits) - 1),
        "depth_step": float(q.depth_step or 0.0),
        "distance_step": float(q.distance_step or 0.0),
        "depth_mantissa": q.depth_mantissa,
        "distance_mantissa": q.distance_mantissa,
    }


class PackedBuffers:
    """The buffers of packed frames of one size: the planes (``planes`` words per pixel), the
    glass list in scenes with glass, and, once a frame is smoothed, the float scratch buffers
    the smoother and the reflection pass read. Made again when the size changes."""

    def __init__(self, ctx: moderngl.Context, planes: int, glass: bool) -> None:
        self.ctx, self.planes, self.glass = ctx, planes, glass
        self.buffers: dict[str, moderngl.Buffer] = {}
        self.size = (0, 0)

    def get(self, width: int, height: int, smoothed: bool) -> dict[str, moderngl.Buffer]:
        if self.size != (width, height):
            self.release()
            self.buffers = {"planes": self.ctx.buffer(reserve=4 * self.planes * width * height)}
            if self.glass:
                self.buffers["glass_pixels"] = glass_list(self.ctx, width, height)
            self.size = (width, height)
        if smoothed and "position_t" not in self.buffers:
            for name in SCRATCH_BUFFERS:
                self.buffers[name] = self.ctx.buffer(reserve=16 * width * height)
        return self.buffers

    def read(self, indices: list[int], out: NDArray[np.uint32]) -> None:
        """Planes ``indices`` into ``out[index]`` ((planes, H, W) host memory)."""
        for index in indices:
            plane = out[index]
            self.buffers["planes"].read_into(plane, size=plane.nbytes, offset=index * plane.nbytes)

    def release(self) -> None:
        for buffer in self.buffers.values():
            buffer.release()
        self.buffers, self.size = {}, (0, 0)
