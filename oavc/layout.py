"""Realizing a scenario's world: obstacle families, random obstacles, agent starts, target start.

The schema (:mod:`oavc.scenario`) says what may be random; this module draws it, deterministically
from the seed (streams "obstacles", "agents" and "target_start" of :func:`oavc.seeding.scenario_rng`;
forest i of ``[[obstacles.forests]]`` draws from sub-stream i of "obstacles"), builds the obstacle
families (:mod:`oavc.families`), and holds the clearance rules for agent starts that both the
schema (explicit starts against explicit obstacles) and the realization (against every obstacle)
apply.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from oavc import families
from oavc.errors import ScenarioError
from oavc.seeding import scenario_rng

if TYPE_CHECKING:
    from oavc.scenario import Scenario

__all__ = ["MAX_START_CANDIDATES", "Layout", "realize", "start_box", "start_problem"]

Box = tuple[float, float, float, float]

#: Rejection-sampling budget for random agent starts (candidates drawn before giving up).
MAX_START_CANDIDATES = 200_000


@dataclass(frozen=True, slots=True, eq=False)
class Layout:
    """A realized world: obstacles (m, 3) rows x, y, R in m; agents (n, 2) m; target (2,) m."""

    obstacles: np.ndarray
    agents: np.ndarray
    target: np.ndarray


#: m: a start this much nearer than the clearance still obeys it (a start placed exactly at the
#: clearance must not fail on the rounding of the distance it is checked with)
START_TOLERANCE = 1e-6


def start_problem(
    points: np.ndarray, clearance: float, bounds: Box, obstacles: np.ndarray
) -> tuple[int, str] | None:
    """The first explicit start that breaks the clearance rules, or None.

    Parameters
    ----------
    points : numpy.ndarray
        Agent starts, m, shape (n, 2).
    clearance : float
        c, m: least surface distance d - R to every obstacle and distance to the arena edge;
        2 c between agents.
    bounds : tuple of 4 float
        Arena (xmin, ymin, xmax, ymax), m.
    obstacles : numpy.ndarray
        Rows x, y, R, m, shape (m, 3); a problem names an obstacle by its row.

    Returns
    -------
    (int, str) or None
        The index of the first bad start and what is wrong with it.
    """
    xmin, ymin, xmax, ymax = bounds
    least = clearance - START_TOLERANCE
    edge = np.minimum.reduce(
        [points[:, 0] - xmin, points[:, 1] - ymin, xmax - points[:, 0], ymax - points[:, 1]]
    )
    for i, point in enumerate(points):
        if edge[i] < 0.0:
            return i, f"{point.tolist()} is outside the arena"
        if edge[i] < least:
            return i, f"{edge[i]:.6g} m from the arena edge (< clearance {clearance:g} m)"
        if len(obstacles):
            surface = np.hypot(*(obstacles[:, :2] - point).T) - obstacles[:, 2]
            j = int(np.argmin(surface))
            if surface[j] < least:
                where = "inside" if surface[j] < 0.0 else "too close to"
                return i, f"{where} obstacle {j} (clearance {surface[j]:.6g} m < {clearance:g} m)"
        if i:
            gaps = np.hypot(*(points[:i] - point).T)
            k = int(np.argmin(gaps))
            if gaps[k] < 2.0 * least or gaps[k] == 0.0:
                what = "coincident with" if gaps[k] == 0.0 else f"{gaps[k]:.6g} m from"
                return i, f"{what} agent {k} (< 2 * clearance = {2 * clearance:g} m)"
    return None


def start_box(region: Box, bounds: Box, clearance: float) -> tuple[tuple[float, float], ...] | None:
    """Where random starts are drawn: ``region`` shrunk to ``clearance`` inside the arena.

    Returns
    -------
    ((xlo, ylo), (xhi, yhi)) or None
        The box, m; None if no point of ``region`` is ``clearance`` inside ``bounds``.
    """
    axmin, aymin, axmax, aymax = bounds
    rxmin, rymin, rxmax, rymax = region
    lo = (max(rxmin, axmin + clearance), max(rymin, aymin + clearance))
    hi = (min(rxmax, axmax - clearance), min(rymax, aymax - clearance))
    if lo[0] > hi[0] or lo[1] > hi[1]:
        return None
    return lo, hi


def _family_obstacles(scenario: Scenario, before: np.ndarray) -> np.ndarray:
    """``before`` followed by the cylinders of every family (walls, corridors, rings, forests).

    Forest i draws from sub-stream i of "obstacles" and keeps its gap from every row before it.
    """
    spec = scenario.obstacles
    rows = [before]
    builders = {
        "walls": lambda w, i: families.wall(
            w.start, w.end, w.radius, w.spacing, w.gaps, w.gap_width, w.gap_at
        ),
        "corridors": lambda c, i: families.corridor(c.start, c.end, c.width, c.radius, c.spacing),
        "rings": lambda r, i: families.ring(
            r.centre, r.radius, r.cylinder_radius, r.spacing, r.gaps, r.gap_width, r.gap_at
        ),
        "forests": lambda f, i: families.forest(
            scenario_rng(scenario.seed, "obstacles", i),
            scenario.arena.bounds if f.region is None else f.region,
            f.coverage,
            f.radius,
            f.min_gap,
            np.vstack(rows),
        ),
    }
    for kind, build in builders.items():
        for i, family in enumerate(getattr(spec, kind)):
            try:
                rows.append(build(family, i))
            except families.FamilyError as error:
                raise ScenarioError(
                    scenario.source, f"obstacles.{kind}[{i}].{error.key}", error.message
                ) from None
    return np.vstack(rows)


def _random_obstacles(scenario: Scenario) -> np.ndarray:
    spec = scenario.obstacles.random
    if spec is None or spec.count == 0:
        return np.zeros((0, 3))
    rng = scenario_rng(scenario.seed, "obstacles")
    xmin, ymin, xmax, ymax = spec.region
    centres = rng.uniform((xmin, ymin), (xmax, ymax), size=(spec.count, 2))
    radii = rng.uniform(spec.radius[0], spec.radius[1], size=spec.count)
    return np.column_stack([centres, radii])


def _clear_of_obstacles(points: np.ndarray, obstacles: np.ndarray, clearance: float) -> np.ndarray:
    """Mask (k,) of points whose surface distance d - R to every obstacle is >= clearance."""
    keep = np.ones(len(points), dtype=bool)
    if len(obstacles) == 0:
        return keep
    chunk = max(1, 1_000_000 // len(obstacles))  # bound the (chunk, m) distance matrix
    for start in range(0, len(points), chunk):
        block = points[start : start + chunk]
        gaps = np.hypot(
            block[:, None, 0] - obstacles[None, :, 0], block[:, None, 1] - obstacles[None, :, 1]
        )
        keep[start : start + chunk] = np.all(gaps - obstacles[:, 2] >= clearance, axis=1)
    return keep


def _sample_starts(scenario: Scenario, obstacles: np.ndarray, c: float) -> np.ndarray:
    """Rejection-sample ``agents.count`` starts obeying the clearance rules at ``c`` (greedy,
    seeded)."""
    agents = scenario.agents
    raised = c > agents.clearance
    why = (
        f" (the run's safety margin r_s, above agents.clearance = {agents.clearance:g} m: a "
        "smaller margin needs slower agents or better localization or communication)"
        if raised
        else ""
    )
    box = start_box(agents.start_region, scenario.arena.bounds, c)
    if box is None:
        raise ScenarioError(
            scenario.source,
            "agents.start_region",
            f"no point of it is {c:g} m inside the arena{why}",
        )
    lo, hi = box
    rng = scenario_rng(scenario.seed, "agents")
    accepted = np.empty((agents.count, 2))
    placed, drawn, batch = 0, 0, max(64, 4 * agents.count)
    while placed < agents.count and drawn < MAX_START_CANDIDATES:
        candidates = rng.uniform(lo, hi, size=(batch, 2))
        drawn += batch
        candidates = candidates[_clear_of_obstacles(candidates, obstacles, c)]
        if placed and len(candidates):
            nearest, _ = cKDTree(accepted[:placed]).query(candidates, distance_upper_bound=2 * c)
            candidates = candidates[nearest >= 2 * c]
        first_new = placed
        for point in candidates:  # greedy among this batch's survivors
            fresh = accepted[first_new:placed]
            if len(fresh) and np.min(np.hypot(*(fresh - point).T)) < 2.0 * c:
                continue
            accepted[placed] = point
            placed += 1
            if placed == agents.count:
                break
    if placed < agents.count:
        remedy = "fewer obstacles" if raised else "a smaller clearance"
        raise ScenarioError(
            scenario.source,
            "agents.count",
            f"could place only {placed} of {agents.count} agents {c:g} m clear of obstacles and "
            f"the arena edge and {2 * c:g} m apart in {list(agents.start_region)} after {drawn} "
            f"random candidates: use fewer agents, a larger start_region or {remedy}{why}",
        )
    return accepted


def _target_start(scenario: Scenario, obstacles: np.ndarray) -> np.ndarray:
    """The first uniform draw in the arena outside every obstacle (stream "target_start").

    The draws come in batches whose first row is the single draw of a free arena, so a layout
    whose first draw was free keeps its target.
    """
    xmin, ymin, xmax, ymax = scenario.arena.bounds
    rng = scenario_rng(scenario.seed, "target_start")
    drawn, batch = 0, 1
    while drawn < MAX_START_CANDIDATES:
        candidates = rng.uniform((xmin, ymin), (xmax, ymax), size=(batch, 2))
        drawn += batch
        free = np.flatnonzero(_clear_of_obstacles(candidates, obstacles, 0.0))
        if free.size:
            return candidates[free[0]]
        batch = min(4096, 4 * batch)
    raise ScenarioError(
        scenario.source,
        "target.position",
        f"no random point of the arena outside every obstacle in {drawn} candidates: give "
        "target.position (it may sit in an obstacle) or leave room",
    )


def realize(scenario: Scenario, clearance: float | None = None) -> Layout:
    """Draw the random parts of a scenario deterministically from its seed.

    Parameters
    ----------
    scenario : oavc.scenario.Scenario
        A validated scenario.
    clearance : float, optional
        Least start clearance of random starts, m: they are drawn at
        ``max(agents.clearance, clearance)`` (the run passes its safety margin r_s, so that
        whether a run starts never depends on the seed). Explicit positions are checked at
        ``agents.clearance`` only. Absent: ``agents.clearance``.

    Returns
    -------
    Layout
        ``obstacles`` (m, 3): explicit circles first, then the random ones (stream
        "obstacles"); ``agents`` (n, 2): explicit positions or rejection-sampled starts (stream
        "agents"); ``target`` (2,): explicit, or uniform in the arena outside every obstacle
        (stream "target_start").
        Arrays are read-only. Units m.

    Raises
    ------
    oavc.errors.ScenarioError
        When explicit positions violate the clearance rules against any obstacle (named by its
        row in ``obstacles``), or random starts cannot be placed.
    """
    circles = np.asarray(scenario.obstacles.circles, dtype=float).reshape(-1, 3)
    obstacles = np.vstack([_family_obstacles(scenario, circles), _random_obstacles(scenario)])
    agents_config = scenario.agents
    if agents_config.positions is not None:
        agents = np.asarray(agents_config.positions, dtype=float).reshape(-1, 2)
        problem = start_problem(agents, agents_config.clearance, scenario.arena.bounds, obstacles)
        if problem is not None:
            index, message = problem
            raise ScenarioError(scenario.source, f"agents.positions[{index}]", message)
    else:
        c = (
            agents_config.clearance
            if clearance is None
            else max(agents_config.clearance, clearance)
        )
        agents = _sample_starts(scenario, obstacles, c)
    if scenario.target.position is not None:
        target = np.asarray(scenario.target.position, dtype=float)
    else:
        target = _target_start(scenario, obstacles)
    for array in (obstacles, agents, target):
        array.setflags(write=False)
    return Layout(obstacles=obstacles, agents=agents, target=target)
