"""The layered G-buffer raytracer: GLSL compute programs run through a moderngl context.

One ``Raytracer`` holds one scene on the GPU (or llvmpipe): spheres and quads are
intersected analytically, all mesh triangles go through one BVH (``rwarp.server.scene_packing``).
Without normal smoothing a frame is one fused dispatch (camera ray and mirror bounce per
pixel). With smoothing it is three: the primary pass writes diffuse colour, positions and
normals; ``rwarp.server.smoothing`` rewrites the normals the reflection rays use; the reflection
pass traces one bounce per reflective pixel and writes the composite.

Two outputs: ``render`` reads float layers back into a ``LayerSet`` (``rwarp render``,
ground truth); ``render_packed`` has the same programs write the quantised words of a
``PackedFrame`` instead (``PACKED_OUTPUT``, ``shaders/packing.glsl``), the form a frame is
streamed in, so that no pass re-reads the float layers and the host reads back only the
words (16 to 28 bytes a pixel instead of 112).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import moderngl
import numpy as np
from numpy.typing import NDArray

from rwarp.common.camera import Camera, normalize, ray_basis
from rwarp.common.gl import compute_program, create_context, gl_calls
from rwarp.common.layers import SMOOTHING_MODES, LayerSet
from rwarp.common.packed_frame import (
    GLASS_PLANES,
    PLANE_NAMES,
    QUANTISATION,
    PackedFrame,
    Quantisation,
    word_defines,
)
from rwarp.common.scene import Scene
from rwarp.server.bvh import MAX_DEPTH
from rwarp.server.float_layers import FRAME_BUFFERS, read_layers
from rwarp.server.glass_pass import clear, glass_list, run_glass_pass
from rwarp.server.packed_output import PackedBuffers, quantisation_uniforms
from rwarp.server.scene_packing import pack_scene, shader_constants
from rwarp.server.shader_bindings import (
    BINDINGS_IN_USE,
    EMPTY_PROGRAM,
    FRAME_BINDING,
    GLASS_PIXELS_BINDING,
    PLANES_BINDING,
    SCRATCH_BUFFERS,
    binding_defines,
)
from rwarp.server.smoothing import NormalSmoother

SHADER_DIR = Path(__file__).parent / "shaders"
LOCAL_SIZE = (8, 8)
MAX_IMAGE_SIDE = 8192
MAX_PIXELS = (1 << 27) // 16  # one vec4 per pixel must fit a 128 MiB storage buffer


@dataclass
class RenderTimings:
    """Milliseconds per stage of the last frame (wall clock, each stage ended by glFinish)."""

    primary_ms: float = 0.0
    smoothing_ms: float = 0.0
    reflection_ms: float = 0.0
    readback_ms: float = 0.0

    @property
    def total_ms(self) -> float:
        return self.primary_ms + self.smoothing_ms + self.reflection_ms + self.readback_ms


class Raytracer:
    """Renders layer sets of one scene for any camera and resolution."""

    def __init__(self, scene: Scene, ctx: moderngl.Context | None = None) -> None:
        self.scene = scene
        self.ctx = ctx or create_context()
        self.packed = pack_scene(scene)
        self.timings = RenderTimings()
        defines = {
            **shader_constants(self.packed),
            **binding_defines(),
            **word_defines(),
            "STACK_SIZE": MAX_DEPTH + 1,
            "LOCAL_X": LOCAL_SIZE[0],
            "LOCAL_Y": LOCAL_SIZE[1],
        }
        self._defines = defines
        self._programs: dict[str, moderngl.ComputeShader] = {}
        self.calls = gl_calls(self.ctx)
        self.smoother = NormalSmoother(self.ctx)
        self._scene_buffers = [
            self.ctx.buffer(array.tobytes())
            for array in (
                self.packed.nodes,
                self.packed.triangle_positions,
                self.packed.triangle_normals,
            )
        ]
        self.environment = self._upload_environment(scene.environment.image)
        self._frame: dict[str, moderngl.Buffer] = {}
        self._frame_size = (0, 0)
        self._empty_program: moderngl.ComputeShader | None = None
        self.reflectivity = self.packed.materials[: max(1, len(scene.objects)), 3].copy()
        # The glass table of packed frames and the planes they hold (glass planes last).
        self.glass = None if self.packed.glass is None else self.packed.glass[:, :3].copy()
        self.plane_names = PLANE_NAMES + (GLASS_PLANES if self.glass is not None else ())
        self._packed = PackedBuffers(self.ctx, len(self.plane_names), self.glass is not None)

    def _program(self, name: str) -> moderngl.ComputeShader:
        """One of fused / primary / reflection, optionally ``_packed`` (compiled on first use)."""
        if name not in self._programs:
            base, _, packed = name.partition("_")
            passes = {
                "fused": {"PRIMARY_PASS": 1, "REFLECTION_PASS": 1},
                "primary": {"PRIMARY_PASS": 1},
                "reflection": {"REFLECTION_PASS": 1},
                "glass": {"GLASS_PASS": 1},
            }[base]
            defines = {**self._defines, **passes, **({"PACKED_OUTPUT": 1} if packed else {})}
            program = compute_program(self.ctx, SHADER_DIR, "raytrace", defines)
            self._set_scene_uniforms(program)
            self._programs[name] = program
        return self._programs[name]

    def _upload_environment(self, image: NDArray[np.float32]) -> moderngl.Texture:
        rgba = np.ones((*image.shape[:2], 4), np.float32)
        rgba[..., :3] = image
        texture = self.ctx.texture((image.shape[1], image.shape[0]), 4, rgba.tobytes(), dtype="f4")
        texture.filter = (moderngl.NEAREST, moderngl.NEAREST)
        return texture

    def _set_scene_uniforms(self, program: moderngl.ComputeShader) -> None:
        light = self.scene.light
        light_to = -normalize(np.asarray(light.direction, np.float64))
        program["light_to"] = tuple(light_to)
        program["light_color"] = tuple(light.color)
        program["ambient"] = float(light.ambient)
        program["environment"] = 0

    def _frame_buffers(self, width: int, height: int) -> dict[str, moderngl.Buffer]:
        if self._frame_size != (width, height):
            for buffer in self._frame.values():
                buffer.release()
            self._frame = {
                name: self.ctx.buffer(reserve=16 * width * height) for name in FRAME_BUFFERS
            }
            if self.packed.glass is not None:
                self._frame["glass_pixels"] = glass_list(self.ctx, width, height)
            self._frame_size = (width, height)
        return self._frame

    @staticmethod
    def allocate_host_frame(width: int, height: int) -> NDArray[np.float32]:
        """Host memory for one frame's buffers, reusable through ``render(out=...)``."""
        return np.empty((len(FRAME_BUFFERS), height, width, 4), np.float32)

    def render(
        self,
        camera: Camera,
        width: int,
        height: int,
        smooth_normals: str = "off",
        out: NDArray[np.float32] | None = None,
    ) -> LayerSet:
        """Trace one layer set for ``camera`` at ``width`` x ``height`` pixels.

        The layers are views into ``out`` (from ``allocate_host_frame``) when given, so a
        render loop can reuse its memory: about a third of the readback time at 720p is the
        kernel handing out fresh pages. Without ``out`` every call allocates.
        """
        if out is not None and out.shape != (len(FRAME_BUFFERS), height, width, 4):
            raise ValueError(f"out must have shape {(len(FRAME_BUFFERS), height, width, 4)}")
        self._check_request(width, height, smooth_normals)
        frame = self._frame_buffers(width, height)
        proj = camera.proj(width / height)
        start = time.perf_counter()
        stages = self._trace(camera, width, height, smooth_normals, frame, "")
        if out is None:
            out = self.allocate_host_frame(width, height)
        layers = read_layers(frame, out, smooth_normals != "off", camera.view(), proj, camera.eye)
        layers.smooth_normals = smooth_normals
        self.timings = RenderTimings(*stages, readback_ms=1e3 * (time.perf_counter() - start))
        self.timings.readback_ms -= sum(stages)
        return layers

    def render_packed(
        self,
        camera: Camera,
        width: int,
        height: int,
        smooth_normals: str = "off",
        codec: str | Quantisation = "lossless",
        out: NDArray[np.uint32] | None = None,
    ) -> PackedFrame:
        """Trace one frame for ``camera`` straight into the words of a ``PackedFrame``,
        quantised for ``codec`` (a codec name or explicit ``Quantisation``).

        ``out`` (from ``allocate_packed_frame``) is reused for the planes when given; the
        planes are then views into it.
        """
        self._check_request(width, height, smooth_normals)
        quantisation = QUANTISATION[codec] if isinstance(codec, str) else codec
        shape = self.packed_shape(width, height)
        if out is not None and (out.shape != shape or out.dtype != np.uint32):
            raise ValueError(f"out must be uint32 of shape {shape}")
        buffers = self._packed.get(width, height, smooth_normals != "off")
        self._set_quantisation(quantisation, smooth_normals != "off")
        start = time.perf_counter()
        stages = self._trace(camera, width, height, smooth_normals, buffers, "_packed")
        if out is None:
            out = self.allocate_packed_frame(width, height)
        names = [
            name
            for name in self.plane_names
            if smooth_normals != "off" or name != "reflection_normal"
        ]
        self._packed.read([self.plane_names.index(name) for name in names], out)
        frame = PackedFrame(
            width,
            height,
            {name: out[self.plane_names.index(name)] for name in names},
            self.reflectivity,
            quantisation,
            view=camera.view(),
            proj=camera.proj(width / height),
            smooth_normals=smooth_normals,
            glass=self.glass,
        )
        self.timings = RenderTimings(*stages, readback_ms=1e3 * (time.perf_counter() - start))
        self.timings.readback_ms -= sum(stages)
        return frame

    def packed_shape(self, width: int, height: int) -> tuple[int, int, int]:
        return (len(self.plane_names), height, width)

    def allocate_packed_frame(self, width: int, height: int) -> NDArray[np.uint32]:
        """Host memory for one packed frame, reusable through ``render_packed(out=...)``."""
        return np.empty(self.packed_shape(width, height), np.uint32)

    def _check_request(self, width: int, height: int, smooth_normals: str) -> None:
        if not (0 < width <= MAX_IMAGE_SIDE and 0 < height <= MAX_IMAGE_SIDE):
            raise ValueError(f"resolution must be within 1..{MAX_IMAGE_SIDE}, got {width}x{height}")
        if width * height > MAX_PIXELS:
            raise ValueError(f"resolution {width}x{height} exceeds {MAX_PIXELS} pixels")
        if smooth_normals not in SMOOTHING_MODES:
            raise ValueError(
                f"smooth_normals must be one of {SMOOTHING_MODES}, got {smooth_normals!r}"
            )

    def _trace(
        self,
        camera: Camera,
        width: int,
        height: int,
        smooth_normals: str,
        buffers: dict[str, moderngl.Buffer],
        output: str,
    ) -> tuple[float, float, float]:
        """Run the passes of one frame; milliseconds of primary, smoothing and reflection."""
        self._bind(buffers)
        proj = camera.proj(width / height)
        smoothed = smooth_normals != "off"
        first = ("primary" if smoothed else "fused") + output
        self._set_camera(self._program(first), camera, proj, width, height)
        start = time.perf_counter()
        listed = buffers.get("glass_pixels")  # a scene with glass: its pass ends the last one
        if listed is not None:
            clear(listed)
            if "planes" in buffers:  # the glass pass writes the glass planes of glass pixels
                pixels = 4 * width * height
                buffers["planes"].clear(len(GLASS_PLANES) * pixels, len(PLANE_NAMES) * pixels)
        self._dispatch(first, width, height)
        if listed is not None and not smoothed:
            self._glass_pass(listed, camera, proj, width, height, output)
        after_primary = time.perf_counter()
        if not smoothed:
            return 1e3 * (after_primary - start), 0.0, 0.0
        stride = self.smoother.aware.stride_for(height, camera.fov_y_deg)
        self.smoother.run(
            smooth_normals,
            buffers["normal_id"],
            buffers["position_t"],
            buffers["reflection_normal"],
            width,
            height,
            stride if smooth_normals == "aware" else 1,
        )
        self.calls.finish()
        after_smoothing = time.perf_counter()
        self._bind(buffers)  # the smoother leaves its own buffers bound
        self._set_camera(self._program("reflection" + output), camera, proj, width, height)
        self._dispatch("reflection" + output, width, height)
        if listed is not None:
            self._glass_pass(listed, camera, proj, width, height, output)
        after_reflection = time.perf_counter()
        return (
            1e3 * (after_primary - start),
            1e3 * (after_smoothing - after_primary),
            1e3 * (after_reflection - after_smoothing),
        )

    def _glass_pass(
        self,
        listed: moderngl.Buffer,
        camera: Camera,
        proj: NDArray[np.float64],
        width: int,
        height: int,
        output: str,
    ) -> None:
        program = self._program("glass" + output)
        self._set_camera(program, camera, proj, width, height)
        run_glass_pass(self.calls, program, listed, LOCAL_SIZE[0] * LOCAL_SIZE[1])

    def _set_quantisation(self, q: Quantisation, smoothed: bool) -> None:
        values = quantisation_uniforms(q)
        names = ["primary_packed", "reflection_packed"] if smoothed else ["fused_packed"]
        for name in names + (["glass_packed"] if self.glass is not None else []):
            program = self._program(name)
            for key, value in values.items():
                member = program.get(key, None)
                if isinstance(member, moderngl.Uniform):
                    member.value = value

    def _set_camera(
        self,
        program: moderngl.ComputeShader,
        camera: Camera,
        proj: NDArray[np.float64],
        width: int,
        height: int,
    ) -> None:
        per_x, per_y, forward = ray_basis(camera.pose, proj)
        values = {
            "eye": tuple(camera.eye),
            "image_size": (width, height),
            "pixel_right": tuple(per_x),
            "pixel_up": tuple(per_y),
            "forward": tuple(forward),
        }
        for name, value in values.items():
            member = program.get(name, None)  # a pass may not use every uniform
            if isinstance(member, moderngl.Uniform):
                member.value = value

    def _bind(self, buffers: dict[str, moderngl.Buffer]) -> None:
        for binding, buffer in enumerate(self._scene_buffers):
            buffer.bind_to_storage_buffer(binding)
        if "planes" in buffers:
            buffers["planes"].bind_to_storage_buffer(PLANES_BINDING)
            for name in SCRATCH_BUFFERS:
                if name in buffers:
                    buffers[name].bind_to_storage_buffer(FRAME_BINDING + FRAME_BUFFERS.index(name))
        else:
            for binding, name in enumerate(FRAME_BUFFERS, start=FRAME_BINDING):
                buffers[name].bind_to_storage_buffer(binding)
        if "glass_pixels" in buffers:
            buffers["glass_pixels"].bind_to_storage_buffer(GLASS_PIXELS_BINDING)
        self.environment.use(0)

    def _dispatch(self, program: str, width: int, height: int) -> None:
        groups = (-(-width // LOCAL_SIZE[0]), -(-height // LOCAL_SIZE[1]))
        self.calls.dispatch(self._program(program), groups)
        self.calls.finish()

    def release_frame_buffers(self) -> None:
        """Free the per-size output buffers (made again at the next render's size)."""
        # A deleted buffer lives on while a storage binding (the smoother's too) holds it, and
        # llvmpipe lets go of a binding only at the next dispatch: bind a placeholder
        # everywhere and dispatch an empty program (every render binds what it uses afresh).
        placeholder = self.ctx.buffer(reserve=16)
        for binding in range(BINDINGS_IN_USE):
            placeholder.bind_to_storage_buffer(binding)
        for buffer in self._frame.values():
            buffer.release()
        self._packed.release()
        self.smoother.release_scratch()
        if self._empty_program is None:
            self._empty_program = self.ctx.compute_shader(EMPTY_PROGRAM)
        self.calls.dispatch(self._empty_program, (1, 1, 1))
        self.calls.finish()
        placeholder.release()
        self._frame = {}
        self._frame_size = (0, 0)

    def release(self) -> None:
        self.release_frame_buffers()
        for buffer in self._scene_buffers:
            buffer.release()
        self.environment.release()
        for program in [*self._programs.values(), self._empty_program]:
            if program is not None:
                program.release()
