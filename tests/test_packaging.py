"""Packaging: the wheel holds the whole package and its data, under ``oavc`` only; the dependency
ranges of pyproject.toml admit the exact versions of requirements.lock.

The wheel is built offline from a copy of the checkout (``--no-build-isolation``: the build backend
comes from the lock), installed with ``--target`` into a folder, and imported from there.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import tomllib
import zipfile
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]
LOCK = ROOT / "requirements.lock"
#: Source folder -> where its files land in the wheel (pyproject.toml [tool.setuptools.package-dir]).
LAYOUT = {
    "oavc": "oavc",
    "controllers": "oavc/controllers",
    "models": "oavc/data/models",
    "scenarios": "oavc/data/scenarios",
}
DATA_SUFFIXES = {".xml", ".toml", ".md", ".json"}
IGNORED = shutil.ignore_patterns(
    ".git",
    ".venv",
    "out",
    "build",
    "*.egg-info",
    "__pycache__",
    ".*_cache",
    ".hypothesis",
    ".cache",
)


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))


def _locked() -> dict[str, str]:
    pins = {}
    for line in LOCK.read_text(encoding="utf-8").splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            requirement = Requirement(line)
            (spec,) = requirement.specifier
            assert spec.operator == "==", line
            pins[canonicalize_name(requirement.name)] = spec.version
    return pins


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel of a copy of the checkout (built where the checkout stays untouched)."""
    tmp = tmp_path_factory.mktemp("wheel")
    source = tmp / "source"
    shutil.copytree(ROOT, source, ignore=IGNORED)
    command = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation"]
    command += ["--no-index", "--quiet", str(source), "-w", str(tmp / "dist")]
    proc = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    (path,) = (tmp / "dist").glob("oavc-*.whl")
    return path


def _expected_files() -> set[str]:
    """Every module and data file of the source folders, at its place in the wheel."""
    files = set()
    for folder, target in LAYOUT.items():
        for path in (ROOT / folder).rglob("*"):
            if "__pycache__" in path.parts or not path.is_file():
                continue
            if path.suffix == ".py" or (folder != "oavc" and path.suffix in DATA_SUFFIXES):
                files.add(f"{target}/{path.relative_to(ROOT / folder).as_posix()}")
    return files


def test_the_wheel_holds_every_module_and_data_file_under_oavc_only(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    missing = _expected_files() - names
    assert not missing, f"not in the wheel: {sorted(missing)}"
    tops = {name.split("/", 1)[0] for name in names}
    assert tops == {"oavc", wheel.name.split("-py3")[0] + ".dist-info"}, tops
    for needed in (
        "oavc/controllers/mpc.py",
        "oavc/data/models/quadrotor/quadrotor.xml",
        "oavc/data/scenarios/paper_moving_target.toml",
        "oavc/data/scenarios/scenario.schema.json",
        "oavc/env/policies/default.npz",  # the learned planner's default policy
    ):
        assert needed in names


def test_the_installed_wheel_imports_oavc_controllers_and_loads_its_scenarios(wheel, tmp_path):
    target = tmp_path / "site"
    install = [sys.executable, "-m", "pip", "install", "--no-deps", "--no-index", "--quiet"]
    proc = subprocess.run(
        [*install, "--target", str(target), str(wheel)], capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr
    assert not (target / "controllers").exists()
    assert sorted(p.name for p in (target / "oavc" / "controllers").glob("*.py"))
    script = (
        "import importlib.util, oavc, oavc.controllers.registry as r\n"
        "from oavc.paths import quadrotor_xml, scenarios_dir\n"
        "from oavc.scenario import load_scenario\n"
        "print(oavc.__file__)\n"
        "print(quadrotor_xml())\n"
        "print(load_scenario(scenarios_dir() / 'static_target.toml').name)\n"
        "print(importlib.util.find_spec('controllers'))\n"
        "print(sorted(r.names()))\n"
    )
    # -S: no site hooks, so the checkout's editable install cannot serve a module the wheel lacks
    paths = [str(target), *dict.fromkeys(sysconfig.get_paths()[k] for k in ("purelib", "platlib"))]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(paths))
    proc = subprocess.run(
        [sys.executable, "-S", "-c", script], capture_output=True, text=True, env=env, cwd=tmp_path
    )
    assert proc.returncode == 0, proc.stderr
    package, model, scenario, top_level, controllers = proc.stdout.splitlines()
    assert Path(package).is_relative_to(target) and Path(model).is_relative_to(target)
    assert Path(model).is_file() and scenario == "static_target" and top_level == "None"
    assert "'direct'" in controllers and "'mpc'" in controllers
    # and it flies: the bundled scenario by name, the model from the installed data
    run = [sys.executable, "-S", "-m", "oavc", "run", "static_target", "--duration", "0.1"]
    run += ["--no-record", "--quiet", "--out", str(tmp_path / "run")]
    env["HOME"] = str(tmp_path)  # caches of matplotlib and rerun, never in the real home
    proc = subprocess.run(run, capture_output=True, text=True, env=env, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "run" / "summary.json").is_file()


def test_dependencies_are_ranges_that_admit_the_locked_versions():
    project = _pyproject()["project"]
    assert project["requires-python"] == ">=3.11"
    pins = _locked()
    requirements = [*project["dependencies"], *project["optional-dependencies"]["dev"]]
    requirements += _pyproject()["build-system"]["requires"]
    for text in requirements:
        requirement = Requirement(text)
        name = canonicalize_name(requirement.name)
        assert all(spec.operator != "==" for spec in requirement.specifier), text
        assert name in pins, f"{name} is not in requirements.lock"
        assert requirement.specifier.contains(pins[name]), f"{text} excludes {pins[name]}"
    assert "distributed" in pins  # the dask[distributed] extra is locked too
