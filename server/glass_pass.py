"""The glass pass of the float composite (``shaders/glass.glsl``, docs/scenes.md "Glass").

In a scene with glass the main pass writes the opaque composite of every pixel and lists the
glass pixels in a buffer of their own (a count, then their indices); the glass pass is a
dispatch over that list alone, so that its workgroups hold glass pixels only (llvmpipe runs a
workgroup's lanes together: a few glass pixels among others held up their whole group).
"""

from __future__ import annotations

import moderngl
import numpy as np

from rwarp.common.gl import GLCalls

MAX_GROUPS = 65535  # workgroups GL promises along each axis of a dispatch


def glass_list(ctx: moderngl.Context, width: int, height: int) -> moderngl.Buffer:
    """A list buffer for a frame of ``width`` x ``height`` pixels (every one could be glass)."""
    return ctx.buffer(reserve=4 * (width * height + 1))


def clear(listed: moderngl.Buffer) -> None:
    """No glass pixel listed yet (before the main pass)."""
    listed.write(bytes(4))


def run_glass_pass(
    calls: GLCalls, program: moderngl.ComputeShader, listed: moderngl.Buffer, group_size: int
) -> None:
    """Dispatch ``program`` (camera uniforms set) over the pixels the main pass listed, in
    rows of at most ``MAX_GROUPS`` workgroups of ``group_size`` invocations."""
    (count,) = np.frombuffer(listed.read(4), np.uint32)
    if count:
        groups = -(-int(count) // group_size)
        calls.dispatch(program, (min(groups, MAX_GROUPS), -(-groups // MAX_GROUPS)))
        calls.finish()
