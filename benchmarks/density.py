"""Median time of the density calls of one planner tick: mass centroids and configuration cost.

Run ``python benchmarks/density.py [--compare PATH/TO/other_density.py]``. Prints a table of median
microseconds per call; asserts nothing. With ``--compare`` the same cases are also timed with the
module at that path (e.g. an older copy of ``oavc/density.py``), interleaved in the same run so a
shared, loaded machine affects both alike.

Worlds are random from a seeded Generator at the paper's density (10 agents and 30 obstacles in
8 m x 8 m, the side scaled with sqrt(n)); cells are OAVC cells. Cases:

* ``wide``: a wide density (sigma 3 m): at n = 10 every cell is within 5 sigma (closed-form
  path only), at n = 200 (a 36 m arena) about half are;
* ``far``: the tracking case, a sharp density (sigma 0.1 m) at the arena centre, so nearly every
  cell is beyond 5 sigma (the scaled path);
* ``rows``: the loop's form in shared mode: one (identical) mean and covariance row per agent,
  (n, 2) and (n, 2, 2), at the ``far`` density;
* ``per-agent``: one mean and covariance per agent (slightly different each).

The ``far`` column counts the cells beyond ``FAR_DISTANCE``; ``H us`` is ``configuration_cost``
(which also builds the plain Voronoi cells; with a shared density in compiled passes). The
``(H: general)`` row times the general path on the same input (``geometry.cells`` then
``cell_costs``, the formulation H had before and still has for per-agent densities), which gives
the same number to the last bit.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import statistics
import time
from collections.abc import Callable
from functools import partial
from types import ModuleType

import numpy as np
from geometry import random_world  # benchmarks/geometry.py (benchmarks/ is on sys.path)

import oavc.density
from oavc.geometry import compute_cells

AGENT_RADIUS = 0.1
REPEATS = {10: 400, 200: 60}


def median_us(function: Callable[[], object], repeats: int) -> float:
    """Median wall time of ``function()`` in microseconds (after one warm-up call)."""
    function()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return 1e6 * statistics.median(times)


def far_count(module: ModuleType, cells, means, covs) -> int:
    """Number of cells beyond FAR_DISTANCE sigma (Mahalanobis), by a dense boundary sample."""
    count = 0
    for cell, mean, cov in zip(cells, means, covs, strict=True):
        if len(cell) == 0:
            continue
        w = np.linalg.solve(np.linalg.cholesky(cov), (cell - mean).T).T
        edges = np.roll(w, -1, axis=0) - w
        t = np.linspace(0.0, 1.0, 200)[:, None, None]
        boundary = (w[None] + t * edges[None]).reshape(-1, 2)
        inside = np.all(edges[:, 0] * (-w[:, 1]) - edges[:, 1] * (-w[:, 0]) >= 0.0)
        dist = 0.0 if inside else np.min(np.hypot(*boundary.T))
        count += dist > module.FAR_DISTANCE
    return count


def general_cost(agents, bounds, mean, cov) -> float:
    """H by the general path of :func:`oavc.density.configuration_cost` (the same cells)."""
    near = np.ones(len(agents), dtype=bool)
    if np.shape(cov) == (2, 2):
        largest = max(float(np.linalg.eigvalsh(cov)[-1]), 0.0)
        sigma = math.sqrt(largest + oavc.density.COV_REGULARIZATION)
        distance = np.hypot(*(agents - mean).T)
        near = distance <= distance.min() + 2.0 * oavc.density.NEGLIGIBLE_SIGMAS * sigma
    return oavc.density._general_configuration_cost(agents, bounds, mean, cov, near)


def cases(rng: np.random.Generator):
    """(label, n, cells, positions, bounds, means, covs) for every timed case."""
    out = []
    for n_agents, n_obstacles in ((10, 30), (200, 600)):
        agents, obstacles, bounds = random_world(rng, n_agents, n_obstacles)
        cells = compute_cells(agents, obstacles, bounds, "oavc", AGENT_RADIUS).vertices
        centre = np.array([bounds[2] / 2, bounds[3] / 2])
        for label, sigma in (("wide", 3.0), ("far", 0.1)):
            cov = sigma**2 * np.array([[1.0, 0.3], [0.3, 0.6]])
            out.append((label, n_agents, cells, agents, bounds, centre, cov))
        rows = (np.tile(centre, (n_agents, 1)), np.tile(cov, (n_agents, 1, 1)))
        out.append(("rows far", n_agents, cells, agents, bounds, *rows))
        means = centre + 0.05 * rng.normal(size=(n_agents, 2))
        covs = 0.01 * (np.eye(2) + 0.1 * rng.uniform(size=(n_agents, 1, 1)))
        out.append(("per-agent far", n_agents, cells, agents, bounds, means, covs))
    return out


def load(path: str) -> ModuleType:
    """Import a density module from a file path."""
    spec = importlib.util.spec_from_file_location("density_compare", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--compare", help="another density module (file path) to time too")
    args = parser.parse_args()
    modules = {"current": oavc.density}
    if args.compare:
        modules["compare"] = load(args.compare)
    rng = np.random.default_rng(2026)
    header = f"{'case':>14} {'n':>4} {'far':>4} {'module':>8} {'centroids us':>13} {'H us':>9}"
    print(header)
    for label, n, cells, agents, bounds, means, covs in cases(rng):
        shared = np.shape(means) == (2,)
        all_means = np.broadcast_to(means, (n, 2))
        all_covs = np.broadcast_to(covs, (n, 2, 2))
        far = far_count(oavc.density, cells, all_means, all_covs)
        for name, module in modules.items():
            centroids = partial(module.gaussian_mass_centroids, cells, means, covs)
            centroid_us = median_us(centroids, REPEATS[n])
            cost_us = float("nan")
            if shared:
                cost = partial(module.configuration_cost, agents, bounds, means, covs)
                cost_us = median_us(cost, REPEATS[n])
            print(f"{label:>14} {n:>4} {far:>4} {name:>8} {centroid_us:>13.1f} {cost_us:>9.1f}")
        if shared:
            general = partial(general_cost, agents, bounds, means, covs)
            print(
                f"{'(H: general)':>14} {n:>4} {'':>4} {'':>8} {'':>13} {median_us(general, REPEATS[n]):>9.1f}"
            )


if __name__ == "__main__":
    main()
