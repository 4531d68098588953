"""The Planner protocol: from a snapshot of the world to a safe cell and a waypoint per agent.

A planner sees what a tick hands it (agent positions, the obstacles, the arena, a per-agent target
density) and returns, for every agent, its cell (vertices and half-planes), the density centroid of
the cell and a waypoint inside the cell. Planners are pure: no physics, no recording.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from oavc.density import flat_mass_centroids, gaussian_mass_centroids
from oavc.geometry import CellSet, ObstacleSet, Workspace, compute_cells, compute_view_cells


def merge_outputs(previous: PlannerOutput, agents, update: PlannerOutput) -> PlannerOutput:
    """``previous`` (all n agents) with the entries of ``agents`` replaced by ``update``'s.

    Parameters
    ----------
    previous : PlannerOutput
        Output for all n agents.
    agents : sequence of int
        The agents ``update`` lists, in its order.
    update : PlannerOutput
        Output for ``agents`` only.
    """
    cells = previous.cells
    vertices, halfplanes, sources = (
        list(cells.vertices),
        list(cells.halfplanes),
        list(cells.sources),
    )
    empty = cells.empty.copy()
    masses, centroids = previous.masses.copy(), previous.centroids.copy()
    waypoints = previous.waypoints.copy()
    for k, i in enumerate(agents):
        vertices[i] = update.cells.vertices[k]
        halfplanes[i] = update.cells.halfplanes[k]
        sources[i] = update.cells.sources[k]
        empty[i] = update.cells.empty[k]
        masses[i], centroids[i], waypoints[i] = (
            update.masses[k], update.centroids[k], update.waypoints[k],
        )  # fmt: skip
    return PlannerOutput(
        CellSet(vertices, halfplanes, sources, empty), masses, centroids, waypoints
    )


@dataclass(frozen=True)
class PlannerInput:
    """One tick's snapshot, as a planner sees it.

    Attributes
    ----------
    positions : np.ndarray
        Agent positions, m, shape (n, 2).
    obstacles : np.ndarray
        Circular obstacles, rows (x, y, R), m, shape (m, 3).
    bounds : tuple[float, float, float, float]
        Arena (xmin, ymin, xmax, ymax), m.
    means : np.ndarray
        Per-agent target density mean, m, shape (n, 2).
    covariances : np.ndarray
        Per-agent target density covariance, m^2, shape (n, 2, 2).
    agent_radius : float | np.ndarray
        Safety radius r_s the cells are built with (drone radius plus margins), m; for drones
        of different sizes one per agent, shape (n,) (:func:`oavc.geometry.compute_cells`).
    sensing_radius : float | None
        Local sensing range, m; None for global knowledge.
    neighbour_radius : float | np.ndarray | None
        Shift of the agent bisectors, m (>= ``agent_radius``, which then shifts only the arena
        and the obstacles), or one per agent, shape (n,): the bisector of i and j then lies
        ``(r_a,i + r_a,j) / 2`` inside the midpoint; None: ``agent_radius``.
    agents : np.ndarray | None
        The agents to plan for at this tick (strictly increasing indices, shape (k,)); None:
        all. The output then lists these agents only, in this order.
    views : np.ndarray | None
        Per-agent views, m, shape (n, n, 2): ``views[i]`` is what agent i knows of everyone
        (row i its own estimate, the others its neighbours' last broadcasts); agent i's cell
        is built from ``views[i]`` alone. None: every agent sees ``positions``. A neighbour
        nearer than ``2 neighbour_radius`` in a view (the margin's premise broken) does not empty
        the cell: the agent yields to it (``compute_cells(..., yield_to_neighbours=True)``).
    view_shift : np.ndarray | None
        With ``views``: extra bisector shift per view, m, shape (n, n) (``view_shift[i, k]``
        moves agent i's bisector with k towards i; ``compute_view_cells``). The loop sets it
        for information older than the margin's age bound (``[safety] stale = "grow"``): a cell
        planner that builds buffered cells must apply it to keep the safety argument.
    velocities : np.ndarray | None
        Agent velocity estimates (each agent's own), m/s, shape (n, 2); None when not known
        (the loop gives them; the cell planners do not use them, the ``learned`` one does).
    """

    positions: np.ndarray
    obstacles: np.ndarray
    bounds: tuple[float, float, float, float]
    means: np.ndarray
    covariances: np.ndarray
    agent_radius: float | np.ndarray
    sensing_radius: float | None = None
    neighbour_radius: float | np.ndarray | None = None
    agents: np.ndarray | None = None
    views: np.ndarray | None = None
    view_shift: np.ndarray | None = None
    velocities: np.ndarray | None = None


@dataclass(frozen=True)
class PlannerOutput:
    """What a planner returns for all agents of one tick.

    Attributes
    ----------
    cells : CellSet
        Per-agent cell vertices (counter-clockwise) and half-planes ``A q <= b``.
    masses : np.ndarray
        Density mass of each cell, shape (n,).
    centroids : np.ndarray
        Density centroid of each cell, m, shape (n, 2); for an empty cell, the agent's position.
    waypoints : np.ndarray
        Where each agent should go, inside its cell, m, shape (n, 2); for an empty cell, the agent's
        position (the controller then holds or brakes).
    """

    cells: CellSet
    masses: np.ndarray
    centroids: np.ndarray
    waypoints: np.ndarray


@runtime_checkable
class Planner(Protocol):
    """A cell planner. ``obstacle_safe`` says whether its cells promise obstacle clearance."""

    name: str
    obstacle_safe: bool

    def plan(self, snapshot: PlannerInput) -> PlannerOutput:
        """Cells, centroids and waypoints for every agent of ``snapshot``."""
        ...


@dataclass(frozen=True)
class CentroidPlanner:
    """Move-to-centroid on cells of one geometry kind (the paper's Algorithm 1, steps 1 and 3).

    Parameters
    ----------
    name : str
        Registry name.
    kind : str
        Cell kind passed to :func:`oavc.geometry.compute_cells`.
    obstacle_safe : bool
        True when the cells never meet an inflated obstacle (only ``"oavc"``).
    """

    name: str
    kind: str
    obstacle_safe: bool
    _obstacle_cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)
    # the view cells' large tables, kept across ticks (compute_view_cells)
    _workspace: Workspace = field(default_factory=Workspace, init=False, repr=False, compare=False)

    def plan(self, snapshot: PlannerInput) -> PlannerOutput:
        obstacles = self._obstacle_set(snapshot.obstacles)
        arguments = dict(
            kind=self.kind,
            agent_radius=snapshot.agent_radius,
            sensing_radius=snapshot.sensing_radius,
            neighbour_radius=snapshot.neighbour_radius,
        )
        agents = snapshot.agents
        positions = np.asarray(snapshot.positions, dtype=float)
        means, covariances = snapshot.means, snapshot.covariances
        if agents is not None:
            agents = np.asarray(agents, dtype=np.intp)
            positions, means, covariances = positions[agents], means[agents], covariances[agents]
        if snapshot.views is None:  # one view for everyone: all cells in one batched pass
            cells = compute_cells(
                snapshot.positions, obstacles, snapshot.bounds, agents=agents, **arguments
            )
        else:  # each agent's cell from its own view (one batched pass); too-near neighbours
            # are yielded to
            cells = compute_view_cells(
                snapshot.views,
                obstacles,
                snapshot.bounds,
                agents=agents,
                yield_to_neighbours=True,
                view_shift=snapshot.view_shift,
                workspace=self._workspace,
                **arguments,
            )
        if cells.flat is not None:  # the same cells, already stacked
            masses, centroids = flat_mass_centroids(
                cells.flat, len(cells.vertices), means, covariances
            )
        else:
            masses, centroids = gaussian_mass_centroids(cells.vertices, means, covariances)
        # The density centroid of a convex cell lies in the cell (convexity; oavc.density moves
        # it onto the cell if rounding put it outside), so it is the waypoint. An agent without
        # a cell is given its own position: the controller then holds or brakes.
        centroids = np.where(cells.empty[:, None], positions, centroids)
        return PlannerOutput(cells=cells, masses=masses, centroids=centroids, waypoints=centroids)

    def _obstacle_set(self, obstacles):
        """The validated :class:`ObstacleSet` of ``obstacles``, reused while their values repeat.

        Obstacles are static in a run, so the set is built once; the cache key is the array's
        shape and bytes, so an obstacle array changed in place is never served stale.
        """
        if not (isinstance(obstacles, np.ndarray) and obstacles.dtype == np.float64):
            return obstacles
        key = (obstacles.shape, obstacles.tobytes())
        cached = self._obstacle_cache.get("last")
        if cached is None or cached[0] != key:
            cached = (key, ObstacleSet(obstacles))
            self._obstacle_cache["last"] = cached
        return cached[1]
