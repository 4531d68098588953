"""Cells of every kind: Voronoi, Voronoi with obstacle sites, buffered Voronoi, and OAVC.

A cell is the intersection of the arena (shrunk by the agent radius ``r_s``) with one half-plane
per other agent and, depending on the kind, one per obstacle. Every half-plane of agent ``i`` has
the form ``{q : u . (q - p_i) <= h}`` with a unit normal ``u`` pointing from ``p_i`` to a site
(another agent or an obstacle centre) and ``h`` the distance from ``p_i`` to the boundary line:

=====================  ========================  ===========================================
kind                   agent ``k`` (d = |p_k-p_i|)  obstacle ``j`` (d = |z_j - p_i|, radius R)
=====================  ========================  ===========================================
``voronoi``            ``h = d / 2``             ignored
``voronoi_obstacles``  ``h = d / 2``             ``h = d / 2`` (centre as a static site)
``bvc``                ``h = d / 2 - r_s``       ``h = d / 2 - r_s``
``oavc``               ``h = d / 2 - r_s``       ``h = d - R - r_s`` (tangent to R + r_s)
=====================  ========================  ===========================================

Defined behaviour at the edges of validity (each is tested):

* A cell always contains its agent. An agent that violates one of its half-planes strictly
  (outside the shrunken arena), or lies on or beyond an agent or obstacle boundary line
  (``h <= 0``: closer than ``2 r_s`` to another agent, within ``R_j + r_s`` of an OAVC obstacle,
  at an obstacle centre for ``voronoi_obstacles``/``bvc``) gets an empty ``(0, 2)`` cell.
* An agent exactly on the shrunken arena boundary (``h = 0`` for an arena side) keeps a
  non-empty cell with ``p_i`` on its boundary; with ``r_s > 0`` an agent on the original arena
  boundary is outside the shrunken arena and gets an empty cell.
* Two agents closer than ``1e-12`` m raise ``ValueError`` naming both indices.
* Edges shorter than ``1e-9`` times the arena size are merged into a vertex; every returned vertex
  satisfies all half-planes (to rounding), so the polygon never exceeds the exact cell.

Speed: candidates are ranked by ``h``; the cell is first cut from the arena box and the ``K``
nearest candidates of every agent at once (one batched numpy pass), then certified exactly by the
rho rule: a half-plane at distance ``h >= rho`` (rho = distance from ``p_i`` to the farthest
vertex) cannot cut the cell. Uncertified cells are recomputed with ``2 K`` candidates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

KINDS = ("voronoi", "voronoi_obstacles", "bvc", "oavc")
ARENA_SOURCE = -1
COINCIDENCE_TOLERANCE = 1e-12  # m: agents closer than this are the same point
_EDGE_TOLERANCE = 1e-9  # relative to the arena size: shorter edges are merged
_PARALLEL_TOLERANCE = 1e-13  # |sin| of the angle below which two lines are parallel
_INITIAL_CANDIDATES = 12  # candidates per agent in the first pass
_DENSE_LIMIT = 20_000  # n (n + m) above which candidates come from k-d trees
_TREE_AGENTS = 10  # nearest agents per agent from the tree
_TREE_OBSTACLES = 20  # nearest obstacle centres per agent from the tree
_ARENA_NORMALS = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])


@dataclass(frozen=True)
class CellSet:
    """Cells of all agents with the half-planes that bound them.

    Attributes
    ----------
    vertices : list of numpy.ndarray
        One counter-clockwise ``(k, 2)`` vertex array per agent (m); ``(0, 2)`` when empty.
    halfplanes : list of tuple of numpy.ndarray
        Per agent ``(A, b)`` with ``A`` of shape ``(k, 2)`` (unit rows) and ``b`` of shape
        ``(k,)`` (m) such that the cell is ``{q : A q <= b}``. Only the rows that support an
        edge, in the counter-clockwise order of the edges; row ``e`` carries the edge from vertex
        ``e`` to vertex ``e + 1``. Empty cells have ``A`` of shape ``(0, 2)``, ``b`` of ``(0,)``.
    sources : list of numpy.ndarray
        Per agent ``(k,)`` int array, the origin of each row: ``-1`` an arena side, ``j`` in
        ``0..m-1`` obstacle ``j``, ``m + k`` agent ``k``.
    empty : numpy.ndarray
        ``(n,)`` bool, True where the agent has no free cell.
    """

    vertices: list[np.ndarray]
    halfplanes: list[tuple[np.ndarray, np.ndarray]]
    sources: list[np.ndarray]
    empty: np.ndarray


def cells(
    positions,
    obstacles,
    bounds,
    kind: str = "oavc",
    agent_radius: float = 0.0,
    sensing_radius: float | None = None,
) -> list[np.ndarray]:
    """Cell vertices of every agent.

    Parameters
    ----------
    positions : array_like, shape (n, 2)
        Agent positions p_i (m).
    obstacles : array_like, shape (m, 3)
        Rows ``x, y, R`` (m): circle centres and radii; ``m`` may be 0 (an empty list is fine).
    bounds : sequence of 4 float
        Arena ``(xmin, ymin, xmax, ymax)`` (m).
    kind : {"voronoi", "voronoi_obstacles", "bvc", "oavc"}
        Which cell to build (module docstring).
    agent_radius : float
        Safety radius r_s >= 0 (m); every kind shrinks the arena by it.
    sensing_radius : float or None
        None for global knowledge; else s > 0 (m): agent ``i`` only uses agents within ``s`` and
        obstacles whose surface is within ``s`` (``d_ij - R_j <= s``).

    Returns
    -------
    list of numpy.ndarray
        One ``(k, 2)`` counter-clockwise vertex array per agent, ``(0, 2)`` for an empty cell.

    Raises
    ------
    ValueError
        Non-finite or malformed input, an unknown kind, coincident agents.

    Examples
    --------
    >>> left, right = cells([[1.0, 1.0], [3.0, 1.0]], [], (0, 0, 4, 2), kind="voronoi")
    >>> left.tolist()
    [[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]]
    """
    return compute_cells(positions, obstacles, bounds, kind, agent_radius, sensing_radius).vertices


def cell_halfplanes(
    positions,
    obstacles,
    bounds,
    kind: str = "oavc",
    agent_radius: float = 0.0,
    sensing_radius: float | None = None,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Half-plane form ``A q <= b`` of every agent's cell (arguments as :func:`cells`).

    Returns
    -------
    list of tuple of numpy.ndarray
        Per agent ``(A, b)``: ``A`` shape ``(k, 2)`` with unit rows, ``b`` shape ``(k,)`` (m); only
        rows supporting an edge; ``(0, 2)`` and ``(0,)`` for an empty cell.
    """
    return compute_cells(
        positions, obstacles, bounds, kind, agent_radius, sensing_radius
    ).halfplanes


def compute_cells(
    positions,
    obstacles,
    bounds,
    kind: str = "oavc",
    agent_radius: float = 0.0,
    sensing_radius: float | None = None,
) -> CellSet:
    """Vertices, supporting half-planes and their sources for every agent's cell.

    Arguments are those of :func:`cells`.

    Returns
    -------
    CellSet
        Vertices, half-planes, row sources and the empty flags of all ``n`` agents.
    """
    p, obs, box, r_s, s = _validate(
        positions, obstacles, bounds, kind, agent_radius, sensing_radius
    )
    n = len(p)
    if n == 0:
        return CellSet([], [], [], np.zeros(0, dtype=bool))
    world = _World(p, obs, np.concatenate([obs[:, :2], p]), kind, r_s, s)
    use_tree = n * (n + len(obs)) > _DENSE_LIMIT
    table = _tree_table(world) if use_tree else _dense_table(world, np.arange(n))
    arena_h = _arena_offsets(p, box, r_s)
    empty = (arena_h.min(axis=1) < 0.0) | (table.h.min(axis=1, initial=np.inf) <= 0.0)
    scale = max(box[2] - box[0], box[3] - box[1])
    result = _certified_cells(world, table, arena_h, ~empty, scale)
    return _assemble(n, result, empty)


def _validate(positions, obstacles, bounds, kind, agent_radius, sensing_radius):
    """Check and convert the public arguments; see :func:`cells` for their meaning."""
    if kind not in KINDS:
        raise ValueError(f"unknown cell kind {kind!r}; expected one of {', '.join(KINDS)}")
    p = np.asarray(positions, dtype=float)
    if p.size == 0:
        p = p.reshape(0, 2)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"positions must have shape (n, 2), got {p.shape}")
    obs = np.asarray([] if obstacles is None else obstacles, dtype=float)
    if obs.size == 0:
        obs = obs.reshape(0, 3)
    if obs.ndim != 2 or obs.shape[1] != 3:
        raise ValueError(f"obstacles must have shape (m, 3) rows x, y, R; got {obs.shape}")
    box = np.asarray(bounds, dtype=float)
    if box.shape != (4,):
        raise ValueError(f"bounds must be (xmin, ymin, xmax, ymax), got shape {box.shape}")
    for name, values in (("positions", p), ("obstacles", obs), ("bounds", box)):
        if not np.all(np.isfinite(values)):
            raise ValueError(f"{name} must be finite")
    if not (box[0] < box[2] and box[1] < box[3]):
        raise ValueError(f"bounds need xmin < xmax and ymin < ymax, got {box.tolist()}")
    if np.any(obs[:, 2] < 0.0):
        raise ValueError(f"obstacle radii must be >= 0, got {obs[obs[:, 2] < 0.0, 2].tolist()}")
    r_s = float(agent_radius)
    if not (np.isfinite(r_s) and r_s >= 0.0):
        raise ValueError(f"agent_radius must be finite and >= 0, got {agent_radius}")
    s = None
    if sensing_radius is not None:
        s = float(sensing_radius)
        if not (s > 0.0):  # also rejects NaN
            raise ValueError(f"sensing_radius must be > 0 or None, got {sensing_radius}")
    return p, obs, box, r_s, s


@dataclass(frozen=True)
class _World:
    """Validated inputs shared by the candidate builders (internal)."""

    p: np.ndarray  # (n, 2) agents
    obs: np.ndarray  # (m, 3) obstacles
    sites: np.ndarray  # (m + n, 2) obstacle centres then agents
    kind: str
    r_s: float
    s: float | None


@dataclass(frozen=True)
class _Table:
    """Candidate half-planes per agent (internal).

    ids (b, M) site index (0..m-1 obstacle, m + k agent); dist (b, M) distance to the site (m);
    h (b, M) offset of the boundary line (m), inf for unusable entries; outside (b,) a lower
    bound on h of every site missing from the row.
    """

    ids: np.ndarray
    dist: np.ndarray
    h: np.ndarray
    outside: np.ndarray

    def rows(self, index):
        return _Table(self.ids[index], self.dist[index], self.h[index], self.outside[index])


def _offsets(world, agents, ids, dist):
    """Boundary offsets h (b, M) of the half-planes of ``agents`` towards sites ``ids``."""
    m = len(world.obs)
    shift = 0.0 if world.kind in ("voronoi", "voronoi_obstacles") else world.r_s
    is_agent = ids >= m
    radius = world.obs[np.minimum(ids, max(m - 1, 0)), 2] if m else np.zeros(ids.shape)
    if world.kind == "voronoi":
        obstacle_h = np.full(ids.shape, np.inf)
    elif world.kind == "oavc":
        obstacle_h = dist - radius - world.r_s
    else:
        obstacle_h = 0.5 * dist - shift
    h = np.where(is_agent, 0.5 * dist - shift, obstacle_h)
    h[ids == m + agents[:, None]] = np.inf
    if world.s is not None:
        reach = np.where(is_agent, dist, dist - radius)
        h[reach > world.s] = np.inf
    return h


def _dense_table(world, agents):
    """Every site as a candidate of every agent in ``agents`` (exact, O(b (n + m)))."""
    p = world.p[agents]
    sites = world.sites
    dist = np.hypot(sites[None, :, 0] - p[:, None, 0], sites[None, :, 1] - p[:, None, 1])
    m = len(world.obs)
    _check_coincident(world.p, agents, dist[:, m:])
    ids = np.broadcast_to(np.arange(len(sites)), dist.shape)
    h = _offsets(world, agents, ids, dist)
    return _Table(ids, dist, h, np.full(len(agents), np.inf))


def _tree_table(world):
    """Nearest agents and obstacle centres from k-d trees, plus every large obstacle."""
    from scipy.spatial import cKDTree

    p, obs, m, n = world.p, world.obs, len(world.obs), len(world.p)
    shift = 0.0 if world.kind in ("voronoi", "voronoi_obstacles") else world.r_s
    reach = np.inf if world.s is None else world.s * (1 + 1e-12) + 1e-12
    k_agents = min(n, _TREE_AGENTS + 1)
    d_a, i_a = cKDTree(p).query(p, k=k_agents, distance_upper_bound=reach)
    _check_coincident_tree(p, d_a, i_a)
    outside = _tree_bound(d_a, k_agents < n, 0.5, shift)
    ids = [np.where(np.isfinite(d_a), i_a + m, m + np.arange(n)[:, None])]
    if m and world.kind != "voronoi":
        radius = obs[:, 2]
        large = radius > 2.0 * np.median(radius)
        small = np.flatnonzero(~large)
        if small.size:
            r_max = radius[small].max()
            k_obs = min(small.size, _TREE_OBSTACLES)
            query_reach = reach + r_max if world.s is not None else np.inf
            d_o, i_o = cKDTree(obs[small, :2]).query(
                p, k=[k_obs] if k_obs == 1 else k_obs, distance_upper_bound=query_reach
            )
            d_o, i_o = d_o.reshape(n, -1), i_o.reshape(n, -1)
            alpha, beta = (1.0, r_max + world.r_s) if world.kind == "oavc" else (0.5, shift)
            outside = np.minimum(outside, _tree_bound(d_o, k_obs < small.size, alpha, beta))
            seen = np.isfinite(d_o)
            ids.append(np.where(seen, small[np.minimum(i_o, small.size - 1)], small[0]))
        ids.append(np.broadcast_to(np.flatnonzero(large), (n, int(large.sum()))))
    ids = np.concatenate(ids, axis=1)
    sites = world.sites[ids]
    dist = np.hypot(sites[..., 0] - p[:, None, 0], sites[..., 1] - p[:, None, 1])
    h = _offsets(world, np.arange(n), ids, dist)
    return _Table(ids, dist, h, outside)


def _tree_bound(distances, truncated, alpha, beta):
    """Lower bound alpha d - beta on h of the sites a k-nearest query did not return."""
    last = distances[:, -1]
    if not truncated:
        return np.full(len(distances), np.inf)
    return np.where(np.isfinite(last), alpha * last - beta, np.inf)


def _check_coincident_tree(p, d_a, i_a):
    """Coincident agents from a k-d tree query (self included in column 0)."""
    if d_a.shape[1] > 1 and np.any(d_a[:, 1] <= COINCIDENCE_TOLERANCE):
        i = int(np.flatnonzero(d_a[:, 1] <= COINCIDENCE_TOLERANCE)[0])
        k = int(i_a[i, 1] if i_a[i, 1] != i else i_a[i, 0])
        i, k = sorted((i, k))
        raise ValueError(f"agents {i} and {k} coincide at ({p[i, 0]:.6g}, {p[i, 1]:.6g})")


def _check_coincident(p, agents, agent_dist):
    """Raise ValueError naming the first pair of agents closer than COINCIDENCE_TOLERANCE."""
    close = agent_dist <= COINCIDENCE_TOLERANCE
    close[np.arange(len(agents)), agents] = False
    if close.any():
        row, k = np.argwhere(close)[0]
        i = agents[row]
        x, y = p[i]
        raise ValueError(f"agents {i} and {k} coincide at ({x:.6g}, {y:.6g})")


def _arena_offsets(p, box, r_s):
    """(n, 4) distances from each agent to the shrunken arena sides (x+, y+, x-, y-), m."""
    return np.stack(
        [
            box[2] - r_s - p[:, 0],
            box[3] - r_s - p[:, 1],
            p[:, 0] - box[0] - r_s,
            p[:, 1] - box[1] - r_s,
        ],
        axis=1,
    )


def _certified_cells(world, table, arena_h, todo, scale):
    """Cut the cells of the agents in ``todo`` with growing candidate sets until certified.

    A cell cut from the arena and the k nearest candidates is exact once its rho (farthest
    vertex distance) is at most the smallest offset h left out. Uncertified cells are redone with
    2 k candidates, and from all sites if the table itself was truncated (k-d tree path).

    Returns a dict agent -> (vertices (k, 2), normals (k, 2), offsets b (k,), site ids (k,)),
    global coordinates, edges counter-clockwise; site id -1 marks an arena side.
    """
    result = {}
    agents = np.flatnonzero(todo)
    if agents.size < len(todo):
        table = table.rows(agents)
    k = min(_INITIAL_CANDIDATES, table.h.shape[1])
    while agents.size:
        columns, bound = _nearest_candidates(table.h, k)
        bound = np.minimum(bound, table.outside)
        batch = np.arange(len(agents))[:, None]
        ids = table.ids[batch, columns]
        rows = _stack_rows(
            world.p[agents],
            world.sites,
            table.dist[batch, columns],
            table.h[batch, columns],
            arena_h[agents],
            ids,
        )
        active, starts, rho = _intersect_halfplanes(*rows[:3], _EDGE_TOLERANCE * scale)
        certified = rho <= bound
        done = np.flatnonzero(certified)
        if done.size:
            chosen = [array[done] for array in (active, starts, rows[0], rows[1], rows[3])]
            result.update(_sorted_polygons(agents[done], world.p, *chosen))
        agents, table = agents[~certified], table.rows(~certified)
        if k >= table.h.shape[1] and agents.size:
            table = _dense_table(world, agents)  # the truncated table was not enough
        k = min(2 * k, table.h.shape[1])
    return result


def _nearest_candidates(h, k):
    """The k columns of smallest h per row and a lower bound on h of all other columns.

    Parameters
    ----------
    h : (b, M) boundary offsets (m).
    k : number of columns to keep, ``k <= M``.

    Returns
    -------
    columns : (b, k) int; bound : (b,) the (k+1)-th smallest offset, ``inf`` if none is left.
    """
    b, total = h.shape
    if k >= total:
        return np.broadcast_to(np.arange(total), (b, total)), np.full(b, np.inf)
    part = np.argpartition(h, k, axis=1)
    bound = h[np.arange(b), part[:, k]]
    return part[:, :k], bound


def _stack_rows(p, sites, chosen_d, chosen_h, arena_h, ids):
    """Normals, offsets, validity and site ids of the arena rows plus the chosen candidates.

    All rows are in coordinates local to each agent: ``normal . (q - p_i) <= offset``. Rows
    beyond the sensing radius (``h = inf``) are invalid and get a zero normal and offset 1, which
    constrains nothing.
    """
    b = len(p)
    valid = np.isfinite(chosen_h)
    normals = (sites[ids] - p[:, None, :]) / np.where(valid, chosen_d, np.inf)[..., None]
    normals = np.concatenate([np.broadcast_to(_ARENA_NORMALS, (b, 4, 2)), normals], axis=1)
    offsets = np.concatenate([arena_h, np.where(valid, chosen_h, 1.0)], axis=1)
    valid = np.concatenate([np.ones((b, 4), dtype=bool), valid], axis=1)
    column_ids = np.concatenate([np.full((b, 4), -1), ids], axis=1)
    return normals, offsets, valid, column_ids


def _intersect_halfplanes(normals, offsets, valid, edge_tolerance):
    """Batched intersection of half-planes ``normal . x <= offset`` that all contain x = 0.

    Each line ``k`` is walked counter-clockwise, ``x(t) = offset_k normal_k + t dir_k`` with
    ``dir_k = (-n_y, n_x)``; every other row ``l`` bounds t by
    ``t (n_l . dir_k) <= offset_l - offset_k (n_l . n_k)``. A parallel row with a smaller offset
    (or an identical earlier row) shadows line ``k``. Line ``k`` is an edge when its interval is
    longer than ``edge_tolerance``; the edge starts at the lower end of the interval.

    Parameters
    ----------
    normals : (b, C, 2) unit normals (zero for invalid rows).
    offsets : (b, C) offsets >= 0 (m).
    valid : (b, C) bool.
    edge_tolerance : shortest edge kept (m).

    Returns
    -------
    active : (b, C) bool, the rows that support an edge.
    starts : (b, C, 2) start of each active row's edge, local coordinates (m).
    rho : (b,) distance from x = 0 to the farthest vertex (m).
    """
    nx, ny = normals[..., 0], normals[..., 1]
    directions = np.stack([-ny, nx], axis=-1)
    # Layout [batch, l (bounding row), k (line walked)]: reductions run over axis 1.
    cosine = normals @ normals.transpose(0, 2, 1)
    slope = normals @ directions.transpose(0, 2, 1)
    rest = offsets[:, :, None] - offsets[:, None, :] * cosine
    with np.errstate(divide="ignore", invalid="ignore"):
        t = rest / slope
    upper = np.where(slope > _PARALLEL_TOLERANCE, t, np.inf).min(axis=1)
    lower = np.where(slope < -_PARALLEL_TOLERANCE, t, -np.inf).max(axis=1)
    parallel_shadow = (np.abs(slope) <= _PARALLEL_TOLERANCE) & (
        rest < _tie_thresholds(normals.shape[1], 1e-3 * edge_tolerance)
    )
    active = valid & ~parallel_shadow.any(axis=1) & (upper - lower > edge_tolerance)
    lower = np.where(active, lower, 0.0)
    starts = np.stack([offsets * nx - lower * ny, offsets * ny + lower * nx], axis=-1)
    rho = np.where(active, np.hypot(starts[..., 0], starts[..., 1]), 0.0).max(axis=1)
    return active, starts, rho


def _tie_thresholds(n_rows, tie):
    """(C, C) shadow thresholds [l, k]: a parallel row l shadows line k if its offset is smaller
    by more than ``tie``, or if it is an earlier row (l < k) within ``tie`` (identical lines)."""
    earlier = np.tri(n_rows, k=-1, dtype=bool).T  # [l, k] True where l < k
    return np.where(earlier, tie, -tie)


def _sorted_polygons(agents, p, active, starts, normals, offsets, column_ids):
    """Per agent its active rows in counter-clockwise order, in global coordinates.

    Returns a dict agent -> (vertices (k, 2), normals (k, 2), b (k,), columns (k,)).
    """
    count = active.sum(axis=1)
    angle = np.where(active, np.arctan2(normals[..., 1], normals[..., 0]), np.inf)
    order = np.argsort(angle, axis=1, kind="stable")[:, : int(count.max())]
    origin = p[agents]
    batch = np.arange(len(agents))[:, None]
    vertices = starts[batch, order] + origin[:, None, :]
    rows = normals[batch, order]
    b = offsets[batch, order]
    b = b + rows[..., 0] * origin[:, None, 0] + rows[..., 1] * origin[:, None, 1]
    ids = column_ids[batch, order]
    return {
        agent: (vertices[j, :c], rows[j, :c], b[j, :c], ids[j, :c])
        for j, (agent, c) in enumerate(zip(agents.tolist(), count.tolist(), strict=True))
    }


def _assemble(n, result, empty):
    """Build the public CellSet from the certified per-agent polygons."""
    vertices, halfplanes, sources = [], [], []
    empty = empty.copy()
    for i in range(n):
        polygon = result.get(i)
        if polygon is None or len(polygon[0]) < 3:
            empty[i] = True
            vertices.append(np.zeros((0, 2)))
            halfplanes.append((np.zeros((0, 2)), np.zeros(0)))
            sources.append(np.zeros(0, dtype=np.intp))
            continue
        polygon_vertices, normals, b, columns = polygon
        vertices.append(polygon_vertices)
        halfplanes.append((normals, b))
        sources.append(columns)
    return CellSet(vertices, halfplanes, sources, empty)
