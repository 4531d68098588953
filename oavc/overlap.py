"""Which cells of one planner tick overlap (the ``cell_overlaps`` evidence).

Cells built from one common view (buffered Voronoi, OAVC) are disjoint by construction: two
neighbours' cells are separated by a band of width 2 r_s. Cells built from *different* views (each
agent planning from its own, delayed or noisy, picture of its neighbours) carry no such promise,
and two of them overlapping means two drones may both be allowed into the same place: the premise
of the safety argument is broken. This module finds such pairs.

Test: two convex polygons overlap when their interiors intersect, decided by the separating-axis
theorem: on every edge normal of either polygon the two projection intervals overlap by more than
``depth`` (m). Polygons that only touch along an edge or at a vertex have depth 0 on the separating
axis and do not overlap; empty cells (fewer than 3 vertices) and degenerate ones (zero area) have no
interior and overlap nothing. Candidate pairs are first those whose bounding boxes overlap by more
than ``depth`` on both axes; the test is then one pass over all candidate pairs.

:func:`overlapping_pairs` is one compiled call (:func:`_overlap_kernel`, numba, cached on disk);
:func:`overlapping_pairs_numpy` is the batched numpy formulation of the same test, kept as the
reference the tests compare it with.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numba import njit

OVERLAP_DEPTH = 1e-9  # m: interpenetration below this (rounding of touching cells) is no overlap
_AREA_TOLERANCE = 1e-18  # m^2: a polygon of smaller area has no interior (degenerate)
_EDGE_TOLERANCE = 1e-15  # m: shorter edges have no normal and are skipped


def overlapping_pairs(cells: Sequence[np.ndarray], depth: float = OVERLAP_DEPTH) -> np.ndarray:
    """Pairs of convex cells whose interiors overlap by more than ``depth``.

    Parameters
    ----------
    cells : sequence of np.ndarray
        One convex polygon per agent, vertices (k_i, 2) in order (either orientation), m;
        ``(0, 2)`` for an empty cell.
    depth : float
        Smallest penetration depth (m, >= 0) along every separating axis that counts as overlap.

    Returns
    -------
    np.ndarray
        Shape (P, 2), int: the overlapping pairs ``(i, j)`` with ``i < j``, sorted.

    Examples
    --------
    >>> square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    >>> overlapping_pairs([square, square + 0.5, square + [1.0, 0.0]]).tolist()
    [[0, 1], [1, 2]]
    """
    if not depth >= 0:
        raise ValueError(f"depth must be >= 0, got {depth!r}")
    polygons = [np.asarray(c, dtype=float).reshape(-1, 2) for c in cells]
    if len(polygons) < 2:
        return np.zeros((0, 2), dtype=np.intp)
    counts = np.array([len(c) for c in polygons], dtype=np.intp)
    ends = np.cumsum(counts)
    vertices = np.ascontiguousarray(np.concatenate(polygons))
    return _overlap_kernel(vertices, ends - counts, ends, float(depth))


def overlapping_pairs_numpy(
    cells: Sequence[np.ndarray], depth: float = OVERLAP_DEPTH
) -> np.ndarray:
    """:func:`overlapping_pairs` in batched numpy (the reference its tests compare with)."""
    if not depth >= 0:
        raise ValueError(f"depth must be >= 0, got {depth!r}")
    polygons = [np.asarray(c, dtype=float).reshape(-1, 2) for c in cells]
    usable = [i for i, c in enumerate(polygons) if len(c) >= 3 and _area(c) > _AREA_TOLERANCE]
    none = np.zeros((0, 2), dtype=np.intp)
    if len(usable) < 2:
        return none
    k = max(len(polygons[i]) for i in usable)
    vertices = np.empty((len(usable), k, 2))
    normals = np.empty((len(usable), k, 2))
    for row, i in enumerate(usable):
        c = polygons[i]
        edges = np.roll(c, -1, axis=0) - c
        length = np.hypot(edges[:, 0], edges[:, 1])
        keep = length > _EDGE_TOLERANCE
        unit = np.column_stack([edges[keep, 1], -edges[keep, 0]]) / length[keep, None]
        vertices[row, : len(c)], vertices[row, len(c) :] = c, c[0]  # repeats change no interval
        normals[row, : len(unit)], normals[row, len(unit) :] = unit, unit[0]  # nor repeated axes
    low, high = vertices.min(axis=1), vertices.max(axis=1)
    first, second = np.triu_indices(len(usable), 1)
    box = np.minimum(high[first], high[second]) - np.maximum(low[first], low[second])
    near = (box > depth).all(axis=1)
    first, second = first[near], second[near]
    if not first.size:
        return none
    axes = np.concatenate([normals[first], normals[second]], axis=1)  # (P, 2k, 2)
    proj_a = np.einsum("pad,pvd->pav", axes, vertices[first])  # (P, 2k, k)
    proj_b = np.einsum("pad,pvd->pav", axes, vertices[second])
    overlap = np.minimum(proj_a.max(axis=2), proj_b.max(axis=2)) - np.maximum(
        proj_a.min(axis=2), proj_b.min(axis=2)
    )
    hit = overlap.min(axis=1) > depth
    index = np.asarray(usable, dtype=np.intp)
    return np.column_stack([index[first[hit]], index[second[hit]]])


def intersection_polygon(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The intersection of two convex polygons (for drawing an overlap).

    Parameters
    ----------
    a, b : np.ndarray
        Convex polygons, vertices (k, 2) in order (either orientation), m.

    Returns
    -------
    np.ndarray
        Counter-clockwise vertices (q, 2), m; (0, 2) when the interiors do not meet.
    """
    a = _counter_clockwise(np.asarray(a, dtype=float).reshape(-1, 2))
    out = _counter_clockwise(np.asarray(b, dtype=float).reshape(-1, 2))
    for start, end in zip(a, np.roll(a, -1, axis=0), strict=True):  # clip by each edge of a
        if not len(out):
            break
        edge = end - start
        side = edge[0] * (out[:, 1] - start[1]) - edge[1] * (out[:, 0] - start[0])  # >= 0 inside
        nxt, side_next = np.roll(out, -1, axis=0), np.roll(side, -1)
        kept: list[np.ndarray] = []
        for p, q, sp, sq in zip(out, nxt, side, side_next, strict=True):
            if sp >= 0:
                kept.append(p)
            if (sp >= 0) != (sq >= 0):
                kept.append(p + (q - p) * (sp / (sp - sq)))
        out = np.array(kept).reshape(-1, 2)
    if len(out) < 3 or _area(out) <= _AREA_TOLERANCE:
        return np.zeros((0, 2))
    return out


def _area(polygon: np.ndarray) -> float:
    """Absolute shoelace area of a polygon (k, 2), m^2."""
    x, y = polygon[:, 0], polygon[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def _counter_clockwise(polygon: np.ndarray) -> np.ndarray:
    x, y = polygon[:, 0], polygon[:, 1]
    signed = np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))
    return polygon[::-1].copy() if signed < 0 else polygon


@njit(cache=True)
def _overlap_kernel(vertices, starts, ends, depth):  # pragma: no cover - compiled
    """:func:`overlapping_pairs` of the polygons ``vertices[starts[i]:ends[i]]`` (P, 2)."""
    count = starts.size
    usable = np.zeros(count, dtype=np.bool_)
    normals = np.zeros((vertices.shape[0], 2))
    has_normal = np.zeros(vertices.shape[0], dtype=np.bool_)
    low, high = np.empty((count, 2)), np.empty((count, 2))
    for c in range(count):
        s, e = starts[c], ends[c]
        if e - s < 3:
            continue
        twice = 0.0
        for v in range(s, e):
            w = v + 1 if v + 1 < e else s
            twice += vertices[v, 0] * vertices[w, 1] - vertices[v, 1] * vertices[w, 0]
        if not 0.5 * abs(twice) > _AREA_TOLERANCE:
            continue
        usable[c] = True
        low[c, 0], low[c, 1] = np.inf, np.inf
        high[c, 0], high[c, 1] = -np.inf, -np.inf
        for v in range(s, e):
            w = v + 1 if v + 1 < e else s
            ex, ey = vertices[w, 0] - vertices[v, 0], vertices[w, 1] - vertices[v, 1]
            length = math.hypot(ex, ey)
            if length > _EDGE_TOLERANCE:
                normals[v, 0], normals[v, 1] = ey / length, -ex / length
                has_normal[v] = True
            for k in range(2):
                low[c, k] = min(low[c, k], vertices[v, k])
                high[c, k] = max(high[c, k], vertices[v, k])
    found = []
    for a in range(count):
        if not usable[a]:
            continue
        for b in range(a + 1, count):
            if not usable[b]:
                continue
            if not (
                min(high[a, 0], high[b, 0]) - max(low[a, 0], low[b, 0]) > depth
                and min(high[a, 1], high[b, 1]) - max(low[a, 1], low[b, 1]) > depth
            ):
                continue
            separated = False
            for owner in (a, b):
                for v in range(starts[owner], ends[owner]):
                    if not has_normal[v]:
                        continue
                    nx, ny = normals[v, 0], normals[v, 1]
                    lo_a, hi_a, lo_b, hi_b = np.inf, -np.inf, np.inf, -np.inf
                    for u in range(starts[a], ends[a]):
                        proj = nx * vertices[u, 0] + ny * vertices[u, 1]
                        lo_a, hi_a = min(lo_a, proj), max(hi_a, proj)
                    for u in range(starts[b], ends[b]):
                        proj = nx * vertices[u, 0] + ny * vertices[u, 1]
                        lo_b, hi_b = min(lo_b, proj), max(hi_b, proj)
                    if not min(hi_a, hi_b) - max(lo_a, lo_b) > depth:
                        separated = True
                        break
                if separated:
                    break
            if not separated:
                found.append((a, b))
    pairs = np.zeros((len(found), 2), dtype=np.intp)
    for k in range(len(found)):
        pairs[k, 0], pairs[k, 1] = found[k]
    return pairs
