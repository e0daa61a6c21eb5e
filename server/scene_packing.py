"""Scene data flattened for the raytracing shader.

Spheres, quads and materials become GLSL constant lists (compiled into the program);
mesh triangles are reordered by a BVH built in numpy (``rwarp.server.bvh``) and go into storage
buffers: nodes, three corner positions and three vertex normals per triangle.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from rwarp.common.camera import normalize
from rwarp.common.scene import Mesh, Quad, Scene, Sphere
from rwarp.server.bvh import NODE_DTYPE, build_bvh

MAX_ANALYTIC_OBJECTS = 256  # spheres plus quads compiled into the program as constants


@dataclass
class PackedScene:
    """Scene data as the float32 arrays the shader's storage buffers hold."""

    spheres: NDArray[np.float32]
    quads: NDArray[np.float32]
    materials: NDArray[np.float32]
    triangle_positions: NDArray[np.float32]
    triangle_normals: NDArray[np.float32]
    nodes: NDArray[np.void]
    bvh_build_s: float = 0.0
    counts: dict[str, int] = field(default_factory=dict)
    # One row per object, only when some object is glass: transmission, ior, 1 for a thin
    # sheet (a quad), 0 (a scene without glass compiles the program it always did).
    glass: NDArray[np.float32] | None = None


def pack_scene(scene: Scene) -> PackedScene:
    """Flatten a scene for upload; mesh triangles are reordered by a freshly built BVH."""
    analytic = sum(isinstance(obj, Sphere | Quad) for obj in scene.objects)
    if analytic > MAX_ANALYTIC_OBJECTS:
        raise ValueError(
            f"scene has {analytic} spheres and quads; at most {MAX_ANALYTIC_OBJECTS} are supported "
            "(use a mesh for many primitives)"
        )
    spheres: list[list[float]] = []
    quads: list[list[float]] = []
    materials: list[list[float]] = []
    meshes: list[tuple[int, Mesh]] = []
    for object_id, obj in enumerate(scene.objects):
        materials.append([*obj.material.albedo, obj.material.reflectivity])
        if isinstance(obj, Sphere):
            spheres += [[*obj.center, obj.radius], [object_id, 0.0, 0.0, 0.0]]
        elif isinstance(obj, Quad):
            quads += _pack_quad(obj, object_id)
        else:
            meshes.append((object_id, obj))
    positions, normals, nodes, build_s = _pack_triangles(meshes)
    glass = None
    if any(obj.material.transmission > 0.0 for obj in scene.objects):
        rows = [
            [obj.material.transmission, obj.material.ior, float(isinstance(obj, Quad)), 0.0]
            for obj in scene.objects
        ]
        glass = np.array(rows, np.float32)
    return PackedScene(
        spheres=np.array(spheres or [[0.0] * 4], np.float32),
        quads=np.array(quads or [[0.0] * 4], np.float32),
        materials=np.array(materials or [[0.0] * 4], np.float32),
        triangle_positions=positions,
        triangle_normals=normals,
        nodes=nodes,
        bvh_build_s=build_s,
        counts={
            "spheres": len(spheres) // 2,
            "quads": len(quads) // 4,
            "triangles": len(positions) // 3 if len(meshes) else 0,
            "objects": len(scene.objects),
        },
        glass=glass,
    )


def _pack_quad(quad: Quad, object_id: int) -> list[list[float]]:
    """Plane and dual edge vectors.

    A point ``p = corner + s * edge_u + r * edge_v`` has ``s = dual_u . (p - corner)`` and
    ``r = dual_v . (p - corner)``.
    """
    normal = normalize(np.cross(quad.edge_u, quad.edge_v))
    across_v = np.cross(quad.edge_v, normal)
    across_u = np.cross(normal, quad.edge_u)
    dual_u = across_v / np.dot(quad.edge_u, across_v)
    dual_v = across_u / np.dot(quad.edge_v, across_u)
    return [
        [*normal, float(np.dot(normal, quad.corner))],
        [*quad.corner, object_id],
        [*dual_u, 0.0],
        [*dual_v, 0.0],
    ]


def _pack_triangles(
    meshes: list[tuple[int, Mesh]],
) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.void], float]:
    if not meshes:
        empty = np.zeros((1, 4), np.float32)
        return empty, empty, np.zeros(1, NODE_DTYPE), 0.0
    corners = np.concatenate([mesh.vertices[mesh.faces] for _, mesh in meshes])  # (T, 3, 3)
    corner_normals = np.concatenate([mesh.vertex_normals[mesh.faces] for _, mesh in meshes])
    ids = np.concatenate([np.full(len(mesh.faces), object_id) for object_id, mesh in meshes])
    start = time.perf_counter()
    bvh = build_bvh(corners[:, 0], corners[:, 1], corners[:, 2])
    build_s = time.perf_counter() - start
    corners, corner_normals, ids = corners[bvh.order], corner_normals[bvh.order], ids[bvh.order]
    positions = np.zeros((len(ids), 3, 4), np.float32)
    positions[..., :3] = corners
    positions[:, 0, 3] = ids
    normals = np.zeros((len(ids), 3, 4), np.float32)
    normals[..., :3] = corner_normals
    return positions.reshape(-1, 4), normals.reshape(-1, 4), bvh.nodes, build_s


def glsl_vec4_list(rows: NDArray[np.float32], count: int) -> str:
    """The first ``count`` rows as ``vec4(...), `` items for a GLSL array initialiser."""
    return "".join(
        "vec4(" + ", ".join(f"{float(value):.9g}" for value in row) + "), " for row in rows[:count]
    )


def shader_constants(packed: PackedScene) -> dict[str, object]:
    """The defines ``raytrace.glsl`` expects for this scene."""
    return {
        "NUM_SPHERES": packed.counts["spheres"],
        "NUM_QUADS": packed.counts["quads"],
        "NUM_TRIANGLES": packed.counts["triangles"],
        "SPHERE_DATA": glsl_vec4_list(packed.spheres, 2 * packed.counts["spheres"]),
        "QUAD_DATA": glsl_vec4_list(packed.quads, 4 * packed.counts["quads"]),
        "MATERIAL_DATA": glsl_vec4_list(packed.materials, packed.counts["objects"]),
        **(
            {}
            if packed.glass is None
            else {"HAS_GLASS": 1, "GLASS_DATA": glsl_vec4_list(packed.glass, len(packed.glass))}
        ),
    }
