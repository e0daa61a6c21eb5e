"""Loading scene files: mesh placement and normals, environment images, file errors."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import OpenEXR
import pytest
import trimesh
from numpy.typing import NDArray
from PIL import Image

from rwarp.common.scene import Mesh, Quad, Sphere
from rwarp.common.scene_json import MeshSpec, SceneError, parse_scene_text
from rwarp.server.scene_loader import (
    build_scene,
    load_environment_image,
    load_mesh,
    load_scene_file,
    read_radiance_hdr,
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


# --- environment images ---------------------------------------------------------------------


def encode_rle_channel(values: bytes) -> bytes:
    """New-style Radiance RLE for one channel: runs of >= 3 equal bytes, else literals."""
    encoded = bytearray()
    start = 0
    while start < len(values):
        run = 1
        while start + run < len(values) and run < 127 and values[start + run] == values[start]:
            run += 1
        if run >= 3:
            encoded += bytes([128 + run, values[start]])
            start += run
            continue
        end = start + 1
        while end < len(values) and end - start < 128:
            if end + 2 < len(values) and values[end] == values[end + 1] == values[end + 2]:
                break
            end += 1
        encoded += bytes([end - start]) + values[start:end]
        start = end
    return bytes(encoded)


def write_rgbe(path: Path, rgbe: NDArray[np.uint8], rle: bool, resolution: str = "") -> None:
    height, width = rgbe.shape[:2]
    header = b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\nEXPOSURE=2.0\n\n"
    header += (resolution or f"-Y {height} +X {width}").encode() + b"\n"
    body = bytearray()
    for row in rgbe:
        if rle:
            body += bytes([2, 2, width >> 8, width & 0xFF])
            for channel in range(4):
                body += encode_rle_channel(row[:, channel].tobytes())
        else:
            body += row.tobytes()
    path.write_bytes(header + bytes(body))


def known_rgbe(width: int = 20, height: int = 3) -> NDArray[np.uint8]:
    rng = np.random.default_rng(7)
    rgbe = rng.integers(0, 256, size=(height, width, 4), dtype=np.uint8)
    rgbe[..., 3] = rng.integers(100, 160, size=(height, width))
    rgbe[0, :12] = (10, 20, 30, 130)  # a long run in every channel
    rgbe[1, 3] = (200, 100, 50, 0)  # exponent 0 decodes to black
    return rgbe


def expected_from_rgbe(rgbe: NDArray[np.uint8]) -> NDArray[np.float64]:
    exponent = rgbe[..., 3:4].astype(np.float64)
    scale = np.where(exponent > 0, 2.0 ** (exponent - 136.0), 0.0)
    result: NDArray[np.float64] = rgbe[..., :3].astype(np.float64) * scale
    return result


@pytest.mark.parametrize("rle", [False, True])
def test_radiance_round_trip_is_exact(tmp_path: Path, rle: bool) -> None:
    rgbe = known_rgbe()
    path = tmp_path / "tiny.hdr"
    write_rgbe(path, rgbe, rle)
    image = read_radiance_hdr(path)
    assert image.dtype == np.float32
    np.testing.assert_array_equal(image, expected_from_rgbe(rgbe))
    assert image[0, 0, 0] == 10.0 * 2.0**-6
    assert np.all(image[1, 3] == 0.0)


def test_radiance_bottom_up_rows_are_flipped(tmp_path: Path) -> None:
    rgbe = known_rgbe()
    path = tmp_path / "flipped.hdr"
    write_rgbe(path, rgbe[::-1], rle=True, resolution="+Y 3 +X 20")
    np.testing.assert_array_equal(read_radiance_hdr(path), expected_from_rgbe(rgbe))


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        (b"P6\n2 2\n255\n", "not a Radiance HDR file"),
        (b"#?RADIANCE\nFORMAT=32-bit_rle_xyze\n\n-Y 1 +X 1\n\0\0\0\0", "pixel format"),
        (b"#?RADIANCE\n\n+X 2 -Y 2\n", "resolution line"),
        (b"#?RADIANCE\n\n-Y 2 +X 2\n\1\1\1\1", "ends early, in scanline 0"),
        (b"#?RADIANCE\n\n-Y 1 +X 8\n\2\2\0\x08\x05\1\1", "corrupt run-length data"),
        (b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe", "truncated Radiance header"),
    ],
)
def test_broken_radiance_files_are_reported(tmp_path: Path, content: bytes, problem: str) -> None:
    path = tmp_path / "broken.hdr"
    path.write_bytes(content)
    with pytest.raises(SceneError, match=f"^{re.escape(str(path))}: .*{re.escape(problem)}"):
        read_radiance_hdr(path)


def test_shared_studio_hdr_decodes() -> None:
    image = load_environment_image(asset("envmaps/studio.hdr"))
    assert image.shape == (512, 1024, 3)
    assert image.dtype == np.float32
    assert np.all(np.isfinite(image))
    assert image.min() >= 0.0
    assert np.mean(image > 0.0) > 0.99
    assert 1.0 < image.max() < 1e5  # a real HDR: light sources far above 1
    assert 1e-3 < float(np.median(image)) < 1.0  # a dim studio lit by two bright lamps
    assert 0.1 < float(image.mean()) < 100.0


def test_shared_png_is_divided_by_255() -> None:
    path = asset("envmaps/derived/studio_ldr.png")
    image = load_environment_image(path)
    with Image.open(path) as stored:
        expected = np.asarray(stored.convert("RGB"), dtype=np.float32) / np.float32(255.0)
    assert image.shape == (512, 1024, 3)
    np.testing.assert_array_equal(image, expected)


@pytest.mark.parametrize("mode", ["RGB", "RGBA", "L"])
def test_png_round_trip(tmp_path: Path, mode: str) -> None:
    rng = np.random.default_rng(1)
    channels = {"RGB": 3, "RGBA": 4, "L": 1}[mode]
    pixels = rng.integers(0, 256, size=(4, 6, channels), dtype=np.uint8)
    path = tmp_path / "env.png"
    Image.fromarray(pixels.squeeze(-1) if channels == 1 else pixels, mode).save(path)
    image = load_environment_image(path)
    rgb = np.repeat(pixels, 3, axis=-1) if channels == 1 else pixels[..., :3]
    np.testing.assert_array_equal(image, rgb.astype(np.float32) / np.float32(255.0))


def test_exr_round_trip(tmp_path: Path) -> None:
    pixels = np.random.default_rng(2).random((5, 8, 3)).astype(np.float32) * 40.0
    path = tmp_path / "env.exr"
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {"RGB": pixels}) as exr_file:
        exr_file.write(str(path))
    np.testing.assert_array_equal(load_environment_image(path), pixels)


def test_exr_grey_channel_fills_rgb(tmp_path: Path) -> None:
    grey = np.linspace(0.0, 3.0, 12, dtype=np.float32).reshape(3, 4).astype(np.float16)
    path = tmp_path / "grey.exr"
    header = {"compression": OpenEXR.NO_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {"Y": grey}) as exr_file:
        exr_file.write(str(path))
    image = load_environment_image(path)
    assert image.dtype == np.float32
    np.testing.assert_array_equal(image, np.repeat(grey.astype(np.float32)[..., None], 3, -1))


def test_environment_intensity_scales_the_image(tmp_path: Path) -> None:
    rgbe = known_rgbe()
    write_rgbe(tmp_path / "env.hdr", rgbe, rle=True)
    environment = {"type": "image", "path": "env.hdr", "intensity": 0.5}
    sphere = {"type": "sphere", "center": [0, 0, 0], "radius": 1}
    scene = load_scene_file(write_scene(tmp_path, [sphere], environment=environment))
    np.testing.assert_array_equal(scene.environment.image, 0.5 * expected_from_rgbe(rgbe))
    assert scene.environment.source == str(tmp_path / "env.hdr")
    assert isinstance(scene.objects[0], Sphere)


def test_default_environment_is_the_sky(tmp_path: Path) -> None:
    sphere = {"type": "sphere", "center": [0, 0, 0], "radius": 1}
    scene = load_scene_file(write_scene(tmp_path, [sphere]))
    assert scene.environment.source == "sky"
    assert scene.environment.image.shape == (256, 512, 3)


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


def test_documented_example_loads_with_the_shared_assets() -> None:
    docs = Path(__file__).resolve().parents[2] / "docs" / "scenes.md"
    example = docs.read_text().split("```json\n", 1)[1].split("```", 1)[0]
    base_dir = asset("envmaps/sunset.hdr").parents[1]
    scene = build_scene(parse_scene_text(example, base_dir), "example")
    assert [type(item) for item in scene.objects] == [Quad, Sphere, Mesh]
    bunny = scene.objects[2]
    assert isinstance(bunny, Mesh)
    assert bunny.vertices[:, 1].min() == pytest.approx(0.0, abs=0.01)  # it stands on the floor
    assert scene.environment.image.shape == (512, 1024, 3)
