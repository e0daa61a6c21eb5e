"""Headless OpenGL: a standalone EGL context and a strict loader for GLSL programs.

Shared by the server (raytracer, smoothing) and the client (warp): the one place in
``common`` that touches GL, so that both sides create contexts and report shader errors the
same way. The same code runs on a GPU server (the vendor's EGL) and on a CPU machine (Mesa
llvmpipe).
Programs live one per file in a ``shaders/`` folder and are loaded by name; ``#define``
lines are inserted after the ``#version`` line, ``#include "other.glsl"`` pulls in a file of
the same folder, and compile errors name the file and line.

Long GL calls go through ``gl_calls(ctx)``: moderngl holds the interpreter lock for the whole
of every call, and on llvmpipe a compute dispatch runs to completion inside its call, so a
0.5 s warp would stall every other Python thread (the receiver, the decoder) for 0.5 s.
``GLCalls`` makes the same calls through ctypes, which lets go of the lock while they run.
"""

from __future__ import annotations

import ctypes
import re
import time
import weakref
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import moderngl
import numpy as np

GL_VERSION = 430
MISSING_EGL_HINT = (
    "no EGL/OpenGL 4.3 context could be created; on Debian install "
    "'libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0' (Mesa, CPU) or, for a GPU, "
    "'libegl1 libopengl0' and the vendor's EGL driver"
)
# Where GL entry points come from, first that loads: glvnd's OpenGL-only dispatch (no GLX,
# so no X11 or Mesa GLX packages come with it: what the GPU image carries), then the classic
# libGL (which moderngl's EGL backend loads by default).
GL_LIBRARIES = ("libOpenGL.so.0", "libGL.so.1")


class GLError(RuntimeError):
    """An OpenGL context could not be created or a program did not compile."""


def create_context() -> moderngl.Context:
    """A standalone OpenGL 4.3+ core context through EGL (no display needed)."""
    errors = []
    for library in GL_LIBRARIES:
        try:
            ctypes.CDLL(library)
        except OSError as error:
            errors.append(str(error))
            continue
        try:
            # moderngl's stubs type the keyword arguments as a dict; the call is documented.
            settings: dict[str, Any] = {"backend": "egl", "libgl": library}
            return moderngl.create_standalone_context(require=GL_VERSION, **settings)
        except Exception as error:
            errors.append(f"{library}: {error}")
    raise GLError(f"{MISSING_EGL_HINT} ({'; '.join(errors)})")


INCLUDE = re.compile(r'^\s*#include\s+"([A-Za-z0-9_./]+\.glsl)"\s*$')  # relative to the folder
Origin = tuple[Path, int]


def shader_source(folder: Path, name: str, defines: Mapping[str, object] | None = None) -> str:
    """Source of ``folder/name.glsl`` with ``#define`` lines for ``defines`` and its
    ``#include`` files pulled in (each once); a ``#line`` directive after the defines keeps
    compiler line numbers equal to the lines of ``expanded_lines``."""
    header, body, _ = _expand(folder, name)
    define_lines = [f"#define {key} {value}" for key, value in (defines or {}).items()]
    return "\n".join([header, *define_lines, "#line 2", *body]) + "\n"


def _expand(folder: Path, name: str) -> tuple[str, list[str], list[Origin]]:
    """The ``#version`` line, the body with includes expanded, and where each body line
    (compiler line 2, 3, ...) comes from."""
    path = folder / f"{name}.glsl"
    lines = path.read_text().splitlines()
    if not lines or not lines[0].startswith("#version"):
        raise GLError(f"{path}:1: a program must start with a #version line")
    body: list[str] = []
    origins: list[Origin] = []
    _include(folder, path, lines[1:], 2, body, origins, seen=set())
    return lines[0], body, origins


def _include(
    folder: Path,
    path: Path,
    lines: list[str],
    first_line: int,
    body: list[str],
    origins: list[Origin],
    seen: set[Path],
) -> None:
    for number, line in enumerate(lines, start=first_line):
        match = INCLUDE.match(line)
        if match is None:
            body.append(line)
            origins.append((path, number))
            continue
        included = folder / match.group(1)
        if included in seen:  # each file once (a missing include guard stays harmless)
            continue
        if not included.is_file():
            raise GLError(f"{path}:{number}: no such include {match.group(1)!r}")
        seen.add(included)
        _include(folder, included, included.read_text().splitlines(), 1, body, origins, seen)


def compute_program(
    ctx: moderngl.Context, folder: Path, name: str, defines: Mapping[str, object] | None = None
) -> moderngl.ComputeShader:
    """Compile the compute program ``folder/name.glsl``; errors name file and line."""
    source = shader_source(folder, name, defines)
    try:
        return ctx.compute_shader(source)
    except moderngl.Error as error:
        raise GLError(
            _locate_error(folder / f"{name}.glsl", _expand(folder, name)[2], str(error))
        ) from error


def _locate_error(path: Path, origins: list[Origin], message: str) -> str:
    """Rewrite driver messages such as ``0:12(3): error: ...`` as ``file:line: error: ...``
    (compiler line 2 is the first body line, see ``shader_source``)."""
    found = []
    for match in re.finditer(r"\b0[:(](\d+)\)?(?:\(\d+\))?\s*:\s*(error.*)", message):
        line = int(match.group(1))
        where = origins[line - 2] if 2 <= line < len(origins) + 2 else (path, line)
        found.append(f"{where[0]}:{where[1]}: {match.group(2).strip()}")
    return "\n".join(found) if found else f"{path}: {message.strip()}"


MAX_GROUPS = 65535  # workgroups GL promises along each axis of a dispatch


def listed_groups(listed: moderngl.Buffer, group_size: int) -> tuple[int, int] | None:
    """The workgroups of a pass over the items ``listed`` holds (its first uint counts them):
    rows of at most ``MAX_GROUPS`` groups of ``group_size``; None when it lists none. The
    count is read back, so the pass before must have finished writing it."""
    (count,) = np.frombuffer(listed.read(4), np.uint32)
    if not count:
        return None
    groups = -(-int(count) // group_size)
    return min(groups, MAX_GROUPS), -(-groups // MAX_GROUPS)


class GLCalls:
    """The few GL calls that can take long, made without holding the interpreter lock.

    ctypes releases the lock around every foreign call; the function pointers come from the
    context's own loader (glcontext), so this works for EGL and window contexts alike. Where
    a context offers no loader the same calls go through moderngl (holding the lock).
    """

    def __init__(self, ctx: moderngl.Context) -> None:
        self.ctx = ctx
        self.lock_free = True  # False: through moderngl anyway (bench/decode_beside_warp.py)
        loader = getattr(getattr(ctx.mglo, "_context", None), "load_opengl_function", None)
        self._use: Any = None
        if loader is None:
            return
        pointers = {name: loader(name) for name in _GL_FUNCTIONS}
        if not all(pointers.values()):
            return
        self._use = ctypes.CFUNCTYPE(None, ctypes.c_uint)(pointers["glUseProgram"])
        self._dispatch = _GL_FUNCTIONS["glDispatchCompute"](pointers["glDispatchCompute"])
        self._barrier = _GL_FUNCTIONS["glMemoryBarrier"](pointers["glMemoryBarrier"])
        self._finish = _GL_FUNCTIONS["glFinish"](pointers["glFinish"])
        self._bind = _GL_FUNCTIONS["glBindBuffer"](pointers["glBindBuffer"])
        self._read = _GL_FUNCTIONS["glGetBufferSubData"](pointers["glGetBufferSubData"])

    @property
    def releases_lock(self) -> bool:
        return self._use is not None and self.lock_free

    def dispatch(self, program: moderngl.ComputeShader, groups: tuple[int, ...]) -> None:
        """``program.run(*groups)`` followed by a memory barrier for all later reads."""
        x, y, z = (*groups, 1, 1)[:3]
        if not self.releases_lock:
            program.run(x, y, z)
            self.ctx.memory_barrier()
            return
        self._use(program.glo)
        self._dispatch(x, y, z)
        self._barrier(_ALL_BARRIER_BITS)

    def finish(self) -> None:
        if not self.releases_lock:
            self.ctx.finish()
        else:
            self._finish()

    def read_into(self, buffer: moderngl.Buffer, out: np.ndarray[Any, Any]) -> None:
        """``buffer.read_into(out)`` for a C-contiguous ``out`` of at most the buffer's size."""
        if not out.flags.c_contiguous or out.nbytes > buffer.size:
            raise ValueError("out must be C-contiguous and fit the buffer")
        if not self.releases_lock:
            buffer.read_into(out)
            return
        self._bind(_GL_COPY_READ_BUFFER, buffer.glo)
        self._read(_GL_COPY_READ_BUFFER, 0, out.nbytes, out.ctypes.data)
        self._bind(_GL_COPY_READ_BUFFER, 0)


_ALL_BARRIER_BITS = 0xFFFFFFFF
_GL_COPY_READ_BUFFER = 0x8F36
_GL_FUNCTIONS: dict[str, Any] = {
    "glUseProgram": ctypes.CFUNCTYPE(None, ctypes.c_uint),
    "glDispatchCompute": ctypes.CFUNCTYPE(None, ctypes.c_uint, ctypes.c_uint, ctypes.c_uint),
    "glMemoryBarrier": ctypes.CFUNCTYPE(None, ctypes.c_uint),
    "glFinish": ctypes.CFUNCTYPE(None),
    "glBindBuffer": ctypes.CFUNCTYPE(None, ctypes.c_uint, ctypes.c_uint),
    "glGetBufferSubData": ctypes.CFUNCTYPE(
        None, ctypes.c_uint, ctypes.c_ssize_t, ctypes.c_ssize_t, ctypes.c_void_p
    ),
}
_CALLS: weakref.WeakKeyDictionary[moderngl.Context, GLCalls] = weakref.WeakKeyDictionary()


def gl_calls(ctx: moderngl.Context) -> GLCalls:
    """The ``GLCalls`` of ``ctx`` (made once per context)."""
    calls = _CALLS.get(ctx)
    if calls is None:
        calls = _CALLS[ctx] = GLCalls(ctx)
    return calls


class PassTimer:
    """Milliseconds per named pass: GPU time from timer queries where the driver measures
    them, else wall clock up to ``glFinish`` (llvmpipe answers every timer query with 1 ns).
    Creating one runs a short probe dispatch that leaves storage binding 0 changed.
    """

    def __init__(self, ctx: moderngl.Context) -> None:
        self.ctx = ctx
        self.calls = gl_calls(ctx)
        self.uses_queries = _timer_queries_work(ctx)
        self.timings: dict[str, float] = {}

    def run(self, label: str, program: moderngl.ComputeShader, groups: tuple[int, int]) -> None:
        """Dispatch ``program`` and add its time to ``timings[label]``."""
        start = time.perf_counter()
        if self.uses_queries:
            query = self.ctx.query(time=True)
            with query:
                self.calls.dispatch(program, groups)
            elapsed_ms = query.elapsed / 1e6
        else:
            self.calls.dispatch(program, groups)
            self.calls.finish()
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
