"""The geodesic field (oavc.geodesic), the oavc_geodesic planner and capture in the summary."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from oavc.errors import ScenarioError
from oavc.geodesic import FreeGrid, segments_clear
from oavc.planners import registry
from oavc.planners.base import PlannerInput
from oavc.planners.oavc_geodesic import cell_quadrature


def brute_force_lengths(free: np.ndarray, h: float, source: tuple[int, int]) -> np.ndarray:
    """Floyd-Warshall over the 8-connected free nodes, diagonals only past free axis neighbours."""
    nx, ny = free.shape
    nodes = list(itertools.product(range(nx), range(ny)))
    n = len(nodes)
    dist = np.full((n, n), np.inf)
    np.fill_diagonal(dist, 0.0)
    for a, (i, j) in enumerate(nodes):
        for b, (k, m) in enumerate(nodes):
            di, dj = k - i, m - j
            if a == b or max(abs(di), abs(dj)) != 1 or not (free[i, j] and free[k, m]):
                continue
            if di and dj and not (free[i + di, j] and free[i, j + dj]):
                continue
            dist[a, b] = h * math.hypot(di, dj)
    for via in range(n):
        dist = np.minimum(dist, dist[:, via : via + 1] + dist[via : via + 1, :])
    return dist[nodes.index(source)].reshape(nx, ny)


@pytest.mark.parametrize(
    "obstacles",
    [
        np.array([[2.0, 3.0, 0.3]]),  # one blocked node
        np.array([[2.0, y, 0.3] for y in range(0, 5)]),  # a wall with a way round at the top
        np.array([[2.0, 2.0, 0.3], [3.0, 3.0, 0.3]]),  # a blocked diagonal: no corner cutting
        np.array([[2.0, y, 0.3] for y in range(0, 6)]),  # a closed wall: the far side unreachable
    ],
    ids=["one-blocked", "wall-with-way-round", "blocked-diagonal", "closed-wall"],
)
def test_field_matches_brute_force_shortest_paths_on_a_6x6_grid(obstacles):
    grid = FreeGrid((0.0, 0.0, 5.0, 5.0), obstacles, inflation=0.0, resolution=1.0)
    assert grid.shape == (6, 6)
    assert grid.free.sum() == 36 - len(obstacles)
    field = grid.field([0.0, 0.0])
    expected = brute_force_lengths(grid.free, 1.0, (0, 0))
    np.testing.assert_allclose(field.nodes, expected, rtol=1e-12)


def test_closed_wall_leaves_the_far_side_at_infinity_and_a_way_round_is_longer():
    closed = FreeGrid((0, 0, 5, 5), np.array([[2.0, y, 0.3] for y in range(6)]), 0.0, 1.0)
    assert np.all(np.isinf(closed.field([0, 0]).nodes[3:, :]))
    open_ = FreeGrid((0, 0, 5, 5), np.array([[2.0, y, 0.3] for y in range(5)]), 0.0, 1.0)
    nodes = open_.field([0, 0]).nodes
    assert nodes[4, 0] > 4.0 + 1.0  # round the wall's top end, not straight across


def test_inflation_blocks_nodes_near_obstacles_and_the_arena_sides():
    grid = FreeGrid((0, 0, 2, 2), np.array([[1.0, 1.0, 0.2]]), inflation=0.15, resolution=0.1)
    xs = np.arange(21) * 0.1
    x, y = np.meshgrid(xs, xs, indexing="ij")
    expected = (
        (np.hypot(x - 1.0, y - 1.0) >= 0.35) & (x >= 0.15) & (x <= 1.85) & (y >= 0.15) & (y <= 1.85)
    )
    np.testing.assert_array_equal(grid.free, expected)


def test_distances_are_euclidean_in_sight_and_longer_behind_a_wall():
    wall = np.array([[x, 2.0, 0.2] for x in np.arange(0.0, 3.01, 0.2)])  # y = 2, x in [0, 3]
    grid = FreeGrid((0, 0, 5, 5), wall, inflation=0.1, resolution=0.05)
    source = np.array([1.0, 3.5])
    field = grid.field(source)
    seen = np.array([[4.5, 3.0], [2.0, 4.0], [0.2, 4.9]])
    np.testing.assert_allclose(
        field.distances(seen, sight=True), np.hypot(*(seen - source).T), rtol=1e-12
    )
    hidden = np.array([[1.0, 0.5]])
    # the way round the wall's east end at (3, 2) (inflated radius 0.3)
    way_round = math.hypot(3.3 - 1.0, 2.0 - 3.5) + math.hypot(3.3 - 1.0, 2.0 - 0.5)
    d = field.distances(hidden, sight=True)[0]
    assert not segments_clear(hidden, source, wall, 0.1)[0]
    assert way_round - 0.05 < d < way_round * 1.09 + 0.1  # octile paths: at most 8.2 % longer


def test_cell_quadrature_integrates_area_and_linear_moments_exactly():
    square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]])
    hexagon = np.array([[math.cos(a), math.sin(a)] for a in np.arange(6) * math.pi / 3]) + 5.0
    points, weights, owner = cell_quadrature([square, np.zeros((2, 2)), hexagon], 3)
    assert set(owner.tolist()) == {0, 2}
    hexagon_area = 1.5 * math.sqrt(3.0)
    for k, area, centroid in [(0, 2.0, [1.0, 0.5]), (2, hexagon_area, [5.0, 5.0])]:
        mine = owner == k
        assert weights[mine].sum() == pytest.approx(area)
        c = (weights[mine, None] * points[mine]).sum(axis=0) / weights[mine].sum()
        np.testing.assert_allclose(c, centroid, atol=1e-12)


def test_geodesic_planner_is_registered_for_the_contract_tests():
    assert "oavc_geodesic" in registry.names()
    assert registry.make("oavc_geodesic").obstacle_safe


def test_bad_option_is_reported_with_its_key():
    with pytest.raises(ScenarioError, match="planner.options.resolution"):
        registry.make("oavc_geodesic", {"resolution": 0.0})
    with pytest.raises(ScenarioError, match="planner.options.refresh"):
        registry.make("oavc_geodesic", {"refresh": 1.0})


def pocket_snapshot() -> PlannerInput:
    """Two agents in a U-shaped pocket open to the south, the target north of it."""
    side = np.arange(2.0, 6.51, 0.3)
    top = np.arange(3.0, 7.01, 0.3)
    obstacles = np.vstack(
        [
            np.column_stack([np.full_like(side, 3.0), side, np.full_like(side, 0.3)]),
            np.column_stack([np.full_like(side, 7.0), side, np.full_like(side, 0.3)]),
            np.column_stack([top, np.full_like(top, 6.5), np.full_like(top, 0.3)]),
        ]
    )
    positions = np.array([[4.2, 5.0], [5.8, 4.5]])
    return PlannerInput(
        positions=positions,
        obstacles=obstacles,
        bounds=(0.0, 0.0, 10.0, 10.0),
        means=np.tile([5.0, 8.8], (2, 1)),
        covariances=np.tile(0.05 * np.eye(2), (2, 1, 1)),
        agent_radius=0.14,
        neighbour_radius=0.19,
    )


def test_in_a_pocket_oavc_presses_on_and_the_geodesic_pull_heads_for_the_mouth():
    snapshot = pocket_snapshot()
    euclid = registry.make("oavc").plan(snapshot)
    geodesic = registry.make("oavc_geodesic").plan(snapshot)
    # same cells: the guarantee is the oavc one
    for a, b in zip(euclid.cells.vertices, geodesic.cells.vertices, strict=True):
        np.testing.assert_array_equal(a, b)
    moves_e = euclid.waypoints - snapshot.positions
    moves_g = geodesic.waypoints - snapshot.positions
    assert np.all(moves_e[:, 1] > 0.1)  # towards the pocket's closed north wall
    assert np.all(moves_g[:, 1] < -0.1)  # towards its open south side
    for k, (A, b) in enumerate(geodesic.cells.halfplanes):
        assert np.all(A @ geodesic.waypoints[k] <= b + 1e-12)


def test_where_no_path_exists_the_oavc_waypoints_stand():
    snapshot = pocket_snapshot()
    closed = np.vstack([snapshot.obstacles, [[x, 2.0, 0.3] for x in np.arange(3.0, 7.01, 0.3)]])
    snapshot = PlannerInput(**{**snapshot.__dict__, "obstacles": closed})
    euclid = registry.make("oavc").plan(snapshot)
    geodesic = registry.make("oavc_geodesic").plan(snapshot)
    np.testing.assert_array_equal(euclid.waypoints, geodesic.waypoints)


def test_the_field_is_shared_and_refreshed_only_when_the_estimate_moves():
    snapshot = pocket_snapshot()
    planner = registry.make("oavc_geodesic", {"refresh_distance": 0.2})
    planner.plan(snapshot)
    assert planner.fields_computed == 1  # one field for both agents (one shared estimate)
    nudged = PlannerInput(**{**snapshot.__dict__, "means": snapshot.means + [0.1, 0.0]})
    planner.plan(nudged)
    assert planner.fields_computed == 1
    moved = PlannerInput(**{**snapshot.__dict__, "means": snapshot.means + [0.5, 0.0]})
    planner.plan(moved)
    assert planner.fields_computed == 2


def test_u_trap_captures_with_the_geodesic_planner():
    from oavc.loop import run
    from oavc.paths import scenarios_dir
    from oavc.scenario import load_scenario

    scenario = load_scenario(
        scenarios_dir() / "u_trap.toml", duration=20.0, planner="oavc_geodesic"
    )
    summary = run(scenario, progress=False).summary
    assert summary.status == "ok" and summary.contacts == 0
    assert summary.capture_radius == 0.5
    assert summary.time_to_capture is not None and summary.time_to_capture < 20.0


def test_a_batch_takes_the_capture_radius_from_the_scenario_unless_given(tmp_path):
    from oavc.batch import plan_batch
    from oavc.paths import scenarios_dir

    path = tmp_path / "u.toml"
    text = (scenarios_dir() / "u_trap.toml").read_text()
    path.write_text(
        text.replace("repulsion_range = 1.0", "repulsion_range = 1.0\ncapture_radius = 0.3")
    )
    assert {s.capture_radius for s in plan_batch([path])} == {0.3}
    assert {s.capture_radius for s in plan_batch([path], capture_radius=0.8)} == {0.8}
