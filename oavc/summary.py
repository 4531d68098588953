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
    radii : tuple of float or None
        Each drone's collision radius r_i, m, when they differ (``[agents] radius`` with a list);
        ``radius`` is then the largest, ``tracking`` the largest of ``trackings``, and the scalar
        totals are upper bounds of the per-agent ones. None: every drone has ``radius``.
    trackings : tuple of float or None
        Each drone's tracking share, m (with ``radii``; the tracking margin scaled with the drone,
        :func:`oavc.controllers.flight.scaled_tracking_margin`).
    """

    radius: float
    tracking: float
    discretisation: float
    localization: float = 0.0
    communication: float = 0.0
    wind: float = 0.0
    radii: tuple[float, ...] | None = None
    trackings: tuple[float, ...] | None = None

    def _trackings(self) -> tuple[float, ...]:
        return self.trackings if self.trackings is not None else (self.tracking,) * len(self.radii)

    def obstacle_shifts(self) -> tuple[float, ...] | None:
        """Each agent's own arena and obstacle shift r_o,i = r_i + tracking_i + discretisation +
        localization + wind, m; None when every drone has ``radius`` (then ``obstacle_total``)."""
        if self.radii is None:
            return None
        rest = (self.discretisation, self.localization, self.wind)
        return tuple(
            r + t + rest[0] + rest[1] + rest[2]
            for r, t in zip(self.radii, self._trackings(), strict=True)
        )

    def allowances(self) -> tuple[float, ...] | None:
        """Each agent's :attr:`allowance` (its own tracking share), m; None as
        :meth:`obstacle_shifts`."""
        if self.radii is None:
            return None
        rest = (self.discretisation, self.localization, self.wind)
        return tuple(t + rest[0] + rest[1] + rest[2] for t in self._trackings())

    def bisector_shifts(self) -> tuple[float, ...] | None:
        """Each agent's bisector margin r_a,i = r_o,i + communication, m (the bisector between
        i and j lies (r_a,i + r_a,j) / 2 inside the midpoint); None as :meth:`obstacle_shifts`."""
        shifts = self.obstacle_shifts()
        return None if shifts is None else tuple(r + self.communication for r in shifts)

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
        localization, communication, wind and obstacle_total (m); with drones of different
        sizes also ``radii``, ``obstacle_shifts`` and ``bisector_shifts`` (lists, one per agent;
        the scalars are then the largest drone's)."""
        per_agent = {}
        if self.radii is not None:
            per_agent = {
                "radii": list(self.radii),
                "trackings": list(self._trackings()),
                "obstacle_shifts": list(self.obstacle_shifts()),
                "bisector_shifts": list(self.bisector_shifts()),
            }
        return {
            "total": self.total,
            "radius": self.radius,
            "tracking": self.tracking,
            "discretisation": self.discretisation,
            "localization": self.localization,
            "communication": self.communication,
            "wind": self.wind,
            "obstacle_total": self.obstacle_total,
        } | per_agent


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
        The drone's physical collision radius r, m; with drones of different sizes the largest
        (each one's in ``safety_margin.radii``).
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
        information was older than the margin's age bound (:mod:`oavc.link`;
        ``[safety] stale = "hold"``, the default).
    stale_plans : int
        Agent planner ticks planned on some neighbour's information older than the margin's
        age bound, with that bisector moved towards the agent by v_max (age - A) / 2
        (``[safety] stale = "grow"``).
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
    mean_estimate_error : float or None
        Mean distance from each agent's own target estimate (the density its cell's centroid
        uses) to the true target, m, over agents and sensing ticks (after the update and, in
        ``"fused"`` mode, the fusion); None if no sensing tick ran.
    estimate_error_by_agent : tuple of float
        The same per agent, m, shape (n,) (empty if no sensing tick ran; all equal in
        ``"shared"`` mode).
    target_visible_fraction : float or None
        Share of agent-sensing-ticks at which the target was measurable (``[sensing]
        line_of_sight``, ``target_range``); None when neither is on.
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
    stale_plans: int = 0
    view_conflicts: int = 0
    capture_radius: float | None = None
    time_to_capture: float | None = None
    mean_estimate_error: float | None = None
    estimate_error_by_agent: tuple[float, ...] = ()
    target_visible_fraction: float | None = None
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
            elif name == "estimate_error_by_agent":
                value = list(value)
            elif isinstance(value, dict):
                value = dict(value)
            data[name] = value
        if self.error is not None:
            data["error"] = self.error
        return data
