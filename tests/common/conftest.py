"""Fixtures of the codec tests: frames of the built-in scenes, float and packed."""

from __future__ import annotations

import moderngl
import pytest

from rwarp.common.layers import LayerSet
from rwarp.common.packed_frame import QUANTISATION, PackedFrame
from rwarp.server.builtin_scenes import builtin_scene
from rwarp.server.raytracer import Raytracer
from tests.common.codec_cases import CASES


@pytest.fixture(scope="session")
def rendered(gl_context: moderngl.Context) -> dict[str, tuple[LayerSet, dict[str, PackedFrame]]]:
    """Float layers and the packed frames of both codecs, all of one camera."""
    out = {}
    for name, mode in CASES:
        scene = builtin_scene(name)
        tracer = Raytracer(scene, gl_context)
        layers = tracer.render(scene.camera, 96, 54, mode)
        frames = {
            codec: tracer.render_packed(scene.camera, 96, 54, mode, codec) for codec in QUANTISATION
        }
        out[f"{name}-{mode}"] = (layers, frames)
        tracer.release()
    return out
