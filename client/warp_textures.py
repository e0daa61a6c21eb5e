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
    "ref_glass": 5,  # scenes with glass only, as those below
    "ref_glass_table": 6,
    "ref_exits": 7,
    "ref_ends": 8,
    "ref_exit_normals": 9,
    "ref_seen_ends": 10,
}
HITS_IMAGE_UNIT = 0
EXITS_IMAGE_UNIT = 1
ENDS_IMAGE_UNIT = 2
EXIT_NORMALS_IMAGE_UNIT = 3
SEEN_ENDS_IMAGE_UNIT = 4
# Float textures warp_unpack fills (the texels it leaves keep (0, 0, 0, -1)), with their units.
DECODED_IMAGES = {
    "ref_hits": HITS_IMAGE_UNIT,
    "ref_exits": EXITS_IMAGE_UNIT,
    "ref_ends": ENDS_IMAGE_UNIT,
    "ref_exit_normals": EXIT_NORMALS_IMAGE_UNIT,
    "ref_seen_ends": SEEN_ENDS_IMAGE_UNIT,
}


class ReferenceTextures:
    """The textures of one reference frame; ``frame`` is the frame they hold."""

    def __init__(self, ctx: moderngl.Context) -> None:
        self.ctx = ctx
        self.frame: PackedFrame | None = None
        self.textures: dict[str, moderngl.Texture] = {}
        self._fbos: dict[str, moderngl.Framebuffer] = {}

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
        decoded = ["ref_hits"]
        if arrays.glass is not None and arrays.glass_table is not None:
            self._write("ref_glass", size, 4, "u4", arrays.glass)
            glass_table = arrays.glass_table
            self._write("ref_glass_table", (len(glass_table), 1), 4, "f4", glass_table)
            decoded += ["ref_exits", "ref_ends", "ref_exit_normals", "ref_seen_ends"]
        self.frame = frame
        self.use()
        for name in decoded:
            self._decoded_image(name, size)

    def _decoded_image(self, name: str, size: tuple[int, int]) -> None:
        """A float texture of ``DECODED_IMAGES`` cleared and bound for warp_unpack to write."""
        image = self.textures.get(name)
        if image is None or image.size != size:
            if image is not None:
                image.release()
            image = self.textures[name] = self.ctx.texture(size, 4, dtype="f4")
            image.filter = (moderngl.NEAREST, moderngl.NEAREST)
            image.use(TEXTURE_UNITS[name])
        # Texels warp_unpack skips keep the clear value (a framebuffer clear is a fill, far
        # cheaper than storing them one by one).
        fbo = self._fbos.get(name)
        if fbo is None or fbo.size != size:
            if fbo is not None:
                fbo.release()
            fbo = self._fbos[name] = self.ctx.framebuffer(color_attachments=[image])
        fbo.clear(0.0, 0.0, 0.0, -1.0)
        image.bind_to_image(DECODED_IMAGES[name], read=False, write=True)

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
        resources: list[moderngl.Texture | moderngl.Framebuffer] = [*self.textures.values()]
        for resource in [*resources, *self._fbos.values()]:
            resource.release()
        self.textures, self._fbos, self.frame = {}, {}, None
