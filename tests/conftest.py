"""Shared fixtures: paths of the bundled scenarios, and a short-run helper."""

from __future__ import annotations

from pathlib import Path

import pytest

from oavc.paths import scenarios_dir

SCENARIOS = sorted(scenarios_dir().glob("*.toml"))


@pytest.fixture(scope="session")
def scenario_paths() -> list[Path]:
    return SCENARIOS


def scenario_path(name: str) -> Path:
    """Path of a bundled scenario by stem, e.g. ``"paper_moving_target"``."""
    path = scenarios_dir() / f"{name}.toml"
    assert path.exists(), path
    return path
