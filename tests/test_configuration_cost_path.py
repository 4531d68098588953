"""The compiled configuration cost gives the general path's H to the last bit.

The loop logs H every planner tick through :func:`oavc.density._compiled_configuration_cost`
(plain Voronoi rows, moments and cost in compiled passes). The reference is the general path,
:func:`oavc.density._general_configuration_cost` (:func:`oavc.geometry.cells` then
:func:`oavc.density.cell_costs`, the formulation H had before): both are fed the same inputs
and must return the same float, bit for bit. Where the compiled path declines (returns None),
configuration_cost must still give the general path's number or its error message.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from oavc import density
from oavc.density import COV_REGULARIZATION, NEGLIGIBLE_SIGMAS, configuration_cost


def near_agents(positions, mean, cov):
    """The agents configuration_cost builds cells for (as it decides them)."""
    sigma = math.sqrt(max(float(np.linalg.eigvalsh(cov)[-1]), 0.0) + COV_REGULARIZATION)
    distance = np.hypot(*(positions - mean).T)
    return distance <= distance.min() + 2.0 * NEGLIGIBLE_SIGMAS * sigma


def both(positions, bounds, mean, cov):
    """(compiled, general) H; compiled is None where that path declines."""
    p = np.asarray(positions, dtype=float)
    mean, cov = np.asarray(mean, dtype=float), np.asarray(cov, dtype=float)
    near = near_agents(p, mean, cov)
    compiled = density._compiled_configuration_cost(p, bounds, mean, cov, near)
    return compiled, density._general_configuration_cost(p, bounds, mean, cov, near)


def assert_same_bits(compiled, general):
    assert compiled is not None
    assert isinstance(compiled, float)
    assert compiled.hex() == general.hex()


def random_cov(rng, sigma):
    """A random covariance with largest standard deviation about ``sigma`` (m)."""
    angle = rng.uniform(0.0, np.pi)
    rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    scales = sigma * np.array([1.0, rng.uniform(0.05, 1.0)])
    return rotation @ np.diag(scales**2) @ rotation.T


@pytest.mark.parametrize("n", [1, 2, 3, 6, 10, 17, 40])
@pytest.mark.parametrize("sigma", [0.005, 0.03, 0.3, 3.0, 30.0])
def test_random_worlds_give_the_general_paths_bits(n, sigma):
    """Random agents, a mean inside or outside the arena, sharp to wide densities: the near
    (closed-form) and far (scaled) cells, the 40-sigma skip and the batched pass."""
    rng = np.random.default_rng(n * 1000 + int(sigma * 1000))
    bounds = (-1.0, 0.5, 7.0, 6.5)
    paths = set()
    for _ in range(12):
        positions = rng.uniform((-1.0, 0.5), (7.0, 6.5), size=(n, 2))
        mean = rng.uniform((-3.0, -1.5), (9.0, 8.5))
        if rng.uniform() < 0.5:  # often right by an agent, as the loop's target
            mean = positions[rng.integers(n)] + rng.normal(size=2) * sigma
        cov = random_cov(rng, sigma)
        compiled, general = both(positions, bounds, mean, cov)
        assert_same_bits(compiled, general)
        near = near_agents(positions, mean, cov)
        paths.add(2 * near.sum() > n)
    if sigma >= 3.0:
        assert paths == {True}


def test_the_loops_recorded_kind_of_tick_takes_every_branch():
    """A sharp density (tracking) among 10 agents: far cells, some skipped by the 40-sigma rule
    (the listed-agents pass), and the batched pass when most are near."""
    rng = np.random.default_rng(5)
    bounds = (0.0, 0.0, 8.0, 8.0)
    skipped = batched = 0
    for _ in range(60):
        positions = rng.uniform(0.5, 7.5, size=(10, 2))
        mean = rng.uniform(1.0, 7.0, size=2)
        cov = random_cov(rng, rng.choice([0.02, 0.05, 0.5]))
        near = near_agents(positions, mean, cov)
        skipped += 2 * near.sum() <= 10
        batched += 2 * near.sum() > 10
        assert_same_bits(*both(positions, bounds, mean, cov))
    assert skipped and batched


def test_cells_the_first_pass_does_not_certify():
    """A crowded swarm with an agent at its edge: that cell is cut again with more candidates
    (several passes), as geometry does; the n = 100 scale scene's case."""
    rng = np.random.default_rng(11)
    bounds = (0.0, 0.0, 40.0, 40.0)
    for _ in range(5):
        swarm = rng.uniform(10.0, 20.0, size=(99, 2))
        edge = np.array([[35.0, rng.uniform(5.0, 35.0)]])
        positions = np.concatenate([swarm, edge])
        for mean in (edge[0] + 0.01, swarm[0]):
            assert_same_bits(*both(positions, bounds, mean, random_cov(rng, 0.01)))
        assert_same_bits(*both(positions, bounds, swarm.mean(axis=0), random_cov(rng, 30.0)))


@pytest.mark.parametrize("spacing", [1.0, 0.8, 0.7])
def test_formations_with_tied_angles_and_cocircular_agents(spacing):
    """Agents on a grid or a line share bisector directions with the arena sides (rows of equal
    angle, whose order numpy's sort decides): the general path's case. Shaken by 1e-9 m the
    grid keeps four agents on one circle to a few nanometres: compiled, the same bits."""
    bounds = (0.0, 0.0, 8.0, 8.0)
    xs = np.arange(1.0, 7.5, spacing)
    grid = np.stack(np.meshgrid(xs[:4], xs[:3]), axis=-1).reshape(-1, 2)
    line = np.stack([xs, np.full(len(xs), 4.0)], axis=1)
    shaken = grid + np.random.default_rng(1).normal(size=grid.shape) * 1e-9
    for positions in (grid, line, grid + 0.5 * spacing, shaken):
        for mean in ((4.0, 4.0), positions[1] + 0.01, (1.0 + 0.5 * spacing, 1.1)):
            for cov in (np.eye(2) * 0.01, np.eye(2) * 4.0, [[1.0, 0.5], [0.5, 0.5]]):
                compiled, general = both(positions, bounds, mean, cov)
                if positions is shaken:
                    assert_same_bits(compiled, general)
                else:
                    assert compiled is None
                    assert configuration_cost(positions, bounds, mean, cov).hex() == general.hex()


@pytest.mark.parametrize("inset", [0.0, 1e-12, 1e-6])
def test_agents_on_or_by_the_arena_boundary(inset):
    """On the boundary (an arena offset of 0) is the general path's case; just inside, compiled."""
    bounds = (0.0, 0.0, 4.0, 3.0)
    positions = np.array([[0.0, 1.0], [4.0, 3.0], [2.0, 0.0], [1.5, 1.5]])
    positions = positions + np.array([[1, 0], [-1, -1], [0, 1], [0, 0]]) * inset
    for mean in ((0.3, 1.2), (2.1, 1.4), (9.0, 9.0)):
        for sigma in (0.01, 1.0):
            compiled, general = both(positions, bounds, mean, np.eye(2) * sigma**2)
            if inset:
                assert_same_bits(compiled, general)
            else:
                assert compiled is None


def test_singular_and_far_densities():
    """A degenerate (regularized) covariance and a mean hundreds of sigma away."""
    rng = np.random.default_rng(2)
    bounds = (0.0, 0.0, 10.0, 10.0)
    positions = rng.uniform(0.0, 10.0, size=(12, 2))
    for cov in ([[1.0, 1.0], [1.0, 1.0]], [[0.0, 0.0], [0.0, 1e-4]], [[1e-6, 0.0], [0.0, 1.0]]):
        for mean in ((5.0, 5.0), (30.0, -20.0), positions[3]):
            assert_same_bits(*both(positions, bounds, mean, cov))


def test_the_mean_on_a_cell_boundary_is_left_to_the_general_path():
    """The mean on a Voronoi edge (a winding fraction) is the general path's case."""
    bounds = (0.0, 0.0, 4.0, 2.0)
    positions = np.array([[1.0, 1.0], [3.0, 1.0]])
    mean, cov = np.array([2.0, 1.0]), np.eye(2) * 0.5
    compiled, general = both(positions, bounds, mean, cov)
    assert compiled is None
    assert configuration_cost(positions, bounds, mean, cov).hex() == general.hex()


def test_configuration_cost_takes_the_compiled_path(monkeypatch):
    """The public function returns the compiled path's H without the general path."""
    rng = np.random.default_rng(4)
    positions = rng.uniform(0.0, 8.0, size=(10, 2))
    mean, cov = positions[2] + 0.1, np.eye(2) * 0.03**2
    expected = both(positions, (0, 0, 8, 8), mean, cov)[1]

    def refuse(*args):
        raise AssertionError("general path taken")

    monkeypatch.setattr(density, "_general_configuration_cost", refuse)
    assert configuration_cost(positions, (0, 0, 8, 8), mean, cov).hex() == expected.hex()


coordinate = st.floats(-50.0, 50.0, allow_nan=False)


@settings(max_examples=150, deadline=None)
@given(
    points=st.lists(st.tuples(coordinate, coordinate), min_size=1, max_size=14),
    mean=st.tuples(st.floats(-80.0, 80.0), st.floats(-80.0, 80.0)),
    log_sigma=st.floats(-5.0, 3.0),
    ratio=st.floats(0.0, 1.0),
    angle=st.floats(0.0, 3.2),
    rounding=st.sampled_from([None, 0, 1]),
)
def test_hypothesis_worlds(points, mean, log_sigma, ratio, angle, rounding):
    """Any agents in a 100 m arena (rounded coordinates make ties and shared lines), any
    density: the compiled H is the general one, or the general path decides."""
    positions = np.array(points)
    if rounding is not None:
        positions = np.round(positions, rounding)
    gaps = np.hypot(*(positions[:, None] - positions[None]).transpose(2, 0, 1))
    assume((gaps + np.eye(len(positions))).min() > 1e-9)  # coincident agents: tested below
    sigma = 10.0**log_sigma
    c, s = math.cos(angle), math.sin(angle)
    rotation = np.array([[c, -s], [s, c]])
    cov = rotation @ np.diag([sigma**2, (ratio * sigma) ** 2]) @ rotation.T
    compiled, general = both(positions, (-50.0, -50.0, 50.0, 50.0), mean, cov)
    if compiled is not None:
        assert compiled.hex() == general.hex()
    got = configuration_cost(positions, (-50.0, -50.0, 50.0, 50.0), mean, cov)
    assert got.hex() == general.hex()


BAD_INPUTS = [
    ("positions", np.zeros((3, 3)), (0, 0, 4, 4), (1, 1), np.eye(2)),
    ("no agents", np.zeros((0, 2)), (0, 0, 4, 4), (1, 1), np.eye(2)),
    ("nan position", [[1.0, 1.0], [np.nan, 2.0]], (0, 0, 4, 4), (1, 1), np.eye(2)),
    ("bounds", [[1.0, 1.0], [2.0, 2.0]], (0, 0, -4, 4), (1, 1), np.eye(2)),
    ("short bounds", [[1.0, 1.0], [2.0, 2.0]], (0, 0, 4), (1, 1), np.eye(2)),
    ("asymmetric", [[1.0, 1.0], [2.0, 2.0]], (0, 0, 4, 4), (1, 1), [[1.0, 0.5], [0.0, 1.0]]),
    ("negative", [[1.0, 1.0], [2.0, 2.0]], (0, 0, 4, 4), (1, 1), [[1.0, 2.0], [2.0, 1.0]]),
    ("nan cov", [[1.0, 1.0], [2.0, 2.0]], (0, 0, 4, 4), (1, 1), [[np.nan, 0], [0, 1.0]]),
    ("nan mean", [[1.0, 1.0], [2.0, 2.0]], (0, 0, 4, 4), (np.nan, 1), np.eye(2)),
    ("mean shape", [[1.0, 1.0], [2.0, 2.0]], (0, 0, 4, 4), (1, 1, 1), np.eye(2)),
    ("coincident", [[1.0, 1.0], [1.0, 1.0]], (0, 0, 4, 4), (1, 1), np.eye(2)),
    ("bad and bad", [[1.0, 1.0], [2.0, 2.0]], (0, 0, -4, 4), (1, 1), [[1.0, 0.5], [0, 1.0]]),
]


def reference_configuration_cost(positions, bounds, mean, cov):
    """configuration_cost as it was: the checks, the 40-sigma rule, then the general path."""
    p = np.asarray(positions, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) == 0:
        raise ValueError(f"positions must have shape (n, 2) with n >= 1, got {p.shape}")
    centre, spread = np.asarray(mean, dtype=float), np.asarray(cov, dtype=float)
    if spread.shape == (2, 2) and np.isfinite(spread).all() and centre.shape == (2,):
        near = near_agents(p, centre, spread)
    else:
        near = np.ones(len(p), dtype=bool)
    return density._general_configuration_cost(p, bounds, mean, cov, near)


@pytest.mark.parametrize(("case", "positions", "bounds", "mean", "cov"), BAD_INPUTS)
def test_bad_input_gets_the_same_message(case, positions, bounds, mean, cov):
    with pytest.raises(ValueError) as expected:
        reference_configuration_cost(positions, bounds, mean, cov)
    with pytest.raises(ValueError) as got:
        configuration_cost(positions, bounds, mean, cov)
    assert str(got.value) == str(expected.value)


def test_per_agent_rows_take_the_general_path():
    """(n, 2) means and (n, 2, 2) covariances (the benchmark's rows case) keep the general path."""
    rng = np.random.default_rng(9)
    positions = rng.uniform(0.0, 8.0, size=(6, 2))
    means, covs = np.tile([4.0, 4.0], (6, 1)), np.tile(np.eye(2) * 0.2, (6, 1, 1))
    got = configuration_cost(positions, (0, 0, 8, 8), means, covs)
    assert got.hex() == reference_configuration_cost(positions, (0, 0, 8, 8), means, covs).hex()


@pytest.mark.parametrize("n", [3, 10, 16, 17, 60])
def test_voronoi_frames_are_geometrys_sorted_rows(n):
    """The kernel's rows, bound and h are geometry's first pass (``_candidate_table`` then
    ``_select_sorted``), number for number; the agent's own row (no normal) may sit elsewhere
    among the rows of equal angle, which changes no cell."""
    from oavc import density_kernels, geometry

    rng = np.random.default_rng(n)
    box = (0.0, -1.0, 9.0, 7.0)
    for _ in range(10):
        p = rng.uniform((0.0, -1.0), (9.0, 7.0), size=(n, 2))
        agents = np.arange(n) if n < 17 else np.sort(rng.choice(n, 5, replace=False))
        k = min(geometry._INITIAL_CANDIDATES, n)
        frames, bound, h, status = density_kernels.voronoi_frames(
            p, agents, box, geometry._ARENA_SIGNS, geometry._ARENA_FRAMES, k, 1e-12
        )
        assert status == 0
        world = geometry._make_world(p, density._no_obstacles(), box, "voronoi", 0.0, None)
        with np.errstate(divide="ignore", invalid="ignore"):
            table = geometry._candidate_table(world, agents)
            expected, _, _, expected_bound = geometry._select_sorted(
                world, agents, p[agents], table, k
            )
        assert np.array_equal(h, table.h)
        assert np.array_equal(bound, expected_bound)
        for mine, theirs in zip(frames, expected, strict=True):
            real = (mine[:, 0] != 0.0) | (mine[:, 1] != 0.0)
            kept = (theirs[:, 0] != 0.0) | (theirs[:, 1] != 0.0)
            assert np.array_equal(mine[real], theirs[kept])
            assert np.array_equal(np.signbit(mine[real]), np.signbit(theirs[kept]))


def test_voronoi_frames_status():
    """Ties leave the order to numpy (1); coincident agents and agents outside or on the arena
    boundary go to the general path (2)."""
    from oavc import density_kernels, geometry

    def status(points, box=(0.0, 0.0, 4.0, 4.0), k=16):
        p = np.array(points, dtype=float)
        return density_kernels.voronoi_frames(
            p, np.arange(len(p)), box, geometry._ARENA_SIGNS, geometry._ARENA_FRAMES,
            min(k, len(p)), geometry.COINCIDENCE_TOLERANCE,
        )[3]  # fmt: skip

    assert status([[1.0, 1.3], [2.2, 2.9], [3.1, 0.4]]) == 0
    assert status([[1.0, 1.3], [2.2, 1.3]]) == 1  # a bisector normal along +x, as the arena's
    assert status([[0.5, 0.5], [1.5, 2.0], [2.5, 3.5]]) == 1  # collinear: equal directions
    assert status([[2.0, 2.0], [2.75, 3.0], [1.25, 1.0], [3.5, 0.7]], k=1) == 1  # equal h
    assert status([[1.0, 1.3], [1.0 + 1e-13, 1.3]]) == 2
    assert status([[1.0, 1.3], [4.5, 1.2]]) == 2
    assert status([[0.0, 1.3], [2.2, 2.9]]) == 2


def test_compiled_piece_integrals_are_numpys():
    """The far path's piece integrals with the elementwise steps compiled: the same bits as
    :func:`oavc.density._piece_integrals`, for every count of pieces (numpy's products change
    kernels with the shape) and both node variables (t below 3, v beyond)."""
    rng = np.random.default_rng(6)
    for count in [1, 2, 3, 4, 5, 7, 8, 9, 16, 33, 100]:
        t0 = np.abs(rng.normal(size=count)) * rng.choice([0.5, 3.0, 20.0], size=count)
        t1 = t0 + np.abs(rng.normal(size=count)) * rng.choice([0.01, 1.0, 50.0], size=count)
        h2 = rng.uniform(25.0, 1e4, size=count)
        log_pref = -rng.uniform(0.0, 40.0, size=count)
        expected = density._piece_integrals(t0, t1, h2, log_pref)
        got = density._compiled_piece_integrals(t0, t1, h2, log_pref)
        for mine, theirs in zip(got, expected, strict=True):
            assert mine.tobytes() == theirs.tobytes()


def test_many_agents_all_near_take_the_general_path():
    """All cells of 150 agents: geometry takes their candidates from k-d trees, so the general
    path computes H; with a sharp density (a few cells) the compiled path does, the same bits."""
    rng = np.random.default_rng(12)
    bounds = (0.0, 0.0, 30.0, 30.0)
    positions = rng.uniform(0.0, 30.0, size=(150, 2))
    wide = both(positions, bounds, (15.0, 15.0), np.eye(2) * 100.0)
    assert wide[0] is None
    assert configuration_cost(positions, bounds, (15.0, 15.0), np.eye(2) * 100.0) == wide[1]
    assert_same_bits(*both(positions, bounds, positions[7] + 0.05, np.eye(2) * 0.01))
