"""A numpy BVH traversal: the reference the GLSL raytracer's intersections are tested against.

Test-only: the product traverses the BVH in ``server/shaders/raytrace.glsl``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rwarp.server.bvh import INTERSECT_COST, TRAVERSAL_COST, Bvh, _half_area, as_points

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]


def intersect_numpy(
    bvh: Bvh,
    v0: ArrayLike,
    v1: ArrayLike,
    v2: ArrayLike,
    origins: ArrayLike,
    directions: ArrayLike,
    t_max: float = np.inf,
) -> tuple[F64, I64]:
    """Closest hit per ray through the BVH: (t, input triangle index), inf and -1 for a miss.

    Reference traversal, as a GPU would do it: each ray has a stack of (node, entry distance),
    pops one node per step (all rays in lockstep), skips it when a closer hit is known, tests a
    leaf's triangles, and pushes the children whose boxes it enters, the nearer one on top.
    """
    corners = (as_points(v0), as_points(v1), as_points(v2))
    ray_o, ray_d = as_points(origins), as_points(directions)
    box_lo, box_hi = bvh.nodes["bmin"].astype(np.float64), bvh.nodes["bmax"].astype(np.float64)
    field_a, field_b = bvh.nodes["a"].astype(np.int64), bvh.nodes["b"].astype(np.int64)
    best_t = np.full(ray_o.shape[0], float(t_max))
    best_tri = np.full(ray_o.shape[0], -1, dtype=np.int64)
    with np.errstate(divide="ignore", over="ignore"):
        inv_d = 1.0 / ray_d
    stacks = _RayStacks(ray_o.shape[0], bvh.depth + 2)
    rays = np.arange(ray_o.shape[0])
    stacks.push(rays, np.zeros_like(rays), _slab_entry(box_lo[:1], box_hi[:1], ray_o, inv_d))
    while (popped := stacks.pop())[0].size:
        ray, node, near = popped
        ray, node = ray[near < best_t[ray]], node[near < best_t[ray]]
        leaf = field_b[node] > 0
        count = field_b[node[leaf]]
        pair_ray = np.repeat(ray[leaf], count)
        slot = np.repeat(field_a[node[leaf]] - np.cumsum(count) + count, count)
        tri = bvh.order[slot + np.arange(slot.size)]
        t = moller_trumbore(ray_o[pair_ray], ray_d[pair_ray], *(c[tri] for c in corners))
        _keep_closest(best_t, best_tri, pair_ray, t, tri)

        ray, left = ray[~leaf], field_a[node[~leaf]]
        near_left = _slab_entry(box_lo[left], box_hi[left], ray_o[ray], inv_d[ray])
        near_right = _slab_entry(box_lo[left + 1], box_hi[left + 1], ray_o[ray], inv_d[ray])
        left_first = near_left <= near_right
        stacks.push(ray, np.where(left_first, left + 1, left), np.maximum(near_left, near_right))
        stacks.push(ray, np.where(left_first, left, left + 1), np.minimum(near_left, near_right))
    return np.where(best_tri >= 0, best_t, np.inf), best_tri


class _RayStacks:
    """One traversal stack of (node, entry distance) per ray."""

    def __init__(self, ray_count: int, capacity: int) -> None:
        self.node = np.zeros((ray_count, capacity), dtype=np.int64)
        self.near = np.zeros((ray_count, capacity))
        self.top = np.zeros(ray_count, dtype=np.int64)

    def push(self, ray: I64, node: I64, near: F64) -> None:
        """Push for distinct rays; entries with an infinite distance (box missed) are skipped."""
        entered = np.isfinite(near)
        ray = ray[entered]
        self.node[ray, self.top[ray]], self.near[ray, self.top[ray]] = node[entered], near[entered]
        self.top[ray] += 1

    def pop(self) -> tuple[I64, I64, F64]:
        """The top entry of every non-empty stack: (ray, node, entry distance)."""
        ray = np.flatnonzero(self.top)
        self.top[ray] -= 1
        return ray, self.node[ray, self.top[ray]], self.near[ray, self.top[ray]]


def _slab_entry(lo: F64, hi: F64, origin: F64, inv_d: F64) -> F64:
    """Ray parameter where each ray enters its box (clamped to >= 0), inf where it misses."""
    with np.errstate(invalid="ignore"):  # 0 * inf on a slab plane: that axis does not limit
        t_a, t_b = (lo - origin) * inv_d, (hi - origin) * inv_d
        near = np.maximum(np.fmax.reduce(np.fmin(t_a, t_b), axis=1), 0.0)
        far = np.fmin.reduce(np.fmax(t_a, t_b), axis=1)
    hit = near <= far + 1e-9 * np.abs(far)  # slack: a touching hit is never lost
    return np.where(hit, near, np.inf)


def _keep_closest(best_t: F64, best_tri: I64, ray: I64, t: F64, tri: I64) -> None:
    """Update each ray's best hit with candidates (ray, t, tri); ties go to the lowest index."""
    better = t < best_t[ray]
    ray, t, tri = ray[better], t[better], tri[better]
    by_ray = np.lexsort((tri, t, ray))
    ray, t, tri = ray[by_ray], t[by_ray], tri[by_ray]
    first = np.flatnonzero(np.diff(ray, prepend=-1))
    best_t[ray[first]], best_tri[ray[first]] = t[first], tri[first]


def moller_trumbore(origin: F64, direction: F64, p0: F64, p1: F64, p2: F64) -> F64:
    """Two-sided ray-triangle distance t > 0 for rows of (K, 3) arrays, inf for no hit."""
    edge1, edge2 = p1 - p0, p2 - p0
    p_vec = np.cross(direction, edge2)
    det = np.einsum("ij,ij->i", edge1, p_vec)
    valid = det != 0.0
    with np.errstate(over="ignore", invalid="ignore"):  # tiny det: inf/nan fail the tests
        inv_det = 1.0 / np.where(valid, det, 1.0)
        s_vec = origin - p0
        u = np.einsum("ij,ij->i", s_vec, p_vec) * inv_det
        q_vec = np.cross(s_vec, edge1)
        v = np.einsum("ij,ij->i", direction, q_vec) * inv_det
        t = np.einsum("ij,ij->i", edge2, q_vec) * inv_det
        hit = valid & (u >= 0.0) & (v >= 0.0) & (u + v <= 1.0) & (t > 0.0)
    return np.where(hit, t, np.inf)


def sah_cost(bvh: Bvh) -> float:
    """Expected cost of a random ray through the tree (SAH), relative to the root box."""
    nodes = bvh.nodes
    area = _half_area(np.concatenate([nodes["bmax"], -nodes["bmin"]], axis=1).T.astype(np.float64))
    count = nodes["b"].astype(np.float64)
    total = TRAVERSAL_COST * area[count == 0].sum() + INTERSECT_COST * (area * count).sum()
    root = float(area[0])
    return float(total / root) if root > 0 else INTERSECT_COST * float(count.max())
