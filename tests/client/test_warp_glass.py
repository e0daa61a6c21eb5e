"""The warp of refracted light (docs/layers.md "Refraction") against raytraced ground truth on
the refractive pixels: exact at rest, and after camera moves better than keeping the
refraction on the surface (``diffuse``) for a sphere, a slab, a thick block and a sheet."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import moderngl
import numpy as np
import pytest

from rwarp.client.warp import WarpPipeline, WarpSettings
from rwarp.client.warp_textures import GLASS_IMAGES
from rwarp.common.camera import Camera, guard_band, start_camera
from rwarp.common.packed_frame import TRANSMISSIVE_BIT
from rwarp.harness.metrics import psnr
from rwarp.harness.paths import harness_path
from rwarp.server.builtin_scenes import builtin_scene
from rwarp.server.raytracer import Raytracer
from rwarp.server.scene_loader import load_scene_file
from tests.common.codec_cases import orbit_frames
from tests.glass_scenes import glass_camera, glass_room

WIDTH, HEIGHT = 192, 108
ROOT = Path(__file__).resolve().parents[2]


def moved(camera: Camera, share: float, degrees: float) -> Camera:
    """The camera moved sideways by ``share`` of its distance to the target and turned."""
    distance = float(np.linalg.norm(camera.target - camera.eye))
    right = camera.basis()[0]
    eye = camera.eye + share * distance * right
    turn = math.radians(degrees)
    forward = camera.target - camera.eye
    rotation = np.array(
        [[math.cos(turn), 0, math.sin(turn)], [0, 1, 0], [-math.sin(turn), 0, math.cos(turn)]]
    )
    return Camera.look_at(eye, eye + rotation @ forward, fov_y_deg=camera.fov_y_deg)


@pytest.fixture(scope="module")
def warped(gl_context: moderngl.Context) -> dict[str, dict[tuple[float, float], dict[str, float]]]:
    """Refractive-pixel PSNR per scene, move and method."""
    scores: dict[str, dict[tuple[float, float], dict[str, float]]] = {}
    for kind in ("sphere", "slab", "mesh", "sheet"):
        camera = glass_camera()
        scene = glass_room(kind, camera)
        tracer = Raytracer(scene, gl_context)
        pipeline = WarpPipeline(gl_context)
        pipeline.upload(tracer.render_packed(camera, WIDTH, HEIGHT, "off", "lossless"))
        glass_id = len(scene.objects) - 1
        scores[kind] = {}
        for move in ((0.0, 0.0), (0.05, 3.0), (0.1, 6.0)):
            target = moved(camera, *move)
            truth = tracer.render(target, WIDTH, HEIGHT, "off")
            on_glass = truth.object_id == glass_id
            scores[kind][move] = {}
            for method in ("stale", "diffuse", "full"):
                result = pipeline.warp(target, WIDTH, HEIGHT, WarpSettings(method))
                mask = on_glass & ~result.undefined
                scores[kind][move][method] = psnr(result.color, truth.final, mask)
        pipeline.release()
        tracer.release()
    return scores


@pytest.mark.parametrize("kind", ["sphere", "slab", "mesh", "sheet"])
def test_the_warp_is_exact_at_rest(warped: dict, kind: str) -> None:  # type: ignore[type-arg]
    assert warped[kind][(0.0, 0.0)]["full"] > 50.0  # measured 58-60 dB: the words' last bits


# The least gains over diffuse and over stale, dB. Measured at 192x108, 5 % + 3 deg / 10 % +
# 6 deg: sphere 3.2 / 4.6 over diffuse, 5.2 / 6.4 over stale (1.5 / 2.0 and 3.5 / 3.8 when
# the exit was the nearest stored one: its outer ring leaves where no reference path did);
# slab 5.6 / 5.4, 4.7 / 5.3; the thick water block 6.1 / 5.5, 5.0 / 4.4 (2.5 / 2.7, 1.4 / 1.6
# when the paths that reflect totally off its floor were held, not unfolded); the sheet 9.9 /
# 14.6, 8.9 / 14.0 (5.3 / 6.0, 4.4 / 5.4 when the light behind it came from the stored ends
# alone, not from where the reference sees the ray meet the wall).
GAINS = {"sphere": (2.3, 4.0), "slab": (4.4, 4.1), "mesh": (4.8, 3.8), "sheet": (8.0, 7.0)}


@pytest.mark.parametrize("kind", ["sphere", "slab", "mesh", "sheet"])
@pytest.mark.parametrize("move", [(0.05, 3.0), (0.1, 6.0)])
def test_full_beats_the_refraction_kept_on_the_surface(
    warped: dict,
    kind: str,
    move: tuple[float, float],  # type: ignore[type-arg]
) -> None:
    found = warped[kind][move]
    over_diffuse, over_stale = GAINS[kind]
    assert found["full"] > found["diffuse"] + over_diffuse, found
    assert found["full"] > found["stale"] + over_stale, found


def test_a_small_sphere_seen_from_the_harness_camera(gl_context: moderngl.Context) -> None:
    """bench/scenes/small_glass_sphere.json (the glass sphere of glass_sphere.json at half its
    size) at 320x180, the reference 0.19 s behind on the harness's orbit: the image through it
    is many times denser than its texels, and the light that leaves is looked up where the
    reference sees the leaving ray meet the room (measured +3.8 / +5.1 / +4.9 dB over diffuse;
    +1.5 / +2.4 / +2.0 from the stored ends alone)."""
    scene = load_scene_file(ROOT / "bench" / "scenes" / "small_glass_sphere.json")
    tracer = Raytracer(scene, gl_context)
    pipeline = WarpPipeline(gl_context)
    orbit = harness_path("orbit", start_camera())
    glass_id = len(scene.objects) - 1
    for t in (0.4, 0.8, 1.2):
        camera, width, height = guard_band(orbit.at(t - 0.19), 320, 180, 0.2)
        pipeline.upload(tracer.render_packed(camera, width, height, "off", "lossless"))
        truth = tracer.render(orbit.at(t), 320, 180, "off")
        found = {}
        for method in ("diffuse", "full"):
            result = pipeline.warp(orbit.at(t), 320, 180, WarpSettings(method))
            mask = (truth.object_id == glass_id) & ~result.undefined
            assert mask.sum() > 150
            found[method] = psnr(result.color, truth.final, mask)
        assert found["full"] > found["diffuse"] + 3.0, (t, found)
    pipeline.release()
    tracer.release()


def test_the_built_in_glass_room_is_exact_at_rest(gl_context: moderngl.Context) -> None:
    """At the reference camera every glass pixel keeps the light its own stored path brought,
    also where the leaving ray's march would step over the surface that path ended on (near
    the panels' edges seen through the sphere: 4 of its 2643 glass pixels wrong, 39.4 dB, when
    the march was taken over a stored path that explains the ray)."""
    scene = builtin_scene("glass")
    tracer = Raytracer(scene, gl_context)
    pipeline = WarpPipeline(gl_context)
    camera = start_camera()
    reference, width, height = guard_band(camera, 320, 180, 0.2)
    pipeline.upload(tracer.render_packed(reference, width, height, "off", "lossless"))
    truth = tracer.render(camera, 320, 180, "off")
    result = pipeline.warp(camera, 320, 180, WarpSettings("full"))
    glass = [i for i, item in enumerate(scene.objects) if item.material.transmission > 0]
    mask = np.isin(truth.object_id, glass) & ~result.undefined
    assert mask.sum() > 2000
    assert psnr(result.color, truth.final, mask) > 50.0  # measured 58.8 dB
    pipeline.release()
    tracer.release()


def test_fresnel_is_recomputed_for_the_new_view(gl_context: moderngl.Context) -> None:
    """A sheet between two plain walls: every glass pixel shows F·R + (1 - F)·T with R the
    wall before it, T the wall behind, F Fresnel's share for the view angle there. Orbiting
    from 55° to 70° off the sheet's normal raises F; the warp must show the new F, not the
    reference's (which is off by well over the tolerance on the same points)."""
    from rwarp.common.camera import primary_ray_directions
    from rwarp.common.scene import Light, Material, Quad
    from tests.server.glass_reference import fresnel
    from tests.server.test_raytracer import make_scene

    def eye_at(degrees: float) -> np.ndarray:
        return 4.0 * np.array(
            [math.sin(math.radians(degrees)), 0.3, math.cos(math.radians(degrees))]
        )

    def wall(z: float, albedo: float) -> Quad:
        return Quad(np.array([-1e3, -1e3, z]), np.array([2e3, 0, 0]), np.array([0, 2e3, 0]),
                    Material((albedo,) * 3, 0.0))  # fmt: skip

    sheet = Quad(np.array([-1.0, -1.0, 0.0]), np.array([2.0, 0, 0]), np.array([0, 2.0, 0]),
                 Material((0.9, 0.9, 0.9), 0.0, 1.0, 1.5))  # fmt: skip
    reference = Camera.look_at(eye_at(55.0), np.zeros(3), fov_y_deg=40)
    scene = make_scene((wall(-3.0, 0.1), wall(10.0, 0.9), sheet), reference)
    # Light travelling along +z: the wall before the sheet lit, the one behind it in shade.
    scene = dataclasses.replace(scene, light=Light(np.array([0.0, 0.0, 1.0]), ambient=0.1))
    tracer = Raytracer(scene, gl_context)
    pipeline = WarpPipeline(gl_context)
    frame, width, height = guard_band(reference, WIDTH, HEIGHT, 0.2)
    pipeline.upload(tracer.render_packed(frame, width, height, "off", "lossless"))
    target = Camera.look_at(eye_at(70.0), np.zeros(3), fov_y_deg=40)
    truth = tracer.render(target, WIDTH, HEIGHT, "off")
    result = pipeline.warp(target, WIDTH, HEIGHT, WarpSettings("full"))
    on_sheet = (truth.object_id == 2) & ~result.undefined
    assert on_sheet.sum() > 1000
    through = truth.diffuse_color[truth.object_id == 0].mean(axis=0)  # the walls are plain
    before = truth.reflected_color[on_sheet].mean(axis=0)
    points = truth.diffuse_position[on_sheet].astype(np.float64)
    dirs = primary_ray_directions(truth.view, truth.proj, WIDTH, HEIGHT)[on_sheet]
    new_f = fresnel(np.abs(dirs[:, 2]), 1.0, 1.5)
    seen_before = points - reference.eye
    old_f = fresnel(np.abs(seen_before[:, 2]) / np.linalg.norm(seen_before, axis=-1), 1.0, 1.5)
    expected = new_f[:, None] * before + (1.0 - new_f)[:, None] * through
    kept = old_f[:, None] * before + (1.0 - old_f)[:, None] * through
    np.testing.assert_allclose(truth.final[on_sheet], expected, atol=2e-3)  # the closed form
    assert np.mean(np.abs(kept - expected).max(axis=-1) > 0.03) > 0.9  # the test can tell
    error = np.abs(result.color[on_sheet] - expected).max(axis=-1)
    assert np.mean(error < 0.01) > 0.97, np.sort(error)[-10:]
    pipeline.release()
    tracer.release()


def test_reused_textures_hold_only_the_new_frames_glass_paths(
    gl_context: moderngl.Context,
) -> None:
    """The decoded glass images are cleared only when made (client/warp_textures.py); the
    paths of the glass frame a slot held before are reset texel by texel. The built-in room
    from an orbit 20° a frame, a frame without glass between (the two slots take turns: the
    last frame reuses the first's textures, past the one without glass): the last two frames'
    images and warps must be what a fresh pipeline makes of them alone."""
    glass = orbit_frames(gl_context, 5, 20.0, 96, 54, "glass")
    frames = [*glass[:2], orbit_frames(gl_context, 3, 20.0, 96, 54, "thesis")[2], *glass[3:]]
    flags = [frame.planes["id_flags"] & np.uint32(TRANSMISSIVE_BIT) for frame in frames]
    assert np.sum((flags[0] != 0) & (flags[4] == 0)) > 50  # old paths where the new has none
    reused = WarpPipeline(gl_context)
    for frame in frames:
        reused.upload(frame)
    target = moved(start_camera(), 0.05, 3.0)  # any view of the room: both warp the same
    for slot, frame in zip(reused._slots, (frames[4], frames[3]), strict=True):
        fresh = WarpPipeline(gl_context)
        fresh.upload(frame)
        for name in GLASS_IMAGES:
            np.testing.assert_array_equal(
                np.frombuffer(slot.textures[name].read(), np.float32),
                np.frombuffer(fresh._slots[0].textures[name].read(), np.float32),
                err_msg=name,
            )
        if frame is frames[4]:
            settings = WarpSettings("full")
            want = fresh.warp(target, 96, 54, settings).color.copy()
            np.testing.assert_array_equal(reused.warp(target, 96, 54, settings).color, want)
        fresh.release()
    reused.release()
