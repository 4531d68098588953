"""The controller registry: built-in controllers plus plug-ins from the ``oavc.controllers`` group.

A third-party package registers a controller by declaring, in its own ``pyproject.toml``::

    [project.entry-points."oavc.controllers"]
    my_controller = "my_package.module:make_controller"

where ``make_controller(options, context)`` returns an object satisfying
:class:`oavc.controllers.base.Controller`: ``options`` is the scenario's ``[controller.options]``
validated by ``make_controller.options_model`` (an :class:`oavc.options.StrictModel` subclass; a
factory without one accepts only an empty table and gets an empty model), ``context`` a
:class:`oavc.controllers.base.ControllerContext`. A class whose constructor takes
``(options, context)`` and which has an ``options_model`` class attribute is such a factory.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from oavc.controllers.base import Controller, ControllerContext
from oavc.options import StrictModel
from oavc.plugins import Registry

ENTRY_POINT_GROUP = "oavc.controllers"


def _builtin() -> dict[str, Callable]:
    from oavc.controllers import cbf, direct, mpc

    return {
        "mpc": mpc.make_controller,
        "direct": direct.make_controller,
        "cbf": cbf.make_controller,
    }


REGISTRY = Registry("controller", ENTRY_POINT_GROUP, Controller, _builtin)


#: Every registered controller by name (built-ins first, then entry points), sorted names, and the
#: model ``[controller.options]`` of a name is validated with (see :class:`oavc.plugins.Registry`).
available = REGISTRY.available
names = REGISTRY.names
options_model = REGISTRY.options_model


def make(
    name: str,
    options_data: Mapping[str, Any] | None,
    context: ControllerContext,
    *,
    source: str = "<controller>",
) -> Controller:
    """Build the controller registered as ``name`` for one run.

    Parameters
    ----------
    name : str
        Registry name (``"mpc"``, ``"direct"``, ``"cbf"`` or a plug-in's).
    options_data : mapping or None
        The ``[controller.options]`` table (None or empty: the controller's defaults).
    context : ControllerContext
        Agents, limits and cell rows of the run.
    source : str
        Where the name and options came from (the scenario file), for errors.

    Raises
    ------
    oavc.errors.ScenarioError
        ``source: controller.name: ...`` for an unknown name (the known ones are listed), a
        factory that raises or an object that is not a Controller; ``source:
        controller.options.KEY: ...`` for a bad option.
    """

    def call(factory: Callable, options: StrictModel) -> Controller:
        return factory(options, context)

    return REGISTRY.build(name, options_data, call, source=source)
