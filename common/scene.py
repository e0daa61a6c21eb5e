"""The scene model: what the raytracer renders. Model no more than the scene needs.

A ``Scene`` is fully resolved: meshes are already loaded and transformed to world space,
the environment is an equirectangular float32 image (procedural skies are generated into
one), so rendering needs no file access. Object ids are indices into ``Scene.objects``.

Shading (documented for independent re-implementation in ``docs/scenes.md``):
``diffuse = albedo * (ambient + max(0, n . l)) * light.color`` with ``l = -normalize(direction)``
and ``n`` the shading normal turned to face the incoming ray.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from rwarp.common.camera import Camera


@dataclass(frozen=True)
class Material:
    """How a surface shades (``docs/scenes.md``, "Materials").

    ``reflectivity`` k mixes the diffuse colour with the mirror reflection; ``transmission`` t
    makes that share of the surface a dielectric interface of refractive index ``ior``
    (glass: a solid for spheres and closed meshes, a thin sheet for quads), whose own split
    between reflection and refraction is Fresnel's F for the view angle:
    ``final = (1 - t) ((1 - k) diffuse + k reflection) + t (F reflection + (1 - F) refraction)``.
    """

    albedo: tuple[float, float, float] = (0.8, 0.8, 0.8)
    reflectivity: float = 0.0
    transmission: float = 0.0
    ior: float = 1.5


@dataclass(frozen=True)
class Sphere:
    center: NDArray[np.float64]
    radius: float
    material: Material = field(default_factory=Material)


@dataclass(frozen=True)
class Quad:
    """The parallelogram ``corner + s * edge_u + t * edge_v`` for s, t in [0, 1]."""

    corner: NDArray[np.float64]
    edge_u: NDArray[np.float64]
    edge_v: NDArray[np.float64]
    material: Material = field(default_factory=Material)


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh in world space with per-vertex normals (interpolated when ``smooth``)."""

    vertices: NDArray[np.float64]  # (V, 3)
    faces: NDArray[np.int64]  # (F, 3)
    vertex_normals: NDArray[np.float64]  # (V, 3), unit length
    material: Material = field(default_factory=Material)
    smooth: bool = True
    name: str = "mesh"


SceneObject = Sphere | Quad | Mesh


@dataclass(frozen=True)
class Light:
    """One directional light; ``direction`` is the way the light travels."""

    direction: NDArray[np.float64] = field(default_factory=lambda: np.array([-0.4, -1.0, -0.3]))
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ambient: float = 0.2


@dataclass(frozen=True)
class Environment:
    """Equirectangular environment: ``image`` is (h, w, 3) float32, linear, already scaled.

    Direction ``d`` maps to ``u = atan2(d.x, d.z) / (2 pi) + 0.5``, ``v = acos(d.y) / pi``;
    ``v = 0`` is the top row. Sampling is bilinear between texel centres, wrapping in u and
    clamping in v.
    """

    image: NDArray[np.float32]
    source: str = "sky"


@dataclass(frozen=True)
class Scene:
    camera: Camera
    light: Light
    environment: Environment
    objects: tuple[SceneObject, ...]
    name: str = "scene"
