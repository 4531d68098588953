"""Baseline: plain Voronoi cells among the agents; obstacles are ignored (expect collisions in clutter)."""

from oavc.planners.base import CentroidPlanner


def make_planner() -> CentroidPlanner:
    return CentroidPlanner(name="voronoi", kind="voronoi", obstacle_safe=False)
