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

With per-agent radii (``agent_radius`` and ``neighbour_radius`` of shape (n,), drones of
different sizes) ``r_s`` above is agent i's own for the arena and the obstacles, and an agent
bisector sits at ``h = d / 2 - (r_n,i + r_n,k) / 2`` (``bvc``/``oavc``).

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
nearest candidates of every agent at once (rows sorted by angle, then one compiled pass over
all agents), then certified exactly by the rho rule: a half-plane at distance
``h >= rho`` (rho = distance from ``p_i`` to the farthest vertex) cannot cut the cell.
Uncertified cells are recomputed with the candidates of ``h < rho`` (at most twice as many).
At small n the cost is numpy's per-call overhead, so the rest is written in few, contiguous
array operations; obstacles are static in a run, and an :class:`ObstacleSet` passed in place of
the array skips re-validating them and re-deriving their constants every tick.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numba import njit, types
from numba.extending import intrinsic

from oavc.validation import check_bounds, check_obstacles, check_radius

KINDS = ("voronoi", "voronoi_obstacles", "bvc", "oavc")
ARENA_SOURCE = -1
COINCIDENCE_TOLERANCE = 1e-12  # m: agents closer than this are the same point
YIELD_OFFSET = 1e-6  # m: a yielded neighbour row passes this far beyond the agent itself
_EDGE_TOLERANCE = 1e-9  # relative to the arena size: shorter edges are merged
_PARALLEL_TOLERANCE = 1e-13  # |sin| of the angle below which two lines are parallel
_INITIAL_CANDIDATES = 16  # first-pass candidates per agent (fastest of 12..24, random worlds)
_DENSE_LIMIT = 20_000  # n (n + m) above which candidates come from k-d trees
_TREE_AGENTS = 10  # nearest agents per agent from the tree
_TREE_OBSTACLES = 20  # nearest obstacle centres per agent from the tree
_ARENA_ROWS = 4  # the arena sides x+, y+, x-, y- come first in every candidate table
_ARENA_NORMALS = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
_ARENA_SIGNS = np.array([[-1.0, 0.0, 1.0, 0.0], [0.0, -1.0, 0.0, 1.0]])  # p @ this + sides
# a row's frame is (n_x, n_y, offset, -n_y, n_x): normal, offset, direction
_NORMAL_AND_DIRECTION = np.array([[1.0, 0.0, 0.0, 0.0, 1.0], [0.0, 1.0, 0.0, -1.0, 0.0]])
_ARENA_FRAMES = _ARENA_NORMALS @ _NORMAL_AND_DIRECTION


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
    flat : FlatVertices or None
        The same non-empty cells' vertices stacked in one array (what
        :func:`oavc.density.flat_mass_centroids` takes, saving the restacking of ``vertices``);
        None when not available. Not part of equality.
    """

    vertices: list[np.ndarray]
    halfplanes: list[tuple[np.ndarray, np.ndarray]]
    sources: list[np.ndarray]
    empty: np.ndarray
    flat: FlatVertices | None = field(default=None, compare=False, repr=False)


class FlatVertices(NamedTuple):
    """Non-empty cells (each of at least 3 vertices) stacked in one array.

    Attributes
    ----------
    vertices : numpy.ndarray
        ``(E, 2)`` counter-clockwise vertices of all listed cells, cell after cell (m).
    starts, ends : list of int
        Per listed cell, the range ``starts[c]:ends[c]`` of its rows in ``vertices``.
    owners : list of int
        Per listed cell, the agent it belongs to (every non-empty agent exactly once).
    """

    vertices: np.ndarray
    starts: list[int]
    ends: list[int]
    owners: list[int]


class ObstacleSet:
    """Validated, read-only circular obstacles, reusable across ticks of a run.

    Obstacles are static during a run: a planner builds this once and passes it to
    :func:`compute_cells` in place of the ``(m, 3)`` array, which skips re-validating the
    obstacles and re-deriving their per-kind constants every tick. The cells are identical.

    Parameters
    ----------
    obstacles : array_like, shape (m, 3)
        Rows ``x, y, R`` (m): circle centres and radii ``R >= 0``; ``m`` may be 0; None is
        the empty set.

    Attributes
    ----------
    array : numpy.ndarray
        ``(m, 3)`` read-only float copy of the rows ``x, y, R`` (m).
    centres : numpy.ndarray
        ``(m, 2)`` read-only contiguous centres (m).

    Raises
    ------
    ValueError
        Malformed shape, non-finite values or negative radii.

    Examples
    --------
    >>> obstacles = ObstacleSet([[2.0, 1.0, 0.5]])
    >>> len(obstacles), obstacles.array.flags.writeable
    (1, False)
    """

    __slots__ = ("array", "centres", "_constants")

    def __init__(self, obstacles) -> None:
        obs = check_obstacles(obstacles)
        centres = np.ascontiguousarray(obs[:, :2])
        obs.flags.writeable = False
        centres.flags.writeable = False
        self.array = obs
        self.centres = centres
        self._constants: dict[tuple[str, float, int], tuple[np.ndarray, ...]] = {}

    @classmethod
    def from_array(cls, obstacles) -> ObstacleSet:
        """The set of ``obstacles`` (an ``(m, 3)`` array_like), or ``obstacles`` itself if it is
        already an :class:`ObstacleSet`."""
        return obstacles if isinstance(obstacles, cls) else cls(obstacles)

    def __len__(self) -> int:
        return len(self.array)

    def __repr__(self) -> str:
        return f"ObstacleSet(m={len(self.array)})"

    def _cached_site_constants(
        self, kind: str, r_s: float, n: int, r_n: float | None = None
    ) -> tuple[np.ndarray, ...]:
        """Per-site ``alpha, beta, gamma``, each ``(m + n,)``, obstacles first (see ``_World``).

        ``r_n`` is the agent-bisector shift (None: ``r_s``). Cached per ``(kind, r_s, n, r_n)``
        (a few entries); the arrays are read-only.
        """
        r_n = r_s if r_n is None else r_n
        key = (kind, r_s, n, r_n)
        constants = self._constants.get(key)
        if constants is None:
            if len(self._constants) >= 8:
                self._constants.clear()
            constants = _site_constants(self.array, kind, r_s, n, r_n)
            self._constants[key] = constants
        return constants


def _site_constants(obs, kind, r_s, n, r_n=None):
    """Read-only ``alpha, beta, gamma`` of the ``m`` obstacle centres then the ``n`` agents.

    ``r_n`` (None: ``r_s``) shifts the agent bisectors of the buffered kinds.
    """
    m = len(obs)
    buffered = kind not in ("voronoi", "voronoi_obstacles")
    shift = r_s if buffered else 0.0
    agent_shift = (r_s if r_n is None else r_n) if buffered else 0.0
    if kind == "voronoi":
        obstacle_alpha, obstacle_beta = 0.0, np.full(m, -np.inf)
    elif kind == "oavc":
        obstacle_alpha, obstacle_beta = 1.0, obs[:, 2] + r_s
    else:
        obstacle_alpha, obstacle_beta = 0.5, np.full(m, shift)
    alpha = np.concatenate([np.full(m, obstacle_alpha), np.full(n, 0.5)])
    beta = np.concatenate([obstacle_beta, np.full(n, agent_shift)])
    gamma = np.concatenate([obs[:, 2], np.zeros(n)])
    for values in (alpha, beta, gamma):
        values.flags.writeable = False
    return alpha, beta, gamma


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
    obstacles : array_like, shape (m, 3), or ObstacleSet
        Rows ``x, y, R`` (m): circle centres and radii; ``m`` may be 0 (an empty list is fine).
        An :class:`ObstacleSet` built once per run gives the same cells, faster.
    bounds : sequence of 4 float
        Arena ``(xmin, ymin, xmax, ymax)`` (m).
    kind : {"voronoi", "voronoi_obstacles", "bvc", "oavc"}
        Which cell to build (module docstring).
    agent_radius : float or array_like
        Safety radius r_s >= 0 (m); every kind shrinks the arena by it. Or one per agent,
        shape (n,) (drones of different sizes): agent i's arena sides and obstacle half-planes
        use its own r_s,i and the buffered bisector of i and k lies ``(r_s,i + r_s,k) / 2``
        inside the midpoint (``h = d / 2 - (r_s,i + r_s,k) / 2``); equal values are exactly
        the scalar's cells.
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
    neighbour_radius: float | None = None,
    agents=None,
    yield_to_neighbours: bool = False,
) -> CellSet:
    """Vertices, supporting half-planes and their sources for every agent's cell.

    Arguments are those of :func:`cells`, and:

    Parameters
    ----------
    neighbour_radius : float, array_like or None
        Shift of the agent bisectors, m (``h = d / 2 - neighbour_radius`` for the buffered
        kinds), or one per agent, shape (n,) (``h = d / 2 - (r_n,i + r_n,k) / 2``, each
        ``r_n,i >= r_s,i``); None: ``agent_radius``. The arena and the obstacles keep
        ``agent_radius``.
        The imperfect-knowledge margin (:mod:`oavc.margin`) makes it larger than
        ``agent_radius``.
    agents : sequence of int or None
        Build only the cells of these agents (strictly increasing indices into
        ``positions``); None: all. One agent's cell from its own view is
        ``compute_cells(view, ..., agents=[i])``.
    yield_to_neighbours : bool
        With ``agents``: a neighbour nearer than ``2 neighbour_radius`` does not empty the
        cell; its bisector row is moved to pass (:data:`YIELD_OFFSET`) beyond the agent's own
        position instead, so the agent keeps a cell in which it can only move away from that
        neighbour. For cells built from per-agent views, where the margin's premise (every
        neighbour at least ``2 neighbour_radius`` away in the view) can break; see README
        "Safety argument under imperfect knowledge". Obstacles and the arena still empty a cell.

    Returns
    -------
    CellSet
        Vertices, half-planes, row sources and the empty flags of all ``n`` agents, or of the
        listed ``agents`` in their order (``flat.owners`` then index that list).
    """
    p, obstacle_set, box, _, s = _validate(positions, obstacles, bounds, kind, 0.0, sensing_radius)
    n = len(p)
    r_s, r_n, own = _shifts(agent_radius, neighbour_radius, n)
    if n == 0:
        return CellSet([], [], [], np.zeros(0, dtype=bool))
    if agents is not None:
        return _subset_cells(
            p, obstacle_set, box, kind, r_s, s, r_n, agents, yield_to_neighbours, own
        )
    if yield_to_neighbours:
        raise ValueError("yield_to_neighbours needs agents (cells built from per-agent views)")
    world = _make_world(p, obstacle_set, box, kind, r_s, s, r_n, own)
    everyone = _index_range(n)
    with np.errstate(divide="ignore", invalid="ignore"):
        # per-agent shifts: every site a candidate (the trees' bounds assume one shift)
        if n * (n + len(obstacle_set)) > _DENSE_LIMIT and own is None:
            table = _candidate_table(world, everyone, *_tree_candidates(world))
        else:
            table = _candidate_table(world, everyone)
        if world.arena_h.min() >= 0.0 and table.h.min(initial=np.inf) > 0.0:
            empty, free = np.zeros(n, dtype=bool), everyone  # the common case, 2 reductions
        else:
            empty = (world.arena_h.min(axis=1) < 0.0) | _blocked(table)
            free = np.flatnonzero(~empty)
        scale = max(box[2] - box[0], box[3] - box[1])
        passes = _certified_cells(world, table, free, scale)
    return _assemble(n, passes, empty)


def compute_view_cells(
    views,
    obstacles,
    bounds,
    kind: str = "oavc",
    agent_radius: float = 0.0,
    sensing_radius: float | None = None,
    neighbour_radius: float | None = None,
    agents=None,
    yield_to_neighbours: bool = False,
    view_shift=None,
    workspace: Workspace | None = None,
) -> CellSet:
    """Each agent's cell from its own view, all in one batched pass.

    The cell of agent ``i`` is ``compute_cells(views[i], ..., agents=[i])`` (the same candidate
    table, certified exact by the same rule, equal to rounding): the views are stacked into one
    set of sites, agent ``i``'s candidates being the obstacles and the agents of ``views[i]``.
    One pass for all agents instead of one call per agent (the per-call overhead dominated
    the planner tick with the radio link).

    Parameters
    ----------
    views : array_like, shape (n, n, 2)
        ``views[i, k]``: where agent ``i`` places agent ``k`` (m); ``views[i, i]`` is its own
        position.
    agents : sequence of int or None
        The agents whose cells are built (strictly increasing); None: all.

    view_shift : array_like, shape (n, n), or None
        Extra shift of each bisector in each view, m (finite, >= 0): agent ``i``'s bisector with
        ``k`` moves ``view_shift[i, k]`` further towards ``i`` (``h = d / 2 - r_n - shift``;
        the buffered kinds only; the diagonal is ignored). The loop grows it with the age of
        ``i``'s information on ``k`` (README "Safety argument under imperfect knowledge").
        None: no extra shift.
    workspace : Workspace or None
        Arrays kept across calls (a planner keeps one): the large per-call tables (``n (m + n)``
        and ``n^2`` entries) are refilled in place instead of allocated afresh. None: fresh
        arrays. The result is the same either way.

    The other arguments are those of :func:`compute_cells` (``yield_to_neighbours`` applies to
    every listed agent).

    Returns
    -------
    CellSet
        The listed agents' cells in their order (row sources ``m + k`` name agent ``k``).

    Raises
    ------
    ValueError
        Malformed or non-finite views, bad agents, two agents closer than
        ``COINCIDENCE_TOLERANCE`` in one agent's view.
    """
    stacked = np.asarray(views, dtype=float)
    if stacked.ndim != 3 or stacked.shape[2] != 2 or stacked.shape[0] != stacked.shape[1]:
        raise ValueError(f"views must have shape (n, n, 2), got {stacked.shape}")
    n = len(stacked)
    own = np.ascontiguousarray(stacked.reshape(-1, 2)[:: n + 1])  # views[i, i]
    p, obstacle_set, box, _, s = _validate(own, obstacles, bounds, kind, 0.0, sensing_radius)
    if not np.isfinite(stacked).all():
        raise ValueError("views must be finite")
    r_s, r_n, shifts = _shifts(agent_radius, neighbour_radius, n)
    everyone = agents is None
    selected = _index_range(n) if everyone else np.asarray(agents, dtype=np.intp).reshape(-1)
    if (
        not everyone
        and selected.size
        and (selected.min() < 0 or selected.max() >= n or np.any(np.diff(selected) <= 0))
    ):
        raise ValueError(f"agents must be strictly increasing indices in 0..{n - 1}")
    if n == 0 or selected.size == 0:
        return CellSet([], [], [], np.zeros(0, dtype=bool))
    m = len(obstacle_set)
    workspace = Workspace() if workspace is None else workspace
    world = _make_world(p, obstacle_set, box, kind, r_s, s, r_n, shifts)
    alpha, beta, gamma = obstacle_set._cached_site_constants(kind, r_s, n * n, r_n)
    extra = None
    if view_shift is not None and kind in _BUFFERED:
        extra = np.asarray(view_shift, dtype=float)
        if extra.shape != (n, n) or not np.isfinite(extra).all() or np.any(extra < 0.0):
            raise ValueError(f"view_shift must be finite, >= 0 and of shape ({n}, {n})")
    if kind in _BUFFERED and (shifts is not None or extra is not None):
        beta = _view_beta(beta, m, n, None if shifts is None else shifts[1], extra, workspace)
    sites = workspace.array("sites", (m + n * n, 2))  # obstacle centres, then the views
    sites[:m] = obstacle_set.centres
    sites[m:] = stacked.reshape(-1, 2)
    world = world._replace(sites=sites, alpha=alpha, beta=beta, gamma=gamma)
    site_ids = _view_site_ids(m, n, selected, workspace)
    with np.errstate(divide="ignore", invalid="ignore"):
        table = _candidate_table(
            world, selected, site_ids, _infinities(selected.size), workspace=workspace
        )
        # coincident neighbours, too-near ones yielded to (their row through, just beyond,
        # the agent), blocked agents: one compiled pass
        empty = np.zeros(n, dtype=bool)
        row, k, blocked = _screen_view_rows(
            table.h, table.dist, m, world.arena_h, selected, yield_to_neighbours,
            COINCIDENCE_TOLERANCE, YIELD_OFFSET, empty,
        )  # fmt: skip
        if row >= 0:
            i = selected[row]
            raise ValueError(f"agents {i} and {k} coincide in agent {i}'s view")
        free = (table, selected) if blocked == 0 else _unblocked_rows(table, selected, empty)
        scale = max(box[2] - box[0], box[3] - box[1])
        # view sites m + i n + k name agent k: their sources become m + k
        passes = _certified_cells(world, *free, scale, (m, n))
    full = _assemble(n, passes, empty)
    return full if everyone else _listed(full, selected)


def _unblocked_rows(table, selected, empty):
    """The table rows and agents of ``selected`` whose entry of ``empty`` (n,) is False."""
    free_rows = np.flatnonzero(~empty[selected])
    return table.rows(free_rows), selected[free_rows]


@njit(cache=True)
def _screen_view_rows(
    h, dist, m, arena_h, selected, yielding, tolerance, yield_offset, empty
):  # pragma: no cover - compiled; tested against the numpy formulation
    """The checks between the views' candidate table and the cells, in one pass.

    Returns ``(row, k, blocked)``: ``row >= 0`` when ``dist[row, m + k] <= tolerance`` is the
    first such entry (row-major) of the agent columns, which then have no NaN (numpy's
    ``min`` of them would be NaN); then nothing else is done. Else, with ``yielding``, the
    agent columns of ``h`` are raised to ``yield_offset`` in place (``np.maximum``: NaN
    stays), and agent ``selected[i]`` is blocked (``empty`` set True) when the minimum of its
    arena offsets ``arena_h[selected[i]]`` is < 0 or that of its row of ``h`` is <= 0 (NaN
    minima block nothing, as numpy's NaN-propagating ``min``); ``blocked`` counts them.
    """
    b, width = h.shape
    first_row, first_k, nan = -1, -1, False
    for i in range(b):
        for c in range(m, width):
            d = dist[i, c]
            if d != d:
                nan = True
            elif d <= tolerance and first_row < 0:
                first_row, first_k = i, c - m
    if first_row >= 0 and not nan:
        return first_row, first_k, 0
    blocked = 0
    for i in range(b):
        if yielding:
            for c in range(m, width):
                if h[i, c] < yield_offset:
                    h[i, c] = yield_offset
        low = np.inf
        for c in range(width):
            value = h[i, c]
            if value < low or value != value:
                low = value
                if value != value:
                    break
        arena = np.inf
        agent = selected[i]
        for side in range(arena_h.shape[1]):
            value = arena_h[agent, side]
            if value < arena or value != value:
                arena = value
                if value != value:
                    break
        if arena < 0.0 or low <= 0.0:
            empty[agent] = True
            blocked += 1
    return -1, -1, blocked


class Workspace:
    """Arrays kept across calls of :func:`compute_view_cells`, refilled in place (internal).

    At a few hundred agents the candidate tables are megabytes; allocated afresh at every tick
    they come as new pages from the system each time (glibc maps blocks above its mmap
    threshold directly). Nothing returned aliases these arrays. One per caller, not shared
    between threads.
    """

    def __init__(self) -> None:
        self._arrays: dict[str, np.ndarray] = {}
        self._site_ids: tuple | None = None

    def array(self, name: str, shape: tuple, dtype=np.float64) -> np.ndarray:
        """A C-contiguous array of this shape and dtype, any values: a view of the kept buffer
        ``name``, grown when too small (the planned agents, and so the rows, vary by tick)."""
        size = math.prod(shape)
        kept = self._arrays.get(name)
        if kept is None or kept.size < size or kept.dtype != dtype:
            kept = self._arrays[name] = np.empty(max(size, 1), dtype=dtype)
        return kept[:size].reshape(shape)


def _view_beta(beta, m, n, own_a, extra, workspace):
    """The views' site shifts ``beta`` (m + n^2,): view i's agent k (site m + i n + k) at
    ``own_a[k]`` when given (per-agent shifts), plus ``extra[i, k]`` (old information) when
    given; in a workspace array (``beta`` is cached, read-only)."""
    out = workspace.array("beta", beta.shape)
    out[:m] = beta[:m]
    agents = out[m:]
    if own_a is None:
        agents[:] = beta[m:]
    else:
        agents.reshape(n, n)[:] = own_a
    if extra is not None:
        np.add(agents, extra.reshape(-1), out=agents)
    return out


def _view_site_ids(m, n, selected, workspace):
    """Site ids (b, m + n) of the views' candidate table, kept while m, n and the agents repeat.

    Row of agent i: the obstacles, then view i's agents; its own entry points at site m + i,
    which :func:`_candidate_table` marks as itself (no other row holds that site).
    """
    key = (m, n, selected.tobytes())
    if workspace._site_ids is not None and workspace._site_ids[0] == key:
        return workspace._site_ids[1]
    site_ids = workspace.array("site_ids", (selected.size, m + n), np.intp)
    _fill_view_site_ids(site_ids, m, n, selected)
    site_ids.flags.writeable = False
    workspace._site_ids = (key, site_ids)
    return site_ids


@njit(cache=True)
def _fill_view_site_ids(site_ids, m, n, selected):  # pragma: no cover - compiled
    """Fill the (b, m + n) ids of :func:`_view_site_ids` in place (the agents planned vary
    from tick to tick, so the table is refilled often)."""
    for row in range(selected.shape[0]):
        i = selected[row]
        for j in range(m):
            site_ids[row, j] = j
        for k in range(n):
            site_ids[row, m + k] = m + i * n + k
        site_ids[row, m + i] = m + i


def into_free_space(points, obstacles, bounds, inset: float, around_obstacles: bool = True):
    """``points`` (..., 2) moved into the free space of the cells, a copy (m).

    Into the arena shrunk by ``inset`` and, with ``around_obstacles``, out of every obstacle
    inflated by it: a point inside one is moved radially to its boundary, up to 8 times (for
    overlapping inflated obstacles, the deepest first), then clipped to the shrunk arena again.

    Parameters
    ----------
    points : array_like, shape (..., 2)
        Positions, m.
    obstacles : array_like, shape (m, 3)
        Rows ``x, y, R`` (m).
    bounds : sequence of 4 float
        Arena ``(xmin, ymin, xmax, ymax)`` (m).
    inset : float
        The margin, m.
    around_obstacles : bool
        Also move points out of the inflated obstacles.
    """
    flat = np.array(points, dtype=np.float64).reshape(-1, 2)
    xmin, ymin, xmax, ymax = (float(v) for v in bounds)
    obs = np.asarray(obstacles, dtype=np.float64).reshape(-1, 3)
    if not around_obstacles:
        obs = obs[:0]
    _into_free_space(flat, np.ascontiguousarray(obs), xmin, ymin, xmax, ymax, float(inset))
    return flat.reshape(np.shape(points))


@njit(cache=True)
def _into_free_space(
    points, obstacles, xmin, ymin, xmax, ymax, inset
):  # pragma: no cover - compiled; tested against the numpy formulation
    """:func:`into_free_space` in place on ``points`` (P, 2).

    The obstacles are bucketed on a grid of cells at least as wide as the largest inflated
    radius, so a point is compared only with the obstacles of the 3 x 3 cells around it (every
    obstacle it can be inside of); among those the deepest is taken, ties to the lowest index
    (as numpy's ``argmax`` over all obstacles).
    """
    low_x, low_y, high_x, high_y = xmin + inset, ymin + inset, xmax - inset, ymax - inset
    m = obstacles.shape[0]
    size = inset
    for j in range(m):
        size = max(size, obstacles[j, 2] + inset)
    size = max(size, 1e-6)
    gx0, gy0 = min(xmin, ymin) - 2.0 * size, min(xmin, ymin) - 2.0 * size
    cols = int((max(xmax, ymax) - gx0) / size) + 3
    bucket = np.empty(m, dtype=np.int64)
    counts = np.zeros(cols * cols + 1, dtype=np.int64)
    for j in range(m):
        cx = min(max(int((obstacles[j, 0] - gx0) / size), 0), cols - 1)
        cy = min(max(int((obstacles[j, 1] - gy0) / size), 0), cols - 1)
        bucket[j] = cy * cols + cx
        counts[bucket[j] + 1] += 1
    for c in range(cols * cols):
        counts[c + 1] += counts[c]
    order = np.empty(m, dtype=np.int64)
    fill = counts[:-1].copy()
    for j in range(m):  # ascending j within each bucket
        order[fill[bucket[j]]] = j
        fill[bucket[j]] += 1
    for i in range(points.shape[0]):
        x = min(max(points[i, 0], low_x), high_x)
        y = min(max(points[i, 1], low_y), high_y)
        if m:
            for _ in range(8):
                deepest, best, best_gap, best_dx, best_dy = 0.0, -1, 0.0, 0.0, 0.0
                px = min(max(int((x - gx0) / size), 1), cols - 2)
                py = min(max(int((y - gy0) / size), 1), cols - 2)
                for cy in range(py - 1, py + 2):
                    for cx in range(px - 1, px + 2):
                        c = cy * cols + cx
                        for slot in range(counts[c], counts[c + 1]):
                            j = order[slot]
                            dx, dy = x - obstacles[j, 0], y - obstacles[j, 1]
                            gap = math.hypot(dx, dy)
                            depth = obstacles[j, 2] + inset - gap
                            if depth > deepest or (depth == deepest and best >= 0 and j < best):
                                deepest, best, best_gap, best_dx, best_dy = depth, j, gap, dx, dy
                if best < 0:
                    break
                reach = obstacles[best, 2] + inset
                scale = max(best_gap, 1e-12)
                x = obstacles[best, 0] + best_dx / scale * reach
                y = obstacles[best, 1] + best_dy / scale * reach
            x = min(max(x, low_x), high_x)
            y = min(max(y, low_y), high_y)
        points[i, 0], points[i, 1] = x, y


def _listed(full: CellSet, selected: np.ndarray) -> CellSet:
    """The cells of ``selected`` (strictly increasing) out of a CellSet of all agents."""
    rows = selected.tolist()
    flat = full.flat
    if flat is not None:
        where = {agent: k for k, agent in enumerate(rows)}
        flat = flat._replace(owners=[where[agent] for agent in flat.owners])
    return CellSet(
        [full.vertices[i] for i in rows],
        [full.halfplanes[i] for i in rows],
        [full.sources[i] for i in rows],
        full.empty[selected],
        flat,
    )


def _subset_cells(p, obstacle_set, box, kind, r_s, s, r_n, agents, yielding=False, own=None):
    """:func:`compute_cells` for the listed ``agents`` only (every site a candidate)."""
    n = len(p)
    selected = np.asarray(agents, dtype=np.intp).reshape(-1)
    if selected.size and (
        selected.min() < 0 or selected.max() >= n or np.any(np.diff(selected) <= 0)
    ):
        raise ValueError(f"agents must be strictly increasing indices in 0..{n - 1}")
    if selected.size == 0:
        return CellSet([], [], [], np.zeros(0, dtype=bool))
    world = _make_world(p, obstacle_set, box, kind, r_s, s, r_n, own)
    with np.errstate(divide="ignore", invalid="ignore"):
        table = _candidate_table(world, selected)
        if yielding:  # a too-near neighbour's row through (just beyond) the agent itself
            agent_rows = table.h[:, len(world.obs) :]
            np.maximum(agent_rows, YIELD_OFFSET, out=agent_rows)
        blocked = (world.arena_h[selected].min(axis=1) < 0.0) | _blocked(table)
        free_rows = np.flatnonzero(~blocked)
        scale = max(box[2] - box[0], box[3] - box[1])
        passes = _certified_cells(world, *_free_rows(table, selected, free_rows), scale)
    empty = np.zeros(n, dtype=bool)
    empty[selected[blocked]] = True
    return _listed(_assemble(n, passes, empty), selected)


def _free_rows(table, selected, free_rows):
    """The table rows and agents of ``free_rows`` (positions in ``selected``), without copying
    the table when every agent is free (at large n its rows are megabytes)."""
    if free_rows.size == selected.size:
        return table, selected
    return table.rows(free_rows), selected[free_rows]


@functools.lru_cache(maxsize=16)
def _index_range(n):
    """Read-only ``arange(n)`` (cached: the agent indices of every tick)."""
    indices = np.arange(n)
    indices.flags.writeable = False
    return indices


@functools.lru_cache(maxsize=64)
def _row_starts(rows, width):
    """Read-only ``(rows, 1)`` flat index of the first entry of each row of a ``width`` table."""
    starts = np.arange(0, rows * width, width)[:, None]
    starts.flags.writeable = False
    return starts


def _validate(positions, obstacles, bounds, kind, agent_radius, sensing_radius):
    """Check and convert the public arguments; see :func:`cells` for their meaning."""
    if kind not in KINDS:
        raise ValueError(f"unknown cell kind {kind!r}; expected one of {', '.join(KINDS)}")
    p = np.asarray(positions, dtype=float)
    if p.size == 0:
        p = p.reshape(0, 2)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"positions must have shape (n, 2), got {p.shape}")
    if not np.isfinite(p).all():
        raise ValueError("positions must be finite")
    obstacle_set = ObstacleSet.from_array(obstacles)
    box = check_bounds(bounds)
    r_s = check_radius(agent_radius, "agent_radius")
    s = None
    if sensing_radius is not None:
        s = float(sensing_radius)
        if not (s > 0.0):  # also rejects NaN
            raise ValueError(f"sensing_radius must be > 0 or None, got {sensing_radius}")
    return p, obstacle_set, box, r_s, s


class _World(NamedTuple):
    """Validated inputs and per-site constants shared by the candidate builders (internal).

    Site ``j`` (obstacle centres, then agents) bounds agent ``i`` by the offset
    ``h = alpha_j d_ij - beta_j`` and is sensed when ``d_ij - gamma_j <= s``.
    """

    p: np.ndarray  # (n, 2) agents
    obs: np.ndarray  # (m, 3) obstacles
    sites: np.ndarray  # (m + n, 2) obstacle centres then agents
    alpha: np.ndarray  # (m + n,) slope of h in d
    beta: np.ndarray  # (m + n,) h = alpha d - beta (m); -inf: the site is ignored
    gamma: np.ndarray  # (m + n,) sensing reach = d - gamma (m): the radius for obstacles
    arena_h: np.ndarray  # (n, 4) distances to the shrunken arena sides (x+, y+, x-, y-)
    kind: str
    r_s: float
    s: float | None
    r_n: float  # shift of the agent bisectors (m), >= r_s
    # per-agent shifts (drones of different sizes; r_s = r_n = 0 then): agent i's own
    # arena/obstacle shift r_o,i (n,) and half its bisector margin r_a,i / 2 (n,), subtracted
    # from its rows (the sites' beta carry the other half, r_a,k / 2); None: the scalars above
    own_o: np.ndarray | None = None
    own_a: np.ndarray | None = None


_BUFFERED = ("bvc", "oavc")


def _shifts(agent_radius, neighbour_radius, n):
    """``(r_s, r_n, per_agent)``: scalar shifts, or per-agent ones.

    ``agent_radius`` and ``neighbour_radius`` are each a number or one value per agent, shape
    (n,). When every agent has the same values they are scalars (today's cells exactly) and
    ``per_agent`` is None; else ``r_s = r_n = 0`` and ``per_agent = (r_o (n,), r_a / 2 (n,))``.
    """
    if n and _is_number(agent_radius) and _is_number(neighbour_radius):  # two numbers (or None)
        r_s = check_radius(agent_radius, "agent_radius")
        r_n = (
            r_s if neighbour_radius is None else check_radius(neighbour_radius, "neighbour_radius")
        )
        if r_n < r_s:
            raise ValueError(f"neighbour_radius {r_n} must be >= agent_radius {r_s}")
        return r_s, r_n, None
    r_o = _radius_values(agent_radius, "agent_radius", n)
    r_a = (
        r_o if neighbour_radius is None else _radius_values(neighbour_radius, "neighbour_radius", n)
    )
    if np.any(r_a < r_o):
        i = int(np.argmax(r_a < r_o))
        raise ValueError(f"neighbour_radius {r_a[i]} must be >= agent_radius {r_o[i]}")
    if r_o.size == 0 or (np.all(r_o == r_o[0]) and np.all(r_a == r_a[0])):
        r_s = float(r_o[0]) if r_o.size else 0.0
        r_n = float(r_a[0]) if r_a.size else r_s
        return r_s, r_n, None
    return 0.0, 0.0, (r_o, 0.5 * r_a)


def _is_number(value) -> bool:
    """True for a Python number, None or any other 0-d value (np.ndim is slow on floats)."""
    return isinstance(value, float | int) or value is None or np.ndim(value) == 0


def _radius_values(value, name, n):
    """A radius or one per agent as an ``(n,)`` float array (each finite and >= 0)."""
    if np.ndim(value) == 0:
        return np.full(n, check_radius(value, name))
    array = np.asarray(value, dtype=float).reshape(-1)
    if array.shape != (n,):
        raise ValueError(f"{name} must be a number or one per agent ({n},), got {array.shape}")
    if not (np.all(np.isfinite(array)) and np.all(array >= 0.0)):
        raise ValueError(f"{name} must be finite and >= 0, got {array.tolist()}")
    return array


def _make_world(p, obstacle_set, box, kind, r_s, s, r_n=None, own=None):
    """The :class:`_World` of validated inputs (per-site constants of the table above)."""
    alpha, beta, gamma = obstacle_set._cached_site_constants(kind, r_s, len(p), r_n)
    sides = np.array([box[2] - r_s, box[3] - r_s, -box[0] - r_s, -box[1] - r_s])
    arena_h = p @ _ARENA_SIGNS + sides
    sites = np.concatenate([obstacle_set.centres, p])
    r_n = r_s if r_n is None else r_n
    own_o = own_a = None
    if own is not None:  # every kind shrinks the arena by the agent's own shift
        own_o, own_a = own
        arena_h = arena_h - own_o[:, None]
        if kind in _BUFFERED:
            beta = beta.copy()
            beta[len(obstacle_set) :] = own_a
    return _World(
        p, obstacle_set.array, sites, alpha, beta, gamma, arena_h, kind, r_s, s, r_n, own_o, own_a
    )


class _Table(NamedTuple):
    """Candidate sites per agent (internal).

    ``h (b, M)`` offsets of the boundary lines (m), ``inf`` for unusable entries (the agent
    itself, sites out of sensing range, ignored obstacles); ``dist (b, M)`` distances to the
    sites (m), ``inf`` where h is; ``ids (b, M)`` site indices, or None when column ``j`` is site
    ``j`` (all sites); ``outside (b,)`` a lower bound on h of every site missing from the row.
    """

    h: np.ndarray
    dist: np.ndarray
    ids: np.ndarray | None
    outside: np.ndarray

    def rows(self, index):
        ids = None if self.ids is None else self.ids[index]
        return _Table(self.h[index], self.dist[index], ids, self.outside[index])


def _candidate_table(
    world, agents, site_ids=None, outside=None, compiled: bool = True, workspace=None
):
    """Candidate half-planes of ``agents``: every site, or ``site_ids (b, M)`` per agent.

    With ``site_ids`` (the per-agent views and the k-d tree rows) the table is one compiled
    pass (:func:`_site_table`, the same operations per entry as the numpy formulation, which
    ``compiled=False`` runs: its tests' reference). Raises ValueError for two coincident agents
    when every site is a candidate.
    """
    p = world.p if len(agents) == len(world.p) else world.p[agents]  # agents ascend
    m = len(world.obs)
    if outside is None:
        outside = _infinities(len(agents))
    if site_ids is not None and compiled:
        site_ids = np.ascontiguousarray(site_ids, dtype=np.intp)
        if workspace is None:
            h, dist = np.empty(site_ids.shape), np.empty(site_ids.shape)
        else:
            h, dist = workspace.array("h", site_ids.shape), workspace.array("dist", site_ids.shape)
        _site_table(
            world.sites, world.alpha, world.beta, world.gamma, site_ids,
            np.ascontiguousarray(p, dtype=float), m + np.asarray(agents, dtype=np.intp),
            -1.0 if world.s is None else float(world.s), world.kind == "voronoi", h, dist,
        )  # fmt: skip
        _own_shifts(world, agents, h, site_ids)
        return _Table(h, dist, site_ids, outside)
    if site_ids is None:
        xy, alpha, beta, gamma = world.sites, world.alpha, world.beta, world.gamma
        dx, dy = xy[:, 0] - p[:, 0, None], xy[:, 1] - p[:, 1, None]
    else:
        alpha, beta, gamma = (a[site_ids] for a in (world.alpha, world.beta, world.gamma))
        dx = world.sites[:, 0][site_ids] - p[:, 0, None]
        dy = world.sites[:, 1][site_ids] - p[:, 1, None]
    dist = np.sqrt(dx * dx + dy * dy)
    _mark_self(dist, world.p, agents, m, site_ids)
    h = dist * alpha
    h -= beta
    _own_shifts(world, agents, h, site_ids)
    if world.s is not None:
        np.copyto(h, np.inf, where=dist - gamma > world.s)
    if world.s is not None or world.kind == "voronoi":  # else h is inf only where dist is
        np.copyto(dist, np.inf, where=h == np.inf)
    return _Table(h, dist, site_ids, outside)


@njit(cache=True)
def _site_table(
    sites, alpha, beta, gamma, site_ids, p, own, s, voronoi, h, dist
):  # pragma: no cover - compiled; tested against _candidate_table(compiled=False)
    """Fill ``h`` and ``dist`` (b, M) of :func:`_candidate_table` with ``site_ids``: entry
    (i, c) is site ``j = site_ids[i, c]`` seen from ``p[i]``; ``own[i]`` is agent i's own site
    (marked unusable); ``s < 0`` for no sensing range."""
    rows, width = site_ids.shape
    for i in range(rows):
        px, py = p[i, 0], p[i, 1]
        for c in range(width):
            j = site_ids[i, c]
            dx, dy = sites[j, 0] - px, sites[j, 1] - py
            d = math.sqrt(dx * dx + dy * dy)
            if j == own[i]:
                d = np.inf
            value = d * alpha[j]
            value -= beta[j]
            if s >= 0.0 and d - gamma[j] > s:
                value = np.inf
            if (s >= 0.0 or voronoi) and value == np.inf:
                d = np.inf
            h[i, c], dist[i, c] = value, d


def _own_shifts(world, agents, h, site_ids):
    """Subtract each agent's own shifts from its rows of ``h`` in place (per-agent margins;
    nothing otherwise): r_o,i from the obstacle rows, r_a,i / 2 from the agent rows, so that
    the bisector with agent k sits at ``d / 2 - (r_a,i + r_a,k) / 2`` (unusable entries stay
    ``inf``)."""
    if world.own_o is None or world.kind not in _BUFFERED:
        return
    m = len(world.obs)
    own_o, own_a = world.own_o[agents][:, None], world.own_a[agents][:, None]
    if site_ids is None:
        h[:, :m] -= own_o
        h[:, m:] -= own_a
    else:
        h -= np.where(site_ids < m, own_o, own_a)


def _mark_self(dist, p, agents, m, site_ids):
    """Set the distance of each agent to itself to inf (which makes that entry unusable).

    With every site as a candidate, also raise ValueError for coincident agents.
    """
    if site_ids is None:
        if len(agents) == len(p):
            dist.reshape(-1)[_self_entries(len(p), m)] = np.inf
        else:
            dist[np.arange(len(agents)), m + agents] = np.inf
        agent_dist = dist[:, m:]
        if agent_dist.size and agent_dist.min() <= COINCIDENCE_TOLERANCE:
            row, k = np.argwhere(agent_dist <= COINCIDENCE_TOLERANCE)[0]
            i = agents[row]
            raise ValueError(f"agents {i} and {k} coincide at ({p[i, 0]:.6g}, {p[i, 1]:.6g})")
    else:
        dist[site_ids == (m + agents)[:, None]] = np.inf


@functools.lru_cache(maxsize=16)
def _infinities(n):
    """Read-only ``(n,)`` array of inf."""
    values = np.full(n, np.inf)
    values.flags.writeable = False
    return values


@functools.lru_cache(maxsize=16)
def _self_entries(n, m):
    """Read-only flat indices of the entries (i, m + i) of an ``(n, m + n)`` all-sites table."""
    entries = np.arange(n) * (m + n + 1) + m
    entries.flags.writeable = False
    return entries


def _blocked(table):
    """(b,) True where an agent lies on or beyond one of its candidate boundary lines."""
    return table.h.min(axis=1, initial=np.inf) <= 0.0


def _tree_candidates(world):
    """Nearest agents and obstacle centres from k-d trees, plus every large obstacle.

    Returns ``site_ids (n, M)`` (unreturned neighbours repeat the agent itself or a small
    obstacle) and ``outside (n,)``, a lower bound on h of every site not in the row (m).
    """
    from scipy.spatial import cKDTree

    p, obs, m, n = world.p, world.obs, len(world.obs), len(world.p)
    shift = 0.0 if world.kind in ("voronoi", "voronoi_obstacles") else world.r_s
    reach = np.inf if world.s is None else world.s * (1 + 1e-12) + 1e-12
    k_agents = min(n, _TREE_AGENTS + 1)
    d_a, i_a = cKDTree(p).query(p, k=k_agents, distance_upper_bound=reach)
    _check_coincident_tree(p, d_a, i_a)
    agent_shift = 0.0 if world.kind in ("voronoi", "voronoi_obstacles") else world.r_n
    outside = _tree_bound(d_a, k_agents < n, 0.5, agent_shift)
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
    return np.concatenate(ids, axis=1), outside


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


class _Pass(NamedTuple):
    """Certified cells of one pass, rows flattened in agent then counter-clockwise order.

    agents, starts, ends: lists of the certified agents and the range of their rows; vertices
    (r, 2) (m); normals (r, 2); b (r,) (m); sources (r,). Row ``e`` of an agent carries the
    edge from its vertex ``e`` to vertex ``e + 1``.
    """

    agents: list[int]
    starts: list[int]
    ends: list[int]
    vertices: np.ndarray
    normals: np.ndarray
    b: np.ndarray
    sources: np.ndarray


def _certified_cells(world, table, agents, scale, views=(0, 0)):
    """Cut the cells of ``agents`` from their nearest candidates until certified exact.

    A cell cut from the arena and the k nearest candidates is exact once its rho (farthest
    vertex distance) is at most the smallest offset h left out (and at most ``outside``). An
    uncertified cell is redone with every candidate of h < rho (which then certifies it, since
    rho can only shrink), but at most twice as many as before, from all sites if its table row
    was truncated (k-d tree path).

    ``views = (m, n)`` (the per-agent views' sites, :func:`compute_view_cells`) maps the row
    sources ``s >= m`` to ``m + (s - m) % n``; ``n = 0``: sources as they are.

    Returns the list of :class:`_Pass` results.
    """
    passes = []
    if agents.size < len(table.h):
        table = table.rows(agents)
    k = min(_INITIAL_CANDIDATES, table.h.shape[1])
    while agents.size:
        p = world.p if agents.size == len(world.p) else world.p[agents]  # agents ascend
        frames, offsets, ids, bound = _select_sorted(world, agents, p, table, k)
        active, lower, rho = _intersect_halfplanes(frames, offsets, _EDGE_TOLERANCE * scale)
        # a table of every site has outside = inf
        certified = rho <= (bound if table.ids is None else np.minimum(bound, table.outside))
        everything = bool(certified.all())
        if everything or certified.any():
            passes.append(_emit(agents, p, frames, offsets, ids, active, lower, certified, views))
        if everything:
            break
        agents, table, rho = agents[~certified], table.rows(~certified), rho[~certified]
        if np.any(rho > table.outside):  # the truncated table was not enough
            table = _candidate_table(world, agents)
            keep = ~_blocked(table)  # a site missing from the tree may block the agent
            agents, table, rho = agents[keep], table.rows(keep), rho[keep]
        needed = int(np.count_nonzero(table.h < rho[:, None], axis=1).max(initial=0))
        k = min(max(min(needed, 2 * k), k + 1), table.h.shape[1])
    return passes


def _select_sorted(world, agents, p, table, k):
    """Arena sides and the k candidates of smallest h per agent, sorted by normal angle.

    ``p (b, 2)`` are the positions of ``agents``. The angle order makes the output
    counter-clockwise, and it keeps the masks of :func:`_intersect_halfplanes` regular
    (``np.where`` on a shuffled mask is several times slower).

    Returns frames (b, C, 5) (normal, offset and direction ``(n_x, n_y, offset, -n_y, n_x)``;
    zero normal and direction and offset 1 for unusable rows), offsets (b, C) (m, a view of
    the frames' column 2, local to each agent), source ids (b, C) (-1 arena) and bound (b,),
    the (k+1)-th smallest h (``inf`` if none is left); ``C = 4 + k``.
    """
    b, width = table.h.shape
    ids = _NO_IDS if table.ids is None else table.ids
    arena_h = world.arena_h if b == len(world.p) else world.arena_h[agents]
    frames, sources, bound, unique = _selected_frames(
        world.sites, p, table.h, table.dist, ids, k, arena_h, _ARENA_FRAMES
    )
    if unique:
        return frames, frames[..., 2], sources, bound
    # ties: numpy's selection and sort orders, which fix the order of the tied rows
    if k >= width:
        columns = _all_columns(b, width)
    else:
        columns = np.argpartition(table.h, k, axis=1)[:, : k + 1]
    frames, sources, angles, bound = _frame_rows(
        world.sites, p, table.h, table.dist, _NO_IDS if table.ids is None else table.ids,
        columns, min(k, width), world.arena_h if b == len(world.p) else world.arena_h[agents],
        _ARENA_FRAMES,
    )  # fmt: skip
    order = np.argsort(angles, axis=1)
    order += _row_starts(b, frames.shape[1])
    frames = frames.reshape(-1, 5).take(order, axis=0)
    return frames, frames[..., 2], sources.take(order), bound


_NO_IDS = np.zeros((0, 0), dtype=np.intp)  # a table whose column j is site j


@njit(cache=True, error_model="numpy")
def _selected_frames(
    sites, p, h, dist, ids, k, arena_h, arena_frames
):  # pragma: no cover - compiled; tested against the numpy selection
    """:func:`_select_sorted` in one pass where its result does not depend on how ties are
    broken: frames (b, 4 + k, 5), sources (b, 4 + k), bound (b,) and ``unique``.

    Per row the ``k + 1`` smallest h are kept in a sorted buffer (the ``k`` selected, then the
    bound), and the arena rows and the selected frames (:func:`_frame_rows`' arithmetic) are
    sorted by normal angle. Unusable rows (h = inf: zero normal and direction, offset 1) never
    bound a cell nor become an edge (:func:`_intersect_halfplanes`), so which of them are
    selected and where they sort is immaterial. ``unique`` is False, and the result not to be
    used, when a finite h ties at the selection boundary or two usable rows share an angle
    (then numpy's partition and sort orders decide the cell's rows).
    """
    b, width = h.shape
    k = min(k, width)
    keep = min(k + 1, width)
    arena = arena_frames.shape[0]
    c = arena + k
    frames = np.empty((b, c, 5))
    sources = np.empty((b, c), dtype=np.intp)
    bound = np.full(b, np.inf)
    values, chosen = np.empty(keep), np.empty(keep, dtype=np.int64)
    raw, raw_sources = np.empty((c, 5)), np.empty(c, dtype=np.intp)
    angles, usable, order = np.empty(c), np.empty(c, dtype=np.bool_), np.empty(c, dtype=np.int64)
    for i in range(b):
        filled = 0
        for column in range(width):
            value = h[i, column]
            if value != value:
                return frames, sources, bound, False
            if filled < keep:
                j = filled
                filled += 1
            elif value < values[keep - 1]:
                j = keep - 1
            else:
                continue
            while j > 0 and values[j - 1] > value:
                values[j], chosen[j] = values[j - 1], chosen[j - 1]
                j -= 1
            values[j], chosen[j] = value, column
        if keep > k:
            if k > 0 and values[k - 1] == values[k] and values[k] < np.inf:
                return frames, sources, bound, False
            bound[i] = values[k]
        for row in range(arena):
            for col in range(5):
                raw[row, col] = arena_frames[row, col]
            raw[row, 2] = arena_h[i, row]
            raw_sources[row], usable[row] = -1, True
        px, py = p[i, 0], p[i, 1]
        for j in range(k):
            column = chosen[j]
            site = column if ids.shape[0] == 0 else ids[i, column]
            d, offset = dist[i, column], h[i, column]
            n_x, n_y = (sites[site, 0] - px) / d, (sites[site, 1] - py) / d
            row = arena + j
            raw[row, 0] = _fma(n_y, 0.0, _fma(n_x, 1.0, 0.0))
            raw[row, 1] = _fma(n_y, 1.0, _fma(n_x, 0.0, 0.0))
            raw[row, 2] = offset if offset < np.inf else 1.0
            raw[row, 3] = _fma(n_y, -1.0, _fma(n_x, 0.0, 0.0))
            raw[row, 4] = _fma(n_y, 0.0, _fma(n_x, 1.0, 0.0))
            raw_sources[row], usable[row] = site, offset < np.inf
        for row in range(c):  # insertion sort by angle
            angle = math.atan2(raw[row, 1], raw[row, 0])
            angles[row] = angle
            j = row
            while j > 0 and angles[order[j - 1]] > angle:
                order[j] = order[j - 1]
                j -= 1
            order[j] = row
        tied = 0  # usable rows in the current run of equal angles
        for q in range(c):
            if q == 0 or angles[order[q]] != angles[order[q - 1]]:
                tied = 0
            tied += usable[order[q]]
            if tied > 1:
                return frames, sources, bound, False
            for col in range(5):
                frames[i, q, col] = raw[order[q], col]
            sources[i, q] = raw_sources[order[q]]
    return frames, sources, bound, True


@functools.lru_cache(maxsize=16)
def _all_columns(rows, width):
    """Read-only ``(rows, width)`` column indices ``0..width-1`` of every row."""
    columns = np.ascontiguousarray(np.broadcast_to(np.arange(width), (rows, width)))
    columns.flags.writeable = False
    return columns


@njit(cache=True, error_model="numpy")
def _frame_rows(
    sites, p, h, dist, ids, columns, k, arena_h, arena_frames
):  # pragma: no cover - compiled; tested against the numpy formulation
    """The unsorted frames (b, 4 + k, 5), sources (b, 4 + k), normal angles (b, 4 + k) and
    bound (b,) of :func:`_select_sorted`: the arena rows, then the table columns
    ``columns[:, :k]`` of each row (``columns[:, k]``, if present, gives the bound; else it is
    inf). ``ids`` (b, M) are the table's site ids, or empty when column j is site j.

    The normal's frame ``(n_x, n_y, 0, -n_y, n_x)`` is formed as numpy's ``matmul`` with
    ``_NORMAL_AND_DIRECTION`` forms it (fused multiply-adds from +0: the signs of zeros,
    which the angle sort sees, are the same).
    """
    b = columns.shape[0]
    c = arena_frames.shape[0] + k
    frames, angles = np.empty((b, c, 5)), np.empty((b, c))
    sources = np.empty((b, c), dtype=np.intp)
    bound = np.full(b, np.inf)
    for i in range(b):
        for row in range(arena_frames.shape[0]):
            for col in range(5):
                frames[i, row, col] = arena_frames[row, col]
            frames[i, row, 2] = arena_h[i, row]
            sources[i, row] = -1
            angles[i, row] = math.atan2(frames[i, row, 1], frames[i, row, 0])
        px, py = p[i, 0], p[i, 1]
        for j in range(k):
            column = columns[i, j]
            site = column if ids.shape[0] == 0 else ids[i, column]
            d, offset = dist[i, column], h[i, column]
            n_x, n_y = (sites[site, 0] - px) / d, (sites[site, 1] - py) / d
            row = arena_frames.shape[0] + j
            frames[i, row, 0] = _fma(n_y, 0.0, _fma(n_x, 1.0, 0.0))
            frames[i, row, 1] = _fma(n_y, 1.0, _fma(n_x, 0.0, 0.0))
            frames[i, row, 2] = offset if offset < np.inf else 1.0
            frames[i, row, 3] = _fma(n_y, -1.0, _fma(n_x, 0.0, 0.0))
            frames[i, row, 4] = _fma(n_y, 0.0, _fma(n_x, 1.0, 0.0))
            sources[i, row] = site
            angles[i, row] = math.atan2(frames[i, row, 1], frames[i, row, 0])
        if columns.shape[1] > k:
            bound[i] = h[i, columns[i, k]]
    return frames, sources, angles, bound


def _intersect_halfplanes(frames, offsets, edge_tolerance):
    """Batched intersection of half-planes ``normal . x <= offset`` that all contain x = 0.

    Each line ``k`` is walked counter-clockwise, ``x(t) = f_k + t dir_k`` from its foot
    ``f_k = offset_k normal_k`` with ``dir_k = (-n_y, n_x)``; every other row ``l`` bounds t by
    ``t (n_l . dir_k) <= offset_l - n_l . f_k``. A parallel row with a smaller offset (or an
    identical earlier row) shadows line ``k``. Line ``k`` is an edge when its interval is longer
    than ``edge_tolerance``; the edge starts at the lower end of the interval. One compiled pass
    (:func:`_intersect_kernel`; its numpy formulation is the reference in the tests).

    Parameters
    ----------
    frames : (b, C, 5) unit normals, offsets and directions ``(n_x, n_y, offset, -n_y, n_x)``;
        zero normal and direction if unusable.
    offsets : (b, C) offsets >= 0 (m), the frames' column 2.
    edge_tolerance : shortest edge kept (m).

    Returns
    -------
    active : (b, C) bool, the rows that support an edge.
    lower : (b, C) start of each active row's edge along its direction (m); any value where
        the row is inactive.
    rho : (b,) distance from x = 0 to the farthest vertex (m).
    """
    edge_tolerance = float(edge_tolerance)
    return _intersect_kernel(
        frames, offsets, edge_tolerance, 1e-3 * edge_tolerance, _PARALLEL_TOLERANCE
    )


@intrinsic
def _fma(typingctx, a, b, c):  # pragma: no cover - compiled
    """``a * b + c`` rounded once (LLVM's fma), in compiled code."""
    signature = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, sig, args):
        return builder.fma(*args)

    return signature, codegen


@njit(cache=True, error_model="numpy")  # x / 0 is inf or NaN, as in numpy
def _intersect_kernel(
    frames, offsets, edge_tolerance, tie, parallel
):  # pragma: no cover - compiled; tested against the numpy formulation
    """:func:`_intersect_halfplanes` entry by entry, in the numpy formulation's operations.

    The pair products ``n_l . f_k - offset_l`` and ``n_l . dir_k`` are formed as numpy's
    ``matmul`` forms them here (OpenBLAS: fused multiply-adds from +0), so the cells
    are the same to the last bit. ``tie`` is the parallel-shadow tie, ``parallel`` the |sin|
    below which two lines are parallel; the max/min over the bounding rows keep a NaN, as
    numpy's reductions do.
    """
    b, c = offsets.shape
    active = np.empty((b, c), dtype=np.bool_)
    lower = np.empty((b, c))
    rho = np.empty(b)
    for i in range(b):
        rho_squared = 0.0
        for k in range(c):
            foot_x = frames[i, k, 0] * offsets[i, k]
            foot_y = frames[i, k, 1] * offsets[i, k]
            dir_x, dir_y = frames[i, k, 3], frames[i, k, 4]
            upper_end, lower_end, shadowed = -np.inf, np.inf, False
            for row in range(c):
                n_x, n_y = frames[i, row, 0], frames[i, row, 1]
                overshoot = _fma(frames[i, row, 2], -1.0, _fma(n_y, foot_y, _fma(n_x, foot_x, 0.0)))
                slope = _fma(n_y, dir_y, _fma(n_x, dir_x, 0.0))
                backwards = overshoot / slope  # -t at which line k crosses the row
                if slope > parallel:
                    if backwards > upper_end or backwards != backwards:  # NaN stays
                        upper_end = backwards
                elif slope < -parallel:
                    if backwards < lower_end or backwards != backwards:
                        lower_end = backwards
                if abs(slope) <= parallel and overshoot > (-tie if row < k else tie):
                    shadowed = True
            interval = lower_end - upper_end  # upper - lower
            on = interval > edge_tolerance and interval < np.inf and not shadowed
            active[i, k] = on
            lower[i, k] = -lower_end
            if on:
                value = offsets[i, k] * offsets[i, k] + lower_end * lower_end
                if value > rho_squared or value != value:
                    rho_squared = value
        rho[i] = math.sqrt(rho_squared)
    return active, lower, rho


def _emit(agents, p, frames, offsets, ids, active, lower, certified, views=(0, 0)):
    """Flatten the edges of the certified agents into a :class:`_Pass`, global coordinates.

    ``p (b, 2)`` are the positions of ``agents``. The active rows' vertices and right-hand
    sides are formed in one compiled pass (:func:`_emit_kernel`); ``offsets`` is the frames'
    column 2; ``views`` as in :func:`_certified_cells`.
    """
    corners, normals, rhs, sources, owners, starts, ends = _emit_kernel(
        frames, lower, p, ids, active, certified, agents, *views
    )
    return _Pass(owners.tolist(), starts.tolist(), ends.tolist(), corners, normals, rhs, sources)


@njit(cache=True)
def _emit_kernel(
    frames, lower, p, ids, active, certified, agents, view_m, view_n
):  # pragma: no cover - compiled; tested against the numpy formulation
    """Vertices ``f + lower dir + p`` (r, 2), normals (r, 2), ``b = offset + n . p`` (r,) and
    sources (r,) of the active rows of the certified agents, agent by agent, and those agents
    with the start and end of their rows (each (c,)). With ``view_n > 0`` a source
    ``s >= view_m`` becomes ``view_m + (s - view_m) % view_n``."""
    b, c = active.shape
    count, listed = 0, 0
    for i in range(b):
        if certified[i]:
            listed += 1
            for k in range(c):
                count += active[i, k]
    corners, normals, rhs = np.empty((count, 2)), np.empty((count, 2)), np.empty(count)
    sources = np.empty(count, dtype=ids.dtype)
    owners = np.empty(listed, dtype=np.int64)
    starts, ends = np.empty(listed, dtype=np.int64), np.empty(listed, dtype=np.int64)
    row, cell = 0, 0
    for i in range(b):
        if not certified[i]:
            continue
        owners[cell], starts[cell] = agents[i], row
        px, py = p[i, 0], p[i, 1]
        for k in range(c):
            if active[i, k]:
                n_x, n_y, offset = frames[i, k, 0], frames[i, k, 1], frames[i, k, 2]
                corners[row, 0] = (n_x * offset + lower[i, k] * frames[i, k, 3]) + px
                corners[row, 1] = (n_y * offset + lower[i, k] * frames[i, k, 4]) + py
                normals[row, 0], normals[row, 1] = n_x, n_y
                rhs[row] = offset + (px * n_x + py * n_y)
                source = ids[i, k]
                if view_n > 0 and source >= view_m:
                    source = view_m + (source - view_m) % view_n
                sources[row] = source
                row += 1
        ends[cell] = row
        cell += 1
    return corners, normals, rhs, sources, owners, starts, ends


def _assemble(n, passes, empty):
    """Build the public CellSet from the certified passes (fewer than 3 edges: empty)."""
    vertices, halfplanes, sources = [None] * n, [None] * n, [None] * n
    filled = 0
    for result in passes:
        corners, normals, rhs, origins = result.vertices, result.normals, result.b, result.sources
        for agent, start, end in zip(result.agents, result.starts, result.ends, strict=True):
            if end - start >= 3:
                vertices[agent] = corners[start:end]
                halfplanes[agent] = (normals[start:end], rhs[start:end])
                sources[agent] = origins[start:end]
                filled += 1
    listed = sum(len(result.agents) for result in passes)
    flat = _flat_vertices(passes) if 0 < filled == listed else None
    if filled < n:
        empty = empty.copy()
        for i, cell in enumerate(vertices):
            if cell is None:
                empty[i] = True
                vertices[i] = np.zeros((0, 2))
                halfplanes[i] = (np.zeros((0, 2)), np.zeros(0))
                sources[i] = np.zeros(0, dtype=np.intp)
    return CellSet(vertices, halfplanes, sources, empty, flat)


def _flat_vertices(passes):
    """:class:`FlatVertices` of the passes, whose cells all have at least 3 vertices."""
    if len(passes) == 1:
        result = passes[0]
        return FlatVertices(result.vertices, result.starts, result.ends, result.agents)
    starts, ends, owners, shift = [], [], [], 0
    for result in passes:
        starts += [start + shift for start in result.starts]
        ends += [end + shift for end in result.ends]
        owners += result.agents
        shift += len(result.vertices)
    stacked = np.concatenate([result.vertices for result in passes])
    return FlatVertices(stacked, starts, ends, owners)
