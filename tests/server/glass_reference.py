"""A numpy reference of the raytracer's glass (docs/scenes.md "Glass"), written from the
documented model, not from the GLSL: float64, one ray at a time per array element, spheres,
quads and small meshes (every triangle tried: the boxes of the slab and block tests).

``final_colors`` gives the composite of every camera ray:
``(1 - t) ((1 - k) diffuse + k reflected) + t (F reflected + (1 - F) refracted)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from rwarp.common.scene import Mesh, Quad, Scene, Sphere
from rwarp.server.environment import sample_equirect
from tests.server.reference import ray_quad, ray_sphere, ray_triangles

Array = NDArray[np.float64]
MAX_SEGMENTS = 4  # internal segments, as documented
MIN_INSIDE_REFLECTION = 0.1  # weaker inside reflections are not followed: all light leaves
MAX_UNFOLDED = 1  # total reflections before the exit a stored path is unfolded across
OFFSET = 2e-5  # the raytracer's surface offset, relative to the distance from the origin


def fresnel(cos_i: Array, n1: float | Array, n2: float | Array) -> Array:
    """Unpolarised Fresnel reflectance from index n1 into n2 (1 past the critical angle)."""
    cos_i = np.asarray(cos_i, np.float64)
    eta = np.asarray(n1, np.float64) / n2
    sin2_t = eta**2 * np.maximum(0.0, 1.0 - cos_i**2)
    cos_t = np.sqrt(np.maximum(0.0, 1.0 - sin2_t))
    with np.errstate(invalid="ignore", divide="ignore"):
        rs = (n1 * cos_i - n2 * cos_t) / (n1 * cos_i + n2 * cos_t)
        rp = (n1 * cos_t - n2 * cos_i) / (n1 * cos_t + n2 * cos_i)
    return np.where(sin2_t >= 1.0, 1.0, 0.5 * (rs**2 + rp**2))


def refract(incoming: Array, normal: Array, eta: float | Array) -> Array:
    """Snell's law for unit ``incoming`` and a unit ``normal`` facing it (zero past the
    critical angle), as GLSL's ``refract`` defines it."""
    eta = np.asarray(eta, np.float64)[..., None] if np.ndim(eta) else np.float64(eta)
    cos_i = -np.sum(incoming * normal, axis=-1, keepdims=True)
    k = 1.0 - eta**2 * (1.0 - cos_i**2)
    out = eta * incoming + (eta * cos_i - np.sqrt(np.maximum(k, 0.0))) * normal
    return np.where(k < 0.0, 0.0, out)


def reflect(incoming: Array, normal: Array) -> Array:
    return incoming - 2.0 * np.sum(incoming * normal, axis=-1, keepdims=True) * normal


def trace(scene: Scene, origins: Array, dirs: Array) -> tuple[Array, NDArray[np.int64], Array]:
    """The nearest hit of each ray: distance (inf: none), object id (-1) and the unit normal
    turned to face the ray."""
    best = np.full(origins.shape[:-1], np.inf)
    ids = np.full(origins.shape[:-1], -1, np.int64)
    normals = np.zeros_like(origins)
    for object_id, item in enumerate(scene.objects):
        if isinstance(item, Sphere):
            t = ray_sphere(origins, dirs, item.center, item.radius)
            normal = (origins + t[..., None] * dirs - item.center) / item.radius
        elif isinstance(item, Quad):
            t = ray_quad(origins, dirs, item.corner, item.edge_u, item.edge_v)
            plane = np.cross(item.edge_u, item.edge_v)
            normal = np.broadcast_to(plane / np.linalg.norm(plane), origins.shape)
        elif isinstance(item, Mesh) and len(item.faces) <= 64:
            t, normal = ray_mesh(origins, dirs, item)
        else:
            raise TypeError("the glass reference knows spheres, quads and small meshes only")
        closer = t < best
        best = np.where(closer, t, best)
        ids = np.where(closer, object_id, ids)
        normals = np.where(closer[..., None], np.nan_to_num(normal), normals)
    facing = np.sum(normals * dirs, axis=-1, keepdims=True) > 0.0
    return best, ids, np.where(facing, -normals, normals)


def ray_mesh(origins: Array, dirs: Array, mesh: Mesh) -> tuple[Array, Array]:
    """Nearest hit distance (inf: none) of each ray with a mesh (every triangle tried), and
    the vertex normal interpolated there (barycentric weights of the hit point)."""
    corners = mesh.vertices[mesh.faces]
    t, index = ray_triangles(origins, dirs, corners)
    hit = index >= 0
    a, b, c = (corners[np.maximum(index, 0), k] for k in range(3))
    point = origins + np.where(hit, t, 0.0)[..., None] * dirs
    e1, e2, d = b - a, c - a, point - a
    d11, d12, d22 = (np.sum(x * y, axis=-1) for x, y in ((e1, e1), (e1, e2), (e2, e2)))
    d1, d2 = np.sum(d * e1, axis=-1), np.sum(d * e2, axis=-1)
    det = np.where(hit, d11 * d22 - d12 * d12, 1.0)
    u, v = (d22 * d1 - d12 * d2) / det, (d11 * d2 - d12 * d1) / det
    na, nb, nc = (mesh.vertex_normals[mesh.faces[np.maximum(index, 0), k]] for k in range(3))
    normal = (1 - u - v)[..., None] * na + u[..., None] * nb + v[..., None] * nc
    normal = np.where(hit[..., None], normal, 0.0)
    return t, normal / np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-30)


def shade(scene: Scene, ids: NDArray[np.int64], normals: Array) -> Array:
    """The documented diffuse colour at hits (rows with id -1 are left zero)."""
    albedo = np.array(
        [scene.objects[i].material.albedo if i >= 0 else (0, 0, 0) for i in ids.ravel()]
    )
    light_to = -scene.light.direction / np.linalg.norm(scene.light.direction)
    lit = scene.light.ambient + np.maximum(0.0, normals.reshape(-1, 3) @ light_to)
    colors = albedo * lit[:, None] * np.asarray(scene.light.color)
    return colors.reshape(normals.shape)


def seen(scene: Scene, origins: Array, dirs: Array) -> Array:
    """A ray's colour with no further bounce: diffuse where it hits, environment elsewhere."""
    _, ids, normals = trace(scene, origins, dirs)
    environment = sample_equirect(scene.environment.image, dirs).astype(np.float64)
    return np.where((ids >= 0)[..., None], shade(scene, ids, normals), environment)


def nudged(points: Array, side: Array) -> Array:
    scale = np.maximum(1.0, np.linalg.norm(points, axis=-1, keepdims=True))
    return points + side * OFFSET * scale


def refracted(
    scene: Scene, object_id: int, points: Array, dirs: Array, normals: Array,
    segments: int = MAX_SEGMENTS,
) -> Array:  # fmt: skip
    """The light through the glass of ``object_id`` at ``points`` (``normals`` face ``dirs``),
    followed for ``segments`` internal segments."""
    item = scene.objects[object_id]
    if isinstance(item, Quad):  # a thin sheet: straight through
        return seen(scene, nudged(points, -normals), dirs)
    ior = item.material.ior
    direction = refract(dirs, normals, 1.0 / ior)
    origin = nudged(points, -normals)
    light = np.zeros_like(points)
    carried = np.ones(points.shape[:-1])
    alive = np.ones(points.shape[:-1], bool)
    for _ in range(segments):
        t, ids, inside_normal = trace(scene, origin, direction)
        left = alive & (ids < 0)
        environment = sample_equirect(scene.environment.image, direction).astype(np.float64)
        light += np.where(left[..., None], carried[..., None] * environment, 0.0)
        alive &= ids >= 0
        point = origin + np.where(np.isfinite(t), t, 0.0)[..., None] * direction
        f = fresnel(-np.sum(direction * inside_normal, axis=-1), ior, 1.0)
        f = np.where(f < MIN_INSIDE_REFLECTION, 0.0, f)
        out = refract(direction, inside_normal, ior)
        out = np.where((f < 1.0)[..., None], out, direction)  # nothing leaves: trace no zero ray
        outside = seen(scene, nudged(point, -inside_normal), out)
        leaving = alive & (f < 1.0)
        light += np.where(leaving[..., None], (carried * (1.0 - f))[..., None] * outside, 0.0)
        carried = np.where(alive, carried * f, 0.0)
        direction = reflect(direction, inside_normal)
        origin = nudged(point, inside_normal)
    return light


def mirrored_about(points: Array, plane_points: Array, plane_normals: Array) -> Array:
    """``points`` reflected about the planes through ``plane_points`` with unit normals."""
    side = np.sum((points - plane_points) * plane_normals, axis=-1, keepdims=True)
    return points - 2.0 * side * plane_normals


def stored_path(
    scene: Scene, object_id: int, points: Array, dirs: Array, normals: Array
) -> tuple[Array, Array, Array, NDArray[np.bool_], NDArray[np.bool_], NDArray[np.bool_]]:
    """What the refraction layer keeps of each path (docs/layers.md "Refraction"): the exit
    point, the leaving direction, the end (a point, or the direction where it escaped), whether
    it escaped, whether it is held (no light leaves within the segments, or only after more
    than MAX_UNFOLDED total reflections) and whether it is unfolded: a path that reflects
    totally inside before it leaves has its exit, leaving direction and end mirrored about
    that total reflection's face."""
    item = scene.objects[object_id]
    if isinstance(item, Quad):
        t, ids, _ = trace(scene, nudged(points, -normals), dirs)
        escaped = ids < 0
        start = nudged(points, -normals)
        end = np.where(escaped[..., None], dirs, start + np.nan_to_num(t)[..., None] * dirs)
        none = np.zeros(escaped.shape, bool)
        return points, dirs, end, escaped, none, none
    ior = item.material.ior
    direction = refract(dirs, normals, 1.0 / ior)
    origin = nudged(points, -normals)
    shape = points.shape[:-1]
    held = np.ones(shape, bool)  # until light leaves
    exit_point, leaving = points.copy(), direction.copy()
    end = direction.copy()
    escaped = np.zeros(shape, bool)
    unfolded = np.zeros(shape, bool)
    mirrors: list[tuple[Array, Array, NDArray[np.bool_]]] = []  # (point, normal, which rays)
    following = np.ones(shape, bool)  # still inside, no light left yet
    for _ in range(MAX_SEGMENTS):
        t, ids, inner = trace(scene, origin, direction)
        alive = following & (ids >= 0)
        if not alive.any():
            break
        point = origin + np.nan_to_num(t)[..., None] * direction
        f = fresnel(-np.sum(direction * inner, axis=-1), ior, 1.0)
        leaves = alive & (np.where(f < MIN_INSIDE_REFLECTION, 0.0, f) < 1.0)
        stored = leaves & (len(mirrors) <= MAX_UNFOLDED)  # else: held
        out = refract(direction, inner, ior)
        out = np.where(leaves[..., None], out, direction)  # trace no zero ray
        start = nudged(point, -inner)
        t_out, ids_out, _ = trace(scene, start, out)
        gone = ids_out < 0
        last = np.where(gone[..., None], out, start + np.nan_to_num(t_out)[..., None] * out)
        e, w, u = point, out, last
        for plane_point, plane_normal, which in reversed(mirrors):
            e = np.where(which[..., None], mirrored_about(e, plane_point, plane_normal), e)
            w = np.where(which[..., None], reflect(w, plane_normal), w)
            u_hit = mirrored_about(u, plane_point, plane_normal)
            u_dir = reflect(u, plane_normal)
            u = np.where(which[..., None], np.where(gone[..., None], u_dir, u_hit), u)
        exit_point = np.where(stored[..., None], e, exit_point)
        leaving = np.where(stored[..., None], w, leaving)
        end = np.where(stored[..., None], u, end)
        escaped = np.where(stored, gone, escaped)
        unfolded = np.where(stored, len(mirrors) > 0, unfolded)
        held &= ~stored
        reflects = alive & ~leaves  # (past MAX_UNFOLDED a path that leaves stays held)
        following = reflects
        mirrors.append((point, inner, reflects))
        direction = np.where(reflects[..., None], reflect(direction, inner), direction)
        origin = np.where(reflects[..., None], nudged(point, inner), origin)
    return exit_point, leaving, end, escaped & ~held, held, unfolded & ~held


def final_colors(scene: Scene, eye: Array, dirs: Array, segments: int = MAX_SEGMENTS) -> Array:
    """The composite of the camera rays ``dirs`` from ``eye`` (any leading shape)."""
    origins = np.broadcast_to(eye, dirs.shape).astype(np.float64)
    t, ids, normals = trace(scene, origins, dirs)
    hit = ids >= 0
    points = origins + np.where(hit, t, 0.0)[..., None] * dirs
    out = sample_equirect(scene.environment.image, dirs).astype(np.float64)
    diffuse = shade(scene, ids, normals)
    mirrored = reflect(dirs, normals)
    reflected = seen(scene, nudged(points, normals), mirrored)
    for object_id, item in enumerate(scene.objects):
        mine = ids == object_id
        if not mine.any():
            continue
        k, glass = item.material.reflectivity, item.material.transmission
        opaque = (1.0 - k) * diffuse[mine] + k * reflected[mine]
        if glass > 0.0:
            f = fresnel(-np.sum(dirs[mine] * normals[mine], axis=-1), 1.0, item.material.ior)
            through = refracted(scene, object_id, points[mine], dirs[mine], normals[mine], segments)
            mixed = f[:, None] * reflected[mine] + (1.0 - f)[:, None] * through
            opaque = (1.0 - glass) * opaque + glass * mixed
        out[mine] = opaque
    return out
