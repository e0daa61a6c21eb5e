"""Buffer and image bindings are set in Python only and reach the GLSL programs as
``#define``s, so a shader and the code that binds its buffers cannot disagree."""

from __future__ import annotations

import re
from pathlib import Path

from rwarp.client.warp import OUT_BINDINGS
from rwarp.server.shader_bindings import binding_defines

ROOT = Path(__file__).resolve().parents[1]
NUMBERED = re.compile(r"binding\s*=\s*\d")


def test_no_shader_numbers_a_binding_itself() -> None:
    shaders = sorted((ROOT / "server" / "shaders").glob("*.glsl"))
    shaders += sorted((ROOT / "client" / "shaders").glob("*.glsl"))
    assert len(shaders) > 8
    numbered = [
        f"{path.relative_to(ROOT)}:{number}"
        for path in shaders
        for number, line in enumerate(path.read_text().splitlines(), 1)
        if NUMBERED.search(line)
    ]
    assert numbered == []


def test_the_bindings_of_one_program_are_distinct() -> None:
    server = binding_defines()
    # raytrace.glsl: the scene's buffers and the float outputs (packed: the words instead)
    floats = [value for name, value in server.items() if "PLANES" not in name]
    assert len(set(floats)) == len(floats) == 11  # with the glass pass's pixel list
    # pack_layers.glsl: every float buffer but the final colour, and the words
    inputs = [server[name] for name in server if name.endswith("_BINDING") and "PLANES" not in name]
    inputs = [value for value in inputs if value >= server["COLOR_K_BINDING"]]
    inputs.remove(server["FINAL_BINDING"])
    assert server["PACK_PLANES_BINDING"] not in inputs
    assert len(set(OUT_BINDINGS.values())) == len(OUT_BINDINGS)
