"""The JSON scene format: defaults, accepted forms and one-line errors naming the field."""

from __future__ import annotations

import copy
import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rwarp.common.scene import Light, Material, Quad, Sphere
from rwarp.common.scene_json import (
    ImageEnvironmentSpec,
    MeshSpec,
    SceneError,
    SkySpec,
    parse_scene_dict,
    parse_scene_text,
)

BASE_DIR = Path("/scenes/demo")


def minimal_scene() -> dict[str, Any]:
    return {
        "camera": {"eye": [0, 2, 8], "target": [0, 1, 0]},
        "objects": [{"type": "sphere", "center": [0, 1, 0], "radius": 1}],
    }


def full_scene() -> dict[str, Any]:
    return {
        "camera": {"eye": [0, 2, 8], "target": [0, 1, 0], "up": [0, 1, 0], "fov_y_deg": 45},
        "light": {"direction": [0, -1, 0], "color": [1, 0.9, 0.8], "ambient": 0.1},
        "environment": {"type": "image", "path": "env.hdr", "intensity": 2.0},
        "objects": [
            {
                "type": "sphere",
                "center": [0, 1, 0],
                "radius": 1.0,
                "material": {"albedo": [1, 0, 0], "reflectivity": 0.5},
            },
            {"type": "quad", "corner": [-5, 0, 5], "edge_u": [10, 0, 0], "edge_v": [0, 0, -10]},
            {
                "type": "mesh",
                "path": "models/bunny.obj",
                "scale": [1, 2, 3],
                "rotate_deg": [0, 90, 0],
                "translate": [1, 0, 0],
                "smooth": False,
                "material": {"reflectivity": 1},
            },
        ],
    }


def test_minimal_scene_gets_documented_defaults() -> None:
    spec = parse_scene_dict(minimal_scene(), BASE_DIR)
    # up defaults to +Y: no roll (the right axis is level), looking from (0, 2, 8) at (0, 1, 0)
    right, up, back = spec.camera.basis()
    np.testing.assert_allclose(right, [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(back, np.array([0.0, 1.0, 8.0]) / np.sqrt(65.0), atol=1e-12)
    np.testing.assert_allclose(up, np.cross(back, right), atol=1e-12)
    assert spec.camera.fov_y_deg == 60.0
    default_light = Light()
    np.testing.assert_array_equal(spec.light.direction, default_light.direction)
    assert spec.light.color == default_light.color
    assert spec.light.ambient == default_light.ambient
    assert spec.environment == SkySpec()
    (sphere,) = spec.objects
    assert isinstance(sphere, Sphere)
    assert sphere.material == Material()
    assert sphere.material.albedo == (0.8, 0.8, 0.8)
    assert sphere.material.reflectivity == 0.0


def test_mesh_defaults() -> None:
    data = minimal_scene()
    data["objects"] = [{"type": "mesh", "path": "bunny.ply"}]
    (mesh,) = parse_scene_dict(data, BASE_DIR).objects
    assert mesh == MeshSpec(path=BASE_DIR / "bunny.ply")
    assert mesh.scale == (1.0, 1.0, 1.0)
    assert mesh.rotate_deg == (0.0, 0.0, 0.0)
    assert mesh.translate == (0.0, 0.0, 0.0)
    assert mesh.smooth is True


def test_full_scene_is_read_field_by_field() -> None:
    spec = parse_scene_dict(full_scene(), BASE_DIR)
    assert spec.camera.fov_y_deg == 45.0
    np.testing.assert_array_equal(spec.light.direction, [0.0, -1.0, 0.0])
    assert spec.light.color == (1.0, 0.9, 0.8)
    assert spec.light.ambient == 0.1
    assert spec.environment == ImageEnvironmentSpec(path=BASE_DIR / "env.hdr", intensity=2.0)
    sphere, quad, mesh = spec.objects
    assert isinstance(sphere, Sphere)
    assert sphere.material == Material(albedo=(1.0, 0.0, 0.0), reflectivity=0.5)
    assert isinstance(quad, Quad)
    np.testing.assert_array_equal(quad.edge_v, [0.0, 0.0, -10.0])
    assert mesh == MeshSpec(
        path=BASE_DIR / "models" / "bunny.obj",
        scale=(1.0, 2.0, 3.0),
        rotate_deg=(0.0, 90.0, 0.0),
        translate=(1.0, 0.0, 0.0),
        smooth=False,
        material=Material(reflectivity=1.0),
    )


def test_uniform_scale_becomes_three_equal_factors() -> None:
    data = minimal_scene()
    data["objects"] = [{"type": "mesh", "path": "m.stl", "scale": 2.5}]
    (mesh,) = parse_scene_dict(data, BASE_DIR).objects
    assert isinstance(mesh, MeshSpec)
    assert mesh.scale == (2.5, 2.5, 2.5)


def test_absolute_paths_are_kept() -> None:
    data = minimal_scene()
    data["environment"] = {"type": "image", "path": "/maps/sky.exr"}
    spec = parse_scene_dict(data, BASE_DIR)
    assert spec.environment == ImageEnvironmentSpec(path=Path("/maps/sky.exr"))


def _set(data: dict[str, Any], path: str, value: object) -> None:
    """Set ``value`` at a dotted path like ``objects.0.material.albedo`` (creating dicts)."""
    *parents, last = path.split(".")
    node: Any = data
    for key in parents:
        node = node[int(key)] if key.isdigit() else node.setdefault(key, {})
    if last.isdigit():
        node[int(last)] = value
    else:
        node[last] = value


def _delete(data: dict[str, Any], path: str) -> None:
    *parents, last = path.split(".")
    node: Any = data
    for key in parents:
        node = node[int(key)] if key.isdigit() else node[key]
    del node[last]


BAD_VALUES = [
    ("objects.0.material.reflectivity", 1.5,
     "objects[0].material.reflectivity: must be a number in [0, 1], got 1.5"),
    ("objects.0.material.transmission", -0.5,
     "objects[0].material.transmission: must be a number in [0, 1], got -0.5"),
    ("objects.0.material.transmission", float("nan"),
     "objects[0].material.transmission: must be a finite number, got NaN"),
    ("objects.0.material.ior", 0.9, "objects[0].material.ior: must be a number in [1, 3], got 0.9"),
    ("objects.0.material.ior", 3.5, "objects[0].material.ior: must be a number in [1, 3], got 3.5"),
    ("objects.0.material.ior", "glass", 'objects[0].material.ior: expected a number, got "glass"'),
    ("camera.eye", [1, 2], "camera.eye: expected 3 numbers, got [1, 2]"),
    ("objects.0.type", "cube",
     "objects[0].type: unknown object type 'cube' (expected sphere, quad, mesh)"),
    ("objects.0.radius", 0, "objects[0].radius: must be a positive number, got 0"),
    ("objects.0.radius", -1.0, "objects[0].radius: must be a positive number, got -1.0"),
    ("objects.0.radius", "1", 'objects[0].radius: expected a number, got "1"'),
    ("objects.0.radius", True, "objects[0].radius: expected a number, got true"),
    ("objects.0.center", [0, float("nan"), 0],
     "objects[0].center[1]: must be a finite number, got NaN"),
    ("camera.target", [0, 0, float("inf")],
     "camera.target[2]: must be a finite number, got Infinity"),
    ("camera.fov_y_deg", 180, "camera.fov_y_deg: must be a number in (0, 179), got 180.0"),
    ("camera.target", [0, 2, 8], "camera.target: must differ from camera.eye"),
    ("camera.up", [0, 1, 8], "camera.up: must not be zero or parallel to target - eye"),
    ("camera", [0, 1, 2], "camera: expected an object, got [0, 1, 2]"),
    ("light.direction", [0, 0, 0], "light.direction: must not be the zero vector"),
    ("light.ambient", -0.1, "light.ambient: must be a non-negative number, got -0.1"),
    ("light.color", [1, -1, 1], "light.color: must be non-negative numbers, got [1.0, -1.0, 1.0]"),
    ("objects.0.material.albedo", [0.5, 1.2, 0.5],
     "objects[0].material.albedo: must be numbers in [0, 1], got [0.5, 1.2, 0.5]"),
    ("objects.0.material.shininess", 3, "objects[0].material: unknown field 'shininess'"),
    ("objects.0.radious", 1, "objects[0]: unknown field 'radious' (did you mean 'radius'?)"),
    ("lights", {}, "scene: unknown field 'lights' (did you mean 'light'?)"),
    ("environment", {"type": "cubemap"},
     "environment.type: unknown environment type 'cubemap' (expected sky, image)"),
    ("environment", {"type": "image"}, "environment.path: required field missing"),
    ("environment", {"type": "image", "path": "a.hdr", "intensity": 0},
     "environment.intensity: must be a positive number, got 0"),
    ("environment", {"type": "image", "path": "a.gif"},
     "environment.path: unsupported image format '.gif' in 'a.gif'"),
    ("environment", {"type": "sky", "path": "a.hdr"}, "environment: unknown field 'path'"),
    ("objects", [], "objects: must contain at least one object"),
    ("objects", {}, "objects: expected a list of objects, got {}"),
    ("objects.0", [1], "objects[0]: expected an object, got [1]"),
    ("objects.0", {"center": [0, 0, 0]}, "objects[0].type: required field missing"),
]  # fmt: skip


@pytest.mark.parametrize(("field", "value", "message"), BAD_VALUES)
def test_bad_value_is_reported_with_its_field(field: str, value: object, message: str) -> None:
    data = minimal_scene()
    _set(data, field, value)
    with pytest.raises(SceneError, match="^" + re.escape(message)):
        parse_scene_dict(data, BASE_DIR)


QUAD_ERRORS = [
    ({"edge_u": [0, 0, 0]}, "objects[0].edge_u: must not be the zero vector"),
    ({"edge_v": [0, 0, 0]}, "objects[0].edge_v: must not be the zero vector"),
    ({"edge_v": [-2, 0, 0]}, "objects[0].edge_v: must not be parallel to edge_u"),
    ({"corner": [0, 0]}, "objects[0].corner: expected 3 numbers, got [0, 0]"),
]


@pytest.mark.parametrize(("override", "message"), QUAD_ERRORS)
def test_bad_quad_is_rejected(override: dict[str, object], message: str) -> None:
    quad = {"type": "quad", "corner": [0, 0, 0], "edge_u": [1, 0, 0], "edge_v": [0, 1, 0]}
    data = minimal_scene()
    data["objects"] = [{**quad, **override}]
    with pytest.raises(SceneError, match="^" + re.escape(message)):
        parse_scene_dict(data, BASE_DIR)


MESH_ERRORS = [
    ({"scale": 0}, "objects[0].scale: must be a positive number, got 0"),
    ({"scale": [1, 0, 1]}, "objects[0].scale: must be positive numbers, got [1.0, 0.0, 1.0]"),
    ({"scale": [1, 2]}, "objects[0].scale: expected 3 numbers, got [1, 2]"),
    ({"smooth": "yes"}, 'objects[0].smooth: expected true or false, got "yes"'),
    ({"rotate_deg": [0, 0]}, "objects[0].rotate_deg: expected 3 numbers, got [0, 0]"),
    ({"path": "bunny.fbx"}, "objects[0].path: unsupported mesh format '.fbx'"),
    ({"path": ""}, 'objects[0].path: expected a file path string, got ""'),
    ({"path": 3}, "objects[0].path: expected a file path string, got 3"),
]


@pytest.mark.parametrize(("override", "message"), MESH_ERRORS)
def test_bad_mesh_is_rejected(override: dict[str, object], message: str) -> None:
    data = minimal_scene()
    data["objects"] = [{"type": "mesh", "path": "bunny.obj", **override}]
    with pytest.raises(SceneError, match="^" + re.escape(message)):
        parse_scene_dict(data, BASE_DIR)


@pytest.mark.parametrize("field", ["camera", "objects", "camera.eye", "camera.target"])
def test_required_fields(field: str) -> None:
    data = minimal_scene()
    _delete(data, field)
    with pytest.raises(SceneError, match="^" + re.escape(f"{field}: required field missing")):
        parse_scene_dict(data, BASE_DIR)


def test_error_in_later_object_names_its_index() -> None:
    data = full_scene()
    data["objects"][2]["material"]["reflectivity"] = 1.5
    with pytest.raises(SceneError, match=re.escape("objects[2].material.reflectivity")):
        parse_scene_dict(data, BASE_DIR)


def test_top_level_must_be_an_object() -> None:
    with pytest.raises(SceneError, match=re.escape("scene: expected an object, got [1, 2]")):
        parse_scene_dict([1, 2], BASE_DIR)


def test_messages_are_one_line() -> None:
    data = full_scene()
    data["objects"][1]["edge_v"] = [20, 0, 0]
    with pytest.raises(SceneError) as raised:
        parse_scene_dict(data, BASE_DIR)
    assert "\n" not in str(raised.value)


def test_input_is_not_modified() -> None:
    data = full_scene()
    original = copy.deepcopy(data)
    parse_scene_dict(data, BASE_DIR)
    assert data == original


def test_json_text_is_parsed_like_the_dict() -> None:
    text = json.dumps(full_scene(), indent=2)
    assert (
        parse_scene_text(text, BASE_DIR).objects[2]
        == parse_scene_dict(full_scene(), BASE_DIR).objects[2]
    )


def test_invalid_json_reports_line_and_column() -> None:
    text = '{\n  "camera": {"eye": [0, 2, 8] "target": [0, 0, 0]}\n}'
    with pytest.raises(SceneError, match=r"^invalid JSON at line 2, column 31: Expecting"):
        parse_scene_text(text, BASE_DIR)


def test_duplicate_keys_are_rejected() -> None:
    text = '{"camera": {"eye": [0, 2, 8], "eye": [0, 3, 8], "target": [0, 0, 0]}, "objects": []}'
    with pytest.raises(SceneError, match="field 'eye' appears twice"):
        parse_scene_text(text, BASE_DIR)


def test_non_finite_json_literals_are_rejected() -> None:
    text = '{"camera": {"eye": [0, NaN, 8], "target": [0, 0, 0]}, "objects": []}'
    with pytest.raises(SceneError, match=re.escape("camera.eye[1]: must be a finite number")):
        parse_scene_text(text, BASE_DIR)


def test_documented_example_is_valid() -> None:
    docs = Path(__file__).resolve().parents[2] / "docs" / "scenes.md"
    example = docs.read_text().split("```json\n", 1)[1].split("```", 1)[0]
    spec = parse_scene_text(example, BASE_DIR)
    assert [type(item) for item in spec.objects] == [Quad, Sphere, MeshSpec]


def test_glass_fields_parse_with_their_defaults() -> None:
    data = minimal_scene()
    data["objects"][0]["material"] = {"transmission": 0.9, "ior": 1.33}
    material = parse_scene_dict(data, BASE_DIR).objects[0].material
    assert (material.transmission, material.ior, material.reflectivity) == (0.9, 1.33, 0.0)
    assert (Material().transmission, Material().ior) == (0.0, 1.5)  # opaque unless told
