"""The refraction layer of packed frames (docs/layers.md "Refraction") against the numpy
reference of the paths (``glass_reference.stored_path``): a glass sphere, a slab, total
internal reflection in a block, a thin sheet; and a scene without glass gets none of it."""

from __future__ import annotations

import math
from dataclasses import replace

import moderngl
import numpy as np
import pytest

from rwarp.common.camera import Camera, primary_ray_directions
from rwarp.common.frame_codec import encode_frame
from rwarp.common.packed_frame import (
    GLASS_PLANES,
    HELD_BIT,
    PLANE_NAMES,
    THROUGH_ESCAPED_BIT,
    TRANSMISSIVE_BIT,
    UNFOLDED_BIT,
    PackedFrame,
)
from rwarp.harness.metrics import psnr
from rwarp.server.raytracer import Raytracer
from tests.common.codec_cases import decode_frame
from tests.common.reference_codec import color_values, distance_values, octahedral_vectors
from tests.glass_scenes import GLASS, box, glass_camera, glass_room, striped_wall
from tests.server.glass_reference import reflect, refract, refracted, stored_path, trace
from tests.server.test_raytracer import make_scene

WIDTH, HEIGHT = 96, 64


def angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    cos = np.sum(a * b, axis=-1) / np.linalg.norm(a, axis=-1) / np.linalg.norm(b, axis=-1)
    return np.arccos(np.clip(cos, -1.0, 1.0))


def packed_and_reference(ctx: moderngl.Context, scene, camera: Camera):  # type: ignore[no-untyped-def]
    """The lossless packed frame, the pixels both it and the reference find on the glass
    (the last object), the reference's primary hits and its stored paths there."""
    frame = Raytracer(scene, ctx).render_packed(camera, WIDTH, HEIGHT, "off", "lossless")
    dirs = primary_ray_directions(frame.view, frame.proj, WIDTH, HEIGHT)
    eye = np.broadcast_to(camera.eye, dirs.shape)
    t, ids, normals = trace(scene, eye, dirs)
    glass_id = len(scene.objects) - 1
    flags = frame.planes["id_flags"]
    mine = (ids == glass_id) & ((flags & TRANSMISSIVE_BIT) != 0)
    assert mine.sum() > 300 and np.mean(mine[ids == glass_id]) > 0.99
    points = camera.eye + t[mine][:, None] * dirs[mine]
    paths = stored_path(scene, glass_id, points, dirs[mine], normals[mine])
    return frame, mine, dirs[mine], points, normals[mine], paths


def decoded_path(frame: PackedFrame, mine: np.ndarray, dirs: np.ndarray, ior: float, thin: bool):  # type: ignore[no-untyped-def]
    """The exit, leaving direction and end the client reads off the words (docs/protocol.md
    "What the words stand for"), in the frame's quantisation."""
    q = frame.quantisation
    eye = frame.camera()[2]
    depth = distance_values(frame.planes["depth"][mine], q.depth_step, q.depth_mantissa)
    surface = eye + depth[:, None].astype(np.float64) * dirs
    normal = octahedral_vectors(frame.planes["normal"][mine], q.normal_bits).astype(np.float64)
    exit_point = surface
    if not thin:
        a = distance(frame, "exit_distance", mine)
        exit_point = surface + a[:, None] * refract(dirs, normal, 1.0 / ior)
    leaving = octahedral_vectors(frame.planes["exit_direction"][mine], q.normal_bits)
    end = exit_point + distance(frame, "refracted_distance", mine)[:, None] * leaving
    return exit_point, leaving.astype(np.float64), end


def distance(frame: PackedFrame, name: str, mine: np.ndarray) -> np.ndarray:
    q = frame.quantisation
    words = frame.planes[name][mine]
    return distance_values(words, q.distance_step, q.distance_mantissa).astype(np.float64)


@pytest.mark.parametrize("kind", ["sphere", "slab"])
def test_solid_glass_stores_its_exit_direction_and_end(ctx: moderngl.Context, kind: str) -> None:
    camera = glass_camera()
    scene = glass_room(kind, camera)
    frame, mine, dirs, points, normals, paths = packed_and_reference(ctx, scene, camera)
    want_exit, want_leaving, want_end, want_escaped, want_held, want_unfolded = paths
    flags = frame.planes["id_flags"][mine]
    held = (flags & HELD_BIT) != 0
    assert np.mean(((flags & UNFOLDED_BIT) != 0) == want_unfolded) > 0.99
    escaped = (flags & THROUGH_ESCAPED_BIT) != 0
    assert np.mean(held == want_held) > 0.99
    assert np.mean((escaped == want_escaped)[~want_held]) > 0.99 and not escaped[held].any()
    through = ~held & ~want_held & ~escaped & ~want_escaped
    assert through.sum() > 300
    exit_point, leaving, end = decoded_path(frame, mine, dirs, 1.5, thin=False)
    scale = np.linalg.norm(want_end[through] - camera.eye, axis=-1)
    exit_error = np.linalg.norm(exit_point[through] - want_exit[through], axis=-1)
    end_error = np.linalg.norm(end[through] - want_end[through], axis=-1)
    # float32 against float64 and 16-bit normals: a few 1e-4 of the distances, but where a
    # path grazes an edge and the two tracers part.
    assert np.mean(exit_error < 1e-3) > 0.98, np.sort(exit_error)[-10:]
    assert np.mean(angle(leaving[through], want_leaving[through]) < 2e-3) > 0.98
    assert np.mean(end_error / scale < 2e-3) > 0.97
    # The refracted colour is all the light through (every inside segment), as the composite's.
    light = refracted(scene, len(scene.objects) - 1, points, dirs, normals)
    colour = color_values(frame.planes["refracted_color"][mine])
    assert np.mean(np.abs(colour - light).max(axis=-1) < 3e-3) > 0.97


def test_a_slab_shifts_the_ray_sideways_by_its_closed_form(ctx: moderngl.Context) -> None:
    """Through a slab of parallel faces the light leaves parallel to how it came, shifted by
    thickness * sin(i - t) / cos(t) (Snell)."""
    camera = Camera.look_at(np.array([0.0, 0.4, 4.0]), np.array([0.0, 0.3, 0.0]), fov_y_deg=30)
    thickness = 0.35
    scene = make_scene(
        (*striped_wall(), box((0.0, 0.3, 0.3), (2.6, 2.0, thickness), GLASS)), camera
    )
    frame, mine, dirs, points, normals, _ = packed_and_reference(ctx, scene, camera)
    exit_point, leaving, _ = decoded_path(frame, mine, dirs, 1.5, thin=False)
    front = np.abs(normals[:, 2]) > 0.999  # entered through the front face
    held = (frame.planes["id_flags"][mine] & HELD_BIT) != 0
    sel = front & ~held & (np.abs(exit_point[:, 2] - (0.3 - thickness / 2)) < 1e-3)
    assert sel.sum() > 300
    assert np.mean(angle(leaving[sel], dirs[sel]) < 2e-3) > 0.99  # parallel to the view ray
    theta_i = np.arccos(np.abs(dirs[sel, 2]))
    theta_t = np.arcsin(np.sin(theta_i) / 1.5)
    expected = thickness * np.sin(theta_i - theta_t) / np.cos(theta_t)
    # The exit point's distance from the unbent ray through the entry point.
    offset = exit_point[sel] - points[sel]
    along = np.sum(offset * dirs[sel], axis=-1, keepdims=True) * dirs[sel]
    np.testing.assert_allclose(np.linalg.norm(offset - along, axis=-1), expected, atol=2e-4)
    assert expected.max() > 0.01  # the view's rays do come in at an angle


def test_total_internal_reflection_is_unfolded_onto_the_inside_ray(ctx: moderngl.Context) -> None:
    """Seen from the side, light entering a block's front meets its side face past the
    critical angle (asin(1/1.5) = 41.8 deg: every ray through the front reaches the side at
    48.2 deg or more) and reflects totally before it leaves. A path that does so once is
    stored unfolded (bit 26): its exit, leaving direction and end mirrored about the side
    face, so that the exit lies on the first inside segment, as far along it as the path
    inside is long. One that reflects totally again before light leaves is held."""
    camera = Camera.look_at(np.array([2.6, 0.8, 3.0]), np.array([0.0, 0.3, 0.0]), fov_y_deg=40)
    scene = make_scene((*striped_wall(), box((0.0, 0.3, 0.0), (1.2, 1.4, 1.2), GLASS)), camera)
    frame, mine, dirs, points, normals, paths = packed_and_reference(ctx, scene, camera)
    want_exit, want_leaving, want_end, want_escaped, want_held, want_unfolded = paths
    # Which paths reflect totally at their first inside hit, and again at the second, found
    # here on their own.
    inside = refract(dirs, normals, 1.0 / 1.5)
    t_hit, ids, inner = trace(scene, points - 1e-4 * normals, inside)
    totally = (ids >= 0) & (np.sqrt(1.0 - np.sum(inside * inner, axis=-1) ** 2) * 1.5 > 1.0)
    bounce = points + t_hit[:, None] * inside
    second = reflect(inside, inner)
    _, _, inner_2 = trace(scene, bounce + 1e-4 * inner, second)
    again = np.sqrt(1.0 - np.sum(second * inner_2, axis=-1) ** 2) * 1.5 > 1.0
    flags = frame.planes["id_flags"][mine]
    held = (flags & HELD_BIT) != 0
    unfolded_bit = (flags & UNFOLDED_BIT) != 0
    escaped = (flags & THROUGH_ESCAPED_BIT) != 0
    assert totally.mean() > 0.1 and (totally & again).any()  # both kinds are in view
    assert np.mean(held == want_held) > 0.99 and np.mean(unfolded_bit == want_unfolded) > 0.99
    assert np.mean(held[totally & again]) > 0.98  # (a second total reflection)
    once = totally & ~again
    assert np.mean(unfolded_bit[once]) > 0.98 and not unfolded_bit[~totally].any()
    unfolded = once & ~held & ~want_held & ~escaped & ~want_escaped
    assert unfolded.sum() > 100
    exit_point, leaving, end = decoded_path(frame, mine, dirs, 1.5, thin=False)
    # The reference mirrors the true exit about the side face; the frame says how far along
    # the inside ray it lies: the two agree.
    exit_error = np.linalg.norm(exit_point[unfolded] - want_exit[unfolded], axis=-1)
    assert np.mean(exit_error < 1e-3) > 0.98, np.sort(exit_error)[-10:]
    assert np.mean(angle(leaving[unfolded], want_leaving[unfolded]) < 2e-3) > 0.98
    scale = np.linalg.norm(want_end[unfolded] - camera.eye, axis=-1)
    end_error = np.linalg.norm(end[unfolded] - want_end[unfolded], axis=-1)
    assert np.mean(end_error / scale < 2e-3) > 0.97
    # Folded back about the face of the first inside hit, the exit lies on the block
    side = np.sum((exit_point - bounce) * inner, axis=-1, keepdims=True)
    folded = exit_point - 2.0 * side * inner
    on_block = np.abs((folded - (0.0, 0.3, 0.0)) / (0.6, 0.7, 0.6)).max(axis=-1)
    assert np.mean(np.abs(on_block[unfolded] - 1.0) < 1e-3) > 0.98
    # (the fold keeps distances from the bounce, so landing on the block is what says the
    # stored length is the path's) and the stored exit lies beyond that first inside hit.
    assert np.mean(np.sum((exit_point - bounce) * inside, axis=-1)[unfolded] > 0.0) > 0.98
    assert math.isclose(float(np.degrees(np.arcsin(1 / 1.5))), 41.81, abs_tol=0.01)


def test_a_thin_sheet_lets_the_ray_through_unbent(ctx: moderngl.Context) -> None:
    camera = glass_camera()
    scene = glass_room("sheet", camera)
    frame, mine, dirs, _, _, (_, _, want_end, want_escaped, _, _) = packed_and_reference(
        ctx, scene, camera
    )
    assert not frame.planes["exit_distance"][mine].any()  # the exit is the entry
    _, leaving, end = decoded_path(frame, mine, dirs, 1.5, thin=True)
    assert np.all(angle(leaving, dirs) < 2e-4)
    hits = ~want_escaped
    assert np.mean(np.linalg.norm(end[hits] - want_end[hits], axis=-1) < 2e-3) > 0.99
    assert np.allclose(frame.glass[-1], [0.9, 1.5, 1.0])  # transmission, ior, thin


@pytest.mark.parametrize("kind", ["sphere", "slab", "sheet"])
def test_the_lossy_refraction_layer_keeps_its_bounds(ctx: moderngl.Context, kind: str) -> None:
    """docs/protocol.md "Error bounds": the lossy frame's exits, leaving directions, ends and
    colours against the lossless frame's, each through the codec."""
    camera = glass_camera()
    scene = glass_room(kind, camera)
    tracer = Raytracer(scene, ctx)
    frames = {}
    for codec in ("lossless", "lossy"):
        traced = tracer.render_packed(camera, WIDTH, HEIGHT, "off", codec)
        decoded = decode_frame(encode_frame(traced, codec))
        frames[codec] = replace(decoded, view=traced.view, proj=traced.proj)  # from the header
    flags = frames["lossless"].planes["id_flags"]
    np.testing.assert_array_equal(frames["lossy"].planes["id_flags"], flags)
    mine = ((flags & TRANSMISSIVE_BIT) != 0) & ((flags & HELD_BIT) == 0)
    hits = ~((flags[mine] & THROUGH_ESCAPED_BIT) != 0)  # ends that are points
    assert mine.sum() > 300 and hits.mean() > 0.5
    dirs = primary_ray_directions(frames["lossless"].view, frames["lossless"].proj, WIDTH, HEIGHT)
    material, thin = scene.objects[-1].material, kind == "sheet"
    (exit_point, leaving, end), (lossy_exit, lossy_leaving, lossy_end) = (
        decoded_path(frames[codec], mine, dirs[mine], material.ior, thin)
        for codec in ("lossless", "lossy")
    )
    q = frames["lossy"].quantisation
    normal_bound, along = 2.4e-2, q.distance_step / 2 * 1.001  # 8-bit codes; half a log step
    assert angle(lossy_leaving, leaving).max() <= normal_bound
    exact = frames["lossless"].quantisation
    words = frames["lossless"].planes["depth"][mine]
    t = distance_values(words, exact.depth_step, exact.depth_mantissa).astype(np.float64)
    position_bound = q.depth_step / 2 * 1.001 * t + 3e-7 * (t + np.linalg.norm(camera.eye))
    a = 0.0 if thin else distance(frames["lossless"], "exit_distance", mine)
    exit_bound = position_bound + (along + 2 * normal_bound) * a
    assert np.all(np.linalg.norm(lossy_exit - exit_point, axis=-1) <= exit_bound)
    u = distance(frames["lossless"], "refracted_distance", mine)
    end_bound = exit_bound + (along + normal_bound) * u
    assert np.all((np.linalg.norm(lossy_end - end, axis=-1) <= end_bound)[hits])
    colours = [color_values(frame.planes["refracted_color"][mine]) for frame in frames.values()]
    assert psnr(colours[1], colours[0]) >= 22.0  # H.264 of the light through: no pixel bound


def test_only_refractive_pixels_carry_refraction_words(ctx: moderngl.Context) -> None:
    """docs/protocol.md "Words": the glass planes are 0 wherever bit 29 is clear (the opaque
    objects, mirrors and background of the built-in glass room)."""
    from rwarp.server.builtin_scenes import builtin_scene

    scene = builtin_scene("glass")
    frame = Raytracer(scene, ctx).render_packed(scene.camera, WIDTH, HEIGHT, "off", "lossless")
    refractive = (frame.planes["id_flags"] & TRANSMISSIVE_BIT) != 0
    assert 300 < refractive.sum() < 0.5 * refractive.size
    for name in GLASS_PLANES:
        assert frame.planes[name][refractive].any(), name
        assert not frame.planes[name][~refractive].any(), name


def test_a_scene_without_glass_has_no_refraction_layer(ctx: moderngl.Context) -> None:
    camera = glass_camera()
    tracer = Raytracer(make_scene(tuple(striped_wall()), camera), ctx)
    frame = tracer.render_packed(camera, 32, 24, "off", "lossless")
    assert tracer.plane_names == PLANE_NAMES and frame.glass is None
    assert not set(GLASS_PLANES) & set(frame.planes)
    assert tracer.packed_shape(32, 24) == (len(PLANE_NAMES), 24, 32)
