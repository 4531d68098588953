"""The planner registry: built-in planners plus plug-ins from the ``oavc.planners`` entry points.

A third-party package registers a planner by declaring, in its own ``pyproject.toml``::

    [project.entry-points."oavc.planners"]
    my_planner = "my_package.module:make_planner"

where ``make_planner()`` returns an object satisfying :class:`oavc.planners.base.Planner`.
"""

from __future__ import annotations

from collections.abc import Callable
from importlib.metadata import entry_points

from oavc.planners.base import Planner

ENTRY_POINT_GROUP = "oavc.planners"


def _builtin() -> dict[str, Callable[[], Planner]]:
    from oavc.planners import bvc, oavc, voronoi, voronoi_obstacles

    return {
        "oavc": oavc.make_planner,
        "voronoi": voronoi.make_planner,
        "voronoi_obstacles": voronoi_obstacles.make_planner,
        "bvc": bvc.make_planner,
    }


def available() -> dict[str, Callable[[], Planner]]:
    """Every registered planner factory by name: built-ins first, then entry-point plug-ins."""
    factories = _builtin()
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        factories.setdefault(ep.name, lambda ep=ep: ep.load()())
    return factories


def names() -> list[str]:
    """Sorted names of every registered planner."""
    return sorted(available())


def make(name: str) -> Planner:
    """Instantiate the planner registered as ``name``.

    Raises
    ------
    KeyError
        If no planner has that name (the message lists the known ones).
    """
    factories = available()
    if name not in factories:
        raise KeyError(f"unknown planner {name!r}; known: {', '.join(sorted(factories))}")
    try:
        planner = factories[name]()
    except Exception as exc:  # a broken plug-in must not take the command down
        raise KeyError(f"planner {name!r} could not be built: {type(exc).__name__}: {exc}") from exc
    if not isinstance(planner, Planner):
        raise KeyError(f"planner {name!r} does not implement the Planner protocol")
    return planner
