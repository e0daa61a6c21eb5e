"""One uploaded reference on the GPU (``ReferenceTextures``): the textures of
``shaders/reference.glsl`` with the decoded reflected points, reused while the size stays."""

from __future__ import annotations

import moderngl
import numpy as np
from numpy.typing import NDArray

from rwarp.client.warp_upload import UploadArrays
from rwarp.common.packed_frame import PackedFrame

# Texture units of the reference (reference.glsl) and their texture formats.
TEXTURE_UNITS = {
    "ref_geometry": 0,
    "ref_colors": 1,
    "ref_shading": 2,
    "ref_reflectivity": 3,
    "ref_hits": 4,
}
HITS_IMAGE_UNIT = 0


class ReferenceTextures:
    """The textures of one reference frame; ``frame`` is the frame they hold."""

    def __init__(self, ctx: moderngl.Context) -> None:
        self.ctx = ctx
        self.frame: PackedFrame | None = None
        self.textures: dict[str, moderngl.Texture] = {}
        self._hits_fbo: moderngl.Framebuffer | None = None

    def write(self, frame: PackedFrame, arrays: UploadArrays) -> None:
        """Hold ``frame``: its words written, its hits cleared and bound for warp_unpack
        (whose dispatch decodes them)."""
        size = (frame.width, frame.height)
        self._write("ref_geometry", size, 4, "u4", arrays.geometry)
        self._write("ref_colors", size, 2, "u4", arrays.colors)
        if arrays.shading is not None:
            self._write("ref_shading", size, 1, "u4", arrays.shading)
        table = arrays.reflectivity
        self._write("ref_reflectivity", (len(table), 1), 1, "f4", table)
        self.frame = frame
        hits = self.textures.get("ref_hits")
        if hits is None or hits.size != size:
            if hits is not None:
                hits.release()
            hits = self.textures["ref_hits"] = self.ctx.texture(size, 4, dtype="f4")
            hits.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self.use()
        # Non-reflective texels keep the clear value (a framebuffer clear is a fill, far
        # cheaper than storing them one by one).
        if self._hits_fbo is None or self._hits_fbo.size != size:
            if self._hits_fbo is not None:
                self._hits_fbo.release()
            self._hits_fbo = self.ctx.framebuffer(color_attachments=[hits])
        self._hits_fbo.clear(0.0, 0.0, 0.0, -1.0)
        hits.bind_to_image(HITS_IMAGE_UNIT, read=False, write=True)

    def use(self) -> None:
        """Bind the textures to their units."""
        for name, unit in TEXTURE_UNITS.items():
            if name in self.textures:
                self.textures[name].use(unit)

    def _write(
        self,
        name: str,
        size: tuple[int, int],
        components: int,
        dtype: str,
        data: NDArray[np.generic],
    ) -> None:
        texture = self.textures.get(name)
        if texture is None or texture.size != size:
            if texture is not None:
                texture.release()
            texture = self.ctx.texture(size, components, dtype=dtype)
            texture.filter = (moderngl.NEAREST, moderngl.NEAREST)  # integer textures need it
            self.textures[name] = texture
        texture.write(np.ascontiguousarray(data))

    def release(self) -> None:
        for resource in [*self.textures.values(), self._hits_fbo]:
            if resource is not None:
                resource.release()
        self.textures, self._hits_fbo, self.frame = {}, None, None
