"""Loading scene files: mesh placement and normals, environment images, file errors."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import trimesh
from numpy.typing import NDArray

from rwarp.common.scene import Mesh
from rwarp.common.scene_json import MeshSpec, SceneError
from rwarp.server.scene_loader import (
    load_environment_image,
    load_mesh,
    load_scene_file,
    open_edge_count,
    rotation_matrix,
)

ASSETS = Path(__file__).resolve().parents[2].parent / "shared" / "assets"

TETRAHEDRON_VERTICES = np.array(
    [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 3.0]]
)
TETRAHEDRON_FACES = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


def asset(relative: str) -> Path:
    path = ASSETS / relative
    if not path.is_file():
        pytest.skip(f"shared test asset {path} is not available")
    return path


def write_obj(path: Path, vertices: NDArray[np.float64], faces: NDArray[np.int64]) -> Path:
    lines = ["v " + " ".join(repr(float(value)) for value in vertex) for vertex in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_scene(directory: Path, objects: list[dict[str, Any]], **extra: Any) -> Path:
    scene = {"camera": {"eye": [0, 1, 5], "target": [0, 0, 0]}, "objects": objects, **extra}
    path = directory / "scene.json"
    path.write_text(json.dumps(scene))
    return path


def rotation_x(degrees: float) -> NDArray[np.float64]:
    c, s = math.cos(math.radians(degrees)), math.sin(math.radians(degrees))
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rotation_y(degrees: float) -> NDArray[np.float64]:
    c, s = math.cos(math.radians(degrees)), math.sin(math.radians(degrees))
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rotation_z(degrees: float) -> NDArray[np.float64]:
    c, s = math.cos(math.radians(degrees)), math.sin(math.radians(degrees))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


# --- meshes ---------------------------------------------------------------------------------


def test_mesh_scene_places_vertices_and_normals(tmp_path: Path) -> None:
    obj_path = write_obj(tmp_path / "tetra.obj", TETRAHEDRON_VERTICES, TETRAHEDRON_FACES)
    mesh_object = {
        "type": "mesh",
        "path": "tetra.obj",
        "scale": [2.0, 1.0, 0.5],
        "rotate_deg": [30.0, -50.0, 70.0],
        "translate": [1.0, -2.0, 3.0],
        "material": {"albedo": [0.1, 0.2, 0.3], "reflectivity": 0.4},
    }
    scene = load_scene_file(write_scene(tmp_path, [mesh_object]))
    (mesh,) = scene.objects
    assert isinstance(mesh, Mesh)
    assert scene.name == "scene"
    assert mesh.name == "tetra"
    assert mesh.smooth is True
    assert mesh.material.reflectivity == 0.4

    rotation = rotation_z(70.0) @ rotation_y(-50.0) @ rotation_x(30.0)
    scale = np.array([2.0, 1.0, 0.5])
    expected_vertices = (rotation @ (scale * TETRAHEDRON_VERTICES).T).T + np.array([1.0, -2.0, 3.0])
    np.testing.assert_allclose(mesh.vertices, expected_vertices, atol=1e-12)
    np.testing.assert_array_equal(mesh.faces, TETRAHEDRON_FACES)

    reference = trimesh.load(obj_path, force="mesh")
    assert isinstance(reference, trimesh.Trimesh)
    local_normals = np.asarray(reference.vertex_normals)
    expected_normals = (rotation @ (local_normals / scale).T).T
    expected_normals /= np.linalg.norm(expected_normals, axis=1, keepdims=True)
    np.testing.assert_allclose(mesh.vertex_normals, expected_normals, atol=1e-12)


def test_normals_stay_perpendicular_under_non_uniform_scale(tmp_path: Path) -> None:
    triangle = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 1.0], [0.0, 1.0, 1.0]])
    path = write_obj(tmp_path / "tri.obj", triangle, np.array([[0, 1, 2]]))
    spec = MeshSpec(path=path, scale=(3.0, 0.5, 1.0), rotate_deg=(10.0, 20.0, 30.0))
    mesh = load_mesh(spec)
    edges = [mesh.vertices[1] - mesh.vertices[0], mesh.vertices[2] - mesh.vertices[0]]
    for normal in mesh.vertex_normals:
        assert abs(normal @ edges[0]) < 1e-12
        assert abs(normal @ edges[1]) < 1e-12
        assert np.linalg.norm(normal) == pytest.approx(1.0)


ROTATION_ORDER = [
    ((90.0, 90.0, 0.0), (0.0, 0.0, 1.0), (0.0, -1.0, 0.0)),  # X then Y; Y then X gives +X
    ((0.0, 90.0, 90.0), (1.0, 0.0, 0.0), (0.0, 0.0, -1.0)),  # Y then Z; Z then Y gives +Y
    ((90.0, 0.0, 90.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),  # X then Z; Z then X gives -X
]


@pytest.mark.parametrize(("rotate_deg", "point", "expected"), ROTATION_ORDER)
def test_rotation_order_is_x_then_y_then_z(
    rotate_deg: tuple[float, float, float],
    point: tuple[float, float, float],
    expected: tuple[float, float, float],
) -> None:
    rotated = rotation_matrix(rotate_deg) @ np.array(point)
    np.testing.assert_allclose(rotated, expected, atol=1e-12)


def test_flat_mesh_splits_vertices_per_face(tmp_path: Path) -> None:
    path = write_obj(tmp_path / "tetra.obj", TETRAHEDRON_VERTICES, TETRAHEDRON_FACES)
    mesh = load_mesh(MeshSpec(path=path, scale=(1.0, 2.0, 1.0), smooth=False))
    assert mesh.smooth is False
    assert mesh.vertices.shape == (12, 3)
    np.testing.assert_array_equal(mesh.faces, np.arange(12).reshape(4, 3))
    expected_corners = TETRAHEDRON_VERTICES[TETRAHEDRON_FACES].reshape(-1, 3) * [1.0, 2.0, 1.0]
    np.testing.assert_allclose(mesh.vertices, expected_corners)
    for face in mesh.faces:
        a, b, c = mesh.vertices[face]
        face_normal = np.cross(b - a, c - a)
        face_normal /= np.linalg.norm(face_normal)
        for corner in face:
            np.testing.assert_allclose(mesh.vertex_normals[corner], face_normal, atol=1e-12)


def test_shared_meshes_load_with_unit_normals() -> None:
    for relative in ("bunny/bun_zipper_res2.ply", "spot/spot_triangulated.obj"):
        mesh = load_mesh(MeshSpec(path=asset(relative)))
        assert mesh.faces.shape[0] > 1000
        assert mesh.faces.max() < mesh.vertices.shape[0]
        np.testing.assert_allclose(np.linalg.norm(mesh.vertex_normals, axis=1), 1.0, atol=1e-9)


# --- file errors ----------------------------------------------------------------------------

FILE_ERRORS = [
    ("missing.obj", None, "mesh file not found"),
    ("broken.ply", b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nend_header\n1\n",
     "cannot read mesh"),
    ("empty.obj", b"# nothing here\n", "file contains no triangles"),
    ("broken.glb", b"glTF garbage", "cannot read mesh"),
]  # fmt: skip


@pytest.mark.parametrize(("name", "content", "problem"), FILE_ERRORS)
def test_bad_mesh_files_name_the_file(
    tmp_path: Path, name: str, content: bytes | None, problem: str
) -> None:
    if content is not None:
        (tmp_path / name).write_bytes(content)
    with pytest.raises(SceneError, match=f"^{re.escape(str(tmp_path / name))}: {problem}"):
        load_mesh(MeshSpec(path=tmp_path / name))


IMAGE_ERRORS = [
    ("missing.hdr", None, "environment image not found"),
    ("broken.png", b"\x89PNG\r\n\x1a\n not really", "cannot read image"),
    ("broken.jpg", b"", "cannot read image"),
    ("broken.exr", b"v/1\x01garbage", "cannot read OpenEXR file"),
    ("env.gif", b"GIF89a", "unsupported image format '.gif'"),
]


@pytest.mark.parametrize(("name", "content", "problem"), IMAGE_ERRORS)
def test_bad_image_files_name_the_file(
    tmp_path: Path, name: str, content: bytes | None, problem: str
) -> None:
    if content is not None:
        (tmp_path / name).write_bytes(content)
    with pytest.raises(SceneError, match=f"^{re.escape(str(tmp_path / name))}: {problem}"):
        load_environment_image(tmp_path / name)


def test_scene_errors_are_prefixed_with_the_scene_file(tmp_path: Path) -> None:
    path = write_scene(tmp_path, [{"type": "sphere", "center": [0, 0, 0], "radius": -1}])
    expected = f"{path}: objects[0].radius: must be a positive number, got -1"
    with pytest.raises(SceneError, match="^" + re.escape(expected)):
        load_scene_file(path)


def test_invalid_json_file(tmp_path: Path) -> None:
    path = tmp_path / "bad.json"
    path.write_text('{"camera": }')
    with pytest.raises(SceneError, match=f"^{re.escape(str(path))}: invalid JSON at line 1"):
        load_scene_file(path)


def test_missing_mesh_in_scene_names_the_mesh(tmp_path: Path) -> None:
    path = write_scene(tmp_path, [{"type": "mesh", "path": "gone.obj"}])
    expected = f"{path}: objects[0]: {tmp_path / 'gone.obj'}: mesh file not found"
    with pytest.raises(SceneError, match="^" + re.escape(expected)):
        load_scene_file(path)


def test_broken_environment_in_scene_names_the_field(tmp_path: Path) -> None:
    sphere = {"type": "sphere", "center": [0, 0, 0], "radius": 1}
    (tmp_path / "sky.hdr").write_bytes(b"not an image")
    environment = {"type": "image", "path": "sky.hdr"}
    path = write_scene(tmp_path, [sphere], environment=environment)
    expected = f"{path}: environment: {tmp_path / 'sky.hdr'}: not a Radiance HDR file"
    with pytest.raises(SceneError, match="^" + re.escape(expected)):
        load_scene_file(path)


def test_scene_with_shared_assets(tmp_path: Path) -> None:
    objects = [
        {"type": "mesh", "path": str(asset("bunny/bun_zipper_res2.ply")), "scale": 10},
        {"type": "mesh", "path": str(asset("spot/spot_triangulated.obj")), "smooth": False},
    ]
    environment = {"type": "image", "path": str(asset("envmaps/sunset.hdr"))}
    scene = load_scene_file(write_scene(tmp_path, objects, environment=environment))
    bunny, spot = scene.objects
    assert isinstance(bunny, Mesh)
    assert isinstance(spot, Mesh)
    assert spot.smooth is False
    assert spot.vertices.shape[0] == 3 * spot.faces.shape[0]
    assert scene.environment.image.shape == (512, 1024, 3)


# --- glass: closed meshes only ----------------------------------------------------------------


def test_a_closed_surface_has_no_open_edges_whatever_its_seams() -> None:
    assert open_edge_count(TETRAHEDRON_VERTICES, TETRAHEDRON_FACES) == 0
    # Without one face, the three edges around the hole border one face each.
    assert open_edge_count(TETRAHEDRON_VERTICES, TETRAHEDRON_FACES[:3]) == 3
    # A seam (the file repeats a vertex, as texture coordinates make OBJ exporters do) does
    # not open it: vertices are merged by position.
    seamed = np.vstack([TETRAHEDRON_VERTICES, TETRAHEDRON_VERTICES[:1]])
    faces = TETRAHEDRON_FACES.copy()
    faces[0, 0] = 4
    assert open_edge_count(seamed, faces) == 0
    # A fin: a fifth face on an existing edge makes that edge join three faces.
    finned = np.vstack([TETRAHEDRON_VERTICES, [[5.0, 5.0, 5.0]]])
    assert open_edge_count(finned, np.vstack([TETRAHEDRON_FACES, [[0, 1, 4]]])) == 3


@pytest.mark.parametrize(
    ("relative", "closed"),
    [
        ("spot/spot_triangulated.obj", True),
        ("bunny/bunny_odedstein_3k.obj", True),
        ("armadillo/armadillo.obj", True),
        ("bunny/bun_zipper_res4.ply", False),  # the scan has holes in its base
    ],
)
def test_the_shared_meshes_are_closed_or_not_as_their_scans_are(
    relative: str, closed: bool
) -> None:
    loaded = trimesh.load(asset(relative), force="mesh")
    faces = np.asarray(loaded.faces)
    assert (open_edge_count(np.asarray(loaded.vertices), faces) == 0) == closed


def test_glass_on_an_open_mesh_is_refused_in_one_line_naming_the_object(tmp_path: Path) -> None:
    write_obj(tmp_path / "open.obj", TETRAHEDRON_VERTICES, TETRAHEDRON_FACES[:3])
    glass = {"transmission": 1.0, "ior": 1.5}
    mesh = {"type": "mesh", "path": "open.obj", "material": glass}
    scene = write_scene(tmp_path, [{"type": "sphere", "center": [0, 0, 0], "radius": 1}, mesh])
    with pytest.raises(SceneError) as error:
        load_scene_file(scene)
    assert str(error.value) == (
        f"{scene}: objects[1].material.transmission: open.obj is not a closed mesh (a solid): "
        "3 of its edges border one face only or more than two"
    )


def test_glass_on_a_closed_mesh_loads_with_its_material(tmp_path: Path) -> None:
    write_obj(tmp_path / "tetra.obj", TETRAHEDRON_VERTICES, TETRAHEDRON_FACES)
    mesh = {"type": "mesh", "path": "tetra.obj", "material": {"transmission": 0.5, "ior": 1.33}}
    material = load_scene_file(write_scene(tmp_path, [mesh])).objects[0].material
    assert (material.transmission, material.ior) == (0.5, 1.33)
    opaque = {"type": "mesh", "path": "tetra.obj", "material": {"transmission": 0}}
    assert load_scene_file(write_scene(tmp_path, [opaque])).objects[0].material.ior == 1.5
