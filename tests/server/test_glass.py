"""Glass in the raytracer: the numpy reference of the paths against closed forms, then the
GLSL composite against the reference (docs/scenes.md "Glass")."""

from __future__ import annotations

import math

import moderngl
import numpy as np
import pytest

from rwarp.common.camera import Camera, normalize, primary_ray_directions
from rwarp.common.scene import Material, Quad, Sphere
from rwarp.server.raytracer import Raytracer
from rwarp.server.scene_packing import pack_scene, shader_constants
from tests.glass_scenes import box
from tests.server.glass_reference import final_colors, fresnel, refract, trace
from tests.server.test_raytracer import make_scene

GLASS = Material((0.9, 0.9, 0.9), 0.0, 1.0, 1.5)


def unit(*xyz: float) -> np.ndarray:
    return normalize(np.array(xyz, np.float64))


def test_fresnel_at_normal_incidence_past_the_critical_angle_and_at_grazing() -> None:
    assert fresnel(np.array(1.0), 1.0, 1.5) == pytest.approx(0.04)  # ((n - 1) / (n + 1))^2
    assert fresnel(np.array(1.0), 1.5, 1.0) == pytest.approx(0.04)  # the same from inside
    critical = math.asin(1.0 / 1.5)
    assert fresnel(np.array(math.cos(critical + 1e-3)), 1.5, 1.0) == 1.0  # total reflection
    assert fresnel(np.array(math.cos(critical - 1e-3)), 1.5, 1.0) < 1.0
    assert fresnel(np.array(1e-9), 1.0, 1.5) == pytest.approx(1.0, abs=1e-6)  # grazing


def test_snell_and_the_lateral_offset_through_a_slab() -> None:
    theta_i, thickness, ior = math.radians(40.0), 0.5, 1.5
    incoming = np.array([math.sin(theta_i), -math.cos(theta_i), 0.0])
    up = np.array([0.0, 1.0, 0.0])  # the slab's top face, facing the ray
    inside = refract(incoming, up, 1.0 / ior)
    theta_t = math.asin(math.sin(theta_i) / ior)
    assert math.asin(inside[0]) == pytest.approx(theta_t)  # sin(i) = n sin(t)
    leaving = refract(inside, up, ior)  # the bottom face, facing the ray too
    np.testing.assert_allclose(leaving, incoming, atol=1e-12)  # parallel to how it came
    exit_x = thickness * math.tan(theta_t)  # where it leaves the bottom face
    straight_x = thickness * math.tan(theta_i)  # where it would have without the slab
    offset = (straight_x - exit_x) * math.cos(theta_i)  # across the ray
    expected = thickness * math.sin(theta_i - theta_t) / math.cos(theta_t)
    assert offset == pytest.approx(expected)
    assert not refract(
        inside * [3.0, 1.0, 1.0] / np.linalg.norm(inside * [3.0, 1.0, 1.0]), up, ior
    ).any()


def test_a_ray_through_a_sphere_turns_by_twice_the_refraction_angle() -> None:
    sphere = Sphere(np.zeros(3), 1.0, GLASS)
    scene = make_scene((sphere,), Camera.look_at(np.array([0, 0, 5.0]), np.zeros(3)))
    impact = 0.6  # the ray's distance from the centre
    origin, incoming = np.array([impact, 0.0, 5.0]), unit(0, 0, -1)
    t, ids, normal = trace(scene, origin[None], incoming[None])
    assert ids[0] == 0
    inside = refract(incoming, normal[0], 1.0 / 1.5)
    point = origin + t[0] * incoming
    t_out, _, inner_normal = trace(scene, (point - 1e-9 * normal[0])[None], inside[None])
    leaving = refract(inside, inner_normal[0], 1.5)
    theta_i = math.asin(impact)
    theta_t = math.asin(impact / 1.5)
    turned = math.acos(float(np.dot(leaving, incoming)))
    assert turned == pytest.approx(2.0 * (theta_i - theta_t), abs=1e-9)
    assert t_out[0] == pytest.approx(2.0 * math.cos(theta_t), abs=1e-9)  # the chord
    # Through the centre nothing bends.
    np.testing.assert_allclose(refract(incoming, unit(0, 0, 1), 1.0 / 1.5), incoming)


def glass_scene(camera: Camera) -> tuple[Sphere | Quad, ...]:
    wall = Quad(np.array([-3.0, -2.0, -2.0]), np.array([6.0, 0, 0]), np.array([0, 4.0, 0]),
                Material((0.8, 0.3, 0.2), 0.0))  # fmt: skip
    floor = Quad(np.array([-3.0, -1.0, 2.0]), np.array([6.0, 0, 0]), np.array([0, 0, -4.0]),
                 Material((0.2, 0.4, 0.8), 0.3))  # fmt: skip
    ball = Sphere(np.array([-0.6, 0.0, 0.0]), 0.7, GLASS)
    sheet = Quad(np.array([0.4, -1.0, 0.5]), np.array([1.4, 0, 0]), np.array([0, 1.8, 0]),
                 Material((0.9, 0.9, 0.9), 0.2, 0.8, 1.5))  # fmt: skip
    return (wall, floor, ball, sheet)


def test_the_composite_with_glass_is_the_reference_s(ctx: moderngl.Context) -> None:
    camera = Camera.look_at(np.array([0.2, 0.5, 4.0]), np.array([0.0, 0.0, 0.0]), fov_y_deg=45)
    scene = make_scene(glass_scene(camera), camera)
    width, height = 96, 64
    layers = Raytracer(scene, ctx).render(camera, width, height, "off")
    dirs = primary_ray_directions(layers.view, layers.proj, width, height)
    expected = final_colors(scene, camera.eye, dirs)
    error = np.abs(layers.final - expected).max(axis=-1)
    ids = layers.object_id
    assert (ids == 2).sum() > 500 and (ids == 3).sum() > 300  # the ball and the sheet in view
    # float32 against float64: equal but where a path grazes an edge of the scene.
    assert np.mean(error < 2e-3) > 0.98, np.sort(error.ravel())[-20:]
    assert np.mean(error[ids == 2] < 2e-3) > 0.97
    # The glass shows what is behind it, not its own albedo: far from the opaque picture.
    opaque = make_scene(
        (*glass_scene(camera)[:2], Sphere(np.array([-0.6, 0, 0]), 0.7, Material((0.9, 0.9, 0.9)))),
        camera,
    )
    plain = Raytracer(opaque, ctx).render(camera, width, height, "off").final
    assert np.abs(plain - layers.final)[ids == 2].mean() > 0.05


def test_light_still_inside_after_the_fourth_segment_adds_black(ctx: moderngl.Context) -> None:
    """A cube of ior 2.4 (critical angle 24.6°) traps light between its faces: the raytracer
    follows 4 internal segments, as documented, and what is still inside then adds nothing
    (the reference with 12 segments shows more light on many of the cube's pixels)."""
    camera = Camera.look_at(np.array([2.0, 1.5, 3.4]), np.array([0.0, 0.0, 0.0]), fov_y_deg=40)
    dense = Material((0.9, 0.9, 0.9), 0.0, 1.0, 2.4)
    scene = make_scene((*glass_scene(camera)[:2], box((0.0, 0.0, 0.0), (1.2, 1.2, 1.2), dense)),
                       camera)  # fmt: skip
    width, height = 64, 48
    layers = Raytracer(scene, ctx).render(camera, width, height, "off")
    dirs = primary_ray_directions(layers.view, layers.proj, width, height)
    capped = final_colors(scene, camera.eye, dirs)
    longer = final_colors(scene, camera.eye, dirs, segments=12)
    cube = layers.object_id == 2
    assert cube.sum() > 300
    assert np.all(longer >= capped - 1e-9)  # more segments only add light
    cut = cube & (np.abs(longer - capped).max(axis=-1) > 0.02)
    assert cut.sum() > 0.1 * cube.sum(), cut.sum()  # the bound binds on many of them
    error = np.abs(layers.final - capped).max(axis=-1)
    assert np.mean(error[cube] < 2e-3) > 0.95, np.sort(error[cube])[-10:]
    assert np.mean(np.abs(layers.final - longer).max(axis=-1)[cut] < 2e-3) < 0.05


def test_a_scene_without_glass_compiles_the_program_it_always_did() -> None:
    camera = Camera.look_at(np.array([0.2, 0.5, 4.0]), np.zeros(3))
    opaque = [item for item in glass_scene(camera) if item.material.transmission == 0.0]
    constants = shader_constants(pack_scene(make_scene(tuple(opaque), camera)))
    assert "HAS_GLASS" not in constants and "GLASS_DATA" not in constants
    with_glass = shader_constants(pack_scene(make_scene(glass_scene(camera), camera)))
    assert with_glass["HAS_GLASS"] == 1
    assert "vec4(1, 1.5, 0, 0)" in str(with_glass["GLASS_DATA"])  # the ball: a solid
    assert "vec4(0.800000012, 1.5, 1, 0)" in str(with_glass["GLASS_DATA"])  # the sheet
