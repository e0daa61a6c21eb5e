"""Scenes with glass for the refraction tests and benchmarks: coloured stripes behind the
glass, so that what the glass bends shows (a plain wall hides a wrong refraction)."""

from __future__ import annotations

import numpy as np

from rwarp.common.camera import Camera
from rwarp.common.scene import Material, Mesh, Quad, Scene, SceneObject, Sphere
from rwarp.server.builtin_scenes import box as builtin_box
from tests.server.test_raytracer import make_scene

GLASS = Material((0.9, 0.9, 0.9), 0.0, 1.0, 1.5)
WATER = Material((0.9, 0.9, 0.9), 0.0, 1.0, 1.33)
STRIPE_COLOURS = ((0.9, 0.2, 0.2), (0.2, 0.8, 0.3), (0.2, 0.3, 0.9), (0.9, 0.8, 0.2))


def striped_wall(z: float = -2.0, stripes: int = 12, width: float = 8.0) -> list[Quad]:
    """Vertical stripes of four colours across a wall at depth ``z``."""
    step = width / stripes
    return [
        Quad(np.array([-width / 2 + i * step, -1.0, z]), np.array([step, 0.0, 0.0]),
             np.array([0.0, 4.0, 0.0]), Material(STRIPE_COLOURS[i % 4], 0.0))
        for i in range(stripes)
    ]  # fmt: skip


def box(
    center: tuple[float, float, float], size: tuple[float, float, float], material: Material
) -> Mesh:
    """A closed box of ``size`` (whole edge lengths) about ``center``, flat-shaded."""
    return builtin_box(center, (0.5 * size[0], 0.5 * size[1], 0.5 * size[2]), material)


def floor(y: float = -1.0, k: float = 0.0) -> Quad:
    return Quad(np.array([-4.0, y, 3.0]), np.array([8.0, 0, 0]), np.array([0, 0, -5.5]),
                Material((0.7, 0.7, 0.7), k))  # fmt: skip


def glass_room(kind: str, camera: Camera) -> Scene:
    """``sphere``, ``slab``, ``mesh`` (water: a thick box, ior 1.33) or ``sheet`` in front of
    the stripes, on a floor."""
    glass: SceneObject = {
        "sphere": lambda: Sphere(np.array([0.0, 0.2, 0.0]), 0.9, GLASS),
        "slab": lambda: box((0.0, 0.3, 0.3), (2.2, 1.8, 0.35), GLASS),
        "mesh": lambda: box((0.0, 0.1, 0.0), (1.8, 1.4, 1.2), WATER),
        "sheet": lambda: Quad(np.array([-1.0, -0.6, 0.5]), np.array([2.0, 0, 0]),
                              np.array([0, 1.8, 0]), Material((0.9, 0.9, 0.9), 0.0, 0.9, 1.5)),
    }[kind]()  # fmt: skip
    return make_scene((*striped_wall(), floor(), glass), camera)


def glass_camera() -> Camera:
    return Camera.look_at(np.array([0.4, 0.9, 4.0]), np.array([0.0, 0.2, 0.0]), fov_y_deg=45)
