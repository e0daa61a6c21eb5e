"""Warp geometry: the camera at rest, rotation and the guard band, magnification, the numpy
reference of the splats, settings and hole filling (helpers in ``warp_bench.py``)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from rwarp.client.warp import WarpPipeline, WarpResult, WarpSettings
from rwarp.common.camera import Camera, guard_band, pixel_ndc
from rwarp.common.layers import LayerSet
from tests.client import reference
from tests.client.warp_bench import (
    COLOR_CODE_ERROR,
    HEIGHT,
    WALL,
    WALL_ID,
    WALL_NORMAL,
    WIDTH,
    Bench,
    Mask,
    approached,
    colour_error,
    lambert,
    moved,
    near_depth_edges,
    psnr,
    turned,
)

# --- 1. camera at rest -------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["stale", "diffuse", "full"])
@pytest.mark.parametrize("scene", ["thesis", "rough"])
def test_warp_to_the_reference_camera_reproduces_the_reference(
    bench: Bench, scene: str, method: str
) -> None:
    layers = bench.reference(scene)
    result = bench.warp(layers, bench.camera(scene), method=method)
    # Measured: max abs error 0.0, coverage 1.0, nothing filled, failed or searched.
    assert float(np.abs(result.color - layers.final).max()) <= 1e-6
    stats = result.stats()
    assert stats["coverage"] == 1.0
    assert stats["filled"] == 0.0
    assert not result.failed.any()
    assert float(result.steps.max()) == 0.0
    if method == "full":
        # The search ran (and settled at once) on every reflective pixel, 39.8 % of the image.
        np.testing.assert_array_equal(result.reflective, layers.reflectivity > 0)


# --- 2. pure rotation and the guard band -------------------------------------------------------


def static_surfaces(truth: LayerSet, result: WarpResult) -> Mask:
    """Defined pixels that the ground truth shows as background or a non-reflective surface,
    away from depth edges (where nearest-texel resampling may pick either side)."""
    return ~result.undefined & (truth.reflectivity == 0) & ~near_depth_edges(truth.object_id)


@pytest.mark.parametrize("degrees", [3.0, -3.0])
@pytest.mark.parametrize("method", ["diffuse", "full"])
def test_rotation_matches_a_fresh_raytrace_off_mirrors(
    bench: Bench, method: str, degrees: float
) -> None:
    camera = turned(bench.camera("thesis"), degrees)
    truth = bench.render("thesis", camera)
    result = bench.warp(bench.reference("thesis"), camera, method=method)
    mask = static_surfaces(truth, result)
    error = np.abs(result.color - truth.final).max(axis=-1)
    # Measured (both methods, left / right turn): PSNR 43.53 / 43.56 dB, mean abs error
    # 0.0016 / 0.0017 over 54.6 % of the image; with the depth edges 35.33 / 35.83 dB and
    # 0.0034 / 0.0034; over all defined pixels (mirrors too) 30.18 / 29.70 dB.
    assert psnr(result.color, truth.final, mask) > 38.0
    assert float(error[mask].mean()) < 0.005


@pytest.mark.parametrize("degrees", [3.0, -5.0])
def test_rotation_needs_no_reflection_search(bench: Bench, degrees: float) -> None:
    """From the same eye every ray is a reference ray: the search settles at uvDiff."""
    layers = bench.reference("thesis")
    camera = turned(bench.camera("thesis"), degrees)
    full = bench.warp(layers, camera, method="full")
    diffuse = bench.warp(layers, camera, method="diffuse")
    assert full.reflective.mean() > 0.3  # measured 0.39-0.40
    assert float(full.steps.max()) == 0.0
    assert not full.failed.any()
    assert float(np.abs(full.color - diffuse.color).max()) <= 1e-6  # measured 0.0


@pytest.mark.parametrize("degrees", [3.0, -3.0])
def test_rotation_without_guard_band_leaves_the_turned_side_undefined(
    bench: Bench, degrees: float
) -> None:
    result = bench.warp(bench.reference("thesis"), turned(bench.camera("thesis"), degrees))
    # Measured: coverage 0.979, undefined columns 0-3 (left turn) or 156-159 (right turn):
    # the revealed strip is about 8 px wide, fill_radius 4 covers half of it.
    coverage = result.stats()["coverage"]
    assert 0.95 < coverage < 0.995
    columns = np.flatnonzero(result.undefined.any(axis=0))
    side = columns if degrees > 0 else WIDTH - 1 - columns
    assert side.min() == 0
    assert side.max() < WIDTH // 10


@pytest.mark.parametrize("degrees", [3.0, -5.0])
@pytest.mark.parametrize("method", ["diffuse", "full"])
def test_guard_band_covers_turns_within_its_margin(
    bench: Bench, method: str, degrees: float
) -> None:
    display = bench.camera("thesis")
    # Margin 0.2 at 16:9 and 60 degrees allows a yaw of atan(1.2 t) - atan(t) = 5.2 degrees,
    # t = 16/9 tan(30 deg); hole filling is switched off so that only the band can cover.
    wide, width, height = guard_band(display, WIDTH, HEIGHT, 0.2)
    layers = bench.render("thesis", wide, width, height)
    camera = turned(display, degrees)
    result = bench.warp(layers, camera, method=method, hole_fill="off")
    truth = bench.render("thesis", camera)
    assert result.stats()["coverage"] == 1.0  # measured 1.0 up to 5 degrees, 0.994 at 6
    # Measured 55.06 (3 degrees) and 51.71 dB (-5) over the static surfaces; 36.36 and
    # 37.05 dB with the depth edges.
    assert psnr(result.color, truth.final, static_surfaces(truth, result)) > 38.0


# --- 4. magnification --------------------------------------------------------------------------


@pytest.mark.parametrize("hole_fill", ["farthest", "off"])
@pytest.mark.parametrize(("footprint", "cracks"), [(4.0, False), (0.5, True)])
def test_magnified_wall_has_no_cracks(
    bench: Bench, footprint: float, cracks: bool, hole_fill: str
) -> None:
    """Moving 40 % closer magnifies the wall 1.67 times: 2145 reference pixels cover 6010."""
    camera = approached(bench.camera("wall"), 0.4)
    truth = bench.render("wall", camera)
    wall = truth.object_id == WALL_ID
    colour = lambert(WALL, WALL_NORMAL)
    # The scene is as built (up to the colour codes).
    assert float(colour_error(truth.final[wall], colour).max()) < COLOR_CODE_ERROR
    result = bench.warp(
        bench.reference("wall"),
        camera,
        method="diffuse",
        max_footprint_px=footprint,
        hole_fill=hole_fill,
    )
    error = colour_error(result.color, colour)
    # The 1-px band along the outline follows the reference's silhouette, quantised to
    # reference pixels: 67 of its 312 pixels show the back wall even with footprints.
    interior = ndimage.binary_erosion(wall)
    wrong = interior & (result.undefined | (error > COLOR_CODE_ERROR))
    if cracks:
        # Measured: 1-px splats leave cracks, and 37 % (fill farthest: back-wall points seen
        # through them and filled in) or 63 % (fill off: 45 % undefined) of the interior wrong.
        assert wrong.sum() > 0.2 * interior.sum()
    else:
        assert not wrong.any()  # measured 0 pixels
        # Nor does the wall spread: measured one pixel 2 px beyond its outline at a corner.
        outside = ~ndimage.binary_dilation(wall, iterations=2)
        assert not (outside & (error < COLOR_CODE_ERROR)).any()


# --- 6. the numpy reference --------------------------------------------------------------------


def test_virtual_image_of_a_planar_mirror_is_the_mirror_image(bench: Bench) -> None:
    layers = bench.reference("mirror_floor")
    points = reference.virtual_points(layers)
    on_floor = points.valid & (layers.object_id.ravel() == 0)
    hits = layers.reflected_position.reshape(-1, 3).astype(np.float64)
    finite = on_floor & (points.w == 1.0)
    escaped = on_floor & (points.w == 0.0)
    # Measured: 7019 floor pixels reflect, 686 of them see a sphere. The normals the frame
    # carries are 16-bit octahedral codes, off by up to 1e-4 rad: the virtual image moves by
    # up to 2.2e-4 times the reflected distance (measured at most 9e-5 of it).
    assert finite.sum() > 300 and escaped.sum() > 3000
    up = np.array([0.0, 1.0, 0.0])
    mirrored = reference.mirror_through_plane(hits[finite], np.zeros(3), up)
    surface = layers.diffuse_position.reshape(-1, 3)[finite]
    reach = np.linalg.norm(hits[finite] - surface, axis=-1)
    assert np.all(np.linalg.norm(points.xyz[finite] - mirrored, axis=-1) <= 2.2e-4 * reach + 1e-6)
    np.testing.assert_allclose(points.xyz[escaped], hits[escaped] * [1.0, -1.0, 1.0], atol=2.2e-4)


def reference_points(layers: LayerSet, target: str) -> reference.HomogeneousPoints:
    if target == "diffuse":
        return reference.diffuse_points(layers)
    return reference.virtual_points(layers)


@pytest.mark.parametrize("target", ["diffuse", "reflection"])
@pytest.mark.parametrize(("right_fraction", "degrees"), [(0.0, 0.0), (0.02, 0.0), (0.05, -3.0)])
def test_splats_land_where_numpy_projects_them(
    bench: Bench, target: str, right_fraction: float, degrees: float
) -> None:
    """uvDiff and uvRef per display pixel against a nearest-pixel z-buffer in numpy.

    Footprints are limited to the pixel containing the projection (``max_footprint_px``
    0.5); reflection splats always are.
    """
    layers = bench.reference("mirror_floor")
    camera = turned(moved(bench.camera("mirror_floor"), right_fraction), degrees)
    bench.warp(layers, camera, method="full", max_footprint_px=0.5, hole_fill="off")
    shader = bench.splat_index(target)
    points = reference_points(layers, target)
    projection = reference.project_to_display(points, camera, WIDTH, HEIGHT)
    expected = reference.forward_warp(points, projection, WIDTH, HEIGHT)
    # Measured: identical maps (0 of 14400 pixels differ) in all six cases, at rest too.
    assert (shader == expected).mean() >= 0.999
    landed = np.flatnonzero(shader.ravel() != reference.NO_INDEX)
    assert landed.size > 0.35 * shader.size  # measured 0.88-1.0 diffuse, 0.44-0.49 reflection
    source = shader.ravel()[landed]
    assert projection.visible[source].all()
    rows, cols = np.divmod(landed, WIDTH)
    offset = np.maximum(
        np.abs(rows + 0.5 - projection.row[source]), np.abs(cols + 0.5 - projection.col[source])
    )
    assert float(offset.max()) <= 0.5 + 1e-3  # measured 0.49997: inside its own pixel


def test_diffuse_warp_shows_the_numpy_winner(bench: Bench) -> None:
    layers = bench.reference("mirror_floor")
    camera = moved(bench.camera("mirror_floor"), 0.02)
    result = bench.warp(layers, camera, method="diffuse", max_footprint_px=0.5, hole_fill="off")
    points = reference.diffuse_points(layers)
    winners = reference.forward_warp(
        points, reference.project_to_display(points, camera, WIDTH, HEIGHT), WIDTH, HEIGHT
    )
    hit = winners != reference.NO_INDEX
    np.testing.assert_array_equal(~result.undefined, hit)  # measured 1.0 % undefined
    expected = layers.final.reshape(-1, 3)[winners[hit]]
    np.testing.assert_allclose(result.color[hit], expected, atol=1e-6)


# --- 7. settings, guard-band cropping, hole filling, errors ------------------------------------


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("method", "reflective"),
        ("step_rule", "newton"),
        ("hole_fill", "average"),
        ("steps", -1),
        ("steps", 1001),
        ("threshold_rad", 0.0),
        ("max_footprint_px", 0.25),
        ("fill_radius", 33),
    ],
)
def test_settings_reject_bad_values_naming_the_field(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=field):
        WarpSettings(**{field: value})


@pytest.mark.parametrize("field", ["max_step_px", "thesis_rate"])
def test_settings_reject_non_positive_step_sizes(field: str) -> None:
    with pytest.raises(ValueError, match=f"{field} must be positive"):
        WarpSettings(**{field: 0.0})


def test_stale_with_guard_band_crops_the_reference_centre(bench: Bench) -> None:
    display = bench.camera("thesis")
    wide, width, height = guard_band(display, WIDTH, HEIGHT, 0.2)
    layers = bench.render("thesis", wide, width, height)
    result = bench.warp(layers, turned(display, 4.0), method="stale")  # stale ignores the turn
    top, left = (height - HEIGHT) // 2, (width - WIDTH) // 2
    np.testing.assert_array_equal(
        result.color, layers.final[top : top + HEIGHT, left : left + WIDTH]
    )
    # The same pixels as the plain reference: measured max difference 1.4e-5 (ray rounding).
    np.testing.assert_allclose(result.color, bench.reference("thesis").final, atol=1e-3)


def beyond_reference(layers: LayerSet, camera: Camera) -> Mask:
    """Display pixels whose centre lies outside the reference's field of view (same pose)."""
    x, y = pixel_ndc(WIDTH, HEIGHT)
    display = camera.proj(WIDTH / HEIGHT)
    scale_x = layers.proj[0, 0] / display[0, 0]  # display tan(half fov) / reference's
    scale_y = layers.proj[1, 1] / display[1, 1]
    return np.asarray((np.abs(x * scale_x) > 1.0) | (np.abs(y * scale_y) > 1.0))


def test_stale_counts_pixels_beyond_the_reference_as_undefined(bench: Bench) -> None:
    """A display wider than the reference (75 vs 60 degrees): stale shows black past the
    reference's edge; coverage must not count those pixels (diffuse and full do not)."""
    layers = bench.reference("thesis")
    wider = bench.camera("thesis").with_fov(75.0)
    result = bench.warp(layers, wider, method="stale")
    outside = beyond_reference(layers, wider)
    assert outside.mean() > 0.4  # measured 0.433
    assert not result.color[outside].any()  # black there, as documented
    # Before commit 700b1c1 warp.py cleared the status buffer for stale: coverage 1.0 with
    # 43 % of the image black, which the harness would have scored as fully covered.
    np.testing.assert_array_equal(result.undefined, outside)


def test_hole_fill_off_leaves_more_undefined_than_filling(bench: Bench) -> None:
    layers = bench.reference("thesis")
    camera = turned(moved(bench.camera("thesis"), 0.05), 3.0)
    coverage = {
        fill: bench.warp(layers, camera, method="diffuse", hole_fill=fill).stats()["coverage"]
        for fill in ("farthest", "nearest", "off")
    }
    # Measured: farthest 0.991, nearest 0.991, off 0.948.
    assert coverage["off"] < coverage["farthest"] - 0.02
    assert coverage["nearest"] == coverage["farthest"]  # same candidates, another choice


def test_warp_requires_layers_and_a_valid_resolution(bench: Bench) -> None:
    pipeline = WarpPipeline(bench.ctx)
    camera = bench.camera("thesis")
    with pytest.raises(RuntimeError, match="upload"):
        pipeline.warp(camera, WIDTH, HEIGHT)
    pipeline.upload(bench.packed(bench.reference("thesis")))
    for width, height in ((0, HEIGHT), (WIDTH, 8193)):
        with pytest.raises(ValueError, match="resolution"):
            pipeline.warp(camera, width, height)
    pipeline.release()


def test_the_status_values_reach_the_glsl_as_defines() -> None:
    from rwarp.client.warp import SHADER_DIR
    from rwarp.client.warp_settings import WarpStatus, status_defines
    from rwarp.common.gl import shader_source

    source = shader_source(SHADER_DIR, "warp_blend", status_defines())
    for name, value in (("FILLED", 1), ("UNDEFINED", 2), ("FAILED_BIT", 4)):
        assert f"#define {name} {value}u" in source
        assert f"const uint {name}" not in source, "written twice"
    assert WarpStatus.FILLED | WarpStatus.FAILED == 5
