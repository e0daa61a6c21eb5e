"""The client's warp pipeline: re-project the newest reference frame to the current camera.

``WarpPipeline.upload(frame)`` copies one received ``PackedFrame`` (the server's words, see
``rwarp.common.packed_frame``) into integer textures, once per received frame;
``WarpPipeline.warp(camera, width, height)`` runs the compute passes for one display frame
(``client/shaders``), which decode the words where they read them (``reference.glsl``):

1. ``warp_splat`` twice (depth, then index): every reference point is splatted with a
   footprint to the display camera, nearest wins; reflective pixels also splat the virtual
   image of their reflected hit (``uvRef``).
2. ``warp_blend``: pixels no point reached take a neighbour's source (hole filling), then
   the method's final colour; ``full`` searches the reflection per pixel (``uvDiff`` and
   ``uvRef`` seed the search).
3. With ``WarpSettings.references == 2`` the previous reference is warped too (first, into
   copies of the outputs) and ``warp_merge`` keeps, per pixel, the better of the two results
   (``warp_merge.glsl``): the newest unless the previous covers a hole or the periphery it
   misses, or found the reflection where the newest's search failed.

Methods (``WarpSettings.method``): ``stale`` (the reference shown as is, i.e. plain video
streaming), ``diffuse`` (depth reprojection of the composite, as VR runtimes do) and
``full`` (reflective warping). Dispatches go through ``rwarp.common.gl.gl_calls``, so a warp
never holds the interpreter lock while llvmpipe computes (the receiver and the decoder run
beside it).
"""

from __future__ import annotations

import time
from pathlib import Path

import moderngl
import numpy as np
from numpy.typing import NDArray

from rwarp.client.warp_settings import DEFAULT_SETTINGS as DEFAULT_SETTINGS
from rwarp.client.warp_settings import FAILED_BIT as FAILED_BIT
from rwarp.client.warp_settings import FILLED as FILLED
from rwarp.client.warp_settings import HOLE_FILLS as HOLE_FILLS
from rwarp.client.warp_settings import METHODS as METHODS
from rwarp.client.warp_settings import NONE as NONE
from rwarp.client.warp_settings import SPLATTED as SPLATTED
from rwarp.client.warp_settings import STEP_RULES as STEP_RULES
from rwarp.client.warp_settings import UNDEFINED as UNDEFINED
from rwarp.client.warp_settings import WarpResult as WarpResult
from rwarp.client.warp_settings import WarpSettings as WarpSettings
from rwarp.client.warp_settings import WarpStatus as WarpStatus
from rwarp.client.warp_settings import status_defines
from rwarp.client.warp_textures import DECODED_IMAGES, TEXTURE_UNITS, ReferenceTextures
from rwarp.client.warp_uniforms import (
    blend_defines,
    blend_uniforms,
    corner_uniforms,
    reference_defines,
    reference_uniforms,
)
from rwarp.client.warp_upload import UploadArrays, upload_arrays
from rwarp.common.camera import Camera
from rwarp.common.gl import PassTimer, compute_program, create_context, listed_groups
from rwarp.common.packed_frame import PackedFrame, word_defines

SHADER_DIR = Path(__file__).parent / "shaders"
LOCAL_SIZE = (16, 16)  # measured: 15-25 % faster warps than 8x8 on llvmpipe (fewer groups)
# Storage-buffer bindings of the warp's outputs, compiled into the shaders as NAME_BINDING.
OUT_BINDINGS = {
    "diffuse_depth": 8,
    "diffuse_index": 9,
    "reflection_depth": 10,
    "reflection_index": 11,
    "status": 13,
    "color": 14,
    "diagnostics": 15,
}
OUT_BYTES_PER_PIXEL = {"color": 16, "diagnostics": 16}
# The previous reference's result, which warp_merge compares with the newest's.
PREVIOUS_BINDINGS = {"previous_status": 5, "previous_color": 6, "previous_diagnostics": 7}
GLASS_PIXELS_BINDING = 12  # the glass pixels warp_glass.glsl goes over
GLASS_TEXELS_BINDING = 4  # the reference texels warp_unpack_glass.glsl decodes
GLASS_GROUP = 64  # invocations per workgroup of both passes over listed glass
ALL_BINDINGS = {**OUT_BINDINGS, **PREVIOUS_BINDINGS}
MAX_DISPLAY_SIDE = 8192
# warp_unpack's images (hits; with glass exits, ends, exit normals, seen ends) by uniform
# name, at their image units.
IMAGE_UNITS = {name.removeprefix("ref_"): unit for name, unit in DECODED_IMAGES.items()}


class WarpPipeline:
    """Holds the newest reference layers (and the one before) on the GPU and warps them per
    display frame."""

    def __init__(self, ctx: moderngl.Context | None = None) -> None:
        self.ctx = ctx or create_context()
        self._programs: dict[tuple[object, ...], moderngl.ComputeShader] = {}
        # The newest reference first, then the one before it.
        self._slots = (ReferenceTextures(self.ctx), ReferenceTextures(self.ctx))
        self._out: dict[str, moderngl.Buffer] = {}
        self._out_size = (0, 0)
        self._timer = PassTimer(self.ctx)
        self._empty_targets: NDArray[np.uint32] | None = None
        self._glass_pixels: moderngl.Buffer | None = None
        self.upload_ms = 0.0  # the last upload, unpack included
        self.unpack_ms = 0.0

    @property
    def reference(self) -> PackedFrame | None:
        """The newest uploaded frame."""
        return self._slots[0].frame

    @property
    def previous(self) -> PackedFrame | None:
        """The frame uploaded before it (what ``references == 2`` also warps)."""
        return self._slots[1].frame

    def upload(self, frame: PackedFrame, arrays: UploadArrays | None = None) -> None:
        """Make ``frame`` the reference that following ``warp`` calls re-project; the one it
        replaces stays as ``previous``.

        ``arrays`` are its words already interleaved (``rwarp.client.warp_upload``), as the
        receiver's decoder leaves them; without them they are made here.
        """
        frame.camera()  # raises for a frame without its camera
        start = time.perf_counter()
        if arrays is None:
            arrays = upload_arrays(frame)
        slot = self._slots[1]  # the oldest's textures are reused
        slot.write(frame, arrays)
        self._timer.timings = {}
        uniforms = reference_uniforms(frame)
        texels = slot.glass_texels if frame.glass is not None else None
        if texels is not None:  # the paths of the glass frame this slot held before, reset
            texels.bind_to_storage_buffer(GLASS_TEXELS_BINDING)
            forget: dict[str, object] = {"FORGET_LISTED": 1}
            self._run_listed("warp_unpack_glass", frame, forget, uniforms, texels, "unpack")
            texels.write(bytes(4))  # none listed yet
        self._run("warp_unpack", frame, {}, uniforms, _groups(frame.width, frame.height), "unpack")
        if texels is not None:  # the glass paths, over the texels the unpack listed
            self._run_listed("warp_unpack_glass", frame, {}, uniforms, texels, "unpack")
        self.unpack_ms = self._timer.timings["unpack"]
        self._slots = (slot, self._slots[0])
        self.upload_ms = 1e3 * (time.perf_counter() - start)

    def _program(self, name: str, defines: dict[str, object]) -> moderngl.ComputeShader:
        key = (name, *sorted(defines.items()))
        if key not in self._programs:
            all_defines = {
                "LOCAL_X": LOCAL_SIZE[0],
                "LOCAL_Y": LOCAL_SIZE[1],
                **status_defines(),
                **word_defines(),
                **{f"{name.upper()}_BINDING": binding for name, binding in ALL_BINDINGS.items()},
                "GLASS_PIXELS_BINDING": GLASS_PIXELS_BINDING,
                "GLASS_TEXELS_BINDING": GLASS_TEXELS_BINDING,
                **{f"{name.upper()}_IMAGE_UNIT": unit for name, unit in IMAGE_UNITS.items()},
                **defines,
            }
            self._programs[key] = compute_program(self.ctx, SHADER_DIR, name, all_defines)
        return self._programs[key]

    def _outputs(self, width: int, height: int, previous: bool) -> dict[str, moderngl.Buffer]:
        """The output buffers, bound; ``previous``: with those of the previous reference's
        result (made on first use: 36 bytes a pixel that one reference does not need)."""
        if self._out_size != (width, height):
            for buffer in self._out.values():
                buffer.release()
            self._out = {}
            self._out_size = (width, height)
        names = ALL_BINDINGS if previous else OUT_BINDINGS
        for name in names:
            if name not in self._out:
                size = _bytes_per_pixel(name) * width * height
                self._out[name] = self.ctx.buffer(reserve=size)
        for name, binding in names.items():
            self._out[name].bind_to_storage_buffer(binding)
        return self._out

    def warp(
        self,
        camera: Camera,
        width: int,
        height: int,
        settings: WarpSettings = DEFAULT_SETTINGS,
    ) -> WarpResult:
        """Warp the uploaded reference to ``camera`` at ``width`` x ``height`` and read the
        result back."""
        timings = self.warp_on_gpu(camera, width, height, settings)
        start = time.perf_counter()
        result = self._read(width, height, timings)
        timings["readback"] = 1e3 * (time.perf_counter() - start)
        return result

    def warp_on_gpu(
        self,
        camera: Camera,
        width: int,
        height: int,
        settings: WarpSettings = DEFAULT_SETTINGS,
    ) -> dict[str, float]:
        """As ``warp``, but nothing is read back (a window draws ``color_buffer()``); the
        passes' timings, in ms."""
        if self.reference is None:
            raise RuntimeError("upload() a frame before warping")
        if not (0 < width <= MAX_DISPLAY_SIDE and 0 < height <= MAX_DISPLAY_SIDE):
            raise ValueError(
                f"resolution must be within 1..{MAX_DISPLAY_SIDE}, got {width}x{height}"
            )
        merge = settings.references == 2 and self.previous is not None
        out = self._outputs(width, height, merge)
        timings: dict[str, float] = {}
        self._timer.timings = timings
        if merge:
            self._warp_slot(self._slots[1], camera, width, height, settings, "previous_")
            start = time.perf_counter()
            for name in ("status", "color", "diagnostics"):
                self.ctx.copy_buffer(out["previous_" + name], out[name])
            timings["previous_COPY"] = 1e3 * (time.perf_counter() - start)
        self._warp_slot(self._slots[0], camera, width, height, settings, "")
        if merge:
            uniforms: dict[str, object] = {"out_size": (width, height)}
            self._run("warp_merge", None, {}, uniforms, _groups(width, height), "merge")
        return timings

    def _warp_slot(
        self,
        slot: ReferenceTextures,
        camera: Camera,
        width: int,
        height: int,
        settings: WarpSettings,
        label: str,
    ) -> None:
        """Warp one uploaded reference into the outputs (its timings named ``label`` + pass)."""
        layers = slot.frame
        assert layers is not None
        slot.use()
        view_proj = camera.proj(width / height) @ camera.view()
        common: dict[str, object] = {**reference_uniforms(layers), "out_size": (width, height)}
        if settings.method != "stale":
            self._splat(layers, view_proj, camera, settings, common, label)
        self._blend(layers, camera, settings, common, width, height, label)

    def color_buffer(self) -> moderngl.Buffer:
        """The last warp's colour: one vec4 (linear RGB, 1) per pixel, row 0 at the top."""
        if "color" not in self._out:
            raise RuntimeError("warp() a frame before asking for its colour buffer")
        return self._out["color"]

    def _run(
        self,
        name: str,
        frame: PackedFrame | None,
        defines: dict[str, object],
        uniforms: dict[str, object],
        groups: tuple[int, int],
        label: str,
    ) -> None:
        """Dispatch program ``name``; ``frame``: the reference it reads, if any."""
        if frame is not None:
            defines = {**defines, **reference_defines(frame)}
        program = self._program(name, defines)
        for key, value in {**uniforms, **TEXTURE_UNITS, **IMAGE_UNITS}.items():
            member = program.get(key, None)
            if isinstance(member, moderngl.Uniform):
                member.value = value
        self._timer.run(label, program, groups)

    def _run_listed(
        self,
        name: str,
        frame: PackedFrame,
        defines: dict[str, object],
        uniforms: dict[str, object],
        listed: moderngl.Buffer,
        label: str,
    ) -> None:
        """Dispatch program ``name`` over the items ``listed`` holds, if any (its count is
        read back: the pass that listed them must be done)."""
        groups = listed_groups(listed, GLASS_GROUP)
        if groups is not None:
            defines = {**defines, "GLASS_GROUP": GLASS_GROUP}
            self._run(name, frame, defines, uniforms, groups, label)

    def _splat(
        self,
        layers: PackedFrame,
        view_proj: NDArray[np.float64],
        camera: Camera,
        settings: WarpSettings,
        common: dict[str, object],
        label: str,
    ) -> None:
        pixels = self._out_size[0] * self._out_size[1]
        if self._empty_targets is None or self._empty_targets.size != pixels:
            self._empty_targets = np.full(pixels, NONE, np.uint32)
        start = time.perf_counter()
        for name in ("diffuse_depth", "diffuse_index", "reflection_depth", "reflection_index"):
            # write() of a ready array: Buffer.clear(chunk=...) is ten times slower here
            self._out[name].write(self._empty_targets)
        self._timer.timings[label + "splat_CLEAR"] = 1e3 * (time.perf_counter() - start)
        defines: dict[str, object] = {"MAX_FOOTPRINT": f"{settings.max_footprint_px:.3f}"}
        if settings.method == "full":
            defines["WITH_REFLECTION"] = 1
        uniforms = {
            **common,
            "view_proj": tuple(view_proj.T.astype(np.float32).ravel()),
            "near_w": float(camera.near),
            **corner_uniforms(layers, view_proj),
        }
        groups = _groups(layers.width, layers.height)
        for stage in ("DEPTH_PASS", "INDEX_PASS"):
            label_stage = label + "splat_" + stage
            self._run("warp_splat", layers, {**defines, stage: 1}, uniforms, groups, label_stage)

    def _blend(
        self,
        layers: PackedFrame,
        camera: Camera,
        settings: WarpSettings,
        common: dict[str, object],
        width: int,
        height: int,
        label: str,
    ) -> None:
        defines = blend_defines(layers, settings)
        uniforms = {**common, **blend_uniforms(layers, camera, settings, width, height)}
        groups = _groups(width, height)
        glass = settings.method == "full" and layers.glass is not None
        if glass:
            listed = self._glass_list(width * height)
            listed.write(bytes(4))  # none listed yet
        self._run("warp_blend", layers, defines, uniforms, groups, label + "blend")
        if glass:  # the refraction searches, over the glass pixels the blend listed
            more = {**defines, "GLASS_SEARCH": 1}
            self._run_listed("warp_glass", layers, more, uniforms, listed, label + "glass")

    def _glass_list(self, pixels: int) -> moderngl.Buffer:
        """The glass pixels' list (a count, then display and source index per pixel), bound."""
        size = 4 * (1 + 2 * pixels)
        if self._glass_pixels is None or self._glass_pixels.size < size:
            if self._glass_pixels is not None:
                self._glass_pixels.release()
            self._glass_pixels = self.ctx.buffer(reserve=size)
        self._glass_pixels.bind_to_storage_buffer(GLASS_PIXELS_BINDING)
        return self._glass_pixels

    def _read(self, width: int, height: int, timings: dict[str, float]) -> WarpResult:
        color = np.empty((height, width, 4), np.float32)
        diagnostics = np.empty((height, width, 4), np.float32)
        status = np.empty((height, width), np.uint32)
        self._out["color"].read_into(color)
        self._out["diagnostics"].read_into(diagnostics)
        self._out["status"].read_into(status)
        return WarpResult(  # views, not copies: reading back is a third of a warp on 2 cores
            color=color[..., :3],
            status=status,
            steps=diagnostics[..., 0],
            angle=diagnostics[..., 1],
            reflective=diagnostics[..., 3] > 0.5,
            timings_ms=timings,
        )

    def release(self) -> None:
        for slot in self._slots:
            slot.release()
        for buffer in [*self._out.values(), *([self._glass_pixels] if self._glass_pixels else [])]:
            buffer.release()
        self._glass_pixels = None
        for program in self._programs.values():
            program.release()
        self._out, self._programs = {}, {}
        self._out_size = (0, 0)


def _bytes_per_pixel(name: str) -> int:
    return OUT_BYTES_PER_PIXEL.get(name.removeprefix("previous_"), 4)


def _groups(width: int, height: int) -> tuple[int, int]:
    return -(-width // LOCAL_SIZE[0]), -(-height // LOCAL_SIZE[1])
