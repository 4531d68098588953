"""Two plug-in planners for oavc's tests, registered through the ``oavc.planners`` entry points.

- ``greedy_oavc``: builds the Obstacle-Aware Voronoi Cells like the paper's planner but, instead of
  the density centroid, goes straight to the point of its cell closest to the density mean.
- ``failing_planner``: plans like ``oavc`` for a few ticks, then raises on purpose (to test that a
  failing run is recorded as an error and a batch goes on).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from oavc.density import gaussian_mass_centroids
from oavc.geometry import compute_cells
from oavc.planners.base import CentroidPlanner, PlannerInput, PlannerOutput

FAIL_AFTER_TICKS = 5


def closest_point_in_polygon(point: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Point of the convex polygon ``vertices`` (counter-clockwise, (k, 2), m) nearest ``point``."""
    point = np.asarray(point, dtype=float)
    start = np.asarray(vertices, dtype=float)
    end = np.roll(start, -1, axis=0)
    edge = end - start
    cross = edge[:, 0] * (point[1] - start[:, 1]) - edge[:, 1] * (point[0] - start[:, 0])
    if np.all(cross >= 0.0):
        return point
    length2 = np.maximum(np.einsum("kd,kd->k", edge, edge), 1e-300)
    s = np.clip(np.einsum("kd,kd->k", point - start, edge) / length2, 0.0, 1.0)
    nearest = start + s[:, None] * edge
    return nearest[np.argmin(np.linalg.norm(nearest - point, axis=1))]


@dataclass(frozen=True)
class GreedyOAVCPlanner:
    """OAVC cells; waypoint = cell point nearest the density mean."""

    name: str = "greedy_oavc"
    obstacle_safe: bool = True

    def plan(self, snapshot: PlannerInput) -> PlannerOutput:
        cells = compute_cells(
            snapshot.positions,
            snapshot.obstacles,
            snapshot.bounds,
            kind="oavc",
            agent_radius=snapshot.agent_radius,
            sensing_radius=snapshot.sensing_radius,
        )
        masses, centroids = gaussian_mass_centroids(
            cells.vertices, snapshot.means, snapshot.covariances
        )
        positions = np.asarray(snapshot.positions, dtype=float)
        waypoints = positions.copy()
        for i, vertices in enumerate(cells.vertices):
            if not cells.empty[i]:
                waypoints[i] = closest_point_in_polygon(snapshot.means[i], vertices)
        centroids = np.where(np.isfinite(centroids), centroids, positions)
        return PlannerOutput(cells=cells, masses=masses, centroids=centroids, waypoints=waypoints)


@dataclass
class FailingPlanner:
    """Plans like ``oavc`` for ``FAIL_AFTER_TICKS`` ticks, then raises ``RuntimeError``."""

    name: str = "failing_planner"
    obstacle_safe: bool = True
    ticks: int = 0
    inner: CentroidPlanner = field(
        default_factory=lambda: CentroidPlanner(name="oavc", kind="oavc", obstacle_safe=True)
    )

    def plan(self, snapshot: PlannerInput) -> PlannerOutput:
        self.ticks += 1
        if self.ticks > FAIL_AFTER_TICKS:
            raise RuntimeError(f"failing_planner fails on purpose at tick {self.ticks}")
        return self.inner.plan(snapshot)


def make_greedy_planner() -> GreedyOAVCPlanner:
    return GreedyOAVCPlanner()


def make_failing_planner() -> FailingPlanner:
    return FailingPlanner()
