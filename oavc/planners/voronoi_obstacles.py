"""Baseline: Voronoi cells with obstacle centres as static sites (cells can still cut large obstacles)."""

from oavc.planners.base import CentroidPlanner


def make_planner() -> CentroidPlanner:
    return CentroidPlanner(name="voronoi_obstacles", kind="voronoi_obstacles", obstacle_safe=False)
