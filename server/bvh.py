"""Bounding volume hierarchy over triangles: a vectorised binned-SAH builder in numpy.

Layout (uploaded as-is to a GLSL std430 buffer ``struct { vec3 bmin; int a; vec3 bmax; int b; }``):

* ``nodes`` is an array of ``NODE_DTYPE`` records, 32 bytes each; node 0 is the root.
* Inner node: ``a`` is the index of the left child, the right child is ``a + 1`` (children are
  always allocated as adjacent pairs), and ``b == 0``.
* Leaf: ``b >= 1`` is its triangle count and ``a`` its first slot in the reordered triangle
  list, i.e. the leaf holds input triangles ``order[a : a + b]``.
* ``bmin`` / ``bmax`` bound every triangle corner below the node. They are computed in float64
  and rounded outward to float32, so the stored box always contains the float64 geometry.

The builder works one tree level at a time, with no Python loop over nodes. The triangles of
all open nodes of a level are kept in one array, grouped by node. Each node's centroids are
binned along its axis of largest centroid extent; one sort by (node, bin) groups them by bin,
and segment reductions (``ufunc.reduceat``) give each bin's count and box. Running maxima over
the bins, from both ends, give the SAH cost of every split plane of every node at once; as the
triangles are sorted by bin, a node's left child is just the first part of its segment. Nodes
get indices breadth-first. Boxes are held as six maxima (max corner, minus min corner), so that
every union is a single ``maximum``.

A node becomes a leaf when it has at most ``max_leaf`` triangles, or when SAH rates a leaf
cheaper than the best split and it has at most MAX_FORCED_LEAF triangles; otherwise (and when
all centroids coincide) it is halved in bin order, i.e. at the approximate object median. The
depth never exceeds MAX_DEPTH (the GPU traversal has a fixed-size stack): a node whose
triangles would need all remaining levels even when halved is split at the median instead
of by SAH, which matters only for pathological inputs.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

NODE_DTYPE = np.dtype([("bmin", "<f4", 3), ("a", "<i4"), ("bmax", "<f4", 3), ("b", "<i4")])
TRAVERSAL_COST = 1.0  # SAH cost of visiting an inner node, relative to ...
INTERSECT_COST = 1.0  # ... the cost of one ray-triangle test
MAX_FORCED_LEAF = 16  # nodes larger than this are split even when SAH prefers a leaf
MAX_DEPTH = 40  # most edges from the root to a leaf (stack size of the GLSL traversal)

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]


@dataclass(frozen=True)
class Bvh:
    """A BVH in the GPU layout described in the module docstring."""

    nodes: NDArray[np.void]  # NODE_DTYPE, shape (N,)
    order: I64  # (T,): input triangle index of each slot of the reordered triangle list

    @property
    def node_count(self) -> int:
        return int(self.nodes.shape[0])

    @property
    def leaf_count(self) -> int:
        return int(np.count_nonzero(self.nodes["b"]))

    @property
    def depth(self) -> int:
        """Edges on the longest root-to-leaf path (0 for a single leaf)."""
        frontier = np.zeros(1, dtype=np.int64)
        depth = -1
        while frontier.size:
            depth += 1
            inner = frontier[self.nodes["b"][frontier] == 0]
            left = self.nodes["a"][inner].astype(np.int64)
            frontier = np.concatenate([left, left + 1])
        return depth


def build_bvh(
    v0: ArrayLike, v1: ArrayLike, v2: ArrayLike, max_leaf: int = 4, bins: int = 16
) -> Bvh:
    """Binned-SAH BVH over triangles given by their corners v0, v1, v2, each (T, 3)."""
    corners = np.stack([as_points(v0), as_points(v1), as_points(v2)])
    if corners.shape[1] == 0:
        raise ValueError("cannot build a BVH over zero triangles")
    if not np.isfinite(corners).all():
        raise ValueError("triangle corners must be finite")
    if max_leaf < 1 or bins < 2:
        raise ValueError("need max_leaf >= 1 and bins >= 2")
    centroids = corners.mean(axis=0)
    tri_box = _Table(np.concatenate([corners.max(axis=0), -corners.min(axis=0)], axis=1))
    centroid_box = _Table(np.concatenate([centroids, -centroids], axis=1))
    tree = _build_levels(tri_box, centroid_box, max_leaf, bins)
    nodes = np.zeros(tree.size, dtype=NODE_DTYPE)
    box = tree.box[: tree.size]
    nodes["bmin"], nodes["bmax"] = _round_outward(-box[:, 3:], box[:, :3])
    nodes["a"], nodes["b"] = tree.a[: tree.size], tree.b[: tree.size]
    return Bvh(nodes=nodes, order=tree.order)


def as_points(points: ArrayLike) -> F64:
    array = np.asarray(points, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 3:
        raise ValueError(f"expected a (T, 3) array of points, got shape {array.shape}")
    return array


def _round_outward(lo: F64, hi: F64) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """float32 boxes that contain the float64 boxes (lo, hi)."""
    lo32, hi32 = lo.astype(np.float32), hi.astype(np.float32)
    lo32 = np.where(lo32 > lo, np.nextafter(lo32, np.float32(-np.inf)), lo32)
    hi32 = np.where(hi32 < hi, np.nextafter(hi32, np.float32(np.inf)), hi32)
    return lo32, hi32


class _Table:
    """Six values per triangle (a box as in _half_area), stored in both memory layouts.

    ``reduceat`` over few long segments is much faster along contiguous columns, over many
    short segments along rows.
    """

    def __init__(self, rows: F64) -> None:
        self.rows, self.columns = rows, np.ascontiguousarray(rows.T)

    def segment_max(self, items: I64, starts: I64) -> F64:
        """(6, S): maxima of the rows ``items`` over the segments beginning at ``starts``."""
        if starts.size * 16 < items.size:  # few long segments: reduce along contiguous memory
            return np.maximum.reduceat(np.take(self.columns, items, axis=1), starts, axis=1)
        return np.maximum.reduceat(np.take(self.rows, items, axis=0), starts).T


@dataclass(frozen=True)
class _Frontier:
    """The open nodes of one tree level, with their triangles grouped by node."""

    active: I64  # triangle indices, node after node
    count: I64  # per node: its triangle count,
    node_id: I64  # its index in the node array,
    first_slot: I64  # its first slot in the reordered triangle list

    def segments(self) -> tuple[I64, I64]:
        """Start of each node's triangles in ``active``, and the node of each triangle."""
        return np.cumsum(self.count) - self.count, np.repeat(np.arange(self.count.size), self.count)

    def partition(self, chosen: NDArray[np.bool_]) -> tuple[_Frontier, _Frontier]:
        """The nodes ``chosen`` and the other nodes, each with their triangles."""
        _, node_of = self.segments()
        parts = []
        for keep in (chosen, ~chosen):
            active = self.active[keep[node_of]]
            parts.append(
                _Frontier(active, self.count[keep], self.node_id[keep], self.first_slot[keep])
            )
        return parts[0], parts[1]


class _TreeArrays:
    """The node fields and the triangle order, filled in level by level."""

    def __init__(self, triangle_count: int) -> None:
        capacity = 2 * triangle_count - 1
        self.box = np.empty((capacity, 6))  # as in _half_area: max corner, minus min corner
        self.a, self.b = np.zeros(capacity, np.int64), np.zeros(capacity, np.int64)
        self.order = np.empty(triangle_count, dtype=np.int64)
        self.size = 1

    def set_boxes_of_triangles(self, level: _Frontier, tri_box: _Table) -> None:
        seg_start, _ = level.segments()
        self.box[level.node_id] = tri_box.segment_max(level.active, seg_start).T

    def add_leaves(self, leaves: _Frontier) -> None:
        """Make the nodes of ``leaves`` leaves and place their triangles in ``order``."""
        self.a[leaves.node_id], self.b[leaves.node_id] = leaves.first_slot, leaves.count
        seg_start, node_of = leaves.segments()
        slot = leaves.first_slot[node_of] + np.arange(node_of.size) - seg_start[node_of]
        self.order[slot] = leaves.active

    def split(self, level: _Frontier, n_left: I64) -> _Frontier:
        """Give every node two children: its first ``n_left`` triangles and the rest."""
        children = self.size + 2 * np.arange(level.count.size)
        self.a[level.node_id] = children
        self.size += 2 * level.count.size
        return _Frontier(
            level.active,
            _interleave(n_left, level.count - n_left),
            _interleave(children, children + 1),
            _interleave(level.first_slot, level.first_slot + n_left),
        )


def _interleave(first: I64, second: I64) -> I64:
    return np.stack([first, second], axis=1).ravel()


def _build_levels(tri_box: _Table, centroid_box: _Table, max_leaf: int, bins: int) -> _TreeArrays:
    """All nodes, built breadth-first: nodes of one level get consecutive indices."""
    count = tri_box.rows.shape[0]
    tree = _TreeArrays(count)
    start = np.zeros(1, dtype=np.int64)
    level = _Frontier(np.arange(count), start + count, start, start)
    depth = 0
    while level.count.size:
        leaves, level = level.partition(level.count <= max_leaf)
        tree.set_boxes_of_triangles(leaves, tri_box)
        tree.add_leaves(leaves)
        if not level.count.size:
            break
        seg_start, node_of = level.segments()
        active, bin_key = _sort_by_bin(level.active, centroid_box, seg_start, node_of, bins)
        level = replace(level, active=active)
        bin_count, bin_box = _bin_boxes(active, bin_key, tri_box, level.count.size, bins)
        halvings = np.ceil(np.log2(np.ceil(level.count / max_leaf)))  # levels still needed
        median_only = depth + halvings >= MAX_DEPTH
        n_left, node_box = _choose_splits(bin_count, bin_box, max_leaf, median_only)
        tree.box[level.node_id] = node_box.T
        leaves, level = level.partition(n_left == 0)
        tree.add_leaves(leaves)
        level = tree.split(level, n_left[n_left > 0])
        depth += 1
    return tree


def _sort_by_bin(
    active: I64, centroid_box: _Table, seg_start: I64, node_of: I64, bins: int
) -> tuple[I64, I64]:
    """Reorder each node's triangles by centroid bin; returns them and key node * bins + bin."""
    bounds = centroid_box.segment_max(active, seg_start)  # max, then minus min, of the centroids
    extents = bounds[:3] + bounds[3:]
    axis = np.argmax(extents, axis=0)
    nodes = np.arange(seg_start.size)
    axis_lo, extent = -bounds[axis + 3, nodes], extents[axis, nodes]
    with np.errstate(divide="ignore", over="ignore"):
        scale = np.where(extent > 0, bins / extent, 0.0)
    scale[~np.isfinite(scale)] = 0.0  # centroids all (almost) equal: everything in bin 0
    along = centroid_box.rows[active, axis[node_of]]
    bin_float = np.minimum((along - axis_lo[node_of]) * scale[node_of], bins - 1)
    key_type = np.int32 if seg_start.size * bins < 2**31 else np.int64
    key = node_of.astype(key_type) * bins + bin_float.astype(key_type)
    by_bin = np.argsort(key)
    return active[by_bin], key[by_bin].astype(np.int64)


def _bin_boxes(
    active: I64, bin_key: I64, tri_box: _Table, node_count: int, bins: int
) -> tuple[I64, F64]:
    """Triangle count (bins, n) and box (6, bins, n) of each bin of each node; empty: -inf."""
    count = np.bincount(bin_key, minlength=node_count * bins).reshape(node_count, bins).T
    group_start = np.flatnonzero(np.diff(bin_key, prepend=-1))
    groups = bin_key[group_start]
    cell = (groups % bins) * node_count + groups // bins  # index in a (bins, n) grid
    bin_box = np.full((6, bins * node_count), -np.inf)
    bin_box[:, cell] = tri_box.segment_max(active, group_start)
    return count, bin_box.reshape(6, bins, node_count)


def _half_area(box: F64) -> F64:
    """Half the surface area of boxes given as (6, ...): max corner, then minus the min corner.

    Unions of such boxes are plain maxima; the empty box is all -inf and has area 0.
    """
    size_x, size_y, size_z = np.maximum(box[:3] + box[3:], 0.0)
    area: F64 = size_x * size_y + size_y * size_z + size_z * size_x
    return area


def _running_max(bin_box: F64) -> F64:
    """Running maximum over the bin axis of (6, bins, n); a loop beats ufunc.accumulate here."""
    result = bin_box.copy()
    for k in range(1, bin_box.shape[1]):
        np.maximum(result[:, k - 1], result[:, k], out=result[:, k])
    return result


def _choose_splits(
    bin_count: I64, bin_box: F64, max_leaf: int, median_only: NDArray[np.bool_]
) -> tuple[I64, F64]:
    """Triangles going to the left child of each node (its first ones; 0 to make a leaf), and
    the node boxes (6, n)."""
    total = bin_count.sum(axis=0)
    left_count = np.cumsum(bin_count, axis=0)[:-1]  # split k: bins < k go left
    left_box = _running_max(bin_box)
    right_box = _running_max(bin_box[:, ::-1])[:, -2::-1]
    right_count = total - left_count
    cost = _half_area(left_box[:, :-1]) * left_count + _half_area(right_box) * right_count
    cost[(left_count == 0) | (right_count == 0)] = np.inf
    best = np.argmin(cost, axis=0)
    columns = np.arange(total.size)
    best_cost, best_left = cost[best, columns], left_count[best, columns]
    node_area = _half_area(left_box[:, -1])
    # split if TRAVERSAL + INTERSECT * best_cost / area < INTERSECT * total, without dividing
    sah_prefers_split = (
        TRAVERSAL_COST * node_area + INTERSECT_COST * best_cost < INTERSECT_COST * total * node_area
    )
    split = sah_prefers_split | (total > max(max_leaf, MAX_FORCED_LEAF))
    by_sah = sah_prefers_split & ~median_only  # else halve: median of the bin-sorted triangles
    n_left = np.where(split, np.where(by_sah, best_left, total // 2), 0)
    return n_left, left_box[:, -1]
