"""Shared fixtures: paths of the bundled scenarios, and a short-run helper."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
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


def run_oavc(
    *args: str, env: dict | None = None, cwd: Path | None = None
) -> subprocess.CompletedProcess:
    """Run the ``oavc`` command as a user would, in a subprocess, with output captured.

    Without ``env`` the subprocess gets this environment with a throw-away HOME, so the caches
    matplotlib and rerun write land there, never in the checkout or the real home.
    """
    if env is None:
        env = dict(os.environ, HOME=tempfile.mkdtemp(prefix="oavc-home-"))
    return subprocess.run(
        [sys.executable, "-m", "oavc", *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=cwd,
        timeout=600,
    )
