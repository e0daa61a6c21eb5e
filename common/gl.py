"""Headless OpenGL: a standalone EGL context and a strict loader for GLSL programs.

Shared by the server (raytracer, smoothing) and the client (warp): the one place in
``common`` that touches GL, so that both sides create contexts and report shader errors the
same way. The same code runs on a GPU server (the vendor's EGL) and on a CPU machine (Mesa
llvmpipe).
Programs live one per file in a ``shaders/`` folder and are loaded by name; ``#define``
lines are inserted after the ``#version`` line, and compile errors name the file and line.
"""

from __future__ import annotations

import re
import time
from collections.abc import Mapping
from pathlib import Path

import moderngl

GL_VERSION = 430
MISSING_EGL_HINT = (
    "no EGL/OpenGL 4.3 context could be created; on Debian install "
    "'libegl1 libegl-mesa0 libgl1-mesa-dri libgl1' (Mesa, CPU) or the GPU vendor's EGL driver"
)


class GLError(RuntimeError):
    """An OpenGL context could not be created or a program did not compile."""


def create_context() -> moderngl.Context:
    """A standalone OpenGL 4.3+ core context through EGL (no display needed)."""
    try:
        # moderngl's stubs type the keyword arguments as a dict; the call itself is documented.
        return moderngl.create_standalone_context(backend="egl", require=GL_VERSION)  # type: ignore[arg-type]
    except Exception as error:
        raise GLError(f"{MISSING_EGL_HINT} ({error})") from error


def shader_source(folder: Path, name: str, defines: Mapping[str, object] | None = None) -> str:
    """Source of ``folder/name.glsl`` with ``#define`` lines for ``defines``.

    A ``#line`` directive after the defines keeps compiler line numbers equal to file lines.
    """
    path = folder / f"{name}.glsl"
    text = path.read_text()
    lines = text.splitlines()
    if not lines or not lines[0].startswith("#version"):
        raise GLError(f"{path}:1: a program must start with a #version line")
    define_lines = [f"#define {key} {value}" for key, value in (defines or {}).items()]
    return "\n".join([lines[0], *define_lines, "#line 2", *lines[1:]]) + "\n"


def compute_program(
    ctx: moderngl.Context, folder: Path, name: str, defines: Mapping[str, object] | None = None
) -> moderngl.ComputeShader:
    """Compile the compute program ``folder/name.glsl``; errors name file and line."""
    source = shader_source(folder, name, defines)
    try:
        return ctx.compute_shader(source)
    except moderngl.Error as error:
        raise GLError(_locate_error(folder / f"{name}.glsl", str(error))) from error


def _locate_error(path: Path, message: str) -> str:
    """Rewrite driver messages such as ``0:12(3): error: ...`` as ``path:12: error: ...``."""
    found = []
    for match in re.finditer(r"\b0[:(](\d+)\)?(?:\(\d+\))?\s*:\s*(error.*)", message):
        found.append(f"{path}:{match.group(1)}: {match.group(2).strip()}")
    return "\n".join(found) if found else f"{path}: {message.strip()}"


class PassTimer:
    """Milliseconds per named pass: GPU time from timer queries where the driver measures
    them, else wall clock up to ``glFinish`` (llvmpipe answers every timer query with 1 ns).
    Creating one runs a short probe dispatch that leaves storage binding 0 changed.
    """

    def __init__(self, ctx: moderngl.Context) -> None:
        self.ctx = ctx
        self.uses_queries = _timer_queries_work(ctx)
        self.timings: dict[str, float] = {}

    def run(self, label: str, program: moderngl.ComputeShader, groups: tuple[int, int]) -> None:
        """Dispatch ``program`` and add its time to ``timings[label]``."""
        start = time.perf_counter()
        if self.uses_queries:
            query = self.ctx.query(time=True)
            with query:
                program.run(*groups)
            self.ctx.memory_barrier()
            elapsed_ms = query.elapsed / 1e6
        else:
            program.run(*groups)
            self.ctx.memory_barrier()
            self.ctx.finish()
            elapsed_ms = 1e3 * (time.perf_counter() - start)
        self.timings[label] = self.timings.get(label, 0.0) + elapsed_ms


def _timer_queries_work(ctx: moderngl.Context) -> bool:
    """Whether GL_TIME_ELAPSED queries measure real time on this driver (a short probe)."""
    program = ctx.compute_shader(
        "#version 430\nlayout(local_size_x = 64) in;\n"
        "layout(std430, binding = 0) buffer Probe { float values[]; };\n"
        "void main() { float x = values[gl_GlobalInvocationID.x];\n"
        "  for (int i = 0; i < 256; ++i) x = sin(x) + 1.0;\n"
        "  values[gl_GlobalInvocationID.x] = x; }\n"
    )
    buffer = ctx.buffer(reserve=4 * 64 * 256)
    buffer.bind_to_storage_buffer(0)
    query = ctx.query(time=True)
    start = time.perf_counter()
    with query:
        program.run(256)
    ctx.finish()
    wall_ns = 1e9 * (time.perf_counter() - start)
    # A working timer reports a time of the same order as the wall clock saw.
    works = bool(query.elapsed > 0.01 * wall_ns)
    buffer.release()
    program.release()
    return works
