"""What a run reports: its status, its contact events, its safety margin and the run summary.

:class:`RunSummary` is ``summary.json``: :meth:`RunSummary.to_json` gives its keys, in the file's
order, with the values the file holds (non-finite floats are turned into ``null`` by the writer,
:func:`oavc.outputs.write_json`). The batch (:mod:`oavc.batch`) builds its result lines from it.
Plain data, no imports beyond the standard library, so reading a summary needs no simulator.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any


class RunStatus(StrEnum):
    """How a run ended (``summary.json`` ``status``; also the status of a batch result line)."""

    OK = "ok"
    COLLISION = "collision"
    ERROR = "error"
    INTERRUPTED = "interrupted"


@dataclass(frozen=True)
class ContactEvent:
    """A drone starting to touch one thing (see :mod:`oavc.runlog` for when an event begins).

    Attributes
    ----------
    time : float
        Simulation time of the onset, s.
    kind : str
        ``"drone-obstacle"``, ``"drone-drone"`` or ``"drone-floor"``.
    geom1, geom2 : str
        Names of the two MuJoCo geoms (drone geom first unless both are drones).
    drones : tuple of int
        Indices of the drones involved, sorted.
    obstacle : int or None
        Obstacle index for ``"drone-obstacle"``, else None.
    position : tuple of 3 float
        Contact point, world frame, m.
    penetration : float
        Penetration depth, m (>= 0).
    """

    time: float
    kind: str
    geom1: str
    geom2: str
    drones: tuple[int, ...]
    obstacle: int | None
    position: tuple[float, float, float]
    penetration: float

    def to_json(self) -> dict[str, Any]:
        """The event as it stands in ``summary.json`` ``contact_events``."""
        return {
            "time": self.time,
            "kind": self.kind,
            "geom1": self.geom1,
            "geom2": self.geom2,
            "drones": list(self.drones),
            "obstacle": self.obstacle,
            "position": list(self.position),
            "penetration": self.penetration,
        }


@dataclass(frozen=True)
class Margins:
    """The cell margin r_s = r + tracking + discretisation (DESIGN "From points to quadrotors").

    Attributes
    ----------
    radius : float
        Physical collision radius r of a drone, m.
    tracking : float
        Worst horizontal tracking error of the flight controller, m (measured, benchmarks/tracking.py).
    discretisation : float
        Bulge of a constant-acceleration arc beyond its chord, a_max dt^2 / 8, m.
    localization : float
        Bound on an agent's own horizontal position error (``[safety] margin = "derived"``;
        0 with perfect localization or the nominal margin), m. Shifts every boundary.
    communication : float
        Extra shift of the agent bisectors for delayed, lost or staggered neighbour information
        (:mod:`oavc.margin`; 0 with the ideal synchronous link or the nominal margin), m.
    wind : float
        Extra tracking error under the stated wind bound (:func:`oavc.margin.wind_term`; 0
        without wind or with the nominal margin), m. Shifts every boundary, like tracking.
    """

    radius: float
    tracking: float
    discretisation: float
    localization: float = 0.0
    communication: float = 0.0
    wind: float = 0.0

    @property
    def obstacle_total(self) -> float:
        """Shift of the arena sides and the obstacle boundaries, m (r_s + localization + wind)."""
        return self.radius + self.tracking + self.discretisation + self.localization + self.wind

    @property
    def total(self) -> float:
        """r_s, m: the shift of the agent bisectors (``obstacle_total + communication``).

        With both knowledge terms 0 it is today's ``r + tracking + discretisation`` bit for bit.
        """
        return self.obstacle_total + self.communication

    @property
    def allowance(self) -> float:
        """How far a true body centre may leave its cell before it counts as a cell exit, m."""
        return self.tracking + self.discretisation + self.localization + self.wind

    def to_json(self) -> dict[str, float]:
        """``summary.json`` ``safety_margin``: total, radius, tracking, discretisation,
        localization, communication, wind and obstacle_total (m)."""
        return {
            "total": self.total,
            "radius": self.radius,
            "tracking": self.tracking,
            "discretisation": self.discretisation,
            "localization": self.localization,
            "communication": self.communication,
            "wind": self.wind,
            "obstacle_total": self.obstacle_total,
        }


@dataclass(frozen=True)
class RunSummary:
    """A run's identity and evidence, the content of ``summary.json`` (keys in this order, but
    ``error`` last).

    Attributes
    ----------
    scenario : str
        Scenario name.
    seed : int
        Scenario seed.
    planner, controller : str
        Planner and controller names.
    duration : float
        Simulated time flown, s (shorter than asked when interrupted or failed).
    wall_time : float
        Wall-clock time of the tick loop, s.
    real_time_factor : float
        ``duration / wall_time`` (inf for a zero wall time).
    status : RunStatus
        How the run ended.
    contacts : int
        Contact events (all of them, also beyond the listed ones).
    contacts_by_kind : dict of str to int
        Contact events per kind.
    contact_events : tuple of ContactEvent
        The first ``oavc.runlog.MAX_CONTACT_EVENTS`` events.
    min_obstacle_clearance, min_agent_clearance : float
        Smallest drone-obstacle and drone-drone surface distances, m (inf if none).
    cell_exits : int
        Times a body centre (true position) left the cell its controller was given by more than
        the allowance, or was given an empty cell; counted at each onset.
    max_cell_excursion : float
        Farthest a body centre (true position) was outside the cell its controller was given, m.
    mpc_fallbacks, mpc_solves : int
        Controller fallbacks to the previous plan, and per-agent solves.
    halfplane_overflows : int
        Cells with more edges than the controller's constraint rows.
    mean_tracking_error : float or None
        Mean distance from the target to the nearest pursuer, m (None if no step ran).
    final_cost : float or None
        Configuration cost H at the last planner tick, m^2 (None if none ran).
    agent_radius : float
        The drone's physical collision radius r, m.
    safety_margin : Margins
        The cell margin r_s and its parts.
    n_agents, n_obstacles : int
        Drones and obstacles of the run.
    time_per_stage : dict of str to float
        Wall-clock time spent in each stage of the tick, s.
    error : str or None
        What failed, for status ``error`` (the key is absent from the JSON when None).
    cell_overlaps : int
        Pairs of cells that overlap (:func:`oavc.overlap.overlapping_pairs`), summed over planner
        ticks: a pair overlapping at 3 ticks counts 3 (0 when every cell was built from one view).
    stale_holds : int
        Planner ticks at which an agent kept its previous plan because some neighbour's
        information was older than the margin's age bound (:mod:`oavc.link`).
    view_conflicts : int
        Planner ticks at which an agent's own view put a neighbour nearer than twice the agent
        bisector margin: the derived margin's premise broke, and the agent yielded (its cell
        lets it only move away from that neighbour; README "Safety argument under imperfect
        knowledge"). 0 with the ideal link, where the views are one.
    capture_radius : float or None
        The scenario's ``[target] capture_radius``, m (None: not measured).
    time_to_capture : float or None
        First time the nearest pursuer was within ``capture_radius`` of the target, s
        (:func:`oavc.metrics.time_to_capture`); None if it never was.
    cost_integral : float or None
        Time integral of the configuration cost H over the run, m^2 s (trapezoids between the
        planner ticks at which H is evaluated, first to last); None with fewer than two.
    """

    scenario: str
    seed: int
    planner: str
    controller: str
    duration: float
    wall_time: float
    real_time_factor: float
    status: RunStatus
    contacts: int
    contacts_by_kind: dict[str, int]
    contact_events: tuple[ContactEvent, ...]
    min_obstacle_clearance: float
    min_agent_clearance: float
    cell_exits: int
    max_cell_excursion: float
    mpc_fallbacks: int
    mpc_solves: int
    halfplane_overflows: int
    mean_tracking_error: float | None
    final_cost: float | None
    agent_radius: float
    safety_margin: Margins
    n_agents: int
    n_obstacles: int
    time_per_stage: dict[str, float] = field(default_factory=dict)
    error: str | None = None
    cell_overlaps: int = 0
    stale_holds: int = 0
    view_conflicts: int = 0
    capture_radius: float | None = None
    time_to_capture: float | None = None
    cost_integral: float | None = None

    def to_json(self) -> dict[str, Any]:
        """The ``summary.json`` mapping: every field in order, ``error`` last and only when set."""
        data: dict[str, Any] = {}
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            if name == "error":
                continue
            if name == "status":
                value = value.value
            elif name == "contact_events":
                value = [event.to_json() for event in value]
            elif name == "safety_margin":
                value = value.to_json()
            elif isinstance(value, dict):
                value = dict(value)
            data[name] = value
        if self.error is not None:
            data["error"] = self.error
        return data
