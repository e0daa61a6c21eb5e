"""The client warp pipeline against fresh raytraces and the numpy reference in ``reference.py``.

Real GL through EGL, real raytraced layers at 160 x 90. Ground truth for a warped frame is a
fresh raytrace at the display camera (DESIGN.md section 6). The numbers quoted in comments
were measured on llvmpipe (Mesa 22.3.6, 2 cores); the assertions leave headroom below them.

Camera moves: ``moved(c, f)`` shifts eye and target sideways (to the camera's right) by ``f``
times the viewing distance, ``turned(c, deg)`` turns about the world's up axis through the
eye (positive turns left), ``approached(c, f)`` moves the eye ``f`` of the way to the target.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Callable, Iterator
from typing import Any

import moderngl
import numpy as np
import pytest
from numpy.typing import NDArray
from scipy import ndimage

from client.warp import NONE, WarpPipeline, WarpResult, WarpSettings
from common.camera import Camera, guard_band, normalize, pixel_ndc
from common.environment import procedural_sky
from common.layers import LayerSet
from common.scene import Environment, Light, Material, Quad, Scene, Sphere
from server.builtin_scenes import builtin_scene
from server.raytracer import Raytracer
from tests.client import reference

WIDTH, HEIGHT = 160, 90
LIGHT = Light(ambient=0.3)
SKY = Environment(image=procedural_sky(256, 128), source="sky")
STEP_COUNTS = (0, 1, 2, 5, 20, 50)

Image = NDArray[np.float32]
Mask = NDArray[np.bool_]

# --- scenes ------------------------------------------------------------------------------------

FLOOR_MIRROR = Material((0.5, 0.55, 0.6), 0.9)
WALL = Material((0.8, 0.3, 0.2))
WALL_ID = 0  # the wall is the first object of wall_scene
WALL_NORMAL = np.array([0.0, 0.0, 1.0])


def _quad(
    corner: tuple[float, ...], u: tuple[float, ...], v: tuple[float, ...], material: Material
) -> Quad:
    return Quad(np.array(corner, float), np.array(u, float), np.array(v, float), material)


def _sphere(center: tuple[float, float, float], radius: float, material: Material) -> Sphere:
    return Sphere(np.array(center, float), radius, material)


def _scene(name: str, camera: Camera, *objects: Quad | Sphere) -> Scene:
    return Scene(camera=camera, light=LIGHT, environment=SKY, objects=objects, name=name)


def mirror_floor_scene() -> Scene:
    """A planar mirror (the floor y = 0, object 0) under three diffuse spheres and the sky."""
    camera = Camera(eye=np.array([0.0, 2.5, 6.0]), target=np.array([0.0, 0.7, 0.0]))
    return _scene(
        "mirror_floor",
        camera,
        _quad((-6, 0, 6), (12, 0, 0), (0, 0, -12), FLOOR_MIRROR),
        _sphere((0.0, 1.0, 0.0), 1.0, Material((0.9, 0.4, 0.2))),
        _sphere((-2.2, 0.6, -1.5), 0.6, Material((0.2, 0.5, 0.9))),
        _sphere((2.0, 0.8, -2.5), 0.8, Material((0.3, 0.8, 0.3))),
    )


def mirror_ball_scene() -> Scene:
    """A curved mirror: a reflective sphere on a diffuse floor, two diffuse spheres, a wall."""
    camera = Camera(eye=np.array([0.0, 2.2, 5.5]), target=np.array([0.0, 1.0, 0.0]))
    return _scene(
        "mirror_ball",
        camera,
        _quad((-6, 0, 6), (12, 0, 0), (0, 0, -12), Material((0.6, 0.6, 0.55))),
        _sphere((0.0, 1.2, 0.0), 1.2, Material((0.9, 0.9, 0.9), 0.9)),
        _sphere((-2.4, 0.6, -0.5), 0.6, Material((0.2, 0.5, 0.9))),
        _sphere((2.2, 0.7, -1.0), 0.7, Material((0.9, 0.4, 0.2))),
        _quad((-6, 0, -6), (12, 0, 0), (0, 4, 0), Material((0.3, 0.7, 0.4))),
    )


def wall_scene() -> Scene:
    """A diffuse wall z = 0 (3 x 2, facing +Z) before a green back wall z = -6 and the sky."""
    camera = Camera(eye=np.array([0.6, 1.6, 5.0]), target=np.array([0.0, 1.0, 0.0]), fov_y_deg=50.0)
    return _scene(
        "wall",
        camera,
        _quad((-1.5, 0, 0), (3, 0, 0), (0, 2, 0), WALL),
        _quad((-8, -3, -6), (16, 0, 0), (0, 10, 0), Material((0.2, 0.7, 0.3))),
    )


SCENES: dict[str, Callable[[], Scene]] = {
    "thesis": lambda: builtin_scene("thesis"),
    "rough": lambda: builtin_scene("rough"),
    "mirror_floor": mirror_floor_scene,
    "mirror_ball": mirror_ball_scene,
    "wall": wall_scene,
}

# --- camera moves ------------------------------------------------------------------------------


def viewing_distance(camera: Camera) -> float:
    return float(np.linalg.norm(camera.target - camera.eye))


def moved(camera: Camera, right_fraction: float) -> Camera:
    offset = right_fraction * viewing_distance(camera) * camera.basis()[0]
    return dataclasses.replace(camera, eye=camera.eye + offset, target=camera.target + offset)


def turned(camera: Camera, degrees: float) -> Camera:
    angle = np.radians(degrees)
    c, s = np.cos(angle), np.sin(angle)
    rotation = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return dataclasses.replace(camera, target=camera.eye + rotation @ (camera.target - camera.eye))


def approached(camera: Camera, fraction: float) -> Camera:
    return dataclasses.replace(camera, eye=camera.eye + fraction * (camera.target - camera.eye))


# --- metrics -----------------------------------------------------------------------------------


def psnr(image: Image, truth: Image, mask: Mask) -> float:
    """PSNR in dB over the masked pixels, peak 1 (linear RGB)."""
    assert mask.any()
    mse = float(np.mean((image[mask].astype(np.float64) - truth[mask]) ** 2))
    return float(10.0 * np.log10(1.0 / max(mse, 1e-20)))


def near_depth_edges(object_id: NDArray[np.int32], radius: int = 1) -> Mask:
    """Pixels whose object id differs from a 4-neighbour's, grown by ``radius - 1`` pixels:
    a band ``radius`` pixels wide on each side of silhouettes and creases."""
    edges = np.zeros(object_id.shape, bool)
    horizontal = object_id[:, 1:] != object_id[:, :-1]
    vertical = object_id[1:] != object_id[:-1]
    edges[:, 1:] |= horizontal
    edges[:, :-1] |= horizontal
    edges[1:] |= vertical
    edges[:-1] |= vertical
    if radius > 1:
        edges = ndimage.binary_dilation(edges, iterations=radius - 1)
    return np.asarray(edges)


def lambert(material: Material, normal: NDArray[np.float64]) -> NDArray[np.float64]:
    """The diffuse colour of a flat surface under ``LIGHT`` (docs/scenes.md)."""
    light_to = -normalize(np.asarray(LIGHT.direction, float))
    shade = LIGHT.ambient + max(0.0, float(normal @ light_to))
    return np.asarray(material.albedo) * shade * np.asarray(LIGHT.color)


def colour_error(image: Image, colour: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.asarray(np.abs(image - colour).max(axis=-1))


# --- fixtures ----------------------------------------------------------------------------------


@dataclasses.dataclass
class Bench:
    """Raytracers for the test scenes (built on first use) and one warp pipeline."""

    ctx: moderngl.Context
    pipeline: WarpPipeline
    tracers: dict[str, Raytracer] = dataclasses.field(default_factory=dict)
    references: dict[str, LayerSet] = dataclasses.field(default_factory=dict)

    def tracer(self, scene: str) -> Raytracer:
        if scene not in self.tracers:
            self.tracers[scene] = Raytracer(SCENES[scene](), self.ctx)
        return self.tracers[scene]

    def camera(self, scene: str) -> Camera:
        return self.tracer(scene).scene.camera

    def render(
        self, scene: str, camera: Camera, width: int = WIDTH, height: int = HEIGHT, **kw: Any
    ) -> LayerSet:
        return self.tracer(scene).render(camera, width, height, **kw)

    def reference(self, scene: str) -> LayerSet:
        """The scene rendered at its own camera (cached)."""
        if scene not in self.references:
            self.references[scene] = self.render(scene, self.camera(scene))
        return self.references[scene]

    def warp(self, layers: LayerSet, camera: Camera, **settings: Any) -> WarpResult:
        if self.pipeline.layers is not layers:
            self.pipeline.upload(layers)
        return self.pipeline.warp(camera, WIDTH, HEIGHT, WarpSettings(**settings))

    def splat_index(self, target: str) -> NDArray[np.int64]:
        """The last warp's splat winners per display pixel (``reference.NO_INDEX`` for none)."""
        raw = np.frombuffer(self.pipeline._out[f"{target}_index"].read(), np.uint32)
        index = np.where(raw == NONE, reference.NO_INDEX, raw.astype(np.int64))
        return index.reshape(HEIGHT, WIDTH)

    def release(self) -> None:
        self.pipeline.release()
        for tracer in self.tracers.values():
            tracer.release()


@pytest.fixture(scope="module")
def shared_bench(gl_context: moderngl.Context) -> Iterator[Bench]:
    bench = Bench(gl_context, WarpPipeline(gl_context))
    yield bench
    bench.release()


@pytest.fixture
def bench(ctx: moderngl.Context, shared_bench: Bench) -> Bench:
    """The module's bench, with the GL error checks of ``ctx`` around each test."""
    return shared_bench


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


# --- 3. planar mirror under translation --------------------------------------------------------


@pytest.mark.parametrize(
    ("right_fraction", "degrees", "over_diffuse", "over_stale"),
    [
        # Moving right and turning right. Measured PSNR: stale 16.55, diffuse 24.55,
        # full 28.73 dB (+4.2 / +12.2 dB; 29.02 before commit 700b1c1).
        (0.05, -3.0, 3.0, 9.0),
        # The mirror move. Measured: stale 16.51, diffuse 24.74, full 29.35 dB (+4.6 / +12.8).
        (-0.05, 3.0, 3.0, 9.0),
        # Moving right while turning toward the scene, almost an orbit: the stale image
        # stays close. Measured: stale 26.30, diffuse 24.73, full 30.83 dB (+6.1 / +4.5).
        (0.05, 3.0, 4.5, 3.0),
    ],
)
def test_planar_mirror_full_warp_beats_diffuse_and_stale(
    bench: Bench, right_fraction: float, degrees: float, over_diffuse: float, over_stale: float
) -> None:
    layers = bench.reference("mirror_floor")
    camera = turned(moved(bench.camera("mirror_floor"), right_fraction), degrees)
    truth = bench.render("mirror_floor", camera)
    results = {m: bench.warp(layers, camera, method=m) for m in ("stale", "diffuse", "full")}
    full = results["full"]
    mask = ~full.undefined & full.reflective & (truth.reflectivity > 0)
    assert mask.sum() > 0.4 * mask.size  # measured 46-48 % of the image
    scores = {m: psnr(r.color, truth.final, mask) for m, r in results.items()}
    assert scores["full"] > 27.0
    assert scores["full"] - scores["diffuse"] > over_diffuse
    assert scores["full"] - scores["stale"] > over_stale
    assert full.stats()["failed_share"] < 0.03  # measured 0.4-1.5 %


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
    assert float(colour_error(truth.final[wall], colour).max()) < 1e-5  # the scene is as built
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
    wrong = interior & (result.undefined | (error > 1e-3))
    if cracks:
        # Measured: 1-px splats leave cracks, and 37 % (fill farthest: back-wall points seen
        # through them and filled in) or 63 % (fill off: 45 % undefined) of the interior wrong.
        assert wrong.sum() > 0.2 * interior.sum()
    else:
        assert not wrong.any()  # measured 0 pixels
        # Nor does the wall spread: measured one pixel 2 px beyond its outline at a corner.
        outside = ~ndimage.binary_dilation(wall, iterations=2)
        assert not (outside & (error < 1e-3)).any()


# --- 5. curved mirror: search steps and early exit ---------------------------------------------


def curved_mirror_move(bench: Bench) -> tuple[LayerSet, Camera, LayerSet]:
    """The mirror ball's reference, the camera moved 10 % right and turned 5 degrees right,
    and the ground truth there."""
    camera = turned(moved(bench.camera("mirror_ball"), 0.1), -5.0)
    return bench.reference("mirror_ball"), camera, bench.render("mirror_ball", camera)


@pytest.mark.parametrize(
    ("step_rule", "max_ratio"),
    [
        # Measured failed shares over steps 0, 1, 2, 5, 20, 50:
        ("gauss_newton", 0.25),  # 0.526, 0.154, 0.067, 0.066, 0.061, 0.061
        ("normalized", 0.95),  # 0.526, 0.484, 0.481, 0.478, 0.475, 0.472
        ("thesis", 1.0),  # 0.526, 0.490, 0.452, 0.373, 0.233, 0.133
    ],
)
def test_more_steps_never_resolve_fewer_reflections(
    bench: Bench, step_rule: str, max_ratio: float
) -> None:
    layers, camera, _truth = curved_mirror_move(bench)
    failed = [
        bench.warp(layers, camera, steps=steps, step_rule=step_rule).stats()["failed_share"]
        for steps in STEP_COUNTS
    ]
    assert failed[0] > 0.3
    assert all(later <= earlier for earlier, later in itertools.pairwise(failed))
    assert failed[-1] <= max_ratio * failed[0]


def test_early_exit_saves_steps_without_resolving_fewer(bench: Bench) -> None:
    layers, camera, truth = curved_mirror_move(bench)
    results = {early: bench.warp(layers, camera, early_exit=early) for early in (True, False)}
    stats = {early: r.stats() for early, r in results.items()}
    mask = ~results[True].undefined & results[True].reflective & (truth.reflectivity > 0)
    scores = {early: psnr(r.color, truth.final, mask) for early, r in results.items()}
    # Measured (20 steps): mean steps 1.04 vs 3.92, failed share 0.061 for both,
    # PSNR 22.94 vs 23.08 dB (running on past the threshold still refines a little).
    assert stats[True]["reflective_share"] > 0.05  # measured 0.068 (984 pixels)
    assert stats[True]["mean_steps"] < 0.5 * stats[False]["mean_steps"]
    assert stats[True]["failed_share"] <= stats[False]["failed_share"]
    assert scores[True] > scores[False] - 0.5


def test_gauss_newton_resolves_more_than_the_thesis_step(bench: Bench) -> None:
    layers, camera, _truth = curved_mirror_move(bench)
    failed = {
        rule: bench.warp(layers, camera, step_rule=rule).stats()["failed_share"]
        for rule in ("gauss_newton", "normalized", "thesis")
    }
    # Measured (20 steps): gauss_newton 0.061, normalized 0.475, thesis 0.233 (0.522 before
    # commit 700b1c1 scaled the thesis rate to uv units: then it barely moved, as in
    # MEASUREMENTS.md). Only Gauss-Newton is held to an order: the other two rules' relative
    # merit depends on the step scale.
    assert failed["gauss_newton"] <= min(failed["normalized"], failed["thesis"])
    assert failed["gauss_newton"] < 0.5 * failed["thesis"]


# --- 6. the numpy reference --------------------------------------------------------------------


def test_virtual_image_of_a_planar_mirror_is_the_mirror_image(bench: Bench) -> None:
    layers = bench.reference("mirror_floor")
    points = reference.virtual_points(layers)
    on_floor = points.valid & (layers.object_id.ravel() == 0)
    hits = layers.reflected_position.reshape(-1, 3).astype(np.float64)
    finite = on_floor & (points.w == 1.0)
    escaped = on_floor & (points.w == 0.0)
    # Measured: 7019 floor pixels reflect, 686 of them see a sphere; max error 4.8e-7.
    assert finite.sum() > 300 and escaped.sum() > 3000
    up = np.array([0.0, 1.0, 0.0])
    mirrored = reference.mirror_through_plane(hits[finite], np.zeros(3), up)
    np.testing.assert_allclose(points.xyz[finite], mirrored, atol=1e-5)
    np.testing.assert_allclose(points.xyz[escaped], hits[escaped] * [1.0, -1.0, 1.0], atol=1e-6)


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
    pipeline.upload(bench.reference("thesis"))
    for width, height in ((0, HEIGHT), (WIDTH, 8193)):
        with pytest.raises(ValueError, match="resolution"):
            pipeline.warp(camera, width, height)
    pipeline.release()


# --- 8. normal smoothing and detail restoration on the rough object ---------------------------


def test_smoothing_cuts_failed_searches_and_restoration_wins_back_detail(bench: Bench) -> None:
    display = bench.camera("rough")
    camera = turned(moved(display, 0.05), 3.0)
    truth = bench.render("rough", camera)
    bumpy = truth.object_id == 4  # the noise-displaced mirror ball
    plain = bench.render("rough", display)
    smoothed = bench.render("rough", display, smooth_normals="aware")
    unsmoothed_result = bench.warp(plain, camera)
    without = bench.warp(smoothed, camera, restore_detail=False)
    with_detail = bench.warp(smoothed, camera, restore_detail=True)

    def reflective_psnr(result: WarpResult) -> float:
        mask = ~result.undefined & result.reflective & (truth.reflectivity > 0)
        return psnr(result.color, truth.final, mask)

    # Measured at 160x90: failed on the ball 0.41 without smoothing, 0.057 with `aware`;
    # reflective PSNR 23.14 (no smoothing), 22.85 (smoothed), 23.28 (smoothed + restored) dB.
    # (320x180: failed 0.29 -> 0.04; PSNR 25.45, 23.83, 25.02 dB.)
    assert with_detail.failed[bumpy].mean() <= 0.5 * unsmoothed_result.failed[bumpy].mean()
    assert reflective_psnr(with_detail) > reflective_psnr(without) + 0.2
    assert reflective_psnr(with_detail) > reflective_psnr(unsmoothed_result) - 1.5
