"""BVH builder: structure invariants, and traversal equal to brute force over all triangles."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import trimesh
from numpy.typing import NDArray

from rwarp.server.bvh import MAX_DEPTH, MAX_FORCED_LEAF, NODE_DTYPE, Bvh, build_bvh
from tests.server.bvh_reference import intersect_numpy, sah_cost

F64 = NDArray[np.float64]
Floats = NDArray[np.floating[Any]]
Corners = tuple[Floats, Floats, Floats]


def random_soup(count: int, seed: int, size: float = 0.05) -> Corners:
    """Triangles with centres in the unit cube and corners scattered by ``size``."""
    rng = np.random.default_rng(seed)
    centre = rng.random((count, 3))
    v0, v1, v2 = (centre + size * rng.standard_normal((count, 3)) for _ in range(3))
    return v0, v1, v2


def icosphere_corners(subdivisions: int = 3) -> Corners:
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions)
    triangles = np.asarray(mesh.vertices)[np.asarray(mesh.faces)]
    return triangles[:, 0], triangles[:, 1], triangles[:, 2]


def random_rays(
    count: int, seed: int, centre: float = 0.5, spread: float = 1.5, aim: float = 0.5
) -> tuple[F64, F64]:
    """Rays from a box around the scene towards random points near its middle."""
    rng = np.random.default_rng(seed)
    origins = centre + spread * (rng.random((count, 3)) * 2 - 1)
    targets = centre + aim * (rng.random((count, 3)) * 2 - 1)
    return origins, targets - origins


def brute_force(corners: Corners, origins: F64, directions: F64) -> tuple[F64, NDArray[np.int64]]:
    """Closest two-sided Möller-Trumbore hit of every ray against every triangle (rays x tris)."""
    v0, v1, v2 = (c[None, :, :] for c in corners)
    o, d = origins[:, None, :], directions[:, None, :]
    e1, e2 = np.broadcast_to(v1 - v0, (len(o), *v0.shape[1:])), v2 - v0
    p = np.cross(np.broadcast_to(d, e1.shape), e2)
    det = (e1 * p).sum(-1)
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        inv = 1.0 / det
        s = o - v0
        u = (s * p).sum(-1) * inv
        q = np.cross(s, e1)
        v = (d * q).sum(-1) * inv
        t = (e2 * q).sum(-1) * inv
        hit = (det != 0) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    t = np.where(hit, t, np.inf)
    index = np.argmin(t, axis=1)
    best = t[np.arange(len(t)), index]
    return best, np.where(np.isfinite(best), index, -1)


def check_structure(bvh: Bvh, corners: Corners, max_leaf: int = 4) -> None:
    nodes, count = bvh.nodes, len(corners[0])
    assert nodes.dtype == NODE_DTYPE
    a, b = nodes["a"].astype(np.int64), nodes["b"].astype(np.int64)
    lo, hi = nodes["bmin"].astype(np.float64), nodes["bmax"].astype(np.float64)
    assert np.array_equal(np.sort(bvh.order), np.arange(count))
    assert bvh.node_count == 2 * bvh.leaf_count - 1

    inner = np.flatnonzero(b == 0)
    assert (a[inner] > inner).all() and (a[inner] + 1 < len(nodes)).all()
    assert np.array_equal(
        np.sort(np.concatenate([a[inner], a[inner] + 1])), np.arange(1, len(nodes))
    )
    for child in (a[inner], a[inner] + 1):
        assert (lo[inner] <= lo[child]).all() and (hi[child] <= hi[inner]).all()

    leaf = np.flatnonzero(b > 0)
    assert (b[leaf] >= 1).all() and (b[leaf] <= max(max_leaf, MAX_FORCED_LEAF)).all()
    by_start = leaf[np.argsort(a[leaf])]
    ends = a[by_start] + b[by_start]
    assert a[by_start[0]] == 0 and ends[-1] == count and np.array_equal(a[by_start[1:]], ends[:-1])
    owner = np.repeat(leaf, b[leaf])
    slots = np.repeat(a[leaf] - np.cumsum(b[leaf]) + b[leaf], b[leaf]) + np.arange(count)
    for corner in corners:
        points = np.asarray(corner, dtype=np.float64)[bvh.order[slots]]
        assert (lo[owner] <= points).all() and (points <= hi[owner]).all()


def assert_same_hits(bvh: Bvh, corners: Corners, origins: F64, directions: F64) -> int:
    t, tri = intersect_numpy(bvh, *corners, origins, directions)
    t_ref, tri_ref = brute_force(corners, origins, directions)
    assert np.array_equal(tri, tri_ref)
    hit = tri_ref >= 0
    np.testing.assert_allclose(t[hit], t_ref[hit], rtol=1e-5, atol=1e-5)
    assert np.isinf(t[~hit]).all()
    return int(hit.sum())


@pytest.mark.parametrize(("max_leaf", "bins"), [(4, 16), (1, 12), (8, 4), (2, 2)])
def test_random_soup_matches_brute_force(max_leaf: int, bins: int) -> None:
    corners = random_soup(2000, seed=1)
    bvh = build_bvh(*corners, max_leaf=max_leaf, bins=bins)
    check_structure(bvh, corners, max_leaf)
    hits = assert_same_hits(bvh, corners, *random_rays(300, seed=2))
    assert 100 < hits < 300  # both hits and misses are exercised


def test_icosphere_matches_brute_force() -> None:
    corners = icosphere_corners(3)
    bvh = build_bvh(*corners)
    check_structure(bvh, corners)
    origins, directions = random_rays(400, seed=3, centre=0.0, spread=3.0, aim=1.5)
    hits = assert_same_hits(bvh, corners, origins, directions)
    assert 100 < hits < 390
    inside = assert_same_hits(bvh, corners, np.zeros((50, 3)), random_rays(50, seed=4)[1])
    assert inside == 50  # every ray from the centre leaves the closed sphere


def test_float32_input_and_t_max() -> None:
    v0, v1, v2 = random_soup(500, seed=5)
    corners = (v0.astype(np.float32), v1.astype(np.float32), v2.astype(np.float32))
    bvh = build_bvh(*corners)
    check_structure(bvh, corners)
    origins, directions = random_rays(200, seed=6)
    t, tri = intersect_numpy(bvh, *corners, origins, directions)
    t_cut, tri_cut = intersect_numpy(bvh, *corners, origins, directions, t_max=0.5)
    near = t < 0.5
    assert near.any() and (~near & (tri >= 0)).any()
    assert np.array_equal(tri_cut, np.where(near, tri, -1))
    assert np.array_equal(t_cut[near], t[near]) and np.isinf(t_cut[~near]).all()


def test_boxes_contain_float64_geometry_after_rounding() -> None:
    v0, v1, v2 = random_soup(300, seed=7)
    v0 = v0 + 0.1  # values that float32 cannot represent exactly
    bvh = build_bvh(v0, v1, v2)
    check_structure(bvh, (v0, v1, v2))
    root_lo = np.minimum(np.minimum(v0, v1), v2).min(axis=0)
    assert (bvh.nodes["bmin"][0].astype(np.float64) <= root_lo).all()
    assert (bvh.nodes["bmin"][0].astype(np.float64) > root_lo - 1e-6).all()  # but tight


def test_node_layout_matches_glsl_std430() -> None:
    assert NODE_DTYPE.itemsize == 32
    fields = NODE_DTYPE.fields
    assert fields is not None
    offsets = [fields[name][1] for name in ("bmin", "a", "bmax", "b")]
    assert offsets == [0, 12, 16, 28]


def test_single_triangle_is_one_leaf() -> None:
    corners = (np.zeros((1, 3)), np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    bvh = build_bvh(*corners)
    assert bvh.node_count == 1 and bvh.depth == 0
    assert (bvh.nodes["a"][0], bvh.nodes["b"][0]) == (0, 1)
    assert np.array_equal(bvh.nodes["bmin"][0], [0, 0, 0])
    assert np.array_equal(bvh.nodes["bmax"][0], [1, 1, 0])
    t, tri = intersect_numpy(bvh, *corners, np.array([[0.2, 0.2, 1.0]]), np.array([[0, 0, -2.0]]))
    assert tri[0] == 0 and t[0] == pytest.approx(0.5)


def test_identical_centroids_are_split_by_count() -> None:
    angle = np.linspace(0, np.pi, 1000, endpoint=False)
    spoke = np.stack([np.cos(angle), np.sin(angle), np.zeros_like(angle)], axis=1)
    normal = np.array([0.0, 0.0, 1.0])
    corners = (spoke, -0.5 * spoke + 0.3 * normal, -0.5 * spoke - 0.3 * normal)
    centroids = (corners[0] + corners[1] + corners[2]) / 3
    assert np.abs(centroids).max() < 1e-15
    bvh = build_bvh(*corners)
    check_structure(bvh, corners)
    assert bvh.depth <= 10  # halving, not peeling one triangle at a time
    assert_same_hits(bvh, corners, *random_rays(100, seed=8, centre=0.0, spread=1.5))


def test_duplicated_triangles() -> None:
    one = [np.array([[0.0, 0, 0]]), np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]])]
    corners = (np.repeat(one[0], 37, 0), np.repeat(one[1], 37, 0), np.repeat(one[2], 37, 0))
    bvh = build_bvh(*corners, max_leaf=2)
    check_structure(bvh, corners, max_leaf=2)
    assert bvh.nodes["b"].max() <= MAX_FORCED_LEAF


def test_zero_area_triangles() -> None:
    v0, v1, v2 = random_soup(400, seed=9)
    v1[:100] = v0[:100]  # segments
    v2[:100] = v0[:100] + 0.5 * (v1[:100] - v0[:100])
    v1[100:200] = v2[100:200] = v0[100:200]  # points
    points_only = build_bvh(v0[100:200], v1[100:200], v2[100:200])
    check_structure(points_only, (v0[100:200], v1[100:200], v2[100:200]))
    bvh = build_bvh(v0, v1, v2)
    check_structure(bvh, (v0, v1, v2))
    _, tri = intersect_numpy(bvh, v0, v1, v2, *random_rays(200, seed=10))
    assert (tri >= 200).sum() > 0 and (tri[tri >= 0] >= 200).all()
    assert_same_hits(bvh, (v0, v1, v2), *random_rays(200, seed=10))


def test_clusters_are_separated_at_the_root() -> None:
    v0, v1, v2 = random_soup(200, seed=11, size=0.01)
    shift = np.where(np.arange(200)[:, None] % 2 == 0, 0.0, 10.0)
    bvh = build_bvh(v0 + shift, v1 + shift, v2 + shift)
    left = bvh.nodes["a"][0]
    for child in (left, left + 1):
        x = bvh.nodes["bmax"][child][0] - bvh.nodes["bmin"][child][0]
        assert x < 2.0  # each child holds one cluster only
    assert sah_cost(bvh) < sah_cost(build_bvh(v0 + shift, v1 + shift, v2 + shift, bins=2))


def test_depth_is_bounded_for_geometric_spacing() -> None:
    """Sizes and gaps shrinking geometrically: SAH peels off one triangle per level."""
    count = 1000
    scale = 1.5 ** -np.arange(count)
    v0 = np.stack([scale, np.zeros(count), np.zeros(count)], axis=1)
    corners = (v0, v0 + 0.1 * scale[:, None] * [0, 1, 0], v0 + 0.1 * scale[:, None] * [0, 0, 1])
    bvh = build_bvh(*corners)
    check_structure(bvh, corners)
    assert bvh.depth == MAX_DEPTH  # peeling until the depth budget forces median splits
    rays = random_rays(100, seed=14, centre=0.0, spread=1.0, aim=0.01)
    assert assert_same_hits(bvh, corners, *rays) > 0


def test_many_triangles() -> None:
    corners = random_soup(30000, seed=12, size=0.005)
    bvh = build_bvh(*corners)
    check_structure(bvh, corners)
    assert bvh.depth < 40
    hits = assert_same_hits(bvh, corners, *random_rays(50, seed=13))
    assert hits > 10


def test_invalid_input() -> None:
    empty = np.zeros((0, 3))
    with pytest.raises(ValueError, match="zero triangles"):
        build_bvh(empty, empty, empty)
    with pytest.raises(ValueError, match="shape"):
        build_bvh(np.zeros((4, 2)), np.zeros((4, 2)), np.zeros((4, 2)))
    bad = np.zeros((2, 3))
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        build_bvh(bad, bad, bad)
