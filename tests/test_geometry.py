"""Cells of every kind: defined behaviour at the edges, and properties on random worlds."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from oavc import geometry
from oavc.geometry import KINDS, cell_halfplanes, cells, compute_cells

BOUNDS = (0.0, 0.0, 8.0, 6.0)
TOL = 1e-9


def random_world(rng, n_agents, n_obstacles, agent_radius, bounds=BOUNDS, margin=0.05):
    """Overlapping random obstacles and agents placed clear of them, of each other and the walls.

    Agents keep more than ``R_j + agent_radius`` from obstacle centres, ``2 agent_radius`` from
    each other and ``agent_radius`` from the walls (plus ``margin``), so every cell contains its
    agent.
    """
    xmin, ymin, xmax, ymax = bounds
    centres = rng.uniform((xmin, ymin), (xmax, ymax), size=(n_obstacles, 2))
    obstacles = np.column_stack([centres, rng.uniform(0.2, 0.8, n_obstacles)])
    inner = agent_radius + margin
    agents = []
    for _ in range(4000):
        if len(agents) == n_agents:
            break
        q = rng.uniform((xmin + inner, ymin + inner), (xmax - inner, ymax - inner))
        clear_obstacles = np.all(
            np.hypot(*(obstacles[:, :2] - q).T) > obstacles[:, 2] + agent_radius + margin
        )
        clear_agents = all(np.hypot(*(q - a)) > 2 * agent_radius + margin for a in agents)
        if clear_obstacles and clear_agents:
            agents.append(q)
    return np.array(agents).reshape(-1, 2), obstacles


def polygon(vertices):
    return shapely.Polygon(vertices)


def halfplane_reference(p, obstacles, bounds, kind, agent_radius):
    """Each cell clipped with shapely, one large quad per half-plane (an independent reference)."""
    xmin, ymin, xmax, ymax = bounds
    r = agent_radius
    out = []
    for i, p_i in enumerate(p):
        cell = shapely.box(xmin + r, ymin + r, xmax - r, ymax - r)
        rows = []
        for k, p_k in enumerate(p):
            if k != i:
                shift = 0.0 if kind in ("voronoi", "voronoi_obstacles") else r
                rows.append((p_k, 0.5 * np.hypot(*(p_k - p_i)) - shift))
        for x, y, radius in obstacles if kind != "voronoi" else []:
            d = np.hypot(x - p_i[0], y - p_i[1])
            if kind == "oavc":
                rows.append((np.array([x, y]), d - radius - r))
            else:
                rows.append((np.array([x, y]), d / 2 - (r if kind == "bvc" else 0.0)))
        for site, h in rows:
            u = (site - p_i) / np.hypot(*(site - p_i))
            foot, along, big = p_i + h * u, np.array([-u[1], u[0]]), 1e3
            quad = [foot + big * along, foot - big * along, foot - big * (along + u)]
            cell = cell.intersection(shapely.Polygon([*quad, foot + big * (along - u)]))
        out.append(cell)
    return out


def is_convex_ccw(vertices):
    edges = np.roll(vertices, -1, axis=0) - vertices
    turn = (
        edges[:, 0] * np.roll(edges, -1, axis=0)[:, 1] - edges[:, 1] * np.roll(edges, -1, 0)[:, 0]
    )
    return bool(np.all(turn > 0.0))


def contains(vertices, q, tol=TOL):
    edges = np.roll(vertices, -1, axis=0) - vertices
    rel = q - vertices
    return bool(np.all(edges[:, 0] * rel[:, 1] - edges[:, 1] * rel[:, 0] >= -tol))


# ---------------------------------------------------------------- defined behaviour


@pytest.mark.parametrize("kind", KINDS)
def test_one_agent_gets_the_shrunken_arena(kind):
    (cell,) = cells([[3.0, 2.0]], [], BOUNDS, kind=kind, agent_radius=0.5)
    assert polygon(cell).symmetric_difference(shapely.box(0.5, 0.5, 7.5, 5.5)).area < 1e-12
    assert len(cell) == 4 and is_convex_ccw(cell)


def test_no_obstacles_empty_list_and_empty_array_agree():
    p = np.array([[1.0, 1.0], [5.0, 4.0], [6.5, 1.5]])
    from_list = cells(p, [], BOUNDS, agent_radius=0.2)
    from_array = cells(p, np.zeros((0, 3)), BOUNDS, agent_radius=0.2)
    for a, b in zip(from_list, from_array, strict=True):
        np.testing.assert_array_equal(a, b)
    total = sum(polygon(c).area for c in cells(p, [], BOUNDS))
    assert total == pytest.approx(48.0, rel=1e-12)


def test_collinear_agents_split_the_arena_into_strips():
    p = np.array([[1.0, 3.0], [2.0, 3.0], [4.0, 3.0], [7.0, 3.0]])
    expected_x = [(0.0, 1.5), (1.5, 3.0), (3.0, 5.5), (5.5, 8.0)]
    for cell, (x0, x1) in zip(cells(p, [], BOUNDS, kind="voronoi"), expected_x, strict=True):
        assert len(cell) == 4
        assert polygon(cell).symmetric_difference(shapely.box(x0, 0, x1, 6)).area < 1e-12


@pytest.mark.parametrize("gap", [-0.4, 0.0], ids=["overlapping", "tangent"])
def test_overlapping_and_tangent_obstacles_are_kept_at_their_inflated_distance(gap):
    r_s = 0.15
    obstacles = np.array([[4.0, 3.0, 1.0], [5.6 + gap, 3.0, 0.6]])
    p = np.array([[4.6, 4.6], [2.0, 2.0], [6.5, 1.0]])
    cell_set = compute_cells(p, obstacles, BOUNDS, agent_radius=r_s)
    assert not cell_set.empty.any()
    for vertices, (a, b), sources in zip(
        cell_set.vertices, cell_set.halfplanes, cell_set.sources, strict=True
    ):
        for x, y, radius in obstacles:
            assert polygon(vertices).distance(shapely.Point(x, y)) >= radius + r_s - TOL
        for row in np.flatnonzero((sources >= 0) & (sources < len(obstacles))):
            x, y, radius = obstacles[sources[row]]
            assert abs(a[row] @ [x, y] - b[row]) == pytest.approx(radius + r_s, abs=1e-12)
    # the agent between the two circles is bounded by both of them
    assert {0, 1} <= set(cell_set.sources[0].tolist())


@pytest.mark.parametrize("kind", ["oavc", "bvc"])
def test_agent_closer_to_obstacle_than_agent_radius_gets_an_empty_cell(kind):
    obstacles = np.array([[4.0, 3.0, 1.0]])
    r_s = 0.3
    distance = 1.0 + r_s - 0.01 if kind == "oavc" else 2 * r_s - 0.01
    p = np.array([[4.0 + distance, 3.0], [1.0, 1.0]])
    cell_set = compute_cells(p, obstacles, BOUNDS, kind=kind, agent_radius=r_s)
    assert cell_set.vertices[0].shape == (0, 2)
    assert cell_set.halfplanes[0][0].shape == (0, 2) and cell_set.halfplanes[0][1].shape == (0,)
    assert cell_set.empty.tolist() == [True, False]
    assert polygon(cell_set.vertices[1]).area > 1.0


def test_agent_inside_an_obstacle_or_at_its_centre():
    obstacles = np.array([[4.0, 3.0, 1.0]])
    p = np.array([[4.2, 3.0], [4.0, 3.0]])
    assert [len(c) for c in cells(p, obstacles, BOUNDS, kind="oavc")] == [0, 0]
    by_sites = cells(p, obstacles, BOUNDS, kind="voronoi_obstacles")
    assert len(by_sites[0]) >= 3 and len(by_sites[1]) == 0
    assert all(len(c) >= 3 for c in cells(p, obstacles, BOUNDS, kind="voronoi"))


def test_agents_closer_than_twice_the_radius_get_empty_buffered_cells():
    p = np.array([[2.0, 2.0], [2.5, 2.0], [6.0, 4.0]])
    for kind in ("oavc", "bvc"):
        sizes = [len(c) for c in cells(p, [], BOUNDS, kind=kind, agent_radius=0.3)]
        assert sizes[0] == sizes[1] == 0 and sizes[2] >= 3
    assert all(len(c) >= 3 for c in cells(p, [], BOUNDS, kind="voronoi", agent_radius=0.3))


def test_coincident_agents_raise_naming_the_indices():
    p = np.array([[1.0, 1.0], [2.0, 2.0], [3.0, 3.0], [2.0, 2.0]])
    with pytest.raises(ValueError, match=r"agents 1 and 3 coincide at \(2, 2\)"):
        cells(p, [], BOUNDS)


@pytest.mark.parametrize("kind", KINDS)
def test_agents_on_the_arena_boundary(kind):
    p = np.array([[0.0, 3.0], [8.0, 6.0], [4.0, 3.0]])
    plain = compute_cells(p, [], BOUNDS, kind=kind)
    for i, vertices in enumerate(plain.vertices):
        assert polygon(vertices).area > 1.0 and is_convex_ccw(vertices)
        assert contains(vertices, p[i])
    shrunk = compute_cells(p, [], BOUNDS, kind=kind, agent_radius=0.1)
    assert shrunk.empty.tolist() == [True, True, False]


def test_arena_narrower_than_the_agent_diameter_leaves_no_cell():
    assert [len(c) for c in cells([[1.0, 0.5]], [], (0, 0, 2, 1), agent_radius=0.5)] == [0]
    assert [len(c) for c in cells([[1.0, 0.5]], [], (0, 0, 2, 1), agent_radius=0.6)] == [0]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (([[np.nan, 1.0]], [], BOUNDS), "finite"),
        (([[1.0, 1.0]], [[2.0, np.inf, 1.0]], BOUNDS), "finite"),
        (([[1.0, 1.0, 1.0]], [], BOUNDS), r"shape \(n, 2\)"),
        (([[1.0, 1.0]], [[2.0, 2.0]], BOUNDS), r"shape \(m, 3\)"),
        (([[1.0, 1.0]], [], (0, 0, 8)), "xmin, ymin, xmax, ymax"),
        (([[1.0, 1.0]], [], (8, 0, 0, 6)), "xmin < xmax"),
        (([[1.0, 1.0]], [[2.0, 2.0, -1.0]], BOUNDS), "radii"),
    ],
)
def test_bad_input_raises_value_error(args, message):
    with pytest.raises(ValueError, match=message):
        cells(*args)


def test_bad_options_raise_value_error():
    with pytest.raises(ValueError, match="unknown cell kind"):
        cells([[1.0, 1.0]], [], BOUNDS, kind="power")
    with pytest.raises(ValueError, match="agent_radius"):
        cells([[1.0, 1.0]], [], BOUNDS, agent_radius=-0.1)
    with pytest.raises(ValueError, match="sensing_radius"):
        cells([[1.0, 1.0]], [], BOUNDS, sensing_radius=0.0)


def test_halfplanes_match_the_vertices_edge_by_edge():
    rng = np.random.default_rng(7)
    p, obstacles = random_world(rng, 8, 12, 0.2)
    cell_set = compute_cells(p, obstacles, BOUNDS, agent_radius=0.2)
    listed = cell_halfplanes(p, obstacles, BOUNDS, agent_radius=0.2)
    for vertices, (a, b), (a2, b2) in zip(
        cell_set.vertices, cell_set.halfplanes, listed, strict=True
    ):
        np.testing.assert_array_equal(a, a2)
        np.testing.assert_array_equal(b, b2)
        np.testing.assert_allclose(np.hypot(a[:, 0], a[:, 1]), 1.0, atol=1e-14)
        assert np.all(vertices @ a.T <= b + 1e-9)
        # row e supports the edge from vertex e to vertex e + 1
        tight_start = np.einsum("ex,ex->e", a, vertices) - b
        tight_end = np.einsum("ex,ex->e", a, np.roll(vertices, -1, axis=0)) - b
        np.testing.assert_allclose(tight_start, 0.0, atol=1e-9)
        np.testing.assert_allclose(tight_end, 0.0, atol=1e-9)


def test_sources_name_the_agents_and_obstacles_that_bound_the_cell():
    p = np.array([[1.0, 3.0], [3.0, 3.0]])
    obstacles = np.array([[1.0, 5.0, 0.5], [7.0, 1.0, 0.3]])
    cell_set = compute_cells(p, obstacles, BOUNDS)
    assert sorted(cell_set.sources[0].tolist()) == [-1, -1, 0, 3]
    assert {1, 2} <= set(cell_set.sources[1].tolist())


# ---------------------------------------------------------------- properties on random worlds

worlds = st.fixed_dictionaries(
    {
        "seed": st.integers(0, 2**32 - 1),
        "n_agents": st.integers(1, 12),
        "n_obstacles": st.integers(0, 15),
        "agent_radius": st.sampled_from([0.0, 0.05, 0.2, 0.35]),
    }
)


def make(world):
    rng = np.random.default_rng(world["seed"])
    return random_world(rng, world["n_agents"], world["n_obstacles"], world["agent_radius"])


@settings(max_examples=60, deadline=None)
@given(world=worlds, kind=st.sampled_from(KINDS))
def test_cells_are_convex_ccw_contain_their_agent_and_stay_in_the_shrunken_arena(world, kind):
    p, obstacles = make(world)
    r_s = world["agent_radius"]
    arena = shapely.box(r_s, r_s, BOUNDS[2] - r_s, BOUNDS[3] - r_s).buffer(TOL)
    for i, vertices in enumerate(cells(p, obstacles, BOUNDS, kind=kind, agent_radius=r_s)):
        if kind in ("voronoi_obstacles", "bvc") and len(vertices) == 0:
            # obstacle centres act as sites: allowed only if p_i is within 2 r_s of one
            assert np.min(np.hypot(*(obstacles[:, :2] - p[i]).T)) <= 2 * r_s
            continue
        assert len(vertices) >= 3 and is_convex_ccw(vertices)
        assert contains(vertices, p[i])
        assert arena.contains(polygon(vertices))


@settings(max_examples=60, deadline=None)
@given(world=worlds, kind=st.sampled_from(KINDS))
def test_cells_equal_an_independent_shapely_clip(world, kind):
    p, obstacles = make(world)
    r_s = world["agent_radius"]
    ours = cells(p, obstacles, BOUNDS, kind=kind, agent_radius=r_s)
    reference = halfplane_reference(p, obstacles, BOUNDS, kind, r_s)
    for vertices, expected in zip(ours, reference, strict=True):
        if len(vertices) == 0:
            assert expected.area < 1e-9 or kind in ("voronoi_obstacles", "bvc")
            continue
        assert polygon(vertices).symmetric_difference(expected).area < 1e-9


@settings(max_examples=50, deadline=None)
@given(world=worlds, kind=st.sampled_from(["oavc", "bvc"]))
def test_buffered_cells_are_twice_the_agent_radius_apart(world, kind):
    p, obstacles = make(world)
    r_s = world["agent_radius"]
    shapes = [
        polygon(v) for v in cells(p, obstacles, BOUNDS, kind=kind, agent_radius=r_s) if len(v)
    ]
    for i in range(len(shapes)):
        for k in range(i + 1, len(shapes)):
            assert shapes[i].distance(shapes[k]) >= 2 * r_s - TOL


@settings(max_examples=60, deadline=None)
@given(world=worlds)
def test_oavc_cells_clear_every_inflated_obstacle_and_touch_them_tangentially(world):
    p, obstacles = make(world)
    r_s = world["agent_radius"]
    cell_set = compute_cells(p, obstacles, BOUNDS, agent_radius=r_s)
    assert not cell_set.empty.any()
    m = len(obstacles)
    for vertices, (a, b), sources in zip(
        cell_set.vertices, cell_set.halfplanes, cell_set.sources, strict=True
    ):
        shape = polygon(vertices)
        for x, y, radius in obstacles:
            assert shape.distance(shapely.Point(x, y)) >= radius + r_s - TOL
        for row in np.flatnonzero((sources >= 0) & (sources < m)):
            x, y, radius = obstacles[sources[row]]
            assert abs(a[row] @ [x, y] - b[row]) == pytest.approx(radius + r_s, abs=1e-9)


@settings(max_examples=40, deadline=None)
@given(world=worlds)
def test_oavc_without_obstacles_is_bvc_and_without_radius_is_voronoi(world):
    p, _ = make(world)
    r_s = world["agent_radius"]
    for a, b in zip(
        cells(p, [], BOUNDS, kind="oavc", agent_radius=r_s),
        cells(p, [], BOUNDS, kind="bvc", agent_radius=r_s),
        strict=True,
    ):
        np.testing.assert_allclose(a, b, atol=1e-12)
    for a, b in zip(
        cells(p, [], BOUNDS, kind="oavc"), cells(p, [], BOUNDS, kind="voronoi"), strict=True
    ):
        np.testing.assert_allclose(a, b, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(world=worlds)
def test_voronoi_matches_shapely_voronoi_polygons(world):
    p, _ = make(world)
    if len(p) < 2:
        return
    arena = shapely.box(*BOUNDS)
    diagram = shapely.voronoi_polygons(shapely.MultiPoint(p), extend_to=arena, ordered=True)
    for vertices, region in zip(cells(p, [], BOUNDS, kind="voronoi"), diagram.geoms, strict=True):
        expected = region.intersection(arena)
        assert polygon(vertices).symmetric_difference(expected).area < 1e-9


@settings(max_examples=40, deadline=None)
@given(world=worlds)
def test_voronoi_obstacles_is_the_voronoi_of_agents_and_centres(world):
    p, obstacles = make(world)
    sites = np.concatenate([p, obstacles[:, :2]])
    with_sites = cells(p, obstacles, BOUNDS, kind="voronoi_obstacles")
    plain = cells(sites, [], BOUNDS, kind="voronoi")[: len(p)]
    for a, b in zip(with_sites, plain, strict=True):
        assert polygon(a).symmetric_difference(polygon(b)).area < 1e-9


def test_cell_comparison_figure(tmp_path):
    from oavc.figures import cell_comparison_figure

    path = tmp_path / "cells.png"
    result = cell_comparison_figure(path, seed=3)
    assert path.stat().st_size > 10_000
    assert result["oavc_cells_intersecting_obstacles"] == 0
    assert result["voronoi_cells_intersecting_obstacles"] >= 1
    ratios = np.asarray(result["area_ratio"])
    assert ratios.shape == (8,) and np.all(ratios > 0)


@settings(max_examples=8, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    kind=st.sampled_from(KINDS),
    agent_radius=st.sampled_from([0.0, 0.1]),
    sensing_radius=st.sampled_from([None, 1.5, 4.0]),
)
def test_many_agents_via_kd_trees_equal_the_all_pairs_cells(
    seed, kind, agent_radius, sensing_radius, monkeypatch_module
):
    """Above the all-pairs size limit candidates come from k-d trees: same cells, exactly."""
    rng = np.random.default_rng(seed)
    bounds = (0.0, 0.0, 30.0, 30.0)
    p, obstacles = random_world(rng, 130, 220, agent_radius, bounds=bounds)
    large = np.array([[15.0, -18.0, 20.0], [45.0, 15.0, 16.0]])  # far centres, near surfaces
    keep = np.all(np.hypot(*(p[:, None, :] - large[None, :, :2]).transpose(2, 0, 1)) > 20.3, 1)
    p, obstacles = p[keep], np.concatenate([obstacles, large])
    args = (p, obstacles, bounds, kind, agent_radius, sensing_radius)
    assert len(p) * (len(p) + len(obstacles)) > geometry._DENSE_LIMIT
    via_trees = compute_cells(*args)
    with monkeypatch_module.context() as patch:
        patch.setattr(geometry, "_DENSE_LIMIT", 10**12)
        all_pairs = compute_cells(*args)
    np.testing.assert_array_equal(via_trees.empty, all_pairs.empty)
    for a, b, s_a, s_b in zip(
        via_trees.vertices, all_pairs.vertices, via_trees.sources, all_pairs.sources, strict=True
    ):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(s_a, s_b)


@pytest.fixture(scope="module")
def monkeypatch_module():
    with pytest.MonkeyPatch.context() as patch:
        yield patch


# ---------------------------------------------------------------- obstacle sets and many candidates


def assert_same_cells(a, b):
    np.testing.assert_array_equal(a.empty, b.empty)
    for field in ("vertices", "sources"):
        for x, y in zip(getattr(a, field), getattr(b, field), strict=True):
            np.testing.assert_array_equal(x, y)
    for (a_x, b_x), (a_y, b_y) in zip(a.halfplanes, b.halfplanes, strict=True):
        np.testing.assert_array_equal(a_x, a_y)
        np.testing.assert_array_equal(b_x, b_y)


@settings(max_examples=25, deadline=None)
@given(
    world=worlds,
    sensing_radius=st.sampled_from([None, 1.5]),
)
def test_an_obstacle_set_reused_across_kinds_and_radii_gives_the_array_cells(world, sensing_radius):
    p, obstacles = make(world)
    obstacle_set = geometry.ObstacleSet(obstacles)
    for kind in KINDS:  # one set, several kinds, radii and agent counts: no stale constants
        for radius, agents in ((world["agent_radius"], p), (0.0, p[: max(1, len(p) // 2)])):
            args = (BOUNDS, kind, radius, sensing_radius)
            assert_same_cells(
                compute_cells(agents, obstacle_set, *args), compute_cells(agents, obstacles, *args)
            )


def test_obstacle_set_validates_and_is_read_only():
    obstacles = [[2.0, 1.0, 0.5], [4.0, 3.0, 0.25]]
    obstacle_set = geometry.ObstacleSet(obstacles)
    assert len(obstacle_set) == 2
    assert geometry.ObstacleSet.from_array(obstacle_set) is obstacle_set
    np.testing.assert_array_equal(obstacle_set.array, obstacles)
    with pytest.raises(ValueError):
        obstacle_set.array[0, 2] = 9.0
    assert len(geometry.ObstacleSet(None)) == 0 and len(geometry.ObstacleSet([])) == 0
    for bad, message in (
        ([[2.0, 2.0]], r"shape \(m, 3\)"),
        ([[2.0, np.nan, 1.0]], "finite"),
        ([[2.0, 2.0, -1.0]], "radii"),
    ):
        with pytest.raises(ValueError, match=message):
            geometry.ObstacleSet(bad)


def test_obstacle_set_copies_its_input():
    obstacles = np.array([[4.0, 3.0, 1.0]])
    obstacle_set = geometry.ObstacleSet(obstacles)
    before = cells([[1.0, 3.0]], obstacle_set, BOUNDS)
    obstacles[0, 0] = 1.5  # the caller's array changes; the set does not
    np.testing.assert_array_equal(cells([[1.0, 3.0]], obstacle_set, BOUNDS)[0], before[0])


def test_planner_caches_the_obstacle_set_but_never_serves_it_stale():
    from oavc.planners import registry
    from oavc.planners.base import PlannerInput

    obstacles = np.array([[4.0, 3.0, 1.0], [1.0, 1.0, 0.3]])
    p = np.array([[2.0, 3.0], [6.0, 4.0]])
    planner = registry.make("oavc")

    def plan():
        snapshot = PlannerInput(
            p, obstacles, BOUNDS, np.tile([4.0, 3.0], (2, 1)), np.tile(np.eye(2), (2, 1, 1)), 0.1
        )
        return planner.plan(snapshot).cells

    first, again = plan(), plan()
    assert_same_cells(first, again)
    assert_same_cells(first, compute_cells(p, obstacles, BOUNDS, "oavc", 0.1))
    obstacles[0] = [3.0, 3.0, 0.5]  # moved in place: the cache must notice
    assert_same_cells(plan(), compute_cells(p, obstacles, BOUNDS, "oavc", 0.1))


def test_a_cell_bounded_by_more_candidates_than_the_first_pass_takes():
    """A ring of 40 tangent obstacles around one agent: its cell needs every one of them (several
    passes), while the other agents are certified in the first pass."""
    angles = np.linspace(0.0, 2.0 * np.pi, 40, endpoint=False)
    ring = np.column_stack([4.0 + 2.0 * np.cos(angles), 3.0 + 2.0 * np.sin(angles)])
    obstacles = np.column_stack([ring, np.full(40, 0.1)])
    p = np.array([[4.0, 3.0], [0.4, 0.4], [7.6, 5.6], [7.6, 0.4]])
    cell_set = compute_cells(p, obstacles, BOUNDS, "oavc", 0.05)
    assert len(cell_set.vertices[0]) == 40
    assert sorted(cell_set.sources[0].tolist()) == list(range(40))
    reference = halfplane_reference(p, obstacles, BOUNDS, "oavc", 0.05)
    for vertices, expected in zip(cell_set.vertices, reference, strict=True):
        assert is_convex_ccw(vertices)
        assert polygon(vertices).symmetric_difference(expected).area < 1e-9


def _random_clutter(seed: int, n_agents: int = 10, n_obstacles: int = 30):
    """Agents clear of each other and of random obstacles in an 8 m square (m)."""
    rng = np.random.default_rng(seed)
    obstacles = np.column_stack(
        [rng.uniform(0, 8, (n_obstacles, 2)), rng.uniform(0.2, 0.6, n_obstacles)]
    )
    agents: list[np.ndarray] = []
    while len(agents) < n_agents:
        q = rng.uniform(0.3, 7.7, 2)
        clear = np.hypot(*(obstacles[:, :2] - q).T) - obstacles[:, 2] > 0.3
        if clear.all() and all(np.hypot(*(q - a)) > 0.6 for a in agents):
            agents.append(q)
    return np.array(agents), obstacles


@pytest.mark.parametrize("seed", range(12))
def test_flat_vertices_list_exactly_the_non_empty_cells(seed):
    agents, obstacles = _random_clutter(seed)
    result = compute_cells(agents, obstacles, (0, 0, 8, 8), "oavc", 0.1)
    flat = result.flat
    assert flat is not None
    assert sorted(flat.owners) == np.flatnonzero(~result.empty).tolist()
    for owner, start, end in zip(flat.owners, flat.starts, flat.ends, strict=True):
        np.testing.assert_array_equal(flat.vertices[start:end], result.vertices[owner])


def test_flat_vertices_absent_or_partial_with_empty_cells():
    # agent 1 sits inside an obstacle: its cell is empty and it is not listed
    result = compute_cells([[1.0, 1.0], [3.0, 1.0]], [[3.0, 1.0, 0.5]], (0, 0, 4, 2), "oavc", 0.1)
    assert result.empty.tolist() == [False, True]
    assert result.flat is not None and result.flat.owners == [0]
    nobody = compute_cells([[3.0, 1.0]], [[3.0, 1.0, 0.5]], (0, 0, 4, 2), "oavc", 0.1)
    assert nobody.flat is None


@pytest.mark.parametrize("seed", range(4))
def test_view_cells_in_one_pass_equal_one_call_per_agent(seed):
    """compute_view_cells gives each agent compute_cells(views[i], agents=[i]): same vertices,
    rows and sources, yielding, sensing, subsets of agents, blocked agents."""
    from oavc.geometry import compute_view_cells

    rng = np.random.default_rng(seed)
    n, m = 9, 25
    obstacles = np.column_stack([rng.uniform(0, 10, (m, 2)), rng.uniform(0.2, 0.6, m)])
    views = rng.uniform(0, 10, (n, 2))[None] + rng.normal(size=(n, n, 2)) * 0.05
    views[3, 4] = views[3, 3] + [0.1, 0.0]  # agent 4 too near in agent 3's view: yielded to
    options = dict(kind="oavc", agent_radius=0.15, neighbour_radius=0.2)
    for sensing, agents in ((None, None), (3.0, np.array([0, 3, 5, 8]))):
        chosen = range(n) if agents is None else agents.tolist()
        got = compute_view_cells(
            views, obstacles, (0, 0, 10, 10), sensing_radius=sensing, agents=agents,
            yield_to_neighbours=True, **options,
        )  # fmt: skip
        assert len(got.vertices) == len(chosen)
        for row, i in enumerate(chosen):
            one = compute_cells(
                views[i], obstacles, (0, 0, 10, 10), sensing_radius=sensing, agents=[i],
                yield_to_neighbours=True, **options,
            )  # fmt: skip
            assert bool(got.empty[row]) == bool(one.empty[0])
            np.testing.assert_allclose(got.vertices[row], one.vertices[0], rtol=0, atol=1e-12)
            np.testing.assert_allclose(got.halfplanes[row][1], one.halfplanes[0][1], atol=1e-12)
            np.testing.assert_array_equal(got.sources[row], one.sources[0])
    assert not got.empty.all()


def test_view_cells_with_a_kept_workspace_equal_fresh_arrays():
    """A Workspace reused across calls (other worlds, shapes, agents, per-agent radii, extra
    shifts, sensing) gives exactly the cells of fresh arrays, and nothing returned aliases it."""
    from oavc.geometry import Workspace, compute_view_cells

    rng = np.random.default_rng(7)
    workspace = Workspace()
    for n, m, sensing, agents, radii, extra in (
        (9, 25, None, None, 0.15, False),
        (9, 25, 3.0, np.array([0, 3, 5, 8]), 0.15, True),
        (9, 25, None, None, np.linspace(0.1, 0.2, 9), True),
        (6, 12, 3.0, None, 0.1, False),
        (9, 25, None, None, 0.15, True),
    ):
        obstacles = np.column_stack([rng.uniform(0, 10, (m, 2)), rng.uniform(0.2, 0.6, m)])
        views = rng.uniform(0, 10, (n, 2))[None] + rng.normal(size=(n, n, 2)) * 0.05
        shift = rng.uniform(0.0, 0.1, (n, n)) if extra else None
        options = dict(
            kind="oavc", agent_radius=radii, sensing_radius=sensing, agents=agents,
            yield_to_neighbours=True, view_shift=shift,
        )  # fmt: skip
        fresh = compute_view_cells(views, obstacles, (0, 0, 10, 10), **options)
        kept = compute_view_cells(views, obstacles, (0, 0, 10, 10), workspace=workspace, **options)
        compute_view_cells(views + 0.01, obstacles, (0, 0, 10, 10), workspace=workspace, **options)
        np.testing.assert_array_equal(kept.empty, fresh.empty)
        for a, b in zip(kept.vertices, fresh.vertices, strict=True):
            np.testing.assert_array_equal(a, b)
        for (a, c), (b, d) in zip(kept.halfplanes, fresh.halfplanes, strict=True):
            np.testing.assert_array_equal(a, b)
            np.testing.assert_array_equal(c, d)
        for a, b in zip(kept.sources, fresh.sources, strict=True):
            np.testing.assert_array_equal(a, b)


def test_view_cells_reject_coincident_agents_in_a_view():
    from oavc.geometry import compute_view_cells

    views = np.tile([[1.0, 1.0], [3.0, 1.0], [1.0, 3.0]], (3, 1, 1))
    views[2, 0] = views[2, 2]
    with pytest.raises(ValueError, match="coincide in agent 2's view"):
        compute_view_cells(views, [], (0, 0, 4, 4))
    with pytest.raises(ValueError, match="views must have shape"):
        compute_view_cells(np.zeros((3, 2, 2)), [], (0, 0, 4, 4))
