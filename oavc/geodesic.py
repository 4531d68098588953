"""Geodesic distance to a point through free space: an 8-connected grid and Dijkstra.

numpy and scipy (one numba kernel: the straight-line test); no MuJoCo. :class:`FreeGrid` lays
a square grid of nodes over the arena and marks a node free when it lies in the arena shrunk by
the inflation and outside every obstacle inflated by it (the same configuration space the
obstacle-aware cells live in: a drone's centre at a free node clears every obstacle by the
inflation). Free neighbours are joined by edges of their Euclidean length, the 4 axis neighbours
and the 4 diagonals, a diagonal only where both axis neighbours it passes are free (no cutting of
blocked corners). :meth:`FreeGrid.field` runs one Dijkstra (:func:`scipy.sparse.csgraph.dijkstra`)
from the free node nearest a source point and returns a :class:`GeodesicField`, which gives the
distance at any point of the arena.

Accuracy: grid paths bend only at multiples of 45 degrees, so an unobstructed grid distance is the
octile distance, at most 8.2 % longer than the straight line (plus the node spacing h from the
source's and the query's offsets to their nodes). Where the straight segment from the source is
clear of the inflated obstacles the field returns the Euclidean distance itself
(:meth:`GeodesicField.distances`), so the error is confined to points seen around obstacles. A
cylinder inflated to a diameter below the node spacing could hide between two nodes: keep
``resolution`` below ``2 (R + inflation)`` of the thinnest obstacle (the planner's default 0.1 m
is far below the 0.38 m of a bare 0 m pillar at the realistic r_s of 0.19 m).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

__all__ = ["FreeGrid", "GeodesicField", "segments_clear"]

#: node spacing below which the grid is refused (a 10 m arena would hold 10^8 nodes)
MIN_RESOLUTION = 1e-3
#: most nodes of one grid
MAX_NODES = 4_000_000


def segments_clear(points: np.ndarray, target, obstacles: np.ndarray, inflation: float):
    """Mask of the points whose straight segment to ``target`` misses every inflated obstacle.

    Parameters
    ----------
    points : np.ndarray
        Start points, m, shape (k, 2).
    target : array_like
        End point, m: one for all, shape (2,), or one per point, shape (k, 2).
    obstacles : np.ndarray
        Rows ``x, y, R``, m, shape (m, 3).
    inflation : float
        Added to every radius, m.

    Returns
    -------
    np.ndarray
        Boolean, shape (k,): True where the segment keeps a distance >= ``R + inflation`` from
        every obstacle centre.
    """
    points = np.ascontiguousarray(points, dtype=float).reshape(-1, 2)
    ends = np.ascontiguousarray(np.broadcast_to(np.asarray(target, dtype=float), points.shape))
    discs = np.ascontiguousarray(obstacles, dtype=float).reshape(-1, 3)
    return _segments_clear(points, ends, discs, float(inflation))


@njit(cache=True, nogil=True)
def _segments_clear(points, ends, discs, inflation):  # pragma: no cover - compiled
    clear = np.ones(points.shape[0], dtype=np.bool_)
    for k in range(points.shape[0]):
        px, py = points[k, 0], points[k, 1]
        dx, dy = ends[k, 0] - px, ends[k, 1] - py
        length2 = dx * dx + dy * dy
        for j in range(discs.shape[0]):
            wx, wy = discs[j, 0] - px, discs[j, 1] - py
            t = (wx * dx + wy * dy) / length2 if length2 > 0.0 else 0.0
            t = min(max(t, 0.0), 1.0)
            gx, gy = wx - t * dx, wy - t * dy
            reach = discs[j, 2] + inflation
            if gx * gx + gy * gy < reach * reach:
                clear[k] = False
                break
    return clear


class FreeGrid:
    """The free nodes of the arena and the graph joining them (built once per obstacle set).

    Parameters
    ----------
    bounds : tuple of 4 float
        Arena ``(xmin, ymin, xmax, ymax)``, m.
    obstacles : np.ndarray
        Rows ``x, y, R``, m, shape (m, 3).
    inflation : float
        Margin added to every obstacle radius and taken off the arena sides, m (>= 0).
    resolution : float
        Node spacing h, m.

    Attributes
    ----------
    origin : np.ndarray
        Position of node (0, 0), m (the arena's lower-left corner).
    shape : tuple of int
        ``(nx, ny)``, nodes along x and y.
    free : np.ndarray
        Boolean, shape ``(nx, ny)``.
    """

    def __init__(self, bounds, obstacles, inflation: float, resolution: float):
        if not (math.isfinite(resolution) and resolution >= MIN_RESOLUTION):
            raise ValueError(f"resolution must be >= {MIN_RESOLUTION} m, got {resolution!r}")
        xmin, ymin, xmax, ymax = (float(v) for v in bounds)
        nx = int(math.floor((xmax - xmin) / resolution + 1e-9)) + 1
        ny = int(math.floor((ymax - ymin) / resolution + 1e-9)) + 1
        if nx * ny > MAX_NODES:
            raise ValueError(
                f"a {resolution:g} m grid over the arena needs {nx * ny} nodes (at most {MAX_NODES})"
            )
        self.h = float(resolution)
        self.origin = np.array([xmin, ymin])
        self.shape = (nx, ny)
        xs, ys = xmin + self.h * np.arange(nx), ymin + self.h * np.arange(ny)
        eps = 1e-12
        free = np.outer(
            (xs >= xmin + inflation - eps) & (xs <= xmax - inflation + eps),
            (ys >= ymin + inflation - eps) & (ys <= ymax - inflation + eps),
        )
        for x, y, r in np.asarray(obstacles, dtype=float).reshape(-1, 3):
            reach = r + inflation
            i0 = np.searchsorted(xs, x - reach, side="left")
            i1 = np.searchsorted(xs, x + reach, side="right")
            j0 = np.searchsorted(ys, y - reach, side="left")
            j1 = np.searchsorted(ys, y + reach, side="right")
            if i0 >= i1 or j0 >= j1:
                continue
            gx, gy = xs[i0:i1, None] - x, ys[None, j0:j1] - y
            free[i0:i1, j0:j1] &= gx * gx + gy * gy >= reach * reach
        self.free = free
        self._obstacles = np.asarray(obstacles, dtype=float).reshape(-1, 3)
        self._inflation = float(inflation)
        self._coo = self._edges()  # both directions of every edge: rows, columns, lengths
        # index of the nearest free node of every node (itself when free), for sources and queries
        if free.any():
            _, nearest = ndimage.distance_transform_edt(~free, return_indices=True)
            self._nearest = nearest  # (2, nx, ny)
        else:
            self._nearest = None

    def _edges(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        nx, ny = self.shape
        index = np.arange(nx * ny).reshape(nx, ny)
        free = self.free
        rows, cols, weights = [], [], []

        def link(a, b, mask, length):
            rows.append(index[a][mask])
            cols.append(index[b][mask])
            weights.append(np.full(int(mask.sum()), length))

        s, d = slice(None, -1), slice(1, None)
        full = slice(None)
        link((s, full), (d, full), free[s, :] & free[d, :], self.h)  # +x
        link((full, s), (full, d), free[:, s] & free[:, d], self.h)  # +y
        diagonal = self.h * math.sqrt(2.0)
        square = free[s, s] & free[d, d] & free[s, d] & free[d, s]  # no corner cutting
        link((s, s), (d, d), square, diagonal)
        link((s, d), (d, s), square, diagonal)
        r, c, w = np.concatenate(rows), np.concatenate(cols), np.concatenate(weights)
        return np.concatenate([r, c]), np.concatenate([c, r]), np.concatenate([w, w])

    def node(self, point) -> tuple[int, int]:
        """The grid node nearest ``point`` (clipped to the grid)."""
        ij = np.rint((np.asarray(point, dtype=float) - self.origin) / self.h).astype(int)
        return (
            int(np.clip(ij[0], 0, self.shape[0] - 1)),
            int(np.clip(ij[1], 0, self.shape[1] - 1)),
        )

    def nearest_free(self, point) -> tuple[int, int] | None:
        """The free node nearest the node nearest ``point``; None if no node is free."""
        if self._nearest is None:
            return None
        i, j = self.node(point)
        return int(self._nearest[0, i, j]), int(self._nearest[1, i, j])

    def position(self, i: int, j: int) -> np.ndarray:
        """Position of node (i, j), m."""
        return self.origin + self.h * np.array([i, j], dtype=float)

    def field(self, source) -> GeodesicField:
        """Shortest path lengths from ``source`` to every node, through free nodes.

        The target flies over obstacles, so ``source`` may lie inside an inflated obstacle
        (or in the arena's margin); a pursuer can then come no nearer than the rim. Paths
        therefore start with a straight leg from ``source`` to any free node within ``rho``
        of it (one virtual source node joined to each, by its Euclidean distance), ``rho`` the
        farthest point of the inflated discs holding ``source`` (none: the nearest free node)
        plus one node spacing. Every node not connected to those (blocked nodes included) is
        at infinity in :attr:`GeodesicField.nodes`; the discs holding ``source`` are left out
        of the field's straight-line test (:attr:`GeodesicField.sight_obstacles`).
        """
        source = np.asarray(source, dtype=float).reshape(2)
        nx, ny = self.shape
        start = self.nearest_free(source)
        obstacles, inflation = self._obstacles, self._inflation
        gaps = np.hypot(*(obstacles[:, :2] - source).T)
        under = gaps < obstacles[:, 2] + inflation
        if start is None:
            return GeodesicField(self, source, np.full((nx, ny), np.inf), obstacles[~under])
        rho = float(np.hypot(*(self.position(*start) - source)))
        if under.any():
            rho = max(rho, float(np.max(gaps[under] + obstacles[under, 2] + inflation)))
        rho += self.h
        lo = np.floor((source - rho - self.origin) / self.h).astype(int)
        hi = np.ceil((source + rho - self.origin) / self.h).astype(int) + 1
        i0, j0 = max(lo[0], 0), max(lo[1], 0)
        i1, j1 = min(hi[0], nx), min(hi[1], ny)
        ii, jj = np.meshgrid(np.arange(i0, i1), np.arange(j0, j1), indexing="ij")
        legs = np.hypot(
            self.origin[0] + self.h * ii - source[0], self.origin[1] + self.h * jj - source[1]
        )
        seeds = self.free[i0:i1, j0:j1] & (legs <= rho)
        n = nx * ny
        rows, cols, weights = self._coo
        graph = csr_matrix(
            (
                np.concatenate([weights, legs[seeds]]),
                (
                    np.concatenate([rows, np.full(int(seeds.sum()), n)]),
                    np.concatenate([cols, (ii * ny + jj)[seeds]]),
                ),
            ),
            shape=(n + 1, n + 1),
        )
        lengths = dijkstra(graph, directed=True, indices=n)[:n]
        return GeodesicField(self, source, lengths.reshape(nx, ny), obstacles[~under])


class GeodesicField:
    """Path lengths from one source point; :meth:`distances` at any points.

    Parameters
    ----------
    grid : FreeGrid
        The grid the field was computed on.
    source : np.ndarray
        The source point, m.
    nodes : np.ndarray
        Path length from the source to every node, m, shape ``grid.shape`` (inf: unreachable or
        blocked).
    sight_obstacles : np.ndarray
        The obstacles a straight segment to the source must clear (rows ``x, y, R``): all but
        those whose inflated disc holds the source.
    """

    def __init__(
        self, grid: FreeGrid, source: np.ndarray, nodes: np.ndarray, sight_obstacles: np.ndarray
    ):
        self.grid = grid
        self.source = source
        self.nodes = nodes
        self.sight_obstacles = sight_obstacles

    def distances(self, points, sight: bool = False, target=None) -> np.ndarray:
        """Geodesic distance from the source to each point, m (inf where none is known).

        A point's grid distance is the least, over the 4 nodes of the grid square holding it
        (nodes off the grid excluded), of the node's path length plus the straight step to the
        point; a point whose square has no reachable node takes the nearest free node's length
        plus the straight step to it (infinite when that node is unreachable). With ``sight``,
        a point whose straight segment to the source clears every one of
        :attr:`sight_obstacles` inflated by the grid's inflation (:func:`segments_clear`) gets
        the Euclidean distance instead.

        ``target`` (default the source) is where the straight segments end: a field reused for a
        target that moved a little since it was computed (the planner's ``refresh_distance``)
        keeps the grid lengths of its source (off by at most the move) and measures the straight
        lines to the target itself.

        Parameters
        ----------
        points : np.ndarray
            Query points, m, shape (k, 2).
        sight : bool
            Apply the straight-line test.
        target : array_like, optional
            End of the straight segments, m, shape (2,) or one per point (k, 2) (default the
            source).
        """
        grid = self.grid
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        local = (points - grid.origin) / grid.h
        base = np.floor(local).astype(int)
        nx, ny = grid.shape
        best = np.full(len(points), np.inf)
        for di in (0, 1):
            for dj in (0, 1):
                i, j = base[:, 0] + di, base[:, 1] + dj
                inside = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
                ii, jj = np.clip(i, 0, nx - 1), np.clip(j, 0, ny - 1)
                step = grid.h * np.hypot(local[:, 0] - i, local[:, 1] - j)
                value = np.where(inside, self.nodes[ii, jj] + step, np.inf)
                best = np.minimum(best, value)
        lost = ~np.isfinite(best)
        if lost.any() and grid._nearest is not None:  # a square of blocked nodes: the nearest free
            ij = np.clip(np.rint(local[lost]).astype(int), 0, [nx - 1, ny - 1])
            fi, fj = grid._nearest[0, ij[:, 0], ij[:, 1]], grid._nearest[1, ij[:, 0], ij[:, 1]]
            step = grid.h * np.hypot(local[lost, 0] - fi, local[lost, 1] - fj)
            best[lost] = self.nodes[fi, fj] + step
        if sight:
            end = self.source if target is None else np.asarray(target, dtype=float)
            straight = np.hypot(*(points - end).T)  # end broadcasts: (2,) or (k, 2)
            clear = segments_clear(points, end, self.sight_obstacles, grid._inflation)
            best = np.where(clear, straight, best)
        return best
