"""What one agent sees, as fixed-shape arrays, and how its action becomes a waypoint (pure).

One function, :func:`observe`, builds the observation for the learning environment
(:mod:`oavc.env.parallel`) and for the ``learned`` planner (:mod:`oavc.planners.learned`) from
the same two things: the planner's input of a tick (:class:`oavc.planners.base.PlannerInput`)
and the ``oavc`` planner's output for it (the cells, whose centroids are the paper's waypoints).
:func:`waypoints_from_actions` turns actions into waypoints projected into the cells. So a policy
trained in the environment meets exactly the same inputs when it flies as a planner.

Observation of agent i (every entry float32; positions relative to the agent's own estimate
unless said otherwise; K = ``max_halfplanes``, M = ``max_neighbours``):

================= ======= ================================================================
key               shape   meaning
================= ======= ================================================================
position          (2,)    own position estimate, world frame, m
velocity          (2,)    own velocity estimate, m/s (0 when the planner input has none)
cell_normals      (K, 2)  unit outward normals of the cell's edges, nearest edge first
cell_distances    (K,)    distance from the agent to each edge's line, ``b - A p``, m
cell_mask         (K,)    1 for a real edge, 0 for padding (an empty cell: all 0)
centroid          (2,)    the density centroid of the cell (the ``oavc`` waypoint), m
target_mean       (2,)    mean of the target density as the agent knows it, m
target_cov        (2, 2)  its covariance, m^2
neighbours        (M, 2)  neighbours within ``neighbour_range`` in the agent's own view,
                          nearest first, m
neighbour_mask    (M,)    1 for a neighbour, 0 for padding
================= ======= ================================================================

Padding rows are 0. A cell with more than K edges shows its K nearest (the projection still
uses the whole cell).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from oavc.env.projection import project_into_cell
from oavc.planners.base import PlannerInput, PlannerOutput

#: observation keys in their documented order
KEYS = (
    "position",
    "velocity",
    "cell_normals",
    "cell_distances",
    "cell_mask",
    "centroid",
    "target_mean",
    "target_cov",
    "neighbours",
    "neighbour_mask",
)


@dataclass(frozen=True)
class Interface:
    """The shapes of an agent's observation and the scale of its action.

    A policy file stores the interface it was trained with, so the planner observes as the
    environment did.

    Attributes
    ----------
    max_halfplanes : int
        K, cell edges observed.
    max_neighbours : int
        M, neighbours observed.
    neighbour_range : float
        Neighbours farther than this (in the agent's own view) are not observed, m.
    step : float
        Action scale, m: action a in [-1, 1]^2 names the point ``p + step a``.
    """

    max_halfplanes: int = 16
    max_neighbours: int = 6
    neighbour_range: float = 3.0
    step: float = 1.0

    def __post_init__(self):
        if not (isinstance(self.max_halfplanes, int) and 1 <= self.max_halfplanes <= 256):
            raise ValueError(
                f"max_halfplanes must be an integer in 1..256, got {self.max_halfplanes!r}"
            )
        if not (isinstance(self.max_neighbours, int) and 0 <= self.max_neighbours <= 256):
            raise ValueError(
                f"max_neighbours must be an integer in 0..256, got {self.max_neighbours!r}"
            )
        for name in ("neighbour_range", "step"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")

    def shapes(self) -> dict[str, tuple[int, ...]]:
        """Each observation key's shape."""
        K, M = self.max_halfplanes, self.max_neighbours
        return {
            "position": (2,),
            "velocity": (2,),
            "cell_normals": (K, 2),
            "cell_distances": (K,),
            "cell_mask": (K,),
            "centroid": (2,),
            "target_mean": (2,),
            "target_cov": (2, 2),
            "neighbours": (M, 2),
            "neighbour_mask": (M,),
        }

    def to_dict(self) -> dict:
        """The fields by name."""
        return asdict(self)


def listed(snapshot: PlannerInput) -> np.ndarray:
    """The agents a snapshot plans for (all of them when ``snapshot.agents`` is None)."""
    n = len(snapshot.positions)
    return np.arange(n) if snapshot.agents is None else np.asarray(snapshot.agents, dtype=np.intp)


def observe(
    snapshot: PlannerInput, out: PlannerOutput, interface: Interface
) -> dict[str, np.ndarray]:
    """The observations of the agents ``snapshot`` plans for, stacked.

    Parameters
    ----------
    snapshot : PlannerInput
        One tick's planner input.
    out : PlannerOutput
        The ``oavc`` planner's output for ``snapshot`` (one row per listed agent).
    interface : Interface
        Shapes.

    Returns
    -------
    dict of str to np.ndarray
        Every key of :data:`KEYS`, with a leading axis of the listed agents (float32).
    """
    agents = listed(snapshot)
    k = len(agents)
    shapes = interface.shapes()
    obs = {key: np.zeros((k, *shape), dtype=np.float64) for key, shape in shapes.items()}
    positions = np.asarray(snapshot.positions, dtype=float)
    own = positions[agents]
    obs["position"][:] = own
    if snapshot.velocities is not None:
        obs["velocity"][:] = np.asarray(snapshot.velocities, dtype=float)[agents]
    obs["target_mean"][:] = np.asarray(snapshot.means, dtype=float)[agents] - own
    obs["target_cov"][:] = np.asarray(snapshot.covariances, dtype=float)[agents]
    K, M = interface.max_halfplanes, interface.max_neighbours
    for row, i in enumerate(agents):
        p = own[row]
        if not out.cells.empty[row]:
            A, b = out.cells.halfplanes[row]
            distance = b - A @ p
            order = np.argsort(distance, kind="stable")[:K]
            r = len(order)
            obs["cell_normals"][row, :r] = A[order]
            obs["cell_distances"][row, :r] = distance[order]
            obs["cell_mask"][row, :r] = 1.0
            obs["centroid"][row] = out.centroids[row] - p
        if M:
            # neighbours the agent knows of: in its own view, within the observation's range
            # and its sensing range (the cells' rule for which agents count)
            reach = interface.neighbour_range
            if snapshot.sensing_radius is not None:
                reach = min(reach, float(snapshot.sensing_radius))
            view = positions if snapshot.views is None else np.asarray(snapshot.views[i], float)
            offset = np.delete(view, i, axis=0) - p
            distance = np.hypot(offset[:, 0], offset[:, 1])
            near = np.flatnonzero(distance <= reach)
            near = near[np.argsort(distance[near], kind="stable")][:M]
            obs["neighbours"][row, : len(near)] = offset[near]
            obs["neighbour_mask"][row, : len(near)] = 1.0
    return {key: value.astype(np.float32) for key, value in obs.items()}


def waypoints_from_actions(
    snapshot: PlannerInput, out: PlannerOutput, actions: np.ndarray, interface: Interface
) -> np.ndarray:
    """The waypoints the actions name, projected into the cells.

    Parameters
    ----------
    snapshot, out : PlannerInput, PlannerOutput
        As for :func:`observe`.
    actions : np.ndarray
        Shape (k, 2), one per listed agent; clipped to [-1, 1] (a non-finite entry counts as 0).
    interface : Interface
        ``step`` scales the actions.

    Returns
    -------
    np.ndarray
        Shape (k, 2), m: ``project_into_cell(p + step a)``; an agent with an empty cell is given
        its own position (the controller then holds or brakes).
    """
    agents = listed(snapshot)
    a = np.asarray(actions, dtype=float).reshape(len(agents), 2)
    a = np.clip(np.where(np.isfinite(a), a, 0.0), -1.0, 1.0)
    own = np.asarray(snapshot.positions, dtype=float)[agents]
    wanted = own + interface.step * a
    waypoints = own.copy()
    for row in range(len(agents)):
        if not out.cells.empty[row]:
            A, b = out.cells.halfplanes[row]
            waypoints[row] = project_into_cell(wanted[row], out.cells.vertices[row], A, b)
    return waypoints
