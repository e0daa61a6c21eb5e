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

Images (moderngl textures, RGBA32F, texel y = image row): ``normal`` xyz = unit normal facing
the viewer (0 on background), w = object id (-1 on background); ``position`` w = distance
along the primary ray (-1 on background). Output: xyz = unit smoothed normal (0 on
background), w = 1 where the pixel was modified, else 0. ``smooth_normals_numpy`` is a numpy
reference of all modes that the shaders match to float rounding.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import moderngl
import numpy as np
from numpy.typing import NDArray

from common.layers import SMOOTHING_MODES
from server.gl import compute_program

__all__ = ["SMOOTHING_MODES", "AwareSettings", "NormalSmoother", "smooth_normals_numpy"]

SHADER_DIR = Path(__file__).parent / "shaders"
LOCAL_SIZE = (32, 8)  # 8x8 is ~2x slower on llvmpipe for the image-bound passes
# Pixels (x, y) one invocation computes; they share their loads (BLOCK, CENTRES in shaders).
PIXELS_PER_INVOCATION = {
    "smooth_aware_prepare": (2, 2),
    "smooth_aware_rows": (2, 1),
    "smooth_aware_columns": (1, 2),
}
MAX_RADIUS = 16  # the shaders unroll their walks
THESIS_STEPS = 15
THESIS_EQUAL = 1e-4
THESIS_BACKGROUND = 1e-3
THESIS_REPEATED = 1e-6
THESIS_PERPENDICULAR_DOT = 0.1
THESIS_PERPENDICULAR_WEIGHT = 0.25
# Flags the aware passes store as 4 * flags on top of a roughness (< 2) in the w channel.
LINK_LEFT, LINK_RIGHT, LINK_UP, LINK_DOWN, VALID = 1, 2, 4, 8, 16
ROW_UP, ROW_DOWN, ROW_VALID = 1, 2, 4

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

    Radius 8 keeps a fully rough 1280x720 frame at ~30 ms on 2 llvmpipe cores (12: ~37 ms).
    """

    radius: int = 8
    sigma: float = 4.0
    depth_step: float = 0.05
    roughness_start: float = 0.02
    roughness_full: float = 0.06

    def __post_init__(self) -> None:
        if not 1 <= self.radius <= MAX_RADIUS:
            raise ValueError(f"radius must be in 1..{MAX_RADIUS}, got {self.radius}")
        if not self.sigma > 0.0:
            raise ValueError(f"sigma must be > 0, got {self.sigma}")
        if not self.depth_step > 0.0:
            raise ValueError(f"depth_step must be > 0, got {self.depth_step}")
        if not 0.0 <= self.roughness_start < self.roughness_full:
            raise ValueError(
                "need 0 <= roughness_start < roughness_full, got "
                f"{self.roughness_start} and {self.roughness_full}"
            )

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
    """Runs the smoothing compute shaders on textures of any size (programs compiled lazily).

    Each pass writes a shader storage buffer that is then copied into a texture: on llvmpipe
    an RGBA32F image store costs ~9 ms per 1280x720 pass, a buffer store and copy ~3 ms.
    """

    def __init__(self, ctx: moderngl.Context, aware: AwareSettings = AwareSettings()) -> None:
        self.ctx = ctx
        self.aware = aware
        self._programs: dict[str, moderngl.ComputeShader] = {}
        self._textures: dict[str, moderngl.Texture] = {}
        self._buffers: dict[str, moderngl.Buffer] = {}
        self._scratch_size: tuple[int, int] | None = None

    def run(
        self,
        mode: str,
        normal_tex: moderngl.Texture,
        position_tex: moderngl.Texture,
        smoothed_tex: moderngl.Texture,
    ) -> None:
        """Dispatches compute shaders; for mode 'off' copy normals through (w = 0).

        ``smoothed_tex`` is complete for any later GL command. Image units 0-1 and storage
        buffer binding 0 are left bound to this smoother's resources.
        """
        check_mode(mode)
        _check_textures(normal_tex, position_tex, smoothed_tex)
        if mode == "aware":
            size = normal_tex.size
            taps, rows = self._texture("taps", size), self._texture("rows", size)
            self._pass("smooth_aware_prepare", [normal_tex, position_tex], taps)
            self._pass("smooth_aware_rows", [taps], rows)
            self._pass("smooth_aware_columns", [normal_tex, rows], smoothed_tex)
        else:
            self._pass(f"smooth_{mode}", [normal_tex], smoothed_tex)

    def release(self) -> None:
        """Free the programs and scratch resources."""
        self._release_scratch()
        for program in self._programs.values():
            program.release()
        self._programs.clear()

    def _pass(self, name: str, inputs: list[moderngl.Texture], output: moderngl.Texture) -> None:
        """Run ``name`` on ``inputs`` (image units 0, 1, ...) and copy its result to ``output``."""
        for unit, texture in enumerate(inputs):
            texture.bind_to_image(unit, read=True, write=False)
        buffer = self._buffer(name, output.size)
        buffer.bind_to_storage_buffer(0)
        per_x, per_y = PIXELS_PER_INVOCATION.get(name, (1, 1))
        groups_x = -(-output.size[0] // (LOCAL_SIZE[0] * per_x))
        groups_y = -(-output.size[1] // (LOCAL_SIZE[1] * per_y))
        self._program(name).run(groups_x, groups_y)
        self.ctx.memory_barrier(moderngl.PIXEL_BUFFER_BARRIER_BIT)
        output.write(buffer)

    def _program(self, name: str) -> moderngl.ComputeShader:
        if name not in self._programs:
            settings = self.aware
            defines = {
                "LOCAL_X": LOCAL_SIZE[0],
                "LOCAL_Y": LOCAL_SIZE[1],
                "RADIUS": settings.radius,
            }
            program = compute_program(self.ctx, SHADER_DIR, name, defines)
            uniforms = {
                "u_depth_step": np.float32(settings.depth_step),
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

    def _texture(self, name: str, size: tuple[int, int]) -> moderngl.Texture:
        self._fit_scratch(size)
        if name not in self._textures:
            self._textures[name] = self.ctx.texture(size, 4, dtype="f4")
        return self._textures[name]

    def _buffer(self, name: str, size: tuple[int, int]) -> moderngl.Buffer:
        self._fit_scratch(size)
        if name not in self._buffers:
            self._buffers[name] = self.ctx.buffer(reserve=16 * size[0] * size[1])
        return self._buffers[name]

    def _fit_scratch(self, size: tuple[int, int]) -> None:
        """Scratch resources live until the image size changes."""
        if self._scratch_size != size:
            self._release_scratch()
            self._scratch_size = size

    def _release_scratch(self) -> None:
        for texture in self._textures.values():
            texture.release()
        for buffer in self._buffers.values():
            buffer.release()
        self._textures.clear()
        self._buffers.clear()
        self._scratch_size = None


def _check_textures(*textures: moderngl.Texture) -> None:
    for texture in textures:
        if texture.components != 4 or texture.dtype != "f4":
            raise ValueError("smoothing textures must be RGBA32F (components=4, dtype='f4')")
        if texture.size != textures[0].size:
            raise ValueError(
                f"smoothing textures differ in size: {textures[0].size}, {texture.size}"
            )


# --- numpy reference of the shaders (same float32 operations in the same order) ---------------


def smooth_normals_numpy(
    mode: str,
    normal: np.ndarray,
    object_id: np.ndarray,
    depth: np.ndarray,
    aware: AwareSettings = AwareSettings(),
) -> tuple[Float32Array, BoolArray]:
    """Numpy reference of the same algorithms: returns (smoothed (H,W,3) float32, modified
    mask (H,W) bool). ``depth`` is the distance along the primary ray, -1 on background."""
    check_mode(mode)
    normal32 = np.asarray(normal, dtype=np.float32)
    ids = np.asarray(object_id, dtype=np.int32)
    depth32 = np.asarray(depth, dtype=np.float32)
    if normal32.ndim != 3 or normal32.shape[2] != 3:
        raise ValueError(f"normal must have shape (H, W, 3), got {normal32.shape}")
    if ids.shape != normal32.shape[:2] or depth32.shape != normal32.shape[:2]:
        raise ValueError("object_id and depth must have shape (H, W) like normal")
    if mode == "off":
        return normal32.copy(), np.zeros(ids.shape, dtype=np.bool_)
    if mode == "thesis":
        return _thesis_numpy(normal32)
    return _aware_numpy(normal32, ids, depth32, aware)


def _shifted(array: NDArray[np.generic], rows: int, cols: int, fill: float) -> np.ndarray:
    """``array[i + rows, j + cols]`` where that is inside the image, else ``fill``."""
    height, width = array.shape[:2]
    out = np.full_like(array, fill)
    if abs(rows) < height and abs(cols) < width:
        target = out[max(0, -rows) : height - max(0, rows), max(0, -cols) : width - max(0, cols)]
        target[...] = array[
            max(0, rows) : height + min(0, rows), max(0, cols) : width + min(0, cols)
        ]
    return out


def _clamped(array: Float32Array, rows: int, cols: int) -> Float32Array:
    """``array[i + rows, j + cols]`` with clamp-to-edge addressing."""
    height, width = array.shape[:2]
    row_index = np.clip(np.arange(height) + rows, 0, height - 1)
    col_index = np.clip(np.arange(width) + cols, 0, width - 1)
    clamped: Float32Array = array[row_index[:, None], col_index[None, :]]
    return clamped


def _dot(a: Float32Array, b: Float32Array) -> Float32Array:
    dots: Float32Array = np.sum(a * b, axis=-1, dtype=np.float32)
    return dots


def _length(v: Float32Array) -> Float32Array:
    return np.sqrt(_dot(v, v))


def _normalized(v: Float32Array) -> Float32Array:
    length = _length(v)[..., None]
    return np.where(length > 0, v / np.where(length > 0, length, 1), 0).astype(np.float32)


def _thesis_numpy(normal: Float32Array) -> tuple[Float32Array, BoolArray]:
    axes = ((1, 0), (-1, 0), (0, 1), (0, -1))  # +row, -row, +col, -col
    background = _length(normal) < THESIS_BACKGROUND
    accumulated = _normalized(normal)
    previous = [_normalized(_clamped(normal, rows, cols)) for rows, cols in axes]
    has_equal = np.zeros(background.shape, dtype=np.bool_)
    for first in previous:
        has_equal |= _length(accumulated - first) <= THESIS_EQUAL
    for step in range(1, THESIS_STEPS + 1):
        samples = [_clamped(normal, rows * step, cols * step) for rows, cols in axes]
        weights = [
            _thesis_weight(sample, before, accumulated)[..., None]
            for sample, before in zip(samples, previous, strict=True)
        ]
        previous = samples
        # As in the thesis: the +col weight scales the -col sample and vice versa.
        accumulated = (
            accumulated
            + samples[0] * weights[0]
            + samples[1] * weights[1]
            + samples[3] * weights[2]
            + samples[2] * weights[3]
        )
    modified = ~background & ~has_equal
    smoothed = np.where(modified[..., None], _normalized(accumulated), normal)
    smoothed[background] = 0.0
    return smoothed.astype(np.float32), modified


def _thesis_weight(
    sample: Float32Array, previous: Float32Array, accumulated: Float32Array
) -> Float32Array:
    weight = np.ones(sample.shape[:2], dtype=np.float32)
    weight[_length(sample) < THESIS_BACKGROUND] = 0.0
    weight[_length(previous - sample) < THESIS_REPEATED] = 0.0
    weight[_dot(accumulated, sample) <= THESIS_PERPENDICULAR_DOT] = THESIS_PERPENDICULAR_WEIGHT
    return weight


def _aware_numpy(
    normal: Float32Array, ids: IntArray, depth: Float32Array, settings: AwareSettings
) -> tuple[Float32Array, BoolArray]:
    weights = settings.weights()
    taps = _prepare_numpy(normal, ids, depth, np.float32(settings.depth_step))
    rows = _walk_numpy(taps, taps[..., :3], (0, 1), (LINK_LEFT, LINK_RIGHT), weights)
    row_flags = ROW_VALID | np.where(_has(taps, LINK_UP), ROW_UP, 0)
    row_flags |= np.where(_has(taps, LINK_DOWN), ROW_DOWN, 0)
    rows[..., 3] += np.float32(4) * row_flags.astype(np.float32)
    rows[~_has(taps, VALID)] = 0.0
    window = _walk_numpy(rows, normal, (1, 0), (ROW_UP, ROW_DOWN), weights)
    valid = _has(rows, ROW_VALID)
    start, full = np.float32(settings.roughness_start), np.float32(settings.roughness_full)
    ramp = np.clip((window[..., 3] - start) / (full - start), 0, 1).astype(np.float32)
    blend = (ramp * ramp * (3 - 2 * ramp))[..., None]
    modified = valid & (blend[..., 0] > 0)
    mixed = normal * (1 - blend) + _normalized(window[..., :3]) * blend
    smoothed = np.where(modified[..., None], _normalized(mixed), normal)
    smoothed[~valid] = 0.0
    return smoothed.astype(np.float32), modified


def _flags(image: Float32Array) -> IntArray:
    flags: IntArray = np.floor(image[..., 3] * np.float32(0.25)).astype(np.int32)
    return flags


def _has(image: Float32Array, flag: int) -> BoolArray:
    return np.asarray((_flags(image) & flag) != 0)


def _roughness(image: Float32Array) -> Float32Array:
    """The roughness stored under the flags in w."""
    return image[..., 3] - np.float32(4) * _flags(image).astype(np.float32)


def _prepare_numpy(
    normal: Float32Array, ids: IntArray, depth: Float32Array, depth_step: np.float32
) -> Float32Array:
    """Pass 1: (normal, roughness + 4 * flags), 0 on background."""
    valid = (ids >= 0) & (depth > 0)
    offsets = {LINK_LEFT: (0, -1), LINK_RIGHT: (0, 1), LINK_UP: (-1, 0), LINK_DOWN: (1, 0)}
    links = {}
    for flag, (rows, cols) in offsets.items():
        other_depth = _shifted(depth, rows, cols, -1.0)
        close = np.abs(other_depth - depth) <= depth_step * np.minimum(depth, other_depth)
        faces = _dot(normal, _shifted(normal, rows, cols, 0.0)) > 0
        same = _shifted(ids, rows, cols, -1) == ids
        links[flag] = valid & same & (other_depth > 0) & close & faces
    neighbour_sum = np.zeros_like(normal)
    for first, second in ((LINK_LEFT, LINK_RIGHT), (LINK_UP, LINK_DOWN)):
        pair = _shifted(normal, *offsets[first], 0.0) + _shifted(normal, *offsets[second], 0.0)
        both = (links[first] & links[second])[..., None]
        neighbour_sum = np.where(both, neighbour_sum + pair, neighbour_sum)
    has_sum = _dot(neighbour_sum, neighbour_sum) > 0
    roughness = np.where(has_sum, _length(normal - _normalized(neighbour_sum)), 0)
    flags = VALID | np.bitwise_or.reduce([np.where(links[f], f, 0) for f in offsets])
    encoded = roughness.astype(np.float32) + np.float32(4) * flags.astype(np.float32)
    taps = np.concatenate([normal, encoded[..., None]], axis=-1)
    taps[~valid] = 0.0
    return taps.astype(np.float32)


def _walk_numpy(
    image: Float32Array,
    facing: Float32Array,
    axis: tuple[int, int],
    links: tuple[int, int],
    weights: Float32Array,
) -> Float32Array:
    """Passes 2 and 3: (weighted normal sum, weighted mean roughness) over the walk along
    ``axis``; ``links`` = (flag a tap needs on the +axis walk, on the -axis walk)."""
    sums = np.concatenate([image[..., :3], _roughness(image)[..., None]], axis=-1) * weights[0]
    weight_sum = np.full(image.shape[:2], weights[0])
    for sign, needed in ((-1, links[1]), (1, links[0])):
        alive = np.ones(image.shape[:2], dtype=np.bool_)
        for distance in range(1, len(weights)):
            tap = _shifted(image, sign * distance * axis[0], sign * distance * axis[1], 0.0)
            alive &= _has(tap, needed)
            weight = np.where(alive & (_dot(facing, tap[..., :3]) > 0), weights[distance], 0)
            weight = weight.astype(np.float32)
            sums[..., :3] += weight[..., None] * tap[..., :3]
            sums[..., 3] += weight * _roughness(tap)
            weight_sum += weight
    sums[..., 3] /= weight_sum
    result: Float32Array = sums.astype(np.float32)
    return result
