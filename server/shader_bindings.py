"""The storage-buffer bindings of the raytracer's programs (raytrace.glsl, pack_layers.glsl),
set here only and compiled into the shaders as ``NAME_BINDING`` defines (``binding_defines``):
the scene's buffers from 0, then the per-pixel vec4 output buffers (``FRAME_BUFFERS``) in
order from ``FRAME_BINDING``. The smoother's come from ``rwarp.server.smoothing``, the warp's from
``rwarp.client.warp``.
"""

from __future__ import annotations

from rwarp.server.float_layers import FRAME_BUFFERS

SCENE_BUFFERS = ("nodes", "triangle_positions", "triangle_normals")
FRAME_BINDING = len(SCENE_BUFFERS)
# Float buffers the packed split (smoothing) path still needs: what the smoother and the
# reflection pass read.
SCRATCH_BUFFERS = ("position_t", "normal_id", "reflection_normal")
PLANES_BINDING = FRAME_BINDING  # raytrace.glsl's packed words, in color_k's place
# pack_layers.glsl reads every float buffer but the final colour and writes the words there.
PACK_PLANES_BINDING = FRAME_BINDING + FRAME_BUFFERS.index("final")
# Scenes with glass: the list of glass pixels the glass pass works through (count first).
GLASS_PIXELS_BINDING = FRAME_BINDING + len(FRAME_BUFFERS)
# Touches every storage binding a render uses (in a branch never taken), so dispatching it
# makes the driver drop the buffers bound there before.
BINDINGS_IN_USE = GLASS_PIXELS_BINDING + 1
EMPTY_PROGRAM = (
    "#version 430\nlayout(local_size_x = 1) in;\n"
    + "".join(
        f"layout(std430, binding = {b}) buffer B{b} {{ uint w{b}[]; }};\n"
        for b in range(BINDINGS_IN_USE)
    )
    + "void main() {\n    if (gl_GlobalInvocationID.x > 1000000u) {\n"
    + "".join(f"        w{b}[0] = 0u;\n" for b in range(BINDINGS_IN_USE))
    + "    }\n}\n"
)
assert FRAME_BINDING + len(FRAME_BUFFERS) <= BINDINGS_IN_USE
assert GLASS_PIXELS_BINDING < BINDINGS_IN_USE


def binding_defines() -> dict[str, int]:
    """``NAME_BINDING`` of every storage buffer of raytrace.glsl and pack_layers.glsl."""
    defines = {f"{name.upper()}_BINDING": index for index, name in enumerate(SCENE_BUFFERS)}
    for index, name in enumerate(FRAME_BUFFERS, start=FRAME_BINDING):
        defines[f"{name.upper()}_BINDING"] = index
    defines["PLANES_BINDING"] = PLANES_BINDING
    defines["PACK_PLANES_BINDING"] = PACK_PLANES_BINDING
    defines["GLASS_PIXELS_BINDING"] = GLASS_PIXELS_BINDING
    return defines
