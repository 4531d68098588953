"""Where the data shipped with oavc lives (models and scenarios), from any working directory.

In a source checkout (and an editable install) the data are the top-level ``models/`` and
``scenarios/`` folders; in a regular install they are packaged as ``oavc.data.models`` and
``oavc.data.scenarios`` (see ``pyproject.toml``).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

_REPO_ROOT = Path(__file__).resolve().parent.parent


def _data_dir(name: str) -> Path:
    checkout = _REPO_ROOT / name
    if checkout.is_dir():
        return checkout
    return Path(str(resources.files(f"oavc.data.{name}")))


def models_dir() -> Path:
    """Folder holding the MJCF models (``quadrotor/quadrotor.xml``, ``quadrotor/scene.xml``)."""
    return _data_dir("models")


def scenarios_dir() -> Path:
    """Folder holding the bundled scenario files (``*.toml``)."""
    return _data_dir("scenarios")


def quadrotor_xml() -> Path:
    """Path of the quadrotor robot file."""
    return models_dir() / "quadrotor" / "quadrotor.xml"
