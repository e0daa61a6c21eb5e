"""The JSON scene file format: parsing and validation, no file access.

``parse_scene_dict`` turns decoded JSON into a ``SceneSpec``: the scene model of
``rwarp.common.scene`` except that meshes and environment images are still *paths* (resolved
against the scene file's folder), to be loaded by ``rwarp.server.scene_loader``. The format, its
defaults and constraints are documented in ``docs/scenes.md``.

Every problem raises ``SceneError`` with a one-line message that starts with the path of the
offending field, e.g. ``objects[2].material.reflectivity: must be a number in [0, 1], got 1.5``.
"""

from __future__ import annotations

import difflib
import json
import math
from collections.abc import Callable, Collection
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rwarp.common.camera import Camera
from rwarp.common.scene import Light, Material, Quad, Sphere

Vec3 = tuple[float, float, float]

MESH_SUFFIXES = (".obj", ".ply", ".gltf", ".glb", ".stl")
IMAGE_SUFFIXES = (".hdr", ".exr", ".png", ".jpg", ".jpeg")


class SceneError(ValueError):
    """A scene description is invalid or one of its files cannot be read."""


@dataclass(frozen=True)
class MeshSpec:
    """A mesh file to load, and how to place it: ``world = R (scale * v) + translate``.

    ``R = Rz Ry Rx`` with the angles of ``rotate_deg = (rx, ry, rz)`` in degrees, i.e.
    rotations about the fixed world X, then Y, then Z axes. ``scale`` is per axis.
    """

    path: Path
    scale: Vec3 = (1.0, 1.0, 1.0)
    rotate_deg: Vec3 = (0.0, 0.0, 0.0)
    translate: Vec3 = (0.0, 0.0, 0.0)
    smooth: bool = True
    material: Material = field(default_factory=Material)


@dataclass(frozen=True)
class SkySpec:
    """The procedural sky of ``rwarp.server.environment.procedural_sky``."""


@dataclass(frozen=True)
class ImageEnvironmentSpec:
    """An equirectangular image file, used as stored and multiplied by ``intensity``."""

    path: Path
    intensity: float = 1.0


ObjectSpec = Sphere | Quad | MeshSpec
EnvironmentSpec = SkySpec | ImageEnvironmentSpec


@dataclass(frozen=True)
class SceneSpec:
    """A validated scene file: ``rwarp.common.scene`` objects, meshes and images still paths."""

    camera: Camera
    light: Light
    environment: EnvironmentSpec
    objects: tuple[ObjectSpec, ...]


def parse_scene_text(text: str, base_dir: Path) -> SceneSpec:
    """Parse JSON text; invalid JSON is reported with its line and column."""
    try:
        data = json.loads(text, object_pairs_hook=_reject_duplicate_keys)
    except json.JSONDecodeError as error:
        raise SceneError(
            f"invalid JSON at line {error.lineno}, column {error.colno}: {error.msg}"
        ) from None
    return parse_scene_dict(data, base_dir)


def parse_scene_dict(data: object, base_dir: Path) -> SceneSpec:
    """Validate decoded JSON and build the ``SceneSpec``; relative paths join ``base_dir``."""
    root = _fields(data, "", ("camera", "light", "environment", "objects"), ("camera", "objects"))
    return SceneSpec(
        camera=_parse_camera(root["camera"], "camera"),
        light=_parse_light(root.get("light", {}), "light"),
        environment=_parse_environment(root.get("environment", {"type": "sky"}), base_dir),
        objects=_parse_objects(root["objects"], base_dir),
    )


# --- sections -------------------------------------------------------------------------------


def _parse_camera(value: object, path: str) -> Camera:
    fields = _fields(value, path, ("eye", "target", "up", "fov_y_deg"), ("eye", "target"))
    eye = _vec3(fields["eye"], f"{path}.eye")
    target = _vec3(fields["target"], f"{path}.target")
    up = _vec3(fields.get("up", [0.0, 1.0, 0.0]), f"{path}.up")
    fov = _number(fields.get("fov_y_deg", 60.0), f"{path}.fov_y_deg")
    if not 0.0 < fov < 179.0:
        raise SceneError(f"{path}.fov_y_deg: must be a number in (0, 179), got {_show(fov)}")
    forward = np.subtract(target, eye)
    if _norm(forward) == 0.0:
        raise SceneError(f"{path}.target: must differ from {path}.eye, got {_show(list(target))}")
    if _norm(np.cross(forward, up)) <= 1e-9 * _norm(forward) * _norm(up):
        raise SceneError(f"{path}.up: must not be zero or parallel to target - eye")
    try:
        return Camera.look_at(np.array(eye), np.array(target), np.array(up), fov)
    except ValueError as error:
        raise SceneError(f"{path}: {error}") from None


def _parse_light(value: object, path: str) -> Light:
    defaults = Light()
    fields = _fields(value, path, ("direction", "color", "ambient"))
    direction = _vec3(fields.get("direction", list(defaults.direction)), f"{path}.direction")
    if _norm(direction) == 0.0:
        raise SceneError(f"{path}.direction: must not be the zero vector")
    color = _vec3(fields.get("color", list(defaults.color)), f"{path}.color")
    _require_all(color, f"{path}.color", lambda c: c >= 0.0, "must be non-negative numbers")
    ambient = _number(fields.get("ambient", defaults.ambient), f"{path}.ambient")
    if ambient < 0.0:
        raise SceneError(f"{path}.ambient: must be a non-negative number, got {_show(ambient)}")
    return Light(direction=np.array(direction), color=color, ambient=ambient)


def _parse_environment(value: object, base_dir: Path) -> EnvironmentSpec:
    path = "environment"
    kind = _type_tag(value, path, ("sky", "image"), "environment")
    if kind == "sky":
        _fields(value, path, ("type",))
        return SkySpec()
    fields = _fields(value, path, ("type", "path", "intensity"), ("path",))
    image_path = _file_path(fields["path"], f"{path}.path", base_dir, IMAGE_SUFFIXES, "image")
    intensity = _positive(fields.get("intensity", 1.0), f"{path}.intensity")
    return ImageEnvironmentSpec(path=image_path, intensity=intensity)


def _parse_objects(value: object, base_dir: Path) -> tuple[ObjectSpec, ...]:
    if not isinstance(value, list):
        raise SceneError(f"objects: expected a list of objects, got {_show(value)}")
    if not value:
        raise SceneError("objects: must contain at least one object")
    parsed = []
    for index, item in enumerate(value):
        path = f"objects[{index}]"
        kind = _type_tag(item, path, tuple(_OBJECT_PARSERS), "object")
        parsed.append(_OBJECT_PARSERS[kind](item, path, base_dir))
    return tuple(parsed)


def _parse_sphere(value: object, path: str, base_dir: Path) -> Sphere:
    fields = _fields(value, path, ("type", "center", "radius", "material"), ("center", "radius"))
    return Sphere(
        center=np.array(_vec3(fields["center"], f"{path}.center")),
        radius=_positive(fields["radius"], f"{path}.radius"),
        material=_parse_material(fields.get("material", {}), f"{path}.material"),
    )


def _parse_quad(value: object, path: str, base_dir: Path) -> Quad:
    names = ("type", "corner", "edge_u", "edge_v", "material")
    fields = _fields(value, path, names, ("corner", "edge_u", "edge_v"))
    corner = _vec3(fields["corner"], f"{path}.corner")
    edge_u = _vec3(fields["edge_u"], f"{path}.edge_u")
    edge_v = _vec3(fields["edge_v"], f"{path}.edge_v")
    for name, edge in (("edge_u", edge_u), ("edge_v", edge_v)):
        if _norm(edge) == 0.0:
            raise SceneError(f"{path}.{name}: must not be the zero vector")
    if _norm(np.cross(edge_u, edge_v)) <= 1e-9 * _norm(edge_u) * _norm(edge_v):
        raise SceneError(f"{path}.edge_v: must not be parallel to edge_u")
    return Quad(
        corner=np.array(corner),
        edge_u=np.array(edge_u),
        edge_v=np.array(edge_v),
        material=_parse_material(fields.get("material", {}), f"{path}.material"),
    )


def _parse_mesh(value: object, path: str, base_dir: Path) -> MeshSpec:
    names = ("type", "path", "scale", "rotate_deg", "translate", "smooth", "material")
    fields = _fields(value, path, names, ("path",))
    smooth = fields.get("smooth", True)
    if not isinstance(smooth, bool):
        raise SceneError(f"{path}.smooth: expected true or false, got {_show(smooth)}")
    return MeshSpec(
        path=_file_path(fields["path"], f"{path}.path", base_dir, MESH_SUFFIXES, "mesh"),
        scale=_scale(fields.get("scale", 1.0), f"{path}.scale"),
        rotate_deg=_vec3(fields.get("rotate_deg", [0.0, 0.0, 0.0]), f"{path}.rotate_deg"),
        translate=_vec3(fields.get("translate", [0.0, 0.0, 0.0]), f"{path}.translate"),
        smooth=smooth,
        material=_parse_material(fields.get("material", {}), f"{path}.material"),
    )


_OBJECT_PARSERS: dict[str, Callable[[object, str, Path], ObjectSpec]] = {
    "sphere": _parse_sphere,
    "quad": _parse_quad,
    "mesh": _parse_mesh,
}


def _parse_material(value: object, path: str) -> Material:
    defaults = Material()
    fields = _fields(value, path, ("albedo", "reflectivity", "transmission", "ior"))
    albedo = _vec3(fields.get("albedo", list(defaults.albedo)), f"{path}.albedo")
    _require_all(albedo, f"{path}.albedo", lambda c: 0.0 <= c <= 1.0, "must be numbers in [0, 1]")
    reflectivity = _number(
        fields.get("reflectivity", defaults.reflectivity), f"{path}.reflectivity"
    )
    if not 0.0 <= reflectivity <= 1.0:
        raise SceneError(
            f"{path}.reflectivity: must be a number in [0, 1], got {_show(reflectivity)}"
        )
    transmission = _number(
        fields.get("transmission", defaults.transmission), f"{path}.transmission"
    )
    if not 0.0 <= transmission <= 1.0:
        raise SceneError(
            f"{path}.transmission: must be a number in [0, 1], got {_show(transmission)}"
        )
    ior = _number(fields.get("ior", defaults.ior), f"{path}.ior")
    if not 1.0 <= ior <= 3.0:
        raise SceneError(f"{path}.ior: must be a number in [1, 3], got {_show(ior)}")
    return Material(albedo, reflectivity, transmission, ior)


# --- field helpers --------------------------------------------------------------------------


def _fields(
    value: object, path: str, allowed: Collection[str], required: Collection[str] = ()
) -> dict[str, object]:
    """``value`` as a JSON object with only ``allowed`` keys and all ``required`` ones."""
    where = path or "scene"
    if not isinstance(value, dict):
        raise SceneError(f"{where}: expected an object, got {_show(value)}")
    for key in value:
        if key not in allowed:
            raise SceneError(f"{where}: unknown field {key!r}{_suggestion(str(key), allowed)}")
    for key in required:
        if key not in value:
            raise SceneError(f"{_join(path, key)}: required field missing")
    return value


def _type_tag(value: object, path: str, known: tuple[str, ...], what: str) -> str:
    """The ``type`` field of an object, which selects how the rest of it is read."""
    if not isinstance(value, dict):
        raise SceneError(f"{path}: expected an object, got {_show(value)}")
    if "type" not in value:
        raise SceneError(f"{path}.type: required field missing (expected {', '.join(known)})")
    kind = value["type"]
    if not isinstance(kind, str) or kind not in known:
        shown = repr(kind) if isinstance(kind, str) else _show(kind)
        raise SceneError(f"{path}.type: unknown {what} type {shown} (expected {', '.join(known)})")
    return kind


def _number(value: object, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise SceneError(f"{path}: expected a number, got {_show(value)}")
    number = float(value)
    if not math.isfinite(number):
        raise SceneError(f"{path}: must be a finite number, got {_show(value)}")
    return number


def _positive(value: object, path: str) -> float:
    number = _number(value, path)
    if number <= 0.0:
        raise SceneError(f"{path}: must be a positive number, got {_show(value)}")
    return number


def _vec3(value: object, path: str) -> Vec3:
    if not isinstance(value, list) or len(value) != 3:
        raise SceneError(f"{path}: expected 3 numbers, got {_show(value)}")
    x, y, z = (_number(item, f"{path}[{index}]") for index, item in enumerate(value))
    return (x, y, z)


def _scale(value: object, path: str) -> Vec3:
    """A positive scalar (uniform scale) or 3 positive numbers (per-axis scale)."""
    if isinstance(value, list):
        scale = _vec3(value, path)
        _require_all(scale, path, lambda s: s > 0.0, "must be positive numbers")
        return scale
    uniform = _positive(value, path)
    return (uniform, uniform, uniform)


def _require_all(vector: Vec3, path: str, test: Callable[[float], bool], rule: str) -> None:
    if not all(test(component) for component in vector):
        raise SceneError(f"{path}: {rule}, got {_show(list(vector))}")


def _file_path(
    value: object, path: str, base_dir: Path, suffixes: tuple[str, ...], what: str
) -> Path:
    if not isinstance(value, str) or not value:
        raise SceneError(f"{path}: expected a file path string, got {_show(value)}")
    resolved = base_dir / value
    if resolved.suffix.lower() not in suffixes:
        raise SceneError(
            f"{path}: unsupported {what} format {resolved.suffix or '(none)'!r} "
            f"in {value!r} (expected {', '.join(suffixes)})"
        )
    return resolved


def _reject_duplicate_keys(pairs: list[tuple[str, object]]) -> dict[str, object]:
    result: dict[str, object] = {}
    for key, item in pairs:
        if key in result:
            raise SceneError(f"invalid JSON: field {key!r} appears twice in one object")
        result[key] = item
    return result


def _suggestion(key: str, allowed: Collection[str]) -> str:
    close = difflib.get_close_matches(key, list(allowed), n=1)
    if close:
        return f" (did you mean {close[0]!r}?)"
    return f" (allowed: {', '.join(sorted(allowed))})"


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _norm(vector: object) -> float:
    return float(np.linalg.norm(np.asarray(vector, dtype=np.float64)))


def _show(value: object, limit: int = 60) -> str:
    """A short JSON-like rendering of a value for error messages."""
    try:
        text = json.dumps(value)
    except (TypeError, ValueError):
        text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."
