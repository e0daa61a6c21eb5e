"""The layered G-buffer raytracer: GLSL compute programs run through a moderngl context.

One ``Raytracer`` holds one scene on the GPU (or llvmpipe): spheres and quads are
intersected analytically, all mesh triangles go through one BVH (``server.scene_packing``).
Without normal smoothing a frame is one fused dispatch (camera ray and mirror bounce per
pixel). With smoothing it is three: the primary pass writes diffuse colour, positions and
normals; ``server.smoothing`` rewrites the normals the reflection rays use; the reflection
pass traces one bounce per reflective pixel and writes the composite. The per-pixel
storage buffers are then read back into a ``LayerSet``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import moderngl
import numpy as np
from numpy.typing import NDArray

from common.camera import Camera, normalize
from common.gl import compute_program, create_context
from common.layers import SMOOTHING_MODES, LayerSet
from common.scene import Scene
from server.bvh import MAX_DEPTH
from server.scene_packing import pack_scene, shader_constants
from server.smoothing import NormalSmoother

SHADER_DIR = Path(__file__).parent / "shaders"
LOCAL_SIZE = (8, 8)
MAX_IMAGE_SIDE = 8192
MAX_PIXELS = (1 << 27) // 16  # one vec4 per pixel must fit a 128 MiB storage buffer
# Per-pixel vec4 output buffers, in binding order from FRAME_BINDING (raytrace.glsl).
FRAME_BINDING = 3
FRAME_BUFFERS = (
    "color_k",
    "position_t",
    "normal_id",
    "reflection_normal",
    "reflected_color",
    "reflected_position",
    "final",
)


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
            "STACK_SIZE": MAX_DEPTH + 1,
            "LOCAL_X": LOCAL_SIZE[0],
            "LOCAL_Y": LOCAL_SIZE[1],
        }
        self._programs = {
            name: compute_program(self.ctx, SHADER_DIR, "raytrace", {**defines, **passes})
            for name, passes in (
                ("fused", {"PRIMARY_PASS": 1, "REFLECTION_PASS": 1}),
                ("primary", {"PRIMARY_PASS": 1}),
                ("reflection", {"REFLECTION_PASS": 1}),
            )
        }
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
        self._set_scene_uniforms()

    def _upload_environment(self, image: NDArray[np.float32]) -> moderngl.Texture:
        rgba = np.ones((*image.shape[:2], 4), np.float32)
        rgba[..., :3] = image
        texture = self.ctx.texture((image.shape[1], image.shape[0]), 4, rgba.tobytes(), dtype="f4")
        texture.filter = (moderngl.NEAREST, moderngl.NEAREST)
        return texture

    def _set_scene_uniforms(self) -> None:
        light = self.scene.light
        light_to = -normalize(np.asarray(light.direction, np.float64))
        for program in self._programs.values():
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
        if not (0 < width <= MAX_IMAGE_SIDE and 0 < height <= MAX_IMAGE_SIDE):
            raise ValueError(f"resolution must be within 1..{MAX_IMAGE_SIDE}, got {width}x{height}")
        if width * height > MAX_PIXELS:
            raise ValueError(f"resolution {width}x{height} exceeds {MAX_PIXELS} pixels")
        if smooth_normals not in SMOOTHING_MODES:
            raise ValueError(
                f"smooth_normals must be one of {SMOOTHING_MODES}, got {smooth_normals!r}"
            )
        frame = self._frame_buffers(width, height)
        self._bind(frame)
        proj = camera.proj(width / height)
        self._set_camera(camera, proj, width, height)

        start = time.perf_counter()
        smoothed = smooth_normals != "off"
        self._dispatch("primary" if smoothed else "fused", width, height)
        after_primary = time.perf_counter()
        if smoothed:
            stride = self.smoother.aware.stride_for(height, camera.fov_y_deg)
            self.smoother.run(
                smooth_normals,
                frame["normal_id"],
                frame["position_t"],
                frame["reflection_normal"],
                width,
                height,
                stride if smooth_normals == "aware" else 1,
            )
            self.ctx.finish()
        after_smoothing = time.perf_counter()
        if smoothed:
            self._bind(frame)  # the smoother leaves its own buffers bound
            self._dispatch("reflection", width, height)
        after_reflection = time.perf_counter()
        layers = self._read_back(frame, width, height, smoothed, camera.view(), proj, camera, out)
        layers.smooth_normals = smooth_normals
        end = time.perf_counter()
        self.timings = RenderTimings(
            primary_ms=1e3 * (after_primary - start),
            smoothing_ms=1e3 * (after_smoothing - after_primary),
            reflection_ms=1e3 * (after_reflection - after_smoothing),
            readback_ms=1e3 * (end - after_reflection),
        )
        return layers

    def _set_camera(
        self, camera: Camera, proj: NDArray[np.float64], width: int, height: int
    ) -> None:
        right, up, back = camera.basis()
        values = {
            "eye": tuple(camera.eye),
            "image_size": (width, height),
            "pixel_right": tuple(right / proj[0, 0]),
            "pixel_up": tuple(up / proj[1, 1]),
            "forward": tuple(-back),
        }
        for program in self._programs.values():
            for name, value in values.items():
                member = program.get(name, None)  # a pass may not use every uniform
                if isinstance(member, moderngl.Uniform):
                    member.value = value

    def _bind(self, frame: dict[str, moderngl.Buffer]) -> None:
        for binding, buffer in enumerate(self._scene_buffers):
            buffer.bind_to_storage_buffer(binding)
        for binding, name in enumerate(FRAME_BUFFERS, start=FRAME_BINDING):
            frame[name].bind_to_storage_buffer(binding)
        self.environment.use(0)

    def _dispatch(self, program: str, width: int, height: int) -> None:
        groups = (-(-width // LOCAL_SIZE[0]), -(-height // LOCAL_SIZE[1]))
        self._programs[program].run(*groups)
        self.ctx.memory_barrier()
        self.ctx.finish()

    def _read_back(
        self,
        frame: dict[str, moderngl.Buffer],
        width: int,
        height: int,
        smoothed: bool,
        view: NDArray[np.float64],
        proj: NDArray[np.float64],
        camera: Camera,
        out: NDArray[np.float32] | None,
    ) -> LayerSet:
        if out is None:
            out = self.allocate_host_frame(width, height)
        arrays: dict[str, NDArray[np.float32]] = dict(zip(FRAME_BUFFERS, out, strict=True))

        def read(name: str) -> NDArray[np.float32]:
            array = arrays[name]
            frame[name].read_into(array)
            return array

        # The layers are views into the host copies of the vec4 buffers: no per-layer copies.
        color_k, position_t, normal_id = read("color_k"), read("position_t"), read("normal_id")
        reflected_color = read("reflected_color")
        return LayerSet(
            diffuse_color=color_k[..., :3],
            diffuse_position=position_t[..., :3],
            normal=normal_id[..., :3],
            reflection_normal=read("reflection_normal")[..., :3]
            if smoothed
            else normal_id[..., :3],
            reflected_color=reflected_color[..., :3],
            reflected_position=read("reflected_position")[..., :3],
            reflectivity=color_k[..., 3],
            object_id=normal_id[..., 3].astype(np.int32),
            background=position_t[..., 3] < 0.0,
            reflection_escaped=reflected_color[..., 3] > 0.5,
            final=read("final")[..., :3],
            view=view,
            proj=proj,
            eye=camera.eye.copy(),
        )

    def release(self) -> None:
        for buffer in [*self._scene_buffers, *self._frame.values()]:
            buffer.release()
        self.environment.release()
        for program in self._programs.values():
            program.release()
        self._frame = {}
        self._frame_size = (0, 0)
