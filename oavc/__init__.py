"""oavc: a physics-simulated quadrotor testbed for distributed target tracking in clutter.

The pure core is importable without MuJoCo or Rerun::

    >>> import numpy as np, oavc
    >>> cells = oavc.cells(np.array([[1.0, 1.0], [3.0, 1.0]]), np.zeros((0, 3)), (0, 0, 4, 2))
    >>> import shapely
    >>> [round(shapely.Polygon(c).area, 6) for c in cells]
    [4.0, 4.0]

Every public name is loaded on first use; ``oavc.run`` (the closed loop) needs MuJoCo.
"""

from __future__ import annotations

_LAZY = {
    "cells": "oavc.geometry",
    "cell_halfplanes": "oavc.geometry",
    "compute_cells": "oavc.geometry",
    "gaussian_mass_centroid": "oavc.density",
    "gaussian_mass_centroids": "oavc.density",
    "configuration_cost": "oavc.density",
    "load_scenario": "oavc.scenario",
    "run": "oavc.loop",
}
__version__ = "0.1.0"

__all__ = [
    "cells",
    "cell_halfplanes",
    "compute_cells",
    "gaussian_mass_centroid",
    "gaussian_mass_centroids",
    "configuration_cost",
    "load_scenario",
    "run",
]


def __getattr__(name: str):
    """Load the public functions on first use, so ``import oavc`` stays cheap and side-effect free."""
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'oavc' has no attribute {name!r}")
