"""The strict GLSL loader: defines, line numbers and error locations."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import moderngl
import numpy as np
import pytest

from rwarp.common.gl import GLError, compute_program, shader_source


def test_defines_follow_version_and_keep_line_numbers(tmp_path: Path) -> None:
    (tmp_path / "demo.glsl").write_text("#version 430\nline two\n")
    source = shader_source(tmp_path, "demo", {"WIDTH": 4, "MODE_A": 1})
    lines = source.splitlines()
    assert lines[:4] == ["#version 430", "#define WIDTH 4", "#define MODE_A 1", "#line 2"]
    assert lines[4] == "line two"


def test_includes_are_expanded_once_and_errors_name_the_included_file(
    tmp_path: Path, ctx: moderngl.Context
) -> None:
    (tmp_path / "helpers.glsl").write_text("float twice(float x) { return 2.0 * x; }\n")
    (tmp_path / "broken_helpers.glsl").write_text("float ok = 1.0;\nfloat bad = nowhere;\n")
    (tmp_path / "main.glsl").write_text(
        '#version 430\n#include "helpers.glsl"\n#include "helpers.glsl"\n'
        "layout(local_size_x = 1) in;\n"
        "layout(std430, binding = 0) buffer Data { float values[]; };\n"
        "void main() { values[0] = twice(values[0]); }\n"
    )
    program = compute_program(ctx, tmp_path, "main")
    data = ctx.buffer(np.array([1.5], np.float32).tobytes())
    data.bind_to_storage_buffer(0)
    program.run(1)
    assert np.frombuffer(data.read(), np.float32)[0] == 3.0
    (tmp_path / "uses.glsl").write_text(
        '#version 430\nlayout(local_size_x = 1) in;\n#include "broken_helpers.glsl"\n'
        "void main() {}\n"
    )
    with pytest.raises(GLError, match=r"broken_helpers\.glsl:2:"):
        compute_program(ctx, tmp_path, "uses")
    (tmp_path / "missing.glsl").write_text('#version 430\n#include "nowhere.glsl"\n')
    with pytest.raises(GLError, match=r"missing\.glsl:2: no such include"):
        shader_source(tmp_path, "missing")


def test_dispatches_let_other_threads_run(tmp_path: Path, ctx: moderngl.Context) -> None:
    """A long dispatch through gl_calls() leaves the interpreter lock to other threads;
    through moderngl the same dispatch blocks them for its whole length."""
    import threading
    import time

    from rwarp.common.gl import gl_calls

    (tmp_path / "slow.glsl").write_text(
        "#version 430\nlayout(local_size_x = 64) in;\n"
        "layout(std430, binding = 0) buffer Data { float values[]; };\n"
        "void main() { float x = values[gl_GlobalInvocationID.x];\n"
        "  for (int i = 0; i < 4000; ++i) x = sin(x) + 1.0;\n"
        "  values[gl_GlobalInvocationID.x] = x; }\n"
    )
    program = compute_program(ctx, tmp_path, "slow")
    data = ctx.buffer(reserve=4 * 64 * 512)
    data.bind_to_storage_buffer(0)
    calls = gl_calls(ctx)
    assert calls.releases_lock

    def longest_stall(dispatch: Callable[[], object]) -> tuple[float, float]:
        """The longest a busy Python thread went without running, and the dispatch time."""
        stall = [0.0]
        stop = threading.Event()

        def watch() -> None:
            last = time.perf_counter()
            while not stop.is_set():
                now = time.perf_counter()
                stall[0] = max(stall[0], now - last)
                last = now

        thread = threading.Thread(target=watch)
        thread.start()
        time.sleep(0.01)
        start = time.perf_counter()
        dispatch()
        elapsed = time.perf_counter() - start
        stop.set()
        thread.join()
        return stall[0], elapsed

    blocked, blocked_s = longest_stall(lambda: (program.run(512), ctx.finish()))
    free, free_s = longest_stall(lambda: (calls.dispatch(program, (512,)), calls.finish()))
    # Measured on 2 cores: stalls of 100 % of a moderngl dispatch, a few ms beside gl_calls'.
    assert blocked > 0.8 * blocked_s
    assert free < 0.3 * free_s
    out = np.empty(64 * 512, np.float32)
    calls.read_into(data, out)
    np.testing.assert_array_equal(out, np.frombuffer(data.read(), np.float32))


def test_compile_error_names_file_and_line(tmp_path: Path, ctx: moderngl.Context) -> None:
    (tmp_path / "broken.glsl").write_text(
        "#version 430\nlayout(local_size_x = 1) in;\n"
        "void main() {\n    float x = undefined_name;\n}\n"
    )
    with pytest.raises(GLError, match=r"broken\.glsl:4:"):
        compute_program(ctx, tmp_path, "broken", {"UNUSED": 1})
    # The failed compile leaves no GL error behind for the next test.
    assert ctx.error == "GL_NO_ERROR"


def test_program_without_version_is_rejected(tmp_path: Path) -> None:
    (tmp_path / "bare.glsl").write_text("void main() {}\n")
    with pytest.raises(GLError, match="#version"):
        shader_source(tmp_path, "bare")


def test_pass_timer_accumulates_per_label(tmp_path: Path, ctx: moderngl.Context) -> None:
    from rwarp.common.gl import PassTimer

    (tmp_path / "busy.glsl").write_text(
        "#version 430\nlayout(local_size_x = 64) in;\n"
        "layout(std430, binding = 0) buffer Data { float values[]; };\n"
        "void main() { values[gl_GlobalInvocationID.x] += 1.0; }\n"
    )
    program = compute_program(ctx, tmp_path, "busy")
    data = ctx.buffer(reserve=4 * 64 * 64)
    data.clear()
    timer = PassTimer(ctx)  # its probe uses storage binding 0: bind afterwards
    data.bind_to_storage_buffer(0)
    timer.run("a", program, (64, 1))
    timer.run("a", program, (64, 1))
    timer.run("b", program, (64, 1))
    assert set(timer.timings) == {"a", "b"} and all(v > 0 for v in timer.timings.values())
    # Both dispatches of "a" ran before the timer returned (wall clock waits, queries too).
    values = np.frombuffer(data.read(), np.float32)
    assert np.all(values == 3.0)
    data.release()


CONTEXT_PROBE = """
import sys
import rwarp.common.gl as gl
gl.GL_LIBRARIES = tuple(sys.argv[1:])
try:
    ctx = gl.create_context()
except gl.GLError as error:
    print("GLError", error)
    raise SystemExit(0)
maps = open("/proc/self/maps").read()
print(ctx.version_code, "libOpenGL.so" in maps, "libGL.so.1" in maps)
"""


def _probe(*libraries: str) -> str:
    """``create_context`` in a fresh interpreter with ``GL_LIBRARIES`` = ``libraries``."""
    import subprocess
    import sys

    done = subprocess.run(
        [sys.executable, "-c", CONTEXT_PROBE, *libraries], capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    return done.stdout.strip()


@pytest.mark.usefixtures("ctx")  # skips where no EGL context can be made at all
def test_context_takes_gl_from_libopengl_without_libgl() -> None:
    """The GPU image carries glvnd's libOpenGL.so.0 and no libGL.so.1 (whose package pulls
    in Mesa's GLX): the context must come up with that library alone."""
    import ctypes

    try:
        ctypes.CDLL("libOpenGL.so.0")
    except OSError:
        pytest.skip("no libOpenGL.so.0 here (Debian: libopengl0, which make setup installs)")
    version, opengl, libgl = _probe("libOpenGL.so.0").split()
    assert int(version) >= 430
    assert (opengl, libgl) == ("True", "False")


@pytest.mark.usefixtures("ctx")
def test_context_falls_back_to_the_next_library_and_names_every_failure() -> None:
    version, _, libgl = _probe("libNoSuchGL.so.7", "libGL.so.1").split()
    assert int(version) >= 430 and libgl == "True"
    failed = _probe("libNoSuchGL.so.7", "libNoSuchGL.so.8")
    assert failed.startswith("GLError no EGL/OpenGL 4.3 context")
    assert "libNoSuchGL.so.7" in failed and "libNoSuchGL.so.8" in failed
