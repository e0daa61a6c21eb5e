"""Scenes defined in code, needing no files: ``thesis``, ``rough`` and ``glass`` (see
``docs/scenes.md``).

Both share an open room 10 units wide: floor ``y = 0`` over ``x, z in [-5, 5]``, walls 4 high
at ``z = -5`` (back), ``x = -5`` (left) and ``x = 5`` (right), no ceiling and no front wall.
The floor and the back wall are tinted mirrors. ``thesis`` follows the thesis's test scene
(a large and a small mirror sphere on the floor); ``rough`` replaces the large sphere with a
bumpy mirror ball whose neighbouring normals differ a lot, the hard case for the client;
``glass`` puts glass in the room (docs/scenes.md "Glass"): a solid sphere, a block that
reflects totally inside at grazing views, and a thin sheet with a mirror sphere behind it, in
front of coloured panels.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh
from numpy.typing import NDArray

from rwarp.common.camera import start_camera
from rwarp.common.scene import Environment, Light, Material, Mesh, Quad, Scene, SceneObject, Sphere
from rwarp.common.scene_json import SceneError
from rwarp.server.environment import procedural_sky
from rwarp.server.scene_loader import flat_shaded_mesh, load_scene_file

BUILTIN_SCENES = ("thesis", "rough", "glass")

ROOM_HALF_WIDTH = 5.0
WALL_HEIGHT = 4.0

FLOOR_MIRROR = Material(albedo=(0.55, 0.6, 0.7), reflectivity=0.7)
BACK_WALL_MIRROR = Material(albedo=(0.85, 0.8, 0.6), reflectivity=0.8)
LEFT_WALL = Material(albedo=(0.75, 0.22, 0.18), reflectivity=0.0)
RIGHT_WALL = Material(albedo=(0.3, 0.7, 0.4), reflectivity=0.0)
LARGE_SPHERE = Material(albedo=(0.9, 0.9, 0.9), reflectivity=0.85)
SMALL_SPHERE = Material(albedo=(0.9, 0.7, 0.3), reflectivity=0.6)
BUMPY_BALL = Material(albedo=(0.8, 0.85, 0.9), reflectivity=0.8)
GLASS = Material(albedo=(0.9, 0.9, 0.9), transmission=1.0, ior=1.5)
SHEET = Material(albedo=(0.9, 0.9, 0.9), reflectivity=0.0, transmission=0.85, ior=1.5)
PANEL_COLOURS = ((0.85, 0.2, 0.2), (0.95, 0.8, 0.2), (0.2, 0.7, 0.3), (0.2, 0.35, 0.85))

LARGE_SPHERE_CENTER = (-1.4, 1.6, -0.8)
LARGE_SPHERE_RADIUS = 1.6
SMALL_SPHERE_CENTER = (2.0, 0.8, 1.2)
SMALL_SPHERE_RADIUS = 0.8

BUMPY_BALL_FLOOR_POSITION = (-1.4, -0.8)
BUMPY_BALL_RADIUS = 1.5
# Displacement along the normal, as a fraction of the radius: (amplitude, frequency, axis).
# The axes are unit vectors; the sum stays within +-12 % of the radius.
BUMP_WAVES = (
    (0.05, 7.0, (0.0, 1.0, 0.0)),
    (0.035, 11.0, (0.8, 0.0, 0.6)),
    (0.03, 17.0, (0.36, 0.48, -0.8)),
    (0.025, 23.0, (-0.6, 0.64, 0.48)),
)


def room() -> tuple[Quad, ...]:
    """Floor, back wall, left wall and right wall, in that order."""
    half, height = ROOM_HALF_WIDTH, WALL_HEIGHT
    up = np.array([0.0, height, 0.0])
    floor = Quad(
        np.array([-half, 0.0, half]),
        np.array([2 * half, 0.0, 0.0]),
        np.array([0.0, 0.0, -2 * half]),
        FLOOR_MIRROR,
    )
    back = Quad(np.array([-half, 0.0, -half]), np.array([2 * half, 0.0, 0.0]), up, BACK_WALL_MIRROR)
    left = Quad(np.array([-half, 0.0, half]), np.array([0.0, 0.0, -2 * half]), up, LEFT_WALL)
    right = Quad(np.array([half, 0.0, -half]), np.array([0.0, 0.0, 2 * half]), up, RIGHT_WALL)
    return floor, back, left, right


def bumpy_ball(
    floor_position: tuple[float, float] = BUMPY_BALL_FLOOR_POSITION,
    radius: float = BUMPY_BALL_RADIUS,
) -> Mesh:
    """An icosphere (5 subdivisions) displaced along its normals by ``BUMP_WAVES``.

    A unit-sphere point ``p`` moves to ``radius * (1 + h(p)) * p`` (see ``bump_height``), then
    the ball is shifted to stand on the floor (lowest vertex at ``y = 0``) above
    ``floor_position = (x, z)``. The vertex normals are trimesh's, computed after displacement.
    """
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    unit = np.asarray(sphere.vertices, dtype=np.float64)
    unit = unit / np.linalg.norm(unit, axis=1, keepdims=True)
    vertices = radius * (1.0 + bump_height(unit))[:, None] * unit
    x, z = floor_position
    vertices = vertices + np.array([x, -vertices[:, 1].min(), z])
    displaced = trimesh.Trimesh(vertices=vertices, faces=sphere.faces, process=False)
    normals = np.asarray(displaced.vertex_normals, dtype=np.float64)
    faces = np.asarray(displaced.faces, dtype=np.int64)
    return Mesh(vertices, faces, normals, BUMPY_BALL, smooth=True, name="bumpy_ball")


def bump_height(unit_points: NDArray[np.float64]) -> NDArray[np.float64]:
    """Relative displacement of unit-sphere points (N, 3) for ``bumpy_ball``.

    ``h(p) = sum over BUMP_WAVES of a * sin(f * (axis . p)) * cos(f * (axis . q))`` with
    ``q = (p.z, p.x, p.y)``.
    """
    swizzled = unit_points[:, [2, 0, 1]]
    height = np.zeros(unit_points.shape[0])
    for amplitude, frequency, axis in BUMP_WAVES:
        direction = np.asarray(axis, dtype=np.float64)
        height += (
            amplitude
            * np.sin(frequency * (unit_points @ direction))
            * np.cos(frequency * (swizzled @ direction))
        )
    return height


def thesis_scene() -> Scene:
    spheres = (
        Sphere(np.array(LARGE_SPHERE_CENTER), LARGE_SPHERE_RADIUS, LARGE_SPHERE),
        Sphere(np.array(SMALL_SPHERE_CENTER), SMALL_SPHERE_RADIUS, SMALL_SPHERE),
    )
    return _room_scene("thesis", spheres)


def rough_scene() -> Scene:
    small = Sphere(np.array(SMALL_SPHERE_CENTER), SMALL_SPHERE_RADIUS, SMALL_SPHERE)
    return _room_scene("rough", (bumpy_ball(), small))


def box(
    center: tuple[float, float, float],
    half_sizes: tuple[float, float, float],
    material: Material,
    name: str = "box",
) -> Mesh:
    """A closed axis-aligned box of 12 triangles with flat normals (a slab when one side is
    thin)."""
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    faces = np.array([
        [0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
        [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3],
    ], np.int64)  # fmt: skip
    vertices = np.asarray(center, float) + corners * np.asarray(half_sizes, float)
    return flat_shaded_mesh(vertices, faces, material, name)


def glass_scene() -> Scene:
    """The room with glass: a glass sphere where ``thesis`` has its large mirror, a glass block
    right of it, a sheet with the small mirror sphere behind it, and eight coloured panels
    standing before the back mirror (what the glass bends)."""
    panels = tuple(
        Quad(np.array([-4.0 + i, 0.0, -4.6]), np.array([1.0, 0.0, 0.0]),
             np.array([0.0, 2.2, 0.0]), Material(PANEL_COLOURS[i % 4]))
        for i in range(8)
    )  # fmt: skip
    block = box((2.4, 0.9, 0.9), (0.6, 0.9, 0.35), GLASS, "block")
    contents: tuple[SceneObject, ...] = (
        Sphere(np.array(LARGE_SPHERE_CENTER), 1.3, GLASS),
        block,
        Quad(np.array([-0.2, 0.1, -1.8]), np.array([1.8, 0.0, 0.0]),
             np.array([0.0, 2.0, 0.0]), SHEET),
        Sphere(np.array([0.7, 0.7, -3.2]), 0.7, SMALL_SPHERE),
        *panels,
    )  # fmt: skip
    return _room_scene("glass", contents)


def builtin_scene(name: str) -> Scene:
    """One of ``BUILTIN_SCENES`` by name."""
    builders = {"thesis": thesis_scene, "rough": rough_scene, "glass": glass_scene}
    if name not in builders:
        raise SceneError(f"unknown built-in scene {name!r} (expected {', '.join(BUILTIN_SCENES)})")
    return builders[name]()


def load_scene(name_or_path: str) -> Scene:
    """A built-in scene by name, or the scene in a ``.json`` file (what the CLI accepts)."""
    if name_or_path in BUILTIN_SCENES:
        return builtin_scene(name_or_path)
    path = Path(name_or_path)
    if path.suffix.lower() == ".json" or path.exists():
        return load_scene_file(path)
    raise SceneError(
        f"unknown scene {name_or_path!r}: expected a built-in scene "
        f"({', '.join(BUILTIN_SCENES)}) or the path of a .json scene file"
    )


def _room_scene(name: str, contents: tuple[SceneObject, ...]) -> Scene:
    return Scene(
        camera=start_camera(),  # the tools' start: outside the open side
        light=Light(ambient=0.3),
        environment=Environment(image=procedural_sky(), source="sky"),
        objects=(*room(), *contents),
        name=name,
    )
