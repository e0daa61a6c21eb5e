"""The client's warp pipeline: re-project the newest reference layers to the current camera.

``WarpPipeline.upload(layers)`` copies one received ``LayerSet`` into storage buffers (once
per received frame); ``WarpPipeline.warp(camera, width, height)`` runs the compute passes for
one display frame (``client/shaders``):

1. ``warp_splat`` twice (depth, then index): every reference point is splatted with a
   footprint to the display camera, nearest wins; reflective pixels also splat the virtual
   image of their reflected hit (``uvRef``).
2. ``warp_blend``: pixels no point reached take a neighbour's source (hole filling), then
   the method's final colour; ``full`` searches the reflection per pixel (``uvDiff`` and
   ``uvRef`` seed the search).

Methods (``WarpSettings.method``): ``stale`` (the reference shown as is, i.e. plain video
streaming), ``diffuse`` (depth reprojection of the composite, as VR runtimes do) and
``full`` (reflective warping).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, overload

import moderngl
import numpy as np
from numpy.typing import NDArray

from common.camera import Camera
from common.gl import PassTimer, compute_program, create_context
from common.layers import LayerSet

SHADER_DIR = Path(__file__).parent / "shaders"
LOCAL_SIZE = (8, 8)
METHODS = ("stale", "diffuse", "full")
STEP_RULES = ("gauss_newton", "normalized", "thesis")
HOLE_FILLS = ("farthest", "nearest", "off")
NONE = 0xFFFFFFFF
SPLATTED, FILLED, UNDEFINED, FAILED_BIT = 0, 1, 2, 4
# Storage-buffer bindings shared by the warp shaders.
REF_BINDINGS = {
    "position": 0,
    "normal": 1,
    "reflected": 2,
    "diffuse": 3,
    "reflected_color": 4,
    "final": 5,
    "shading_normal": 6,
    "keys": 16,
    "footprint": 17,
}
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


@dataclass(frozen=True)
class WarpSettings:
    """Everything a display frame's warp can be tuned by; all are compared by the harness."""

    method: str = "full"
    steps: int = 20
    threshold_rad: float = 0.03
    step_rule: str = "gauss_newton"
    early_exit: bool = True
    # Early exit once the match is within threshold_rad (None), or within the angle of
    # exit_px display pixels if smaller. Measured (docs/warp.md): exit_px 1 gains 0.6-0.9 dB
    # on thesis/rough at 1280x720 and loses 1.5 dB on a planar mirror, so it is not the default.
    exit_px: float | None = None
    max_step_px: float = 16.0  # Gauss-Newton trust-region radius, in reference pixels
    thesis_rate: float = 1e-5  # the thesis's step: uv (in [0, 1]) -= rate * gradient
    max_footprint_px: float = 4.0  # largest splat half-extent
    hole_fill: str = "farthest"
    fill_radius: int = 4
    restore_detail: bool = True  # only acts on layers rendered with smoothed normals

    def __post_init__(self) -> None:
        checks = [
            (self.method in METHODS, f"method must be one of {METHODS}, got {self.method!r}"),
            (
                self.step_rule in STEP_RULES,
                f"step_rule must be one of {STEP_RULES}, got {self.step_rule!r}",
            ),
            (
                self.hole_fill in HOLE_FILLS,
                f"hole_fill must be one of {HOLE_FILLS}, got {self.hole_fill!r}",
            ),
            (0 <= self.steps <= 1000, f"steps must be in 0..1000, got {self.steps}"),
            (
                0.0 < self.threshold_rad < np.pi,
                f"threshold_rad must be in (0, pi), got {self.threshold_rad}",
            ),
            (0.5 <= self.max_footprint_px <= 16, "max_footprint_px must be in [0.5, 16]"),
            (0 <= self.fill_radius <= 32, f"fill_radius must be in 0..32, got {self.fill_radius}"),
            (self.max_step_px > 0, f"max_step_px must be positive, got {self.max_step_px}"),
            (self.thesis_rate > 0, f"thesis_rate must be positive, got {self.thesis_rate}"),
            (
                self.exit_px is None or self.exit_px > 0,
                f"exit_px must be positive or None, got {self.exit_px}",
            ),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(message)

    def exit_angle(self, camera: Camera, height: int) -> float:
        """The early-exit angle in radians for a display of ``height`` rows through
        ``camera``: ``threshold_rad``, or ``exit_px`` rows' share of the vertical field of
        view if that is smaller."""
        if self.exit_px is None:
            return self.threshold_rad
        pixel = np.radians(camera.fov_y_deg) / height
        return float(min(self.exit_px * pixel, self.threshold_rad))


@dataclass
class WarpResult:
    """One warped display frame with its diagnostics."""

    color: NDArray[np.float32]  # (H, W, 3) linear RGB
    status: NDArray[np.uint32]  # SPLATTED / FILLED / UNDEFINED, | FAILED_BIT
    steps: NDArray[np.float32]  # search steps per pixel (0 where no search ran)
    angle: NDArray[np.float32]  # final search angle in radians (0 where no search ran)
    reflective: NDArray[np.bool_]  # pixels where the reflection search ran
    timings_ms: dict[str, float] = field(default_factory=dict)

    @property
    def failed(self) -> NDArray[np.bool_]:
        return np.asarray((self.status & FAILED_BIT) != 0)

    @property
    def undefined(self) -> NDArray[np.bool_]:
        return np.asarray((self.status & 3) == UNDEFINED)

    def stats(self) -> dict[str, float]:
        pixels = self.status.size
        reflective = int(self.reflective.sum())
        return {
            "coverage": float(1.0 - self.undefined.sum() / pixels),
            "filled": float(((self.status & 3) == FILLED).sum() / pixels),
            "reflective_share": reflective / pixels,
            "failed_share": float(self.failed.sum() / reflective) if reflective else 0.0,
            "mean_steps": float(self.steps[self.reflective].mean()) if reflective else 0.0,
            **{f"{name}_ms": value for name, value in self.timings_ms.items()},
        }


class WarpPipeline:
    """Holds the newest reference layers on the GPU and warps them per display frame."""

    def __init__(self, ctx: moderngl.Context | None = None) -> None:
        self.ctx = ctx or create_context()
        self._programs: dict[tuple[object, ...], moderngl.ComputeShader] = {}
        self._ref: dict[str, moderngl.Buffer] = {}
        self._staging: dict[str, NDArray[np.float32]] = {}
        self._out: dict[str, moderngl.Buffer] = {}
        self._out_size = (0, 0)
        self.layers: LayerSet | None = None
        self._timer = PassTimer(self.ctx)
        self._empty_targets: NDArray[np.uint32] | None = None
        self.upload_ms = 0.0

    def upload(self, layers: LayerSet) -> None:
        """Make ``layers`` the reference that following ``warp`` calls re-project."""
        start = time.perf_counter()
        surface = (~layers.background).astype(np.float32)
        # w: 1 reflected hit, 0 escaped (a direction), -1 the surface does not reflect
        hit = np.where(
            layers.reflectivity > 0, (~layers.reflection_escaped).astype(np.float32), -1.0
        )
        sources: dict[str, tuple[NDArray[np.generic], NDArray[np.generic] | float]] = {
            "position": (layers.diffuse_position, surface),
            "normal": (layers.reflection_normal, layers.reflectivity),
            "reflected": (layers.reflected_position, hit),
            "diffuse": (layers.diffuse_color, layers.reflectivity),
            "reflected_color": (layers.reflected_color, 1.0),
            "final": (layers.final, 1.0),
            "shading_normal": (layers.normal, 0.0),
        }
        data = {name: self._pack(name, xyz, w) for name, (xyz, w) in sources.items()}
        for name, payload in data.items():
            buffer = self._ref.get(name)
            if buffer is not None and buffer.size == payload.nbytes:
                buffer.write(payload)
            else:
                if buffer is not None:
                    buffer.release()
                self._ref[name] = self.ctx.buffer(payload)
        pixels = layers.width * layers.height
        for name, size in (("keys", 8 * pixels), ("footprint", 32 * pixels)):  # scratch
            if name not in self._ref or self._ref[name].size != size:
                if name in self._ref:
                    self._ref[name].release()
                self._ref[name] = self.ctx.buffer(reserve=size)
        self.layers = layers
        self.upload_ms = 1e3 * (time.perf_counter() - start)

    def _pack(
        self, name: str, xyz: NDArray[np.generic], w: NDArray[np.generic] | float
    ) -> NDArray[np.float32]:
        """One vec4 per pixel in a staging array reused between uploads (fresh pages cost)."""
        staging = self._staging.get(name)
        if staging is None or staging.shape[:2] != xyz.shape[:2]:
            staging = self._staging[name] = np.empty((*xyz.shape[:2], 4), np.float32)
        staging[..., :3] = xyz
        staging[..., 3] = w
        return staging

    def _program(self, name: str, defines: dict[str, object]) -> moderngl.ComputeShader:
        key = (name, *sorted(defines.items()))
        if key not in self._programs:
            all_defines = {"LOCAL_X": LOCAL_SIZE[0], "LOCAL_Y": LOCAL_SIZE[1], **defines}
            self._programs[key] = compute_program(self.ctx, SHADER_DIR, name, all_defines)
        return self._programs[key]

    def _outputs(self, width: int, height: int) -> dict[str, moderngl.Buffer]:
        if self._out_size != (width, height):
            for buffer in self._out.values():
                buffer.release()
            self._out = {
                name: self.ctx.buffer(reserve=OUT_BYTES_PER_PIXEL.get(name, 4) * width * height)
                for name in OUT_BINDINGS
            }
            self._out_size = (width, height)
        return self._out

    @overload
    def warp(
        self,
        camera: Camera,
        width: int,
        height: int,
        settings: WarpSettings = ...,
        read: Literal[True] = ...,
    ) -> WarpResult: ...

    @overload
    def warp(
        self,
        camera: Camera,
        width: int,
        height: int,
        settings: WarpSettings = ...,
        *,
        read: Literal[False],
    ) -> None: ...

    def warp(
        self,
        camera: Camera,
        width: int,
        height: int,
        settings: WarpSettings = WarpSettings(),
        read: bool = True,
    ) -> WarpResult | None:
        """Warp the uploaded reference to ``camera`` at ``width`` x ``height``.

        With ``read=False`` nothing is read back: a window draws ``color_buffer()`` instead.
        """
        if self.layers is None:
            raise RuntimeError("upload() a layer set before warping")
        if not (0 < width <= 8192 and 0 < height <= 8192):
            raise ValueError(f"resolution must be within 1..8192, got {width}x{height}")
        layers = self.layers
        out = self._outputs(width, height)
        for name, binding in REF_BINDINGS.items():
            self._ref[name].bind_to_storage_buffer(binding)
        for name, binding in OUT_BINDINGS.items():
            out[name].bind_to_storage_buffer(binding)
        view_proj = camera.proj(width / height) @ camera.view()
        common: dict[str, object] = {
            "ref_size": (layers.width, layers.height),
            "out_size": (width, height),
        }
        timings: dict[str, float] = {}
        self._timer.timings = timings
        if settings.method != "stale":
            self._splat(layers, view_proj, camera, settings, common)
        self._blend(layers, camera, settings, common, width, height)
        if not read:
            return None
        start = time.perf_counter()
        result = self._read(width, height, timings)
        timings["readback"] = 1e3 * (time.perf_counter() - start)
        return result

    def color_buffer(self) -> moderngl.Buffer:
        """The last warp's colour: one vec4 (linear RGB, 1) per pixel, row 0 at the top."""
        if "color" not in self._out:
            raise RuntimeError("warp() a frame before asking for its colour buffer")
        return self._out["color"]

    def _run(
        self,
        name: str,
        defines: dict[str, object],
        uniforms: dict[str, object],
        groups: tuple[int, int],
        label: str,
    ) -> None:
        program = self._program(name, defines)
        for key, value in uniforms.items():
            member = program.get(key, None)
            if isinstance(member, moderngl.Uniform):
                member.value = value
        self._timer.run(label, program, groups)

    def _splat(
        self,
        layers: LayerSet,
        view_proj: NDArray[np.float64],
        camera: Camera,
        settings: WarpSettings,
        common: dict[str, object],
    ) -> None:
        pixels = self._out_size[0] * self._out_size[1]
        if self._empty_targets is None or self._empty_targets.size != pixels:
            self._empty_targets = np.full(pixels, NONE, np.uint32)
        start = time.perf_counter()
        for name in ("diffuse_depth", "diffuse_index", "reflection_depth", "reflection_index"):
            # write() of a ready array: Buffer.clear(chunk=...) is ten times slower here
            self._out[name].write(self._empty_targets)
        self._timer.timings["splat_CLEAR"] = 1e3 * (time.perf_counter() - start)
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
        for stage in ("PROJECT_PASS", "DEPTH_PASS", "INDEX_PASS"):
            self._run("warp_splat", {**defines, stage: 1}, uniforms, groups, "splat_" + stage)

    def _blend(
        self,
        layers: LayerSet,
        camera: Camera,
        settings: WarpSettings,
        common: dict[str, object],
        width: int,
        height: int,
    ) -> None:
        defines: dict[str, object] = {f"METHOD_{settings.method.upper()}": 1}
        if settings.method != "stale":
            radius = 0 if settings.hole_fill == "off" else settings.fill_radius
            rule = "FILL_NEAREST" if settings.hole_fill == "nearest" else "FILL_FARTHEST"
            defines.update({"FILL_RADIUS": radius, rule: 1})
        if settings.method == "full":
            defines.update(
                {
                    "MAX_STEPS": settings.steps,
                    f"STEP_{settings.step_rule.upper()}": 1,
                    "EARLY_EXIT": int(settings.early_exit),
                    "RESTORE_DETAIL": int(
                        settings.restore_detail and layers.smooth_normals != "off"
                    ),
                }
            )
        display_tan = np.array(
            [1.0 / camera.proj(width / height)[0, 0], 1.0 / camera.proj(width / height)[1, 1]]
        )
        ref_tan = np.array([1.0 / layers.proj[0, 0], 1.0 / layers.proj[1, 1]])
        uniforms = {
            **common,
            "eye": tuple(float(v) for v in camera.eye),
            "stale_scale": tuple(float(v) for v in display_tan / ref_tan),
            "threshold_chord": float(2.0 * np.sin(settings.threshold_rad / 2.0)),
            "exit_chord": float(2.0 * np.sin(settings.exit_angle(camera, height) / 2.0)),
            "max_step": float(settings.max_step_px),
            "thesis_rate": float(settings.thesis_rate),
        }
        self._run("warp_blend", defines, uniforms, _groups(width, height), "blend")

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
        for buffer in [*self._ref.values(), *self._out.values()]:
            buffer.release()
        for program in self._programs.values():
            program.release()
        self._ref, self._out, self._programs = {}, {}, {}
        self._out_size = (0, 0)


def pixel_to_ray(layers: LayerSet) -> NDArray[np.float64]:
    """3x3 matrix taking (column, row, 1) at a reference pixel corner to its world ray."""
    proj = layers.proj
    to_camera = np.array(
        [
            [2.0 / (layers.width * proj[0, 0]), 0.0, -1.0 / proj[0, 0]],
            [0.0, -2.0 / (layers.height * proj[1, 1]), 1.0 / proj[1, 1]],
            [0.0, 0.0, -1.0],
        ]
    )
    to_world: NDArray[np.float64] = layers.view[:3, :3].T @ to_camera
    return to_world


def corner_uniforms(layers: LayerSet, view_proj: NDArray[np.float64]) -> dict[str, object]:
    """Uniforms of warp_splat.glsl for reference pixel corners (see its comment)."""
    to_ray = pixel_to_ray(layers)
    rays = {"origin": to_ray[:, 2], "dx": to_ray[:, 0], "dy": to_ray[:, 1]}
    uniforms: dict[str, object] = {"ref_eye": tuple(float(v) for v in layers.eye)}
    for name, ray in rays.items():
        uniforms[f"ray_{name}"] = tuple(float(v) for v in ray)
        uniforms[f"clip_{name}"] = tuple(float(v) for v in view_proj @ np.append(ray, 0.0))
    uniforms["clip_eye"] = tuple(float(v) for v in view_proj @ np.append(layers.eye, 1.0))
    return uniforms


def _groups(width: int, height: int) -> tuple[int, int]:
    return -(-width // LOCAL_SIZE[0]), -(-height // LOCAL_SIZE[1])
