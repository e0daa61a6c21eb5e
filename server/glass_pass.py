"""The glass pass of the raytrace (``shaders/glass.glsl``, docs/scenes.md "Glass").

In a scene with glass the main pass writes the opaque composite of every pixel and lists the
glass pixels in a buffer of their own (a count, then their indices); the glass pass is a
dispatch over that list alone, so that its workgroups hold glass pixels only (llvmpipe runs a
workgroup's lanes together: a few glass pixels among others held up their whole group).
"""

from __future__ import annotations

import moderngl

from rwarp.common.gl import GLCalls, listed_groups


def glass_list(ctx: moderngl.Context, width: int, height: int) -> moderngl.Buffer:
    """A list buffer for a frame of ``width`` x ``height`` pixels (every one could be glass)."""
    return ctx.buffer(reserve=4 * (width * height + 1))


def clear(listed: moderngl.Buffer) -> None:
    """No glass pixel listed yet (before the main pass)."""
    listed.write(bytes(4))


def run_glass_pass(
    calls: GLCalls, program: moderngl.ComputeShader, listed: moderngl.Buffer, group_size: int
) -> None:
    """Dispatch ``program`` (camera uniforms set) over the pixels the main pass listed."""
    groups = listed_groups(listed, group_size)
    if groups is not None:
        calls.dispatch(program, groups)
        calls.finish()
