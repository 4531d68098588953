"""Baseline: buffered Voronoi cells, agents and obstacle centres as sites, bisectors moved by r_s.

Safe between agents; an obstacle larger than the buffer can still reach into the cell.
"""

from oavc.planners.base import CentroidPlanner


def make_planner() -> CentroidPlanner:
    return CentroidPlanner(name="bvc", kind="bvc", obstacle_safe=False)
