"""The strict GLSL loader: defines, line numbers and error locations."""

from __future__ import annotations

from pathlib import Path

import moderngl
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
