"""The learned planner and its pure parts: projection into a cell, observation, policy files."""

from __future__ import annotations

import json

import numpy as np
import pytest
import shapely
from conftest import run_oavc as oavc
from conftest import scenario_path
from hypothesis import given, settings
from hypothesis import strategies as st

from oavc.env.observation import KEYS, Interface, observe, waypoints_from_actions
from oavc.env.policy import DEFAULT_POLICY, Policy, PolicyError, load_policy
from oavc.env.projection import project_into_cell
from oavc.geometry import compute_cells
from oavc.planners import registry
from oavc.planners.base import CentroidPlanner, PlannerInput
from oavc.scenario import load_scenario, vary

BOUNDS = (0.0, 0.0, 10.0, 10.0)


@st.composite
def cell_and_point(draw):
    """A random OAVC cell (agents and pillars drawn at random) and a point anywhere near it."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    n, m = draw(st.integers(1, 8)), draw(st.integers(0, 12))
    positions = rng.uniform(0.5, 9.5, (n, 2))
    obstacles = np.column_stack([rng.uniform(0, 10, (m, 2)), rng.uniform(0.2, 1.0, m)])
    cells = compute_cells(positions, obstacles, BOUNDS, kind="oavc", agent_radius=0.15)
    point = np.array([draw(st.floats(-5, 15)), draw(st.floats(-5, 15))])
    i = draw(st.integers(0, n - 1))
    A, b = cells.halfplanes[i]
    return cells.vertices[i], A, b, point


@settings(max_examples=300, deadline=None)
@given(cell_and_point())
def test_projection_keeps_the_point_in_the_cell_and_is_the_nearest_point(case):
    vertices, A, b, point = case
    q = project_into_cell(point, vertices, A, b)
    if len(vertices) < 3:  # empty cell: nothing is inside, the point is returned
        np.testing.assert_array_equal(q, point)
        return
    assert np.all(A @ q <= b), "the projected point violates a half-plane"
    polygon = shapely.Polygon(vertices)
    inside = bool(np.all(A @ point <= b))
    if inside:
        np.testing.assert_array_equal(q, point)
    else:
        assert np.hypot(*(q - point)) == pytest.approx(
            polygon.exterior.distance(shapely.Point(point)), abs=1e-9
        )
        assert polygon.buffer(1e-9).contains(shapely.Point(q))


def _snapshot(seed=0, n=6, m=10, views=False):
    rng = np.random.default_rng(seed)
    obstacles = np.column_stack([rng.uniform(0, 10, (m, 2)), rng.uniform(0.3, 0.6, m)])
    cells = None
    while cells is None or cells.empty.any():
        positions = rng.uniform(0.5, 9.5, (n, 2))
        cells = compute_cells(positions, obstacles, BOUNDS, kind="oavc", agent_radius=0.15)
    view = None
    if views:
        view = np.repeat(positions[None], n, 0) + rng.normal(0, 0.05, (n, n, 2))
        view[np.arange(n), np.arange(n)] = positions
    return PlannerInput(
        positions=positions,
        obstacles=obstacles,
        bounds=BOUNDS,
        means=np.tile([5.0, 5.0], (n, 1)),
        covariances=np.tile(np.eye(2), (n, 1, 1)),
        agent_radius=0.15,
        velocities=rng.normal(size=(n, 2)),
        views=view,
    )


def test_observation_shapes_masks_and_frames():
    interface = Interface(max_halfplanes=3, max_neighbours=2, neighbour_range=4.0)
    snapshot = _snapshot(views=True)
    out = CentroidPlanner("oavc", "oavc", True).plan(snapshot)
    obs = observe(snapshot, out, interface)
    assert set(obs) == set(KEYS)
    for key, shape in interface.shapes().items():
        assert obs[key].shape == (6, *shape) and obs[key].dtype == np.float32
    for i in range(6):
        p = snapshot.positions[i]
        A, b = out.cells.halfplanes[i]
        rows = int(obs["cell_mask"][i].sum())
        assert rows == min(3, len(b))
        nearest = np.sort(b - A @ p)[:rows]  # the nearest edges, nearest first
        np.testing.assert_allclose(obs["cell_distances"][i, :rows], nearest, rtol=1e-6)
        np.testing.assert_allclose(obs["centroid"][i], out.centroids[i] - p, atol=1e-6)
        offsets = np.delete(snapshot.views[i], i, 0) - p  # from the agent's own view
        near = np.sort(np.hypot(*offsets.T))
        count = int(obs["neighbour_mask"][i].sum())
        assert count == min(2, int((near <= 4.0).sum()))
        np.testing.assert_allclose(
            np.hypot(*obs["neighbours"][i, :count].T), near[:count], rtol=1e-6
        )
        assert not obs["neighbours"][i, count:].any()
    np.testing.assert_allclose(obs["velocity"], snapshot.velocities, rtol=1e-6)


def test_the_observation_keeps_only_neighbours_within_the_sensing_range():
    from dataclasses import replace

    interface = Interface(max_halfplanes=3, max_neighbours=5, neighbour_range=20.0)
    snapshot = replace(_snapshot(views=True), sensing_radius=3.0)
    out = CentroidPlanner("oavc", "oavc", True).plan(snapshot)
    obs = observe(snapshot, out, interface)
    for i in range(6):
        offsets = np.delete(snapshot.views[i], i, 0) - snapshot.positions[i]
        within = int((np.hypot(*offsets.T) <= 3.0).sum())
        assert int(obs["neighbour_mask"][i].sum()) == min(5, within)
    assert obs["neighbour_mask"].sum() < 6 * 5  # some neighbour was beyond 3 m


def test_the_training_example_refuses_bad_options_without_a_traceback():
    import subprocess
    import sys

    for args in (["--popsize", "0"], ["--duration", "-1"], ["--scenario", "nope"]):
        proc = subprocess.run(
            [sys.executable, "-m", "oavc.env.train", *args, "--out", "/nonexistent/x"],
            capture_output=True, text=True,
        )  # fmt: skip
        assert proc.returncode == 2, proc.stderr
        assert "Traceback" not in proc.stderr  # argparse: its usage, then the one error line
        assert proc.stderr.strip().splitlines()[-1].startswith("python -m oavc.env.train: error:")


def test_actions_become_waypoints_inside_the_cells():
    snapshot = _snapshot(seed=3)
    out = CentroidPlanner("oavc", "oavc", True).plan(snapshot)
    interface = Interface(step=50.0)  # far outside every cell
    for actions in (np.ones((6, 2)), -np.ones((6, 2)), np.full((6, 2), np.nan)):
        waypoints = waypoints_from_actions(snapshot, out, actions, interface)
        for i, (A, b) in enumerate(out.cells.halfplanes):
            assert np.all(A @ waypoints[i] <= b)
    zero = waypoints_from_actions(snapshot, out, np.full((6, 2), np.nan), interface)
    np.testing.assert_array_equal(zero, snapshot.positions)  # NaN counts as "stay"


def test_policy_files_round_trip(tmp_path):
    interface = Interface(max_halfplanes=4, max_neighbours=1, step=0.5)
    policy = Policy.linear(("centroid", "cell_distances"), np.arange(14.0) / 10, interface)
    path = tmp_path / "p.npz"
    policy.save(path)
    again = load_policy(path)
    assert again.interface == interface and again.inputs == policy.inputs
    obs = {"centroid": np.ones((3, 2)), "cell_distances": np.ones((3, 4))}
    np.testing.assert_array_equal(again.act(obs), policy.act(obs))
    assert np.all(np.abs(again.act(obs)) <= 1.0)


@pytest.mark.parametrize(
    "change, message",
    [
        ({"format": np.array("other/9")}, "format must be"),
        ({"inputs": np.array(["centroid", "nope"])}, "inputs must name observation keys"),
        ({"weights_0": np.ones((3, 2))}, "layer 0"),
        ({"biases_0": np.array([np.nan, 0.0])}, "non-finite"),
        ({"step": np.array(-1.0)}, "step must be"),
        ({"input_scale": np.zeros(2)}, "input_scale must be finite and > 0"),
    ],
)
def test_malformed_policy_files_are_refused_by_name(tmp_path, change, message):
    good = Policy.linear(("centroid",), np.zeros(6), Interface())
    good.save(tmp_path / "good.npz")
    with np.load(tmp_path / "good.npz") as data:
        arrays = {k: data[k] for k in data.files} | change
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(PolicyError, match=message) as info:
        load_policy(tmp_path / "bad.npz")
    assert "bad.npz" in str(info.value)


def test_the_shipped_policy_loads_and_the_planner_is_registered():
    policy = load_policy(DEFAULT_POLICY)
    assert DEFAULT_POLICY.stat().st_size < 20_000 and policy.n_parameters < 1000
    assert "learned" in registry.names()
    assert registry.make("learned").obstacle_safe


def test_learned_planner_flies_in_oavc_run(tmp_path):
    out = tmp_path / "run"
    proc = oavc(
        "run", str(scenario_path("paper_moving_target")), "--planner", "learned",
        "--duration", "2", "--out", str(out), "--no-record", "--quiet",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["planner"] == "learned" and summary["status"] == "ok"
    assert summary["contacts"] == 0 and summary["cell_exits"] == 0


@pytest.mark.parametrize("content", [None, b"not a zip file at all"])
def test_a_bad_policy_file_exits_2_naming_the_file_and_the_key(tmp_path, content):
    policy = tmp_path / "policy.npz"
    if content is not None:
        policy.write_bytes(content)
    base = load_scenario(scenario_path("static_target"))
    variant = vary(base, {"planner.name": "learned", "planner.options": {"policy": str(policy)}})
    scenario = tmp_path / "s.toml"
    scenario.write_text(variant.text)
    proc = oavc(
        "run", str(scenario), "--duration", "0.2", "--no-record", "--out", str(tmp_path / "o")
    )
    assert proc.returncode == 2, proc.stderr
    line = proc.stderr.strip()
    assert len(line.splitlines()) == 1 and "Traceback" not in line
    assert f"{scenario}: planner.options.policy:" in line and str(policy) in line
    assert not (tmp_path / "o").exists()
