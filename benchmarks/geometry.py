"""Median time of one planner tick: OAVC cells and Gaussian mass centroids of all agents.

Run ``python benchmarks/geometry.py``. Prints a table; asserts nothing. Worlds are random from a
seeded Generator: obstacle radii 0.2-0.6 m, agents clear of obstacles, density as in the paper's
scene (10 agents and 30 obstacles in 8 m x 8 m), the arena side scaled with sqrt(n).
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from oavc.geometry import compute_cells

CASES = ((10, 30, None), (50, 150, None), (200, 600, 3.0))
AGENT_RADIUS = 0.1
REPEATS = 200


def random_world(rng: np.random.Generator, n_agents: int, n_obstacles: int):
    """Agents, obstacles (m, 3) and bounds of a world of the paper's density."""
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


def median_ms(function, repeats: int = REPEATS) -> float:
    """Median wall time of ``function()`` in milliseconds."""
    function()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def main() -> None:
    try:
        from oavc.density import gaussian_mass_centroids
    except ImportError:  # written by another engineer; the cells-only figure still prints
        gaussian_mass_centroids = None
    rng = np.random.default_rng(2026)
    print(f"{'n':>4} {'m':>4} {'sensing':>8} {'cells ms':>9} {'centroids ms':>13} {'tick ms':>8}")
    for n_agents, n_obstacles, sensing in CASES:
        agents, obstacles, bounds = random_world(rng, n_agents, n_obstacles)
        mean = np.array([bounds[2] / 2, bounds[3] / 2])
        cov = np.diag([1.0, 0.5])

        def cells_only(agents=agents, obstacles=obstacles, bounds=bounds, sensing=sensing):
            return compute_cells(agents, obstacles, bounds, "oavc", AGENT_RADIUS, sensing)

        cell_ms = median_ms(cells_only)
        centroid_ms = tick_ms = float("nan")
        if gaussian_mass_centroids is not None:
            vertices = cells_only().vertices
            centroid_ms = median_ms(
                lambda v=vertices, mean=mean, cov=cov: gaussian_mass_centroids(v, mean, cov)
            )
            tick_ms = median_ms(
                lambda f=cells_only, mean=mean, cov=cov: gaussian_mass_centroids(
                    f().vertices, mean, cov
                )
            )
        label = "global" if sensing is None else f"{sensing:g} m"
        print(
            f"{n_agents:>4} {n_obstacles:>4} {label:>8} {cell_ms:>9.3f} {centroid_ms:>13.3f}"
            f" {tick_ms:>8.3f}"
        )


if __name__ == "__main__":
    main()
