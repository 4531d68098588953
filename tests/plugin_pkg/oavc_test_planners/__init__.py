"""Two plug-in planners for oavc's tests, registered through the ``oavc.planners`` entry points.

- ``greedy_oavc``: builds the Obstacle-Aware Voronoi Cells like the paper's planner but, instead of
  the density centroid, goes straight to the point of its cell closest to the density mean.
- ``failing_planner``: plans like ``oavc`` for a few ticks, then raises on purpose (to test that a
  failing run is recorded as an error and a batch goes on).

Three more stand for failures a worker process cannot report, at the first planner tick of a run
(so in the middle of the run, after the world is built). They kill or block the process they run
in: use them only in batches whose runs go to worker processes (``--workers 2`` or more, or
``--run-timeout``), never with ``oavc run``.

- ``dies_once``: SIGKILLs its own process (as the kernel's out-of-memory killer would), once per
  marker file: the file named by the environment variable ``OAVC_TEST_DIE_ONCE_MARKER`` is
  created (exclusively) just before; when it exists already, the planner plans like ``oavc``.
- ``always_dies``: SIGKILLs its own process every time.
- ``hangs``: blocks forever (a hung run).
"""

from __future__ import annotations

import os
import signal
import threading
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
class LikeOAVC:
    """Plans like ``oavc``; subclasses do something else first, in :meth:`before`."""

    name: str = "like_oavc"
    obstacle_safe: bool = True
    ticks: int = 0
    inner: CentroidPlanner = field(
        default_factory=lambda: CentroidPlanner(name="oavc", kind="oavc", obstacle_safe=True)
    )

    def plan(self, snapshot: PlannerInput) -> PlannerOutput:
        self.ticks += 1
        self.before()
        return self.inner.plan(snapshot)

    def before(self) -> None:
        """Called at every tick (``self.ticks`` counts them from 1) before planning."""


@dataclass
class FailingPlanner(LikeOAVC):
    """Plans like ``oavc`` for ``FAIL_AFTER_TICKS`` ticks, then raises ``RuntimeError``."""

    name: str = "failing_planner"

    def before(self) -> None:
        if self.ticks > FAIL_AFTER_TICKS:
            raise RuntimeError(f"failing_planner fails on purpose at tick {self.ticks}")


def make_greedy_planner() -> GreedyOAVCPlanner:
    return GreedyOAVCPlanner()


def make_failing_planner() -> FailingPlanner:
    return FailingPlanner()


DIE_ONCE_MARKER = "OAVC_TEST_DIE_ONCE_MARKER"


def _first_to_claim(marker: str | None) -> bool:
    """True for the one caller that creates the marker file (never without a marker)."""
    if not marker:
        return False
    try:
        os.close(os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644))
    except FileExistsError:
        return False
    return True


@dataclass
class MisbehavingPlanner(LikeOAVC):
    """Plans like ``oavc``, except at its first tick: ``"die_once"``, ``"die"`` or ``"hang"``."""

    mode: str = ""

    def before(self) -> None:
        if self.ticks == 1:
            misbehave(self.mode, os.environ.get(DIE_ONCE_MARKER))


def misbehave(mode: str, marker: str | None = None) -> None:
    """Do to the calling process what ``mode`` says: ``"die"``, ``"die_once"``, ``"hang"``.

    Any other mode does nothing. ``"die_once"`` dies only for the caller that creates ``marker``.
    """
    if mode == "die" or (mode == "die_once" and _first_to_claim(marker)):
        os.kill(os.getpid(), signal.SIGKILL)
    if mode == "hang":
        threading.Event().wait()


def pool_task(task: tuple[str, str | None, object]) -> object:
    """A task for the tests of ``oavc.pool``: ``(mode, marker, value)``; misbehave, return value.

    Mode ``"raise"`` raises ``ValueError`` instead of returning.
    """
    mode, marker, value = task
    misbehave(mode, marker)
    if mode == "raise":
        raise ValueError(f"task {value!r} raises on purpose")
    return value


def make_dies_once_planner() -> MisbehavingPlanner:
    return MisbehavingPlanner(name="dies_once", mode="die_once")


def make_always_dies_planner() -> MisbehavingPlanner:
    return MisbehavingPlanner(name="always_dies", mode="die")


def make_hangs_planner() -> MisbehavingPlanner:
    return MisbehavingPlanner(name="hangs", mode="hang")
