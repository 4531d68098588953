"""Obstacle-aware cells with a pull shaped by the geodesic distance to the target (issue 13).

The paper's move-to-centroid planner (``oavc``) pulls each agent towards the centroid of a
Gaussian centred on the target estimate, whose level sets are Euclidean circles: behind a wall
the centroid of an agent's cell lies on the wall's face and the agent presses against it (the
paper's Sec. IV-B "soft fail"), even where a way around exists. ``oavc_geodesic`` keeps
everything that carries the guarantee, the cells (computed by the ``oavc`` planner itself: same
margins, same obstacle half-planes, same views) and the MPC inside them, and changes only the
point in the cell the agent is sent to.

Choice of the target point
--------------------------
The density becomes ``phi(q) ~ exp(-d_geo(q)^2 / (2 sigma^2))``, d_geo the length of the shortest
path from the target estimate to q through free space (the arena minus the obstacles inflated by
the obstacle margin; :mod:`oavc.geodesic`), sigma^2 half the trace of the agent's estimate
covariance (the Euclidean density's mean variance per axis). Its centroid over the cell is
integrated numerically: the cell (convex) is fanned into triangles, each cut into ``quadrature``^2
equal sub-triangles whose centroids are the nodes (weights: their areas times phi). This was
preferred over "the point of the cell nearest the target along the geodesic" because it is the
paper's own law with another distance: far from the target (d_geo >> sigma) the weights
concentrate where d_geo is least, so the agent heads along the shortest way around, and within
sight of the target it is the Euclidean density again, so the tracking the paper shows is kept.
The centroid is a convex combination of points of the convex cell, so it lies in the cell;
rounding is removed by pulling it towards the vertices' mean until every half-plane holds.

The paper's law is kept wherever it works, and the ``oavc`` centroid (the closed-form Euclidean
one) stands unchanged for an agent

* whose Euclidean centroid sees the target estimate (the straight segment clears every obstacle
  inflated by the margin: nothing stands between them),
* whom the Euclidean centroid brings at least one grid spacing nearer the target along the
  geodesic (it is on its way), or whose detour (geodesic minus straight distance) is below
  ``min_detour`` (default 0: no such exemption),
* whose geodesic centroid is not at least one grid spacing nearer along the geodesic than the
  Euclidean one, or whose cell no free path connects to the target (the paper's barricade:
  nothing better exists).

So the geodesic centroid acts only on an agent that obstacles hold: pressed against a wall or
into a pocket. A first version that used the geodesic centroid wherever the target was out of
sight tracked worse on ``paper_moving_target`` (mean distance 1.90 m against 1.79 m, 20 seeds x
30 s): its evader sits over pillars most of the time, and the pull then drew agents to the
nearest free grid node, often on the far side. The target flies over obstacles, so a pursuer can
reach only the rim of the inflated discs under it: the field starts from every free node within
that rim (:meth:`oavc.geodesic.FreeGrid.field`), and those discs do not block the line of sight.

The free-space grid is built once per obstacle set, margin and arena; the distance field (one
Dijkstra over the grid) is computed for a target estimate and reused while the estimate stays
within ``refresh_distance`` of the point it was computed for (with a shared estimate, one field
for all agents; with per-agent estimates, one per estimate, at most :data:`MAX_FIELDS` kept).
The refresh is by distance moved rather than by time since a planner sees no clock: at the
paper's 0.4 m/s target and the default 0.2 m, every 0.5 s. Costs: ``benchmarks/geodesic.py``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from oavc.geodesic import FreeGrid, GeodesicField, segments_clear
from oavc.options import Field, StrictModel
from oavc.planners.base import CentroidPlanner, PlannerInput, PlannerOutput

#: distance fields kept for reuse (per-agent estimates need one each)
MAX_FIELDS = 64
_VARIANCE_FLOOR = 1e-8  # m^2: a degenerate covariance still gives a finite density


class GeodesicOptions(StrictModel):
    """``[planner.options]`` of ``oavc_geodesic``."""

    resolution: float = Field(
        0.1,
        ge=0.02,
        le=1.0,
        description="node spacing of the free-space grid the geodesic distance is computed on, m "
        "(keep it below the diameter of the thinnest obstacle inflated by the margin)",
    )
    refresh_distance: float = Field(
        0.2,
        ge=0.0,
        le=5.0,
        description="the distance field is computed again once the target estimate is farther "
        "than this from the point it was computed for, m (0: at every planner tick)",
    )
    min_detour: float = Field(
        0.0,
        ge=0.0,
        le=1e3,
        description="the geodesic pull acts only for an agent whose shortest way to the target is "
        "at least this much longer than the straight line (and whom the paper's centroid brings "
        "no nearer along it), m: single pillars are left to the paper's law",
    )
    quadrature: int = Field(
        4,
        ge=1,
        le=16,
        description="each triangle of a cell's fan is cut into quadrature^2 equal sub-triangles "
        "whose centroids are the integration nodes of the geodesic density",
    )


def _subtriangle_nodes(s: int) -> np.ndarray:
    """Centroids of the s^2 sub-triangles of the unit triangle, as (u, v) coordinates, (s^2, 2)."""
    up = [(i + 1.0 / 3.0, j + 1.0 / 3.0) for i in range(s) for j in range(s - i)]
    down = [(i + 2.0 / 3.0, j + 2.0 / 3.0) for i in range(s - 1) for j in range(s - 1 - i)]
    return np.array(up + down, dtype=float) / s


def cell_quadrature(cells: list[np.ndarray], s: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Integration nodes of convex polygons: fan triangles cut into s^2 equal sub-triangles.

    Parameters
    ----------
    cells : list of np.ndarray
        Counter-clockwise vertices of each polygon, m, shape (k_i, 2); polygons with fewer than 3
        vertices get no nodes.
    s : int
        Subdivisions per side of each fan triangle.

    Returns
    -------
    points : np.ndarray
        Nodes, m, shape (N, 2).
    weights : np.ndarray
        Area of each node's sub-triangle, m^2, shape (N,) (they sum to each polygon's area).
    owner : np.ndarray
        Index of the polygon of each node, shape (N,).
    """
    uv = _subtriangle_nodes(s)
    a, b, c, who = [], [], [], []
    for k, vertices in enumerate(cells):
        v = np.asarray(vertices, dtype=float).reshape(-1, 2)
        if len(v) < 3:
            continue
        a.append(np.repeat(v[:1], len(v) - 2, axis=0))
        b.append(v[1:-1])
        c.append(v[2:])
        who.append(np.full(len(v) - 2, k))
    if not a:
        return np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=np.intp)
    a, b, c = np.concatenate(a), np.concatenate(b), np.concatenate(c)
    e1, e2 = b - a, c - a
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    points = a[:, None, :] + uv[None, :, :1] * e1[:, None, :] + uv[None, :, 1:] * e2[:, None, :]
    weights = np.repeat(area / (s * s), len(uv))
    owner = np.repeat(np.concatenate(who), len(uv))
    return points.reshape(-1, 2), weights, owner


def _into_cell(point: np.ndarray, vertices: np.ndarray, A: np.ndarray, b: np.ndarray):
    """``point`` pulled towards the mean of ``vertices`` until ``A q <= b`` holds."""
    if np.all(A @ point <= b):
        return point
    inner = vertices.mean(axis=0)
    step = point - inner
    rate, slack = A @ step, b - A @ inner
    moving = rate > 0.0
    t = min(1.0, float(np.min(slack[moving] / rate[moving]))) if moving.any() else 1.0
    return inner + max(0.0, t * (1.0 - 1e-12)) * step


@dataclass
class GeodesicPlanner:
    """``oavc`` cells, waypoint at the centroid of a geodesic Gaussian (module docstring).

    Parameters
    ----------
    options : GeodesicOptions
        Grid resolution, field refresh distance, quadrature.
    """

    options: GeodesicOptions
    name: str = "oavc_geodesic"
    obstacle_safe: bool = True
    _cells: CentroidPlanner = field(
        default_factory=lambda: CentroidPlanner(name="oavc", kind="oavc", obstacle_safe=True),
        repr=False,
    )
    _grid: tuple | None = field(default=None, init=False, repr=False)
    _fields: list = field(default_factory=list, init=False, repr=False)
    #: distance fields computed so far (for the benchmark and the tests)
    fields_computed: int = field(default=0, init=False)

    def plan(self, snapshot: PlannerInput) -> PlannerOutput:
        base = self._cells.plan(snapshot)
        agents = snapshot.agents
        n_all = len(snapshot.positions)
        order = np.arange(n_all) if agents is None else np.asarray(agents, dtype=np.intp)
        means = np.asarray(snapshot.means, dtype=float)[order]
        covs = np.asarray(snapshot.covariances, dtype=float)[order]
        obstacles = np.asarray(snapshot.obstacles, dtype=float).reshape(-1, 3)
        # one grid for every agent: with drones of different sizes, the largest margin
        inflation = float(np.max(snapshot.agent_radius))
        cells = base.cells
        centroids, masses = base.centroids.copy(), base.masses.copy()
        live = np.flatnonzero(~np.asarray(cells.empty, dtype=bool))
        if live.size == 0:
            return base
        grid = self._free_grid(snapshot.bounds, obstacles, inflation)
        field_of = {k: self._field(grid, means[k]) for k in live}
        positions = np.asarray(snapshot.positions, dtype=float)[order]
        # an agent whose Euclidean centroid sees its target estimate keeps it, and so does one
        # that obstacles do not hold (docstring)
        pending = np.array(
            [
                k
                for k in live
                if not segments_clear(
                    base.centroids[k], means[k], field_of[k].sight_obstacles, inflation
                )[0]
                and self._trapped(field_of[k], positions[k], base.centroids[k], means[k])
            ],
            dtype=np.intp,
        )
        if pending.size == 0:
            return base
        points, weights, slot = cell_quadrature([cells.vertices[k] for k in pending], self._s)
        agent = pending[slot]  # the agent (row of this tick's output) of each node
        d = np.full(len(points), np.inf)
        fields = [field_of[k] for k in pending]
        for fld in {id(f): f for f in fields}.values():  # one pass per distinct field
            mine = np.isin(slot, [s for s, f in enumerate(fields) if f is fld])
            d[mine] = fld.distances(points[mine], sight=True, target=means[agent[mine]])
        var = np.maximum(0.5 * np.trace(covs, axis1=1, axis2=2), _VARIANCE_FLOOR)[agent]
        log_w = np.where(np.isfinite(d), -0.5 * d * d / var, -np.inf)
        top = np.full(len(order), -np.inf)
        np.maximum.at(top, agent, log_w)
        shift = np.where(np.isfinite(top), top, 0.0)  # an agent with no reachable node: 0
        w = weights * np.exp(log_w - shift[agent])  # 0 where unreachable
        total = np.bincount(agent, w, minlength=len(order))
        moment = np.stack(
            [np.bincount(agent, w * points[:, axis], minlength=len(order)) for axis in (0, 1)],
            axis=1,
        )
        for k in pending:
            if not np.isfinite(top[k]):
                continue  # no free path from this cell: the oavc centroid stands
            A, b = cells.halfplanes[k]
            centroid = _into_cell(moment[k] / total[k], np.asarray(cells.vertices[k]), A, b)
            if not self._progresses(field_of[k], centroids[k], centroid, means[k]):
                continue  # no clearly shorter way than the paper's centroid: it stands
            centroids[k] = centroid
            variance = 0.5 * float(np.trace(covs[k]))
            masses[k] = float(
                total[k] * np.exp(top[k]) / (2.0 * np.pi * max(variance, _VARIANCE_FLOOR))
            )
        return PlannerOutput(cells=cells, masses=masses, centroids=centroids, waypoints=centroids)

    def _trapped(self, fld: GeodesicField, position, centroid, target) -> bool:
        """Whether obstacles hold an agent: its way to ``target`` is at least ``min_detour``
        longer than the straight line and the paper's ``centroid`` does not bring it one grid
        spacing nearer along that way."""
        here = float(fld.distances(np.array([position]), sight=True, target=target)[0])
        detour = here - float(np.hypot(*(position - target)))
        return detour >= self.options.min_detour and not self._progresses(
            fld, position, centroid, target
        )

    def _progresses(self, fld: GeodesicField, position, centroid, target) -> bool:
        """Whether ``centroid`` is at least one grid spacing nearer ``target`` than
        ``position`` along the geodesic."""
        here, there = fld.distances(np.array([position, centroid]), sight=True, target=target)
        return bool(there < here - self.options.resolution)

    @property
    def _s(self) -> int:
        return int(self.options.quadrature)

    def _free_grid(self, bounds, obstacles: np.ndarray, inflation: float) -> FreeGrid:
        """The free-space grid of this obstacle set, margin and arena (built once, then reused)."""
        key = (tuple(float(v) for v in bounds), obstacles.shape, obstacles.tobytes(), inflation)
        if self._grid is None or self._grid[0] != key:
            grid = FreeGrid(bounds, obstacles, inflation, self.options.resolution)
            self._grid = (key, grid)
            self._fields = []
        return self._grid[1]

    def _field(self, grid: FreeGrid, mean: np.ndarray) -> GeodesicField:
        """A distance field computed within ``refresh_distance`` of ``mean`` (new if none is)."""
        limit = self.options.refresh_distance
        for k, known in enumerate(self._fields):
            if float(np.hypot(*(known.source - mean))) <= limit:
                if k:
                    self._fields.insert(0, self._fields.pop(k))
                return known
        fresh = grid.field(mean)
        self.fields_computed += 1
        self._fields.insert(0, fresh)
        del self._fields[MAX_FIELDS:]
        return fresh


def make_planner(options: GeodesicOptions) -> GeodesicPlanner:
    """The ``oavc_geodesic`` planner with its validated ``[planner.options]``."""
    return GeodesicPlanner(options)


make_planner.options_model = GeodesicOptions
