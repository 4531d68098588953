"""Median time of one planner tick: OAVC cells and Gaussian mass centroids of all agents.

Run ``python benchmarks/geometry.py [--compare PATH/TO/other_geometry.py] [--repeats N]
[--worlds W]``. Prints a table of median milliseconds; asserts nothing. Columns: ``cells`` with
the obstacles as a plain ``(m, 3)`` array, ``cells set`` with an
:class:`oavc.geometry.ObstacleSet` built once (as the planner caches it), ``centroids``
(Gaussian mass centroids of those cells), ``tick`` = ``cells set`` then centroids, and
``planner`` = one ``plan()`` call of the registered ``"oavc"`` planner (cells, centroids,
waypoints). With ``--compare`` the cells are also timed with the module at that path (e.g. an
older copy of ``oavc/geometry.py``, plain arrays), interleaved call by call with the current one
(in a random order each round) so a shared, loaded machine affects both alike, and the ratios
of the medians (other / current, for the array and the set inputs) are printed.

Worlds are random from a seeded Generator: obstacle radii 0.2-0.6 m, agents clear of
obstacles, density as in the paper's scene (10 agents and 30 obstacles in 8 m x 8 m), the arena
side scaled with sqrt(n). Each case times ``W`` such worlds in rotation (one call each in
turn), since how many agents need a second, larger pass varies from world to world;
``--worlds 1`` times a single world.
"""

from __future__ import annotations

import argparse
import importlib.util
import itertools
import statistics
import sys
import time
from collections.abc import Callable
from functools import partial
from types import ModuleType

import numpy as np

import oavc.geometry
from oavc.density import gaussian_mass_centroids
from oavc.planners import registry
from oavc.planners.base import PlannerInput

CASES = ((10, 30, None), (50, 150, None), (200, 600, 3.0))
AGENT_RADIUS = 0.1
REPEATS = 200
WORLDS = 20  # a tick's cost depends on the world (some need a second pass): rotate


def random_world(rng: np.random.Generator, n_agents: int, n_obstacles: int):
    """Agents (n, 2), obstacles (m, 3) and bounds of a world of the paper's density (m)."""
    side = 8.0 * np.sqrt(n_agents / 10)
    obstacles = np.column_stack(
        [rng.uniform(0, side, (n_obstacles, 2)), rng.uniform(0.2, 0.6, n_obstacles)]
    )
    agents: list[np.ndarray] = []
    while len(agents) < n_agents:
        q = rng.uniform(0.3, side - 0.3, 2)
        surface = np.hypot(*(obstacles[:, :2] - q).T) - obstacles[:, 2]
        if np.all(surface > 0.3) and all(np.hypot(*(q - a)) > 0.6 for a in agents):
            agents.append(q)
    return np.array(agents), obstacles, (0.0, 0.0, side, side)


def median_ms(functions: list[Callable[[], object]], repeats: int = REPEATS) -> list[float]:
    """Median wall time (ms) of each function, called ``repeats`` times after a warm-up.

    Each round calls every function once, in a fresh random order (seeded): a fixed order
    measurably favours the functions called later in the round (warm caches).
    """
    for function in functions:
        function()
    order = np.random.default_rng(0)
    times: list[list[float]] = [[] for _ in functions]
    for _ in range(repeats):
        for index in order.permutation(len(functions)):
            start = time.perf_counter()
            functions[index]()
            times[index].append(time.perf_counter() - start)
    return [1e3 * statistics.median(samples) for samples in times]


def load(path: str) -> ModuleType:
    """Import a geometry module from a file path (registered so its dataclasses work)."""
    spec = importlib.util.spec_from_file_location("geometry_compare", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def check_same_cells(current, other) -> float:
    """Largest vertex difference (m) between two CellSets; raises if their shapes differ."""
    worst = 0.0
    for a, b in zip(current.vertices, other.vertices, strict=True):
        if a.shape != b.shape:
            raise AssertionError(f"cell shapes differ: {a.shape} vs {b.shape}")
        worst = max(worst, float(np.max(np.abs(a - b), initial=0.0)))
    return worst


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--compare", help="another geometry module (file path) to time too")
    parser.add_argument("--repeats", type=int, default=REPEATS)
    parser.add_argument(
        "--worlds", type=int, default=WORLDS, help="random worlds per case, timed in rotation"
    )
    args = parser.parse_args()
    other = load(args.compare) if args.compare else None
    rng = np.random.default_rng(2026)
    print(
        f"{'n':>4} {'m':>4} {'sensing':>8} {'cells':>7} {'cells set':>9} {'centroids':>9}"
        f" {'tick':>7} {'planner':>7}"
        + (f" {'compare':>8} {'ratio':>6} {'ratio set':>9} {'max diff m':>10}" if other else "")
    )
    for n_agents, n_obstacles, sensing in CASES:
        worlds = [random_world(rng, n_agents, n_obstacles) for _ in range(args.worlds)]
        print(time_case(worlds, sensing, other, args.repeats))
    print(f"all times in ms: medians over {args.repeats} calls rotating over {args.worlds} worlds")


def rotating(functions: list[Callable[[], object]]) -> Callable[[], object]:
    """A function that calls the next of ``functions`` (one per world) each time it is called."""
    turn = itertools.cycle(functions)
    return lambda: next(turn)()


def time_case(worlds, sensing, other, repeats) -> str:
    """One table line: the timings over ``worlds``, a list of (agents, obstacles, bounds)."""
    cells_array, cells_set, cells_other, centroids, ticks, plans = [], [], [], [], [], []
    for agents, obstacles, bounds in worlds:
        n_agents = len(agents)
        means = np.tile([bounds[2] / 2, bounds[3] / 2], (n_agents, 1))
        covariances = np.tile(np.diag([1.0, 0.5]), (n_agents, 1, 1))
        cell_args = (bounds, "oavc", AGENT_RADIUS, sensing)
        obstacle_set = oavc.geometry.ObstacleSet(obstacles)
        cells_array.append(partial(oavc.geometry.compute_cells, agents, obstacles, *cell_args))
        cells_set.append(partial(oavc.geometry.compute_cells, agents, obstacle_set, *cell_args))
        if other:
            cells_other.append(partial(other.compute_cells, agents, obstacles, *cell_args))
        vertices = cells_set[-1]().vertices
        centroids.append(partial(gaussian_mass_centroids, vertices, means, covariances))
        ticks.append(
            lambda cell=cells_set[-1], m=means, c=covariances: gaussian_mass_centroids(
                cell().vertices, m, c
            )
        )
        snapshot = PlannerInput(
            agents, obstacles, bounds, means, covariances, AGENT_RADIUS, sensing
        )
        plans.append(partial(registry.make("oavc").plan, snapshot))  # one planner (cache) per run
    timed = [rotating(cells_array), rotating(cells_set)]
    if other:
        timed.append(rotating(cells_other))
    cell_times = median_ms(timed, repeats)
    centroid_ms, tick_ms, planner_ms = median_ms(
        [rotating(centroids), rotating(ticks), rotating(plans)], repeats
    )
    label = "global" if sensing is None else f"{sensing:g} m"
    line = (
        f"{len(worlds[0][0]):>4} {len(worlds[0][1]):>4} {label:>8} {cell_times[0]:>7.3f}"
        f" {cell_times[1]:>9.3f} {centroid_ms:>9.3f} {tick_ms:>7.3f} {planner_ms:>7.3f}"
    )
    if other:
        diff = max(
            max(check_same_cells(a(), c()), check_same_cells(s(), c()))
            for a, s, c in zip(cells_array, cells_set, cells_other, strict=True)
        )
        line += (
            f" {cell_times[2]:>8.3f} {cell_times[2] / cell_times[0]:>6.2f}"
            f" {cell_times[2] / cell_times[1]:>9.2f} {diff:>10.1e}"
        )
    return line


if __name__ == "__main__":
    main()
