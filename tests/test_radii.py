"""Drones of different sizes (issue 14 item 3, README "Drones of different sizes"): heterogeneous
cells keep each pair's gap, the scaled quadrotor model, the ``[agents] radius`` key, and a short
mixed-size flight."""

from __future__ import annotations

import json
import subprocess
import sys

import mujoco
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from oavc.controllers.flight import FleetFlightController, FlightController, scaled_gains
from oavc.errors import ScenarioError
from oavc.geometry import compute_cells, compute_view_cells
from oavc.metrics import StepMetrics
from oavc.paths import quadrotor_xml
from oavc.plant import Plant
from oavc.scenario import load_scenario
from oavc.world import build_world, robot_collision_radius

BOUNDS = (0.0, 0.0, 6.0, 6.0)
R_CF = robot_collision_radius(mujoco.MjSpec.from_file(str(quadrotor_xml())))


def _random_world(rng, n, m):
    obstacles = np.column_stack([rng.uniform(0.5, 5.5, (m, 2)), rng.uniform(0.1, 0.6, m)]).reshape(
        -1, 3
    )
    agents = rng.uniform(0.3, 5.7, (n, 2))
    return agents, obstacles


@st.composite
def _heterogeneous(draw):
    seed = draw(st.integers(0, 2**32 - 1))
    n = draw(st.integers(2, 9))
    m = draw(st.integers(0, 6))
    rng = np.random.default_rng(seed)
    agents, obstacles = _random_world(rng, n, m)
    r_o = rng.uniform(0.03, 0.4, n)  # each agent's obstacle/arena margin
    r_a = r_o + rng.choice([0.0, 0.0, 0.05], n) * rng.random(n)  # its bisector margin
    kind = draw(st.sampled_from(["oavc", "bvc"]))
    return agents, obstacles, r_o, r_a, kind


@settings(max_examples=120, deadline=None)
@given(_heterogeneous())
def test_heterogeneous_cells_keep_each_pairs_gap_and_their_own_obstacle_margin(world):
    """Every point of cell i and of cell j are >= r_a,i + r_a,j apart (checked on the vertices
    with the pair's separating direction), every vertex of an OAVC cell is >= R + r_o,i from each
    obstacle centre, and every cell stays r_o,i inside the arena."""
    p, obstacles, r_o, r_a, kind = world
    gaps = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(len(p))
    assume(gaps.min() > 1e-6)
    cells = compute_cells(p, obstacles, BOUNDS, kind, r_o, neighbour_radius=r_a)
    for i, cell in enumerate(cells.vertices):
        if cells.empty[i]:
            continue
        assert np.all(cell >= np.array(BOUNDS[:2]) + r_o[i] - 1e-9)
        assert np.all(cell <= np.array(BOUNDS[2:]) - r_o[i] + 1e-9)
        if kind == "oavc":
            for x, y, radius in obstacles:
                assert np.hypot(*(cell - [x, y]).T).min() >= radius + r_o[i] - 1e-9
        for j in range(i + 1, len(p)):
            if cells.empty[j]:
                continue
            u = (p[j] - p[i]) / np.linalg.norm(p[j] - p[i])
            separation = (cells.vertices[j] @ u).min() - (cell @ u).max()
            assert separation >= r_a[i] + r_a[j] - 1e-9


@settings(max_examples=40, deadline=None)
@given(_heterogeneous())
def test_per_agent_views_and_subsets_give_the_same_heterogeneous_cells(world):
    p, obstacles, r_o, r_a, kind = world
    gaps = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(len(p))
    assume(gaps.min() > 1e-6)
    everyone = compute_cells(p, obstacles, BOUNDS, kind, r_o, neighbour_radius=r_a)
    views = compute_view_cells(
        np.broadcast_to(p, (len(p), *p.shape)), obstacles, BOUNDS, kind, r_o, neighbour_radius=r_a
    )
    for i in range(len(p)):
        one = compute_cells(p, obstacles, BOUNDS, kind, r_o, neighbour_radius=r_a, agents=[i])
        assert one.empty[0] == views.empty[i] == everyone.empty[i]
        np.testing.assert_allclose(one.vertices[0], everyone.vertices[i], atol=1e-12)
        np.testing.assert_allclose(views.vertices[i], everyone.vertices[i], atol=1e-12)


@pytest.mark.parametrize("kind", ["voronoi", "voronoi_obstacles", "bvc", "oavc"])
def test_equal_radii_given_per_agent_are_exactly_todays_cells(kind):
    rng = np.random.default_rng(3)
    p, obstacles = _random_world(rng, 12, 8)
    scalar = compute_cells(p, obstacles, BOUNDS, kind, 0.17, neighbour_radius=0.21)
    arrays = compute_cells(
        p, obstacles, BOUNDS, kind, np.full(12, 0.17), neighbour_radius=np.full(12, 0.21)
    )
    assert np.array_equal(scalar.empty, arrays.empty)
    for a, b in zip(scalar.vertices, arrays.vertices, strict=True):
        assert a.tobytes() == b.tobytes()
    for (A1, b1), (A2, b2) in zip(scalar.halfplanes, arrays.halfplanes, strict=True):
        assert A1.tobytes() == A2.tobytes() and b1.tobytes() == b2.tobytes()


def test_a_bisector_sits_half_the_sum_of_both_margins_inside_the_midpoint():
    p = np.array([[2.0, 3.0], [4.0, 3.0]])
    cells = compute_cells(
        p, np.zeros((0, 3)), BOUNDS, "oavc", [0.1, 0.3], neighbour_radius=[0.1, 0.3]
    )
    # d = 2: agent 0's edge at x = 2 + 1 - 0.2, agent 1's at x = 4 - 1 + 0.2
    assert cells.vertices[0][:, 0].max() == pytest.approx(2.8)
    assert cells.vertices[1][:, 0].min() == pytest.approx(3.2)
    with pytest.raises(ValueError, match="neighbour_radius"):
        compute_cells(p, np.zeros((0, 3)), BOUNDS, "oavc", [0.1, 0.3], neighbour_radius=[0.2, 0.2])
    with pytest.raises(ValueError, match="agent_radius"):
        compute_cells(p, np.zeros((0, 3)), BOUNDS, "oavc", [0.1, -0.3])
    with pytest.raises(ValueError, match="agent_radius"):
        compute_cells(p, np.zeros((0, 3)), BOUNDS, "oavc", [0.1, 0.2, 0.3])


# ------------------------------------------------------------ one-sided argument, per pair
V, T, DISC = 1.0, 0.05, 0.0025  # v_max (m/s), planner period (s), discretisation (m)


def _point_polygon(q, poly):
    """Distance from q to the convex counter-clockwise polygon (0 inside), m."""
    nxt = np.roll(poly, -1, axis=0)
    edges, rel = nxt - poly, q - poly
    if np.all(edges[:, 0] * rel[:, 1] - edges[:, 1] * rel[:, 0] >= -1e-12):
        return 0.0
    t = np.clip(np.einsum("ij,ij->i", rel, edges) / np.einsum("ij,ij->i", edges, edges), 0, 1)
    return float(np.linalg.norm(rel - t[:, None] * edges, axis=1).min())


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 6), st.sampled_from([0.0, 0.02, 0.1, 0.2]))
def test_one_sided_argument_with_per_pair_shifts_keeps_true_drones_apart(seed, n, age):
    """Cells from bounded-wrong views with each drone's own margin (README "Safety argument
    under imperfect knowledge", per pair): |x - q_j| >= d / 2 + (r_a,i + r_a,j) / 2 >= r_a,i +
    r_a,j for x in i's cell, so true drones i and j keep r_i + r_j when i stays within its
    allowance of its cell and j within eps + v_max (A + T) of i's view of it. The communication
    term uses the smallest tracking share (what the loop does)."""
    rng = np.random.default_rng(seed)
    eps = rng.choice([0.0, 0.005, 0.02])
    radius = rng.uniform(0.03, 0.3, n)
    tracking = 0.05 * np.maximum(1.0, radius / R_CF)
    comm = max(0.0, 0.5 * (V * (age + T) - tracking.min() - DISC))
    r_o = radius + tracking + DISC + eps
    r_a = r_o + comm
    true = rng.uniform(0.5, 5.5, (n, 2))
    gaps = np.linalg.norm(true[:, None] - true[None], axis=-1) + np.eye(n)
    assume(gaps.min() > 1e-3)
    obstacles = np.array([[3.0, 3.0, 0.3], [1.0, 5.0, 0.2]])
    for i in range(n):
        view = np.empty((n, 2))
        for j in range(n):
            bound = eps if i == j else eps + V * age
            angle = rng.uniform(0, 2 * np.pi)
            view[j] = true[j] + bound * np.array([np.cos(angle), np.sin(angle)])
        cell = compute_cells(view, obstacles, BOUNDS, "oavc", r_o, neighbour_radius=r_a, agents=[i])
        if cell.empty[0]:
            continue
        poly, allowance = cell.vertices[0], tracking[i] + DISC + eps
        for j in range(n):
            if j != i:
                gap = _point_polygon(true[j], poly) - allowance - V * T
                assert gap >= radius[i] + radius[j] - 1e-9
        for x, y, big_r in obstacles:
            assert _point_polygon(np.array([x, y]), poly) - allowance >= big_r + radius[i] - 1e-9


# ------------------------------------------------------------ clearances
def test_clearances_use_each_pairs_radii():
    rng = np.random.default_rng(5)
    p = rng.uniform(0, 4, (7, 2))
    obstacles = np.array([[1.0, 1.0, 0.3], [3.0, 2.0, 0.5]])
    radii = rng.uniform(0.03, 0.3, 7)
    metrics = StepMetrics(obstacles, radii, 7)
    A, b = np.zeros((7, 4, 2)), np.ones((7, 4))
    figures = metrics(np.column_stack([p, np.ones(7)]), np.zeros(2), A, b)
    pair = min(
        np.linalg.norm(p[i] - p[j]) - radii[i] - radii[j] for i in range(7) for j in range(i + 1, 7)
    )
    obstacle = min(
        np.hypot(*(p[i] - [x, y])) - r - radii[i] for i in range(7) for x, y, r in obstacles
    )
    assert figures.agent_clearance == pytest.approx(pair, abs=1e-12)
    assert figures.obstacle_clearance == pytest.approx(obstacle, abs=1e-12)
    numpy = StepMetrics(obstacles, radii, 7).figures_numpy(p, np.zeros(2), A, b)
    assert numpy.agent_clearance == pytest.approx(pair, abs=1e-12)


# ------------------------------------------------------------ the scaled model
def test_scaled_models_compile_with_the_stated_scaling_and_hover():
    radii = np.array([0.5, 1.0, 2.0, 4.0]) * R_CF
    starts = np.array([[0.0, 0.0], [2.0, 0.0], [4.0, 0.0], [6.0, 0.0]])
    world = build_world(
        (-2, -2, 9, 2), 1.0, np.zeros((0, 3)), starts, [0.0, 1.5], drone_radii=radii
    )
    np.testing.assert_allclose(world.drone_scales, [0.5, 1.0, 2.0, 4.0])
    plant = Plant(world)
    base = plant.fleet[1]
    for params, scale in zip(plant.fleet, world.drone_scales, strict=True):
        assert params.mass == pytest.approx(base.mass * scale**3, rel=1e-12)
        np.testing.assert_allclose(params.inertia, base.inertia * scale**5, rtol=1e-9)
        assert params.thrust_max == pytest.approx(base.thrust_max * scale**3, rel=1e-12)
        assert params.yaw_torque_coeff == pytest.approx(base.yaw_torque_coeff * scale, rel=1e-12)
        np.testing.assert_allclose(params.rotor_positions, base.rotor_positions * scale, rtol=1e-12)
        assert params.collision_radius == pytest.approx(base.collision_radius * scale, rel=1e-12)
        assert params.thrust_to_weight == pytest.approx(base.thrust_to_weight, rel=1e-12)
    np.testing.assert_allclose(plant.collision_radii, radii, rtol=1e-12)
    # the compiled bodies themselves (what MuJoCo flies)
    masses = world.model.body_subtreemass[world.drone_body_ids]
    np.testing.assert_allclose(masses / masses[1], world.drone_scales**3, rtol=1e-12)
    # held at each one's hover thrust, every drone stays put; flown by the fleet controller
    # with each one's gains, every drone holds its start
    plant.step(250)
    assert np.abs(plant.state().position[:, 2] - 1.0).max() < 1e-6
    plant.reset()
    controller = FleetFlightController(
        plant.fleet, world.drone_scales, 1.0, timestep=plant.timestep
    )
    assert controller.gains_of(3) == scaled_gains(controller.gains, 4.0)
    assert controller.gains_of(0) == controller.gains  # small drones keep the gains
    zeros = np.zeros((4, 2))
    for _ in range(1000):
        plant.command(controller(plant.state(), starts, zeros, zeros))
        plant.step()
    state = plant.state()
    assert np.abs(state.position[:, :2] - starts).max() < 1e-3
    assert np.abs(state.position[:, 2] - 1.0).max() < 1e-3
    assert not plant.new_contacts()


def test_the_fleet_controller_of_one_size_is_the_flight_controller():
    world = build_world((-2, -2, 4, 2), 1.0, np.zeros((0, 3)), [[0, 0], [2, 0]], [0, 1])
    plant = Plant(world)
    state = plant.state()
    refs = (np.array([[0.1, 0.0], [2.0, 0.2]]), np.zeros((2, 2)), np.zeros((2, 2)))
    fleet = FleetFlightController(plant.fleet, [1.0, 1.0], 1.0)
    single = FlightController(plant.params, 2, 1.0)
    assert len(fleet.controllers) == 1
    assert fleet(state, *refs).tobytes() == single(state, *refs).tobytes()


# ------------------------------------------------------------ the scenario key
SCENARIO = """
name = "radius_check"
duration = 1.0
seed = 0
[arena]
bounds = [0.0, 0.0, 4.0, 4.0]
[agents]
positions = [[1.0, 1.0], [3.0, 3.0]]
{radius}
[target]
position = [2.0, 2.0]
"""


@pytest.mark.parametrize(
    ("radius", "message"),
    [
        ("radius = [0.1, 0.2, 0.3]", "3 radii for 2 agents"),
        ("radius = [0.1]", "1 radii for 2 agents"),
        ("radius = -0.1", "must be in [0.03, 0.3] m"),
        ("radius = [0.1, 0.0]", "entry 1: must be in [0.03, 0.3] m"),
        ("radius = 0.5", "must be in [0.03, 0.3] m"),
        ("radius = nan", "must be in"),
        ('radius = [0.1, "big"]', "entry 1: expected a number"),
        ("radius = []", "empty list"),
    ],
)
def test_bad_radii_name_the_key(tmp_path, radius, message):
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO.format(radius=radius))
    with pytest.raises(ScenarioError) as caught:
        load_scenario(path)
    assert f"{path}: agents.radius: " in str(caught.value)
    assert message in str(caught.value)


def test_a_bad_radius_exits_2_with_one_line(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO.format(radius="radius = [0.1, 0.2, 0.3]"))
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "oavc",
            "run",
            str(path),
            "--no-record",
            "--out",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    assert "agents.radius" in proc.stderr and "Traceback" not in proc.stderr


def test_radius_forms(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO.format(radius="radius = 0.1"))
    assert load_scenario(path).agents.radii() == (0.1, 0.1)
    path.write_text(SCENARIO.format(radius="radius = [0.05, 0.2]"))
    assert load_scenario(path).agents.radii() == (0.05, 0.2)
    path.write_text(SCENARIO.format(radius=""))
    assert load_scenario(path).agents.radii() is None


# ------------------------------------------------------------ a short mixed-size flight
def test_a_short_mixed_size_flight_has_no_contact_and_per_pair_clearances(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run(
        [
            sys.executable, "-m", "oavc", "run", "scenarios/mixed_sizes.toml", "--duration", "3",
            "--no-record", "--quiet", "--out", str(out),
        ],
        capture_output=True,
        text=True,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "ok" and summary["contacts"] == 0
    with np.load(out / "trajectory.npz") as traj:
        radii, agents, obstacles = traj["agent_radius"], traj["agents"], traj["obstacles"]
        safety = traj["safety_radius"]
    n = summary["n_agents"]
    assert radii.shape == (n,) and safety.shape == (n,)
    np.testing.assert_allclose(radii, [0.05, 0.08, 0.11, 0.14, 0.17, 0.2], rtol=1e-12)
    assert summary["agent_radius"] == pytest.approx(0.2)
    np.testing.assert_allclose(summary["safety_margin"]["radii"], radii, rtol=1e-12)
    np.testing.assert_allclose(summary["safety_margin"]["bisector_shifts"], safety, rtol=1e-12)
    xy = agents[:, :, :2]
    i, j = np.triu_indices(n, 1)
    pair = np.linalg.norm(xy[:, i] - xy[:, j], axis=-1) - radii[i] - radii[j]
    surface = (
        np.linalg.norm(xy[:, :, None] - obstacles[None, None, :, :2], axis=-1)
        - obstacles[:, 2]
        - radii[None, :, None]
    )
    # the summary's minima are over every physics step, the trajectory is sampled
    assert 0.0 < summary["min_agent_clearance"] <= pair.min() + 1e-12
    assert 0.0 < summary["min_obstacle_clearance"] <= surface.min() + 1e-12


# ------------------------------------------------------------ contacts and the recording
def test_scaled_drones_touching_are_classified_by_owner():
    """Drone 1 (L = 3) overlaps a pillar and drone 2 (L = 0.5) overlaps drone 1's rotor disc:
    MuJoCo finds the contacts on the scaled geoms and the plant names the right drones."""
    radii = np.array([1.0, 3.0, 0.5]) * R_CF
    diagonal = np.array([1.0, 1.0]) / np.sqrt(2.0)  # the rotors sit on the diagonals
    one = np.array([3.0, 0.0])
    starts = np.array([[0.0, 0.0], one, one + 3.3 * R_CF * diagonal])  # 0.2 r overlap
    pillar = np.array([[*(one + (3 * R_CF + 0.25) * diagonal * [1, -1]), 0.3]])  # 5 cm into it
    world = build_world((-2, -2, 6, 2), 1.0, pillar, starts, [0.0, 1.5], drone_radii=radii)
    plant = Plant(world)
    plant.step()
    kinds = {(c.kind, c.drones, c.obstacle) for c in plant.new_contacts()}
    assert ("drone-obstacle", (1,), 0) in kinds
    assert ("drone-drone", (1, 2), None) in kinds
    assert not any(0 in drones for _, drones, _ in kinds)


def test_the_recording_draws_each_drone_at_its_size(tmp_path):
    from rerun.chunk import RrdReader

    from oavc.recording import Frame
    from oavc.rerun_recorder import RerunRecorder

    def body_extent(path, i):
        rows = [
            r
            for c in RrdReader(path)
            .stream()
            .filter(content=f"/world/drones/{i}/body", is_static=True)
            .to_chunks()
            for r in c.to_record_batch().to_pylist()
            if "LineStrips3D:strips" in r
        ]
        return max(np.abs(np.array(p)[:, :2]).max() for p in rows[0]["LineStrips3D:strips"])

    extents = []
    for scales in (None, [1.0, 2.5]):
        path = tmp_path / f"{scales}.rrd"
        recorder = RerunRecorder(path)
        info = {"scenario": "s", "seed": 0, "planner": "oavc"}
        recorder.begin(info | ({} if scales is None else {"drone_scales": scales}),
                       np.zeros((0, 3)), (0, 0, 4, 4), 1.0)  # fmt: skip
        recorder.frame(
            Frame(
                time=0.0, positions=np.array([[1.0, 1.0, 1.0], [3.0, 3.0, 1.0]]),
                quaternions=np.tile([1.0, 0, 0, 0], (2, 1)), target=np.array([2.0, 2.0]),
                estimate_mean=np.array([2.0, 2.0]), estimate_cov=np.eye(2) * 0.01,
            )
        )  # fmt: skip
        recorder.end({"status": "ok"})
        extents.append([body_extent(path, i) for i in range(2)])
    plain, scaled = extents
    assert plain[0] == plain[1] == pytest.approx(scaled[0])
    assert scaled[1] == pytest.approx(2.5 * scaled[0])


def test_the_fleet_controllers_compiled_call_is_one_flight_controller_per_size():
    radii = np.array([0.5, 2.0, 1.0, 2.0, 4.0]) * R_CF
    starts = np.column_stack([np.arange(5) * 2.0, np.zeros(5)])
    world = build_world((-2, -2, 11, 2), 1.0, np.zeros((0, 3)), starts, [0, 1.5], drone_radii=radii)
    plant = Plant(world)
    compiled, grouped = (
        FleetFlightController(plant.fleet, world.drone_scales, 1.0, timestep=plant.timestep)
        for _ in range(2)
    )
    assert len(compiled.controllers) == 4  # the two L = 2 drones share one
    rng = np.random.default_rng(0)
    for _ in range(300):
        state = plant.state()
        p_ref = starts + rng.normal(0.0, 0.3, (5, 2))  # large steps: rotors saturate
        v_ref, a_ref = rng.normal(0.0, 0.5, (5, 2)), rng.normal(0.0, 1.0, (5, 2))
        thrusts = compiled(state, p_ref, v_ref, a_ref)
        assert thrusts.tobytes() == grouped.call_groups(state, p_ref, v_ref, a_ref).tobytes()
        plant.command(thrusts)
        plant.step()
    with pytest.raises(ValueError, match="p_ref"):
        compiled(plant.state(), np.zeros((4, 2)), v_ref, a_ref)
