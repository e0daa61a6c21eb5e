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
# Float textures warp_unpack and warp_unpack_glass fill (the texels they leave keep (0, 0, 0,
# -1)), with their units.
DECODED_IMAGES = {
    "ref_hits": HITS_IMAGE_UNIT,
    "ref_exits": EXITS_IMAGE_UNIT,
    "ref_ends": ENDS_IMAGE_UNIT,
    "ref_exit_normals": EXIT_NORMALS_IMAGE_UNIT,
    "ref_seen_ends": SEEN_ENDS_IMAGE_UNIT,
}
GLASS_IMAGES = ("ref_exits", "ref_ends", "ref_exit_normals", "ref_seen_ends")


class ReferenceTextures:
    """The textures of one reference frame; ``frame`` is the frame they hold."""

    def __init__(self, ctx: moderngl.Context) -> None:
        self.ctx = ctx
        self.frame: PackedFrame | None = None
        self.textures: dict[str, moderngl.Texture] = {}
        self._fbos: dict[str, moderngl.Framebuffer] = {}
        # The texels of the glass images that hold a decoded path (a count, then texel
        # indices; warp_unpack.glsl lists them): the next glass frame resets those to the
        # clear value (warp_unpack_glass.glsl, FORGET_LISTED) instead of clearing the images,
        # four fills of 16 bytes a texel (10 ms of a 32 ms upload at 720p on llvmpipe).
        self.glass_texels: moderngl.Buffer | None = None

    def write(self, frame: PackedFrame, arrays: UploadArrays) -> None:
        """Hold ``frame``: its words written, its hits cleared and bound for warp_unpack
        (whose dispatch decodes them); the glass images cleared only when made."""
        size = (frame.width, frame.height)
        self._write("ref_geometry", size, 4, "u4", arrays.geometry)
        self._write("ref_colors", size, 2, "u4", arrays.colors)
        if arrays.shading is not None:
            self._write("ref_shading", size, 1, "u4", arrays.shading)
        table = arrays.reflectivity
        self._write("ref_reflectivity", (len(table), 1), 1, "f4", table)
        glass, glass_table = arrays.glass, arrays.glass_table
        if glass is not None and glass_table is not None:
            self._write("ref_glass", size, 4, "u4", glass)
            self._write("ref_glass_table", (len(glass_table), 1), 4, "f4", glass_table)
        self.frame = frame
        self.use()
        self._decoded_image("ref_hits", size, clear=True)
        if glass is not None and glass_table is not None:
            made = [self._decoded_image(name, size, clear=False) for name in GLASS_IMAGES]
            if any(made):  # made together, cleared: no texel of an older frame to reset
                if self.glass_texels is not None:
                    self.glass_texels.release()
                self.glass_texels = self.ctx.buffer(reserve=4 * (1 + size[0] * size[1]))
                self.glass_texels.write(bytes(4))  # none to reset

    def _decoded_image(self, name: str, size: tuple[int, int], clear: bool) -> bool:
        """Bind a float texture of ``DECODED_IMAGES`` for warp_unpack to write, cleared when
        ``clear`` or made (whether it was made)."""
        image = self.textures.get(name)
        made = image is None or image.size != size
        if image is None or made:
            if image is not None:
                image.release()
            image = self.textures[name] = self.ctx.texture(size, 4, dtype="f4")
            image.filter = (moderngl.NEAREST, moderngl.NEAREST)
            image.use(TEXTURE_UNITS[name])
        image.bind_to_image(DECODED_IMAGES[name], read=False, write=True)
        if not (clear or made):
            return False
        # Texels warp_unpack skips keep the clear value (a framebuffer clear is a fill, far
        # cheaper than storing them one by one).
        fbo = self._fbos.get(name)
        if fbo is None or fbo.size != size:
            if fbo is not None:
                fbo.release()
            fbo = self._fbos[name] = self.ctx.framebuffer(color_attachments=[image])
        fbo.clear(0.0, 0.0, 0.0, -1.0)
        return made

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
        lists = [self.glass_texels] if self.glass_texels is not None else []
        for resource in [*resources, *self._fbos.values(), *lists]:
            resource.release()
        self.textures, self._fbos, self.frame, self.glass_texels = {}, {}, None, None
