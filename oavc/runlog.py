"""What a run measures, accumulated tick by tick (the loop's bookkeeping, kept out of the loop).

Contact events: a drone starting to touch one thing (an obstacle, another drone, the floor) after at
least ``CONTACT_SEPARATION`` s apart from it. A drone scraping along a pillar is one event, not one
per geom pair per step; the first ``MAX_CONTACT_EVENTS`` events are kept in full.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from oavc.metrics import StepFigures
from oavc.planners.base import PlannerOutput
from oavc.summary import ContactEvent

CONTACT_SEPARATION = 0.1  # s apart before touching the same thing again is a new contact event
MAX_CONTACT_EVENTS = 1000  # events listed in summary.json (all are counted)


@dataclass(frozen=True)
class CellSnapshot:
    """The cells of one planner tick, kept for Fig. 3 and the batch's mean cell area.

    Attributes
    ----------
    time : float
        Planner tick time, s.
    positions : np.ndarray
        Agent positions the cells were built from, m, shape (n, 2).
    target : np.ndarray
        True target position, m, shape (2,).
    estimate : np.ndarray
        Estimated target position, m, shape (2,).
    cells : list of np.ndarray
        Counter-clockwise cell vertices per agent, m, each (k, 2) ((0, 2) when empty).
    centroids : np.ndarray
        Density centroid per cell, m, shape (n, 2).
    """

    time: float
    positions: np.ndarray
    target: np.ndarray
    estimate: np.ndarray
    cells: list[np.ndarray]
    centroids: np.ndarray


class RunLog:
    """What a run measured: per-step figures, contact events, MPC counts, H, samples, snapshots."""

    def __init__(self, n_steps: int):
        self.track = np.empty(n_steps)
        self.n_logged = 0
        self.min_obstacle_clearance = float("inf")
        self.min_agent_clearance = float("inf")
        self.max_excursion = 0.0
        self.cell_exits = 0
        self.cell_overlaps = 0  # overlapping cell pairs, summed over planner ticks
        self.last_cell_overlaps = 0  # overlapping pairs at the latest planner tick
        self.fallbacks = 0
        self.solves = 0
        self.halfplane_overflows = 0
        self.last_obstacle_clearance = float("inf")
        self.last_agent_clearance = float("inf")
        self.last_solve_time = 0.0
        self.n_contacts = 0
        self.contacts_by_kind: dict[str, int] = {}
        self.contact_events: list[ContactEvent] = []
        self._last_touch: dict[tuple, float] = {}
        self.cost_times: list[float] = []
        self.cost_values: list[float] = []
        self.snapshots: list[CellSnapshot] = []
        self.samples_t: list[float] = []
        self.samples_agents: list[np.ndarray] = []
        self.samples_target: list[np.ndarray] = []
        self.samples_estimate: list[np.ndarray] = []

    def step(self, k: int, figures: StepFigures) -> None:
        """Take physics step ``k``'s figures."""
        self.track[k] = figures.tracking_error
        self.last_obstacle_clearance = figures.obstacle_clearance
        self.last_agent_clearance = figures.agent_clearance
        self.n_logged = k + 1
        self.min_obstacle_clearance = min(self.min_obstacle_clearance, figures.obstacle_clearance)
        self.min_agent_clearance = min(self.min_agent_clearance, figures.agent_clearance)
        self.max_excursion = max(self.max_excursion, figures.max_excursion)

    def contacts(self, contacts) -> list[ContactEvent]:
        """Count contact events and return this step's new ones.

        An event is a drone starting to touch one thing (an obstacle, another drone, the floor)
        after at least ``CONTACT_SEPARATION`` s apart from it: a drone scraping along a pillar is one
        event, not one per geom pair per step.
        """
        onsets = []
        for c in contacts:
            key = (c.kind, c.drones, c.obstacle)
            last = self._last_touch.get(key)
            self._last_touch[key] = c.time
            if last is not None and c.time - last <= CONTACT_SEPARATION:
                continue
            self.n_contacts += 1
            self.contacts_by_kind[c.kind] = self.contacts_by_kind.get(c.kind, 0) + 1
            event = ContactEvent(
                time=float(c.time),
                kind=c.kind,
                geom1=c.geom1,
                geom2=c.geom2,
                drones=tuple(c.drones),
                obstacle=c.obstacle,
                position=tuple(float(v) for v in c.position),
                penetration=float(c.penetration),
            )
            if len(self.contact_events) < MAX_CONTACT_EVENTS:
                self.contact_events.append(event)
            onsets.append(event)
        return onsets

    def mpc(self, mpc_step) -> None:
        """Count one MPC call's solves and fallbacks."""
        self.last_solve_time = float(mpc_step.solve_time)
        self.fallbacks += int(mpc_step.fallbacks)
        self.solves += int(np.size(mpc_step.ok))

    def cost(self, t: float, value: float) -> None:
        self.cost_times.append(t)
        self.cost_values.append(float(value))

    def sample(self, t, positions, target, estimate) -> None:
        self.samples_t.append(t)
        self.samples_agents.append(np.array(positions, dtype=float))
        self.samples_target.append(np.array(target, dtype=float))
        self.samples_estimate.append(np.array(estimate, dtype=float))

    def snapshot(self, t, positions, target, estimate, plan_out: PlannerOutput) -> None:
        self.snapshots.append(
            CellSnapshot(
                time=t,
                positions=positions.copy(),
                target=np.array(target, dtype=float),
                estimate=np.array(estimate, dtype=float),
                cells=[v.copy() for v in plan_out.cells.vertices],
                centroids=plan_out.centroids.copy(),
            )
        )

    def trajectory(self, n_agents: int) -> dict[str, np.ndarray]:
        """The sampled arrays of ``trajectory.npz`` (the world's arrays are added by the loop)."""
        return {
            "t": np.asarray(self.samples_t, dtype=float),
            "agents": np.asarray(self.samples_agents, dtype=float).reshape(-1, n_agents, 3),
            "target": np.asarray(self.samples_target, dtype=float).reshape(-1, 2),
            "estimate": np.asarray(self.samples_estimate, dtype=float).reshape(-1, 2),
            "cost_t": np.asarray(self.cost_times, dtype=float),
            "cost": np.asarray(self.cost_values, dtype=float),
            "tracking_error": self.track[: self.n_logged].copy(),
        }

    @property
    def mean_tracking_error(self) -> float | None:
        """Mean over the logged steps of the distance from the target to the nearest pursuer, m."""
        return float(np.mean(self.track[: self.n_logged])) if self.n_logged else None
