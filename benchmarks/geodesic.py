"""Cost of the geodesic pull (``oavc_geodesic``, issue 13) per planner tick, n = 10 agents.

Run ``python benchmarks/geodesic.py [--repeats N]``. Prints a table of median milliseconds;
asserts nothing. Worlds: the obstacles of the bundled scenarios ``u_trap``, ``wall_with_gap``,
``paper_barricade_gap`` and ``paper_moving_target`` (seed 0) with 10 agents at the scenario's
random starts (``agents.count = 10``), the target estimate at the scenario's target start with a
0.1 m standard deviation, the realistic margins (obstacle margin 0.141 m, bisector margin
0.19 m). Columns:

- ``grid``: building the free-space grid and its graph (once per run: the obstacles are static);
- ``field``: one Dijkstra over it (one refresh of the distance field);
- ``oavc``: one ``plan()`` of the ``oavc`` planner (cells, closed-form centroids);
- ``geodesic``: one ``plan()`` of ``oavc_geodesic`` with the field cached (a tick without a
  refresh: the cells plus the quadrature of the agents that do not see the target);
- ``geodesic+field``: the same with ``refresh_distance = 0`` (a refresh at every tick, the worst
  case; with the default 0.2 m and a target at 0.4 m/s, one tick in ten refreshes at the 20 Hz
  planner rate).

Each round calls every function once in a fresh random order (seeded), as in
``benchmarks/geometry.py``, so a loaded machine affects them alike.
"""

from __future__ import annotations

import argparse

import numpy as np
from geometry import median_ms  # benchmarks/geometry.py (benchmarks/ is on sys.path)

from oavc.geodesic import FreeGrid
from oavc.paths import scenarios_dir
from oavc.planners import registry
from oavc.planners.base import PlannerInput
from oavc.scenario import load_scenario, vary

SCENARIOS = ("u_trap", "wall_with_gap", "paper_barricade_gap", "paper_moving_target")
OBSTACLE_MARGIN, BISECTOR_MARGIN = 0.141, 0.19  # m, the realistic defaults' r_s parts
RESOLUTION = 0.1  # m, the planner's default
REPEATS = 50


def snapshot(name: str) -> PlannerInput:
    """10 agents at the scenario's random starts, its obstacles, its target start."""
    scenario = vary(load_scenario(scenarios_dir() / f"{name}.toml", seed=0), {"agents.count": 10})
    layout = scenario.layout()
    n = len(layout.agents)
    return PlannerInput(
        positions=np.asarray(layout.agents, dtype=float),
        obstacles=np.asarray(layout.obstacles, dtype=float),
        bounds=tuple(scenario.arena.bounds),
        means=np.tile(np.asarray(layout.target, dtype=float), (n, 1)),
        covariances=np.tile(0.01 * np.eye(2), (n, 1, 1)),
        agent_radius=OBSTACLE_MARGIN,
        neighbour_radius=BISECTOR_MARGIN,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=REPEATS)
    args = parser.parse_args()
    print(
        f"median ms, n = 10 agents, grid {RESOLUTION} m, {args.repeats} rounds\n"
        "| world | obstacles | nodes | grid | field | oavc | geodesic | geodesic+field |\n"
        "|---|---|---|---|---|---|---|---|"
    )
    for name in SCENARIOS:
        snap = snapshot(name)
        grid = FreeGrid(snap.bounds, snap.obstacles, OBSTACLE_MARGIN, RESOLUTION)
        oavc = registry.make("oavc")
        cached = registry.make("oavc_geodesic")
        fresh = registry.make("oavc_geodesic", {"refresh_distance": 0.0})
        moving = [snap.means[0] + [0.0, 0.0]]

        def refreshing(planner=fresh, snap=snap, moving=moving):
            moving[0] = moving[0] + [1e-3, 0.0]  # a new estimate: a field per call
            n = len(snap.positions)
            planner.plan(PlannerInput(**{**snap.__dict__, "means": np.tile(moving[0], (n, 1))}))

        functions = [
            lambda snap=snap: FreeGrid(snap.bounds, snap.obstacles, OBSTACLE_MARGIN, RESOLUTION),
            lambda grid=grid, snap=snap: grid.field(snap.means[0]),
            lambda oavc=oavc, snap=snap: oavc.plan(snap),
            lambda cached=cached, snap=snap: cached.plan(snap),
            refreshing,
        ]
        ms = median_ms(functions, args.repeats)
        nodes = grid.shape[0] * grid.shape[1]
        cells = " | ".join(f"{v:.2f}" for v in ms)
        print(f"| {name} | {len(snap.obstacles)} | {nodes} | {cells} |")


if __name__ == "__main__":
    main()
