"""Camera conventions checked against hand-computed geometry."""

from __future__ import annotations

import numpy as np
import pytest

from rwarp.common.camera import (
    Camera,
    clip_to_pixel,
    eye_from_view,
    perspective,
    primary_ray_directions,
    project,
)


def test_view_maps_eye_to_origin_and_target_down_minus_z() -> None:
    camera = Camera(eye=np.array([1.0, 2.0, 3.0]), target=np.array([1.0, 2.0, -7.0]))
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
    camera = Camera(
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
        Camera(**kwargs)  # type: ignore[arg-type]
