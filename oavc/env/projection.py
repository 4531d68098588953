"""Points moved into a convex cell: the nearest point of the polygon (pure numpy).

The learning environment and the ``learned`` planner send each agent to the point its action
names, projected into its cell, so the MPC's target is always inside the region it must keep the
drone in. The cell, not the waypoint, carries the guarantee (the MPC constrains every predicted
position to the cell); the projection only keeps the target reachable.
"""

from __future__ import annotations

import numpy as np


def project_into_cell(
    point: np.ndarray, vertices: np.ndarray, A: np.ndarray, b: np.ndarray
) -> np.ndarray:
    """The point of a convex cell nearest to ``point``.

    Parameters
    ----------
    point : np.ndarray
        Shape (2,), m.
    vertices : np.ndarray
        The cell's counter-clockwise vertices, shape (k, 2), m (k >= 3; a (0, 2) array for an
        empty cell).
    A, b : np.ndarray
        The cell's half-planes ``A q <= b``, shapes (r, 2) and (r,).

    Returns
    -------
    np.ndarray
        Shape (2,): ``point`` itself when it satisfies every half-plane; otherwise the nearest
        point of the polygon's boundary, moved towards the vertices' mean by the least amount
        that makes every half-plane hold in floating point (at most rounding error). A copy of
        ``point`` for an empty cell (no point is inside).

    Examples
    --------
    >>> square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    >>> A = np.array([[0.0, -1.0], [1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
    >>> b = np.array([0.0, 1.0, 1.0, 0.0])
    >>> project_into_cell(np.array([2.0, 0.5]), square, A, b).tolist()
    [1.0, 0.5]
    """
    p = np.asarray(point, dtype=float).reshape(2)
    vertices = np.asarray(vertices, dtype=float).reshape(-1, 2)
    A = np.asarray(A, dtype=float).reshape(-1, 2)
    b = np.asarray(b, dtype=float).reshape(-1)
    if len(vertices) < 3 or not np.isfinite(p).all():
        return p.copy()
    if np.all(A @ p <= b):
        return p.copy()
    start = vertices
    edge = np.roll(vertices, -1, axis=0) - start
    length2 = np.einsum("ij,ij->i", edge, edge)
    t = np.einsum("ij,ij->i", p - start, edge) / np.where(length2 > 0.0, length2, 1.0)
    nearest = start + np.clip(t, 0.0, 1.0)[:, None] * edge
    gap = np.einsum("ij,ij->i", nearest - p, nearest - p)
    q = nearest[int(np.argmin(gap))]
    return _inside(q, vertices.mean(axis=0), A, b)


def _inside(q: np.ndarray, centre: np.ndarray, A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``q`` (on the boundary, up to rounding) pulled towards ``centre`` until ``A q <= b``."""
    violation = A @ q - b
    if np.all(violation <= 0.0):
        return q
    slack = A @ centre - b
    lam = 0.0
    for v, s in zip(violation, slack, strict=True):
        if v > 0.0 and s < 0.0:
            lam = max(lam, v / (v - s))
    for _ in range(60):  # rounding of the combination itself: grow the step until it holds
        moved = (1.0 - lam) * q + lam * centre
        if np.all(A @ moved <= b):
            return moved
        lam = min(1.0, 2.0 * lam + 1e-15)
    return centre.copy()
