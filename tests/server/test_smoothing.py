"""Normal smoothing: the GPU passes against the numpy reference and analytic scenes.

Scenes are seen by a pinhole camera at the origin looking down -Z (60 degree vertical field
of view): a wall z = -10 (object 0), optionally with analytic height-field bumps, a sphere
in front of it (object 1), or a floor y = -1 under an empty sky (background).
"""

from __future__ import annotations

from collections.abc import Iterator

import moderngl
import numpy as np
import pytest
from numpy.typing import NDArray

from rwarp.server.smoothing import MAX_STRIDE, SMOOTHING_MODES, AwareSettings, NormalSmoother
from tests.server.smoothing_reference import smooth_normals_numpy
from tests.server.smoothing_scenes import (
    HEIGHT,
    WIDTH,
    Array,
    Scene,
    bump_normals,
    dilate,
    floor_scene,
    neighbour_angle_deg,
    rays,
    run_gpu,
    run_gpu_strided,
    wall_scene,
)


@pytest.fixture(scope="module")
def smoother(gl_context: moderngl.Context) -> Iterator[NormalSmoother]:
    smoother = NormalSmoother(gl_context)
    yield smoother
    smoother.release()


# --- tests -------------------------------------------------------------------------------------


def test_unknown_mode_raises_with_the_valid_modes(smoother: NormalSmoother) -> None:
    with pytest.raises(ValueError, match=r"'blur'.*off, thesis, aware"):
        run_gpu(smoother, "blur", wall_scene())
    with pytest.raises(ValueError, match=r"'blur'"):
        smooth_normals_numpy("blur", *wall_scene())


def test_modes_match_the_layer_set_modes() -> None:
    assert SMOOTHING_MODES == ("off", "thesis", "aware")


def test_settings_are_validated() -> None:
    with pytest.raises(ValueError, match="radius"):
        AwareSettings(radius=0)
    with pytest.raises(ValueError, match="roughness_start"):
        AwareSettings(roughness_start=0.2, roughness_full=0.1)


def test_off_copies_normals_through(smoother: NormalSmoother) -> None:
    scene = floor_scene()
    smoothed, modified = run_gpu(smoother, "off", scene)
    assert np.array_equal(smoothed, scene[0])
    assert not modified.any()


@pytest.mark.parametrize("mode", ["thesis", "aware"])
def test_flat_wall_is_left_unchanged(smoother: NormalSmoother, mode: str) -> None:
    scene = wall_scene()
    smoothed, modified = run_gpu(smoother, mode, scene)
    assert np.array_equal(smoothed, scene[0])
    assert not modified.any()


@pytest.mark.parametrize(("radius", "radius_px"), [(1.5, 20), (0.7, 9)])
def test_aware_leaves_an_analytic_sphere_unchanged(
    smoother: NormalSmoother, radius: float, radius_px: float
) -> None:
    scene = wall_scene(sphere=True, sphere_radius=radius)
    assert abs(np.sqrt((scene[1] == 1).sum() / np.pi) - radius_px) < 1
    smoothed, modified = run_gpu(smoother, "aware", scene)
    assert np.array_equal(smoothed, scene[0])
    assert not modified.any()


@pytest.mark.parametrize("wavelength_px", [4, 8])
def test_aware_smooths_bumps_by_a_large_factor(
    smoother: NormalSmoother, wavelength_px: int
) -> None:
    scene = wall_scene(bump_slope=0.6, sphere=True, wavelength_px=wavelength_px)
    smoothed, modified = run_gpu(smoother, "aware", scene)
    wall = scene[1] == 0
    before = neighbour_angle_deg(*_only(scene[0], scene[1], wall))
    after = neighbour_angle_deg(*_only(smoothed, scene[1], wall))
    assert before > 15.0  # neighbouring normals differ a lot
    assert after < before / 20  # measured: 32.1 -> 0.007 (4 px), 16.4 -> 0.016 degrees (8 px)
    assert modified[wall].all()
    assert np.array_equal(smoothed[~wall], scene[0][~wall])  # the smooth sphere is untouched


def test_aware_blends_into_unsmoothed_regions_without_a_seam(smoother: NormalSmoother) -> None:
    bumpy, ids, depth = wall_scene(bump_slope=0.6)
    left = np.arange(WIDTH) < WIDTH // 2
    normal = np.where(left[None, :, None], bumpy, wall_scene()[0])
    smoothed, modified = run_gpu(smoother, "aware", (normal, ids, depth))
    assert modified[:, left].all()
    assert not modified[:, WIDTH // 2 + 8 :].any()  # beyond the window nothing changes
    step_deg = np.degrees(np.arccos(np.clip(np.sum(smoothed[:, 1:] * smoothed[:, :-1], -1), -1, 1)))
    assert step_deg.max() < 0.5  # measured 0.15; the input steps by up to 32 degrees


def test_aware_output_on_an_object_ignores_other_objects(smoother: NormalSmoother) -> None:
    normal, ids, depth = wall_scene(bump_slope=0.6, sphere=True)
    sphere = ids == 1
    changed = normal.copy()
    changed[sphere] = _tilted(normal[sphere], (0.0, 0.8, 0.0))
    changed[~sphere] = _tilted(normal[~sphere], (0.3, 0.0, 0.0))
    first, _ = run_gpu(smoother, "aware", (normal, ids, depth))
    wall_changed, _ = run_gpu(
        smoother, "aware", (np.where(sphere[..., None], normal, changed), ids, depth)
    )
    sphere_changed, _ = run_gpu(
        smoother, "aware", (np.where(sphere[..., None], changed, normal), ids, depth)
    )
    assert np.array_equal(first[sphere], wall_changed[sphere])
    assert np.array_equal(first[~sphere], sphere_changed[~sphere])


def test_aware_does_not_cross_a_depth_discontinuity(smoother: NormalSmoother) -> None:
    normal, ids, depth = wall_scene(bump_slope=0.6)
    right = np.arange(WIDTH) >= WIDTH // 2
    depth = np.where(right[None, :], depth * 1.3, depth).astype(np.float32)  # same object id
    changed = np.where(right[None, :, None], _tilted(normal, (0.0, 0.5, 0.0)), normal)
    first, _ = run_gpu(smoother, "aware", (normal, ids, depth))
    second, _ = run_gpu(smoother, "aware", (changed, ids, depth))
    assert np.array_equal(first[:, ~right], second[:, ~right])
    assert not np.array_equal(first[:, right], second[:, right])


def test_aware_never_turns_a_normal_by_90_degrees_or_more(smoother: NormalSmoother) -> None:
    """Normals that turn 50 degrees per column: taps two columns away face away and are skipped."""
    normal, ids, depth = wall_scene()
    angle = np.radians(50.0) * (np.arange(WIDTH) % 7)
    normal = np.broadcast_to(
        np.stack([np.sin(angle), np.zeros(WIDTH), np.cos(angle)], axis=-1), normal.shape
    ).astype(np.float32)
    smoothed, modified = run_gpu(smoother, "aware", (normal, ids, depth))
    assert modified.any()
    assert (np.sum(smoothed * normal, axis=-1) > 0).all()
    expected, _ = smooth_normals_numpy("aware", normal, ids, depth)
    assert np.abs(smoothed - expected).max() < 1e-5


def test_thesis_bleeds_the_sphere_into_the_wall(smoother: NormalSmoother) -> None:
    normal, ids, depth = wall_scene(bump_slope=0.1, sphere=True)
    sphere = ids == 1
    near_wall = dilate(sphere, 5) & ~sphere
    changed = normal.copy()
    changed[sphere] = _tilted(normal[sphere], (0.0, 0.8, 0.0))
    first, _ = run_gpu(smoother, "thesis", (normal, ids, depth))
    second, _ = run_gpu(smoother, "thesis", (changed, ids, depth))
    bleed_deg = np.degrees(np.arccos(np.clip(np.sum(first * second, axis=-1), -1, 1)))
    assert bleed_deg[near_wall].mean() > 5.0  # measured 11.4 degrees, up to 25
    # Left of the sphere the wall tilts towards the sphere's rim normals (which point -x).
    row = HEIGHT // 2
    left_rim = int(np.flatnonzero(sphere[row]).min())
    band = (slice(row - 5, row + 5), slice(left_rim - 4, left_rim))
    assert abs(normal[band][..., 0].mean()) < 0.01
    assert first[band][..., 0].mean() < -0.08  # measured -0.13
    aware, _ = run_gpu(smoother, "aware", (normal, ids, depth))
    aware_changed, _ = run_gpu(smoother, "aware", (changed, ids, depth))
    assert np.array_equal(aware[~sphere], aware_changed[~sphere])


def test_thesis_also_changes_a_smooth_sphere(smoother: NormalSmoother) -> None:
    """Its trigger (no equal 4-neighbour) fires on every curved pixel."""
    normal, ids, depth = wall_scene(sphere=True)
    sphere = ids == 1
    smoothed, modified = run_gpu(smoother, "thesis", (normal, ids, depth))
    assert modified[sphere].all()
    change_deg = np.degrees(np.arccos(np.clip(np.sum(smoothed * normal, axis=-1), -1, 1)))
    assert change_deg[sphere].mean() > 5.0  # measured 13.6 degrees


@pytest.mark.parametrize("mode", SMOOTHING_MODES)
@pytest.mark.parametrize("scene_name", ["floor", "bumpy wall and sphere"])
def test_gpu_matches_the_numpy_reference(
    smoother: NormalSmoother, mode: str, scene_name: str
) -> None:
    scene = floor_scene() if scene_name == "floor" else wall_scene(bump_slope=0.3, sphere=True)
    smoothed, modified = run_gpu(smoother, mode, scene)
    expected, expected_modified = smooth_normals_numpy(mode, *scene)
    assert np.abs(smoothed - expected).max() < 1e-5
    # A GPU may round a threshold test the other way on a handful of pixels; llvmpipe doesn't.
    assert (modified != expected_modified).mean() < 1e-3
    if mode != "off":
        assert modified.mean() > 0.3


@pytest.mark.parametrize("mode", SMOOTHING_MODES)
def test_background_stays_zero(smoother: NormalSmoother, mode: str) -> None:
    scene = floor_scene()
    background = scene[1] < 0
    assert 0.3 < background.mean() < 0.7
    smoothed, modified = run_gpu(smoother, mode, scene)
    assert not smoothed[background].any()
    assert not modified[background].any()
    lengths = np.linalg.norm(smoothed[~background], axis=-1)
    assert np.abs(lengths - 1).max() < 1e-5


def test_smoother_handles_a_second_image_size(ctx: moderngl.Context) -> None:
    smoother = NormalSmoother(ctx, AwareSettings(radius=4, sigma=2.0))
    try:
        for size in ((40, 24), (37, 21)):
            normal, ids, depth = wall_scene(bump_slope=0.6)
            window = (slice(0, size[1]), slice(0, size[0]))
            normal, ids, depth = normal[window], ids[window], depth[window]
            smoothed, _ = run_gpu(smoother, "aware", (normal, ids, depth))
            expected, _ = smooth_normals_numpy("aware", normal, ids, depth, smoother.aware)
            assert np.abs(smoothed - expected).max() < 1e-5
    finally:
        smoother.release()


@pytest.mark.parametrize(
    ("mode", "radius"), [("off", 8), ("thesis", 8), ("aware", 1), ("aware", 8), ("aware", 16)]
)
def test_images_smaller_than_the_walks_match_the_numpy_reference(
    ctx: moderngl.Context, mode: str, radius: int
) -> None:
    """Walks and per-invocation blocks that reach past every border: outside the image the
    aware passes see no links, the thesis walk clamps to the edge."""
    smoother = NormalSmoother(ctx, AwareSettings(radius=radius, sigma=max(radius / 2, 1.0)))
    normal, ids, depth = wall_scene(bump_slope=0.6, sphere=True)
    try:
        for width, height in ((37, 21), (5, 3), (1, 1), (1, 9), (9, 1)):
            window = (slice(40, 40 + height), slice(56, 56 + width))  # across the sphere's rim
            scene = (normal[window], ids[window], depth[window])
            smoothed, modified = run_gpu(smoother, mode, scene)
            expected, expected_modified = smooth_normals_numpy(mode, *scene, smoother.aware)
            assert np.abs(smoothed - expected).max() < 1e-5, (width, height)
            assert np.array_equal(modified, expected_modified), (width, height)
    finally:
        smoother.release()


@pytest.mark.parametrize("stride", [2, 3])
@pytest.mark.parametrize("scene_name", ["floor", "bumpy wall and sphere"])
def test_strided_gpu_matches_the_numpy_reference(
    smoother: NormalSmoother, stride: int, scene_name: str
) -> None:
    """The reference smooths each interleaved grid as an image of its own; the shaders do it
    with strided indices, blocks that straddle the grids and image sizes no multiple of the
    stride."""
    full = floor_scene() if scene_name == "floor" else wall_scene(bump_slope=0.6, sphere=True)
    for width, height in ((160, 90), (37, 21), (5, 3)):
        scene = (full[0][:height, :width], full[1][:height, :width], full[2][:height, :width])
        smoothed, modified = run_gpu_strided(smoother, scene, stride)
        expected, expected_modified = smooth_normals_numpy("aware", *scene, smoother.aware, stride)
        assert np.abs(smoothed - expected).max() < 1e-5, (width, height)
        assert np.array_equal(modified, expected_modified), (width, height)
        if width == 160:
            assert modified.mean() > 0.3  # measured 0.48-0.51 (floor), 0.91 (wall)


def _wall_at(scale: int, wavelength_px: float) -> Scene:
    """The bumpy wall of ``wall_scene`` (same bumps in the world) imaged at ``scale`` times
    the resolution: ``wavelength_px`` is in pixels of the 160x90 image."""
    d = rays(WIDTH * scale, HEIGHT * scale)
    depth = -10.0 / d[..., 2]
    normal = bump_normals(d * depth[..., None], (0, 1), 2, 0.6, wavelength_px)
    return normal, np.zeros(depth.shape, np.int32), depth.astype(np.float32)


@pytest.mark.parametrize("scale", [2, 4])
def test_stride_keeps_the_smoothing_at_its_scale_in_finer_images(
    smoother: NormalSmoother, scale: int
) -> None:
    """Bumps of 8 px are smoothed away at 160x90; imaged at 2 or 4 times the resolution they
    are 16 or 32 px wide, second differences fall by scale^2 and stride 1 leaves them (the
    harness at 1280x720 saw this), while stride = scale smooths them as at 160x90."""
    base = _wall_at(1, 8)
    base_after = neighbour_angle_deg(run_gpu(smoother, "aware", base)[0], base[1])
    scene = _wall_at(scale, 8)
    before = neighbour_angle_deg(scene[0], scene[1])
    unstrided = neighbour_angle_deg(run_gpu_strided(smoother, scene, 1)[0], scene[1])
    strided, modified = run_gpu_strided(smoother, scene, scale)
    after = neighbour_angle_deg(strided, scene[1])
    # Measured (before -> stride 1 -> stride = scale): 2x 8.30 -> 7.50 -> 0.0022 degrees,
    # 4x 4.17 -> 4.17 (nothing modified) -> 0.0017; 160x90: 16.4 -> 0.0016.
    assert unstrided > 0.8 * before
    assert after < before / 100
    assert after < 2 * base_after + 1e-3
    assert modified.all()


def test_stride_for_turns_the_step_angle_into_pixels() -> None:
    settings = AwareSettings()
    assert [settings.stride_for(rows, 60.0) for rows in (90, 180, 360, 720, 1080)] == [
        1,
        1,
        2,
        4,
        6,
    ]
    assert settings.stride_for(720, 30.0) == 8  # a narrower view: more pixels per degree
    assert settings.stride_for(100_000, 10.0) == MAX_STRIDE
    assert AwareSettings(stride=3).stride_for(720, 60.0) == 3
    assert AwareSettings(step_deg=0.25).stride_for(720, 60.0) == 3
    with pytest.raises(ValueError, match="stride"):
        AwareSettings(stride=0)
    with pytest.raises(ValueError, match="step_deg"):
        AwareSettings(step_deg=0.0)


def test_stride_is_checked(smoother: NormalSmoother) -> None:
    scene = wall_scene()
    with pytest.raises(ValueError, match="stride"):
        run_gpu_strided(smoother, scene, 0)
    with pytest.raises(ValueError, match="stride"):
        run_gpu_strided(smoother, scene, MAX_STRIDE + 1)
    buffers = [smoother.ctx.buffer(reserve=16 * WIDTH * HEIGHT) for _ in range(3)]
    try:
        with pytest.raises(ValueError, match="stride"):
            smoother.run("thesis", *buffers, WIDTH, HEIGHT, 2)
    finally:
        for buffer in buffers:
            buffer.release()


def test_buffers_must_hold_a_vec4_per_pixel(ctx: moderngl.Context) -> None:
    smoother = NormalSmoother(ctx)
    normal, smoothed = (ctx.buffer(reserve=16 * 8 * 9) for _ in range(2))
    position = ctx.buffer(reserve=16 * 8 * 8)
    short = ctx.buffer(reserve=16 * 8 * 8 - 4)
    try:
        with pytest.raises(ValueError, match=r"smoothed_buffer has 1020 bytes.*8x8.*1024"):
            smoother.run("off", normal, position, short, 8, 8)
        with pytest.raises(ValueError, match=r"position_buffer has 1024 bytes.*8x9.*1152"):
            smoother.run("aware", normal, position, smoothed, 8, 9)
        with pytest.raises(ValueError, match="positive"):
            smoother.run("thesis", normal, position, smoothed, 0, 8)
        with pytest.raises(ValueError, match="positive"):
            smoother.run("thesis", normal, position, smoothed, 8, -1)
        with pytest.raises(ValueError, match="must not be an input"):
            smoother.run("thesis", normal, position, normal, 8, 8)
        with pytest.raises(ValueError, match=r"'blur'"):
            smoother.run("blur", normal, position, smoothed, 8, 8)
        smoother.run("off", normal, position, smoothed, 4, 4)  # larger buffers are fine
    finally:
        for buffer in (normal, position, smoothed, short):
            buffer.release()
        smoother.release()


def _only(
    normal: Array, ids: NDArray[np.int32], keep: NDArray[np.bool_]
) -> tuple[Array, NDArray[np.int32]]:
    return normal, np.where(keep, ids, -1).astype(np.int32)


def _tilted(normal: Array, towards: tuple[float, float, float]) -> Array:
    tilted = normal + np.asarray(towards, dtype=np.float32)
    unit: Array = (tilted / np.linalg.norm(tilted, axis=-1, keepdims=True)).astype(np.float32)
    return unit
