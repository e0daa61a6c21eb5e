"""Server-side normal smoothing before reflection rays are traced (DESIGN.md section 4).

Reflections traced with smoothed normals vary slowly, so the client's per-pixel search for
the reflected point succeeds on rough surfaces too. Modes:

``off``: the normals are copied through.

``thesis``: the 2015 thesis's four-axis walk with its flaws, as a baseline. It ignores object
ids and depth, so a sphere's normals bleed into the wall behind it, and the weight computed
for the +col sample scales the -col sample and vice versa (``shaders/smooth_thesis.glsl``).

``aware`` (ours): a separable cross-bilateral Gaussian filter that never crosses a surface
border, applied only where the surface is rough. Three compute passes:

1. *Links and roughness.* Adjacent pixels are linked when both are surface pixels of one
   object id, their distances along the primary ray differ by at most ``depth_step`` times
   the nearer one, and their normals face the same side (dot > 0). Roughness is the second
   difference ``|n - normalize(sum of the 4 neighbours)|`` over the axes whose two
   neighbours are both linked: second order in the pixel step, so ~0 on planes and smooth
   curved surfaces (< 0.03 on an analytic sphere of >= 9 px radius, rim included) and large
   on bumps (0.11 for bumps of 8 px wavelength and 30 degree slope).
2. *Rows.* From each pixel walk ``radius`` pixels left and right, stop at the first missing
   link, and sum Gaussian-weighted normals and roughness, skipping taps whose normal faces
   away from the centre normal (dot <= 0). Links join adjacent pixels, so the depth
   tolerance grows with the distance walked: slanted planes are followed, jumps are not.
3. *Columns and blend.* The same walk up and down over the row sums (skipping row sums that
   face away) gives the sum over a (2 radius + 1)^2 Gaussian window of the pixels connected
   to the centre on its own surface, and ``m``, the column-weighted mean of the rows' mean
   roughness. With ``b = smoothstep(roughness_start, roughness_full, m)`` the output is
   ``normalize(mix(n, normalize(window sum), b))``. Where ``b == 0`` the normal is kept bit
   for bit (w = 0), so smooth surfaces are untouched; ``m`` is a window average, so ``b``
   ramps in over ~``sigma`` pixels and there is no seam between the regions.

Every contribution to a pixel comes from its own object id, so one object's output never
depends on another object's normals.

*Stride.* The pixel sizes above are steps of ``stride`` pixels: the passes work on each of
the ``stride**2`` interleaved grids of pixels (row and column mod ``stride`` fixed) as on an
image of its own, with the depth tolerance of a link scaled by ``stride``. The renderer takes
the stride from the view (``AwareSettings.stride_for``: one step spans ~1/3 degree), so a
frame four times as tall is smoothed over the same part of the view at the same cost: at one
pixel per step bumps four times as wide in pixels have second differences 16 times smaller,
stay under ``roughness_start`` and were left alone (1280x720 ``rough``: failed searches on
the bumpy ball 15 % without smoothing, 13.5 % with stride 1, 4.2 % with stride 4).

Buffers (moderngl storage buffers, one float32 vec4 per pixel at ``row * width + col``, row 0
at the top of the image): ``normal`` xyz = unit normal facing the viewer (0 on background),
w = object id (-1 on background); ``position`` xyz = world position, w = distance along the
primary ray (-1 on background). Output: xyz = unit smoothed normal (0 on background), w = 1
where the pixel was modified, else 0. The ``aware`` intermediates live in scratch storage
buffers padded with zero pixels around the image, so the walks read "no link" past the edge
without bounds checks. ``NormalSmoother.run`` binds buffers to storage-buffer bindings 0..4
and leaves them bound there. ``tests.server.smoothing_reference.smooth_normals_numpy`` is a
numpy reference of all modes that the shaders match to float rounding.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import moderngl
import numpy as np
from numpy.typing import NDArray

from rwarp.common.gl import compute_program
from rwarp.common.layers import SMOOTHING_MODES

__all__ = ["SMOOTHING_MODES", "AwareSettings", "NormalSmoother"]

SHADER_DIR = Path(__file__).parent / "shaders"


@dataclass(frozen=True)
class PassShape:
    """Work-group size of a pass and the block of pixels one invocation computes (the pixels
    of a block share their storage-buffer loads; PIXELS_X, PIXELS_Y in the shaders)."""

    local: tuple[int, int]
    pixels: tuple[int, int] = (1, 1)


# llvmpipe (Mesa 22.3) loads storage buffers lane by lane, so the passes are bound by the
# loads per pixel: one invocation computes a block of pixels that share their loads. Median
# ms at 1280x720 on 2 cores (fully rough frame, radius 8), per pass and block (x by y):
# thesis 1x1 93, 2x2 64, 4x4 45; prepare 1x1 15.5, 2x2 10, 4x4 8.4; rows 2x1 18, 4x1 12,
# 8x1 9.2, 16x1 10; columns 1x2 22, 1x4 15, 1x8 12, 1x16 13.6 (1x8 in 8x8 groups: 19).
PASS_SHAPES = {
    "smooth_off": PassShape((32, 8)),
    "smooth_thesis": PassShape((32, 4), (4, 4)),
    "smooth_aware_prepare": PassShape((32, 4), (4, 4)),
    "smooth_aware_rows": PassShape((32, 8), (8, 1)),
    "smooth_aware_columns": PassShape((64, 2), (1, 8)),
}
# Storage-buffer bindings the shaders use; run() leaves them bound.
NORMAL_BINDING, POSITION_BINDING, TAPS_BINDING, ROWS_BINDING, SMOOTHED_BINDING = range(5)
VEC4_BYTES = 16
MAX_RADIUS = 16  # the shaders unroll their walks
MAX_STRIDE = 16
THESIS_STEPS = 15
THESIS_EQUAL = 1e-4
THESIS_BACKGROUND = 1e-3
THESIS_REPEATED = 1e-6
THESIS_PERPENDICULAR_DOT = 0.1
THESIS_PERPENDICULAR_WEIGHT = 0.25
# Flags the aware passes store as 4 * flags on top of a roughness (< 2) in the w channel.
LINK_LEFT, LINK_RIGHT, LINK_UP, LINK_DOWN, VALID = 1, 2, 4, 8, 16
ROW_UP, ROW_DOWN, ROW_VALID = 1, 2, 4
# The two walks of the aware mode are one program, compiled once per direction.
WALK_SOURCES = {
    "smooth_aware_rows": ("smooth_aware_walk", {"ROWS_PASS": 1}),
    "smooth_aware_columns": ("smooth_aware_walk", {"COLUMNS_PASS": 1}),
}


def flag_defines() -> dict[str, object]:
    """The flags and the thesis mode's constants above as the smoothing GLSL ``#define``s
    them, so that they are written only here (the numpy reference reads them too)."""
    flags = {"LINK_LEFT": LINK_LEFT, "LINK_RIGHT": LINK_RIGHT, "LINK_UP": LINK_UP}
    flags |= {"LINK_DOWN": LINK_DOWN, "VALID": VALID, "ROW_UP": ROW_UP, "ROW_DOWN": ROW_DOWN}
    thesis = {
        "WALK_STEPS": THESIS_STEPS,
        "EQUAL_NEIGHBOUR": THESIS_EQUAL,
        "BACKGROUND_LENGTH": THESIS_BACKGROUND,
        "REPEATED_SAMPLE": THESIS_REPEATED,
        "PERPENDICULAR_DOT": THESIS_PERPENDICULAR_DOT,
        "PERPENDICULAR_WEIGHT": THESIS_PERPENDICULAR_WEIGHT,
    }
    return {**flags, "ROW_VALID": ROW_VALID, **thesis}


Float32Array = NDArray[np.float32]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int32]


@dataclass(frozen=True)
class AwareSettings:
    """Tunables of the ``aware`` mode.

    radius: pixels walked along each axis; the window is (2 radius + 1)^2.
    sigma: standard deviation in pixels of the Gaussian spatial weight.
    depth_step: largest relative depth change between two adjacent pixels of one surface.
        0.05 follows planes seen up to ~88.9 degrees from their normal at 1280x720 with a 60
        degree field of view (~72 degrees in a 64-row image) and separates a sphere from a
        wall behind it unless they nearly touch.
    roughness_start: window-mean roughness up to which a normal is left unchanged. Analytic
        spheres of 9 px radius or more stay below 0.012 (5 px: 0.03).
    roughness_full: window-mean roughness from which the window mean replaces the normal;
        reached by bumps of wavelength up to ~10 px (8 px: 0.11, 16 px: 0.03).
    step_deg: the angle one step of the walks and of the roughness measure should span. The
        pixel lengths above are steps: ``stride_for`` turns the angle into a stride in pixels,
        so that the filter covers the same part of the view at any image size (tuned at 180
        rows for 60 degrees: stride 1 there, 2 at 360 rows, 4 at 720).
    stride: a fixed stride in pixels instead of ``step_deg`` (None: from ``step_deg``).

    Radius 8 keeps a fully rough 1280x720 frame at ~30 ms on 2 llvmpipe cores (12: ~38 ms,
    16: ~62 ms).
    """

    radius: int = 8
    sigma: float = 4.0
    depth_step: float = 0.05
    roughness_start: float = 0.02
    roughness_full: float = 0.06
    step_deg: float = 60.0 / 180.0
    stride: int | None = None

    def __post_init__(self) -> None:
        if not 1 <= self.radius <= MAX_RADIUS:
            raise ValueError(f"radius must be in 1..{MAX_RADIUS}, got {self.radius}")
        if not self.step_deg > 0.0:
            raise ValueError(f"step_deg must be > 0, got {self.step_deg}")
        if self.stride is not None and not 1 <= self.stride <= MAX_STRIDE:
            raise ValueError(f"stride must be in 1..{MAX_STRIDE}, got {self.stride}")
        if not self.sigma > 0.0:
            raise ValueError(f"sigma must be > 0, got {self.sigma}")
        if not self.depth_step > 0.0:
            raise ValueError(f"depth_step must be > 0, got {self.depth_step}")
        if not 0.0 <= self.roughness_start < self.roughness_full:
            raise ValueError(
                "need 0 <= roughness_start < roughness_full, got "
                f"{self.roughness_start} and {self.roughness_full}"
            )

    def stride_for(self, height: int, fov_deg: float) -> int:
        """Pixels per step for an image of ``height`` rows spanning ``fov_deg`` vertically:
        ``stride`` if set, else ``step_deg`` in pixels rounded (1 <= stride <= MAX_STRIDE)."""
        if self.stride is not None:
            return self.stride
        pixels = self.step_deg * height / fov_deg
        return int(min(max(round(pixels), 1), MAX_STRIDE))

    def weights(self) -> Float32Array:
        """Gaussian weight of each step 0..radius along an axis."""
        steps = np.arange(self.radius + 1, dtype=np.float64)
        return np.exp(-0.5 * (steps / self.sigma) ** 2).astype(np.float32)


def check_mode(mode: str) -> None:
    """Raise ``ValueError`` unless ``mode`` is one of ``SMOOTHING_MODES``."""
    if mode not in SMOOTHING_MODES:
        raise ValueError(
            f"unknown normal smoothing mode {mode!r}; expected one of {', '.join(SMOOTHING_MODES)}"
        )


class NormalSmoother:
    """Runs the smoothing compute shaders on per-pixel storage buffers of any image size.

    Programs are compiled on first use; the ``aware`` scratch buffers live until the image
    size changes or ``release()``.
    """

    def __init__(self, ctx: moderngl.Context, aware: AwareSettings = AwareSettings()) -> None:
        self.ctx = ctx
        self.aware = aware
        self._programs: dict[str, moderngl.ComputeShader] = {}
        self._scratch: dict[str, moderngl.Buffer] = {}
        self._scratch_size: tuple[int, int, int] | None = None

    def run(
        self,
        mode: str,
        normal_buffer: moderngl.Buffer,
        position_buffer: moderngl.Buffer,
        smoothed_buffer: moderngl.Buffer,
        width: int,
        height: int,
        stride: int = 1,
    ) -> None:
        """Smooth ``normal_buffer`` into ``smoothed_buffer``; mode 'off' copies (w = 0).

        ``stride`` (``aware`` only; ``AwareSettings.stride_for`` picks it from the view) is the
        pixel distance of one step: the passes then work on each of the ``stride**2``
        interleaved grids of pixels on its own, as on an image of its own, with the depth
        tolerance of a link scaled by ``stride``.

        Each buffer holds one float32 vec4 per pixel at ``row * width + col`` (row 0 = top)
        and must have at least ``16 * width * height`` bytes; see the module docstring for
        the channels. ``smoothed_buffer`` must not be an input. Shader writes to the inputs
        issued before the call are seen (a storage barrier comes first), and the output is
        complete for any later GL command (all barrier bits are issued at the end).

        Storage-buffer bindings ``NORMAL_BINDING``..``SMOOTHED_BINDING`` (0..4) are left
        pointing at this call's buffers or the smoother's scratch buffers (which of them
        are rebound depends on the mode): callers must rebind theirs afterwards. No other
        GL state of the caller is touched (no image units or textures).
        """
        check_mode(mode)
        _check_buffers(width, height, normal_buffer, position_buffer, smoothed_buffer)
        if isinstance(stride, bool) or not isinstance(stride, int | np.integer):
            raise ValueError(f"stride must be an integer, got {stride!r}")
        if not 1 <= stride <= MAX_STRIDE or (mode != "aware" and stride != 1):
            raise ValueError(f"stride must be in 1..{MAX_STRIDE} for aware, 1 otherwise")
        self.ctx.memory_barrier(moderngl.SHADER_STORAGE_BARRIER_BIT)
        normal_buffer.bind_to_storage_buffer(NORMAL_BINDING)
        smoothed_buffer.bind_to_storage_buffer(SMOOTHED_BINDING)
        if mode == "aware":
            position_buffer.bind_to_storage_buffer(POSITION_BINDING)
            pad = self._pad(stride)
            size = (width, height, pad)
            taps = self._scratch_buffer("taps", height * (width + 2 * pad), size)
            rows = self._scratch_buffer("rows", (height + 2 * pad) * width, size)
            taps.bind_to_storage_buffer(TAPS_BINDING)
            rows.bind_to_storage_buffer(ROWS_BINDING)
            self._dispatch("smooth_aware_prepare", width, height, stride)
            self.ctx.memory_barrier(moderngl.SHADER_STORAGE_BARRIER_BIT)
            self._dispatch("smooth_aware_rows", width, height, stride)
            self.ctx.memory_barrier(moderngl.SHADER_STORAGE_BARRIER_BIT)
            self._dispatch("smooth_aware_columns", width, height, stride)
        else:
            self._dispatch(f"smooth_{mode}", width, height)
        self.ctx.memory_barrier()

    def release(self) -> None:
        """Free the programs and scratch buffers."""
        self.release_scratch()
        for program in self._programs.values():
            program.release()
        self._programs.clear()

    def _pad(self, stride: int) -> int:
        """Zero pixels around the image in the scratch buffers (the walks' overrun)."""
        rows = PASS_SHAPES["smooth_aware_rows"].pixels[0]
        columns = PASS_SHAPES["smooth_aware_columns"].pixels[1]
        return stride * (self.aware.radius + max(rows, columns))

    def _dispatch(self, name: str, width: int, height: int, stride: int = 1) -> None:
        program = self._program(name)
        program["u_size"] = (width, height)
        if name.startswith("smooth_aware"):
            program["u_stride"] = stride
            program["u_pad"] = self._pad(stride)
            if name == "smooth_aware_prepare":
                program["u_depth_step"] = float(np.float32(self.aware.depth_step * stride))
        shape = PASS_SHAPES[name]
        # Along each axis: blocks of `pixels` pixels `stride` apart, `stride` blocks (one
        # per interleaved grid) per block position.
        invocations_x = -(-width // (shape.pixels[0] * stride)) * stride
        invocations_y = -(-height // (shape.pixels[1] * stride)) * stride
        program.run(-(-invocations_x // shape.local[0]), -(-invocations_y // shape.local[1]))

    def _program(self, name: str) -> moderngl.ComputeShader:
        if name not in self._programs:
            settings, shape = self.aware, PASS_SHAPES[name]
            source, direction = WALK_SOURCES.get(name, (name, {}))
            defines: dict[str, object] = {
                "LOCAL_X": shape.local[0],
                "LOCAL_Y": shape.local[1],
                "PIXELS_X": shape.pixels[0],
                "PIXELS_Y": shape.pixels[1],
                "RADIUS": settings.radius,
                "NORMAL_BINDING": NORMAL_BINDING,
                "POSITION_BINDING": POSITION_BINDING,
                "TAPS_BINDING": TAPS_BINDING,
                "ROWS_BINDING": ROWS_BINDING,
                "SMOOTHED_BINDING": SMOOTHED_BINDING,
                **direction,
                **flag_defines(),
            }
            program = compute_program(self.ctx, SHADER_DIR, source, defines)
            uniforms = {
                "u_roughness_start": np.float32(settings.roughness_start),
                "u_roughness_full": np.float32(settings.roughness_full),
                "u_weights": settings.weights(),
            }
            for uniform_name, value in uniforms.items():
                uniform = program.get(uniform_name, None)
                if isinstance(uniform, moderngl.Uniform):
                    uniform.write(value.tobytes())
            self._programs[name] = program
        return self._programs[name]

    def _scratch_buffer(
        self, name: str, pixels: int, size: tuple[int, int, int]
    ) -> moderngl.Buffer:
        """A zero-filled vec4 scratch buffer for ``size`` = (width, height, pad); the passes
        never write its padding."""
        if self._scratch_size != size:
            self.release_scratch()
            self._scratch_size = size
        if name not in self._scratch:
            self._scratch[name] = self.ctx.buffer(bytes(VEC4_BYTES * pixels))
        return self._scratch[name]

    def release_scratch(self) -> None:
        """Free the scratch buffers (made again at the next run's size)."""
        for buffer in self._scratch.values():
            buffer.release()
        self._scratch.clear()
        self._scratch_size = None


def _check_buffers(width: int, height: int, *buffers: moderngl.Buffer) -> None:
    for side in (width, height):
        if isinstance(side, bool) or not isinstance(side, int | np.integer) or side <= 0:
            raise ValueError(f"image size must be positive integers, got {width!r}x{height!r}")
    needed = VEC4_BYTES * width * height
    names = ("normal_buffer", "position_buffer", "smoothed_buffer")
    for name, buffer in zip(names, buffers, strict=True):
        if buffer.size < needed:
            raise ValueError(
                f"{name} has {buffer.size} bytes; {width}x{height} pixels need {needed} "
                f"(one float32 vec4 per pixel)"
            )
    if buffers[2].glo in (buffers[0].glo, buffers[1].glo):
        raise ValueError("smoothed_buffer must not be an input buffer")
