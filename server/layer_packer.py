"""Float layers already in memory (a ``LayerSet``, e.g. from ``layers.npz``) -> the words of a
``PackedFrame``, on the GPU with the raytracer's own packing functions
(``shaders/pack_layers.glsl``), so that ``rwarp warp`` shows a stored reference exactly as a
client would receive it from the server.
"""

from __future__ import annotations

import moderngl
import numpy as np
from numpy.typing import NDArray

from rwarp.common.gl import compute_program, gl_calls
from rwarp.common.layers import LayerSet
from rwarp.common.packed_frame import (
    PLANE_NAMES,
    QUANTISATION,
    PackedFrame,
    Quantisation,
    word_defines,
)
from rwarp.server.packed_output import quantisation_uniforms
from rwarp.server.raytracer import LOCAL_SIZE, SHADER_DIR
from rwarp.server.shader_bindings import FRAME_BINDING, PACK_PLANES_BINDING, binding_defines


def reflectivity_table(layers: LayerSet) -> NDArray[np.float32]:
    """k per object id; ``ValueError`` unless every object has a single reflectivity (the
    packed format keeps reflectivity per object, as the scene's materials do)."""
    surface = ~layers.background
    ids = layers.object_id[surface]
    table = np.zeros(max(1, int(ids.max(initial=-1)) + 1), np.float32)
    table[ids] = layers.reflectivity[surface]
    if not np.array_equal(table[ids], layers.reflectivity[surface]):
        raise ValueError("reflectivity must be one value per object id")
    return table


def pack_layers(
    ctx: moderngl.Context, layers: LayerSet, codec: str | Quantisation = "lossless"
) -> PackedFrame:
    """The packed frame of ``layers`` (``ValueError`` if its reflectivity varies within an
    object)."""
    quantisation = QUANTISATION[codec] if isinstance(codec, str) else codec
    table = reflectivity_table(layers)
    smoothed = layers.smooth_normals != "off" and not np.array_equal(
        layers.reflection_normal, layers.normal
    )
    program = compute_program(
        ctx,
        SHADER_DIR,
        "pack_layers",
        {
            "LOCAL_X": LOCAL_SIZE[0],
            "LOCAL_Y": LOCAL_SIZE[1],
            **binding_defines(),
            **word_defines(),
            **({"SMOOTHED": 1} if smoothed else {}),
        },
    )
    surface = (~layers.background).astype(np.float32)
    sources: tuple[tuple[NDArray[np.float32], NDArray[np.generic] | float], ...] = (
        (layers.diffuse_color, layers.reflectivity),
        (layers.diffuse_position, np.where(surface > 0, 1.0, -1.0)),
        (layers.normal, layers.object_id.astype(np.float32)),
        (layers.reflection_normal, 0.0),
        (layers.reflected_color, layers.reflection_escaped.astype(np.float32)),
        (layers.reflected_position, 0.0),
    )
    buffers: list[moderngl.Buffer] = []
    for binding, (xyz, w) in enumerate(sources, start=FRAME_BINDING):
        data = np.empty((layers.height, layers.width, 4), np.float32)
        data[..., :3] = xyz
        data[..., 3] = w
        buffer = ctx.buffer(data)
        buffer.bind_to_storage_buffer(binding)
        buffers.append(buffer)
    pixels = layers.width * layers.height
    planes_buffer = ctx.buffer(reserve=4 * len(PLANE_NAMES) * pixels)
    planes_buffer.bind_to_storage_buffer(PACK_PLANES_BINDING)
    uniforms: dict[str, object] = {
        "image_size": (layers.width, layers.height),
        "eye": tuple(float(v) for v in layers.eye),
        **quantisation_uniforms(quantisation),
    }
    for name, value in uniforms.items():
        member = program.get(name, None)
        if isinstance(member, moderngl.Uniform):
            member.value = value
    calls = gl_calls(ctx)
    calls.dispatch(program, (-(-layers.width // LOCAL_SIZE[0]), -(-layers.height // LOCAL_SIZE[1])))
    out = np.empty((len(PLANE_NAMES), layers.height, layers.width), np.uint32)
    calls.read_into(planes_buffer, out)
    for buffer in (*buffers, planes_buffer):
        buffer.release()
    program.release()
    names = [name for name in PLANE_NAMES if smoothed or name != "reflection_normal"]
    return PackedFrame(
        layers.width,
        layers.height,
        {name: out[PLANE_NAMES.index(name)] for name in names},
        table,
        quantisation,
        view=layers.view,
        proj=layers.proj,
        smooth_normals=layers.smooth_normals,
    )
