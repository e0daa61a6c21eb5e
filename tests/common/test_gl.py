"""The strict GLSL loader: defines, line numbers and error locations."""

from __future__ import annotations

from pathlib import Path

import moderngl
import numpy as np
import pytest

from common.gl import GLError, compute_program, shader_source


def test_defines_follow_version_and_keep_line_numbers(tmp_path: Path) -> None:
    (tmp_path / "demo.glsl").write_text("#version 430\nline two\n")
    source = shader_source(tmp_path, "demo", {"WIDTH": 4, "MODE_A": 1})
    lines = source.splitlines()
    assert lines[:4] == ["#version 430", "#define WIDTH 4", "#define MODE_A 1", "#line 2"]
    assert lines[4] == "line two"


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
    from common.gl import PassTimer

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
