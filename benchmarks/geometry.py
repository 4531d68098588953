"""Median time of one planner tick: OAVC cells and Gaussian mass centroids of all agents.

Run ``python benchmarks/geometry.py [--compare PATH/TO/other_geometry.py] [--repeats N]``.
Prints a table of median milliseconds; asserts nothing. With ``--compare`` the cells are also
timed with the module at that path (e.g. an older copy of ``oavc/geometry.py``), interleaved
call by call with the current one so a shared, loaded machine affects both alike, and the ratio
of the medians is printed. Worlds are random from a seeded Generator: obstacle radii 0.2-0.6 m,
agents clear of obstacles, density as in the paper's scene (10 agents and 30 obstacles in
8 m x 8 m), the arena side scaled with sqrt(n).
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import sys
import time
from collections.abc import Callable
from functools import partial
from types import ModuleType

import numpy as np

import oavc.geometry

CASES = ((10, 30, None), (50, 150, None), (200, 600, 3.0))
AGENT_RADIUS = 0.1
REPEATS = 200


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
    """Median wall time (ms) of each function, called in turn ``repeats`` times after a warm-up."""
    for function in functions:
        function()
    times: list[list[float]] = [[] for _ in functions]
    for _ in range(repeats):
        for function, samples in zip(functions, times, strict=True):
            start = time.perf_counter()
            function()
            samples.append(time.perf_counter() - start)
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
    args = parser.parse_args()
    try:
        from oavc.density import gaussian_mass_centroids
    except ImportError:  # written by another engineer; the cells-only figure still prints
        gaussian_mass_centroids = None
    other = load(args.compare) if args.compare else None
    rng = np.random.default_rng(2026)
    print(
        f"{'n':>4} {'m':>4} {'sensing':>8} {'cells ms':>9} {'centroids ms':>13} {'tick ms':>8}"
        + (f" {'compare ms':>11} {'ratio':>6} {'max diff m':>11}" if other else "")
    )
    for n_agents, n_obstacles, sensing in CASES:
        agents, obstacles, bounds = random_world(rng, n_agents, n_obstacles)
        mean = np.array([bounds[2] / 2, bounds[3] / 2])
        cov = np.diag([1.0, 0.5])
        cell_args = (agents, obstacles, bounds, "oavc", AGENT_RADIUS, sensing)

        def cells_only(module=oavc.geometry, cell_args=cell_args):
            return module.compute_cells(*cell_args)

        timed = [cells_only] + ([lambda: cells_only(other)] if other else [])
        cell_times = median_ms(timed, args.repeats)
        centroid_ms = tick_ms = float("nan")
        if gaussian_mass_centroids is not None:
            vertices = cells_only().vertices
            centroid_ms, tick_ms = median_ms(
                [
                    partial(gaussian_mass_centroids, vertices, mean, cov),
                    lambda m=mean, c=cov: gaussian_mass_centroids(cells_only().vertices, m, c),
                ],
                args.repeats,
            )
        label = "global" if sensing is None else f"{sensing:g} m"
        line = (
            f"{n_agents:>4} {n_obstacles:>4} {label:>8} {cell_times[0]:>9.3f}"
            f" {centroid_ms:>13.3f} {tick_ms:>8.3f}"
        )
        if other:
            diff = check_same_cells(cells_only(), cells_only(other))
            line += f" {cell_times[1]:>11.3f} {cell_times[1] / cell_times[0]:>6.2f} {diff:>11.1e}"
        print(line)


if __name__ == "__main__":
    main()
