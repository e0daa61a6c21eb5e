"""The built-in scenes: contents, valid materials, and the rough object's varying normals."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from numpy.typing import NDArray

from rwarp.common.camera import normalize
from rwarp.common.scene import Mesh, Quad, Scene, Sphere
from rwarp.common.scene_json import SceneError
from rwarp.server.builtin_scenes import (
    BUILTIN_SCENES,
    ROOM_HALF_WIDTH,
    builtin_scene,
    bumpy_ball,
    load_scene,
)


@pytest.fixture(scope="module", params=BUILTIN_SCENES)
def scene(request: pytest.FixtureRequest) -> Scene:
    return builtin_scene(request.param)


def test_scene_is_named_and_has_a_room(scene: Scene) -> None:
    assert scene.name in BUILTIN_SCENES
    floor, back, left, right = scene.objects[:4]
    assert all(isinstance(wall, Quad) for wall in (floor, back, left, right))
    assert isinstance(floor, Quad)
    assert isinstance(back, Quad)
    assert abs(normalize(np.cross(floor.edge_u, floor.edge_v))[1]) == pytest.approx(1.0)
    assert float(np.linalg.norm(floor.edge_u)) == pytest.approx(2 * ROOM_HALF_WIDTH)
    mirrors = [wall for wall in (floor, back, left, right) if wall.material.reflectivity > 0]
    assert mirrors == [floor, back]
    for mirror in mirrors:
        assert 0.6 <= mirror.material.reflectivity <= 0.85
        assert len(set(mirror.material.albedo)) > 1  # tinted
    assert left.material.albedo != right.material.albedo


def test_materials_are_valid(scene: Scene) -> None:
    for item in scene.objects:
        assert all(0.0 <= channel <= 1.0 for channel in item.material.albedo)
        assert 0.0 <= item.material.reflectivity <= 1.0


def test_environment_is_the_procedural_sky(scene: Scene) -> None:
    assert scene.environment.source == "sky"
    assert scene.environment.image.dtype == np.float32
    assert scene.environment.image.shape == (256, 512, 3)


def test_camera_looks_into_the_room_from_above(scene: Scene) -> None:
    camera = scene.camera
    forward = normalize(camera.target - camera.eye)
    assert camera.eye[1] > 1.0
    assert forward[1] < 0.0  # looking down
    assert forward[2] < -0.8  # towards the back wall
    assert camera.fov_y_deg == pytest.approx(60.0)


def objects_stand_on_the_floor(objects: tuple[object, ...]) -> None:
    for item in objects:
        if isinstance(item, Sphere):
            lowest = item.center[1] - item.radius
        else:
            assert isinstance(item, Mesh)
            lowest = item.vertices[:, 1].min()
        assert 0.0 <= lowest < 0.1
        bounds = ROOM_HALF_WIDTH - 0.5
        if isinstance(item, Sphere):
            assert np.all(np.abs(item.center[[0, 2]]) + item.radius < bounds)
        else:
            assert isinstance(item, Mesh)
            assert np.all(np.abs(item.vertices[:, [0, 2]]) < bounds)


def test_thesis_has_a_large_and_a_small_mirror_sphere() -> None:
    scene = builtin_scene("thesis")
    spheres = scene.objects[4:]
    assert len(spheres) == 2
    large, small = spheres
    assert isinstance(large, Sphere)
    assert isinstance(small, Sphere)
    assert large.radius >= 1.5 * small.radius
    assert large.material.reflectivity > 0.5
    assert small.material.reflectivity > 0.5
    objects_stand_on_the_floor(spheres)


def test_rough_has_a_bumpy_mirror_mesh() -> None:
    scene = builtin_scene("rough")
    contents = scene.objects[4:]
    meshes = [item for item in contents if isinstance(item, Mesh)]
    assert len(meshes) == 1
    (ball,) = meshes
    assert ball.smooth is True
    assert ball.material.reflectivity == pytest.approx(0.8)
    np.testing.assert_allclose(np.linalg.norm(ball.vertex_normals, axis=1), 1.0, atol=1e-9)
    objects_stand_on_the_floor(contents)


def mean_neighbour_normal_angle(
    vertex_normals: NDArray[np.float64], faces: NDArray[np.int64]
) -> float:
    edges = trimesh.Trimesh(vertices=np.zeros((faces.max() + 1, 3)), faces=faces, process=False)
    pairs = edges.edges_unique
    cosines = np.sum(vertex_normals[pairs[:, 0]] * vertex_normals[pairs[:, 1]], axis=1)
    return float(np.mean(np.arccos(np.clip(cosines, -1.0, 1.0))))


def test_rough_normals_vary_strongly_between_neighbours() -> None:
    ball = bumpy_ball()
    plain = trimesh.creation.icosphere(subdivisions=5)
    plain_angle = mean_neighbour_normal_angle(np.asarray(plain.vertex_normals), plain.faces)
    bumpy_angle = mean_neighbour_normal_angle(ball.vertex_normals, ball.faces)
    assert bumpy_angle > 5.0 * plain_angle
    radii = np.linalg.norm(ball.vertices - ball.vertices.mean(axis=0), axis=1)
    relative_bumps = (radii.max() - radii.min()) / (2.0 * np.median(radii))
    assert 0.08 < relative_bumps < 0.15


def test_bumpy_ball_is_deterministic() -> None:
    first, second = bumpy_ball(), bumpy_ball()
    np.testing.assert_array_equal(first.vertices, second.vertices)
    np.testing.assert_array_equal(first.vertex_normals, second.vertex_normals)


def test_unknown_builtin_name() -> None:
    with pytest.raises(SceneError, match="unknown built-in scene 'kitchen'"):
        builtin_scene("kitchen")


def test_load_scene_accepts_names_and_json_paths(tmp_path: Path) -> None:
    assert load_scene("thesis").name == "thesis"
    path = tmp_path / "one_ball.json"
    scene_data = {
        "camera": {"eye": [0, 1, 5], "target": [0, 0, 0]},
        "objects": [{"type": "sphere", "center": [0, 0, 0], "radius": 1}],
    }
    path.write_text(json.dumps(scene_data))
    scene = load_scene(str(path))
    assert scene.name == "one_ball"
    assert len(scene.objects) == 1


def test_load_scene_rejects_other_strings(tmp_path: Path) -> None:
    with pytest.raises(SceneError, match="expected a built-in scene"):
        load_scene("no-such-scene")
    with pytest.raises(SceneError, match="scene file not found"):
        load_scene(str(tmp_path / "missing.json"))


def test_the_tools_start_in_a_built_in_scene_at_its_camera() -> None:
    # rwarp view and the harness start with DEFAULT_SCENE at start_camera() when not told:
    # a scene every server has, seen as its file says.
    from rwarp.common.camera import START_EYE, START_TARGET, start_camera
    from rwarp.common.session_params import DEFAULT_SCENE, SessionParams

    assert DEFAULT_SCENE in BUILTIN_SCENES
    assert SessionParams.tool_defaults().scene == DEFAULT_SCENE
    camera = builtin_scene(DEFAULT_SCENE).camera
    np.testing.assert_allclose(camera.eye, START_EYE, atol=1e-12)
    np.testing.assert_allclose(camera.target - camera.eye, start_camera().target - camera.eye)
    np.testing.assert_allclose(start_camera().eye, START_EYE, atol=1e-12)
    forward = normalize(np.array(START_TARGET) - np.array(START_EYE))
    np.testing.assert_allclose(normalize(camera.target - camera.eye), forward, atol=1e-12)
