"""The GLSL raytracer against analytic geometry computed independently with numpy."""

from __future__ import annotations

import moderngl
import numpy as np
import pytest
import trimesh
from scipy import ndimage

from rwarp.common.camera import Camera, normalize, primary_ray_directions
from rwarp.common.scene import Environment, Light, Material, Mesh, Quad, Scene, Sphere
from rwarp.server.environment import sample_equirect
from rwarp.server.raytracer import Raytracer
from tests.server.reference import ray_quad, ray_sphere, ray_triangles
from tests.server.smoothing_reference import smooth_normals_numpy

WIDTH, HEIGHT = 96, 64
LIGHT = Light(direction=np.array([-0.3, -1.0, -0.5]), color=(0.9, 1.0, 0.8), ambient=0.15)


def pattern_environment() -> Environment:
    """An environment whose colour tells the direction it was looked up in."""
    h, w = 32, 64
    u = (np.arange(w) + 0.5) / w
    v = (np.arange(h) + 0.5) / h
    image = np.zeros((h, w, 3), np.float32)
    image[..., 0] = np.sin(2 * np.pi * u)[None, :] * 0.5 + 0.5
    image[..., 1] = v[:, None]
    image[..., 2] = (np.arange(w)[None, :] + np.arange(h)[:, None]) % 3 / 2.0
    return Environment(image=image, source="pattern")


def shade(albedo: tuple[float, float, float], normals: np.ndarray) -> np.ndarray:
    light_to = -normalize(LIGHT.direction)
    lambert = np.maximum(0.0, normals @ light_to)
    return np.asarray(albedo) * (LIGHT.ambient + lambert)[..., None] * np.asarray(LIGHT.color)


def make_scene(objects: tuple[Sphere | Quad | Mesh, ...], camera: Camera) -> Scene:
    return Scene(camera=camera, light=LIGHT, environment=pattern_environment(), objects=objects)


def render(ctx: moderngl.Context, scene: Scene, smooth: str = "off") -> tuple[Raytracer, object]:
    tracer = Raytracer(scene, ctx)
    layers = tracer.render(scene.camera, WIDTH, HEIGHT, smooth)
    return tracer, layers


def test_sphere_hits_normals_and_shading(ctx: moderngl.Context) -> None:
    camera = Camera.look_at(
        eye=np.array([0.5, 0.8, 4.0]), target=np.array([0.0, 0.0, 0.0]), fov_y_deg=50
    )
    sphere = Sphere(np.array([0.1, -0.2, 0.3]), 1.1, Material((0.9, 0.5, 0.2), 0.0))
    _tracer, layers = render(ctx, make_scene((sphere,), camera))
    dirs = primary_ray_directions(layers.view, layers.proj, WIDTH, HEIGHT)
    t = ray_sphere(np.broadcast_to(camera.eye, dirs.shape), dirs, sphere.center, sphere.radius)
    hit = np.isfinite(t)
    # Pixels whose ray grazes the silhouette may go either way in float32.
    grazing = (
        np.abs(np.linalg.norm(np.cross(dirs, sphere.center - camera.eye), axis=-1) - 1.1) < 2e-4
    )
    assert 0.2 < hit.mean() < 0.8
    np.testing.assert_array_equal((layers.object_id == 0)[~grazing], hit[~grazing])
    np.testing.assert_array_equal(layers.background[~grazing], ~hit[~grazing])
    points = camera.eye + t[..., None] * dirs
    normals = (points - sphere.center) / sphere.radius
    sure = hit & ~grazing
    np.testing.assert_allclose(layers.diffuse_position[sure], points[sure], atol=2e-5)
    np.testing.assert_allclose(layers.normal[sure], normals[sure], atol=2e-5)
    np.testing.assert_allclose(
        layers.diffuse_color[sure], shade(sphere.material.albedo, normals[sure]), atol=2e-5
    )
    # Not reflective: the reflection layers are zero and the final image is the diffuse one.
    assert np.all(layers.reflected_color == 0) and np.all(layers.reflected_position == 0)
    np.testing.assert_array_equal(layers.final, layers.diffuse_color)


def test_misses_look_up_the_environment_along_the_ray(ctx: moderngl.Context) -> None:
    camera = Camera.look_at(
        eye=np.array([0.0, 0.0, 0.0]), target=np.array([0.3, 0.6, -1.0]), fov_y_deg=100
    )
    far_sphere = Sphere(np.array([0.0, -30.0, 0.0]), 1.0, Material())
    _, layers = render(ctx, make_scene((far_sphere,), camera))
    dirs = primary_ray_directions(layers.view, layers.proj, WIDTH, HEIGHT)
    assert layers.background.all()
    np.testing.assert_allclose(layers.diffuse_position, dirs, atol=1e-6)
    expected = sample_equirect(pattern_environment().image, dirs)
    np.testing.assert_allclose(layers.diffuse_color, expected, atol=2e-3)
    assert np.all(layers.object_id == -1) and np.all(layers.normal == 0)
    np.testing.assert_array_equal(layers.final, layers.diffuse_color)


def test_planar_mirror_reflects_to_the_mirror_image(ctx: moderngl.Context) -> None:
    """The reflected hit lies on the sphere, on the line from the eye's mirror image."""
    camera = Camera.look_at(
        eye=np.array([0.0, 1.5, 5.0]), target=np.array([0.0, 0.3, 0.0]), fov_y_deg=60
    )
    mirror = Quad(
        np.array([-6.0, 0.0, 6.0]),
        np.array([12.0, 0.0, 0.0]),
        np.array([0.0, 0.0, -12.0]),
        Material((0.5, 0.5, 0.6), 0.75),
    )
    sphere = Sphere(np.array([0.0, 1.0, 0.0]), 0.8, Material((0.2, 0.8, 0.3), 0.0))
    _, layers = render(ctx, make_scene((mirror, sphere), camera))
    floor = layers.object_id == 0
    assert floor.mean() > 0.3
    np.testing.assert_allclose(
        layers.normal[floor], np.broadcast_to([0, 1, 0], (floor.sum(), 3)), atol=1e-6
    )
    np.testing.assert_allclose(layers.reflectivity[floor], 0.75)
    x = layers.diffuse_position.astype(np.float64)
    incoming = normalize(x - camera.eye)
    reflected = incoming * np.array([1.0, -1.0, 1.0])
    t = ray_sphere(x, reflected, sphere.center, sphere.radius)
    sees_sphere = floor & np.isfinite(t)
    edge = (
        floor
        & ~np.isfinite(t)
        & np.isfinite(ray_sphere(x, reflected, sphere.center, sphere.radius + 2e-3))
    )
    assert sees_sphere.sum() > 50
    np.testing.assert_array_equal(
        ~layers.reflection_escaped[floor & ~edge], sees_sphere[floor & ~edge]
    )
    expected = x + t[..., None] * reflected
    # Where the reflected ray grazes the sphere, float32 rounding moves the hit a lot.
    offset = sphere.center - x
    miss_distance = np.linalg.norm(
        offset - np.sum(offset * reflected, -1)[..., None] * reflected, axis=-1
    )
    clear = sees_sphere & (miss_distance < 0.95 * sphere.radius)
    assert clear.sum() > 0.7 * sees_sphere.sum()
    np.testing.assert_allclose(layers.reflected_position[clear], expected[clear], atol=1e-4)
    # Mirror-image property: mirroring the reflected hit through the floor puts it on the eye ray.
    mirrored = layers.reflected_position[sees_sphere] * np.array([1.0, -1.0, 1.0])
    along = normalize(mirrored - camera.eye)
    np.testing.assert_allclose(along, incoming[sees_sphere], atol=1e-4)
    hit_normals = (expected[sees_sphere] - sphere.center) / sphere.radius
    np.testing.assert_allclose(
        layers.reflected_color[sees_sphere], shade(sphere.material.albedo, hit_normals), atol=1e-4
    )
    # Escaped reflections see the environment along the reflected direction.
    escaped = floor & layers.reflection_escaped & ~edge
    np.testing.assert_allclose(layers.reflected_position[escaped], reflected[escaped], atol=1e-5)
    env = sample_equirect(pattern_environment().image, reflected[escaped])
    np.testing.assert_allclose(layers.reflected_color[escaped], env, atol=3e-3)
    k = layers.reflectivity[..., None]
    np.testing.assert_allclose(
        layers.final, (1 - k) * layers.diffuse_color + k * layers.reflected_color, atol=1e-6
    )


def test_quad_hits_and_object_ids(ctx: moderngl.Context) -> None:
    camera = Camera.look_at(
        eye=np.array([0.2, 0.1, 3.0]), target=np.array([0.0, 0.0, 0.0]), fov_y_deg=70
    )
    back = Quad(
        np.array([-1.5, -1.0, -1.0]),
        np.array([3.0, 0.0, 0.0]),
        np.array([0.0, 2.0, 0.0]),
        Material((0.3, 0.6, 0.9)),
    )
    tilted = Quad(
        np.array([-0.5, -0.5, 0.5]),
        np.array([0.8, 0.2, 0.0]),
        np.array([0.1, 0.7, 0.3]),
        Material((0.9, 0.2, 0.2)),
    )
    _, layers = render(ctx, make_scene((back, tilted), camera))
    dirs = primary_ray_directions(layers.view, layers.proj, WIDTH, HEIGHT)
    origins = np.broadcast_to(camera.eye, dirs.shape)
    t_back = ray_quad(origins, dirs, back.corner, back.edge_u, back.edge_v)
    t_tilted = ray_quad(origins, dirs, tilted.corner, tilted.edge_u, tilted.edge_v)
    expected_id = np.where(
        np.isfinite(t_tilted) & (t_tilted < t_back), 1, np.where(np.isfinite(t_back), 0, -1)
    )
    mismatch = layers.object_id != expected_id
    assert mismatch.mean() < 0.01  # only edge pixels may round differently
    for object_id, quad, t in ((0, back, t_back), (1, tilted, t_tilted)):
        mask = (layers.object_id == object_id) & ~mismatch
        facing = normalize(np.cross(quad.edge_u, quad.edge_v))
        facing = facing * -np.sign(dirs[mask] @ facing)[:, None]
        np.testing.assert_allclose(layers.normal[mask], facing, atol=1e-5)
        np.testing.assert_allclose(
            layers.diffuse_position[mask], (origins + t[..., None] * dirs)[mask], atol=1e-4
        )


def test_mesh_through_bvh_matches_brute_force(ctx: moderngl.Context) -> None:
    sphere_mesh = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    vertices = np.asarray(sphere_mesh.vertices) * np.array([1.0, 0.6, 1.2]) + np.array(
        [0.2, 0.0, -0.5]
    )
    normals = trimesh.Trimesh(vertices, sphere_mesh.faces).vertex_normals
    mesh = Mesh(
        vertices, np.asarray(sphere_mesh.faces), np.asarray(normals), Material((0.7, 0.7, 0.2), 0.3)
    )
    camera = Camera.look_at(
        eye=np.array([1.5, 1.2, 3.0]), target=np.array([0.2, 0.0, -0.5]), fov_y_deg=45
    )
    tracer, layers = render(ctx, make_scene((mesh,), camera))
    assert tracer.packed.counts["triangles"] == len(sphere_mesh.faces)
    dirs = primary_ray_directions(layers.view, layers.proj, WIDTH, HEIGHT).reshape(-1, 3)
    t, index = ray_triangles(np.broadcast_to(camera.eye, dirs.shape), dirs, vertices[mesh.faces])
    hit = (index >= 0).reshape(HEIGHT, WIDTH)
    agree = (layers.object_id == 0) == hit
    assert agree.mean() > 0.995
    sure = hit & agree
    points = (camera.eye + t[:, None] * dirs).reshape(HEIGHT, WIDTH, 3)
    np.testing.assert_allclose(layers.diffuse_position[sure], points[sure], atol=1e-4)
    # The shading normal is interpolated: close to, but not equal to, the face normal.
    face_normals = normalize(
        np.cross(*(np.moveaxis(vertices[mesh.faces][:, 1:] - vertices[mesh.faces][:, :1], 1, 0)))
    )
    assert np.all(np.abs(np.linalg.norm(layers.normal[sure], axis=-1) - 1) < 1e-5)
    cosine = np.sum(layers.normal[sure] * face_normals[index.reshape(HEIGHT, WIDTH)[sure]], axis=-1)
    assert np.all(np.abs(cosine) > 0.9) and np.any(np.abs(cosine) < 0.9999)


def test_rejects_bad_render_arguments(ctx: moderngl.Context) -> None:
    camera = Camera.look_at(eye=np.array([0.0, 0.0, 3.0]), target=np.zeros(3))
    tracer = Raytracer(make_scene((Sphere(np.zeros(3), 1.0),), camera), ctx)
    with pytest.raises(ValueError, match="smooth_normals"):
        tracer.render(camera, 8, 8, "blur")
    with pytest.raises(ValueError, match="resolution"):
        tracer.render(camera, 0, 8)


def test_smoothing_through_the_raytracer(ctx: moderngl.Context) -> None:
    """Smoothing changes the normals the reflection rays use, and only those."""
    from rwarp.server.builtin_scenes import builtin_scene

    thesis = Raytracer(builtin_scene("thesis"), ctx)
    camera = thesis.scene.camera
    plain = thesis.render(camera, 160, 90)
    aware = thesis.render(camera, 160, 90, "aware")
    # Planes and analytic spheres are already smooth: `aware` leaves every normal as it is.
    np.testing.assert_array_equal(aware.reflection_normal, plain.normal)
    # Split passes compile to other float rounding than the fused one: ulps, which curved
    # mirrors amplify to ~2e-5 in a few pixels.
    np.testing.assert_allclose(aware.final, plain.final, atol=1e-4)
    # The thesis's method smooths every pixel without an equal neighbour, so the curved
    # spheres change, and across object borders: planes bleed into the big sphere's rim.
    flawed = thesis.render(camera, 160, 90, "thesis")
    turn = np.degrees(
        np.arccos(np.clip(np.sum(flawed.reflection_normal * plain.normal, -1), -1, 1))
    )
    sphere = plain.object_id == 4
    rim = sphere & ~ndimage.binary_erosion(sphere, iterations=3)
    assert np.median(turn[sphere & ~rim]) > 1.0
    assert np.median(turn[rim]) > 2 * np.median(turn[sphere & ~rim])
    np.testing.assert_array_equal(flawed.normal, plain.normal)  # shading normals untouched

    rough = Raytracer(builtin_scene("rough"), ctx)
    plain = rough.render(rough.scene.camera, 160, 90)
    aware = rough.render(rough.scene.camera, 160, 90, "aware")
    changed = np.linalg.norm(aware.reflection_normal - plain.normal, axis=-1) > 1e-6
    bumpy = plain.object_id == 4
    assert changed[bumpy].mean() > 0.5  # the noise-displaced ball is smoothed ...
    assert not changed[~bumpy].any()  # ... and nothing else
    np.testing.assert_array_equal(aware.diffuse_color, plain.diffuse_color)
    np.testing.assert_allclose(
        np.linalg.norm(aware.reflection_normal[bumpy], axis=-1), 1, atol=1e-5
    )


def test_aware_smoothing_steps_by_the_angle_of_the_view(ctx: moderngl.Context) -> None:
    """A 15 degree view of 90 rows has 6 rows per degree: the smoother walks in steps of 2
    pixels (1/3 degree), which the strided numpy reference reproduces from the frame's own
    normals and depths."""
    from rwarp.server.builtin_scenes import builtin_scene

    rough = Raytracer(builtin_scene("rough"), ctx)
    camera = rough.scene.camera.with_fov(15.0)
    assert rough.smoother.aware.stride_for(90, camera.fov_y_deg) == 2
    aware = rough.render(camera, 160, 90, "aware")
    depth = np.linalg.norm(aware.diffuse_position - camera.eye, axis=-1).astype(np.float32)
    depth[aware.background] = -1.0
    for stride, close in ((2, True), (1, False)):
        expected, _ = smooth_normals_numpy(
            "aware", aware.normal, aware.object_id, depth, rough.smoother.aware, stride
        )
        foreground = ~aware.background
        error = np.abs(aware.reflection_normal - expected)[foreground].max()
        assert (error < 1e-3) == close, (stride, error)
