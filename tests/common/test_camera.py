"""Camera conventions checked against hand-computed geometry."""

from __future__ import annotations

import numpy as np
import pytest

from rwarp.common.camera import (
    DEFAULT_FAR,
    DEFAULT_NEAR,
    Camera,
    axis_rotation,
    eye_from_view,
    frustum,
    perspective,
    pixel_to_ray,
    primary_ray_directions,
)
from tests.client.reference import clip_to_pixel, project


def test_view_maps_eye_to_origin_and_target_down_minus_z() -> None:
    camera = Camera.look_at(eye=np.array([1.0, 2.0, 3.0]), target=np.array([1.0, 2.0, -7.0]))
    view = camera.view()
    np.testing.assert_allclose(view @ [1.0, 2.0, 3.0, 1.0], [0, 0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(view @ [1.0, 2.0, -7.0, 1.0], [0, 0, -10, 1], atol=1e-12)
    # Looking down -Z with +Y up: world +X is camera right, world +Y is camera up.
    np.testing.assert_allclose(view[:3, :3], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(eye_from_view(view), camera.eye, atol=1e-12)


def test_projection_maps_near_and_far_planes_to_ndc_bounds() -> None:
    proj = perspective(90.0, 2.0, 0.5, 50.0)
    near = proj @ [0.0, 0.0, -0.5, 1.0]
    far = proj @ [0.0, 0.0, -50.0, 1.0]
    assert near[2] / near[3] == pytest.approx(-1.0)
    assert far[2] / far[3] == pytest.approx(1.0)
    # 90 degrees vertical: a point at 45 degrees up lands on the top edge; aspect 2 widens x.
    top = proj @ [0.0, 1.0, -1.0, 1.0]
    right = proj @ [2.0, 0.0, -1.0, 1.0]
    assert top[1] / top[3] == pytest.approx(1.0)
    assert right[0] / right[3] == pytest.approx(1.0)


def test_rays_through_pixel_centres_project_back_to_those_centres() -> None:
    camera = Camera.look_at(
        eye=np.array([0.3, -1.0, 2.0]), target=np.array([-0.5, 0.4, -1.0]), fov_y_deg=70
    )
    width, height = 8, 6
    proj = camera.proj(width / height)
    dirs = primary_ray_directions(camera.view(), proj, width, height)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=-1), 1.0)
    points = camera.eye + 3.7 * dirs
    pixels = clip_to_pixel(project(points, 1.0, camera.view(), proj), width, height)
    rows, cols = np.meshgrid(np.arange(height) + 0.5, np.arange(width) + 0.5, indexing="ij")
    np.testing.assert_allclose(pixels[..., 0], rows, atol=1e-9)
    np.testing.assert_allclose(pixels[..., 1], cols, atol=1e-9)
    # Row 0 is the top of the image: its rays point further up than the bottom row's.
    _, up, _ = camera.basis()
    assert np.all(dirs[0] @ up > dirs[-1] @ up)
    # Points at infinity (w = 0) project to the same pixels as any point along the ray.
    at_infinity = clip_to_pixel(project(dirs, 0.0, camera.view(), proj), width, height)
    np.testing.assert_allclose(at_infinity, pixels, atol=1e-9)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"eye": [0, 0, 0], "target": [0, 0, 0]}, "differ"),
        ({"eye": [0, 0, 0], "target": [0, 1, 0]}, "parallel"),
        ({"eye": [0, 0, 0], "target": [0, 0, -1], "fov_y_deg": 180}, "fov_y_deg"),
        ({"eye": [0, 0], "target": [0, 0, -1]}, "eye"),
        ({"eye": [0, 0, np.nan], "target": [0, 0, -1]}, "eye"),
        ({"eye": [0, 0, 0], "target": [0, 0, -1], "near": 2.0, "far": 1.0}, "near"),
    ],
)
def test_invalid_cameras_are_rejected(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        Camera.look_at(**kwargs)  # type: ignore[arg-type]


def test_the_pose_is_the_view_and_from_view_keeps_it() -> None:
    camera = Camera.look_at((0.5, 1.5, 4.0), (0.0, 0.5, 0.0), fov_y_deg=50.0, near=0.1, far=80.0)
    rebuilt = Camera.from_view(camera.view(), 50.0, 0.1, 80.0)
    np.testing.assert_allclose(rebuilt.view(), camera.view(), atol=1e-15)
    np.testing.assert_allclose(rebuilt.eye, [0.5, 1.5, 4.0], atol=1e-12)
    assert camera.focus == pytest.approx(np.sqrt(0.25 + 1.0 + 16.0))
    np.testing.assert_allclose(camera.target, [0.0, 0.5, 0.0], atol=1e-12)
    # A nearly rigid view (a client's float32 rounding) becomes exactly orthonormal, eye kept.
    rough = camera.view().astype(np.float32).astype(np.float64)
    cleaned = Camera.from_view(rough, 50.0).view()
    np.testing.assert_allclose(cleaned[:3, :3] @ cleaned[:3, :3].T, np.eye(3), atol=1e-14)
    np.testing.assert_allclose(eye_from_view(cleaned), eye_from_view(rough), atol=1e-12)
    with pytest.raises(ValueError, match="rigid"):
        Camera.from_view(np.diag([2.0, 1.0, 1.0, 1.0]), 50.0)


def test_turned_moved_and_placed_keep_what_they_should() -> None:
    camera = Camera.look_at((1.0, 2.0, 3.0), (1.0, 2.0, -7.0))  # looking down -Z
    turned = camera.turned((0.0, 1.0, 0.0), np.radians(90.0))  # right-handed: to -X
    np.testing.assert_allclose(turned.forward, [-1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(turned.eye, camera.eye, atol=1e-12)
    np.testing.assert_allclose(turned.up, [0.0, 1.0, 0.0], atol=1e-12)
    moved = camera.moved((0.5, 0.0, -1.0))
    np.testing.assert_allclose(moved.eye, [1.5, 2.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(moved.view()[:3, :3], camera.view()[:3, :3])
    np.testing.assert_allclose(axis_rotation(np.array([0.0, 0.0, 2.0]), np.pi / 2) @ [1, 0, 0],
                               [0.0, 1.0, 0.0], atol=1e-12)  # fmt: skip


def test_pixel_to_ray_and_frustum_agree_with_the_projection() -> None:
    camera = Camera.look_at((0.3, -1.0, 2.0), (-0.5, 0.4, -1.0), fov_y_deg=70, near=0.2, far=90)
    width, height = 8, 6
    proj = camera.proj(width / height)
    to_ray = pixel_to_ray(camera.view(), proj, width, height)
    cols, rows = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    corners = np.stack([cols, rows, np.ones_like(cols)], axis=-1)
    rays = corners @ to_ray.T
    directions = rays / np.linalg.norm(rays, axis=-1, keepdims=True)
    expected = primary_ray_directions(camera.view(), proj, width, height)
    np.testing.assert_allclose(directions, expected, atol=1e-12)
    fov, near, far = frustum(proj)
    assert (fov, near, far) == pytest.approx((70.0, 0.2, 90.0))
    assert frustum(np.eye(4))[1:] == (DEFAULT_NEAR, DEFAULT_FAR)
