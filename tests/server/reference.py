"""Independent numpy ray casting used as ground truth by the raytracer tests."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def ray_sphere(origins: Array, dirs: Array, center: Array, radius: float) -> Array:
    """Distance to the first intersection in front of each ray (inf for a miss)."""
    oc = origins - center
    b = np.sum(oc * dirs, axis=-1)
    c = np.sum(oc * oc, axis=-1) - radius * radius
    disc = b * b - c
    root = np.sqrt(np.maximum(disc, 0.0))
    near, far = -b - root, -b + root
    t = np.where(near > 1e-9, near, far)
    return np.where((disc >= 0.0) & (t > 1e-9), t, np.inf)


def ray_quad(origins: Array, dirs: Array, corner: Array, edge_u: Array, edge_v: Array) -> Array:
    normal = np.cross(edge_u, edge_v)
    denom = dirs @ normal
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((corner - origins) @ normal) / denom
    hit = origins + t[..., None] * dirs
    rel = hit - corner
    # Solve rel = s * edge_u + r * edge_v in the plane by least squares on the 2x2 Gram system.
    gram = np.array([[edge_u @ edge_u, edge_u @ edge_v], [edge_u @ edge_v, edge_v @ edge_v]])
    rhs = np.stack([rel @ edge_u, rel @ edge_v], axis=-1)
    s, r = np.moveaxis(np.linalg.solve(gram, rhs[..., None])[..., 0], -1, 0)
    inside = (s >= 0) & (s <= 1) & (r >= 0) & (r <= 1) & (t > 1e-9) & np.isfinite(t)
    return np.where(inside, t, np.inf)


def ray_triangles(origins: Array, dirs: Array, corners: Array) -> tuple[Array, NDArray[np.int64]]:
    """Brute force over all triangles (T, 3, 3): closest t and triangle index (-1 miss)."""
    best_t = np.full(origins.shape[:-1], np.inf)
    best_index = np.full(origins.shape[:-1], -1, np.int64)
    for index, (p0, p1, p2) in enumerate(corners):
        e1, e2 = p1 - p0, p2 - p0
        pv = np.cross(dirs, e2)
        det = pv @ e1
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            tv = origins - p0
            u = np.sum(tv * pv, axis=-1) * inv
            qv = np.cross(tv, e1)
            v = np.sum(dirs * qv, axis=-1) * inv
            t = (qv @ e2) * inv
        ok = (np.abs(det) > 1e-14) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9) & (t < best_t)
        best_t = np.where(ok, t, best_t)
        best_index = np.where(ok, index, best_index)
    return best_t, best_index
