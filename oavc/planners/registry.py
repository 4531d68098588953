"""The planner registry: built-in planners plus plug-ins from the ``oavc.planners`` entry points.

A third-party package registers a planner by declaring, in its own ``pyproject.toml``::

    [project.entry-points."oavc.planners"]
    my_planner = "my_package.module:make_planner"

where ``make_planner`` returns an object satisfying :class:`oavc.planners.base.Planner`. A factory
that declares ``make_planner.options_model`` (an :class:`oavc.options.StrictModel` subclass) is
called as ``make_planner(options)`` with the scenario's ``[planner.options]`` validated by that
model; one that declares none is called as ``make_planner()`` and accepts only an empty table
(see :mod:`oavc.plugins`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from oavc.options import StrictModel
from oavc.planners.base import Planner
from oavc.plugins import Registry, declares_options

ENTRY_POINT_GROUP = "oavc.planners"


def _builtin() -> dict[str, Callable]:
    from oavc.planners import bvc, learned, oavc, oavc_geodesic, voronoi, voronoi_obstacles

    return {
        "oavc": oavc.make_planner,
        "voronoi": voronoi.make_planner,
        "voronoi_obstacles": voronoi_obstacles.make_planner,
        "bvc": bvc.make_planner,
        "oavc_geodesic": oavc_geodesic.make_planner,
        "learned": learned.make_planner,
    }


REGISTRY = Registry("planner", ENTRY_POINT_GROUP, Planner, _builtin)


#: Every registered planner by name (built-ins first, then entry points), sorted names, and the
#: model ``[planner.options]`` of a name is validated with (see :class:`oavc.plugins.Registry`).
available = REGISTRY.available
names = REGISTRY.names
options_model = REGISTRY.options_model


def call_factory(factory: Callable, options: StrictModel) -> Planner:
    """Call a planner factory the way it is declared.

    ``factory(options)`` if it declares an options model, else ``factory()`` (the zero-argument
    factories of older plug-ins; ``options`` is then the empty :class:`oavc.plugins.NoOptions`).
    """
    return factory(options) if declares_options(factory) else factory()


def make(
    name: str, options_data: Mapping[str, Any] | None = None, *, source: str = "<planner>"
) -> Planner:
    """Instantiate the planner registered as ``name`` with its ``[planner.options]``.

    Parameters
    ----------
    name : str
        Registry name.
    options_data : mapping, optional
        The ``[planner.options]`` table (None or empty: the planner's defaults).
    source : str
        Where the name and options came from (the scenario file), for errors.

    Raises
    ------
    oavc.errors.ScenarioError
        ``source: planner.name: ...`` if no planner has that name (the message lists the known
        ones), its factory raises or its object is not a Planner; ``source: planner.options.KEY:
        ...`` for a bad option.
    """
    return REGISTRY.build(name, options_data, call_factory, source=source)
